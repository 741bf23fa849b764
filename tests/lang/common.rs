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

/// Data file of `models/horizontal_corridor.lsq`.
pub fn horizontal_json(obs: &CorridorObs, p0: Point, pn: Point) -> String {
    let mut ell_v = vec![obs.ell0.mean];
    let mut ell_var = vec![obs.ell0.var];
    ell_v.extend(obs.cells.iter().map(|c| c.ell.mean));
    ell_var.extend(obs.cells.iter().map(|c| c.ell.var));
    json!({
        "params": {"N": obs.cells.len()},
        "measured": {
            "alpha": cells(obs, |c| &c.alpha),
            "beta": cells(obs, |c| &c.beta),
            "gamma": cells(obs, |c| &c.gamma),
            "vartheta": cells(obs, |c| &c.vartheta),
            "varsigma": cells(obs, |c| &c.varsigma),
            "d1": cells(obs, |c| &c.d1),
            "d2": cells(obs, |c| &c.d2),
            "delta": cells(obs, |c| &c.delta),
            "ell": fam(ell_v, ell_var),
        },
        "data": {"p0w": p0, "pNw": pn},
    })
    .to_string()
}

/// Data file of `models/vertical_corridor.lsq`.
pub fn vertical_json(obs: &CorridorObs, known: [Point; 4]) -> String {
    let n = obs.cells.len();
    let inner = &obs.cells[..n - 1];
    json!({
        "params": {"N": n},
        "measured": {
            "alpha": cells(obs, |c| &c.alpha),
            "beta": cells(obs, |c| &c.beta),
            "gamma": cells(obs, |c| &c.gamma),
            "vartheta": cells(obs, |c| &c.vartheta),
            "d1": cells(obs, |c| &c.d1),
            "d2": cells(obs, |c| &c.d2),
            "ell": fam(inner.iter().map(|c| c.ell.mean).collect(), inner.iter().map(|c| c.ell.var).collect()),
        },
        "data": {"p0w": known[0], "q0w": known[1], "pNw": known[2], "qNw": known[3]},
    })
    .to_string()
}

pub fn model_source(name: &str) -> olivar::lang::Source {
    let path = format!("models/{name}");
    olivar::lang::Source::new(path.clone(), std::fs::read_to_string(path).unwrap())
}
