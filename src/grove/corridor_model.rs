//! The two-stage pipeline's corridor problems built from model files: stage 1's turned
//! horizontal corridors from `models/stage1_corridor.lsq` ([`STAGE1_MODEL`]) and stage 2's
//! vertical corridors from `models/stage2_corridor.lsq` ([`STAGE2_MODEL`]), both in the lifted
//! formulation, or a user's replacements ([`CorridorModels::from_sources`],
//! `AdjustSettings::corridor_models`, `--corridor-models`).
//!
//! The corridor's measurements fill the model's families by name, one index `n`: the measured
//! `alpha, beta, gamma, vartheta, d1, d2` over cells `1..=N`, and `varsigma`, `delta` (stage 1
//! only) and `ell` (`0..=N` in stage 1, `1..=N` in stage 2); the data `chord` (stage 1: the
//! known `P_N - P_0`, outer frame) or `ell0` (stage 2: `|Q_0 - P_0|`); the free families
//! `theta` (stage 1's gauge), `hp`, `hq` (row headings) and `p`, `q` (trees, local frame) over
//! `1..=N`, started on the dead-reckoned chains (stage 2: bent onto the known far ends, which
//! the model holds with `fixed p[N], q[N]`). The model is planned
//! ([`model::instantiate_plan`]): each constraint case compiled once, its instances placed by
//! index arithmetic.
//!
//! [`Formulation::Inline`](crate::grove::Formulation::Inline) builds the paper's inline form
//! from `models/stage1_corridor_inline.lsq` and `models/stage2_corridor_inline.lsq` (the same
//! constraints with the headings and trees as lets substituted into them),
//! always the shipped files: the inline form serves the reduced-versus-full comparisons.

use std::sync::{Arc, OnceLock};

use super::Error;
use super::model_path::load_model;
use super::types::{CorridorObs, Obs, Point};
use crate::engine::{Problem, VarId};
use crate::geometry::sub;
use crate::lang::{self, CheckedModel, FamilyValues, Inputs, Role, Source};
use crate::model;

/// `models/stage1_corridor.lsq`, stage 1's turned horizontal corridor, as shipped.
pub const STAGE1_MODEL: &str = include_str!("../../models/stage1_corridor.lsq");
/// `models/stage2_corridor.lsq`, stage 2's vertical corridor, as shipped.
pub const STAGE2_MODEL: &str = include_str!("../../models/stage2_corridor.lsq");
/// `models/stage2_corridor_measured.lsq`, stage 2's vertical corridor with its four end trees
/// measured (stage 1's estimates and covariances) instead of known
/// ([`crate::grove::Stage2Ends::Measured`]); always the shipped file.
pub const STAGE2_MEASURED_MODEL: &str = include_str!("../../models/stage2_corridor_measured.lsq");
/// `models/stage1_corridor_inline.lsq`, stage 1's corridor in the paper's inline form (what
/// [`crate::grove::Formulation::Inline`] builds).
pub const STAGE1_INLINE_MODEL: &str = include_str!("../../models/stage1_corridor_inline.lsq");
/// `models/stage2_corridor_inline.lsq`, stage 2's corridor in the paper's inline form.
pub const STAGE2_INLINE_MODEL: &str = include_str!("../../models/stage2_corridor_inline.lsq");

/// Which stage a corridor model serves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Stage 1: a turned horizontal corridor, only `P_0`, `P_N` known.
    One,
    /// Stage 2: a vertical corridor, its four extremal trees known.
    Two,
}

impl Stage {
    /// The measured families the corridor's measurements provide.
    fn measured(self) -> &'static [&'static str] {
        match self {
            Stage::One => &[
                "alpha", "beta", "gamma", "vartheta", "varsigma", "d1", "d2", "delta", "ell",
            ],
            Stage::Two => &["alpha", "beta", "gamma", "vartheta", "d1", "d2", "ell"],
        }
    }

    /// The data family the pipeline provides.
    fn data(self) -> &'static str {
        match self {
            Stage::One => "chord",
            Stage::Two => "ell0",
        }
    }

    /// The free families the pipeline starts (and reads back: `p`, `q`, `theta`).
    fn free(self) -> &'static [&'static str] {
        match self {
            Stage::One => &["theta", "hp", "hq", "p", "q"],
            Stage::Two => &["hp", "hq", "p", "q"],
        }
    }
}

