//! Model language vs hand-coded Rust blocks (stage 1's corridor, `models/stage1_corridor_inline.lsq`
//! lifted by the language, N = 1000), and inline vs lifted build and solve times for
//! N = 10 ... 1000.
//!
//! Run: `cargo bench --bench lang -- --warm-up-time 1 --measurement-time 3`.
//! `LANG_BENCH_INLINE_MAX` (default 300) caps N for the inline formulation.
#![allow(clippy::unwrap_used, missing_docs)]

#[path = "../tests/lang/common.rs"]
mod common;

#[path = "../tests/grove/corridor_oracle.rs"]
mod corridor_oracle;

use std::collections::HashMap;
use std::hint::black_box;
use std::time::Duration;

use common::*;
use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use num_dual::{DualNum, DualSVec64, HyperDual64};
use olivar::engine::{self, Block, HessianMode, KktStrategy, Settings, VarKind};
use olivar::grove;
use olivar::lang::Formulation;
use olivar::model;

fn settings(hessian: HessianMode) -> Settings {
    Settings {
        kkt: KktStrategy::Full,
        hessian,
        statistics: false,
        // The dense rank check after convergence costs seconds at these sizes.
        rank_check: false,
        ..Settings::default()
    }
}

/// The engine's default `HessianMode::Auto` (Gauss-Newton, switching to the exact Hessian on
/// slow contraction, as the lifted N = 1000 corridor needs) when `exact` is allowed, else
/// Gauss-Newton only (exact Hessians of inline blocks, arity ~4N, cost O(N^2) evaluations
/// each). None if the solve does not converge. Prints the status, iterations and timings,
/// and a `NOT BENCHMARKED` line naming the case and its status when it is skipped, so that no
/// figure disappears silently.
fn converging(
    problem: &engine::Problem,
    what: &str,
    exact: bool,
) -> Option<(Settings, &'static str)> {
    let modes = if exact {
        [(HessianMode::Auto, "auto_hessian")]
    } else {
        [(HessianMode::GaussNewton, "gauss_newton")]
    };
    for (h, tag) in modes {
        let t = std::time::Instant::now();
        match engine::solve(problem, &settings(h)) {
            Ok(s) => {
                let per = t.elapsed() / s.iterations.max(1) as u32;
                let tm = &s.timings;
                eprintln!(
                    "{what}: {tag} {:?} after {} iterations, {per:?} per iteration \
                     (assembly {:?}, numeric {:?}, solve {:?}, line search {:?}, total {:?})",
                    s.status,
                    s.iterations,
                    tm.assembly,
                    tm.numeric,
                    tm.solve,
                    tm.line_search,
                    tm.total
                );
                if s.converged() {
                    return Some((settings(h), tag));
                }
                eprintln!(
                    "NOT BENCHMARKED: {what} ({tag}): the solve ended {:?} after {} iterations, \
                     not converged",
                    s.status, s.iterations
                );
            }
            Err(e) => eprintln!("NOT BENCHMARKED: {what} ({tag}): engine error: {e}"),
        }
    }
    None
}

fn case(n: usize) -> (olivar::grove::CorridorObs, [f64; 2], [f64; 2]) {
    let (p, q) = corridor(n, 0.05, 0.4, 7);
    (noisy(&exact(&p, &q), 8), p[0], p[n])
}

fn instance(n: usize, f: Formulation) -> model::Instance {
    let (obs, p0, pn) = case(n);
    let json = stage1_json(&obs, p0, pn, false);
    let src = model_source("stage1_corridor_inline.lsq");
    model::instantiate_files(&src, &json, &HashMap::new(), f).unwrap()
}

// Hand-coded lifted corridor residuals: the same formulas as the model's lifted blocks, with
// the variables in the same slot order (the model's blocks read their variables sorted by
// program index: measured families in declaration order, then lifted hp, hq, p, q).
fn u<D: DualNum<Primitive = f64> + Copy>(a: D) -> (D, D) {
    (a.cos(), a.sin())
}

