#![allow(clippy::unwrap_used, missing_docs)]
//! Robustness on noisy corridors: 0.5-degree angle noise (sigma 8.7 mrad, nine times the
//! benchmark corridors'), where Gauss-Newton alone contracts slowly or overshoots and the
//! exact Hessian is indefinite far from the optimum. Every solve must end `Converged` with
//! its rows holding in their own units (`checked`), and both formulations must reach the
//! same trees.

use olivar::engine::{HessianMode, Settings, Status};
use olivar::grove::corridor::{Formulation, horizontal};
use olivar::grove::synth::noisy_corridor_with;
use olivar::grove::{CorridorObs, Point};

/// 0.5 degree, in radians.
const HALF_DEGREE: f64 = 0.5 * std::f64::consts::PI / 180.0;

fn corridor(n: usize, seed: u64) -> (CorridorObs, Point, Point) {
    noisy_corridor_with(n, seed, 0.05, HALF_DEGREE, 0.01).unwrap()
}

fn settings(hessian: HessianMode) -> Settings {
    Settings {
        statistics: false,
        rank_check: false,
        hessian,
        ..Settings::default()
    }
}

/// Largest distance between the trees of two solutions of the same corridor.
fn max_tree_distance(
    a: &olivar::grove::corridor::CorridorSolution,
    b: &olivar::grove::corridor::CorridorSolution,
) -> f64 {
    a.p.iter()
        .zip(&b.p)
        .chain(a.q.iter().zip(&b.q))
        .map(|(u, v)| (u[0] - v[0]).hypot(u[1] - v[1]))
        .fold(0.0, f64::max)
}

/// Seed 2 used to end `Stalled` after 7 iterations: Gauss-Newton slowed down, the switch to
/// the exact Hessian came where that Hessian is indefinite, its step was no descent direction
/// and the line search failed. The failed exact step is now replaced by the Gauss-Newton one.
#[test]
fn lifted_300_cell_corridors_at_half_a_degree_converge() {
    for seed in 0..4 {
        let (obs, p0, pn) = corridor(300, seed);
        let h = horizontal(&obs, p0, pn, Formulation::Lifted).unwrap();
        let st = settings(HessianMode::Auto);
        let s = crate::checked::solve(&h.problem, &st).unwrap();
        assert_eq!(s.status, Status::Converged, "seed {seed}: {:?}", s.status);
        assert!(s.constraint_violation <= 1e-10, "seed {seed}");
    }
}

/// The inline formulation (blocks of up to 4N + 3 variables, beyond the exact Hessian's
/// reach) reaches the lifted formulation's trees. N = 80 keeps the inline solve to seconds
/// in the test profile (its Jacobian evaluation grows like N^3).
#[test]
fn inline_and_lifted_corridors_at_half_a_degree_agree() {
    for seed in [0, 2, 5] {
        let (obs, p0, pn) = corridor(80, seed);
        let mut sols = Vec::new();
        for f in [Formulation::Lifted, Formulation::Inline] {
            let h = horizontal(&obs, p0, pn, f).unwrap();
            let st = settings(HessianMode::Auto);
            let s = crate::checked::solve(&h.problem, &st).unwrap();
            assert_eq!(
                s.status,
                Status::Converged,
                "seed {seed} {f:?}: {:?}",
                s.status
            );
            sols.push(h.read(s));
        }
        let d = max_tree_distance(&sols[0], &sols[1]);
        assert!(d <= 1e-6, "seed {seed}: trees differ by {d:e} m");
    }
}

/// The secant (quasi-Newton) correction turns Gauss-Newton's linear contraction into
/// convergence: on the 1000-cell lifted corridor Gauss-Newton alone ends `MaxIterations`
/// after 50 iterations, the secant-corrected steps converge, to the exact Hessian's optimum.
/// Ignored by default: about 25 s in the test profile (two 40-50 iteration solves of a
/// 17 000-row system).
#[test]
#[ignore = "about 25 s in the test profile; run with --ignored"]
fn quasi_newton_converges_where_gauss_newton_is_too_slow() {
    let n = 1000;
    let (obs, p0, pn) = olivar::grove::synth::noisy_corridor(n, n as u64).unwrap();
    let h = horizontal(&obs, p0, pn, Formulation::Lifted).unwrap();
    let gn = crate::checked::solve(&h.problem, &settings(HessianMode::GaussNewton)).unwrap();
    assert_eq!(gn.status, Status::MaxIterations, "{:?}", gn.status);
    let qn = crate::checked::solve(&h.problem, &settings(HessianMode::QuasiNewton)).unwrap();
    assert_eq!(qn.status, Status::Converged, "{:?}", qn.status);
    assert!(qn.timings.secant_steps > 0);
    let ex = crate::checked::solve(&h.problem, &settings(HessianMode::Auto)).unwrap();
    assert_eq!(ex.status, Status::Converged, "{:?}", ex.status);
    let d = max_tree_distance(&h.read(qn), &h.read(ex));
    assert!(d <= 1e-6, "trees differ by {d:e} m");
}

/// Irregular corridors (trees jittered by up to 0.3 m across a 6 m row gap). Seed 2 used to
/// end `MaxIterations` after 50 iterations, 4e-4 m from feasible: the line search tried its
/// second-order correction at the full step only, and every shorter trial point left the
/// curved chain's constraints quadratically, so the search settled on `alpha = 1/32`. With
/// the correction at each trial length it converges in 37; the others take 9-15.
#[test]
fn irregular_lifted_300_cell_corridors_at_half_a_degree_converge() {
    for seed in [2, 4, 11] {
        let (obs, p0, pn) = noisy_corridor_with(300, seed, 0.3, HALF_DEGREE, 0.01).unwrap();
        let h = horizontal(&obs, p0, pn, Formulation::Lifted).unwrap();
        let s = crate::checked::solve(&h.problem, &settings(HessianMode::Auto)).unwrap();
        assert_eq!(s.status, Status::Converged, "seed {seed}: {:?}", s.status);
        assert!(
            s.iterations <= 40,
            "seed {seed}: {} iterations",
            s.iterations
        );
    }
}

/// Both formulations at N = 300 on an irregular corridor reach the same trees. The inline
/// formulation's Jacobian costs grow like N^3 (its framing blocks read up to 4N + 3
/// variables): 90 s in the release profile on a 2-core VM, so this test is ignored by
/// default; run it with `cargo test --release --test engine -- --ignored inline_300`.
#[test]
#[ignore = "90 s in the release profile; run with --release --ignored"]
fn inline_300_cell_irregular_corridor_matches_lifted() {
    let (obs, p0, pn) = noisy_corridor_with(300, 2, 0.3, HALF_DEGREE, 0.01).unwrap();
    let mut sols = Vec::new();
    for f in [Formulation::Lifted, Formulation::Inline] {
        let h = horizontal(&obs, p0, pn, f).unwrap();
        let s = crate::checked::solve(&h.problem, &settings(HessianMode::Auto)).unwrap();
        assert_eq!(s.status, Status::Converged, "{f:?}: {:?}", s.status);
        sols.push(h.read(s));
    }
    let d = max_tree_distance(&sols[0], &sols[1]);
    assert!(d <= 1e-5, "trees differ by {d:e} m");
}
