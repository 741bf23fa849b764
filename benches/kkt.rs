//! Corridor horizontal adjustment: the paper's reduced 4N+1 system (dense Newton) against the
//! full KKT system (engine), inline and lifted, for N = 10 ... 3000 cells.
//!
//! `corridor_statistics`: the lifted solve with and without its statistics.
//!
//! Run: `cargo bench --bench kkt -- --warm-up-time 1 --measurement-time 3` (N >= 1000 use
//! their own short warm-up and measurement times, see `LONG`).
//! Variants are skipped where impractical (see `impractical`), each with a `NOT BENCHMARKED`
//! line; `OLIVAR_BENCH_ALL=1` runs them anyway, `OLIVAR_BENCH_ONLY=lifted` (comma-separated)
//! runs only the listed ones.
//!
//! `lifted_1000` is the focused case of issue 14's corridor target: the lifted N = 1000
//! corridor of `olivar bench kkt` (seed 1), in `Flat` sampling. `OLIVAR_BENCH_BREAKDOWN=1`
//! prints its engine timing breakdown (the fastest of 20 solves) before it is measured;
//! `OLIVAR_BENCH_ONLY=lifted_1000` runs it alone.
#![allow(clippy::unwrap_used, missing_docs)]

use criterion::{BenchmarkId, Criterion, SamplingMode, criterion_group, criterion_main};
use olivar::engine;
use olivar::grove::synth::noisy_corridor;
use olivar::grove::{Formulation, corridor, reduced, solve_reduced};
use std::hint::black_box;
use std::time::Duration;

const SIZES: [usize; 6] = [10, 30, 100, 300, 1000, 3000];

/// From this N on, a solve takes seconds (reduced at 1000: 13 s, lifted at 3000: 3-7 s):
/// criterion's minimum of 10 samples of one iteration each (flat sampling), after a short
/// warm-up, is all the bench spends on them.
const LONG: usize = 1000;

/// Whether `OLIVAR_BENCH_ONLY=lifted,reduced` (if set) lists `variant`: only the listed ones
/// are run (and set up), without a note for the others.
fn selected(variant: &str) -> bool {
    std::env::var("OLIVAR_BENCH_ONLY")
        .map_or(true, |only| only.split(',').any(|v| v.trim() == variant))
}

/// Why `variant` is not run at `n`, when it is impractical there (`OLIVAR_BENCH_ALL=1` runs
/// it anyway). Dense reduced: O(N^3) time, `2 (4N+1)^2` doubles; one N = 3000 solve took
/// 12 min (8 Jacobians and LU factorisations of 12001 x 12001) and 2.3 GB on the 2-core VM,
/// so its 10 samples would take two hours. Inline: framing blocks of 4N+3 variables, 17 s
/// (quiet) to 30 s (loaded) per solve at N = 300.
fn impractical(variant: &str, n: usize) -> Option<&'static str> {
    if std::env::var_os("OLIVAR_BENCH_ALL").is_some() {
        return None;
    }
    match variant {
        "reduced" if n > 1000 => Some(
            "one dense solve took 12 min and 2.3 GB at N = 3000 (10 samples: ~2 h); \
             OLIVAR_BENCH_ALL=1 runs it",
        ),
        "inline" if n > 300 => Some(
            "O(N^2) Jacobian entries and a dense block (17-30 s per solve at N = 300); \
             OLIVAR_BENCH_ALL=1 runs it",
        ),
        _ => None,
    }
}

/// Whether to run `variant` at `n`; prints a `NOT BENCHMARKED` line when it is skipped as
/// impractical, so no figure disappears silently.
fn run(variant: &str, n: usize) -> bool {
    if !selected(variant) {
        return false;
    }
    match impractical(variant, n) {
        Some(why) => {
            eprintln!("NOT BENCHMARKED: {variant} N = {n}: {why}");
            false
        }
        None => true,
    }
}

