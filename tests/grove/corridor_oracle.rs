//! The hand-coded corridor problems: the oracle the corridor models
//! (`models/stage1_corridor.lsq`, `models/stage2_corridor.lsq`, `grove::corridor_model`) are
//! checked against, and the benches' comparison (`benches/grove_model.rs` includes this file).
//! A copy of what `grove::corridor::build` was before the corridors moved into model files:
//! eight hand-written `Block` types, lifted (headings and positions as free variables with
//! local defining constraints) and inline (the paper's constraints over measured quantities
//! only), written here independently of the model language.
#![allow(dead_code)]

use num_dual::DualNum;
use std::f64::consts::PI;

use olivar::engine::{Block, Problem, VarId};
use olivar::geometry::{rotate, sub};
use olivar::grove::{
    CellVars, CorridorKind, CorridorObs, CorridorProblem, Error, Formulation, Obs, Point,
};

/// The hand-coded builder as an `AdjustSettings::corridor_builder`.
pub fn hand_builder() -> olivar::grove::CorridorBuilder {
    olivar::grove::CorridorBuilder(hand_build)
}

fn cs<D: DualNum<Primitive = f64> + Copy>(h: D) -> (D, D) {
    (h.cos(), h.sin())
}

/// `h - h_prev - turn = 0`; vars `[h_prev, h, turn]`.
struct HeadingStep;
impl Block for HeadingStep {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        out[0] = x[1] - x[0] - x[2];
    }
}

/// `p - p_prev - d u(h) = 0`; vars `[x_prev, y_prev, x, y, d, h]`.
struct PositionStep;
impl Block for PositionStep {
    fn residuals(&self) -> usize {
        2
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let (c, s) = cs(x[5]);
        out[0] = x[2] - x[0] - x[4] * c;
        out[1] = x[3] - x[1] - x[4] * s;
    }
}

/// Basic constraint (3); vars `[alpha, beta, gamma, vartheta]` (+ `[gamma_prev,
/// vartheta_prev]` unless first).
struct Basic {
    first: bool,
}
impl Block for Basic {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let s = x[0] - x[1] + x[2] + x[3];
        out[0] = if self.first { s - PI } else { s - x[4] - x[5] };
    }
}

/// Lifted framing (4): `p - ell u(h + gamma) - q = 0`; vars `[px, py, qx, qy, h, gamma, ell]`.
struct FramingLifted;
impl Block for FramingLifted {
    fn residuals(&self) -> usize {
        2
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let (c, s) = cs(x[4] + x[5]);
        out[0] = x[0] - x[6] * c - x[2];
        out[1] = x[1] - x[6] * s - x[3];
    }
}

/// Rectification (6) in the frame of heading `hp_{n-1}`:
/// `d1 u(alpha) - ell u(alpha + gamma) + delta u(varsigma + gamma_prev) = 0`;
/// vars `[alpha, gamma, d1, ell, delta, varsigma]` (+ `gamma_prev` unless first, where
/// `gamma_0 = pi`).
struct Rectification {
    first: bool,
}
impl Block for Rectification {
    fn residuals(&self) -> usize {
        2
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let (ca, sa) = cs(x[0]);
        let (cg, sg) = cs(x[0] + x[1]);
        let prev = if self.first { D::from(PI) } else { x[6] };
        let (cd, sd) = cs(x[5] + prev);
        out[0] = x[2] * ca - x[3] * cg + x[4] * cd;
        out[1] = x[2] * sa - x[3] * sg + x[4] * sd;
    }
}

/// `R(theta) p - target = 0`; vars `[px, py, theta]`.
struct AlignHeading {
    target: Point,
}
impl Block for AlignHeading {
    fn residuals(&self) -> usize {
        2
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let (c, s) = cs(x[2]);
        out[0] = c * x[0] - s * x[1] - self.target[0];
        out[1] = s * x[0] + c * x[1] - self.target[1];
    }
}

/// End of an inline chain: `(x0, 0) + sum_k len_k u(sum_{i<=k} turn_i)`.
fn chain<D: DualNum<Primitive = f64> + Copy>(turns: &[D], lens: &[D], x0: D) -> (D, D, D) {
    let mut h = D::from(0.0);
    let mut px = x0;
    let mut py = D::from(0.0);
    for (t, l) in turns.iter().zip(lens) {
        h += *t;
        let (c, s) = cs(h);
        px += *l * c;
        py += *l * s;
    }
    (px, py, h)
}

