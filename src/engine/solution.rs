//! The result of a solve: values, corrections, multipliers, status and statistics.

use std::sync::Arc;
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::Duration;

use super::kkt::{Form, Kkt, Role, Structure};
use super::solver::gauss_newton_kkt;
use super::{BlockId, Error, InequalityRow, VarId};

/// Where the time of a solve went (wall clock).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Timings {
    /// Validation and index maps.
    pub setup: Duration,
    /// Block evaluations with dual numbers (residuals and Jacobians, Hessians) and KKT refill.
    pub assembly: Duration,
    /// Symbolic analysis (pattern, AMD ordering), once per KKT form.
    pub symbolic: Duration,
    /// Numeric factorisations (all iterations).
    pub numeric: Duration,
    /// Triangular solves with refinement (steps and line-search corrections).
    pub solve: Duration,
    /// Line search (f64 block evaluations at trial points).
    pub line_search: Duration,
    /// Statistics (rank check, datum check, redundancy numbers).
    pub statistics: Duration,
    /// The datum-defect check, part of `statistics` ([`Status::Underdetermined`]): reading the
    /// normal factorisation's pivots, or the Gram factorisation of the free columns in the
    /// other forms (under the rank check).
    pub datum_check: Duration,
    /// Whole call.
    pub total: Duration,
    /// Number of numeric factorisations (both precisions), a factorisation repeated after
    /// reordering with pivot pairs included.
    pub factorizations: usize,
    /// Number of symbolic analyses: one per KKT form used, and one more for a reordering with
    /// pivot pairs after a factorisation in the plain ordering.
    pub symbolic_analyses: usize,
    /// Of [`Timings::factorizations`], those in single precision: the normal form's factor
    /// as the preconditioner of conjugate gradients on the double-precision system
    /// ([`crate::engine::Settings::reuse_factorization`]).
    pub single_factorizations: usize,
    /// Of [`Timings::single_factorizations`], those split across two threads
    /// ([`crate::engine::Settings::split_factorization`]).
    pub split_factorizations: usize,
    /// Steps solved with an earlier factorisation
    /// ([`crate::engine::Settings::reuse_factorization`]).
    pub stale_steps: usize,
    /// Iterative-refinement correction solves (all steps).
    pub refinements: usize,
    /// Solves that fell back to sparse LU because refinement stalled.
    pub lu_fallbacks: usize,
    /// Dimension of the factored KKT system.
    pub kkt_dim: usize,
    /// Stored nonzeros of its upper triangle.
    pub kkt_nnz: usize,
    /// Stored nonzeros of the LDL^T factor.
    pub factor_nnz: usize,
    /// [`crate::engine::HessianMode::Auto`]: the iteration from which the exact Hessian was
    /// used (`None` when Gauss-Newton converged by itself).
    pub hessian_switch: Option<usize>,
    /// Steps ([`crate::engine::HessianMode::QuasiNewton`]) that used the secant correction (the others were Gauss-Newton or exact).
    pub secant_steps: usize,
    /// Extra solves with the Gauss-Newton factor for the secant correction.
    pub secant_solves: usize,
    /// Iterations whose exact or secant step failed (its system broke down, or the line
    /// search found no decrease along it) and were retried with the Gauss-Newton step.
    pub gauss_newton_fallbacks: usize,
    /// Normal KKT form: the 1-norm condition estimate of its (equilibrated) matrix at the
    /// first double-precision factorisation, with the variables of regularised pivots (a
    /// datum defect) held fixed; above 1e12 the solver leaves the normal form. `None` when no
    /// estimate was needed: the single-precision factor preconditioned every step to
    /// convergence, which a matrix that ill-conditioned does not allow (see `docs/engine.md`).
    pub normal_condition: Option<f64>,
}

/// "a factor of N entries (about M to invert), more than selected_inverse_max_entries = L".
pub(crate) fn factor_too_large(entries: usize, limit: usize) -> String {
    let bytes = 16.0 * entries as f64;
    let size = if bytes >= 1e9 {
        format!("{:.1} GB", bytes / 1e9)
    } else if bytes >= 1e6 {
        format!("{:.0} MB", bytes / 1e6)
    } else {
        format!("{:.0} kB", (bytes / 1e3).max(1.0))
    };
    format!(
        "a factor of {entries} entries (about {size} to invert), more than \
         selected_inverse_max_entries = {limit}"
    )
}