fn corridor_kkt(c: &mut Criterion) {
    let mut group = c.benchmark_group("corridor_horizontal");
    group.sample_size(10);
    for &n in &SIZES {
        if n >= LONG {
            group
                .sampling_mode(SamplingMode::Flat)
                .warm_up_time(Duration::from_millis(500))
                .measurement_time(Duration::from_secs(1));
        }
        let (obs, p0, pn) = noisy_corridor(n, n as u64).unwrap();
        if run("reduced", n) {
            let settings = reduced::Settings::default();
            let check = solve_reduced(&obs, p0, pn, &settings).unwrap();
            assert_eq!(check.status, reduced::Status::Converged, "reduced N = {n}");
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
            if !run(name, n) {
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

/// The lifted corridor's solve with and without its statistics (variance factor, redundancy
/// numbers and w-tests of every measurement; no rank check in either, as in the grove
/// adjustments), N = 300 and 1000: `cargo bench --bench kkt -- corridor_statistics`.
fn corridor_statistics(c: &mut Criterion) {
    let mut group = c.benchmark_group("corridor_statistics");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    for n in [300usize, 1000] {
        let (obs, p0, pn) = noisy_corridor(n, n as u64).unwrap();
        let cp = corridor::horizontal(&obs, p0, pn, Formulation::Lifted).unwrap();
        for (name, statistics) in [("bare", false), ("statistics", true)] {
            let settings = engine::Settings {
                statistics,
                rank_check: false,
                ..engine::Settings::default()
            };
            let check = engine::solve(&cp.problem, &settings).unwrap();
            assert!(check.converged(), "lifted N = {n}: {:?}", check.status);
            group.bench_with_input(BenchmarkId::new(name, n), &n, |b, _| {
                b.iter(|| engine::solve(black_box(&cp.problem), &settings).unwrap())
            });
        }
    }
    group.finish();
}

/// The solve of the focused case: no statistics, no rank check (as in `corridor_kkt`).
fn lifted_settings() -> engine::Settings {
    engine::Settings {
        statistics: false,
        rank_check: false,
        ..engine::Settings::default()
    }
}

/// The engine's timing breakdown of one solve, milliseconds.
fn print_breakdown(label: &str, sol: &engine::Solution) {
    let tm = &sol.timings;
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    println!(
        "{label}: {:?}, {} iterations, {} factorisations, {} symbolic analyses, {} refinement \
         solves; ms: setup {:.2}, symbolic {:.2}, assembly {:.2}, numeric {:.2}, solve {:.2}, \
         line search {:.2}, total {:.2}; dim {}, nnz(K) {}, nnz(L) {}",
        sol.status,
        sol.iterations,
        tm.factorizations,
        tm.symbolic_analyses,
        tm.refinements,
        ms(tm.setup),
        ms(tm.symbolic),
        ms(tm.assembly),
        ms(tm.numeric),
        ms(tm.solve),
        ms(tm.line_search),
        ms(tm.total),
        tm.kkt_dim,
        tm.kkt_nnz,
        tm.factor_nnz,
    );
}

/// The lifted N = 1000 corridor of `olivar bench kkt` (seed 1), alone.
fn lifted_1000(c: &mut Criterion) {
    if !selected("lifted_1000") {
        return;
    }
    let n = 1000;
    let (obs, p0, pn) = noisy_corridor(n, 1).unwrap();
    let cp = corridor::horizontal(&obs, p0, pn, Formulation::Lifted).unwrap();
    let settings = lifted_settings();
    if std::env::var_os("OLIVAR_BENCH_BREAKDOWN").is_some() {
        let best = (0..20)
            .map(|_| engine::solve(&cp.problem, &settings).unwrap())
            .min_by_key(|s| s.timings.total)
            .unwrap();
        print_breakdown("corridor lifted N = 1000 seed 1 (fastest of 20)", &best);
    }
    let check = engine::solve(&cp.problem, &settings).unwrap();
    assert!(check.converged(), "lifted N = 1000: {:?}", check.status);
    let mut group = c.benchmark_group("corridor_lifted");
    group
        .sample_size(20)
        .sampling_mode(SamplingMode::Flat)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    group.bench_function(BenchmarkId::new("lifted", n), |b| {
        b.iter(|| engine::solve(black_box(&cp.problem), &settings).unwrap())
    });
    group.finish();
}

criterion_group!(benches, lifted_1000, corridor_kkt, corridor_statistics);
criterion_main!(benches);
