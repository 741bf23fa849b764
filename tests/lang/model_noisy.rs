//! On noisy data, the production corridor models (`models/stage1_corridor*.lsq`,
//! `models/stage2_corridor*.lsq`) give the same corrections in the paper's inline form, the
//! language's lifting of it and the hand-lifted form the pipeline runs, and the same as the
//! hand-coded corridor blocks of `tests/grove/corridor_oracle.rs` and the pipeline's own
//! corridors (`grove::corridor`). The paper's vertical statement with the redundant row of the
//! last framing constraint removed (written by hand below as engine blocks) gives the same
//! trees as the production vertical corridor. The vineyard model recovers its generated truth
//! within noise.
#![allow(clippy::unwrap_used, missing_docs)]

use std::collections::HashMap;

use crate::common::*;
use crate::corridor_oracle;
use num_dual::DualNum;
use olivar::engine::{Block, KktStrategy, Problem, Settings, VarId, VarKind};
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
        rep.status,
        olivar::model::ReportStatus::Converged,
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

/// The corrections of the stage-1 corridor's measured quantity `fam` (`ell` over `0..=N`) in
/// a corridor solution.
fn stage1_corrections(sol: &grove::CorridorSolution, obs: &CorridorObs, fam: &str) -> Vec<f64> {
    if fam == "ell" {
        return std::iter::once(sol.corrected.ell0.mean - obs.ell0.mean)
            .chain(
                sol.corrected
                    .cells
                    .iter()
                    .zip(&obs.cells)
                    .map(|(c, o)| c.ell.mean - o.ell.mean),
            )
            .collect();
    }
    let get = |x: &olivar::grove::CellObs| match fam {
        "alpha" => x.alpha.mean,
        "beta" => x.beta.mean,
        "gamma" => x.gamma.mean,
        "vartheta" => x.vartheta.mean,
        "varsigma" => x.varsigma.mean,
        "d1" => x.d1.mean,
        "d2" => x.d2.mean,
        "delta" => x.delta.mean,
        _ => panic!("no cell quantity {fam}"),
    };
    sol.corrected
        .cells
        .iter()
        .zip(&obs.cells)
        .map(|(c, o)| get(c) - get(o))
        .collect()
}

#[test]
fn stage1_inline_lifted_and_pipeline_forms_agree_and_match_hand_coded_blocks() {
    for (n, seed) in [(3, 21), (15, 22)] {
        let (obs, p, _) = noisy_case(n, seed);
        let json = stage1_json(&obs, p[0], p[n], false);
        let inline = solve("stage1_corridor_inline.lsq", &json, Formulation::Inline);
        let lifted = solve("stage1_corridor_inline.lsq", &json, Formulation::Lifted);
        let pipeline_json = stage1_json(&obs, p[0], p[n], true);
        let pipeline = solve("stage1_corridor.lsq", &pipeline_json, Formulation::Lifted);
        assert!(lifted.objective > 0.0);
        // The hand-coded corridor blocks, lifted, and the pipeline's corridor.
        let kind = grove::CorridorKind::Horizontal { p0: p[0], pn: p[n] };
        let hand = corridor_oracle::hand_build(&obs, kind, grove::Formulation::Lifted)
            .unwrap()
            .solve(&settings())
            .unwrap();
        assert!(hand.solution.converged());
        let grove = grove::corridor::horizontal(&obs, p[0], p[n], grove::Formulation::Lifted)
            .unwrap()
            .solve(&settings())
            .unwrap();
        assert!(grove.solution.converged());
        for fam in CELL_FAMILIES.iter().chain(["ell"].iter()) {
            let a = corrections(&inline, fam);
            assert_eq!(a.len(), if *fam == "ell" { n + 1 } else { n }, "{fam}");
            for (who, b) in [
                ("lifted", corrections(&lifted, fam)),
                ("pipeline model", corrections(&pipeline, fam)),
                ("hand-coded", stage1_corrections(&hand, &obs, fam)),
                ("grove::corridor", stage1_corrections(&grove, &obs, fam)),
            ] {
                assert_eq!(a.len(), b.len(), "{fam} {who}");
                for (k, (x, y)) in a.iter().zip(&b).enumerate() {
                    assert!((x - y).abs() < 1e-9, "{fam}[{k}] inline {x:e} {who} {y:e}");
                }
            }
        }
        // The outer heading of the base (the gauge) matches too.
        for rep in [&inline, &lifted, &pipeline] {
            let theta = rep.families["theta"].values[0].as_f64().unwrap();
            for h in [hand.base_heading, grove.base_heading] {
                assert!((olivar::geometry::wrap_angle(theta - h)).abs() < 1e-9);
            }
        }
    }
}

