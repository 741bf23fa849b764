//! Whole groves: the paper's two-stage pipeline vs the global adjustment.
//!
//! `cargo bench --bench grove` runs 10 x 30 and 100 x 100 (both methods) and the 100 x 100
//! grove's per-tree covariances with criterion (10 samples). `OLIVAR_BENCH_HUGE=1` adds one
//! timed run of the global adjustment of an `OLIVAR_BENCH_SIZE` x `OLIVAR_BENCH_SIZE` grove
//! (default 1000; printed, with the engine's timing breakdown), since criterion needs at
//! least 10 samples.
#![allow(clippy::unwrap_used, missing_docs)]

use std::time::{Duration, Instant};

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use olivar::grove::synth::{NoiseModel, initial_positions, jittered_grove, noisy_measurements};
use olivar::grove::{
    AdjustSettings, Method, VarianceFloor, adjust, global, grove_engine_settings, validate,
};

/// Adjustment only: no covariances, no statistics (redundancy numbers and w-tests cost one
/// KKT solve per measurement; measured separately below).
fn settings(method: Method) -> AdjustSettings {
    let mut s = AdjustSettings {
        method,
        covariances: false,
        ..AdjustSettings::default()
    };
    s.engine.statistics = false;
    s
}

fn groves(c: &mut Criterion) {
    let mut g = c.benchmark_group("grove");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    for (r, t, two_stage) in [(10, 30, true), (100, 100, true)] {
        let grove = jittered_grove(r, t, 6.0, 4.0, 0.2, 1);
        let ms = noisy_measurements(&grove, &NoiseModel::default(), 2).unwrap();
        let corners = grove.corners().unwrap();
        let label = format!("{r}x{t}");
        g.bench_with_input(BenchmarkId::new("global", &label), &ms, |b, ms| {
            b.iter(|| adjust(ms, &corners, &settings(Method::Global)).unwrap())
        });
        if two_stage {
            g.bench_with_input(BenchmarkId::new("two-stage", &label), &ms, |b, ms| {
                b.iter(|| adjust(ms, &corners, &settings(Method::TwoStage)).unwrap())
            });
        }
    }
    // Statistics (w-tests) and per-tree covariances on the paper's grove, global method.
    let grove = jittered_grove(10, 30, 6.0, 4.0, 0.2, 1);
    let ms = noisy_measurements(&grove, &NoiseModel::default(), 2).unwrap();
    let corners = grove.corners().unwrap();
    g.bench_function("global+statistics+covariances/10x30", |b| {
        b.iter(|| {
            adjust(
                &ms,
                &corners,
                &AdjustSettings {
                    covariances: true,
                    snooping_rounds: 0,
                    ..AdjustSettings::default()
                },
            )
            .unwrap()
        })
    });
    g.finish();
}

/// Per-tree covariances of the 100 x 100 global adjustment (every non-corner tree's `(x, y)`):
/// `Solution::covariances` (selected inversion of the normal matrix's factor) against
/// `Solution::covariance` one tree at a time (two triangular solves per tree) on 64 trees.
fn tree_covariances(c: &mut Criterion) {
    let grove = jittered_grove(100, 100, 6.0, 4.0, 0.2, 1);
    let mut ms = noisy_measurements(&grove, &NoiseModel::default(), 2).unwrap();
    let corners = grove.corners().unwrap();
    validate(&mut ms, &VarianceFloor::default()).unwrap();
    let init = initial_positions(&ms, &corners);
    let gp = global::build(&ms, &corners, &init).unwrap();
    let settings = olivar::engine::Settings {
        statistics: false,
        ..grove_engine_settings()
    };
    let sol = gp.solve(&settings).unwrap();
    let sets: Vec<Vec<olivar::engine::VarId>> = gp
        .tree_vars
        .iter()
        .filter(|v| {
            matches!(
                gp.problem.variables()[v[0].0].kind,
                olivar::engine::VarKind::Free { .. }
            )
        })
        .map(|v| v.to_vec())
        .collect();
    // The first query refactors the last (modified-Newton) factor; keep that out of the loop.
    sol.covariances(&sets[..1]).unwrap();
    let mut g = c.benchmark_group("tree_covariances");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    g.bench_function("selected_inversion/100x100/all_9996", |b| {
        b.iter(|| sol.covariances(&sets).unwrap())
    });
    g.bench_function("one_at_a_time/100x100/64_trees", |b| {
        b.iter(|| {
            for set in &sets[..64] {
                sol.covariance(set).unwrap();
            }
        })
    });
    g.finish();
}

fn huge() {
    let n = std::env::var("OLIVAR_BENCH_SIZE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1000usize);
    let t0 = Instant::now();
    let grove = jittered_grove(n, n, 6.0, 4.0, 0.2, 1);
    let mut ms = noisy_measurements(&grove, &NoiseModel::default(), 2).unwrap();
    let corners = grove.corners().unwrap();
    // As `adjust` does: variance floors (unfloored sample variances of a few samples can be
    // tiny, which changes the problem's conditioning and the solver's path).
    validate(&mut ms, &VarianceFloor::default()).unwrap();
    let t_data = t0.elapsed();
    let t1 = Instant::now();
    let init = initial_positions(&ms, &corners);
    let gp = global::build(&ms, &corners, &init).unwrap();
    let t_build = t1.elapsed();
    let t2 = Instant::now();
    let sol = gp.solve(&grove_engine_settings()).unwrap();
    let t_solve = t2.elapsed();
    println!(
        "grove/global/{n}x{n}: data {:.2} s, build {:.2} s, solve {:.2} s ({:?}, {} iterations)",
        t_data.as_secs_f64(),
        t_build.as_secs_f64(),
        t_solve.as_secs_f64(),
        sol.status,
        sol.iterations
    );
    println!("  engine timings: {:?}", sol.timings);
    let est = gp.estimate(&sol, false);
    let err = grove
        .trees
        .iter()
        .zip(&est.pos)
        .map(|(t, p)| (t.pos[0] - p[0]).hypot(t.pos[1] - p[1]))
        .fold(0.0, f64::max);
    println!("  max position error {err:.4} m");
}

fn maybe_huge(_: &mut Criterion) {
    if std::env::var("OLIVAR_BENCH_HUGE").is_ok() {
        huge();
    }
}

criterion_group!(benches, groves, tree_covariances, maybe_huge);
criterion_main!(benches);
