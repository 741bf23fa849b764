//! On noisy data, the model-language corridor gives the same corrections in the inline and
//! lifted formulations, and the same as the hand-coded Rust blocks of `grove::corridor`.
//! The vineyard model recovers its generated truth within noise.
#![allow(clippy::unwrap_used, missing_docs)]

use std::collections::HashMap;

use crate::common::*;
use olivar::engine::{KktStrategy, Settings};
use olivar::grove::{self, CorridorObs};
use olivar::lang::Formulation;
use olivar::model::{self, SolutionReport};
use serde_json::{Value, json};

/// The engine's reduced KKT form hits zero pivots on lifted corridors with N >= 10 (the
/// hand-coded grove blocks too); the full form is robust, so the comparisons use it.
fn settings() -> Settings {
    Settings {
        kkt: KktStrategy::Full,
        ..Settings::default()
    }
}

fn solve(model_file: &str, json: &str, f: Formulation) -> SolutionReport {
    let src = model_source(model_file);
    let inst = model::instantiate_files(&src, json, &HashMap::new(), f).unwrap();
    let rep = model::solve(&inst, &settings())
        .unwrap_or_else(|e| panic!("{model_file} {f:?} N = {:?}: {e}", inst.program.params));
    assert_eq!(
        rep.status, "converged",
        "{model_file} {f:?}: {:?}",
        rep.status_detail
    );
    rep
}

fn corrections(rep: &SolutionReport, family: &str) -> Vec<f64> {
    rep.families[family]
        .corrections
        .as_ref()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect()
}

const CELL_FAMILIES: [&str; 8] = [
    "alpha", "beta", "gamma", "vartheta", "varsigma", "d1", "d2", "delta",
];

fn noisy_case(n: usize, seed: u64) -> (CorridorObs, Vec<[f64; 2]>, Vec<[f64; 2]>) {
    let (p, q) = corridor(n, 0.25, 0.9, seed);
    (noisy(&exact(&p, &q), seed + 100), p, q)
}

#[test]
fn horizontal_inline_and_lifted_agree_and_match_hand_coded_blocks() {
    for (n, seed) in [(3, 21), (15, 22)] {
        let (obs, p, _) = noisy_case(n, seed);
        let json = horizontal_json(&obs, p[0], p[n]);
        let inline = solve("horizontal_corridor.lsq", &json, Formulation::Inline);
        let lifted = solve("horizontal_corridor.lsq", &json, Formulation::Lifted);
        assert!(lifted.objective > 0.0);
        // The hand-coded corridor of the grove module, lifted.
        let hand = grove::corridor::horizontal(&obs, p[0], p[n], grove::Formulation::Lifted)
            .unwrap()
            .solve(&settings())
            .unwrap();
        assert!(hand.solution.converged());
        for fam in CELL_FAMILIES.iter().chain(["ell"].iter()) {
            let (a, b) = (corrections(&inline, fam), corrections(&lifted, fam));
            for (k, (x, y)) in a.iter().zip(&b).enumerate() {
                assert!((x - y).abs() < 1e-9, "{fam}[{k}] inline {x:e} lifted {y:e}");
            }
            let hand_corr: Vec<f64> = match *fam {
                "ell" => std::iter::once(hand.corrected.ell0.mean - obs.ell0.mean)
                    .chain(
                        hand.corrected
                            .cells
                            .iter()
                            .zip(&obs.cells)
                            .map(|(c, o)| c.ell.mean - o.ell.mean),
                    )
                    .collect(),
                _ => hand
                    .corrected
                    .cells
                    .iter()
                    .zip(&obs.cells)
                    .map(|(c, o)| {
                        let get = |x: &olivar::grove::CellObs| match *fam {
                            "alpha" => x.alpha.mean,
                            "beta" => x.beta.mean,
                            "gamma" => x.gamma.mean,
                            "vartheta" => x.vartheta.mean,
                            "varsigma" => x.varsigma.mean,
                            "d1" => x.d1.mean,
                            "d2" => x.d2.mean,
                            _ => x.delta.mean,
                        };
                        get(c) - get(o)
                    })
                    .collect(),
            };
            for (k, (x, y)) in b.iter().zip(&hand_corr).enumerate() {
                assert!(
                    (x - y).abs() < 1e-9,
                    "{fam}[{k}] model {x:e} hand-coded {y:e}"
                );
            }
        }
        // The world heading of the base matches too.
        let theta = lifted.families["theta0"].values[0].as_f64().unwrap();
        assert!((grove::wrap_angle(theta - hand.base_heading)).abs() < 1e-9);
    }
}

