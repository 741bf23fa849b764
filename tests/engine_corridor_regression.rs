#![allow(clippy::unwrap_used, missing_docs)]
//! Regression: the lifted horizontal corridor (N = 30) made the reduced KKT factorisation
//! break down (a non-finite pivot from the zero free-variable block); the engine must now
//! switch to the augmented full form by itself, for every strategy and formulation.

use olivar::engine::{self, KktStrategy, Settings, Status};
use olivar::grove::corridor::{Formulation, horizontal, vertical};
use olivar::grove::{CorridorObs, Obs, Point, corridor_obs_exact};
use std::f64::consts::PI;

/// SplitMix64 + Box-Muller (the generator of `benches/kkt.rs`).
struct Normal(u64);
impl Normal {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn sample(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        (-2.0 * u1.ln()).sqrt() * (2.0 * PI * self.uniform()).cos()
    }
}

/// The bench's noisy near-regular 6 x 4 m corridor of `n` cells (1 mrad / 1 cm noise).
fn noisy(n: usize) -> (CorridorObs, Point, Point) {
    let mut rng = Normal(n as u64);
    let mut j = || 0.05 * (2.0 * rng.uniform() - 1.0);
    let p: Vec<Point> = (0..=n).map(|k| [j(), 4.0 * k as f64 + j()]).collect();
    let q: Vec<Point> = (0..=n).map(|k| [6.0 + j(), 4.0 * k as f64 + j()]).collect();
    let mut obs = corridor_obs_exact(&p, &q, 1e-6, 1e-4).unwrap();
    let mut jolt = |o: &mut Obs| o.mean += o.var.sqrt() * rng.sample();
    jolt(&mut obs.ell0);
    for c in &mut obs.cells {
        for o in [
            &mut c.alpha,
            &mut c.beta,
            &mut c.gamma,
            &mut c.vartheta,
            &mut c.varsigma,
            &mut c.d1,
            &mut c.d2,
            &mut c.delta,
            &mut c.ell,
        ] {
            jolt(o);
        }
    }
    (obs, p[0], p[n])
}

/// Regression: at N = 300 the regularised LDL^T of the full form was too inaccurate for
/// iterative refinement (it stalled, the LU fallback did not help), the Gauss-Newton steps
/// went wrong near the solution and the solve ended `MaxIterations` with stationarity 1e-2.
/// Refinement now continues with GMRES preconditioned by the factor.
#[test]
fn lifted_noisy_corridor_300_converges() {
    let n = 300;
    let (obs, p0, pn) = noisy(n);
    let h = horizontal(&obs, p0, pn, Formulation::Lifted).unwrap();
    let settings = Settings {
        statistics: false,
        ..Settings::default()
    };
    let s = engine::solve(&h.problem, &settings).unwrap();
    assert_eq!(s.status, Status::Converged, "{:?}", s.status);
    assert!(s.constraint_violation <= 1e-10);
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
            let s = engine::solve(&h.problem, &settings).unwrap();
            assert_eq!(s.status, Status::Converged, "horizontal {f:?} {kkt:?}");
            assert!(s.constraint_violation <= 1e-10);
            let v = vertical(&obs, [p[0], q[0], p[n], q[n]], f).unwrap();
            let s = engine::solve(&v.problem, &settings).unwrap();
            assert!(s.is_optimal(), "vertical {f:?} {kkt:?}: {:?}", s.status);
        }
    }
}
