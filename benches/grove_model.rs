//! The whole-grove problem from `models/grove.lsq` (the model path, the default) against the
//! hand-coded blocks of the tests' oracle (`tests/grove/oracle.rs`), in one run: build time and
//! whole `adjust` time (`grove::adjust` with the oracle as its `global_builder`).
//!
//! `cargo bench --bench grove_model` runs criterion at 30 x 30 and 100 x 100 (10 samples;
//! `OLIVAR_BENCH_BIG=1` adds 300 x 300). Peak memory needs one process per path:
//! `OLIVAR_BENCH_ONE=hand|model OLIVAR_BENCH_SIZE=N cargo bench --bench grove_model` skips
//! criterion and prints one timed build and one `adjust` of that path with the process's
//! peak resident memory. `OLIVAR_BENCH_ONE=write OLIVAR_BENCH_SIZE=N OLIVAR_BENCH_DIR=D`
//! writes the grove's measurement set and corners (`D/measurements.json`, `D/corners.json`)
//! for timing `olivar adjust` itself (`/usr/bin/time -v`).
//!
//! The group `two_stage_model` times the two-stage method (`Method::TwoStage`, stage-1 KKT
//! solver) with its corridors from `models/stage1_corridor.lsq` and `models/stage2_corridor.lsq`
//! (the default) against the hand-coded corridor blocks of `tests/grove/corridor_oracle.rs`
//! (`AdjustSettings::corridor_builder`), at 10 x 30, 30 x 30 and 100 x 100 trees.
//!
//! The group `generic_order` solves the problem `olivar solve --model models/grove.lsq` builds
//! (the general instantiation) with the grid dissection it suggests and with that order
//! cleared (the engine's own), at `OLIVAR_BENCH_ORDER_SIZE` x `OLIVAR_BENCH_ORDER_SIZE` trees
//! (default 100).
#![allow(clippy::unwrap_used, missing_docs)]

use std::time::{Duration, Instant};

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use olivar::grove::dead_reckoning::initial_positions;
use olivar::grove::global::{MEASUREMENT_REACH, grid_dissection};
use olivar::grove::model_path::{self, GroveModel};
use olivar::grove::synth::{NoiseModel, jittered_grove, noisy_measurements};
use olivar::grove::{AdjustSettings, GlobalBuilder, MeasurementSet, Method, adjust};

#[path = "../tests/grove/oracle.rs"]
mod oracle;

#[path = "../tests/grove/corridor_oracle.rs"]
mod corridor_oracle;

/// Adjustment only, as `benches/grove.rs`: no covariances, no statistics.
/// `model` `None`: the hand-coded oracle's problem.
fn settings(model: Option<GroveModel>) -> AdjustSettings {
    let hand = model.is_none().then_some(GlobalBuilder(oracle::hand_build));
    let mut s = AdjustSettings {
        covariances: false,
        model,
        global_builder: hand,
        ..AdjustSettings::default()
    };
    s.engine.statistics = false;
    s
}

/// The two-stage method alone with its corridors from the models (`hand` false) or from the
/// hand-coded oracle; adjustment only, as [`settings`].
fn two_stage_settings(hand: bool) -> AdjustSettings {
    let mut s = AdjustSettings {
        method: Method::TwoStage,
        covariances: false,
        corridor_builder: hand.then(corridor_oracle::hand_builder),
        ..AdjustSettings::default()
    };
    s.engine.statistics = false;
    s
}

fn two_stage(c: &mut Criterion) {
    if std::env::var("OLIVAR_BENCH_ONE").is_ok() {
        return;
    }
    let mut g = c.benchmark_group("two_stage_model");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    for (rows, trees) in [(10, 30), (30, 30), (100, 100)] {
        let grove = jittered_grove(rows, trees, 6.0, 4.0, 0.2, 1);
        let ms = noisy_measurements(&grove, &NoiseModel::default(), 2).unwrap();
        let corners = grove.corners().unwrap();
        let label = format!("{rows}x{trees}");
        for (name, hand) in [("hand", true), ("model", false)] {
            let settings = two_stage_settings(hand);
            g.bench_with_input(BenchmarkId::new(name, &label), &ms, |b, ms| {
                b.iter(|| adjust(ms, &corners, &settings).unwrap())
            });
        }
    }
    g.finish();
}