/// A checked corridor model of one stage, shared (cheap to clone), compared by its source.
#[derive(Debug, Clone)]
pub struct CorridorModel {
    checked: Arc<CheckedModel>,
    stage: Stage,
}

impl PartialEq for CorridorModel {
    fn eq(&self, other: &Self) -> bool {
        self.stage == other.stage
            && self.checked.source.name == other.checked.source.name
            && self.checked.source.text == other.checked.source.text
    }
}

impl CorridorModel {
    /// Parse and check a corridor model of `stage` (diagnostics are rendered into the error),
    /// and check that it declares what the pipeline provides and reads back.
    pub fn from_source(source: &Source, stage: Stage) -> Result<Self, Error> {
        let checked = load_model(source)?;
        check_shape(&checked, stage)?;
        Ok(Self {
            checked: Arc::new(checked),
            stage,
        })
    }

    /// The checked model.
    pub fn checked(&self) -> &CheckedModel {
        &self.checked
    }

    /// The stage it serves.
    pub fn stage(&self) -> Stage {
        self.stage
    }
}

/// The corridor models of both stages.
#[derive(Debug, Clone, PartialEq)]
pub struct CorridorModels {
    /// Stage 1's turned horizontal corridor.
    pub stage1: CorridorModel,
    /// Stage 2's vertical corridor.
    pub stage2: CorridorModel,
}

impl CorridorModels {
    /// The shipped models (embedded in the binary), checked once per process.
    pub fn shipped() -> Result<Self, Error> {
        static SHIPPED: OnceLock<CorridorModels> = OnceLock::new();
        if let Some(m) = SHIPPED.get() {
            return Ok(m.clone());
        }
        let m = Self::from_sources(
            &Source::new("models/stage1_corridor.lsq", STAGE1_MODEL),
            &Source::new("models/stage2_corridor.lsq", STAGE2_MODEL),
        )?;
        Ok(SHIPPED.get_or_init(|| m).clone())
    }

    /// Parse and check both stages' models.
    pub fn from_sources(stage1: &Source, stage2: &Source) -> Result<Self, Error> {
        Ok(Self {
            stage1: CorridorModel::from_source(stage1, Stage::One)?,
            stage2: CorridorModel::from_source(stage2, Stage::Two)?,
        })
    }

    /// The model of `stage`.
    pub fn of(&self, stage: Stage) -> &CorridorModel {
        match stage {
            Stage::One => &self.stage1,
            Stage::Two => &self.stage2,
        }
    }
}

fn mismatch(m: &CheckedModel, message: String) -> Error {
    Error::Model {
        file: m.source.name.clone(),
        message,
    }
}

/// `name` lacks the `len` members that `stage` gives it for a corridor of `n` cells.
/// The first and last row's engine variables of each of the `len` members of the planned
/// family `name` of `rows` rows; a family of another shape is the model's error.
fn family_ids(
    planned: &model::Planned,
    m: &CheckedModel,
    (name, len, rows): (&str, usize, usize),
    stage: Stage,
    n: usize,
) -> Result<Vec<[VarId; 2]>, Error> {
    let f = planned
        .plan
        .family(name)
        .filter(|f| f.len() == len && f.rows == rows)
        .ok_or_else(|| wrong_members(m, name, len, stage, n))?;
    Ok((0..len)
        .map(|k| [VarId(f.var(k, 0)), VarId(f.var(k, rows - 1))])
        .collect())
}

fn wrong_members(m: &CheckedModel, name: &str, len: usize, stage: Stage, n: usize) -> Error {
    mismatch(
        m,
        format!(
            "`{name}` has not the {len} members {} gives it for N = {n}",
            stage_name(stage)
        ),
    )
}

fn stage_name(stage: Stage) -> &'static str {
    match stage {
        Stage::One => "a stage-1 corridor",
        Stage::Two => "a stage-2 corridor",
    }
}