/// def hp[n], def hq[n], n >= 2: [turn, h_prev, h]
struct HeadingDef;
impl Block for HeadingDef {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        out[0] = x[2] - (x[1] + x[0]);
    }
}
/// def p[n], def q[n], n >= 2: [d, h, x_prev, y_prev, x, y]
struct PositionDef;
impl Block for PositionDef {
    fn residuals(&self) -> usize {
        2
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let (c, s) = u(x[1]);
        out[0] = x[4] - (x[2] + x[0] * c);
        out[1] = x[5] - (x[3] + x[0] * s);
    }
}
/// basic[n], n >= 2: [alpha, beta, gamma_prev, gamma, vartheta_prev, vartheta]
struct Basic;
impl Block for Basic {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        out[0] = x[0] - x[1] + x[3] + x[5] - x[2] - x[4];
    }
}
/// framing[n]: [gamma, ell, hp, px, py, qx, qy]
struct Framing;
impl Block for Framing {
    fn residuals(&self) -> usize {
        2
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let (c, s) = u(x[2] + x[0]);
        out[0] = x[3] - x[1] * c - x[5];
        out[1] = x[4] - x[1] * s - x[6];
    }
}
/// rectification[n], n >= 2: [alpha, gamma_prev, gamma, varsigma, d1, delta, ell]
struct Rectification;
impl Block for Rectification {
    fn residuals(&self) -> usize {
        2
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let (ca, sa) = u(x[0]);
        let (cg, sg) = u(x[0] + x[2]);
        let (cs, ss) = u(x[3] + x[1]);
        out[0] = x[4] * ca - x[6] * cg + x[5] * cs;
        out[1] = x[4] * sa - x[6] * sg + x[5] * ss;
    }
}

fn hand_hess(k: &Hand, x: &[f64]) -> f64 {
    match k {
        Hand::Heading => hess(&HeadingDef, x),
        Hand::Position => hess(&PositionDef, x),
        Hand::Basic => hess(&Basic, x),
        Hand::Framing => hess(&Framing, x),
        Hand::Rectification => hess(&Rectification, x),
    }
}

enum Hand {
    Heading,
    Position,
    Basic,
    Framing,
    Rectification,
}

fn hand_kind(name: &str) -> Option<Hand> {
    let (fam, idx) = name.split_once('[')?;
    let n: usize = idx.trim_end_matches(']').parse().ok()?;
    if n < 2 {
        return None;
    }
    Some(match fam {
        "def hp" | "def hq" => Hand::Heading,
        "def p" | "def q" => Hand::Position,
        "basic" => Hand::Basic,
        "framing" => Hand::Framing,
        "rectification" => Hand::Rectification,
        _ => return None,
    })
}

/// Residuals and full Jacobian of one block with static duals as wide as its arity (as the
/// engine's `eval::jacobian` seeds them, arity <= 8).
#[inline]
fn jac_n<B: Block, const N: usize>(b: &B, x: &[f64], out: &mut [f64; 2 * 9]) -> f64 {
    let mut xd = [DualSVec64::<N>::from_re(0.0); N];
    for (k, v) in x.iter().enumerate() {
        xd[k] = DualSVec64::<N>::from_re(*v).derivative(k);
    }
    let mut o = [DualSVec64::<N>::from_re(0.0); 2];
    let r = b.residuals();
    b.eval(&xd, &mut o[..r]);
    for (i, oi) in o[..r].iter().enumerate() {
        out[i * 9] = oi.re;
        if let Some(v) = &oi.eps.0 {
            for j in 0..N {
                out[i * 9 + 1 + j] = v[j];
            }
        }
    }
    out[0]
}