/// `olivar solve --model models/grove.lsq --no-statistics` on an `n x n` grove (engine
/// defaults, statistics off): the general instantiation (`model::instantiate`, lifted, what
/// `olivar solve` runs on the model's data), which suggests the grid dissection for the tree
/// family `x` (`grid`; asserted equal to `grove::global::grid_dissection` with
/// `MEASUREMENT_REACH`), against the same problem with that order cleared, so that the engine
/// orders it itself (`engine`: AMD below 20 000 free variables, METIS above). Prints the
/// normal factor's nonzeros of each; criterion times the solves with and without the rank
/// check.
fn generic_order(c: &mut Criterion) {
    if std::env::var("OLIVAR_BENCH_ONE").is_ok() {
        return;
    }
    let n = std::env::var("OLIVAR_BENCH_ORDER_SIZE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(100usize);
    let (mut ms, corners) = data(n);
    olivar::grove::validate(&mut ms, &olivar::grove::VarianceFloor::default()).unwrap();
    let init = initial_positions(&ms, &corners);
    let model = GroveModel::shipped().unwrap();
    let inputs = model_path::grove_inputs(&ms, &corners, &init).unwrap();
    let t = Instant::now();
    let generic =
        olivar::model::instantiate(model.checked(), &inputs, olivar::lang::Formulation::Lifted)
            .unwrap()
            .problem;
    eprintln!(
        "generic_order/{n}x{n}: general instantiation {:?}",
        t.elapsed()
    );
    let grid = generic;
    let by_name: std::collections::HashMap<&str, olivar::engine::VarId> = grid
        .variables()
        .iter()
        .enumerate()
        .map(|(i, v)| (v.name.as_str(), olivar::engine::VarId(i)))
        .collect();
    let order: Vec<olivar::engine::VarId> = grid_dissection(n, n, MEASUREMENT_REACH)
        .into_iter()
        .flat_map(|site| {
            let (r, k) = (site / n, site % n);
            // The held corners are no variables of the general instantiation.
            ["x", "y"].map(|c| by_name.get(format!("x[{r}, {k}].{c}").as_str()).copied())
        })
        .flatten()
        .collect();
    assert_eq!(order.len(), 2 * (n * n - 4), "tree variables by name");
    assert_eq!(grid.elimination_order(), Some(order.as_slice()));
    drop(by_name);
    let mut generic = grid.clone();
    generic.clear_elimination_order();
    let settings = olivar::engine::Settings {
        statistics: false,
        ..olivar::engine::Settings::default()
    };
    let bare = olivar::engine::Settings {
        rank_check: false,
        ..settings.clone()
    };
    let mut g = c.benchmark_group("generic_order");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(5));
    let label = format!("{n}x{n}");
    for (name, problem) in [("engine", &generic), ("grid", &grid)] {
        let sol = olivar::engine::solve(problem, &settings).unwrap();
        assert!(sol.converged(), "{name}: {:?}", sol.status);
        let tm = &sol.timings;
        eprintln!(
            "generic_order/{name}/{label}: {} iterations, KKT dim {} nnz {}, factor nnz {}; \
             setup {:?}, assembly {:?}, symbolic {:?}, numeric {:?}, solve {:?}, \
             line search {:?}, statistics (the rank check) {:?}, total {:?}",
            sol.iterations,
            tm.kkt_dim,
            tm.kkt_nnz,
            tm.factor_nnz,
            tm.setup,
            tm.assembly,
            tm.symbolic,
            tm.numeric,
            tm.solve,
            tm.line_search,
            tm.statistics,
            tm.total
        );
        // Criterion only up to 100 x 100 (a solve of 300 x 300 takes half a minute), with and
        // without the rank check (on in `olivar solve`, off in the grove path).
        if n <= 100 {
            g.bench_with_input(BenchmarkId::new(name, &label), problem, |b, p| {
                b.iter(|| olivar::engine::solve(p, &settings).unwrap())
            });
            g.bench_with_input(
                BenchmarkId::new(format!("{name}/no_rank_check"), &label),
                problem,
                |b, p| b.iter(|| olivar::engine::solve(p, &bare).unwrap()),
            );
        }
    }
    g.finish();
}

