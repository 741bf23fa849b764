//! Solver settings.

use super::Error;

/// Which Hessian the Newton-KKT step uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum HessianMode {
    /// Gauss-Newton, switching to the exact Hessian for the remaining iterations when
    /// Gauss-Newton converges slowly: three consecutive iterations that each reduce the scaled
    /// stationarity by less than half (damped steps included: counting only full steps left a
    /// 3000-cell lifted corridor at `MaxIterations`). Gauss-Newton is linearly convergent at a rate set by
    /// the multipliers times the constraints' curvature, which is close to 1 when a long chain
    /// of measurements meets a far, known end (a 1000-cell corridor: 3 % per step), while the
    /// exact Hessian converges quadratically there. Problems with a block of more than 32
    /// variables never switch (their exact Hessians are too costly; an inline corridor's
    /// framing blocks read up to `4N + 3`). An exact step that fails (its system breaks
    /// down, or the line search finds no decrease along it: an indefinite Hessian far from
    /// the optimum) is replaced by the Gauss-Newton step, and Gauss-Newton continues until
    /// it is slow again.
    #[default]
    Auto,
    /// `H = W` (the weights of the measured variables): Gauss-Newton throughout.
    GaussNewton,
    /// `H = W + sum_k lambda_k Hess c_k`, with second-order dual numbers (an iteration whose
    /// exact step fails takes the Gauss-Newton step instead).
    Exact,
    /// `H = W + A_l`: Gauss-Newton corrected from the second iteration on by a limited-memory
    /// symmetric rank-`l` secant estimate `A_l` of the constraints' curvature
    /// `sum_k lambda_k Hess c_k` (the last 8 steps), solved with the Gauss-Newton factor
    /// (`l` extra solves per iteration); a step it would make non-descending is taken
    /// Gauss-Newton. See `docs/engine.md`.
    QuasiNewton,
}

/// Which KKT system the Gauss-Newton step factors (see the `engine` module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum KktStrategy {
    /// Normal when it applies; else reduced unless eliminating the measured block would
    /// fill the matrix badly (`J_m V J_m^T` with more than 4x the entries of `J`); else full.
    #[default]
    Auto,
    /// Eliminate the measured variables: a system in (free, multipliers).
    Reduced,
    /// Eliminate the measured variables and the multipliers: the positive definite normal
    /// matrix in the free variables only. Needs every constraint row to read a measured
    /// variable and the rows sharing measured variables to form small groups (observation
    /// equations `z - f(free) = 0` are the typical case); otherwise the solve fails at
    /// set-up with [`crate::engine::Error::Factorization`] naming the condition.
    Normal,
    /// The full system in (measured, free, multipliers).
    Full,
}