/// Columns solved together by [`Solution::covariances`].
const BLOCK_COLUMNS: usize = 64;

/// The linearisation kept for covariances (Gauss-Newton KKT at the final iterate).
pub(crate) struct Linearization {
    pub(crate) structure: Structure,
    /// Its factor may be of an earlier iterate (modified Newton); [`Linearization::kkt`]
    /// refactors it once, on the first solve that needs it. Empty until first use when the
    /// solve ended with the exact Hessian and nothing needed the Gauss-Newton system yet.
    pub(crate) kkt: OnceLock<Mutex<Kkt>>,
    /// Form of the Gauss-Newton system to build on first use, the form to use instead when
    /// that is the normal form and it does not apply, and whether its factorisation runs in
    /// parallel.
    pub(crate) gn_form: (Form, Form, bool),
    pub(crate) jac: Vec<f64>,
    /// [`crate::engine::Settings::selected_inverse_max_entries`] of the solve.
    pub(crate) max_selected: usize,
}

impl Linearization {
    /// The kept KKT system with a factor of its current values (refactored once if stale:
    /// solves with a stale factor would each need many refinement steps; built on first use
    /// after an exact-Hessian solve).
    pub(crate) fn kkt(&self) -> Result<MutexGuard<'_, Kkt>, Error> {
        let cell = match self.kkt.get() {
            Some(c) => c,
            None => {
                let (k, _) = gauss_newton_kkt(&self.structure, &self.jac, self.gn_form)?;
                self.kkt.get_or_init(|| Mutex::new(k))
            }
        };
        let mut k = cell
            .lock()
            .map_err(|_| Error::Factorization("kept KKT system: poisoned lock".into()))?;
        if k.sys.is_stale() {
            k.sys.factor()?;
        }
        Ok(k)
    }

    /// Entries of the kept system's factor (without refactoring a stale one); `None` before
    /// the system is built.
    pub(crate) fn factor_entries(&self) -> Option<usize> {
        let k = self.kkt.get()?.lock().ok()?;
        Some(k.sys.factor_nnz())
    }

    /// [`Linearization::kkt`] ready for selected inversion: a kept factor whose pivots the
    /// sign-based regularisation replaced (a factor of another matrix: the lifted corridors'
    /// reduced form) is replaced, for good, by the ordered full form
    /// ([`super::stats::ordered_full_kkt`]) when that factors cleanly. Both are Gauss-Newton
    /// systems of the same linearisation: solves through either give the same inverse.
    pub(crate) fn inverse_kkt(&self) -> Result<MutexGuard<'_, Kkt>, Error> {
        let mut k = self.kkt()?;
        if k.form != Form::Normal
            && !k.sys.regularized_pivots().is_empty()
            && let Some(full) =
                super::stats::ordered_full_kkt(&self.structure, &self.jac, self.max_selected)
        {
            *k = full;
        }
        Ok(k)
    }

    /// Column `x`-part of the inverse KKT for a unit right-hand side at variable `role`.
    pub(crate) fn inverse_column(
        &self,
        role: Role,
        out_m: &mut [f64],
        out_f: &mut [f64],
    ) -> Result<(), Error> {
        let s = &self.structure;
        let mut a_m = vec![0.0; s.measured.len()];
        let mut a_f = vec![0.0; s.free.len()];
        match role {
            Role::Measured(i) => a_m[i as usize] = 1.0,
            Role::Free(i) => a_f[i as usize] = 1.0,
            Role::Fixed => {
                out_m.fill(0.0);
                out_f.fill(0.0);
                return Ok(());
            }
        }
        let mut b = vec![0.0; s.num_rows()];
        let mut l = vec![0.0; s.num_rows()];
        self.kkt()?
            .apply(s, &self.jac, &mut a_m, &a_f, &mut b, out_m, out_f, &mut l)?;
        Ok(())
    }
}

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
    /// dependent on the others (duplicated or redundant constraints). With
    /// [`Solution::is_optimal`] the dependent rows are consistent (they hold with the others:
    /// the estimate is the optimum, only the multipliers of the dependent rows are not
    /// unique); otherwise the line search stalled at a feasible point.
    RankDeficient {
        /// Block name and row within the block of each dependent constraint row.
        dependent: Vec<(String, usize)>,
    },
    /// The constraints contradict each other: the named rows are linearly dependent on the
    /// others, and the solve ended (stalled or at the iteration limit) with the constraints
    /// violated by more than the feasibility tolerance, so the dependent rows cannot hold
    /// together with the rows they depend on (e.g. `a = 1` and `a = 2`). What tells this
    /// apart from [`Status::RankDeficient`] (dependent but consistent rows) is the
    /// residual of the constraints: zero to tolerance there, `constraint_violation` here.
    Inconsistent {
        /// Block name and row within the block of each dependent constraint row.
        dependent: Vec<(String, usize)>,
        /// Constraint violation (infinity norm, in the rows' units) at the last iterate.
        constraint_violation: f64,
    },
    /// The KKT tolerances are met, but the constraints do not determine every free variable
    /// (a datum defect: the free columns of the constraint Jacobian are linearly dependent,
    /// e.g. a network of measured distances with no fixed point can translate and rotate, a
    /// free variable no residual depends on, two free variables read only as their sum). The
    /// optimum is not unique: the returned free values are one point of a family, set by the
    /// initial guesses and the solver, and mean nothing by themselves.
    ///
    /// Still valid (they do not depend on the choice within the family): the measured
    /// variables' corrected values and corrections, the objective, the multipliers (when the
    /// constraints are independent) and the statistics (the degrees of freedom count only the
    /// determined free variables; redundancy numbers and w-tests are those of the measured
    /// variables). Not valid: the free values, anything computed from them, and their
    /// covariances ([`Solution::covariance`] refuses free variables).
    ///
    /// Found at the optimum, in the normal KKT form from the factorisation's regularised
    /// pivots (no extra cost), otherwise by the rank check ([`crate::engine::Settings::rank_check`]:
    /// a Gram factorisation of the free columns); with the rank check off and a form other than
    /// the normal one, a defect is not detected.
    Underdetermined {
        /// Free variables (by [`crate::engine::Variable::name`]) that are undetermined given
        /// the others: as many as the defect (3 for a 2-D network's translation and rotation),
        /// each depending on free variables found before it; holding these fixed determines
        /// all the others.
        free: Vec<String>,
    },
    /// A block returned NaN or infinity.
    NonFinite {
        /// Name of the block that returned a non-finite value.
        block: String,
    },
    /// The observer asked to stop.
    Stopped,
    /// A problem with inequalities: the convex QP of an SQP iteration (the constraints
    /// linearised at the iterate) has no feasible point. For linear constraints the problem
    /// itself is infeasible. Found from the QP solver's certificate of infeasibility: a
    /// nonnegative combination of the rows that proves them inconsistent.
    Infeasible {
        /// The constraints with a nonzero weight in the certificate: block names (with the row
        /// when a block has several, `name (row r)`) and bounds (`lower bound of x`).
        constraints: Vec<String>,
    },
}

