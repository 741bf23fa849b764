//! On exact geometry (noise-free measurements of a true corridor, regular and irregular),
//! every constraint of the production corridor models (`models/stage1_corridor*.lsq`,
//! `models/stage2_corridor*.lsq`) holds to 1e-12 at the observations, in both formulations.
#![allow(clippy::unwrap_used, missing_docs)]

use std::collections::HashMap;

use crate::common::*;
use olivar::engine::{BlockId, VarKind};
use olivar::lang::Formulation;
use olivar::model::{self, Instance};

fn max_residual(inst: &Instance) -> (f64, String) {
    let x: Vec<f64> = inst
        .problem
        .variables()
        .iter()
        .map(|v| match v.kind {
            VarKind::Measured { obs, .. } => obs,
            VarKind::Free { init } => init,
            VarKind::Fixed { value } => value,
        })
        .collect();
    let mut worst = (0.0f64, String::new());
    for b in 0..inst.problem.num_blocks() {
        let r = inst.problem.eval_block(BlockId(b), &x).unwrap();
        for v in r {
            assert!(v.is_finite());
            if v.abs() >= worst.0 {
                worst = (v.abs(), inst.problem.block_name(BlockId(b)).unwrap().into());
            }
        }
    }
    worst
}

fn check(model: &str, json: &str, expected_rows: usize) {
    let src = model_source(model);
    for f in [Formulation::Inline, Formulation::Lifted] {
        let inst = model::instantiate_files(&src, json, &HashMap::new(), f).unwrap();
        if f == Formulation::Inline {
            assert_eq!(inst.problem.num_constraints(), expected_rows, "{model}");
        }
        let (r, at) = max_residual(&inst);
        assert!(r < 1e-12, "{model} {f:?}: residual {r:e} at {at}");
    }
}

#[test]
fn stage1_corridor_constraints_vanish_on_exact_geometry() {
    for (n, jitter, seed) in [
        (1, 0.0, 1),
        (5, 0.0, 2),
        (30, 0.0, 3),
        (12, 0.4, 4),
        (30, 0.3, 5),
    ] {
        let (p, q) = corridor(n, jitter, 0.7, seed);
        let obs = exact(&p, &q);
        // The paper's form: 5N + 2 constraint rows (basic N, rectification 2N, framing 2N,
        // alignment 2) over 9N + 1 measured quantities and the gauge.
        check(
            "stage1_corridor_inline.lsq",
            &stage1_json(&obs, p[0], p[n], false),
            5 * n + 2,
        );
        // What the pipeline runs: the same rows plus the defining constraints of hp, hq (N
        // each) and p, q (2N each), the states started on the chains.
        check(
            "stage1_corridor.lsq",
            &stage1_json(&obs, p[0], p[n], true),
            11 * n + 2,
        );
    }
}

#[test]
fn stage2_corridor_constraints_vanish_on_exact_geometry() {
    for (n, jitter, seed) in [
        (1, 0.0, 6),
        (4, 0.0, 7),
        (30, 0.0, 8),
        (9, 0.4, 9),
        (30, 0.3, 10),
    ] {
        let (p, q) = corridor(n, jitter, -2.1, seed);
        let obs = exact(&p, &q);
        let known = [p[0], q[0], p[n], q[n]];
        // basic N, framing 2N (the full f_N: ell_N measured), alignments (5) and (9) 4:
        // 3N + 4 independent rows.
        check(
            "stage2_corridor_inline.lsq",
            &stage2_json(&obs, known, false),
            3 * n + 4,
        );
        // Lifted, p[N] and q[N] held at the known ends: basic N, defining constraints 6N,
        // framing 2N.
        check(
            "stage2_corridor.lsq",
            &stage2_json(&obs, known, true),
            9 * n,
        );
    }
}

