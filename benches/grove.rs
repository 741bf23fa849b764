//! Whole groves: the paper's two-stage pipeline vs the global adjustment.
//!
//! `cargo bench --bench grove` runs 10 x 30, 100 x 100 and 300 x 300 (both methods; the
//! two-stage method with fixed stage-2 ends, the paper's, and with measured ends,
//! `two-stage-measured`) and the 100 x 100 grove's per-tree covariances with criterion (10
//! samples). With fixed ends the 300 x 300 two-stage method does not finish (a stage-2
//! corridor buckles and ends `MaxIterations`, docs/mapping.md): that case is not timed;
//! `OLIVAR_BENCH_FIXED_300=1` runs it once and prints its error. `OLIVAR_BENCH_HUGE=1`
//! adds one timed run of each method through `adjust` (validation, corner check, statistics,
//! snooping where w-tests exist; covariances for the two-stage method only) on an
//! `OLIVAR_BENCH_SIZE` x `OLIVAR_BENCH_SIZE` grove (default 1000; printed with the peak
//! resident memory), since criterion needs at least 10 samples; `OLIVAR_BENCH_METHOD=global`
//! or `two-stage` runs only that one; `OLIVAR_BENCH_STATISTICS_GB` sets `--statistics-memory`
//! (default 1.6 GB), `OLIVAR_BENCH_STAGE2_ENDS=measured` gives the two-stage method measured
//! stage-2 ends; `OLIVAR_BENCH_MAX_ITERATIONS=K` sets the engine's
//! iteration limit (default 50) and `OLIVAR_BENCH_FEASIBILITY_TOL=T` its feasibility
//! tolerance (default 1e-10 m). `OLIVAR_BENCH_BREAKDOWN=1` adds direct engine solves
//! of the global problem (no statistics) with the engine's timing breakdown and the page
//! faults, at `OLIVAR_BENCH_SIZE` or else at 100 x 100 and 300 x 300: four, alternately with
//! the preconditioner's factorisation split across two threads and not
//! (`Settings::split_factorization`), one (split, unless `OLIVAR_BENCH_NO_SPLIT` is set) at
//! 500 x 500 and above; the floor they compare with is `cargo bench --bench floor`, run
//! beside it.
#![allow(clippy::unwrap_used, missing_docs)]