impl Status {
    /// The status's name without its data, in snake case: `converged`, `max_iterations`,
    /// `stalled`, `rank_deficient`, `inconsistent`, `underdetermined`, `non_finite`,
    /// `stopped` or `infeasible`.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Converged => "converged",
            Self::MaxIterations => "max_iterations",
            Self::Stalled { .. } => "stalled",
            Self::RankDeficient { .. } => "rank_deficient",
            Self::Inconsistent { .. } => "inconsistent",
            Self::Underdetermined { .. } => "underdetermined",
            Self::NonFinite { .. } => "non_finite",
            Self::Stopped => "stopped",
            Self::Infeasible { .. } => "infeasible",
        }
    }
}

fn rows(dependent: &[(String, usize)]) -> String {
    dependent
        .iter()
        .map(|(b, r)| format!("{b} row {r}"))
        .collect::<Vec<_>>()
        .join(", ")
}

impl std::fmt::Display for Status {
    /// A short sentence fragment naming the status and its data (the offending rows, blocks
    /// or variables).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Converged => write!(f, "converged"),
            Self::MaxIterations => write!(f, "the iteration limit was reached"),
            Self::Stalled {
                constraint_violation,
            } => write!(
                f,
                "the line search stalled (constraint violation {constraint_violation:e})"
            ),
            Self::RankDeficient { dependent } => write!(
                f,
                "rank deficient: {} depend on the other constraints",
                rows(dependent)
            ),
            Self::Inconsistent {
                dependent,
                constraint_violation,
            } => write!(
                f,
                "inconsistent: {} depend on the other constraints but cannot hold with them \
                 (constraint violation {constraint_violation:e})",
                rows(dependent)
            ),
            Self::Underdetermined { free } => {
                write!(f, "underdetermined: {} are not determined", free.join(", "))
            }
            Self::NonFinite { block } => write!(f, "block {block} returned a non-finite value"),
            Self::Stopped => write!(f, "stopped by the observer"),
            Self::Infeasible { constraints } => {
                write!(
                    f,
                    "infeasible: {} cannot hold together",
                    constraints.join(", ")
                )
            }
        }
    }
}

