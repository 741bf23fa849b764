//! Corridor horizontal adjustment: the paper's reduced 4N+1 system (dense Newton) against the
//! full KKT system (engine), inline and lifted, for N = 10 ... 3000 cells.
//!
//! Run: `cargo bench --bench kkt -- --warm-up-time 1 --measurement-time 3`.
//! Variants are skipped where impractical (see `limit`); `OLIVAR_BENCH_ALL=1` runs them anyway,
//! `OLIVAR_BENCH_ONLY=lifted` (comma-separated) runs only the listed ones.
#![allow(clippy::unwrap_used, missing_docs)]

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use olivar::engine;
use olivar::grove::synth::noisy_corridor;
use olivar::grove::{Formulation, ReducedSettings, ReducedStatus, corridor, solve_reduced};
use std::hint::black_box;

const SIZES: [usize; 6] = [10, 30, 100, 300, 1000, 3000];

/// Largest N run per variant (dense reduced: O(N^3) time, (4N+1)^2 doubles of memory).
/// `OLIVAR_BENCH_ONLY=lifted,reduced` runs (and sets up) only the listed variants.
fn limit(variant: &str) -> usize {
    if let Ok(only) = std::env::var("OLIVAR_BENCH_ONLY")
        && !only.split(',').any(|v| v.trim() == variant)
    {
        return 0;
    }
    if std::env::var_os("OLIVAR_BENCH_ALL").is_some() {
        return usize::MAX;
    }
    match variant {
        "reduced" => 300,
        "inline" => 300,
        _ => usize::MAX,
    }
}

fn corridor_kkt(c: &mut Criterion) {
    let mut group = c.benchmark_group("corridor_horizontal");
    group.sample_size(10);
    for &n in &SIZES {
        let (obs, p0, pn) = noisy_corridor(n, n as u64).unwrap();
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
                // The solve only: no statistics and no rank check (on a 30-cell lifted
                // corridor the dense rank check alone took 42 ms of 46).
                let settings = engine::Settings {
                    statistics: false,
                    rank_check: false,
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