use std::time::{Duration, Instant};

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use olivar::grove::dead_reckoning::initial_positions;
use olivar::grove::synth::{NoiseModel, jittered_grove, noisy_measurements};
use olivar::grove::{
    AdjustSettings, Method, Stage2Ends, VarianceFloor, adjust, global, grove_engine_settings,
    validate,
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
    for (r, t, two_stage) in [(10, 30, true), (100, 100, true), (300, 300, true)] {
        let grove = jittered_grove(r, t, 6.0, 4.0, 0.2, 1);
        let ms = noisy_measurements(&grove, &NoiseModel::default(), 2).unwrap();
        let corners = grove.corners().unwrap();
        let label = format!("{r}x{t}");
        g.bench_with_input(BenchmarkId::new("global", &label), &ms, |b, ms| {
            b.iter(|| adjust(ms, &corners, &settings(Method::Global)).unwrap())
        });
        if two_stage {
            let fixed = settings(Method::TwoStage);
            if r >= 300 {
                // The paper's fixed ends buckle here: documented, not timed (checked with
                // OLIVAR_BENCH_FIXED_300=1, about as long as a measured-ends solve).
                if std::env::var("OLIVAR_BENCH_FIXED_300").is_err() {
                    println!("grove/two-stage/{label}: not run (fixed ends do not finish)");
                } else {
                    match adjust(&ms, &corners, &fixed) {
                        Err(e) => println!("grove/two-stage/{label}: does not finish: {e}"),
                        Ok(_) => println!("grove/two-stage/{label}: finished (no longer fails)"),
                    }
                }
            } else {
                g.bench_with_input(BenchmarkId::new("two-stage", &label), &ms, |b, ms| {
                    b.iter(|| adjust(ms, &corners, &fixed).unwrap())
                });
            }
            let measured = AdjustSettings {
                stage2_ends: Stage2Ends::Measured,
                ..settings(Method::TwoStage)
            };
            g.bench_with_input(
                BenchmarkId::new("two-stage-measured", &label),
                &ms,
                |b, ms| b.iter(|| adjust(ms, &corners, &measured).unwrap()),
            );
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

/// Peak resident memory of this process so far, GiB (Linux; `None` elsewhere).
fn peak_gib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / (1024.0 * 1024.0))
}

fn huge(n: usize) {
    let t0 = Instant::now();
    let grove = jittered_grove(n, n, 6.0, 4.0, 0.2, 1);
    let ms = noisy_measurements(&grove, &NoiseModel::default(), 2).unwrap();
    let corners = grove.corners().unwrap();
    println!(
        "grove/{n}x{n}: data {:.2} s, peak so far {:.2} GiB",
        t0.elapsed().as_secs_f64(),
        peak_gib().unwrap_or(f64::NAN)
    );
    // Mean and largest position error against the truth, metres.
    let errors = |pos: &mut dyn Iterator<Item = [f64; 2]>| {
        let d: Vec<f64> = grove
            .trees
            .iter()
            .zip(pos)
            .map(|(t, p)| (t.pos[0] - p[0]).hypot(t.pos[1] - p[1]))
            .collect();
        let mean = d.iter().sum::<f64>() / d.len().max(1) as f64;
        (mean, d.iter().copied().fold(0.0, f64::max))
    };
    let only = std::env::var("OLIVAR_BENCH_METHOD").ok();
    for method in [Method::Global, Method::TwoStage] {
        let name = match method {
            Method::Global => "global",
            _ => "two-stage",
        };
        if only.as_deref().is_some_and(|m| m != name) {
            continue;
        }
        // The two-stage method with its default statistics, covariances included (one
        // selected inversion per corridor); the global one without covariances.
        let measured = std::env::var("OLIVAR_BENCH_STAGE2_ENDS").is_ok_and(|v| v == "measured");
        let mut settings = AdjustSettings {
            method,
            covariances: method == Method::TwoStage,
            stage2_ends: if measured {
                Stage2Ends::Measured
            } else {
                Stage2Ends::Fixed
            },
            ..AdjustSettings::default()
        };
        // `OLIVAR_BENCH_STATISTICS_GB`: the selected inversion's memory bound
        // (`--statistics-memory`), default 1.6 GB.
        if let Some(gb) = std::env::var("OLIVAR_BENCH_STATISTICS_GB")
            .ok()
            .and_then(|s| s.parse::<f64>().ok())
        {
            settings.engine.selected_inverse_max_entries = (gb * 1e9 / 16.0) as usize;
        }
        if let Some(k) = std::env::var("OLIVAR_BENCH_MAX_ITERATIONS")
            .ok()
            .and_then(|k| k.parse().ok())
        {
            settings.engine.max_iterations = k;
        }
        if let Some(tol) = std::env::var("OLIVAR_BENCH_FEASIBILITY_TOL")
            .ok()
            .and_then(|t| t.parse().ok())
        {
            settings.engine.feasibility_tol = tol;
        }
        let t = Instant::now();
        let out = match adjust(&ms, &corners, &settings) {
            Ok(out) => out,
            Err(e) => {
                println!("grove/{method:?}/{n}x{n}: does not finish: {e}");
                continue;
            }
        };
        let wall = t.elapsed().as_secs_f64();
        let r = match method {
            Method::Global => out.global,
            _ => out.two_stage,
        }
        .unwrap();
        let (mean, max) = errors(&mut r.map.trees.iter().map(|t| t.pos));
        println!(
            "grove/{:?}/{n}x{n}: adjust {wall:.2} s ({} iterations, variance factor {:.3}, \
             {} w-tests){}, position error mean {mean:.4} m, max {max:.4} m, peak so far \
             {:.2} GiB",
            method,
            r.iterations,
            r.variance_factor,
            r.w_tested,
            if method == Method::TwoStage && measured {
                ", measured stage-2 ends"
            } else {
                ""
            },
            peak_gib().unwrap_or(f64::NAN)
        );
        for why in &r.not_computed {
            println!("  {why}");
        }
    }
}

/// Minor and major page faults of this process so far (Linux; zeros elsewhere).
fn page_faults() -> (u64, u64) {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return (0, 0);
    };
    // Fields after the parenthesised command name: state is field 3, minflt 10, majflt 12.
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<u64> = rest
        .split_whitespace()
        .map(|v| v.parse().unwrap_or(0))
        .collect();
    (
        f.get(7).copied().unwrap_or(0),
        f.get(9).copied().unwrap_or(0),
    )
}