/// Adjustment statistics (as GNU Gama reports them).
#[derive(Debug, Clone, PartialEq)]
pub struct Statistics {
    /// Degrees of freedom (redundancy) r = rank of the constraints minus the number of free
    /// unknowns they determine (all of them unless [`Status::Underdetermined`]).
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
    /// Why [`Statistics::redundancy`] and [`Statistics::w`] are `None` for every measured
    /// variable (the factor too large to invert selectively and too many measurements to solve
    /// for one by one); `None` when they were computed.
    pub not_computed: Option<String>,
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
    /// Statistics, when requested and the KKT tolerances were met (`Converged`, or
    /// `RankDeficient` / `Underdetermined` at an optimum).
    pub statistics: Option<Statistics>,
    /// Multipliers, flat, in block order (see [`Solution::multipliers`]).
    pub(crate) multipliers: Vec<f64>,
    /// Offset of each block's multipliers in `multipliers` (length num_blocks + 1).
    pub(crate) block_offsets: Vec<usize>,
    /// Where the time went.
    pub timings: Timings,
    /// KKT tolerances met at the final iterate.
    pub(crate) optimal: bool,
    /// Constraint rows found linearly dependent on earlier rows (block name, row in block),
    /// when the rank check ran (see [`crate::engine::Settings::rank_check`]).
    pub dependent: Vec<(String, usize)>,
    /// Kept factorisation for [`Solution::covariance`].
    pub(crate) linearization: Option<Arc<Linearization>>,
    /// Every inequality row and bound of the problem at the final iterate, with its value,
    /// multiplier and whether it is active (empty for a problem without inequalities).
    pub inequalities: Vec<InequalityRow>,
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

    /// Whether the final iterate is the optimum: `Converged`, or `RankDeficient` with
    /// consistent dependent constraints (the estimate is still the optimum; only the
    /// multipliers of the dependent rows are not unique). Never for `Underdetermined`: the
    /// iterate meets the KKT tolerances but is one optimum of many.
    pub fn is_optimal(&self) -> bool {
        match &self.status {
            Status::Converged => true,
            Status::RankDeficient { .. } => self.optimal,
            _ => false,
        }
    }

    /// Why [`Solution::covariances`] would not invert the factor selectively (it then solves
    /// for its entries, slowly on large problems): its factor has more entries than
    /// [`crate::engine::Settings::selected_inverse_max_entries`]. `None` when it would, or
    /// without a kept factor.
    pub fn selected_inverse_refusal(&self) -> Option<String> {
        let lin = self.linearization.as_ref()?;
        let entries = lin.factor_entries()?;
        (entries > lin.max_selected).then(|| factor_too_large(entries, lin.max_selected))
    }