/// Check that a corridor model declares the parameter `N`, the stage's measured families (one
/// index), its data family, the free point families `p`, `q` (one index) and, in stage 1, the
/// free unindexed `theta`; and no measured, fixed or data family the pipeline does not provide.
fn check_shape(m: &CheckedModel, stage: Stage) -> Result<(), Error> {
    let what = stage_name(stage);
    if !m.params.iter().any(|d| d.name.name == "N") {
        return Err(mismatch(
            m,
            format!("the model has no parameter `N`, which {what} sets (its number of cells)"),
        ));
    }
    for &q in stage.measured() {
        match m.family(q) {
            Some(f) if f.role == Role::Measured && f.ranges.len() == 1 => {}
            _ => {
                return Err(mismatch(
                    m,
                    format!(
                        "the model has no measured family `{q}[n]`, which {what} provides (declare `measured {q}[n in {}..=N] : {}`)",
                        if q == "ell" && stage == Stage::One {
                            0
                        } else {
                            1
                        },
                        if q.starts_with('d') || q == "ell" {
                            "length"
                        } else {
                            "angle"
                        }
                    ),
                ));
            }
        }
    }
    let data = stage.data();
    if !matches!(m.family(data), Some(f) if f.role == Role::Data && f.ranges.is_empty()) {
        return Err(mismatch(
            m,
            format!("the model has no unindexed data family `{data}`, which {what} provides"),
        ));
    }
    for name in ["p", "q"] {
        let ok = matches!(m.family(name),
            Some(f) if f.role == Role::Free && f.ranges.len() == 1 && f.kind == lang::Kind::Point);
        if !ok {
            return Err(mismatch(
                m,
                format!(
                    "the model has no free point family `{name}[n]` for the trees (declare `free {name}[n in 1..=N] : point`)"
                ),
            ));
        }
    }
    if stage == Stage::One
        && !matches!(m.family("theta"), Some(f) if f.role == Role::Free && f.ranges.is_empty())
    {
        return Err(mismatch(
            m,
            "the model has no free unindexed `theta` for the base heading (declare `free theta : angle`)".into(),
        ));
    }
    let provided: Vec<&str> = stage.measured().iter().copied().chain([data]).collect();
    for f in &m.families {
        if f.role != Role::Free && !provided.contains(&f.name.name.as_str()) {
            return Err(mismatch(
                m,
                format!(
                    "the model declares {} `{}`, which {what} does not provide (it provides {})",
                    f.role.keyword(),
                    f.name.name,
                    provided.join(", ")
                ),
            ));
        }
    }
    Ok(())
}

/// Starting values of the free families and the data value, as the pipeline gives them.
pub(crate) struct Start {
    /// Stage 1: the gauge `theta`.
    pub theta: f64,
    /// `hp_1..hp_N`.
    pub hp: Vec<f64>,
    /// `hq_1..hq_N`.
    pub hq: Vec<f64>,
    /// `p_1..p_N`, local frame.
    pub p: Vec<Point>,
    /// `q_1..q_N`, local frame.
    pub q: Vec<Point>,
    /// Stage 1: the chord `P_N - P_0`; stage 2: `(ell_0, unused)`.
    pub data: Point,
}

/// The ids a corridor problem built from a model reads back.
pub(crate) struct Built {
    /// The engine problem.
    pub problem: Problem,
    /// Per measured family of the stage, its members' ids (`ell` from `ell_0` in stage 1).
    pub measured: Vec<Vec<VarId>>,
    /// Stage 1: `ell_0`'s id (measured); stage 2: the data `ell0`'s id (fixed).
    pub ell0: VarId,
    /// Stage 1: `theta`.
    pub heading: Option<VarId>,
    /// `p_1..p_N`.
    pub p: Vec<[VarId; 2]>,
    /// `q_1..q_N`.
    pub q: Vec<[VarId; 2]>,
}

fn family_of(values: Vec<f64>, variances: Vec<f64>) -> FamilyValues {
    FamilyValues { values, variances }
}

fn flat(points: &[Point]) -> Vec<f64> {
    points.iter().flat_map(|p| *p).collect()
}