#[test]
fn lifted_shares_tapes_and_inline_reads_whole_chains() {
    let n = 20;
    let (p, q) = corridor(n, 0.2, 0.3, 11);
    let obs = exact(&p, &q);
    let json = stage1_json(&obs, p[0], p[n], false);
    let src = model_source("stage1_corridor_inline.lsq");
    let lifted =
        model::instantiate_files(&src, &json, &HashMap::new(), Formulation::Lifted).unwrap();
    let inline =
        model::instantiate_files(&src, &json, &HashMap::new(), Formulation::Inline).unwrap();
    // Lifted: a handful of distinct tapes, independent of N.
    assert!(lifted.distinct_tapes <= 16, "{}", lifted.distinct_tapes);
    let widest = |inst: &Instance| {
        (0..inst.problem.num_blocks())
            .map(|b| inst.problem.block_vars(BlockId(b)).unwrap().len())
            .max()
            .unwrap()
    };
    assert!(widest(&lifted) <= 8);
    // Inline: framing[N] reads alpha, d1, beta, d2 over the whole rows, ell_0, gamma_N, ell_N.
    assert_eq!(widest(&inline), 4 * n + 3);
}

/// `models/examples/traverse_gauge.lsq`: a free unknown's initial-value expression reads a let
/// that depends on measured quantities (the traverse's dead-reckoned end) and data. In both
/// formulations it starts at that expression evaluated at the observations, and the solve
/// closes the traverse onto the chord.
#[test]
fn an_initial_value_reads_a_let_of_measured_quantities() {
    let path = "models/examples/traverse_gauge.lsq";
    let src = olivar::lang::Source::new(path, std::fs::read_to_string(path).unwrap());
    let (turns, lengths) = ([0.3, -0.2, 0.45, 0.1], [4.0, 5.5, 3.2, 6.1]);
    let (mut h, mut end) = (0.0f64, [0.0f64, 0.0f64]);
    for (a, s) in turns.iter().zip(&lengths) {
        h += a;
        end = [end[0] + s * h.cos(), end[1] + s * h.sin()];
    }
    // The chord: the raw traverse turned by 1.1 rad and 0.2 % (4 cm) longer.
    let rot = 1.1f64;
    let chord = [
        1.002 * (rot.cos() * end[0] - rot.sin() * end[1]),
        1.002 * (rot.sin() * end[0] + rot.cos() * end[1]),
    ];
    let json = serde_json::json!({
        "params": {"M": 4},
        "measured": {
            "a": {"values": turns, "variance": 1e-6},
            "s": {"values": lengths, "variance": 1e-4},
        },
        "data": {"chord": chord},
    })
    .to_string();
    let expected = chord[1].atan2(chord[0]) - end[1].atan2(end[0]);
    let mut reports = Vec::new();
    for f in [Formulation::Inline, Formulation::Lifted] {
        let inst = model::instantiate_files(&src, &json, &HashMap::new(), f).unwrap();
        let theta = inst
            .problem
            .variables()
            .iter()
            .find(|v| v.name == "theta")
            .unwrap();
        let VarKind::Free { init } = theta.kind else {
            panic!("theta is not free");
        };
        assert!(
            (init - expected).abs() < 1e-12,
            "{f:?}: {init} vs {expected}"
        );
        let rep = model::solve(&inst, &olivar::engine::Settings::default()).unwrap();
        assert_eq!(rep.status, model::ReportStatus::Converged, "{f:?}");
        assert!(rep.constraint_violation < 1e-9, "{f:?}");
        let t = rep.families["theta"].values[0].as_f64().unwrap();
        // The chord is the traverse turned by `rot`: the heading barely moves.
        assert!((t - rot).abs() < 1e-3, "{f:?}: theta {t}");
        reports.push(rep);
    }
    for fam in ["a", "s"] {
        let c = |r: &model::SolutionReport| -> Vec<f64> {
            r.families[fam]
                .corrections
                .as_ref()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect()
        };
        let (a, b) = (c(&reports[0]), c(&reports[1]));
        assert!(a.iter().any(|x| x.abs() > 1e-4), "{fam}: {a:?}");
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-9, "{fam}: inline {x} lifted {y}");
        }
    }
}