    /// The covariances of many small sets of variables (e.g. the `(x, y)` of every tree), each
    /// row-major `k x k` as [`Solution::covariance`] returns it. When every variable is free,
    /// the entries on the factor's pattern (a tree's own `x, y`, neighbouring points) come
    /// from one selected inversion of the factor (about the cost of a factorisation for all
    /// of them): of the normal matrix's, or, in the other forms, of a factor of the KKT
    /// matrix itself (the kept one, or the ordered full form that replaces a factor with
    /// replaced pivots: docs/engine.md, Statistics). The other entries come from
    /// triangular solves: blocked over 64 variables at a time in the normal form, and one
    /// column of the inverse per variable otherwise, each variable's column serving every
    /// entry it is in (a corridor's free heading: one solve for all its trees). Otherwise
    /// (a measured or fixed variable in a set) one [`Solution::covariance`] per set.
    pub fn covariances(&self, sets: &[Vec<VarId>]) -> Result<Vec<Vec<f64>>, Error> {
        let lin = self.linearization.as_ref().ok_or_else(|| {
            Error::Factorization("no factorisation kept: the solve did not reach an optimum".into())
        })?;
        let s = &lin.structure;
        self.check_determined(s, sets.iter().flatten())?;
        let all_free = sets
            .iter()
            .flatten()
            .all(|v| matches!(s.roles.get(v.0), Some(Role::Free(_))));
        if !all_free {
            return sets.iter().map(|set| self.covariance(set)).collect();
        }
        let (normal, partial) = self.covariances_selected(lin, sets)?;
        let mut out: Vec<Option<Vec<f64>>> = partial
            .iter()
            .zip(sets)
            .map(|(c, set)| {
                let k = set.len();
                c.iter()
                    .all(Option::is_some)
                    .then(|| c.iter().map(|v| v.unwrap_or(0.0)).collect::<Vec<f64>>())
                    .filter(|c| c.len() == k * k)
            })
            .collect();
        let rest: Vec<usize> = (0..sets.len()).filter(|&i| out[i].is_none()).collect();
        if !rest.is_empty() && !normal {
            let mut partial: Vec<Vec<Option<f64>>> = partial;
            self.complete_by_columns(lin, sets, &rest, &mut partial)?;
            for &i in &rest {
                out[i] = Some(partial[i].iter().map(|v| v.unwrap_or(0.0)).collect());
            }
        } else if !rest.is_empty() {
            let rest_sets: Vec<Vec<VarId>> = rest.iter().map(|&i| sets[i].clone()).collect();
            for (i, c) in rest
                .into_iter()
                .zip(self.covariances_blocked(lin, &rest_sets)?)
            {
                out[i] = Some(c);
            }
        }
        Ok(out.into_iter().map(Option::unwrap_or_default).collect())
    }

    /// The missing entries (`None`) of the row-major covariances `partial` of the sets
    /// `rest` (free variables only), from columns of the inverse: per missing entry the
    /// column of whichever of its two variables is already chosen, else of the one in more
    /// missing entries; each chosen column is one solve with the kept factor.
    fn complete_by_columns(
        &self,
        lin: &Linearization,
        sets: &[Vec<VarId>],
        rest: &[usize],
        partial: &mut [Vec<Option<f64>>],
    ) -> Result<(), Error> {
        let s = &lin.structure;
        let free = |v: VarId| match s.roles[v.0] {
            Role::Free(f) => f as usize,
            _ => usize::MAX,
        };
        let mut count = std::collections::HashMap::<usize, usize>::new();
        for &i in rest {
            let (set, k) = (&sets[i], sets[i].len());
            for a in 0..k {
                for b in a..k {
                    if partial[i][a * k + b].is_none() {
                        *count.entry(free(set[a])).or_default() += 1;
                        *count.entry(free(set[b])).or_default() += 1;
                    }
                }
            }
        }
        // Per chosen column: the entries (set, a, b) it fills with its row `other`.
        let mut by_column = std::collections::BTreeMap::<usize, Vec<(usize, usize, usize)>>::new();
        for &i in rest {
            let (set, k) = (&sets[i], sets[i].len());
            for a in 0..k {
                for b in a..k {
                    if partial[i][a * k + b].is_some() {
                        continue;
                    }
                    let (fa, fb) = (free(set[a]), free(set[b]));
                    let column = if by_column.contains_key(&fa) {
                        fa
                    } else if by_column.contains_key(&fb) || count[&fb] > count[&fa] {
                        fb
                    } else {
                        fa
                    };
                    by_column.entry(column).or_default().push((i, a, b));
                }
            }
        }
        let mut om = vec![0.0; s.measured.len()];
        let mut of = vec![0.0; s.free.len()];
        for (column, entries) in by_column {
            lin.inverse_column(Role::Free(column as u32), &mut om, &mut of)?;
            for (i, a, b) in entries {
                let (set, k) = (&sets[i], sets[i].len());
                let other = if free(set[a]) == column {
                    set[b]
                } else {
                    set[a]
                };
                let v = of[free(other)];
                partial[i][a * k + b] = Some(v);
                partial[i][b * k + a] = Some(v);
            }
        }
        Ok(())
    }

