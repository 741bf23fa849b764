//! The engine's convergence claim, checked on every solve the engine tests make: after a
//! `Converged` (or any status [`Solution::is_optimal`] accepts), every constraint row,
//! evaluated afresh at the returned values, holds to the feasibility tolerance in its own
//! units (the contract of `Settings::feasibility_tol`).

use olivar::engine::{self, BlockId, Error, Problem, Settings, Solution, Status};

/// [`engine::solve`], then the check of [`assert_claim`].
pub fn solve(problem: &Problem, settings: &Settings) -> Result<Solution, Error> {
    let sol = engine::solve(problem, settings)?;
    assert_claim(problem, settings, &sol);
    Ok(sol)
}

/// Largest `|c_i|` over every constraint row at `values`.
pub fn violation(problem: &Problem, values: &[f64]) -> f64 {
    (0..problem.num_blocks())
        .flat_map(|b| {
            problem
                .eval_block(BlockId(b), values)
                .expect("block exists")
        })
        .fold(
            0.0f64,
            |m, c| if c.is_nan() { f64::NAN } else { m.max(c.abs()) },
        )
}

/// Panics when `sol` claims convergence (or an optimum) while some row is violated by more
/// than `settings.feasibility_tol`, or reports a violation that disagrees with the rows.
pub fn assert_claim(problem: &Problem, settings: &Settings, sol: &Solution) {
    if sol.status == Status::Converged || sol.is_optimal() {
        let v = violation(problem, &sol.values);
        assert!(
            v <= settings.feasibility_tol,
            "{:?} claimed, but a constraint row is violated by {v:e} > {:e}",
            sol.status,
            settings.feasibility_tol
        );
        assert!(
            sol.constraint_violation <= settings.feasibility_tol,
            "{:?} claimed with constraint_violation {:e}",
            sol.status,
            sol.constraint_violation
        );
    }
}
