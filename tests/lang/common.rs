//! Helpers shared by the model tests: synthetic corridors, noise, data files.
#![allow(dead_code, clippy::unwrap_used, missing_docs)]

use olivar::grove::{CorridorObs, Obs, Point, corridor_obs_exact};
use serde_json::{Value, json};

/// A small deterministic normal generator (splitmix64 + Box-Muller).
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed ^ 0x9E37_79B9_7F4A_7C15)
    }
    pub fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    pub fn normal(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }
}

/// A corridor of N cells in world coordinates: rows 6 m apart, trees 4 m apart, rotated by
/// `heading` and shifted; `jitter` metres of random displacement per tree (irregular grove).
pub fn corridor(n: usize, jitter: f64, heading: f64, seed: u64) -> (Vec<Point>, Vec<Point>) {
    let mut rng = Rng::new(seed);
    let (c, s) = (heading.cos(), heading.sin());
    let place = |x: f64, y: f64| [100.0 + c * x - s * y, -50.0 + s * x + c * y];
    let mut p = Vec::new();
    let mut q = Vec::new();
    for k in 0..=n {
        let y = 4.0 * k as f64;
        let (a, b, e, f) = (
            jitter * rng.normal(),
            jitter * rng.normal(),
            jitter * rng.normal(),
            jitter * rng.normal(),
        );
        p.push(place(a, y + b));
        q.push(place(6.0 + e, y + f));
    }
    (p, q)
}

pub const ANGLE_VAR: f64 = 1e-6;
pub const LENGTH_VAR: f64 = 1e-4;

pub fn exact(p: &[Point], q: &[Point]) -> CorridorObs {
    corridor_obs_exact(p, q, ANGLE_VAR, LENGTH_VAR).unwrap()
}

/// Add normal noise with the observations' own variances.
pub fn noisy(obs: &CorridorObs, seed: u64) -> CorridorObs {
    let mut rng = Rng::new(seed);
    let mut o = obs.clone();
    let mut add = |x: &mut Obs| x.mean += x.var.sqrt() * rng.normal();
    add(&mut o.ell0);
    for c in &mut o.cells {
        for x in [
            &mut c.alpha,
            &mut c.beta,
            &mut c.gamma,
            &mut c.vartheta,
            &mut c.varsigma,
            &mut c.d1,
            &mut c.d2,
            &mut c.delta,
            &mut c.ell,
        ] {
            add(x);
        }
    }
    o
}

fn fam(vals: Vec<f64>, vars: Vec<f64>) -> Value {
    json!({"values": vals, "variances": vars})
}

fn cells(obs: &CorridorObs, f: impl Fn(&olivar::grove::CellObs) -> &Obs) -> Value {
    fam(
        obs.cells.iter().map(|c| f(c).mean).collect(),
        obs.cells.iter().map(|c| f(c).var).collect(),
    )
}

/// The measured families every corridor stage reads: alpha, beta, gamma, vartheta, d1, d2.
fn cell_families(obs: &CorridorObs) -> serde_json::Map<String, Value> {
    let mut m = serde_json::Map::new();
    m.insert("alpha".into(), cells(obs, |c| &c.alpha));
    m.insert("beta".into(), cells(obs, |c| &c.beta));
    m.insert("gamma".into(), cells(obs, |c| &c.gamma));
    m.insert("vartheta".into(), cells(obs, |c| &c.vartheta));
    m.insert("d1".into(), cells(obs, |c| &c.d1));
    m.insert("d2".into(), cells(obs, |c| &c.d2));
    m
}

/// The corridor's rows dead-reckoned in its local frame from the measured turns and lengths
/// (`p_0 = (0, 0)`, `q_0 = (ell_0, 0)`, `hp_0 = hq_0 = 0`): `(hp, p, hq, q)` over `0..=N`.
pub fn chains(obs: &CorridorObs, ell0: f64) -> (Vec<f64>, Vec<Point>, Vec<f64>, Vec<Point>) {
    let (mut hp, mut p, mut hq, mut q) =
        (vec![0.0], vec![[0.0, 0.0]], vec![0.0], vec![[ell0, 0.0]]);
    for c in &obs.cells {
        let (h, g) = (
            hp[hp.len() - 1] + c.alpha.mean,
            hq[hq.len() - 1] + c.beta.mean,
        );
        let (a, b) = (p[p.len() - 1], q[q.len() - 1]);
        hp.push(h);
        hq.push(g);
        p.push([a[0] + c.d1.mean * h.cos(), a[1] + c.d1.mean * h.sin()]);
        q.push([b[0] + c.d2.mean * g.cos(), b[1] + c.d2.mean * g.sin()]);
    }
    (hp, p, hq, q)
}

/// The lifted states' starting values (`hp`, `hq`, `p`, `q` over `1..=N`) of the production
/// corridor models, as the pipeline starts them.
fn states(hp: &[f64], p: &[Point], hq: &[f64], q: &[Point]) -> Value {
    json!({"hp": hp[1..], "hq": hq[1..], "p": p[1..], "q": q[1..]})
}

