//! What a lifted corridor's solve costs, in counts a change can break (issue 14, item 3): one
//! symbolic analysis per KKT form, one numeric factorisation per iteration; and that it still
//! gives the reduced 4N+1 system's corrections to 1e-9 (rad, m).
#![allow(clippy::unwrap_used, missing_docs)]

use olivar::engine;
use olivar::grove::synth::noisy_corridor;
use olivar::grove::{Formulation, corridor, corridor_obs_flat, reduced, solve_reduced};

/// The solve of `benches/kkt.rs`: no statistics, no rank check.
fn settings() -> engine::Settings {
    engine::Settings {
        statistics: false,
        rank_check: false,
        ..engine::Settings::default()
    }
}

/// Largest difference between the corrected quantities of the lifted solve and of the
/// reduced 4N+1 system (rad or m). (The trees, chained from them over the cells, agree less
/// closely: 3e-5 m at N = 1000, within the stationarity tolerance of both solvers.)
fn max_correction_difference(n: usize, seed: u64, sol: engine::Solution) -> f64 {
    let (obs, p0, pn) = noisy_corridor(n, seed).unwrap();
    let cp = corridor::horizontal(&obs, p0, pn, Formulation::Lifted).unwrap();
    let lifted = cp.read(sol);
    let red = solve_reduced(&obs, p0, pn, &reduced::Settings::default()).unwrap();
    assert_eq!(red.status, reduced::Status::Converged, "reduced N = {n}");
    corridor_obs_flat(&lifted.corrected)
        .iter()
        .zip(&corridor_obs_flat(&red.adjusted))
        .map(|(a, b)| (a.mean - b.mean).abs())
        .fold(0.0, f64::max)
}

#[test]
fn lifted_corridor_is_analysed_once_and_factored_once_per_iteration() {
    for (n, seed) in [(10, 1), (30, 1), (100, 1), (100, 100)] {
        let (obs, p0, pn) = noisy_corridor(n, seed).unwrap();
        let cp = corridor::horizontal(&obs, p0, pn, Formulation::Lifted).unwrap();
        let sol = engine::solve(&cp.problem, &settings()).unwrap();
        assert!(sol.converged(), "N = {n}, seed {seed}: {:?}", sol.status);
        let t = sol.timings;
        // The reduced form's plain AMD ordering takes some free variable before all of its
        // rows: its pivots are paired before the first analysis, not after a factorisation
        // that regularised it. The exact Hessian's full form is one analysis more.
        let forms = 1 + usize::from(t.hessian_switch.is_some());
        assert_eq!(t.symbolic_analyses, forms, "N = {n}, seed {seed}: {t:?}");
        // One step per iteration, and one more at the end unless the last full step's
        // multipliers already made the final point a KKT point.
        assert_eq!(t.factorizations, t.steps, "N = {n}, seed {seed}: {t:?}");
        assert!(
            t.steps == sol.iterations || t.steps == sol.iterations + 1,
            "N = {n}, seed {seed}: {t:?}"
        );
        let d = max_correction_difference(n, seed, sol);
        assert!(
            d < 1e-9,
            "N = {n}, seed {seed}: corrections {d:e} from the reduced ones"
        );
    }
}