/// Inline alignment: the end of a chain of `n` steps equals `target`, optionally after a
/// rotation by a free `theta`; vars `[turns(n), lens(n), (x0), (theta)]`.
struct AlignInline {
    n: usize,
    has_x0: bool,
    has_theta: bool,
    target: Point,
}
impl Block for AlignInline {
    fn residuals(&self) -> usize {
        2
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let n = self.n;
        let mut k = 2 * n;
        let x0 = if self.has_x0 {
            k += 1;
            x[k - 1]
        } else {
            D::from(0.0)
        };
        let (px, py, _) = chain(&x[..n], &x[n..2 * n], x0);
        if self.has_theta {
            let (c, s) = cs(x[k]);
            out[0] = c * px - s * py - self.target[0];
            out[1] = s * px + c * py - self.target[1];
        } else {
            out[0] = px - self.target[0];
            out[1] = py - self.target[1];
        }
    }
}

/// Inline framing (4): vars `[alpha_1..n, d1_1..n, beta_1..n, d2_1..n, ell_0, gamma_n, ell_n]`.
struct FramingInline {
    n: usize,
}
impl Block for FramingInline {
    fn residuals(&self) -> usize {
        2
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let n = self.n;
        let (px, py, hp) = chain(&x[..n], &x[n..2 * n], D::from(0.0));
        let (qx, qy, _) = chain(&x[2 * n..3 * n], &x[3 * n..4 * n], x[4 * n]);
        let (c, s) = cs(hp + x[4 * n + 1]);
        let ell = x[4 * n + 2];
        out[0] = px - ell * c - qx;
        out[1] = py - ell * s - qy;
    }
}

// ---------------------------------------------------------------------------------------------
// Builders
// ---------------------------------------------------------------------------------------------

/// Raw (dead-reckoning) local chains from the measured means: `(hp, p, hq, q)`, each `0..=N`.
fn raw_chains(obs: &CorridorObs, ell0: f64) -> (Vec<f64>, Vec<Point>, Vec<f64>, Vec<Point>) {
    let n = obs.cells.len();
    let mut hp = vec![0.0; n + 1];
    let mut hq = vec![0.0; n + 1];
    let mut p = vec![[0.0, 0.0]; n + 1];
    let mut q = vec![[ell0, 0.0]; n + 1];
    for (k, c) in obs.cells.iter().enumerate() {
        hp[k + 1] = hp[k] + c.alpha.mean;
        hq[k + 1] = hq[k] + c.beta.mean;
        p[k + 1] = [
            p[k][0] + c.d1.mean * hp[k + 1].cos(),
            p[k][1] + c.d1.mean * hp[k + 1].sin(),
        ];
        q[k + 1] = [
            q[k][0] + c.d2.mean * hq[k + 1].cos(),
            q[k][1] + c.d2.mean * hq[k + 1].sin(),
        ];
    }
    (hp, p, hq, q)
}

fn check_obs(obs: &CorridorObs) -> Result<(), Error> {
    if obs.cells.is_empty() {
        return Err(Error::EmptyCorridor);
    }
    Ok(())
}

fn fin(p: Point) -> bool {
    p[0].is_finite() && p[1].is_finite()
}

