//! Corridor horizontal adjustment: the paper's reduced 4N+1 system (dense Newton) against the
//! full KKT system (engine), inline and lifted, for N = 10 ... 3000 cells.
//!
//! Run: `cargo bench --bench kkt -- --warm-up-time 1 --measurement-time 3`.
//! Variants are skipped where impractical (see `SKIP`); `OLIVAR_BENCH_ALL=1` runs them anyway.
#![allow(clippy::unwrap_used, missing_docs)]

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use olivar::engine;
use olivar::grove::{
    CorridorObs, Formulation, Obs, Point, ReducedSettings, ReducedStatus, corridor,
    corridor_obs_exact, solve_reduced,
};
use std::f64::consts::PI;
use std::hint::black_box;

const SIZES: [usize; 6] = [10, 30, 100, 300, 1000, 3000];

/// Largest N run per variant (dense reduced: O(N^3) time, (4N+1)^2 doubles of memory).
fn limit(variant: &str) -> usize {
    if std::env::var_os("OLIVAR_BENCH_ALL").is_some() {
        return usize::MAX;
    }
    match variant {
        "reduced" => 300,
        "inline" => 300,
        _ => usize::MAX,
    }
}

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

/// A near-regular 6 x 4 m corridor (trees jittered by 5 cm) measured with 1 mrad / 1 cm noise.
fn corridor(n: usize) -> (CorridorObs, Point, Point) {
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

fn corridor_kkt(c: &mut Criterion) {
    let mut group = c.benchmark_group("corridor_horizontal");
    group.sample_size(10);
    for &n in &SIZES {
        let (obs, p0, pn) = corridor(n);
        if n <= limit("reduced") {
            let settings = ReducedSettings::default();
            let check = solve_reduced(&obs, p0, pn, &settings).unwrap();
            assert_eq!(check.status, ReducedStatus::Converged, "reduced N = {n}");
            group.bench_with_input(BenchmarkId::new("reduced", n), &n, |b, _| {
                b.iter(|| solve_reduced(black_box(&obs), p0, pn, &settings).unwrap())
            });
        }
        // Full KKT: the problem is built once; the timed part is the engine's solve (without
        // adjustment statistics, which the reduced path does not compute either). The engine's
        // default KKT strategy is tried first, then the full (unreduced) system; a variant the
        // engine cannot solve is skipped with a note (recorded in the README).
        for (name, formulation) in [
            ("lifted", Formulation::Lifted),
            ("inline", Formulation::Inline),
        ] {
            if n > limit(name) {
                continue;
            }
            let cp = corridor::horizontal(&obs, p0, pn, formulation).unwrap();
            let strategies = [engine::KktStrategy::Auto, engine::KktStrategy::Full];
            let settings = strategies.iter().find_map(|&kkt| {
                let settings = engine::Settings {
                    statistics: false,
                    kkt,
                    ..engine::Settings::default()
                };
                match engine::solve(&cp.problem, &settings) {
                    Ok(s) if s.converged() => Some(settings),
                    Ok(s) => {
                        eprintln!("note: {name} N = {n} ({kkt:?}): {:?}", s.status);
                        None
                    }
                    Err(e) => {
                        eprintln!("note: {name} N = {n} ({kkt:?}): {e}");
                        None
                    }
                }
            });
            let Some(settings) = settings else {
                eprintln!("note: {name} N = {n} skipped: the engine did not converge");
                continue;
            };
            group.bench_with_input(BenchmarkId::new(name, n), &n, |b, _| {
                b.iter(|| engine::solve(black_box(&cp.problem), &settings).unwrap())
            });
        }
    }
    group.finish();
}

criterion_group!(benches, corridor_kkt);
criterion_main!(benches);
