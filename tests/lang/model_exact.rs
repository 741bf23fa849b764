//! On exact geometry (noise-free measurements of a true corridor, regular and irregular),
//! every constraint of the paper's models holds to 1e-12 at the observations, in both
//! formulations.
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
fn horizontal_corridor_constraints_vanish_on_exact_geometry() {
    for (n, jitter, seed) in [
        (1, 0.0, 1),
        (5, 0.0, 2),
        (30, 0.0, 3),
        (12, 0.4, 4),
        (30, 0.3, 5),
    ] {
        let (p, q) = corridor(n, jitter, 0.7, seed);
        let obs = exact(&p, &q);
        // 5N + 2 constraint rows: basic N, framing 2N, alignment 2, rectification 2N.
        check(
            "horizontal_corridor.lsq",
            &horizontal_json(&obs, p[0], p[n]),
            5 * n + 2,
        );
    }
}

#[test]
fn vertical_corridor_constraints_vanish_on_exact_geometry() {
    for (n, jitter, seed) in [
        (1, 0.0, 6),
        (4, 0.0, 7),
        (30, 0.0, 8),
        (9, 0.4, 9),
        (30, 0.3, 10),
    ] {
        let (p, q) = corridor(n, jitter, -2.1, seed);
        let obs = exact(&p, &q);
        // basic N, framing 2(N-1), framing_last 1, two alignments 4: 3N + 3 independent rows.
        check(
            "vertical_corridor.lsq",
            &vertical_json(&obs, [p[0], q[0], p[n], q[n]]),
            3 * n + 3,
        );
    }
}

#[test]
fn lifted_shares_tapes_and_inline_reads_whole_chains() {
    let n = 20;
    let (p, q) = corridor(n, 0.2, 0.3, 11);
    let obs = exact(&p, &q);
    let json = horizontal_json(&obs, p[0], p[n]);
    let src = model_source("horizontal_corridor.lsq");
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
