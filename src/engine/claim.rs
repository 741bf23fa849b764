//! The convergence claim, checked afresh: after a solve that reports the optimum, every
//! equality row evaluated anew at the returned values holds to `Settings::feasibility_tol`
//! in its own units, or to the documented round-off allowance
//! `min(1e-13 sum_j |J_ij x_j|, 1e-6)`. Builds with debug assertions (every test build)
//! check it on every solve, so that no test can see a wrong answer reported as converged.

use super::solver::{FEAS_CAP, FEAS_FLOOR};
use super::{Problem, Settings, Solution};

/// The first row that breaks the claim of `sol`, as `(block name, row, |c_i|, allowance)`;
/// `None` when `sol` claims no optimum or every row holds.
pub(super) fn broken_claim(
    problem: &Problem,
    settings: &Settings,
    sol: &Solution,
) -> Option<(String, usize, f64, f64)> {
    if !sol.is_optimal() || sol.values.len() != problem.vars.len() {
        return None;
    }
    let tol = settings.feasibility_tol;
    for b in &problem.blocks {
        let vars = problem.vars_of(b);
        let x: Vec<f64> = vars.iter().map(|v| sol.values[v.0]).collect();
        let rows = b.block.residuals();
        let mut res = vec![0.0; rows];
        let mut jac = vec![0.0; rows * x.len()];
        b.block.jacobian(&x, &mut res, &mut jac);
        for (i, c) in res.iter().map(|c| c.abs()).enumerate() {
            if c <= tol {
                continue;
            }
            let mag: f64 = jac[i * x.len()..(i + 1) * x.len()]
                .iter()
                .zip(&x)
                .map(|(a, v)| (a * v).abs())
                .sum();
            let allow = tol.max((FEAS_FLOOR * mag).min(FEAS_CAP));
            if c.is_nan() || c > allow {
                return Some((b.name.to_string(), i, c, allow));
            }
        }
    }
    None
}

/// Panics (in builds with debug assertions) when `sol` claims the optimum while a row breaks
/// the claim (see [`broken_claim`]).
pub(super) fn debug_check(problem: &Problem, settings: &Settings, sol: &Solution) {
    if cfg!(debug_assertions)
        && let Some((block, row, c, allow)) = broken_claim(problem, settings, sol)
    {
        panic!(
            "{:?} claimed, but row {row} of block `{block}` has |c| = {c:e} > {allow:e} at the returned values",
            sol.status
        );
    }
}
