//! One corridor adjustment (Section 5.1 horizontal, Section 5.2 vertical) as an engine
//! [`Problem`], in two formulations: [`Formulation::Lifted`] and [`Formulation::Inline`].
//!
//! # Frames
//!
//! Every corridor is adjusted in its *local* frame (design.md section 5): origin `p_0`, abscissa
//! along `p_0 -> q_0`, so `hp_0 = hq_0 = 0`, `q_0 = (ell_0, 0)`. The caller gives the known trees
//! in an *outer* frame (the grove frame, or the mirrored frame of a turned stage-1 corridor);
//! the outer position of a local point `x` is `P_0 + R(theta) x`, where `theta` is the outer
//! heading of the base `p_0 -> q_0`.
//!
//! # Horizontal (Section 5.1)
//!
//! Measured: `alpha, beta, gamma, vartheta, varsigma, d1, d2, delta, ell` of every cell and
//! `ell_0`. Known: only `P_0` and `P_N` (outer frame). Constraints:
//! - basic (3): `alpha_1 - beta_1 + gamma_1 + vartheta_1 = pi`,
//!   `alpha_n - beta_n + gamma_n + vartheta_n - gamma_{n-1} - vartheta_{n-1} = 0`;
//! - framing (4): `p_n - ell_n u(hp_n + gamma_n) = q_n`;
//! - rectification (6), in the rotated local form the paper derives from (4):
//!   `d1_n u(alpha_n) - ell_n u(alpha_n + gamma_n) + delta_n u(varsigma_n + gamma_{n-1}) = 0`
//!   with `gamma_0 = pi`;
//! - alignment (5) with the **stage-1 gauge**: the base heading `theta` is unknown in the outer
//!   frame (only `P_0`, `P_N` are surveyed), so `theta` is a free unknown and alignment reads
//!   `R(theta) p_N = P_N - P_0` (2 rows, 1 extra unknown: effectively the chord length). The
//!   redundancy is `5N + 1`.
//!
//! # Vertical (Section 5.2)
//!
//! Measured: `alpha, beta, gamma, vartheta, d1, d2` and `ell_1..ell_N` (no `varsigma`, `delta`,
//! `ell_0`, as in the paper). Known: `P_0, Q_0, P_N, Q_N`, hence the local frame and
//! `ell_0 = |Q_0 - P_0|`. Constraints: basic (3), framing (4) for `n = 1..N`, alignment (5) and
//! (9) read `p_N = P_N`, `q_N = Q_N` (local frame; the printed (9) is a typo).
//!
//! **Redundancy trap.** The paper drops `ell_N` (known from `P_N, Q_N`); then one row of `f_N`
//! is implied by the alignments and the constraint Jacobian loses rank. We keep `ell_N` as a
//! measured quantity instead: the full `f_N` stays, its radial row fixes the correction of
//! `ell_N` (the measured last rung is checked against the known ends), and the constraint
//! set has full rank `3N + 4`. There is no reduced row and hence no spurious reversed-rung
//! branch.
//!
//! # Formulations
//!
//! - [`Formulation::Lifted`]: headings `hp_n, hq_n` and positions `p_n, q_n` are free
//!   variables with local defining constraints `hp_n = hp_{n-1} + alpha_n`,
//!   `p_n = p_{n-1} + d1_n u(hp_n)` (and likewise for `q` with `beta, d2`): every block reads
//!   O(1) variables, the KKT matrix is banded.
//! - [`Formulation::Inline`]: the constraints read only the measured quantities (and `theta`);
//!   `p_n` and `q_n` are substituted, so framing `n` reads `4n + 3` variables (the paper's
//!   14N+3 system): a dense lower-triangular Jacobian.
//!
//! Both are built from model files ([`corridor_model`]): lifted from `models/stage1_corridor.lsq`
//! and `models/stage2_corridor.lsq` (or replacements, [`build_with`]), inline from
//! `models/stage1_corridor_inline.lsq` and `models/stage2_corridor_inline.lsq`.

use super::Error;
use super::corridor_model::{self, CorridorModels, Stage};
use super::types::{CellObs, CorridorObs, Obs, Point};
use crate::engine::{self, Problem, Solution, VarId};
use crate::geometry::{rotate, sub};