/// Component `k` of family `fam` of a solution report (a scalar, or a point's two coordinates).
fn val(rep: &SolutionReport, fam: &str, k: usize) -> Vec<f64> {
    match &rep.families[fam].values[k] {
        Value::Array(a) => a.iter().map(|x| x.as_f64().unwrap()).collect(),
        x => vec![x.as_f64().unwrap()],
    }
}

#[test]
fn stage2_inline_lifted_and_pipeline_forms_agree_and_keep_the_last_rung_the_right_way_round() {
    let n = 12;
    let (obs, p, q) = noisy_case(n, 31);
    let known = [p[0], q[0], p[n], q[n]];
    let json = stage2_json(&obs, known, false);
    let inline = solve("stage2_corridor_inline.lsq", &json, Formulation::Inline);
    let lifted = solve("stage2_corridor_inline.lsq", &json, Formulation::Lifted);
    let pipeline = solve(
        "stage2_corridor.lsq",
        &stage2_json(&obs, known, true),
        Formulation::Lifted,
    );
    for fam in ["alpha", "beta", "gamma", "vartheta", "d1", "d2", "ell"] {
        let a = corrections(&inline, fam);
        assert_eq!(a.len(), n, "{fam}");
        for (who, rep) in [("lifted", &lifted), ("pipeline model", &pipeline)] {
            let b = corrections(rep, fam);
            assert_eq!(a.len(), b.len(), "{fam} {who}");
            for (k, (x, y)) in a.iter().zip(&b).enumerate() {
                assert!((x - y).abs() < 1e-9, "{fam}[{k}] inline {x:e} {who} {y:e}");
            }
        }
    }
    // The full framing constraint f_N (both rows) holds at the solution: the rung from p_N
    // at heading hp_N + gamma_N, with the adjusted ell_N, ends at the known q_N (no reversed
    // branch), and ell_N is adjusted to the known rung's length.
    let (phi, _) = base(p[0], q[0]);
    for rep in [&lifted, &pipeline] {
        // The language's lifting keeps hp over 0..=N, the pipeline model over 1..=N.
        let at = |fam: &str, k: usize| val(rep, fam, k + rep.families[fam].values.len() - n - 1);
        let dir = phi + at("hp", n)[0] + val(rep, "gamma", n - 1)[0];
        let ell_n = val(rep, "ell", n - 1)[0];
        let pn = at("p", n);
        let pw = outer(p[0], phi, [pn[0], pn[1]]);
        assert!((pw[0] - p[n][0]).abs() < 1e-8 && (pw[1] - p[n][1]).abs() < 1e-8);
        let qw = [pw[0] - ell_n * dir.cos(), pw[1] - ell_n * dir.sin()];
        assert!(
            (qw[0] - q[n][0]).abs() < 1e-8 && (qw[1] - q[n][1]).abs() < 1e-8,
            "{qw:?} vs {:?}",
            q[n]
        );
        let known_rung = (q[n][0] - p[n][0]).hypot(q[n][1] - p[n][1]);
        assert!((ell_n - known_rung).abs() < 1e-9, "{ell_n} vs {known_rung}");
    }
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

// ---------------------------------------------------------------------------------------------
// The paper's vertical corridor (Section 5.2) as it states it, written by hand as engine
// blocks in the inline form (the constraints read only measured quantities; the chains are
// summed inside the blocks): ell_N not measured (known from p_N, q_N), so the length row of
// framing f_N is implied by the alignments and only its direction is kept, as an angle
// wrapped to (-pi, pi] (which the reversed rung cannot satisfy).
// ---------------------------------------------------------------------------------------------

fn dir<D: DualNum<Primitive = f64> + Copy>(h: D) -> [D; 2] {
    [h.cos(), h.sin()]
}

/// End of a chain from `(x0, 0)`: heading `sum turns`, position `sum len_k dir(h_k)`.
fn chain_end<D: DualNum<Primitive = f64> + Copy>(turns: &[D], lens: &[D], x0: f64) -> (D, [D; 2]) {
    let mut h = D::from(0.0);
    let mut p = [D::from(x0), D::from(0.0)];
    for (t, l) in turns.iter().zip(lens) {
        h += *t;
        let u = dir(h);
        p = [p[0] + *l * u[0], p[1] + *l * u[1]];
    }
    (h, p)
}

/// basic (3): vars `[alpha, beta, gamma, vartheta]` (+ `[gamma, vartheta]` of the cell before).
struct HandBasic {
    first: bool,
}
impl Block for HandBasic {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let s = x[0] - x[1] + x[2] + x[3];
        out[0] = if self.first {
            s - D::from(std::f64::consts::PI)
        } else {
            s - x[4] - x[5]
        };
    }
}

