//! The convergence claim, checked afresh: after a solve that reports the optimum, every
//! equality row (and every inequality row and bound, one-sided) evaluated anew at the
//! returned values holds to `Settings::feasibility_tol` in its own units, or to the
//! documented round-off allowance `min(1e-13 sum_j |J_ij x_j|, 1e-6)`. Builds with debug assertions (every test build)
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
    let allowance = |mag: f64| tol.max((FEAS_FLOOR * mag).min(FEAS_CAP));
    // Equality rows `c(x) = 0`, then inequality rows `g(x) <= 0`.
    let blocks = problem
        .blocks
        .iter()
        .map(|b| (b, false))
        .chain(problem.inequalities.iter().map(|b| (b, true)));
    for (b, one_sided) in blocks {
        let vars = problem.vars_of(b);
        let x: Vec<f64> = vars.iter().map(|v| sol.values[v.0]).collect();
        let rows = b.block.residuals();
        let mut res = vec![0.0; rows];
        let mut jac = vec![0.0; rows * x.len()];
        b.block.jacobian(&x, &mut res, &mut jac);
        for (i, &r) in res.iter().enumerate() {
            let c = if one_sided { r.max(0.0) } else { r.abs() };
            if c <= tol {
                continue;
            }
            let mag: f64 = jac[i * x.len()..(i + 1) * x.len()]
                .iter()
                .zip(&x)
                .map(|(a, v)| (a * v).abs())
                .sum();
            let allow = allowance(mag);
            if c.is_nan() || c > allow {
                return Some((b.name.to_string(), i, c, allow));
            }
        }
    }
    // Bounds `lower <= x <= upper`.
    for bound in &problem.bounds {
        let x = sol.values[bound.var.0];
        let c = (bound.lower - x).max(x - bound.upper).max(0.0);
        let allow = allowance(x.abs());
        if c.is_nan() || c > allow {
            let name = problem.vars[bound.var.0].name.to_string();
            return Some((format!("bounds of {name}"), 0, c, allow));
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
            "{} claimed, but row {row} of block `{block}` has |c| = {c:e} > {allow:e} at the returned values",
            sol.status
        );
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::engine::{Block, Status, solve};
    use num_dual::DualNum;

    /// `a + b = 1`.
    struct Sum;
    impl Block for Sum {
        fn residuals(&self) -> usize {
            1
        }
        fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
            out[0] = x[0] + x[1] - 1.0;
        }
    }

    #[test]
    fn a_wrong_answer_claimed_converged_is_caught() {
        let mut p = Problem::new();
        let a = p.measured("a", 0.3, 1e-2);
        let b = p.measured("b", 0.9, 1e-2);
        p.add_block("sum", &[a, b], Sum).unwrap();
        let settings = Settings::default();
        let mut sol = solve(&p, &settings).unwrap();
        assert_eq!(sol.status, Status::Converged);
        assert!(broken_claim(&p, &settings, &sol).is_none());
        // The same solution with `a` moved by 0.36: the row is violated by 0.36.
        sol.values[a.0] += 0.36;
        let (block, row, c, allow) = broken_claim(&p, &settings, &sol).unwrap();
        assert_eq!((block.as_str(), row), ("sum", 0));
        assert!((c - 0.36).abs() < 1e-12 && allow <= 1e-6, "{c} {allow}");
        // A status that claims nothing is not checked.
        sol.status = Status::MaxIterations;
        assert!(broken_claim(&p, &settings, &sol).is_none());
        // A bound the values break.
        let mut p2 = p.clone();
        p2.set_bounds(a, 0.0, 0.2).unwrap();
        let mut sol2 = sol.clone();
        sol2.status = Status::Converged;
        // `a` = 0.56 above its upper bound 0.2, with the sum row holding.
        sol2.values[b.0] = 1.0 - sol2.values[a.0];
        let (what, _, _, _) = broken_claim(&p2, &settings, &sol2).unwrap();
        assert_eq!(what, "bounds of a");
    }
}