/// A solver of engine problems (the engine's [`engine::solve`], or a test oracle).
pub(crate) type SolveFn<'a> =
    &'a dyn Fn(&Problem, &engine::Settings) -> Result<Solution, engine::Error>;

/// A corridor problem builder: [`build`] (the shipped models), a closure over
/// [`build_with`] (other models), or a hand-written oracle in the tests.
pub type BuildFn<'a> =
    &'a dyn Fn(&CorridorObs, CorridorKind, Formulation) -> Result<CorridorProblem, Error>;

/// How the corridor constraints are written: [`Formulation::Lifted`] keeps headings and
/// positions as free variables with local defining constraints (banded KKT),
/// [`Formulation::Inline`] writes the constraints over measured quantities only (the paper's
/// formulation). The model language's formulation, one concept for both.
pub use crate::lang::Formulation;

/// Which corridor adjustment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CorridorKind {
    /// Section 5.1: only `p_0` and `p_N` known (outer frame); base heading free.
    Horizontal {
        /// Known `p_0`.
        p0: Point,
        /// Known `p_N`.
        pn: Point,
    },
    /// Section 5.2: the four extremal trees known (outer frame).
    Vertical {
        /// Known `p_0`.
        p0: Point,
        /// Known `q_0`.
        q0: Point,
        /// Known `p_N`.
        pn: Point,
        /// Known `q_N`.
        qn: Point,
    },
    /// Section 5.2 with the four extremal trees measured, not known
    /// ([`crate::grove::Stage2Ends::Measured`], `models/stage2_corridor_measured.lsq`, lifted
    /// only): each observed at `ends` with its covariance. An end without a covariance (a
    /// surveyed corner) is known and held. The local frame is that of `ends[0]`, `ends[1]`.
    VerticalMeasured {
        /// `p_0, q_0, p_N, q_N` as observed (stage 1's estimates), outer frame.
        ends: [Point; 4],
        /// Their covariances (m^2, outer frame; `None`: known).
        covs: [Option<[[f64; 2]; 2]>; 4],
    },
}

/// Variable ids of one cell's measured quantities (`None`: not part of this adjustment).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellVars {
    /// alpha_n.
    pub alpha: VarId,
    /// beta_n.
    pub beta: VarId,
    /// gamma_n.
    pub gamma: VarId,
    /// vartheta_n.
    pub vartheta: VarId,
    /// varsigma_n (horizontal only).
    pub varsigma: Option<VarId>,
    /// d1_n.
    pub d1: VarId,
    /// d2_n.
    pub d2: VarId,
    /// delta_n (horizontal only).
    pub delta: Option<VarId>,
    /// ell_n.
    pub ell: VarId,
}

/// An engine problem for one corridor, with the ids needed to read the results back.
#[derive(Clone)]
pub struct CorridorProblem {
    /// The engine problem.
    pub problem: Problem,
    /// Which adjustment.
    pub kind: CorridorKind,
    /// Which formulation.
    pub formulation: Formulation,
    /// The measurements the problem was built from.
    pub obs: CorridorObs,
    /// `ell_0`: a measured variable (horizontal) or a fixed one (vertical, `|Q_0 - P_0|`).
    pub ell0: VarId,
    /// Per cell, `cells[n - 1]`.
    pub cells: Vec<CellVars>,
    /// The free base heading `theta` (horizontal: outer frame; vertical with measured ends:
    /// the local frame's; `None` otherwise).
    pub heading: Option<VarId>,
    /// Lifted only: local position variables `[x, y]` of `p_0..p_N` (free, or fixed where
    /// known; `None` for the local origin `p_0`, which is no variable unless the ends are
    /// measured).
    pub p_vars: Vec<Option<[VarId; 2]>>,
    /// Lifted only: local position variables of `q_0..q_N` (`None` for `q_0 = (ell_0, 0)`).
    pub q_vars: Vec<Option<[VarId; 2]>>,
    /// Whether [`CorridorProblem::read`] computes position covariances (three KKT solves per
    /// tree). Default true.
    pub covariances: bool,
}