/// framing (4) at an inner rung n: `p[n] - ell[n] dir(hp[n] + gamma[n]) = q[n]`;
/// vars `[alpha(n), d1(n), beta(n), d2(n), ell[n], gamma[n]]`.
struct HandFraming {
    n: usize,
    ell0: f64,
}
impl Block for HandFraming {
    fn residuals(&self) -> usize {
        2
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let n = self.n;
        let (hp, p) = chain_end(&x[..n], &x[n..2 * n], 0.0);
        let (_, q) = chain_end(&x[2 * n..3 * n], &x[3 * n..4 * n], self.ell0);
        let (ell, gamma) = (x[4 * n], x[4 * n + 1]);
        let u = dir(hp + gamma);
        out[0] = p[0] - ell * u[0] - q[0];
        out[1] = p[1] - ell * u[1] - q[1];
    }
}

/// framing_last: `wrap(theta0 + hp[N] + gamma[N] - heading of pN - qN) = 0`;
/// vars `[alpha(N), gamma[N]]`.
struct HandFramingLast {
    n: usize,
    /// theta0 minus the heading of the known rung pNw - qNw.
    offset: f64,
}
impl Block for HandFramingLast {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let mut a = x[self.n] + D::from(self.offset);
        for t in &x[..self.n] {
            a += *t;
        }
        // To (-pi, pi] by a constant multiple of 2 pi (derivative 1).
        let tau = 2.0 * std::f64::consts::PI;
        let k = ((a.re() + std::f64::consts::PI) / tau).ceil() - 1.0;
        out[0] = a - D::from(k * tau);
    }
}

/// alignment (5) / (9): `p0w + rot(theta0, chain end) = target`; vars `[turns(N), lens(N)]`.
struct HandAlign {
    n: usize,
    x0: f64,
    theta0: f64,
    p0w: [f64; 2],
    target: [f64; 2],
}
impl Block for HandAlign {
    fn residuals(&self) -> usize {
        2
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let (_, e) = chain_end(&x[..self.n], &x[self.n..2 * self.n], self.x0);
        let (c, s) = (self.theta0.cos(), self.theta0.sin());
        out[0] = e[0] * c - e[1] * s + self.p0w[0] - self.target[0];
        out[1] = e[0] * s + e[1] * c + self.p0w[1] - self.target[1];
    }
}

struct HandVertical {
    problem: Problem,
    /// Measured ids per family, in index order (ell: 1..N-1).
    ids: HashMap<&'static str, Vec<VarId>>,
    theta0: f64,
    ell0: f64,
}

/// One measured quantity of a cell.
type CellQuantity = fn(&olivar::grove::CellObs) -> olivar::grove::Obs;