    /// [`Solution::covariances`] of free variables by triangular solves blocked over
    /// [`BLOCK_COLUMNS`] variables (one [`Solution::covariance`] per set outside the normal
    /// form).
    fn covariances_blocked(
        &self,
        lin: &Linearization,
        sets: &[Vec<VarId>],
    ) -> Result<Vec<Vec<f64>>, Error> {
        let s = &lin.structure;
        let nf = s.free.len();
        let mut out = Vec::with_capacity(sets.len());
        let mut start = 0;
        while start < sets.len() {
            let mut end = start;
            let mut cols: Vec<u32> = Vec::new();
            while end < sets.len() && (cols.len() < BLOCK_COLUMNS || end == start) {
                for v in &sets[end] {
                    if let Role::Free(f) = s.roles[v.0] {
                        cols.push(f);
                    }
                }
                end += 1;
            }
            let Some(x) = lin.kkt()?.free_inverse_columns(&cols) else {
                return sets.iter().map(|set| self.covariance(set)).collect();
            };
            let x = x?;
            let mut col = 0;
            for set in &sets[start..end] {
                let k = set.len();
                let mut c = vec![0.0; k * k];
                for a in 0..k {
                    for (b, vb) in set.iter().enumerate() {
                        if let Role::Free(f) = s.roles[vb.0] {
                            c[b * k + a] = x[(col + a) * nf + f as usize];
                        }
                    }
                }
                symmetrize(&mut c, k);
                col += k;
                out.push(c);
            }
            start = end;
        }
        Ok(out)
    }

    /// [`Solution::covariances`] of free variables by selected inversion of the factor (about
    /// one factorisation for all sets; the 100 x 100 grove's 10 000 tree covariances took 30
    /// s by blocked solves): whether the kept system is the normal form, and per set its
    /// row-major entries, `None` off the factor's pattern (all of them when selected
    /// inversion does not apply: the reduced form, a replaced pivot).
    #[allow(clippy::type_complexity)]
    fn covariances_selected(
        &self,
        lin: &Linearization,
        sets: &[Vec<VarId>],
    ) -> Result<(bool, Vec<Vec<Option<f64>>>), Error> {
        let s = &lin.structure;
        let nm = s.measured.len();
        let mut pairs = Vec::new();
        for set in sets {
            for (a, va) in set.iter().enumerate() {
                for vb in &set[a..] {
                    if let (Some(Role::Free(fa)), Some(Role::Free(fb))) =
                        (s.roles.get(va.0), s.roles.get(vb.0))
                    {
                        pairs.push((*fa as usize, *fb as usize));
                    }
                }
            }
        }
        let (normal, z) = {
            let k = lin.inverse_kkt()?;
            match k.form {
                Form::Normal => (true, k.free_inverse_entries(&pairs, lin.max_selected)),
                Form::Full { .. } => {
                    // Free variable f is column nm + f of the full form.
                    let shifted: Vec<(usize, usize)> =
                        pairs.iter().map(|&(a, b)| (nm + a, nm + b)).collect();
                    let fits = k.sys.factor_nnz() <= lin.max_selected;
                    (
                        false,
                        fits.then(|| k.sys.selected_inverse(&shifted)).flatten(),
                    )
                }
                Form::Reduced => (false, None),
            }
        };
        let mut next = z.unwrap_or_else(|| vec![None; pairs.len()]).into_iter();
        let mut out = Vec::with_capacity(sets.len());
        for set in sets {
            let k = set.len();
            let mut c = vec![None; k * k];
            for a in 0..k {
                for b in a..k {
                    let v = next.next().flatten();
                    c[a * k + b] = v;
                    c[b * k + a] = v;
                }
            }
            out.push(c);
        }
        Ok((normal, out))
    }