#[inline]
fn jac<B: Block>(b: &B, x: &[f64], out: &mut [f64; 2 * 9]) -> f64 {
    match x.len() {
        1 => jac_n::<B, 1>(b, x, out),
        2 => jac_n::<B, 2>(b, x, out),
        3 => jac_n::<B, 3>(b, x, out),
        4 => jac_n::<B, 4>(b, x, out),
        5 => jac_n::<B, 5>(b, x, out),
        6 => jac_n::<B, 6>(b, x, out),
        7 => jac_n::<B, 7>(b, x, out),
        _ => jac_n::<B, 8>(b, x, out),
    }
}

/// Sum of all Lagrangian Hessian entries (one hyper-dual evaluation per pair of variables,
/// as the engine's exact-Hessian mode does; multipliers all 1).
#[inline]
fn hess<B: Block>(b: &B, x: &[f64]) -> f64 {
    let k = x.len();
    let r = b.residuals();
    let mut xs = [HyperDual64::from_re(0.0); 8];
    let mut os = [HyperDual64::from_re(0.0); 2];
    let mut s = 0.0;
    for p in 0..k {
        for q in p..k {
            for (j, xj) in xs.iter_mut().enumerate().take(k) {
                let mut d = HyperDual64::from_re(x[j]);
                if j == p {
                    d = d.derivative1();
                }
                if j == q {
                    d = d.derivative2();
                }
                *xj = d;
            }
            b.eval(&xs[..k], &mut os[..r]);
            s += os[..r].iter().map(|o| o.eps1eps2).sum::<f64>();
        }
    }
    s
}

fn lang_vs_hand(c: &mut Criterion) {
    let n = 1000;
    let lang = instance(n, Formulation::Lifted);
    let vals: Vec<f64> = lang
        .problem
        .variables()
        .iter()
        .map(|v| match v.kind {
            VarKind::Measured { obs, .. } => obs,
            VarKind::Free { init } => init,
            VarKind::Fixed { value } => value,
        })
        .collect();
    let lang_inputs: Vec<Vec<f64>> = (0..lang.problem.num_blocks())
        .map(|b| {
            lang.problem
                .block_vars(engine::BlockId(b))
                .unwrap()
                .iter()
                .map(|v| vals[v.0])
                .collect()
        })
        .collect();
    assert!(lang_inputs.iter().all(|x| x.len() <= 8));
    // The blocks with a hand-coded twin (all cells n >= 2), with their input values.
    let set: Vec<(usize, Hand)> = (0..lang.problem.num_blocks())
        .filter_map(|b| {
            hand_kind(lang.problem.block_name(engine::BlockId(b)).unwrap()).map(|h| (b, h))
        })
        .collect();
    assert!(set.len() >= 7 * (n - 1));
    // Both evaluate to the same residuals and derivatives.
    {
        let mut a = [0.0; 18];
        let mut h = [0.0; 18];
        for (b, k) in &set {
            let x = &lang_inputs[*b];
            jac(&lang.blocks[*b], x, &mut a);
            let hb = hand_hess(k, x);
            match k {
                Hand::Heading => jac(&HeadingDef, x, &mut h),
                Hand::Position => jac(&PositionDef, x, &mut h),
                Hand::Basic => jac(&Basic, x, &mut h),
                Hand::Framing => jac(&Framing, x, &mut h),
                Hand::Rectification => jac(&Rectification, x, &mut h),
            };
            for (i, (ai, hi)) in a.iter().zip(&h).enumerate() {
                assert!((ai - hi).abs() < 1e-9, "block {b} entry {i}: {ai} vs {hi}");
            }
            let hl = hess(&lang.blocks[*b], x);
            assert!((hl - hb).abs() < 1e-9, "block {b} Hessian: {hl} vs {hb}");
        }
    }
    let mut g = c.benchmark_group("corridor_lifted_N1000_jacobians");
    g.sample_size(20);
    g.bench_function("model_language", |b| {
        let mut out = [0.0; 18];
        b.iter(|| {
            let mut s = 0.0;
            for (blk, _) in &set {
                s += jac(&lang.blocks[*blk], &lang_inputs[*blk], &mut out);
            }
            black_box(s)
        })
    });
    g.bench_function("hand_coded", |b| {
        let mut out = [0.0; 18];
        b.iter(|| {
            let mut s = 0.0;
            for (blk, k) in &set {
                let x = &lang_inputs[*blk];
                s += match k {
                    Hand::Heading => jac(&HeadingDef, x, &mut out),
                    Hand::Position => jac(&PositionDef, x, &mut out),
                    Hand::Basic => jac(&Basic, x, &mut out),
                    Hand::Framing => jac(&Framing, x, &mut out),
                    Hand::Rectification => jac(&Rectification, x, &mut out),
                };
            }
            black_box(s)
        })
    });
    g.finish();

    let mut g = c.benchmark_group("corridor_lifted_N1000_hessians");
    g.sample_size(10);
    g.bench_function("model_language", |b| {
        b.iter(|| {
            let mut s = 0.0;
            for (blk, _) in &set {
                s += hess(&lang.blocks[*blk], &lang_inputs[*blk]);
            }
            black_box(s)
        })
    });
    g.bench_function("hand_coded", |b| {
        b.iter(|| {
            let mut s = 0.0;
            for (blk, k) in &set {
                s += hand_hess(k, &lang_inputs[*blk]);
            }
            black_box(s)
        })
    });
    g.finish();

    // Whole solves, model language vs the hand-coded corridor blocks of the tests' oracle and
    // the pipeline's corridor (`models/stage1_corridor.lsq`, lifted by hand), the same
    // problem, when the engine solves it.
    let (obs, p0, pn) = case(n);
    let kind = grove::CorridorKind::Horizontal { p0, pn };
    let hand = corridor_oracle::hand_build(&obs, kind, grove::Formulation::Lifted).unwrap();
    let pipeline = grove::corridor::horizontal(&obs, p0, pn, grove::Formulation::Lifted).unwrap();
    let mut g = c.benchmark_group("corridor_lifted_N1000_solve");
    g.sample_size(10);
    for (name, problem) in [
        ("model_language", &lang.problem),
        ("hand_coded", &hand.problem),
        ("pipeline_model", &pipeline.problem),
    ] {
        if let Some((set, tag)) = converging(problem, name, true) {
            g.bench_function(format!("{name}_{tag}"), |b| {
                b.iter(|| black_box(engine::solve(problem, &set).unwrap()))
            });
        }
    }
    g.bench_function("model_language_build", |b| {
        b.iter(|| black_box(instance(n, Formulation::Lifted)))
    });
    g.finish();
}