fn hand_vertical(obs: &CorridorObs, [p0w, q0w, pnw, qnw]: [[f64; 2]; 4]) -> HandVertical {
    let n = obs.cells.len();
    let mut pb = Problem::new();
    let mut ids: HashMap<&'static str, Vec<VarId>> = HashMap::new();
    let fams: [(&'static str, CellQuantity); 7] = [
        ("alpha", |c| c.alpha),
        ("beta", |c| c.beta),
        ("gamma", |c| c.gamma),
        ("vartheta", |c| c.vartheta),
        ("d1", |c| c.d1),
        ("d2", |c| c.d2),
        ("ell", |c| c.ell),
    ];
    for (name, get) in fams {
        let last = if name == "ell" { n - 1 } else { n };
        let v = obs.cells[..last]
            .iter()
            .enumerate()
            .map(|(k, c)| {
                let o = get(c);
                pb.measured(format!("{name}[{}]", k + 1), o.mean, o.var)
            })
            .collect();
        ids.insert(name, v);
    }
    let theta0 = (q0w[1] - p0w[1]).atan2(q0w[0] - p0w[0]);
    let ell0 = (q0w[0] - p0w[0]).hypot(q0w[1] - p0w[1]);
    let id = |f: &str, k: usize| ids[f][k];
    for k in 0..n {
        let mut v = vec![
            id("alpha", k),
            id("beta", k),
            id("gamma", k),
            id("vartheta", k),
        ];
        if k > 0 {
            v.extend([id("gamma", k - 1), id("vartheta", k - 1)]);
        }
        pb.add_block(format!("basic[{}]", k + 1), &v, HandBasic { first: k == 0 })
            .unwrap();
    }
    for m in 1..n {
        let mut v: Vec<VarId> = Vec::new();
        for f in ["alpha", "d1", "beta", "d2"] {
            v.extend(&ids[f][..m]);
        }
        v.extend([id("ell", m - 1), id("gamma", m - 1)]);
        pb.add_block(format!("framing[{m}]"), &v, HandFraming { n: m, ell0 })
            .unwrap();
    }
    let mut v: Vec<VarId> = ids["alpha"].clone();
    v.push(id("gamma", n - 1));
    let rung = (pnw[1] - qnw[1]).atan2(pnw[0] - qnw[0]);
    pb.add_block(
        "framing_last",
        &v,
        HandFramingLast {
            n,
            offset: theta0 - rung,
        },
    )
    .unwrap();
    for (row, turns, lens, x0, target) in [
        ("alignment_p", "alpha", "d1", 0.0, pnw),
        ("alignment_q", "beta", "d2", ell0, qnw),
    ] {
        let mut v: Vec<VarId> = ids[turns].clone();
        v.extend(&ids[lens]);
        pb.add_block(
            row,
            &v,
            HandAlign {
                n,
                x0,
                theta0,
                p0w,
                target,
            },
        )
        .unwrap();
    }
    HandVertical {
        problem: pb,
        ids,
        theta0,
        ell0,
    }
}

fn point(v: &Value) -> [f64; 2] {
    let a: Vec<f64> = serde_json::from_value(v.clone()).unwrap();
    [a[0], a[1]]
}

#[test]
fn paper_vertical_blocks_give_the_production_corridor_trees() {
    let n = 12;
    let (obs, p, q) = noisy_case(n, 31);
    let known = [p[0], q[0], p[n], q[n]];
    let inline = solve(
        "stage2_corridor_inline.lsq",
        &stage2_json(&obs, known, false),
        Formulation::Inline,
    );
    let lifted = solve(
        "stage2_corridor.lsq",
        &stage2_json(&obs, known, true),
        Formulation::Lifted,
    );
    let hand = hand_vertical(&obs, known);
    // 6N measured + N - 1 rung lengths; N basic, 2(N - 1) framing, 1 + 4 closing rows.
    assert_eq!(hand.problem.num_vars(), 7 * n - 1);
    assert_eq!(hand.problem.num_constraints(), 3 * n + 3);
    let sol = olivar::engine::solve(&hand.problem, &settings()).unwrap();
    assert!(sol.converged(), "{:?}", sol.status);
    assert!(sol.objective > 0.0);
    let value = |id: VarId| sol.values[id.0];
    // The production corridor keeps ell_N measured with the full f_N: with p_N, q_N known,
    // its radial row only fixes ell_N = |q_N - p_N| (ell_N is in no other constraint), so
    // every other correction, and the trees, are those of the paper's problem.
    let mut max_diff: f64 = 0.0;
    for (fam, ids) in &hand.ids {
        let obs_of = |k: usize| match hand.problem.variables()[ids[k].0].kind {
            VarKind::Measured { obs, .. } => obs,
            _ => panic!("{fam}[{}] is not measured", k + 1),
        };
        for rep in [&inline, &lifted] {
            let model = corrections(rep, fam);
            assert_eq!(
                model.len(),
                if *fam == "ell" { n } else { ids.len() },
                "{fam}"
            );
            for (k, m) in model.iter().take(ids.len()).enumerate() {
                let h = value(ids[k]) - obs_of(k);
                max_diff = max_diff.max((m - h).abs());
                assert!(
                    (m - h).abs() < 1e-9,
                    "{fam}[{}]: model {m:e} hand-coded {h:e}",
                    k + 1
                );
            }
        }
    }
    let ell_n = (q[n][0] - p[n][0]).hypot(q[n][1] - p[n][1]);
    let ell_n_obs = obs.cells[n - 1].ell;
    let extra = (ell_n - ell_n_obs.mean).powi(2) / ell_n_obs.var;
    for rep in [&inline, &lifted] {
        let c = corrections(rep, "ell")[n - 1];
        assert!(
            (c - (ell_n - ell_n_obs.mean)).abs() < 1e-9,
            "ell[N] correction {c:e}"
        );
        // The objectives differ by ell_N's correction alone.
        assert!(
            (rep.objective - sol.objective - extra).abs() < 1e-9 * (1.0 + rep.objective),
            "objective {} vs {} + {extra}",
            rep.objective,
            sol.objective
        );
    }
    // Adjusted trees in world coordinates: from the production model's states, from the
    // hand-coded chains, from grove::corridor's vertical adjustment (the pipeline's) and from
    // the hand-coded production corridor (tests/grove/corridor_oracle.rs).
    let grove = grove::corridor::vertical(&obs, known, grove::Formulation::Lifted)
        .unwrap()
        .solve(&settings())
        .unwrap();
    assert!(grove.solution.converged());
    let kind = grove::CorridorKind::Vertical {
        p0: p[0],
        q0: q[0],
        pn: p[n],
        qn: q[n],
    };
    let oracle = corridor_oracle::hand_build(&obs, kind, grove::Formulation::Lifted)
        .unwrap()
        .solve(&settings())
        .unwrap();
    assert!(oracle.solution.converged());
    let world = |local: [f64; 2]| outer(p[0], hand.theta0, local);
    let vals = |f: &str| -> Vec<f64> { hand.ids[f].iter().map(|&i| value(i)).collect() };
    let (alpha, d1, beta, d2) = (vals("alpha"), vals("d1"), vals("beta"), vals("d2"));
    let mut max_tree: f64 = 0.0;
    for k in 0..=n {
        let (_, hp) = chain_end(&alpha[..k], &d1[..k], 0.0);
        let (_, hq) = chain_end(&beta[..k], &d2[..k], hand.ell0);
        // The model's states are p[1..=N], q[1..=N]; p_0 is the origin, q_0 = (ell_0, 0).
        let state = |fam: &str, at0: [f64; 2]| {
            if k == 0 {
                world(at0)
            } else {
                world(point(&lifted.families[fam].values[k - 1]))
            }
        };
        let model_p = state("p", [0.0, 0.0]);
        let model_q = state("q", [hand.ell0, 0.0]);
        for (who, a, b) in [
            ("hand p", model_p, world(hp)),
            ("hand q", model_q, world(hq)),
            ("grove p", model_p, grove.p[k]),
            ("grove q", model_q, grove.q[k]),
            ("oracle p", model_p, oracle.p[k]),
            ("oracle q", model_q, oracle.q[k]),
        ] {
            let d = (a[0] - b[0]).hypot(a[1] - b[1]);
            max_tree = max_tree.max(d);
            assert!(d < 1e-9, "tree {k}: model {a:?} {who} {b:?} ({d:e} m)");
        }
    }
    // The corrections agree with grove's too.
    for (k, (c, o)) in grove.corrected.cells.iter().zip(&obs.cells).enumerate() {
        let m = corrections(&lifted, "alpha")[k];
        assert!(
            (m - (c.alpha.mean - o.alpha.mean)).abs() < 1e-9,
            "alpha[{}]",
            k + 1
        );
        let m = corrections(&lifted, "d2")[k];
        assert!((m - (c.d2.mean - o.d2.mean)).abs() < 1e-9, "d2[{}]", k + 1);
    }
    assert!((grove.corrected.cells[n - 1].ell.mean - ell_n).abs() < 1e-9);
    eprintln!("vertical: corrections within {max_diff:e}, trees within {max_tree:e} m");
}