/// The model's inputs from a corridor's measurements and the pipeline's starting values.
fn inputs(stage: Stage, obs: &CorridorObs, start: &Start) -> Inputs {
    let mut inputs = Inputs::default();
    inputs.params.insert("N".into(), obs.cells.len() as i64);
    for &q in stage.measured() {
        let pick = |o: &super::types::CellObs| -> Obs {
            match q {
                "alpha" => o.alpha,
                "beta" => o.beta,
                "gamma" => o.gamma,
                "vartheta" => o.vartheta,
                "varsigma" => o.varsigma,
                "d1" => o.d1,
                "d2" => o.d2,
                "delta" => o.delta,
                _ => o.ell,
            }
        };
        let lead = (q == "ell" && stage == Stage::One).then_some(obs.ell0);
        let all: Vec<Obs> = lead.into_iter().chain(obs.cells.iter().map(pick)).collect();
        inputs.families.insert(
            q.into(),
            family_of(
                all.iter().map(|o| o.mean).collect(),
                all.iter().map(|o| o.var).collect(),
            ),
        );
    }
    let data = match stage {
        Stage::One => start.data.to_vec(),
        Stage::Two => vec![start.data[0]],
    };
    inputs
        .families
        .insert(stage.data().into(), family_of(data, Vec::new()));
    let free = [
        ("theta", vec![start.theta]),
        ("hp", start.hp.clone()),
        ("hq", start.hq.clone()),
        ("p", flat(&start.p)),
        ("q", flat(&start.q)),
    ];
    for (name, values) in free {
        if stage.free().contains(&name) {
            inputs
                .families
                .insert(name.into(), family_of(values, Vec::new()));
        }
    }
    inputs
}

/// Build a corridor problem of `model`'s stage from its measurements and starting values.
pub(crate) fn build(
    model: &CorridorModel,
    obs: &CorridorObs,
    start: &Start,
) -> Result<Built, Error> {
    let m = model.checked();
    let stage = model.stage;
    let n = obs.cells.len();
    let inputs = inputs(stage, obs, start);
    let planned = model::instantiate_plan(m, &inputs)
        .map_err(|e| mismatch(m, e.to_string()))?
        .ok_or_else(|| {
            mismatch(
                m,
                format!(
                    "{} model must be plannable (no lets, no inequalities, affine subscripts; see docs/grove.md), and this one is not for N = {n}",
                    stage_name(stage)
                ),
            )
        })?;
    let ids =
        |name: &str, len: usize, rows: usize| family_ids(&planned, m, (name, len, rows), stage, n);
    let mut measured = Vec::with_capacity(stage.measured().len());
    for &q in stage.measured() {
        let len = if q == "ell" && stage == Stage::One {
            n + 1
        } else {
            n
        };
        measured.push(
            ids(q, len, 1)?
                .into_iter()
                .map(|v| v[0])
                .collect::<Vec<_>>(),
        );
    }
    let (ell0, heading) = match stage {
        Stage::One => (measured[8][0], Some(ids("theta", 1, 1)?[0][0])),
        Stage::Two => (ids("ell0", 1, 1)?[0][0], None),
    };
    let p = ids("p", n, 2)?;
    let q = ids("q", n, 2)?;
    Ok(Built {
        problem: planned.problem,
        measured,
        ell0,
        heading,
        p,
        q,
    })
}

/// The shipped inline model of `stage`, checked once per process.
fn inline_model(stage: Stage) -> Result<&'static CheckedModel, Error> {
    static ONE: OnceLock<CheckedModel> = OnceLock::new();
    static TWO: OnceLock<CheckedModel> = OnceLock::new();
    let (cell, name, text) = match stage {
        Stage::One => (
            &ONE,
            "models/stage1_corridor_inline.lsq",
            STAGE1_INLINE_MODEL,
        ),
        Stage::Two => (
            &TWO,
            "models/stage2_corridor_inline.lsq",
            STAGE2_INLINE_MODEL,
        ),
    };
    if let Some(m) = cell.get() {
        return Ok(m);
    }
    let m = load_model(&Source::new(name, text))?;
    Ok(cell.get_or_init(|| m))
}

