//! The SQP / Newton-KKT loop.

use super::{Error, IterationInfo, ObserverAction, Problem, Settings, Solution};

/// Solve a problem with the given settings.
pub fn solve(problem: &Problem, settings: &Settings) -> Result<Solution, Error> {
    solve_with_observer(problem, settings, |_| ObserverAction::Continue)
}

/// Solve, reporting each iteration to `observer` (which may stop the run).
pub fn solve_with_observer<F>(
    problem: &Problem,
    settings: &Settings,
    observer: F,
) -> Result<Solution, Error>
where
    F: FnMut(&IterationInfo) -> ObserverAction,
{
    let _ = (problem, observer);
    settings.validate()?;
    Err(Error::Factorization("engine not implemented yet".into()))
}