    /// A-posteriori covariance (cofactor matrix scaled by the a-priori variance factor 1)
    /// of the requested variables, row-major `k x k`, computed from the factorisation.
    ///
    /// Fixed variables have zero rows and columns. Costs one KKT solve per requested variable
    /// with the factorisation kept from the final iterate (Gauss-Newton, `H = W`). With
    /// [`Status::Underdetermined`], free variables are refused
    /// ([`Error::UndeterminedCovariance`]): their covariance depends on an arbitrary datum.
    pub fn covariance(&self, vars: &[VarId]) -> Result<Vec<f64>, Error> {
        let lin = self.linearization.as_ref().ok_or_else(|| {
            Error::Factorization("no factorisation kept: the solve did not reach an optimum".into())
        })?;
        let s = &lin.structure;
        let n = s.roles.len();
        for v in vars {
            if v.0 >= n {
                return Err(Error::CovarianceIndex {
                    index: v.0,
                    count: n,
                });
            }
        }
        self.check_determined(s, vars.iter())?;
        let k = vars.len();
        let mut out = vec![0.0; k * k];
        let mut om = vec![0.0; s.measured.len()];
        let mut of = vec![0.0; s.free.len()];
        for (a, va) in vars.iter().enumerate() {
            let role = s.roles[va.0];
            if role == Role::Fixed {
                continue;
            }
            lin.inverse_column(role, &mut om, &mut of)?;
            for (b, vb) in vars.iter().enumerate() {
                out[b * k + a] = match s.roles[vb.0] {
                    Role::Measured(i) => om[i as usize],
                    Role::Free(i) => of[i as usize],
                    Role::Fixed => 0.0,
                };
            }
        }
        symmetrize(&mut out, k);
        Ok(out)
    }

    /// With [`Status::Underdetermined`], the first free variable among `vars` as an error.
    fn check_determined<'a>(
        &self,
        s: &Structure,
        mut vars: impl Iterator<Item = &'a VarId>,
    ) -> Result<(), Error> {
        let Status::Underdetermined { free } = &self.status else {
            return Ok(());
        };
        match vars.find(|v| matches!(s.roles.get(v.0), Some(Role::Free(_)))) {
            Some(v) => Err(Error::UndeterminedCovariance {
                index: v.0,
                undetermined: free.clone(),
            }),
            None => Ok(()),
        }
    }
}

/// Average the two triangles of a row-major `k x k` covariance (they agree to the solve
/// accuracy).
fn symmetrize(c: &mut [f64], k: usize) {
    for a in 0..k {
        for b in a + 1..k {
            let m = 0.5 * (c[a * k + b] + c[b * k + a]);
            c[a * k + b] = m;
            c[b * k + a] = m;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Status;

    #[test]
    fn status_names_are_the_variants_in_snake_case() {
        let all = [
            Status::Converged,
            Status::MaxIterations,
            Status::Stalled {
                constraint_violation: 1.0,
            },
            Status::RankDeficient {
                dependent: Vec::new(),
            },
            Status::Inconsistent {
                dependent: Vec::new(),
                constraint_violation: 1.0,
            },
            Status::Underdetermined { free: Vec::new() },
            Status::NonFinite { block: "b".into() },
            Status::Stopped,
            Status::Infeasible {
                constraints: Vec::new(),
            },
        ];
        for s in &all {
            let debug = format!("{s:?}");
            let variant = debug.split([' ', '{']).next().unwrap_or_default();
            let mut snake = String::new();
            for (i, c) in variant.chars().enumerate() {
                if c.is_uppercase() && i > 0 {
                    snake.push('_');
                }
                snake.push(c.to_ascii_lowercase());
            }
            assert_eq!(s.name(), snake);
        }
    }

    #[test]
    fn statuses_render_their_data_in_words() {
        let s = Status::RankDeficient {
            dependent: vec![("closure".into(), 1), ("base".into(), 0)],
        };
        assert_eq!(
            s.to_string(),
            "rank deficient: closure row 1, base row 0 depend on the other constraints"
        );
        let s = Status::Stalled {
            constraint_violation: 0.25,
        };
        assert_eq!(
            s.to_string(),
            "the line search stalled (constraint violation 2.5e-1)"
        );
        assert_eq!(
            Status::NonFinite {
                block: "framing[3]".into()
            }
            .to_string(),
            "block framing[3] returned a non-finite value"
        );
        assert!(!Status::MaxIterations.to_string().contains("MaxIterations"));
    }
}