/// Data file of stage 1's corridor, `models/stage1_corridor_inline.lsq` (`lifted` false) or
/// `models/stage1_corridor.lsq` (`lifted` true: also the lifted states' starting values, the
/// dead-reckoned chains): the corridor's measurements, the chord `P_N - P_0` of the known
/// `p0`, `pn` and the gauge `theta` started as the pipeline starts it (turning the raw chain
/// onto the chord).
pub fn stage1_json(obs: &CorridorObs, p0: Point, pn: Point, lifted: bool) -> String {
    let n = obs.cells.len();
    let mut ell_v = vec![obs.ell0.mean];
    let mut ell_var = vec![obs.ell0.var];
    ell_v.extend(obs.cells.iter().map(|c| c.ell.mean));
    ell_var.extend(obs.cells.iter().map(|c| c.ell.var));
    let mut measured = cell_families(obs);
    measured.insert("varsigma".into(), cells(obs, |c| &c.varsigma));
    measured.insert("delta".into(), cells(obs, |c| &c.delta));
    measured.insert("ell".into(), fam(ell_v, ell_var));
    let (hp, p, hq, q) = chains(obs, obs.ell0.mean);
    let chord = [pn[0] - p0[0], pn[1] - p0[1]];
    let theta = chord[1].atan2(chord[0]) - p[n][1].atan2(p[n][0]);
    let mut free = json!({"theta": theta});
    if lifted {
        let s = states(&hp, &p, &hq, &q);
        for (k, v) in s.as_object().unwrap() {
            free[k] = v.clone();
        }
    }
    json!({
        "params": {"N": n},
        "measured": measured,
        "data": {"chord": chord},
        "free": free,
    })
    .to_string()
}

/// The local frame of a vertical corridor with known `p0`, `q0`: `(phi, ell0)`, the outer
/// heading and length of the base `p0 -> q0`.
pub fn base(p0: Point, q0: Point) -> (f64, f64) {
    let b = [q0[0] - p0[0], q0[1] - p0[1]];
    (b[1].atan2(b[0]), b[0].hypot(b[1]))
}

/// A point of the local frame with origin `p0` and abscissa at heading `phi`, in the outer
/// frame.
pub fn outer(p0: Point, phi: f64, local: Point) -> Point {
    let (c, s) = (phi.cos(), phi.sin());
    [
        p0[0] + c * local[0] - s * local[1],
        p0[1] + s * local[0] + c * local[1],
    ]
}

/// An outer point in the local frame of [`outer`].
pub fn local(p0: Point, phi: f64, x: Point) -> Point {
    let (c, s) = (phi.cos(), phi.sin());
    let d = [x[0] - p0[0], x[1] - p0[1]];
    [c * d[0] + s * d[1], -s * d[0] + c * d[1]]
}

/// Data file of stage 2's corridor with its four extremal trees `known` (`[p0, q0, pN, qN]`,
/// outer frame): `models/stage2_corridor_inline.lsq` (`lifted` false: the far ends as the data
/// `pN`, `qN`, local frame) or `models/stage2_corridor.lsq` (`lifted` true: the lifted states
/// started on the dead-reckoned chains bent linearly onto the known far ends, which hold
/// `p[N]`, `q[N]`). Both read `ell0 = |q0 - p0|` and `ell` over `1..=N`.
pub fn stage2_json(obs: &CorridorObs, known: [Point; 4], lifted: bool) -> String {
    let n = obs.cells.len();
    let (phi, ell0) = base(known[0], known[1]);
    let (pn, qn) = (
        local(known[0], phi, known[2]),
        local(known[0], phi, known[3]),
    );
    let mut measured = cell_families(obs);
    measured.insert("ell".into(), cells(obs, |c| &c.ell));
    let mut data = json!({"ell0": ell0});
    let mut free = json!({});
    if lifted {
        let (hp, mut p, hq, mut q) = chains(obs, ell0);
        let (ep, eq) = (
            [pn[0] - p[n][0], pn[1] - p[n][1]],
            [qn[0] - q[n][0], qn[1] - q[n][1]],
        );
        for k in 0..=n {
            let f = k as f64 / n as f64;
            p[k] = [p[k][0] + f * ep[0], p[k][1] + f * ep[1]];
            q[k] = [q[k][0] + f * eq[0], q[k][1] + f * eq[1]];
        }
        (p[n], q[n]) = (pn, qn);
        free = states(&hp, &p, &hq, &q);
    } else {
        data["pN"] = json!(pn);
        data["qN"] = json!(qn);
    }
    json!({
        "params": {"N": n},
        "measured": measured,
        "data": data,
        "free": free,
    })
    .to_string()
}

pub fn model_source(name: &str) -> olivar::lang::Source {
    let path = format!("models/{name}");
    olivar::lang::Source::new(path.clone(), std::fs::read_to_string(path).unwrap())
}
