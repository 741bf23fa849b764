//! The reduced 4N+1 path (`solve_reduced`, Appendix A.1) gives the same corrections and trees
//! as the engine's full KKT solve of the same stage-1 corridor built from its model files
//! (`models/stage1_corridor.lsq` lifted, `models/stage1_corridor_inline.lsq` inline), to 1e-8:
//! a noisy regular corridor, and a property test over N, noise, tilt, jitter and rotation.
#![allow(clippy::unwrap_used, missing_docs)]

use olivar::engine;
use olivar::grove::{
    CorridorObs, Formulation, Obs, Point, corridor, corridor_obs_exact, corridor_obs_flat, reduced,
    solve_reduced,
};
use proptest::prelude::*;
use std::f64::consts::PI;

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

/// Rows 6 m apart, trees 4 m apart, right row tilted by `tilt` m per cell, trees jittered by
/// up to `jitter` m, rotated by `rot`; measured with `noise` standard deviations of Gaussian
/// noise (1 mrad angles, 1 cm lengths).
fn case(
    n: usize,
    tilt: f64,
    jitter: f64,
    rot: f64,
    noise: f64,
    seed: u64,
) -> (CorridorObs, Point, Point) {
    let mut rng = Normal(seed);
    let (s, c) = rot.sin_cos();
    let place = |x: f64, y: f64| [3.0 + c * x - s * y, 7.0 + s * x + c * y];
    let mut p = Vec::new();
    let mut q = Vec::new();
    for k in 0..=n {
        let y = 4.0 * k as f64;
        let mut j = || jitter * (2.0 * rng.uniform() - 1.0);
        let (a, b, e, f) = (j(), j(), j(), j());
        p.push(place(a, y + b));
        q.push(place(6.0 + tilt * k as f64 + e, y + f));
    }
    let mut obs = corridor_obs_exact(&p, &q, 1e-6, 1e-4).unwrap();
    let mut jolt = |o: &mut Obs| o.mean += noise * o.var.sqrt() * rng.sample();
    jolt(&mut obs.ell0);
    for c in &mut obs.cells {
        for o in c.quantities_mut() {
            jolt(o);
        }
    }
    (obs, p[0], p[n])
}

/// Largest difference in corrections and in tree positions between the reduced path and the
/// engine's full KKT solution in the given formulation, or `None` when the engine did not
/// report convergence.
fn max_differences(
    obs: &CorridorObs,
    p0: Point,
    pn: Point,
    formulation: Formulation,
) -> Option<(f64, f64)> {
    let reduced = solve_reduced(obs, p0, pn, &reduced::Settings::default()).unwrap();
    assert_eq!(
        reduced.status,
        reduced::Status::Converged,
        "{:?}",
        reduced.status
    );
    let full = corridor::horizontal(obs, p0, pn, formulation)
        .unwrap()
        .solve(&engine::Settings::default())
        .unwrap();
    if !full.solution.converged() {
        return None;
    }
    let a = corridor_obs_flat(&reduced.adjusted);
    let b = corridor_obs_flat(&full.corrected);
    let dx = a
        .iter()
        .zip(&b)
        .fold(0.0f64, |m, (x, y)| m.max((x.mean - y.mean).abs()));
    let dp = reduced
        .p
        .iter()
        .zip(&full.p)
        .chain(reduced.q.iter().zip(&full.q))
        .fold(0.0f64, |m, (x, y)| m.max((x[0] - y[0]).hypot(x[1] - y[1])));
    Some((dx, dp))
}

#[test]
fn regular_noisy_30_cell_corridor_matches_lifted_and_inline() {
    let (obs, p0, pn) = case(30, 0.0, 0.0, 0.5, 1.0, 30);
    for formulation in [Formulation::Lifted, Formulation::Inline] {
        let (dx, dp) = max_differences(&obs, p0, pn, formulation).unwrap();
        assert!(dx < 1e-8, "{formulation:?}: corrections differ by {dx:e}");
        assert!(dp < 1e-8, "{formulation:?}: trees differ by {dp:e} m");
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(32))]
    #[test]
    fn reduced_equals_full_kkt(
        n in 1usize..16,
        tilt in -0.1f64..0.1,
        jitter in 0.0f64..0.5,
        rot in -PI..PI,
        noise in 0.0f64..3.0,
        seed in 0u64..10_000,
    ) {
        let (obs, p0, pn) = case(n, tilt, jitter, rot, noise, seed);
        // Both formulations must converge and agree. (Until session 5 the lifted one ended
        // `Stalled` on a few irregular cases, an infinite step from the reduced KKT form taken
        // for a stall, and was skipped; 400 cases pass since the engine treats it as a
        // breakdown.)
        let mut compared = 0;
        for formulation in [Formulation::Lifted, Formulation::Inline] {
            if let Some((dx, dp)) = max_differences(&obs, p0, pn, formulation) {
                prop_assert!(dx < 1e-8, "{:?}: corrections differ by {:e}", formulation, dx);
                prop_assert!(dp < 1e-8, "{:?}: trees differ by {:e} m", formulation, dp);
                compared += 1;
            }
        }
        prop_assert!(compared == 2, "the engine did not converge in both formulations");
    }
}