/// Direct engine solves of the `n x n` global problem (no statistics) with the engine's
/// timing breakdown, the page faults and the peak memory.
fn breakdown(n: usize) {
    let grove = jittered_grove(n, n, 6.0, 4.0, 0.2, 1);
    let mut ms = noisy_measurements(&grove, &NoiseModel::default(), 2).unwrap();
    let corners = grove.corners().unwrap();
    // As `adjust` does: variance floors (unfloored sample variances of a few samples can be
    // tiny, which changes the problem's conditioning and the solver's path).
    validate(&mut ms, &VarianceFloor::default()).unwrap();
    let t1 = Instant::now();
    let init = initial_positions(&ms, &corners);
    let gp = global::build(&ms, &corners, &init).unwrap();
    let t_build = t1.elapsed();
    // Four runs alternating split and whole factorisations (the first two warm the
    // allocator) unless the grove is huge.
    let runs = if n >= 500 { 1 } else { 4 };
    for run in 0..runs {
        let settings = olivar::engine::Settings {
            statistics: false,
            split_factorization: run % 2 == 0
                && std::env::var_os("OLIVAR_BENCH_NO_SPLIT").is_none(),
            ..grove_engine_settings()
        };
        let (min0, maj0) = page_faults();
        let t2 = Instant::now();
        let sol = gp.solve(&settings).unwrap();
        let wall = t2.elapsed().as_secs_f64();
        let (min1, maj1) = page_faults();
        let tm = &sol.timings;
        let ms_of = |d: Duration| d.as_secs_f64() * 1e3;
        println!(
            "grove/global/{n}x{n} engine (run {run}): build {:.3} s, solve {wall:.3} s ({:?}, \
             {} iterations, {} factorisations ({} single precision, {} split), {} stale steps, \
             {} refinement/CG solves), page faults {} minor / {} major, peak so far {:.2} GiB",
            t_build.as_secs_f64(),
            sol.status,
            sol.iterations,
            tm.factorizations,
            tm.single_factorizations,
            tm.split_factorizations,
            tm.stale_steps,
            tm.refinements,
            min1 - min0,
            maj1 - maj0,
            peak_gib().unwrap_or(f64::NAN)
        );
        println!(
            "  ms: setup {:.1}, symbolic {:.1}, assembly {:.1}, numeric {:.1}, solve {:.1}, \
             line search {:.1}, statistics {:.1}, total {:.1}; dim {}, nnz(S) {}, nnz(L) {}, \
             condition {:.2e}",
            ms_of(tm.setup),
            ms_of(tm.symbolic),
            ms_of(tm.assembly),
            ms_of(tm.numeric),
            ms_of(tm.solve),
            ms_of(tm.line_search),
            ms_of(tm.statistics),
            ms_of(tm.total),
            tm.kkt_dim,
            tm.kkt_nnz,
            tm.factor_nnz,
            tm.normal_condition.unwrap_or(f64::NAN)
        );
        if run + 1 == runs {
            let est = gp.estimate(&sol, false);
            let err = grove
                .trees
                .iter()
                .zip(&est.pos)
                .map(|(t, p)| (t.pos[0] - p[0]).hypot(t.pos[1] - p[1]))
                .fold(0.0, f64::max);
            println!("  max position error {err:.4} m");
        }
    }
}

/// `olivar adjust` as the CLI runs it (global method, default statistics: w-tests,
/// redundancy numbers, per-tree covariances, data snooping) against the bare solve
/// (`--no-statistics`: positions only), on the same clean groves.
fn adjust_statistics(c: &mut Criterion) {
    let mut g = c.benchmark_group("adjust_statistics");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    // Global 100 x 100 and 300 x 300; two-stage 3 x 300 (two 300-cell stage-2 corridors)
    // and 100 x 100.
    for (method, r, t) in [
        (Method::Global, 100usize, 100usize),
        (Method::Global, 300, 300),
        (Method::TwoStage, 3, 300),
        (Method::TwoStage, 100, 100),
    ] {
        let grove = jittered_grove(r, t, 6.0, 4.0, 0.2, 1);
        let ms = noisy_measurements(&grove, &NoiseModel::default(), 2).unwrap();
        let corners = grove.corners().unwrap();
        let (name, default) = match method {
            Method::Global => ("", AdjustSettings::default()),
            _ => (
                "two-stage ",
                AdjustSettings {
                    method,
                    ..AdjustSettings::default()
                },
            ),
        };
        let label = format!("{name}{r}x{t}");
        g.bench_with_input(BenchmarkId::new("bare", &label), &ms, |b, ms| {
            b.iter(|| adjust(ms, &corners, &settings(method)).unwrap())
        });
        g.bench_with_input(BenchmarkId::new("default", &label), &ms, |b, ms| {
            b.iter(|| adjust(ms, &corners, &default).unwrap())
        });
    }
    g.finish();
}

fn maybe_huge(_: &mut Criterion) {
    let size = std::env::var("OLIVAR_BENCH_SIZE")
        .ok()
        .and_then(|s| s.parse().ok());
    if std::env::var("OLIVAR_BENCH_BREAKDOWN").is_ok() {
        // Without a size: the criterion sizes.
        let sizes = size.map_or(vec![100, 300], |n| vec![n]);
        for n in sizes {
            breakdown(n);
        }
    }
    if std::env::var("OLIVAR_BENCH_HUGE").is_ok() {
        huge(size.unwrap_or(1000));
    }
}

criterion_group!(
    benches,
    groves,
    tree_covariances,
    adjust_statistics,
    maybe_huge
);
criterion_main!(benches);
