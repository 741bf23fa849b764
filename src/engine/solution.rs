//! The result of a solve: values, corrections, multipliers, status and statistics.

use super::{BlockId, Error, VarId};

/// How the SQP iterations ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Status {
    /// Constraint and stationarity residuals are below tolerance.
    Converged,
    /// The iteration limit was reached; the last iterate is returned.
    MaxIterations,
    /// The line search could not make progress: the constraints may be inconsistent
    /// (no feasible point) or the problem badly scaled.
    Stalled {
        /// Constraint violation (infinity norm) at the last iterate.
        constraint_violation: f64,
    },
    /// The constraint Jacobian is rank-deficient: the named constraint rows are linearly
    /// dependent on the others (duplicated or redundant constraints).
    RankDeficient {
        /// Block name and row within the block of each dependent constraint row.
        dependent: Vec<(String, usize)>,
    },
    /// A block returned NaN or infinity.
    NonFinite {
        /// Name of the block that returned a non-finite value.
        block: String,
    },
    /// The observer asked to stop.
    Stopped,
}

/// Adjustment statistics (as GNU Gama reports them).
#[derive(Debug, Clone, PartialEq)]
pub struct Statistics {
    /// Degrees of freedom (redundancy) r = rank of the constraints minus the free unknowns.
    pub dof: usize,
    /// Sum of weighted squared corrections, `[pvv] = sum dx^2 / V`.
    pub pvv: f64,
    /// A-posteriori variance factor `sigma0^2 = [pvv] / r` (NaN if r = 0).
    pub variance_factor: f64,
    /// Lower and upper limits of the chi-square acceptance interval of the variance factor.
    pub chi2_interval: (f64, f64),
    /// Whether the variance factor lies inside the interval.
    pub chi2_passed: bool,
    /// Redundancy number per variable (`None` for free and fixed variables).
    pub redundancy: Vec<Option<f64>>,
    /// Standardized residual (Baarda w) per variable (`None` for free and fixed variables,
    /// or where the redundancy is zero).
    pub w: Vec<Option<f64>>,
    /// Critical value used for flagging.
    pub w_critical: f64,
}

impl Statistics {
    /// Variables whose |w| exceeds the critical value, largest first.
    pub fn flagged(&self) -> Vec<(VarId, f64)> {
        let mut out: Vec<(VarId, f64)> = self
            .w
            .iter()
            .enumerate()
            .filter_map(|(i, w)| {
                w.filter(|w| w.abs() > self.w_critical)
                    .map(|w| (VarId(i), w))
            })
            .collect();
        out.sort_by(|a, b| b.1.abs().total_cmp(&a.1.abs()));
        out
    }
}

/// The result of a solve.
#[derive(Clone)]
pub struct Solution {
    /// How the iterations ended.
    pub status: Status,
    /// Final value of every variable (measured: corrected value; free: estimate; fixed: value).
    pub values: Vec<f64>,
    /// Correction `x - z` for measured variables, `x - init` for free ones, 0 for fixed.
    pub corrections: Vec<f64>,
    /// Objective `sum (x - z)^2 / V` at the final iterate.
    pub objective: f64,
    /// Number of SQP iterations taken.
    pub iterations: usize,
    /// Infinity norm of the constraint residuals at the final iterate.
    pub constraint_violation: f64,
    /// Infinity norm of the stationarity residual at the final iterate.
    pub stationarity: f64,
    /// Statistics, when requested and the status is `Converged`.
    pub statistics: Option<Statistics>,
    /// Multipliers, flat, in block order (see [`Solution::multipliers`]).
    pub(crate) multipliers: Vec<f64>,
    /// Offset of each block's multipliers in `multipliers` (length num_blocks + 1).
    pub(crate) block_offsets: Vec<usize>,
}

impl Solution {
    /// Multipliers of one block's residual rows (sign convention: the Lagrangian is
    /// `objective/2 + lambda^T c`).
    pub fn multipliers(&self, block: BlockId) -> &[f64] {
        match (
            self.block_offsets.get(block.0),
            self.block_offsets.get(block.0 + 1),
        ) {
            (Some(&a), Some(&b)) => &self.multipliers[a..b],
            _ => &[],
        }
    }

    /// All multipliers, flat in block order.
    pub fn all_multipliers(&self) -> &[f64] {
        &self.multipliers
    }

    /// Value of one variable.
    pub fn value(&self, var: VarId) -> f64 {
        self.values[var.0]
    }

    /// Whether the solve converged.
    pub fn converged(&self) -> bool {
        self.status == Status::Converged
    }

    /// A-posteriori covariance (cofactor matrix scaled by the a-priori variance factor 1)
    /// of the requested variables, row-major `k x k`, computed from the factorisation.
    pub fn covariance(&self, vars: &[VarId]) -> Result<Vec<f64>, Error> {
        let _ = vars;
        Err(Error::Factorization(
            "covariance not implemented yet".into(),
        ))
    }
}