/// Build a corridor problem of `stage` in the inline form from its shipped inline model: the
/// measured families as in [`build`], the data `chord` (stage 1) or `ell0`, `pN`, `qN` (stage
/// 2: `ends`, the known far ends in the local frame), `theta` (stage 1) started at
/// `start.theta`. Stage 2's `ell0` is a constant of the expansion; it is added to the problem
/// as a fixed variable read by no constraint, so that [`Built::ell0`] names it.
pub(crate) fn build_inline(
    stage: Stage,
    obs: &CorridorObs,
    start: &Start,
    ends: Option<(Point, Point)>,
) -> Result<Built, Error> {
    let m = inline_model(stage)?;
    let n = obs.cells.len();
    let mut inputs = inputs(stage, obs, start);
    for name in ["hp", "hq", "p", "q"] {
        inputs.families.remove(name);
    }
    if stage == Stage::Two {
        let (pn, qn) = ends.unwrap_or(([f64::NAN; 2], [f64::NAN; 2]));
        inputs
            .families
            .insert("pN".into(), family_of(pn.to_vec(), Vec::new()));
        inputs
            .families
            .insert("qN".into(), family_of(qn.to_vec(), Vec::new()));
    }
    let mut inst = model::instantiate(m, &inputs, lang::Formulation::Inline)
        .map_err(|e| mismatch(m, e.to_string()))?;
    let ids = |name: &str, len: usize| -> Result<Vec<VarId>, Error> {
        let out = inst
            .program
            .outputs
            .iter()
            .find(|o| o.name == name)
            .filter(|o| o.entries.len() == len && o.entries.iter().all(|e| e.1.len() == 1))
            .ok_or_else(|| wrong_members(m, name, len, stage, n))?;
        out.entries
            .iter()
            .map(|(_, nodes)| {
                let node = inst.program.graph.node(nodes[0]);
                match (node.op, inst.var_ids.get(node.a as usize)) {
                    (lang::Op::Var, Some(&v)) => Ok(v),
                    _ => Err(mismatch(m, format!("`{name}` is not a variable"))),
                }
            })
            .collect()
    };
    let mut measured = Vec::with_capacity(stage.measured().len());
    for &q in stage.measured() {
        let len = if q == "ell" && stage == Stage::One {
            n + 1
        } else {
            n
        };
        measured.push(ids(q, len)?);
    }
    let (ell0, heading) = match stage {
        Stage::One => (measured[8][0], Some(ids("theta", 1)?[0])),
        Stage::Two => (inst.problem.fixed("ell0", start.data[0]), None),
    };
    Ok(Built {
        problem: inst.problem,
        measured,
        ell0,
        heading,
        p: Vec::new(),
        q: Vec::new(),
    })
}

/// The end trees `p_0, q_0, p_N, q_N` of a stage-2 corridor with measured ends, in its local
/// frame: stage 1's estimates, and per end its covariance (measured) or `None` (known: held).
pub(crate) struct LocalEnds {
    /// Stage 1's estimates, `p_0, q_0, p_N, q_N`.
    pub at: [Point; 4],
    /// Their covariances (m^2), `None` for a known end.
    pub cov: [Option<[[f64; 2]; 2]>; 4],
}

/// The end trees' suffixes in `models/stage2_corridor_measured.lsq`.
const END_NAMES: [&str; 4] = ["p0", "q0", "pn", "qn"];

/// The direction of a 2 x 2 covariance's major axis (radians) and its variances along the
/// major and the minor axis; `None` unless it is finite, symmetric and positive definite.
pub(crate) fn principal_axes(c: [[f64; 2]; 2]) -> Option<(f64, [f64; 2])> {
    let [[a, b], [b2, d]] = c;
    let scale = a.abs().max(d.abs());
    if ![a, b, b2, d].iter().all(|v| v.is_finite()) || (b - b2).abs() > 1e-9 * scale {
        return None;
    }
    let axis = 0.5 * (2.0 * b).atan2(a - d);
    let major = 0.5 * (a + d) + (0.25 * (a - d) * (a - d) + b * b).sqrt();
    let minor = (a * d - b * b) / major;
    (major > 0.0 && minor > 0.0 && minor.is_finite()).then_some((axis, [major, minor]))
}