/// The result of a corridor adjustment.
#[derive(Clone)]
pub struct CorridorSolution {
    /// Corrected quantities (means replaced by adjusted values; variances and counts kept;
    /// quantities outside the adjustment keep their raw means).
    pub corrected: CorridorObs,
    /// Left row `p_0..p_N`, outer frame.
    pub p: Vec<Point>,
    /// Right row `q_0..q_N`, outer frame.
    pub q: Vec<Point>,
    /// Covariance of each `p_n` in the outer frame (lifted formulation, when the engine
    /// provides covariances; `None` for known trees and otherwise).
    pub p_cov: Vec<Option<[[f64; 2]; 2]>>,
    /// Covariance of each `q_n`, as `p_cov`.
    pub q_cov: Vec<Option<[[f64; 2]; 2]>>,
    /// Outer heading of the local abscissa `p_0 -> q_0`, radians.
    pub base_heading: f64,
    /// The engine's solution (status, statistics, multipliers).
    pub solution: Solution,
    /// Ids of the measured quantities (as [`CorridorProblem::cells`]), to read statistics.
    pub cells: Vec<CellVars>,
    /// Id of `ell_0` (measured in the horizontal case, fixed in the vertical one).
    pub ell0: VarId,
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

/// Raw dead-reckoning rows of a corridor in its local frame (origin `p_0`, abscissa along the
/// base), chained from the measured `alpha, d1` and `beta, d2`, `q_0 = (ell_0, 0)`.
pub fn dead_reckoning_local(obs: &CorridorObs) -> (Vec<Point>, Vec<Point>) {
    let (_, p, _, q) = raw_chains(obs, obs.ell0.mean);
    (p, q)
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

/// Build the horizontal adjustment (Section 5.1) of a corridor whose left row runs from the
/// known `p0` to the known `pn` (outer frame).
pub fn horizontal(
    obs: &CorridorObs,
    p0: Point,
    pn: Point,
    formulation: Formulation,
) -> Result<CorridorProblem, Error> {
    build(obs, CorridorKind::Horizontal { p0, pn }, formulation)
}

/// Build the vertical adjustment (Section 5.2) of a corridor with its four extremal trees
/// known (outer frame).
pub fn vertical(
    obs: &CorridorObs,
    [p0, q0, pn, qn]: [Point; 4],
    formulation: Formulation,
) -> Result<CorridorProblem, Error> {
    build(obs, CorridorKind::Vertical { p0, q0, pn, qn }, formulation)
}

/// Build a corridor adjustment of either kind, lifted from the shipped corridor models.
pub fn build(
    obs: &CorridorObs,
    kind: CorridorKind,
    formulation: Formulation,
) -> Result<CorridorProblem, Error> {
    build_with(&CorridorModels::shipped()?, obs, kind, formulation)
}

/// The local frame of a corridor adjustment and what it knows there.
struct Frame {
    /// `ell_0`: measured (horizontal) or `|Q_0 - P_0|` (vertical).
    ell0: f64,
    /// Horizontal: the starting outer heading of the base, turning the raw chain onto the chord.
    theta0: f64,
    /// Vertical: the known far ends `p_N`, `q_N` in the local frame.
    ends: Option<(Point, Point)>,
    /// Vertical with measured ends: `p_0, q_0, p_N, q_N` and their covariances, local frame.
    measured: Option<corridor_model::LocalEnds>,
}

impl Frame {
    fn new(obs: &CorridorObs, kind: CorridorKind) -> Result<Self, Error> {
        check_obs(obs)?;
        let known: Vec<Point> = match kind {
            CorridorKind::Horizontal { p0, pn } => vec![p0, pn],
            CorridorKind::Vertical { p0, q0, pn, qn } => vec![p0, q0, pn, qn],
            CorridorKind::VerticalMeasured { ends, .. } => ends.to_vec(),
        };
        if !known.iter().all(|p| fin(*p)) {
            return Err(Error::NonFiniteKnown);
        }
        match kind {
            CorridorKind::Horizontal { p0, pn } => {
                let (_, p_raw, _, _) = raw_chains(obs, obs.ell0.mean);
                let raw_end = p_raw[obs.cells.len()];
                let chord = sub(pn, p0);
                let theta0 = chord[1].atan2(chord[0]) - raw_end[1].atan2(raw_end[0]);
                Ok(Self {
                    ell0: obs.ell0.mean,
                    theta0: if theta0.is_finite() { theta0 } else { 0.0 },
                    ends: None,
                    measured: None,
                })
            }
            CorridorKind::Vertical { p0, q0, pn, qn } => {
                let (len, phi) = base_of(p0, q0)?;
                Ok(Self {
                    ell0: len,
                    theta0: 0.0,
                    ends: Some((rotate(-phi, sub(pn, p0)), rotate(-phi, sub(qn, p0)))),
                    measured: None,
                })
            }
            CorridorKind::VerticalMeasured { ends, covs } => {
                let (len, phi) = base_of(ends[0], ends[1])?;
                let at = ends.map(|x| rotate(-phi, sub(x, ends[0])));
                let (s, c) = (-phi).sin_cos();
                let cov = covs.map(|cv| cv.map(|cv| propagate(&[[c, -s], [s, c]], &cv.concat())));
                Ok(Self {
                    ell0: len,
                    theta0: 0.0,
                    ends: Some((at[2], at[3])),
                    measured: Some(corridor_model::LocalEnds { at, cov }),
                })
            }
        }
    }
}

/// The length and outer heading of a vertical corridor's base `p0 -> q0`.
fn base_of(p0: Point, q0: Point) -> Result<(f64, f64), Error> {
    let base = sub(q0, p0);
    let len = base[0].hypot(base[1]);
    if len <= 1e-9 {
        return Err(Error::DegenerateKnown);
    }
    Ok((len, base[1].atan2(base[0])))
}

/// Build a corridor adjustment of either kind: [`Formulation::Lifted`] from `models` (stage 1's
/// model for a horizontal corridor, stage 2's for a vertical one).
pub fn build_with(
    models: &CorridorModels,
    obs: &CorridorObs,
    kind: CorridorKind,
    formulation: Formulation,
) -> Result<CorridorProblem, Error> {
    let frame = Frame::new(obs, kind)?;
    if frame.measured.is_some() && formulation == Formulation::Inline {
        return Err(Error::InvalidSettings {
            field: "stage2_ends",
            reason: "measured stage-2 ends need the lifted formulation (there is no inline \
                     model of them)"
                .into(),
        });
    }
    match formulation {
        Formulation::Lifted => lifted(models, obs, kind, &frame),
        Formulation::Inline => inline(obs, kind, &frame),
    }
}

/// The lifted corridor problem from its model, started on the raw chains (vertical: bent
/// linearly onto the known far ends).
fn lifted(
    models: &CorridorModels,
    obs: &CorridorObs,
    kind: CorridorKind,
    frame: &Frame,
) -> Result<CorridorProblem, Error> {
    let n_cells = obs.cells.len();
    let (hp, mut p, hq, mut q) = raw_chains(obs, frame.ell0);
    if let Some((pt, qt)) = frame.ends {
        let (ep, eq) = (sub(pt, p[n_cells]), sub(qt, q[n_cells]));
        for k in 0..=n_cells {
            let f = k as f64 / n_cells as f64;
            p[k] = [p[k][0] + f * ep[0], p[k][1] + f * ep[1]];
            q[k] = [q[k][0] + f * eq[0], q[k][1] + f * eq[1]];
        }
        p[n_cells] = pt;
        q[n_cells] = qt;
    }
    let (stage, data) = match kind {
        CorridorKind::Horizontal { p0, pn } => (Stage::One, sub(pn, p0)),
        CorridorKind::Vertical { .. } | CorridorKind::VerticalMeasured { .. } => {
            (Stage::Two, [frame.ell0, 0.0])
        }
    };
    let start = corridor_model::Start {
        theta: frame.theta0,
        hp: hp[1..].to_vec(),
        hq: hq[1..].to_vec(),
        p: p[1..].to_vec(),
        q: q[1..].to_vec(),
        data,
    };
    let b = match &frame.measured {
        Some(ends) => corridor_model::build_measured_ends(obs, &start, ends)?,
        None => corridor_model::build(models.of(stage), obs, &start)?,
    };
    Ok(from_built(b, obs, kind, stage, Formulation::Lifted))
}

/// A corridor problem from a model-built one: the measured families' ids per cell and the
/// trees' ids (lifted only).
fn from_built(
    b: corridor_model::Built,
    obs: &CorridorObs,
    kind: CorridorKind,
    stage: Stage,
    formulation: Formulation,
) -> CorridorProblem {
    let n_cells = obs.cells.len();
    let m = &b.measured;
    let cells = (0..n_cells)
        .map(|k| match stage {
            Stage::One => CellVars {
                alpha: m[0][k],
                beta: m[1][k],
                gamma: m[2][k],
                vartheta: m[3][k],
                varsigma: Some(m[4][k]),
                d1: m[5][k],
                d2: m[6][k],
                delta: Some(m[7][k]),
                ell: m[8][k + 1],
            },
            Stage::Two => CellVars {
                alpha: m[0][k],
                beta: m[1][k],
                gamma: m[2][k],
                vartheta: m[3][k],
                varsigma: None,
                d1: m[4][k],
                d2: m[5][k],
                delta: None,
                ell: m[6][k],
            },
        })
        .collect();
    // p_1..p_N, or p_0..p_N (measured ends: the first tree is a variable too).
    let rows = |ids: Vec<[VarId; 2]>| -> Vec<Option<[VarId; 2]>> {
        if ids.is_empty() {
            return Vec::new();
        }
        let first = (ids.len() == n_cells).then_some(None);
        first.into_iter().chain(ids.into_iter().map(Some)).collect()
    };
    CorridorProblem {
        problem: b.problem,
        kind,
        formulation,
        obs: obs.clone(),
        ell0: b.ell0,
        cells,
        heading: b.heading,
        p_vars: rows(b.p),
        q_vars: rows(b.q),
        covariances: true,
    }
}

/// The inline corridor problem from its shipped inline model.
fn inline(obs: &CorridorObs, kind: CorridorKind, frame: &Frame) -> Result<CorridorProblem, Error> {
    let (stage, data) = match kind {
        CorridorKind::Horizontal { p0, pn } => (Stage::One, sub(pn, p0)),
        CorridorKind::Vertical { .. } | CorridorKind::VerticalMeasured { .. } => {
            (Stage::Two, [frame.ell0, 0.0])
        }
    };
    let start = corridor_model::Start {
        theta: frame.theta0,
        hp: Vec::new(),
        hq: Vec::new(),
        p: Vec::new(),
        q: Vec::new(),
        data,
    };
    let b = corridor_model::build_inline(stage, obs, &start, frame.ends)?;
    Ok(from_built(b, obs, kind, stage, Formulation::Inline))
}

impl CorridorProblem {
    /// The outer position of the local origin `p_0`.
    pub fn origin(&self) -> Point {
        match self.kind {
            CorridorKind::Horizontal { p0, .. } | CorridorKind::Vertical { p0, .. } => p0,
            CorridorKind::VerticalMeasured { ends, .. } => ends[0],
        }
    }

    /// Solve with the engine and read the results back.
    pub fn solve(&self, settings: &engine::Settings) -> Result<CorridorSolution, Error> {
        self.solve_with(&engine::solve, settings)
    }

    pub(crate) fn solve_with(
        &self,
        solver: SolveFn<'_>,
        settings: &engine::Settings,
    ) -> Result<CorridorSolution, Error> {
        let sol = match solver(&self.problem, settings) {
            // Fallback: the engine's reduced KKT (measured block eliminated) can hit an exact
            // zero pivot on the lifted horizontal corridor; the full KKT system is regular.
            Err(engine::Error::Factorization(_)) if settings.kkt != engine::KktStrategy::Full => {
                let full = engine::Settings {
                    kkt: engine::KktStrategy::Full,
                    ..settings.clone()
                };
                solver(&self.problem, &full)?
            }
            other => other?,
        };
        Ok(self.read(sol))
    }

    /// Read a solution of [`CorridorProblem::problem`] back into corrected quantities and
    /// outer-frame positions.
    pub fn read(&self, sol: Solution) -> CorridorSolution {
        let v = |id: VarId| sol.values.get(id.0).copied().unwrap_or(f64::NAN);
        let upd = |o: &Obs, id: Option<VarId>| Obs {
            mean: id.map_or(o.mean, v),
            ..*o
        };
        let cells: Vec<CellObs> = self
            .obs
            .cells
            .iter()
            .zip(&self.cells)
            .map(|(o, cv)| CellObs {
                alpha: upd(&o.alpha, Some(cv.alpha)),
                beta: upd(&o.beta, Some(cv.beta)),
                gamma: upd(&o.gamma, Some(cv.gamma)),
                vartheta: upd(&o.vartheta, Some(cv.vartheta)),
                varsigma: upd(&o.varsigma, cv.varsigma),
                d1: upd(&o.d1, Some(cv.d1)),
                d2: upd(&o.d2, Some(cv.d2)),
                delta: upd(&o.delta, cv.delta),
                ell: upd(&o.ell, Some(cv.ell)),
            })
            .collect();
        let ell0_val = v(self.ell0);
        let corrected = CorridorObs {
            ell0: match self.kind {
                CorridorKind::Horizontal { .. } => upd(&self.obs.ell0, Some(self.ell0)),
                CorridorKind::Vertical { .. } | CorridorKind::VerticalMeasured { .. } => {
                    self.obs.ell0
                }
            },
            cells,
        };
        let (_, mut p_loc, _, mut q_loc) = raw_chains(&corrected, ell0_val);
        let (theta, base_heading) = match (self.kind, self.heading) {
            (CorridorKind::Horizontal { .. }, Some(h)) => (v(h), v(h)),
            (CorridorKind::Vertical { p0, q0, .. }, _) => {
                let b = sub(q0, p0);
                let phi = b[1].atan2(b[0]);
                (phi, phi)
            }
            (CorridorKind::VerticalMeasured { ends, .. }, h) => {
                // The ends moved: the trees are the lifted variables themselves (they meet
                // the chains to the feasibility tolerance).
                let b = sub(ends[1], ends[0]);
                let phi = b[1].atan2(b[0]);
                let at = |x: &Option<[VarId; 2]>| x.map_or([f64::NAN; 2], |x| [v(x[0]), v(x[1])]);
                p_loc = self.p_vars.iter().map(at).collect();
                q_loc = self.q_vars.iter().map(at).collect();
                (phi, phi + h.map_or(0.0, v))
            }
            _ => (0.0, 0.0),
        };
        let o = self.origin();
        let outer = |x: Point| {
            let r = rotate(theta, x);
            [o[0] + r[0], o[1] + r[1]]
        };
        // Positions are chained from the corrected quantities, so a known tree is reproduced
        // only as well as the constraints close (a check, not an assignment).
        let p: Vec<Point> = p_loc.iter().map(|x| outer(*x)).collect();
        let q: Vec<Point> = q_loc.iter().map(|x| outer(*x)).collect();
        let (p_cov, q_cov) = self.covariances(&sol, theta, &p_loc, &q_loc);
        CorridorSolution {
            corrected,
            p,
            q,
            p_cov,
            q_cov,
            base_heading,
            solution: sol,
            cells: self.cells.clone(),
            ell0: self.ell0,
        }
    }

    /// Outer-frame covariances of the lifted position variables (with the heading's
    /// uncertainty propagated in the horizontal case).
    #[allow(clippy::type_complexity)]
    fn covariances(
        &self,
        sol: &Solution,
        theta: f64,
        p_loc: &[Point],
        q_loc: &[Point],
    ) -> (Vec<Option<[[f64; 2]; 2]>>, Vec<Option<[[f64; 2]; 2]>>) {
        let n = p_loc.len();
        let none = || (vec![None; n], vec![None; q_loc.len()]);
        if self.formulation != Formulation::Lifted || !sol.converged() || !self.covariances {
            return none();
        }
        let is_free = |id: VarId| {
            matches!(
                self.problem.variables()[id.0].kind,
                engine::VarKind::Free { .. }
            )
        };
        // Every free tree's variables (with the heading) in one query: one selected inversion
        // for all of them, not three solves per tree.
        let rows = |vars: &[Option<[VarId; 2]>], loc: &[Point], first: usize| {
            vars.iter()
                .zip(loc)
                .enumerate()
                .filter_map(|(i, (v, l))| v.filter(|v| is_free(v[0])).map(|v| (first + i, v, *l)))
                .collect::<Vec<_>>()
        };
        // The outer heading is a variable only in the horizontal case.
        let horizontal = match self.kind {
            CorridorKind::Horizontal { .. } => self.heading,
            _ => None,
        };
        let mut trees: Vec<(usize, [VarId; 2], Point)> = rows(&self.p_vars, p_loc, 0);
        trees.extend(rows(&self.q_vars, q_loc, n));
        let sets: Vec<Vec<VarId>> = trees
            .iter()
            .map(|(_, v, _)| match horizontal {
                Some(h) => vec![v[0], v[1], h],
                None => vec![v[0], v[1]],
            })
            .collect();
        let Ok(covs) = sol.covariances(&sets) else {
            return none();
        };
        let (s, c) = theta.sin_cos();
        let mut out = vec![None; n + q_loc.len()];
        for ((i, _, loc), cov) in trees.into_iter().zip(covs) {
            out[i] = Some(match horizontal {
                Some(_) => {
                    // d outer / d (x, y, theta) = [R, R' loc]
                    let j = [
                        [c, -s, -s * loc[0] - c * loc[1]],
                        [s, c, c * loc[0] - s * loc[1]],
                    ];
                    propagate(&j, &cov)
                }
                None => propagate(&[[c, -s], [s, c]], &cov),
            });
        }
        let q_cov = out.split_off(n);
        let p_cov = out;
        (p_cov, q_cov)
    }
}

/// `J C J^T` for a 2 x k Jacobian and a row-major k x k covariance.
pub(crate) fn propagate<const K: usize>(j: &[[f64; K]; 2], cov: &[f64]) -> [[f64; 2]; 2] {
    let mut out = [[0.0; 2]; 2];
    for (a, ja) in j.iter().enumerate() {
        for (b, jb) in j.iter().enumerate() {
            let mut s = 0.0;
            for (r, jr) in ja.iter().enumerate() {
                for (t, jt) in jb.iter().enumerate() {
                    s += jr * cov.get(r * K + t).copied().unwrap_or(0.0) * jt;
                }
            }
            out[a][b] = s;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grove::corridor_obs_exact;

    fn irregular(n: usize) -> (Vec<Point>, Vec<Point>) {
        let p = (0..=n)
            .map(|k| {
                let k = k as f64;
                [
                    0.1 * (k * 1.3).sin() + 0.02 * k,
                    4.0 * k + 0.2 * (k * 0.7).cos(),
                ]
            })
            .collect();
        let q = (0..=n)
            .map(|k| {
                let k = k as f64;
                [
                    6.0 + 0.15 * (k * 0.9).cos(),
                    4.0 * k + 0.1 * (k * 2.1).sin() + 0.3,
                ]
            })
            .collect();
        (p, q)
    }

    /// Local frame of a corridor: origin p0, abscissa along p0 -> q0.
    fn local(p: &[Point], q: &[Point]) -> (Vec<Point>, Vec<Point>) {
        let b = sub(q[0], p[0]);
        let phi = b[1].atan2(b[0]);
        let f = |x: &Point| rotate(-phi, sub(*x, p[0]));
        (p.iter().map(f).collect(), q.iter().map(f).collect())
    }

    fn residual_norm(cp: &CorridorProblem, values: &[f64]) -> f64 {
        (0..cp.problem.num_blocks())
            .flat_map(|b| {
                cp.problem
                    .eval_block(engine::BlockId(b), values)
                    .unwrap_or_default()
            })
            .fold(0.0, |a: f64, r| a.max(r.abs()))
    }

    /// Values of all variables at the exact geometry.
    fn exact_values(cp: &CorridorProblem, p: &[Point], q: &[Point], theta: f64) -> Vec<f64> {
        let (pl, ql) = local(p, q);
        let mut vals: Vec<f64> = cp
            .problem
            .variables()
            .iter()
            .map(|v| match v.kind {
                engine::VarKind::Measured { obs, .. } => obs,
                engine::VarKind::Free { init } => init,
                engine::VarKind::Fixed { value } => value,
            })
            .collect();
        if let Some(h) = cp.heading {
            vals[h.0] = theta;
        }
        for (k, (pv, qv)) in cp.p_vars.iter().zip(&cp.q_vars).enumerate() {
            if let (Some(pv), Some(qv)) = (pv, qv) {
                vals[pv[0].0] = pl[k][0];
                vals[pv[1].0] = pl[k][1];
                vals[qv[0].0] = ql[k][0];
                vals[qv[1].0] = ql[k][1];
            }
        }
        // Headings.
        for (i, v) in cp.problem.variables().iter().enumerate() {
            if let Some(rest) = v.name.strip_prefix("hp[") {
                let n: usize = rest.trim_end_matches(']').parse().unwrap();
                let d = sub(pl[n], pl[n - 1]);
                let h: f64 = d[1].atan2(d[0]);
                vals[i] = h;
            }
            if let Some(rest) = v.name.strip_prefix("hq[") {
                let n: usize = rest.trim_end_matches(']').parse().unwrap();
                let d = sub(ql[n], ql[n - 1]);
                vals[i] = d[1].atan2(d[0]);
            }
        }
        vals
    }

    #[test]
    fn exact_geometry_satisfies_every_constraint() {
        let (p, q) = irregular(7);
        let obs = corridor_obs_exact(&p, &q, 1e-6, 1e-4).unwrap();
        let b = sub(q[0], p[0]);
        let theta = b[1].atan2(b[0]);
        for f in [Formulation::Lifted, Formulation::Inline] {
            let h = horizontal(&obs, p[0], p[7], f).unwrap();
            let vals = exact_values(&h, &p, &q, theta);
            assert!(residual_norm(&h, &vals) < 1e-12, "{f:?} horizontal");
            let v = vertical(&obs, [p[0], q[0], p[7], q[7]], f).unwrap();
            let vals = exact_values(&v, &p, &q, theta);
            assert!(residual_norm(&v, &vals) < 1e-12, "{f:?} vertical");
        }
    }

    #[test]
    fn constraint_counts_match_the_redundancy() {
        let (p, q) = irregular(5);
        let obs = corridor_obs_exact(&p, &q, 1e-6, 1e-4).unwrap();
        let n = 5;
        let h = horizontal(&obs, p[0], p[n], Formulation::Inline).unwrap();
        // basic N + framing 2N + rectification 2N + alignment 2 = 5N + 2 rows, one free theta.
        assert_eq!(h.problem.num_constraints(), 5 * n + 2);
        let v = vertical(&obs, [p[0], q[0], p[n], q[n]], Formulation::Inline).unwrap();
        assert_eq!(v.problem.num_constraints(), 3 * n + 4);
        let l = vertical(&obs, [p[0], q[0], p[n], q[n]], Formulation::Lifted).unwrap();
        let free = l
            .problem
            .variables()
            .iter()
            .filter(|v| matches!(v.kind, engine::VarKind::Free { .. }))
            .count();
        assert_eq!(l.problem.num_constraints() - free, 3 * n + 4);
    }

    #[test]
    fn read_back_of_exact_values_reproduces_the_trees() {
        let (p, q) = irregular(6);
        let obs = corridor_obs_exact(&p, &q, 1e-6, 1e-4).unwrap();
        let v = vertical(&obs, [p[0], q[0], p[6], q[6]], Formulation::Inline).unwrap();
        let (pl, ql) = dead_reckoning_local(&obs);
        let (tl, tq) = local(&p, &q);
        for k in 0..=6 {
            assert!((pl[k][0] - tl[k][0]).abs() < 1e-12 && (pl[k][1] - tl[k][1]).abs() < 1e-12);
            assert!((ql[k][0] - tq[k][0]).abs() < 1e-12 && (ql[k][1] - tq[k][1]).abs() < 1e-12);
        }
        assert_eq!(v.cells.len(), 6);
    }

    #[test]
    fn empty_corridor_is_an_error() {
        let obs = CorridorObs {
            ell0: Obs {
                mean: 6.0,
                var: 1e-4,
                n: 10,
            },
            cells: vec![],
        };
        assert!(matches!(
            horizontal(&obs, [0.0, 0.0], [0.0, 1.0], Formulation::Lifted),
            Err(Error::EmptyCorridor)
        ));
    }
}