fn inline_vs_lifted(c: &mut Criterion) {
    let inline_max: usize = std::env::var("LANG_BENCH_INLINE_MAX")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(300);
    let mut g = c.benchmark_group("corridor_solve");
    g.sample_size(10);
    for n in [10usize, 30, 100, 300, 1000] {
        for f in [Formulation::Lifted, Formulation::Inline] {
            if f == Formulation::Inline && n > inline_max {
                eprintln!(
                    "NOT BENCHMARKED: inline N = {n}: above LANG_BENCH_INLINE_MAX = {inline_max}"
                );
                continue;
            }
            let name = if f == Formulation::Lifted {
                "lifted"
            } else {
                "inline"
            };
            let t = std::time::Instant::now();
            let inst = instance(n, f);
            eprintln!("{name} N = {n}: build {:?}", t.elapsed());
            // Exact Hessians of inline blocks (arity ~4N) cost O(N^2) evaluations each.
            let exact = f == Formulation::Lifted;
            if let Some((set, tag)) = converging(&inst.problem, &format!("{name} N = {n}"), exact) {
                g.bench_with_input(BenchmarkId::new(format!("{name}_{tag}"), n), &n, |b, _| {
                    b.iter(|| black_box(engine::solve(&inst.problem, &set).unwrap()))
                });
            }
        }
    }
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    targets = lang_vs_hand, inline_vs_lifted
}
criterion_main!(benches);