#[test]
fn vertical_inline_and_lifted_agree_and_keep_the_last_rung_the_right_way_round() {
    let n = 12;
    let (obs, p, q) = noisy_case(n, 31);
    let known = [p[0], q[0], p[n], q[n]];
    let json = vertical_json(&obs, known);
    let inline = solve("vertical_corridor.lsq", &json, Formulation::Inline);
    let lifted = solve("vertical_corridor.lsq", &json, Formulation::Lifted);
    for fam in ["alpha", "beta", "gamma", "vartheta", "d1", "d2", "ell"] {
        let (a, b) = (corrections(&inline, fam), corrections(&lifted, fam));
        for (k, (x, y)) in a.iter().zip(&b).enumerate() {
            assert!((x - y).abs() < 1e-9, "{fam}[{k}] inline {x:e} lifted {y:e}");
        }
    }
    // The full framing constraint f_N (both rows) holds at the solution: the rung p_N -> q_N
    // points from p_N to q_N with length |q_N - p_N| (no reversed branch).
    let val = |fam: &str, k: usize| -> Vec<f64> {
        match &lifted.families[fam].values[k] {
            Value::Array(a) => a.iter().map(|x| x.as_f64().unwrap()).collect(),
            x => vec![x.as_f64().unwrap()],
        }
    };
    let theta0 = (q[0][1] - p[0][1]).atan2(q[0][0] - p[0][0]);
    let hp_n = val("hp", n)[0];
    let gamma_n = val("gamma", n - 1)[0];
    let ell_n = (q[n][0] - p[n][0]).hypot(q[n][1] - p[n][1]);
    let (c, s) = (theta0.cos(), theta0.sin());
    let pl = val("p", n);
    let pw = [
        p[0][0] + c * pl[0] - s * pl[1],
        p[0][1] + s * pl[0] + c * pl[1],
    ];
    let dir = theta0 + hp_n + gamma_n;
    let qw = [pw[0] - ell_n * dir.cos(), pw[1] - ell_n * dir.sin()];
    assert!(
        (qw[0] - q[n][0]).abs() < 1e-8 && (qw[1] - q[n][1]).abs() < 1e-8,
        "{qw:?} vs {:?}",
        q[n]
    );
    // Corrections are of the order of the noise.
    for (k, x) in corrections(&lifted, "d1").iter().enumerate() {
        assert!(
            x.abs() < 6.0 * LENGTH_VAR.sqrt(),
            "d1[{}] correction {x}",
            k + 1
        );
    }
}