/// Settings of the SQP solver. Every field documents its default.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// Maximum number of SQP iterations. Default 50.
    pub max_iterations: usize,
    /// Tolerance on the constraint residuals, in each row's own units (metres, radians).
    /// Default 1e-10. `Converged` means every row has `|c_i| <= feasibility_tol`, or, when the
    /// round-off of its terms makes that unreachable (coordinates of 1e6 m),
    /// `|c_i| <= min(1e-13 sum_j |J_ij x_j|, 1e-6)`: never more than 1e-6 in the row's units.
    /// A value above `max(feasibility_tol / f64::EPSILON, 1e7)` in magnitude is refused before
    /// solving ([`crate::engine::Error::ValueTooLarge`]).
    pub feasibility_tol: f64,
    /// Tolerance on the scaled stationarity residual. Default 1e-8. The residual of
    /// `grad f + J^T lambda = 0` is measured in each variable's scale (standard deviations for
    /// a measured variable) and divided by IPOPT's multiplier factor `s_d = max(100,
    /// |lambda|_1 / m) / 100` (see `docs/engine.md`).
    pub stationarity_tol: f64,
    /// Hessian used in the Newton-KKT system. Default [`HessianMode::Auto`].
    pub hessian: HessianMode,
    /// Compute adjustment statistics (variance factor, redundancy numbers, w-tests). Default true.
    pub statistics: bool,
    /// Confidence level of the chi-square test of the variance factor. Default 0.95.
    pub confidence: f64,
    /// Critical value of the Baarda w-test. Default 3.29 (alpha = 0.1 %).
    pub w_critical: f64,
    /// KKT system used by Gauss-Newton steps (the exact Hessian always uses the full one).
    /// Default [`KktStrategy::Auto`].
    pub kkt: KktStrategy,
    /// Redundancy numbers and w-tests come from one selected inversion of the kept factor
    /// (any KKT form, up to [`Settings::selected_inverse_max_entries`]). When that does not
    /// apply (a larger factor, a regularised pivot) they need one solve per measured variable,
    /// done only when the problem has at most this many measured variables (otherwise `None`,
    /// and [`crate::engine::Statistics::not_computed`] says why). Default 20 000.
    pub redundancy_limit: usize,
    /// Largest factor, in entries, that statistics and [`crate::engine::Solution::covariances`]
    /// invert selectively. The inversion holds the factor in double precision and the inverse
    /// on its pattern: about 16 bytes per entry. Default 10^8 (1.6 GB; a grove of about
    /// 470 x 470 trees). Above it redundancy numbers and w-tests fall back to
    /// [`Settings::redundancy_limit`], and covariances to triangular solves.
    pub selected_inverse_max_entries: usize,
    /// After solving, search linearly dependent constraint rows (reported in
    /// [`crate::engine::Status::RankDeficient`] and used for the degrees of freedom). Tiny
    /// problems use a dense elimination; others one extra sparse factorisation of `J C J^T`
    /// (about the cost of one iteration). Outside the normal KKT form it also searches a datum
    /// defect ([`crate::engine::Status::Underdetermined`]) by one sparse factorisation of the
    /// Gram matrix of the free columns; the normal form finds a defect without it. Default
    /// true.
    pub rank_check: bool,
    /// Modified Newton: in the normal KKT form, solve each step by conjugate gradients on the
    /// double-precision matrix, preconditioned from the third iteration on by the previous
    /// factorisation (not after a damped step), else by a fresh single-precision one; factor
    /// in double precision only when single precision fails (a replaced pivot, or CG not
    /// converging in a few steps), and only then estimate the condition number that decides
    /// whether to leave the normal form. Far from the optimum
    /// the step is an inexact Newton step, to a relative residual of `1e-4` times the
    /// stationarity, at most `min(1e-4, 0.1 / cond)`; the last iterations are solved to
    /// round-off, so the optimum is the same and only the cost changes. Default true.
    pub reuse_factorization: bool,
    /// Run the sparse numeric factorisations with faer's global parallelism (rayon threads)
    /// instead of on the calling thread. Default false: on the 2-core reference machine the
    /// parallel factorisation was slower at every size measured (the 100 x 100 grove's normal
    /// matrix 146 ms against 36 ms, the 1000 x 1000 grove's whole solve 335 s against 125 s);
    /// try it on a machine with more cores. Block evaluation is rayon-parallel either way.
    pub parallel_factorization: bool,
    /// Factor the normal form's single-precision preconditioner on two threads, split at its
    /// elimination tree's top separator (each half with the separator on its own thread, then
    /// the separator's Schur complement densely; the solves likewise), when the normal matrix
    /// has at least 10 000 rows, the separator at most 4096, the halves are balanced and the
    /// machine has two cores or more (see docs/engine.md). The factor is the same up to
    /// rounding. Default true; no effect with `parallel_factorization`.
    pub split_factorization: bool,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            max_iterations: 50,
            feasibility_tol: 1e-10,
            stationarity_tol: 1e-8,
            hessian: HessianMode::Auto,
            statistics: true,
            confidence: 0.95,
            w_critical: 3.29,
            kkt: KktStrategy::Auto,
            redundancy_limit: 20_000,
            selected_inverse_max_entries: 100_000_000,
            reuse_factorization: true,
            rank_check: true,
            parallel_factorization: false,
            split_factorization: true,
        }
    }
}

impl Settings {
    /// Check every field's range.
    pub fn validate(&self) -> Result<(), Error> {
        let bad = |field, reason: &str| {
            Err(Error::InvalidSettings {
                field,
                reason: reason.to_string(),
            })
        };
        if self.max_iterations == 0 {
            return bad("max_iterations", "must be at least 1");
        }
        if !(self.feasibility_tol.is_finite() && self.feasibility_tol > 0.0) {
            return bad("feasibility_tol", "must be finite and > 0");
        }
        if !(self.stationarity_tol.is_finite() && self.stationarity_tol > 0.0) {
            return bad("stationarity_tol", "must be finite and > 0");
        }
        if !(self.confidence > 0.0 && self.confidence < 1.0) {
            return bad("confidence", "must lie strictly between 0 and 1");
        }
        if !(self.w_critical.is_finite() && self.w_critical > 0.0) {
            return bad("w_critical", "must be finite and > 0");
        }
        Ok(())
    }
}
