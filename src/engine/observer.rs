//! Per-iteration reporting: the engine never prints; it hands an [`IterationInfo`] to a closure.

/// What the solver reports after each SQP iteration.
#[derive(Debug, Clone, PartialEq)]
pub struct IterationInfo {
    /// Iteration number, starting at 0 for the initial point.
    pub iteration: usize,
    /// Objective `sum (x - z)^2 / V` at the current iterate.
    pub objective: f64,
    /// Infinity norm of the constraint residuals.
    pub constraint_violation: f64,
    /// Infinity norm of the stationarity residual (gradient of the Lagrangian).
    pub stationarity: f64,
    /// Step length accepted by the line search (1 for a full Newton step).
    pub step_length: f64,
    /// Infinity norm of the primal step.
    pub step_norm: f64,
    /// Numeric factorisations of the KKT system so far (all iterations, this one included);
    /// 0 on the inequality path, whose QP subproblems clarabel factors internally.
    pub factorizations: usize,
}

/// What the observer wants the solver to do next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObserverAction {
    /// Keep iterating.
    Continue,
    /// Stop now; the solution gets [`crate::engine::Status::Stopped`].
    Stop,
}