#[test]
fn vineyard_trellis_recovers_its_truth_within_noise() {
    let m = 24;
    let mut rng = Rng::new(41);
    let phi_true: f64 = 0.35;
    let a_true = [12.0, -3.0];
    let mut along = 0.0;
    let mut truth = vec![a_true];
    let mut spacings = Vec::new();
    for _ in 0..m {
        let s = 5.0 + 0.4 * rng.uniform();
        spacings.push(s);
        along += s;
        truth.push([
            a_true[0] + along * phi_true.cos(),
            a_true[1] + along * phi_true.sin(),
        ]);
    }
    let (sp, ss) = (0.05, 0.01);
    let p_obs: Vec<[f64; 2]> = truth
        .iter()
        .map(|t| [t[0] + sp * rng.normal(), t[1] + sp * rng.normal()])
        .collect();
    let s_obs: Vec<f64> = spacings.iter().map(|s| s + ss * rng.normal()).collect();
    let json = json!({
        "params": {"M": m},
        "measured": {
            "P": {"values": p_obs, "variance": sp * sp},
            "s": {"values": s_obs, "variance": ss * ss},
        }
    })
    .to_string();
    let inline = solve("vineyard_trellis.lsq", &json, Formulation::Inline);
    let lifted = solve("vineyard_trellis.lsq", &json, Formulation::Lifted);
    assert!((inline.objective - lifted.objective).abs() < 1e-9 * (1.0 + lifted.objective));
    let phi = lifted.families["phi"].values[0].as_f64().unwrap();
    // The azimuth from a 120 m row with 5 cm points is good to well under a milliradian.
    assert!((phi - phi_true).abs() < 2e-3, "phi {phi} vs {phi_true}");
    let mut err_adj = 0.0;
    let mut err_raw = 0.0;
    for (k, t) in truth.iter().enumerate() {
        let v: Vec<f64> = serde_json::from_value(lifted.families["P"].values[k].clone()).unwrap();
        let e = (v[0] - t[0]).hypot(v[1] - t[1]);
        assert!(e < 4.0 * sp, "post {k}: error {e}");
        err_adj += e * e;
        err_raw += (p_obs[k][0] - t[0]).powi(2) + (p_obs[k][1] - t[1]).powi(2);
    }
    // Straightening the row beats the raw points.
    assert!(err_adj < 0.5 * err_raw, "adjusted {err_adj} raw {err_raw}");
    // The variance factor is about 1 (the noise matches the declared variances).
    let st = lifted.statistics.as_ref().unwrap();
    assert_eq!(st.dof, 2 * (m + 1) - 3);
    assert!(
        st.variance_factor > 0.3 && st.variance_factor < 2.5,
        "{}",
        st.variance_factor
    );
}

#[test]
fn hedgerow_with_known_azimuth_recovers_its_truth_within_noise() {
    let n = 30;
    let mut rng = Rng::new(51);
    let az: f64 = -1.1;
    let start = [3.0, 7.0];
    let (u0, u1) = (az.cos(), az.sin());
    let mut along = 2.0;
    let mut truth = Vec::new();
    let mut spacing = Vec::new();
    for k in 0..=n {
        if k > 0 {
            let s = 1.5 + 0.2 * rng.uniform();
            spacing.push(s);
            along += s;
        }
        truth.push([start[0] + along * u0, start[1] + along * u1]);
    }
    let (sp, ss) = (0.04, 0.01);
    let x_obs: Vec<[f64; 2]> = truth
        .iter()
        .map(|t| [t[0] + sp * rng.normal(), t[1] + sp * rng.normal()])
        .collect();
    let d_obs: Vec<f64> = spacing.iter().map(|s| s + ss * rng.normal()).collect();
    let json = json!({
        "params": {"N": n},
        "measured": {
            "x": {"values": x_obs, "variance": sp * sp},
            "d": {"values": d_obs, "variance": ss * ss},
        },
        "data": {"az": az, "start": start},
    })
    .to_string();
    let lifted = solve("hedgerow_azimuth.lsq", &json, Formulation::Lifted);
    let inline = solve("hedgerow_azimuth.lsq", &json, Formulation::Inline);
    let (mut err_adj, mut err_raw) = (0.0, 0.0);
    for (k, t) in truth.iter().enumerate() {
        let v: Vec<f64> = serde_json::from_value(lifted.families["x"].values[k].clone()).unwrap();
        let w: Vec<f64> = serde_json::from_value(inline.families["x"].values[k].clone()).unwrap();
        assert!((v[0] - w[0]).abs() < 1e-9 && (v[1] - w[1]).abs() < 1e-9);
        // On the line exactly.
        let off = u0 * (v[1] - start[1]) - u1 * (v[0] - start[0]);
        assert!(off.abs() < 1e-9, "tree {k} offset {off}");
        let e = (v[0] - t[0]).hypot(v[1] - t[1]);
        assert!(e < 4.0 * sp, "tree {k}: error {e}");
        err_adj += e * e;
        err_raw += (x_obs[k][0] - t[0]).powi(2) + (x_obs[k][1] - t[1]).powi(2);
    }
    assert!(err_adj < 0.5 * err_raw, "adjusted {err_adj} raw {err_raw}");
}
