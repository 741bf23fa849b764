#![allow(clippy::unwrap_used, missing_docs)]
//! Regression: the lifted horizontal corridor (N = 30) made the reduced KKT factorisation
//! break down (a non-finite pivot from the zero free-variable block); the engine must now
//! switch to the augmented full form by itself, for every strategy and formulation.

use olivar::engine::{HessianMode, KktStrategy, Settings, Status};
use olivar::grove::corridor::{Formulation, horizontal, vertical};
use olivar::grove::corridor_obs_exact;
use olivar::grove::synth::noisy_corridor;

/// Regression: at N = 300 the regularised LDL^T of the full form was too inaccurate for
/// iterative refinement (it stalled, the LU fallback did not help), the Gauss-Newton steps
/// went wrong near the solution and the solve ended `MaxIterations` with stationarity 1e-2.
/// Refinement now continues with GMRES preconditioned by the factor.
#[test]
fn lifted_noisy_corridor_300_converges() {
    let n = 300;
    let (obs, p0, pn) = noisy_corridor(n, n as u64).unwrap();
    let h = horizontal(&obs, p0, pn, Formulation::Lifted).unwrap();
    let settings = Settings {
        statistics: false,
        ..Settings::default()
    };
    let s = crate::checked::solve(&h.problem, &settings).unwrap();
    assert_eq!(s.status, Status::Converged, "{:?}", s.status);
    assert!(s.constraint_violation <= 1e-10);
}

/// Regression: on a 1000-cell lifted corridor Gauss-Newton converges linearly at ~3 % per
/// step (the alignment constraint's multiplier times the curvature of the rotation over a
/// 6 km chain is close to the weight); `HessianMode::Auto` detects the slow contraction and
/// switches to the exact Hessian, which converges within a few more iterations.
#[test]
fn lifted_noisy_corridor_1000_converges_with_the_auto_hessian() {
    let n = 1000;
    let (obs, p0, pn) = noisy_corridor(n, n as u64).unwrap();
    let h = horizontal(&obs, p0, pn, Formulation::Lifted).unwrap();
    let run = |hessian| {
        let settings = Settings {
            statistics: false,
            hessian,
            max_iterations: 14,
            ..Settings::default()
        };
        crate::checked::solve(&h.problem, &settings).unwrap()
    };
    let auto = run(HessianMode::Auto);
    assert_eq!(auto.status, Status::Converged, "{:?}", auto.status);
    assert!(auto.constraint_violation <= 1e-10);
    assert!(auto.timings.hessian_switch.is_some());
    let gn = run(HessianMode::GaussNewton);
    assert_eq!(gn.status, Status::MaxIterations, "{:?}", gn.status);
}

fn irregular(n: usize) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
    let p = (0..=n)
        .map(|k| {
            let k = k as f64;
            [
                0.1 * (k * 1.3).sin() + 0.02 * k,
                4.0 * k + 0.2 * (k * 0.7).cos(),
            ]
        })
        .collect();
    let q = (0..=n)
        .map(|k| {
            let k = k as f64;
            [
                6.0 + 0.15 * (k * 0.9).cos(),
                4.0 * k + 0.1 * (k * 2.1).sin() + 0.3,
            ]
        })
        .collect();
    (p, q)
}

#[test]
fn lifted_corridors_solve_with_every_kkt_strategy() {
    let n = 30;
    let (p, q) = irregular(n);
    let obs = corridor_obs_exact(&p, &q, 1e-6, 1e-4).unwrap();
    for f in [Formulation::Lifted, Formulation::Inline] {
        for kkt in [KktStrategy::Reduced, KktStrategy::Full, KktStrategy::Auto] {
            let settings = Settings {
                kkt,
                ..Settings::default()
            };
            let h = horizontal(&obs, p[0], p[n], f).unwrap();
            let s = crate::checked::solve(&h.problem, &settings).unwrap();
            assert_eq!(s.status, Status::Converged, "horizontal {f:?} {kkt:?}");
            assert!(s.constraint_violation <= 1e-10);
            let v = vertical(&obs, [p[0], q[0], p[n], q[n]], f).unwrap();
            let s = crate::checked::solve(&v.problem, &settings).unwrap();
            assert!(s.is_optimal(), "vertical {f:?} {kkt:?}: {:?}", s.status);
        }
    }
}
