//! Errors of the engine: malformed problems and failed set-up (non-convergence is a `Status`).

/// Why a problem could not be solved at all.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// A measured variable's observation is NaN or infinite.
    #[error("measured variable `{name}` (index {index}) has a non-finite observation {value}")]
    NonFiniteObservation {
        /// Variable name.
        name: String,
        /// Variable index.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// A measured variable's variance is not a finite positive number.
    #[error(
        "measured variable `{name}` (index {index}) has variance {variance}; it must be finite and > 0"
    )]
    BadVariance {
        /// Variable name.
        name: String,
        /// Variable index.
        index: usize,
        /// The offending variance.
        variance: f64,
    },
    /// A free or fixed variable's value is NaN or infinite.
    #[error("variable `{name}` (index {index}) has a non-finite value {value}")]
    NonFiniteValue {
        /// Variable name.
        name: String,
        /// Variable index.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// A variable's value (observation, initial guess or fixed value) is so large that the
    /// round-off of the rows reading it would exceed what the feasibility test accepts: no
    /// constraint reading it could be verified (a free angle started at 1e15 rad). The bound
    /// is `max(feasibility_tol / f64::EPSILON, 1e7)`. Reduce the value (wrap the angle,
    /// subtract an offset) or raise [`crate::engine::Settings::feasibility_tol`].
    #[error(
        "variable `{name}` (index {index}) has the value {value:e}, too large to check the \
         constraints reading it to {tolerance:e} (f64 values there are {spacing:e} apart; at \
         most |value| = {limit:e} is accepted): reduce it (wrap an angle, work in a local \
         frame) or raise the feasibility tolerance"
    )]
    ValueTooLarge {
        /// Variable name.
        name: String,
        /// Variable index.
        index: usize,
        /// The offending value.
        value: f64,
        /// Spacing of f64 numbers at that value (`f64::EPSILON * |value|`).
        spacing: f64,
        /// The largest violation the feasibility test accepts.
        tolerance: f64,
        /// The largest magnitude accepted.
        limit: f64,
    },
    /// A block reads a variable id that the problem does not have.
    #[error(
        "block `{block}` reads variable index {index}, but the problem has only {count} variables"
    )]
    UnknownVariable {
        /// Block name.
        block: String,
        /// The unknown index.
        index: usize,
        /// Number of variables in the problem.
        count: usize,
    },
    /// A block reads the same variable twice.
    #[error("block `{block}` reads variable `{name}` more than once")]
    RepeatedVariable {
        /// Block name.
        block: String,
        /// Variable name.
        name: String,
    },
    /// An entry of [`Problem::set_elimination_order`](super::Problem::set_elimination_order)'s
    /// order is not a variable or repeats one.
    #[error("elimination order: entry {position} (variable index {index}) {problem}")]
    InvalidEliminationOrder {
        /// Position in the order.
        position: usize,
        /// The variable index given there.
        index: usize,
        /// What is wrong with it.
        problem: &'static str,
    },
    /// A block declares zero residuals or reads no variables.
    #[error(
        "block `{block}` is empty: it must read at least one variable and return at least one residual"
    )]
    EmptyBlock {
        /// Block name.
        block: String,
    },
    /// A free variable is read by no constraint block: it cannot be estimated.
    #[error(
        "free variable `{name}` (index {index}) is read by no constraint block; it cannot be estimated"
    )]
    UnconstrainedFree {
        /// Variable name.
        name: String,
        /// Variable index.
        index: usize,
    },
    /// The problem has no constraint blocks.
    #[error("the problem has no constraints")]
    NoConstraints,
    /// The problem has no measured variables.
    #[error("the problem has no measured variables")]
    NoMeasurements,
    /// A covariance was requested for a variable that is not part of the solution.
    #[error(
        "covariance requested for variable index {index}, but the problem has only {count} variables"
    )]
    CovarianceIndex {
        /// The requested index.
        index: usize,
        /// Number of variables.
        count: usize,
    },
    /// A covariance of a free variable was requested from a [`crate::engine::Status::Underdetermined`]
    /// solution: the free variables are not determined, their covariance is not defined.
    #[error(
        "covariance requested for free variable index {index}, but the free variables are not \
         determined (datum defect; hold fixed: {})",
        undetermined.join(", ")
    )]
    UndeterminedCovariance {
        /// The requested variable's index.
        index: usize,
        /// The undetermined free variables named by the status.
        undetermined: Vec<String>,
    },
    /// Settings out of range.
    #[error("invalid setting `{field}`: {reason}")]
    InvalidSettings {
        /// Field name.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// Invalid bounds on a variable.
    #[error("bounds [{lower}, {upper}] on variable `{name}` (index {index}): {reason}")]
    InvalidBound {
        /// Variable name.
        name: String,
        /// Variable index.
        index: usize,
        /// Lower bound given.
        lower: f64,
        /// Upper bound given.
        upper: f64,
        /// What is wrong.
        reason: String,
    },
    /// The sparse factorisation failed in a way that is not a status (symbolic phase).
    #[error("sparse factorisation failed: {0}")]
    Factorization(String),
}