/// The shipped measured-ends stage-2 model, checked once per process.
fn measured_model() -> Result<&'static CheckedModel, Error> {
    static MODEL: OnceLock<CheckedModel> = OnceLock::new();
    if let Some(m) = MODEL.get() {
        return Ok(m);
    }
    let m = load_model(&Source::new(
        "models/stage2_corridor_measured.lsq",
        STAGE2_MEASURED_MODEL,
    ))?;
    Ok(MODEL.get_or_init(|| m))
}

/// A stage-2 corridor with measured ends from [`STAGE2_MEASURED_MODEL`] (lifted): the
/// measured families as in [`build`], the ends from `ends` (a covariance that is not positive
/// definite is an [`Error::EndTree`]), the free `theta`, `hp`, `hq` started as `start` gives
/// them and `p`, `q` over `0..=N` started at `ends` and `start`'s chains. [`Built::p`] and
/// [`Built::q`] hold `p_0..p_N`, `q_0..q_N`; [`Built::heading`] is `theta`; [`Built::ell0`] a
/// fixed `|q_0 - p_0|` of stage 1's estimates, read by no constraint.
pub(crate) fn build_measured_ends(
    obs: &CorridorObs,
    start: &Start,
    ends: &LocalEnds,
) -> Result<Built, Error> {
    let m = measured_model()?;
    let stage = Stage::Two;
    let n = obs.cells.len();
    let mut inputs = inputs(stage, obs, start);
    for name in ["ell0", "hp", "hq", "p", "q"] {
        inputs.families.remove(name);
    }
    let plain = |values: Vec<f64>| family_of(values, Vec::new());
    inputs.families.insert("theta".into(), plain(vec![0.0]));
    inputs.families.insert("hp".into(), plain(start.hp.clone()));
    inputs.families.insert("hq".into(), plain(start.hq.clone()));
    let chain = |first: Point, rest: &[Point]| {
        let mut v = first.to_vec();
        v.extend(flat(rest));
        v
    };
    inputs
        .families
        .insert("p".into(), plain(chain(ends.at[0], &start.p)));
    inputs
        .families
        .insert("q".into(), plain(chain(ends.at[1], &start.q)));
    for (e, name) in END_NAMES.iter().enumerate() {
        let at = ends.at[e];
        inputs
            .families
            .insert(format!("at_{name}"), plain(at.to_vec()));
        let flag = match ends.cov[e] {
            None => {
                inputs
                    .families
                    .insert(format!("axis_{name}"), plain(vec![0.0]));
                inputs
                    .families
                    .insert(format!("end_{name}"), family_of(Vec::new(), Vec::new()));
                0
            }
            Some(c) => {
                let (axis, var) = principal_axes(c).ok_or_else(|| Error::EndTree {
                    tree: format!("stage-2 end tree {name}"),
                    reason: format!(
                        "its covariance {c:?} is not finite, symmetric and positive definite"
                    ),
                })?;
                let (sin, cos) = axis.sin_cos();
                inputs
                    .families
                    .insert(format!("axis_{name}"), plain(vec![axis]));
                inputs.families.insert(
                    format!("end_{name}"),
                    family_of(
                        vec![cos * at[0] + sin * at[1], -sin * at[0] + cos * at[1]],
                        var.to_vec(),
                    ),
                );
                1
            }
        };
        inputs
            .params
            .insert(format!("M{}", name.to_uppercase()), flag);
    }
    let planned = model::instantiate_plan(m, &inputs)
        .map_err(|e| mismatch(m, e.to_string()))?
        .ok_or_else(|| mismatch(m, format!("the model is not plannable for N = {n}")))?;
    let ids =
        |name: &str, len: usize, rows: usize| family_ids(&planned, m, (name, len, rows), stage, n);
    let mut measured = Vec::with_capacity(stage.measured().len());
    for &q in stage.measured() {
        measured.push(ids(q, n, 1)?.into_iter().map(|v| v[0]).collect::<Vec<_>>());
    }
    let heading = Some(ids("theta", 1, 1)?[0][0]);
    let p = ids("p", n + 1, 2)?;
    let q = ids("q", n + 1, 2)?;
    let mut problem = planned.problem;
    let base = sub(ends.at[1], ends.at[0]);
    let ell0 = problem.fixed("ell0", base[0].hypot(base[1]));
    Ok(Built {
        problem,
        measured,
        ell0,
        heading,
        p,
        q,
    })
}