/// Build a corridor adjustment of either kind, with the hand-coded blocks.
pub fn hand_build(
    obs: &CorridorObs,
    kind: CorridorKind,
    formulation: Formulation,
) -> Result<CorridorProblem, Error> {
    check_obs(obs)?;
    let n_cells = obs.cells.len();
    let horizontal = matches!(kind, CorridorKind::Horizontal { .. });
    let known: Vec<Point> = match kind {
        CorridorKind::Horizontal { p0, pn } => vec![p0, pn],
        CorridorKind::Vertical { p0, q0, pn, qn } => vec![p0, q0, pn, qn],
        CorridorKind::VerticalMeasured { .. } => {
            return Err(Error::InvalidSettings {
                field: "stage2_ends",
                reason: "the hand-coded oracle holds the ends fixed".into(),
            });
        }
    };
    if !known.iter().all(|p| fin(*p)) {
        return Err(Error::NonFiniteKnown);
    }
    let mut pb = Problem::new();
    let m = |pb: &mut Problem, name: String, o: &Obs| pb.measured(name, o.mean, o.var);

    // Local frame and known data.
    let (ell0, ell0_val, heading, pn_local, qn_local) = match kind {
        CorridorKind::Horizontal { p0, pn } => {
            let ell0 = m(&mut pb, "ell[0]".into(), &obs.ell0);
            let (_, p_raw, _, _) = raw_chains(obs, obs.ell0.mean);
            let raw_end = p_raw[n_cells];
            let chord = sub(pn, p0);
            let theta0 = chord[1].atan2(chord[0]) - raw_end[1].atan2(raw_end[0]);
            let theta0 = if theta0.is_finite() { theta0 } else { 0.0 };
            let th = pb.free("theta", theta0);
            (ell0, obs.ell0.mean, Some(th), None, None)
        }
        CorridorKind::Vertical { p0, q0, pn, qn } => {
            let base = sub(q0, p0);
            let len = base[0].hypot(base[1]);
            if len <= 1e-9 {
                return Err(Error::DegenerateKnown);
            }
            let phi = base[1].atan2(base[0]);
            let ell0 = pb.fixed("ell[0]", len);
            (
                ell0,
                len,
                None,
                Some(rotate(-phi, sub(pn, p0))),
                Some(rotate(-phi, sub(qn, p0))),
            )
        }
        CorridorKind::VerticalMeasured { .. } => unreachable!("refused above"),
    };

    // Measured quantities.
    let mut cells = Vec::with_capacity(n_cells);
    for (k, c) in obs.cells.iter().enumerate() {
        let n = k + 1;
        let cv = CellVars {
            alpha: m(&mut pb, format!("alpha[{n}]"), &c.alpha),
            beta: m(&mut pb, format!("beta[{n}]"), &c.beta),
            gamma: m(&mut pb, format!("gamma[{n}]"), &c.gamma),
            vartheta: m(&mut pb, format!("vartheta[{n}]"), &c.vartheta),
            varsigma: horizontal.then(|| m(&mut pb, format!("varsigma[{n}]"), &c.varsigma)),
            d1: m(&mut pb, format!("d1[{n}]"), &c.d1),
            d2: m(&mut pb, format!("d2[{n}]"), &c.d2),
            delta: horizontal.then(|| m(&mut pb, format!("delta[{n}]"), &c.delta)),
            ell: m(&mut pb, format!("ell[{n}]"), &c.ell),
        };
        cells.push(cv);
    }

    // Basic constraints (3).
    for (k, cv) in cells.iter().enumerate() {
        let n = k + 1;
        if k == 0 {
            pb.add_block(
                format!("basic[{n}]"),
                &[cv.alpha, cv.beta, cv.gamma, cv.vartheta],
                Basic { first: true },
            )?;
        } else {
            let pr = cells[k - 1];
            pb.add_block(
                format!("basic[{n}]"),
                &[
                    cv.alpha,
                    cv.beta,
                    cv.gamma,
                    cv.vartheta,
                    pr.gamma,
                    pr.vartheta,
                ],
                Basic { first: false },
            )?;
        }
    }
    // Rectification (6), horizontal only, local in both formulations.
    if horizontal {
        for (k, cv) in cells.iter().enumerate() {
            let (Some(delta), Some(varsigma)) = (cv.delta, cv.varsigma) else {
                continue;
            };
            let mut vars = vec![cv.alpha, cv.gamma, cv.d1, cv.ell, delta, varsigma];
            if k > 0 {
                vars.push(cells[k - 1].gamma);
            }
            pb.add_block(
                format!("rectification[{}]", k + 1),
                &vars,
                Rectification { first: k == 0 },
            )?;
        }
    }

    let mut p_vars = Vec::new();
    let mut q_vars = Vec::new();
    match formulation {
        Formulation::Lifted => {
            // Initial values: raw chains, bent linearly onto the known ends (vertical).
            let (hp, mut p, hq, mut q) = raw_chains(obs, ell0_val);
            if let (Some(pt), Some(qt)) = (pn_local, qn_local) {
                let (ep, eq) = (sub(pt, p[n_cells]), sub(qt, q[n_cells]));
                for k in 0..=n_cells {
                    let f = k as f64 / n_cells as f64;
                    p[k] = [p[k][0] + f * ep[0], p[k][1] + f * ep[1]];
                    q[k] = [q[k][0] + f * eq[0], q[k][1] + f * eq[1]];
                }
            }
            let zero = pb.fixed("h[0]", 0.0);
            let p0x = pb.fixed("p[0].x", 0.0);
            let p0y = pb.fixed("p[0].y", 0.0);
            let q0y = pb.fixed("q[0].y", 0.0);
            p_vars.push([p0x, p0y]);
            q_vars.push([ell0, q0y]);
            let (mut hp_prev, mut hq_prev) = (zero, zero);
            for (k, cv) in cells.iter().enumerate() {
                let n = k + 1;
                let last = n == n_cells;
                let hpv = pb.free(format!("hp[{n}]"), hp[n]);
                let hqv = pb.free(format!("hq[{n}]"), hq[n]);
                let pv = match (last, pn_local) {
                    (true, Some(t)) => [
                        pb.fixed(format!("p[{n}].x"), t[0]),
                        pb.fixed(format!("p[{n}].y"), t[1]),
                    ],
                    _ => [
                        pb.free(format!("p[{n}].x"), p[n][0]),
                        pb.free(format!("p[{n}].y"), p[n][1]),
                    ],
                };
                let qv = match (last, qn_local) {
                    (true, Some(t)) => [
                        pb.fixed(format!("q[{n}].x"), t[0]),
                        pb.fixed(format!("q[{n}].y"), t[1]),
                    ],
                    _ => [
                        pb.free(format!("q[{n}].x"), q[n][0]),
                        pb.free(format!("q[{n}].y"), q[n][1]),
                    ],
                };
                pb.add_block(
                    format!("hp_def[{n}]"),
                    &[hp_prev, hpv, cv.alpha],
                    HeadingStep,
                )?;
                pb.add_block(
                    format!("hq_def[{n}]"),
                    &[hq_prev, hqv, cv.beta],
                    HeadingStep,
                )?;
                let pp = p_vars[k];
                pb.add_block(
                    format!("p_def[{n}]"),
                    &[pp[0], pp[1], pv[0], pv[1], cv.d1, hpv],
                    PositionStep,
                )?;
                let qp = q_vars[k];
                pb.add_block(
                    format!("q_def[{n}]"),
                    &[qp[0], qp[1], qv[0], qv[1], cv.d2, hqv],
                    PositionStep,
                )?;
                pb.add_block(
                    format!("framing[{n}]"),
                    &[pv[0], pv[1], qv[0], qv[1], hpv, cv.gamma, cv.ell],
                    FramingLifted,
                )?;
                p_vars.push(pv);
                q_vars.push(qv);
                hp_prev = hpv;
                hq_prev = hqv;
            }
            if let (CorridorKind::Horizontal { p0, pn }, Some(th)) = (kind, heading) {
                let pv = p_vars[n_cells];
                pb.add_block(
                    "alignment",
                    &[pv[0], pv[1], th],
                    AlignHeading {
                        target: sub(pn, p0),
                    },
                )?;
            }
        }
        Formulation::Inline => {
            for n in 1..=n_cells {
                let cs = &cells[..n];
                let mut vars: Vec<VarId> = cs.iter().map(|c| c.alpha).collect();
                vars.extend(cs.iter().map(|c| c.d1));
                vars.extend(cs.iter().map(|c| c.beta));
                vars.extend(cs.iter().map(|c| c.d2));
                vars.extend([ell0, cells[n - 1].gamma, cells[n - 1].ell]);
                pb.add_block(format!("framing[{n}]"), &vars, FramingInline { n })?;
            }
            let alpha: Vec<VarId> = cells.iter().map(|c| c.alpha).collect();
            let d1: Vec<VarId> = cells.iter().map(|c| c.d1).collect();
            let mut pvars = [alpha, d1].concat();
            match (kind, heading) {
                (CorridorKind::Horizontal { p0, pn }, Some(th)) => {
                    pvars.push(th);
                    pb.add_block(
                        "alignment",
                        &pvars,
                        AlignInline {
                            n: n_cells,
                            has_x0: false,
                            has_theta: true,
                            target: sub(pn, p0),
                        },
                    )?;
                }
                _ => {
                    if let (Some(pt), Some(qt)) = (pn_local, qn_local) {
                        pb.add_block(
                            "alignment_p",
                            &pvars,
                            AlignInline {
                                n: n_cells,
                                has_x0: false,
                                has_theta: false,
                                target: pt,
                            },
                        )?;
                        let mut qvars: Vec<VarId> = cells.iter().map(|c| c.beta).collect();
                        qvars.extend(cells.iter().map(|c| c.d2));
                        qvars.push(ell0);
                        pb.add_block(
                            "alignment_q",
                            &qvars,
                            AlignInline {
                                n: n_cells,
                                has_x0: true,
                                has_theta: false,
                                target: qt,
                            },
                        )?;
                    }
                }
            }
        }
    }
    Ok(CorridorProblem {
        problem: pb,
        kind,
        formulation,
        obs: obs.clone(),
        ell0,
        cells,
        heading,
        p_vars: p_vars.into_iter().map(Some).collect(),
        q_vars: q_vars.into_iter().map(Some).collect(),
        covariances: true,
    })
}
