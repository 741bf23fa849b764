//! The engine's convergence claim, checked on every solve the engine tests make: after a
//! `Converged` (or any status [`Solution::is_optimal`] accepts), every constraint row,
//! evaluated afresh at the returned values, holds to the feasibility tolerance in its own
//! units, or to the round-off allowance documented at `Settings::feasibility_tol` (never
//! above 1e-6).

use olivar::engine::{self, BlockId, Error, Problem, Settings, Solution, Status};

/// [`engine::solve`], then the check of [`assert_claim`].
pub fn solve(problem: &Problem, settings: &Settings) -> Result<Solution, Error> {
    let sol = engine::solve(problem, settings)?;
    assert_claim(problem, settings, &sol);
    Ok(sol)
}

/// Largest excess of `|c_i|` over the row's allowance, over every constraint row at
/// `values` (`<= 0` when every row holds): the allowance is `tol`, or the documented round-off
/// allowance `min(1e-13 sum_j |J_ij x_j|, 1e-6)` over-approximated with `|J_ij| <= 100`.
pub fn excess(problem: &Problem, values: &[f64], tol: f64) -> f64 {
    let mut worst = f64::NEG_INFINITY;
    for b in 0..problem.num_blocks() {
        let id = BlockId(b);
        let c = problem.eval_block(id, values).expect("block exists");
        let mag: f64 = problem
            .block_vars(id)
            .expect("block exists")
            .iter()
            .map(|v| values[v.0].abs())
            .sum();
        let allow = tol.max((1e-11 * mag).min(1e-6));
        for ci in c {
            if ci.is_nan() {
                return f64::NAN;
            }
            worst = worst.max(ci.abs() - allow);
        }
    }
    worst
}

/// Panics when `sol` claims convergence (or an optimum) while some row is violated by more
/// than its allowance (see [`excess`]).
pub fn assert_claim(problem: &Problem, settings: &Settings, sol: &Solution) {
    if sol.status == Status::Converged || sol.is_optimal() {
        let e = excess(problem, &sol.values, settings.feasibility_tol);
        assert!(
            e <= 0.0,
            "{:?} claimed, but a constraint row exceeds its tolerance by {e:e}",
            sol.status,
        );
        assert!(
            sol.constraint_violation <= 1e-6,
            "{:?} claimed with constraint_violation {:e}",
            sol.status,
            sol.constraint_violation
        );
    }
}