fn data(n: usize) -> (MeasurementSet, olivar::grove::CornerTrees) {
    let grove = jittered_grove(n, n, 6.0, 4.0, 0.2, 1);
    let ms = noisy_measurements(&grove, &NoiseModel::default(), 2).unwrap();
    (ms, grove.corners().unwrap())
}

fn paths(c: &mut Criterion) {
    if std::env::var("OLIVAR_BENCH_ONE").is_ok() {
        return;
    }
    let model = GroveModel::shipped().unwrap();
    let mut g = c.benchmark_group("grove_model");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    let sizes: &[usize] = if std::env::var("OLIVAR_BENCH_BIG").is_ok() {
        &[30, 100, 300]
    } else {
        &[30, 100]
    };
    for &n in sizes {
        let (ms, corners) = data(n);
        let init = initial_positions(&ms, &corners);
        let label = format!("{n}x{n}");
        g.bench_with_input(BenchmarkId::new("build/hand", &label), &ms, |b, ms| {
            b.iter(|| oracle::hand_build(ms, &corners, &init).unwrap())
        });
        g.bench_with_input(BenchmarkId::new("build/model", &label), &ms, |b, ms| {
            b.iter(|| model_path::build(model.checked(), ms, &corners, &init).unwrap())
        });
        g.bench_with_input(BenchmarkId::new("adjust/hand", &label), &ms, |b, ms| {
            b.iter(|| adjust(ms, &corners, &settings(None)).unwrap())
        });
        g.bench_with_input(BenchmarkId::new("adjust/model", &label), &ms, |b, ms| {
            b.iter(|| adjust(ms, &corners, &settings(Some(model.clone()))).unwrap())
        });
    }
    g.finish();
}

/// Peak resident memory of this process so far, GiB (Linux; `None` elsewhere).
fn peak_gib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / (1024.0 * 1024.0))
}

fn one(_: &mut Criterion) {
    let Ok(which) = std::env::var("OLIVAR_BENCH_ONE") else {
        return;
    };
    let n = std::env::var("OLIVAR_BENCH_SIZE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(100usize);
    let (ms, corners) = data(n);
    if which == "write" {
        let dir = std::path::PathBuf::from(std::env::var("OLIVAR_BENCH_DIR").unwrap());
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("measurements.json"), ms.to_json().unwrap()).unwrap();
        std::fs::write(
            dir.join("corners.json"),
            serde_json::to_string(&corners).unwrap(),
        )
        .unwrap();
        println!("wrote {n} x {n} grove data to {}", dir.display());
        return;
    }
    let model = (which == "model").then(|| GroveModel::shipped().unwrap());
    let before = peak_gib().unwrap_or(f64::NAN);
    let init = initial_positions(&ms, &corners);
    let t = Instant::now();
    let gp = match &model {
        Some(m) => model_path::build(m.checked(), &ms, &corners, &init).unwrap(),
        None => oracle::hand_build(&ms, &corners, &init).unwrap(),
    };
    let build_s = t.elapsed().as_secs_f64();
    let after_build = peak_gib().unwrap_or(f64::NAN);
    drop(gp);
    let t = Instant::now();
    let out = adjust(&ms, &corners, &settings(model)).unwrap();
    let adjust_s = t.elapsed().as_secs_f64();
    println!(
        "grove_model/{which}/{n}x{n}: build {build_s:.3} s (peak {after_build:.3} GiB), adjust {adjust_s:.3} s \
         ({} iterations), peak {:.3} GiB (data alone {before:.3} GiB)",
        out.global.map_or(0, |g| g.iterations),
        peak_gib().unwrap_or(f64::NAN)
    );
}

criterion_group!(benches, paths, two_stage, generic_order, one);
criterion_main!(benches);
