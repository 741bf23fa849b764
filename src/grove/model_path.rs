//! The whole-grove problem built from a model file: `models/grove.lsq`, embedded as
//! [`GROVE_MODEL`] (what [`super::global::build`] and so `grove::adjust` use by default), or a
//! user's edited copy (`AdjustSettings::model`, `--model`).
//!
//! The measurement set fills the model's families by name: parameters `R` (rows) and `T`
//! (trees per row); the measured families `alpha`, `beta`, `gamma`, `vartheta`, `varsigma`,
//! `d1`, `d2`, `delta` indexed `[j, n]` over corridors `0..R-1` and cells `1..T` and `ell` over
//! `[j, n]`, `n in 0..T`; the free point family `x[r, k]` over the grid, started at the given
//! positions with the four corners at their surveyed positions (the model holds the members it
//! names in `fixed x[...]`). The result is a [`GlobalProblem`], so that everything downstream
//! (estimates, covariances, w-tests, snooping) is the same for both builders.

use std::collections::HashMap;

use super::Error;
use super::extra::GroveExtra;
use super::global::{self, GlobalProblem, MeasurementRef, Quantity};
use super::types::{CornerTrees, MeasurementSet, Point};
use crate::engine::{Problem, VarId};
use crate::lang::{self, CheckedModel, FamilyValues, Inputs, Op, Role, Source};
use crate::model;

/// `models/grove.lsq`, the whole-grove adjustment, as shipped.
pub const GROVE_MODEL: &str = include_str!("../../models/grove.lsq");

/// The measured families a grove measurement set provides, in [`Quantity`] order.
const QUANTITIES: [Quantity; 9] = Quantity::ALL;

/// A checked grove model with its extra data (if any), shared (cheap to clone) and compared
/// by its source and extra data.
#[derive(Debug, Clone)]
pub struct GroveModel {
    checked: std::sync::Arc<CheckedModel>,
    extra: Option<std::sync::Arc<GroveExtra>>,
}

impl PartialEq for GroveModel {
    fn eq(&self, other: &Self) -> bool {
        self.checked.source.name == other.checked.source.name
            && self.checked.source.text == other.checked.source.text
            && self.extra == other.extra
    }
}

impl GroveModel {
    /// `models/grove.lsq` as shipped (embedded in the binary), checked once per process.
    pub fn shipped() -> Result<Self, Error> {
        static SHIPPED: std::sync::OnceLock<GroveModel> = std::sync::OnceLock::new();
        if let Some(m) = SHIPPED.get() {
            return Ok(m.clone());
        }
        let m = Self::from_source(&Source::new("models/grove.lsq", GROVE_MODEL))?;
        Ok(SHIPPED.get_or_init(|| m).clone())
    }

    /// Parse and check a grove model (diagnostics are rendered into the error), and check that
    /// it declares what a measurement set provides.
    pub fn from_source(source: &Source) -> Result<Self, Error> {
        Self::with_extra(source, None)
    }

    /// Parse and check a grove model that also reads extra data (`--extra`, e.g. GNSS
    /// surveys): the model must declare every family and parameter the measurement set and
    /// the extra data provide, and nothing else that is not free.
    pub fn with_extra(source: &Source, extra: Option<GroveExtra>) -> Result<Self, Error> {
        let checked = load_model(source)?;
        check_shape(&checked, extra.as_ref())?;
        Ok(Self {
            checked: std::sync::Arc::new(checked),
            extra: extra.map(std::sync::Arc::new),
        })
    }

    /// The checked model.
    pub fn checked(&self) -> &CheckedModel {
        &self.checked
    }

    /// The extra data the model reads, if any.
    pub fn extra(&self) -> Option<&GroveExtra> {
        self.extra.as_deref()
    }

    /// Build the whole-grove problem from this model and its extra data ([`build_with`]).
    pub fn build(
        &self,
        ms: &MeasurementSet,
        corners: &CornerTrees,
        init: &[Point],
    ) -> Result<GlobalProblem, Error> {
        build_with(&self.checked, self.extra(), ms, corners, init)
    }
}

/// Parse and check a grove model; diagnostics are rendered into the error.
pub fn load_model(source: &Source) -> Result<CheckedModel, Error> {
    lang::load(source, None).map_err(|e| model_error(&source.name, e.into()))
}

fn model_error(file: &str, e: model::Error) -> Error {
    let message = match e {
        model::Error::Lang(lang::Error::Diagnostics { diagnostics, .. }) => {
            lang::render_plain(&diagnostics)
        }
        other => other.to_string(),
    };
    Error::Model {
        file: file.into(),
        message,
    }
}

fn mismatch(m: &CheckedModel, message: String) -> Error {
    Error::Model {
        file: m.source.name.clone(),
        message,
    }
}

/// [`mismatch`] at a declaration: the message starts with its line and column.
fn mismatch_at(m: &CheckedModel, at: lang::Span, message: String) -> Error {
    let (line, column) = m.source.line_col(at.offset);
    mismatch(m, format!("line {line}, column {column}: {message}"))
}

/// Check that the model declares what a grove measurement set provides: the parameters `R`
/// and `T`, the nine measured families (of two indices) and the free point family `x` of two
/// indices; then that it matches the extra data ([`check_extra`]).
fn check_shape(m: &CheckedModel, extra: Option<&GroveExtra>) -> Result<(), Error> {
    for p in ["R", "T"] {
        if !m.params.iter().any(|d| d.name.name == p) {
            return Err(mismatch(
                m,
                format!("the model has no parameter `{p}`, which a grove sets (R rows of T trees)"),
            ));
        }
    }
    for q in QUANTITIES {
        match m.family(q.name()) {
            Some(f) if f.role == Role::Measured && f.ranges.len() == 2 => {}
            Some(f) => {
                return Err(mismatch_at(
                    m,
                    f.name.span,
                    format!(
                        "`{}` is declared {} with {} ind{}, but the measurement set provides it as measured[j, n]",
                        q.name(),
                        f.role.keyword(),
                        f.ranges.len(),
                        if f.ranges.len() == 1 { "ex" } else { "ices" }
                    ),
                ));
            }
            None => {
                return Err(mismatch(
                    m,
                    format!(
                        "the model has no measured family `{}`, which the measurement set provides (declare `measured {}[j in 0..R-1, n in {}..T] : {}`)",
                        q.name(),
                        q.name(),
                        if q == Quantity::Ell { 0 } else { 1 },
                        if q.is_angle() { "angle" } else { "length" }
                    ),
                ));
            }
        }
    }
    match m.family("x") {
        Some(f) if f.role == Role::Free && f.ranges.len() == 2 && f.kind == lang::Kind::Point => {}
        Some(f) => {
            return Err(mismatch_at(
                m,
                f.name.span,
                format!(
                    "`x` is declared {} {} with {} ind{}, but the tree positions are a free point family `x[r, k]` (declare `free x[r in 0..R, k in 0..T] : point`)",
                    f.role.keyword(),
                    f.kind.keyword(),
                    f.ranges.len(),
                    if f.ranges.len() == 1 { "ex" } else { "ices" }
                ),
            ));
        }
        None => {
            return Err(mismatch(
                m,
                "the model has no free point family `x[r, k]` for the tree positions (declare `free x[r in 0..R, k in 0..T] : point`)".into(),
            ));
        }
    }
    check_extra(m, extra)
}

/// Check the model against the extra data: every family and parameter the extra data gives
/// is declared by the model (and is not one the measurement set provides), and every measured,
/// fixed or data family and every parameter of the model is given by the measurement set or
/// the extra data. Errors name the model, the family and the extra-data file.
fn check_extra(m: &CheckedModel, extra: Option<&GroveExtra>) -> Result<(), Error> {
    let grove: Vec<&str> = QUANTITIES.iter().map(|q| q.name()).chain(["x"]).collect();
    let given = extra.map(GroveExtra::families).unwrap_or_default();
    let given_params = extra.map(GroveExtra::params).unwrap_or_default();
    let extra_name = extra.map_or_else(
        || "no extra data (--extra E.json) is given".to_string(),
        |x| format!("the extra data {} does not give it", x.file()),
    );
    if let Some(x) = extra {
        for (name, path) in given.iter().chain(&given_params) {
            let from_grove = grove.contains(&name.as_str()) || name == "R" || name == "T";
            let declared =
                m.family(name).is_some() || m.params.iter().any(|d| d.name.name == *name);
            if from_grove || !declared {
                return Err(Error::Extra {
                    file: x.file().into(),
                    path: path.clone(),
                    message: if from_grove {
                        format!(
                            "`{name}` comes from the measurement set; extra data cannot give it"
                        )
                    } else {
                        format!(
                            "`{name}` is not declared by the grove model {} (it declares {})",
                            m.source.name,
                            declared_names(m)
                        )
                    },
                });
            }
        }
    }
    for f in &m.families {
        let name = f.name.name.as_str();
        if f.role != Role::Free && !grove.contains(&name) && !given.iter().any(|g| g.0 == name) {
            return Err(mismatch_at(
                m,
                f.name.span,
                format!(
                    "the model declares {} `{name}`, which the measurement set does not provide (it provides {}) and {extra_name}",
                    f.role.keyword(),
                    grove.join(", "),
                ),
            ));
        }
    }
    for p in &m.params {
        let name = p.name.name.as_str();
        if name != "R" && name != "T" && !given_params.iter().any(|g| g.0 == name) {
            return Err(mismatch_at(
                m,
                p.name.span,
                format!(
                    "the model has the parameter `{name}`, which a grove does not set (it sets R and T) and {extra_name}"
                ),
            ));
        }
    }
    Ok(())
}

/// The model's parameters and families, for messages.
fn declared_names(m: &CheckedModel) -> String {
    let names: Vec<String> = m
        .params
        .iter()
        .map(|p| p.name.name.clone())
        .chain(m.families.iter().map(|f| f.name.name.clone()))
        .collect();
    names.join(", ")
}

/// The index ranges a grove of `r` rows of `t` trees gives family `name`.
fn grid_dims(name: &str, r: usize, t: usize) -> Vec<(i64, i64)> {
    let (r, t) = (r as i64, t as i64);
    match name {
        "x" => vec![(0, r - 1), (0, t - 1)],
        "ell" => vec![(0, r - 2), (0, t - 1)],
        _ => vec![(0, r - 2), (1, t - 1)],
    }
}

fn show_dims(dims: &[(i64, i64)]) -> String {
    let parts: Vec<String> = dims.iter().map(|(lo, hi)| format!("{lo}..={hi}")).collect();
    format!("[{}]", parts.join(", "))
}

/// Check that the model's grid families have the index ranges the grove gives them.
fn check_dims(m: &CheckedModel, r: usize, t: usize) -> Result<(), Error> {
    let params: HashMap<String, i64> = [("R".to_string(), r as i64), ("T".to_string(), t as i64)]
        .into_iter()
        .collect();
    let Some(dims) = lang::family_dims(m, &params) else {
        // A range that cannot be evaluated is diagnosed by the expansion.
        return Ok(());
    };
    for (name, got) in &dims {
        let known = QUANTITIES.iter().any(|q| q.name() == name) || name == "x";
        let want = grid_dims(name, r, t);
        if known && *got != want {
            let hint = match name.as_str() {
                "x" => "x[r in 0..R, k in 0..T]".to_string(),
                "ell" => "ell[j in 0..R-1, n in 0..T]".to_string(),
                _ => format!("{name}[j in 0..R-1, n in 1..T]"),
            };
            let at = m
                .family(name)
                .map_or(lang::Span::default(), |f| f.name.span);
            return Err(mismatch_at(
                m,
                at,
                format!(
                    "`{name}` has indices {} for R = {r}, T = {t}, but the grove gives it {} (declare `{hint}`)",
                    show_dims(got),
                    show_dims(&want)
                ),
            ));
        }
    }
    Ok(())
}

/// The model's inputs from a measurement set: `R`, `T`, the nine measured families
/// (row-major over `[j, n]`) and the starting positions of `x` (the corners at their surveyed
/// positions): what a data file for `olivar solve --model models/grove.lsq` holds.
///
/// # Errors
/// A measurement set of the wrong shape ([`super::check_shape`]), or
/// [`Error::NonFiniteKnown`] for a corner that is not finite.
pub fn grove_inputs(
    ms: &MeasurementSet,
    corners: &CornerTrees,
    init: &[Point],
) -> Result<Inputs, Error> {
    super::measurements::check_shape(ms)?;
    let (r, t) = (ms.rows, ms.trees_per_row);
    let mut inputs = Inputs::default();
    inputs.params.insert("R".into(), r as i64);
    inputs.params.insert("T".into(), t as i64);
    let cells = (r - 1) * (t - 1);
    let mut fams: [FamilyValues; 9] = Default::default();
    for (i, f) in fams.iter_mut().enumerate() {
        let n = if QUANTITIES[i] == Quantity::Ell {
            cells + (r - 1)
        } else {
            cells
        };
        f.values.reserve_exact(n);
        f.variances.reserve_exact(n);
    }
    for c in &ms.corridors {
        fams[8].values.push(c.ell0.mean);
        fams[8].variances.push(c.ell0.var);
        for cell in &c.cells {
            for (f, o) in fams.iter_mut().zip([
                cell.alpha,
                cell.beta,
                cell.gamma,
                cell.vartheta,
                cell.varsigma,
                cell.d1,
                cell.d2,
                cell.delta,
                cell.ell,
            ]) {
                f.values.push(o.mean);
                f.variances.push(o.var);
            }
        }
    }
    for (q, v) in QUANTITIES.iter().zip(fams) {
        inputs.families.insert(q.name().to_string(), v);
    }
    let corner_at = |row: usize, pos: usize| -> Option<Point> {
        match (row, pos) {
            (0, 0) => Some(corners.first_row_start),
            (0, p) if p == t - 1 => Some(corners.first_row_end),
            (rr, 0) if rr == r - 1 => Some(corners.last_row_start),
            (rr, p) if rr == r - 1 && p == t - 1 => Some(corners.last_row_end),
            _ => None,
        }
    };
    let mut x = Vec::with_capacity(2 * r * t);
    for row in 0..r {
        for pos in 0..t {
            let p = match corner_at(row, pos) {
                Some(c) => {
                    if !(c[0].is_finite() && c[1].is_finite()) {
                        return Err(Error::NonFiniteKnown);
                    }
                    c
                }
                None => init.get(row * t + pos).copied().unwrap_or([0.0, 0.0]),
            };
            x.extend(p);
        }
    }
    inputs.families.insert(
        "x".into(),
        FamilyValues {
            values: x,
            variances: Vec::new(),
        },
    );
    Ok(inputs)
}

/// Build the whole-grove problem from a checked grove model. `init` gives a starting position
/// for every grid site (row-major); the four corners start (and, as the shipped model holds
/// them, stay) at their surveyed positions.
///
/// The model is planned ([`model::instantiate_plan`]: one tape per constraint case, instances
/// by index arithmetic, no names kept); a model the planner does not take is expanded by
/// stamping instead, to the same problem.
pub fn build(
    m: &CheckedModel,
    ms: &MeasurementSet,
    corners: &CornerTrees,
    init: &[Point],
) -> Result<GlobalProblem, Error> {
    build_with(m, None, ms, corners, init)
}

/// [`build`] for a model that also reads extra data ([`GroveExtra`]: GNSS surveys, row
/// azimuths, ...), whose families are filled from `extra`.
pub fn build_with(
    m: &CheckedModel,
    extra: Option<&GroveExtra>,
    ms: &MeasurementSet,
    corners: &CornerTrees,
    init: &[Point],
) -> Result<GlobalProblem, Error> {
    super::measurements::check_shape(ms)?;
    check_shape(m, extra)?;
    let (r, t) = (ms.rows, ms.trees_per_row);
    check_dims(m, r, t)?;
    let mut inputs = grove_inputs(ms, corners, init)?;
    if let Some(x) = extra {
        x.add_inputs(m, r, t, &mut inputs)?;
    }
    match model::instantiate_plan(m, &inputs).map_err(|e| model_error(&m.source.name, e))? {
        Some(planned) => {
            drop(inputs);
            from_plan(m, ms, planned)
        }
        None => build_stamped(m, ms, &inputs),
    }
}

/// The global problem from a planned instance: the ids by index arithmetic.
fn from_plan(
    m: &CheckedModel,
    ms: &MeasurementSet,
    planned: model::Planned,
) -> Result<GlobalProblem, Error> {
    let (r, t) = (ms.rows, ms.trees_per_row);
    let plan = &planned.plan;
    let xf = plan
        .family("x")
        .ok_or_else(|| mismatch(m, "the model has no family `x`".into()))?;
    let tree_vars: Vec<[VarId; 2]> = (0..r * t)
        .map(|k| [VarId(xf.var(k, 0)), VarId(xf.var(k, 1))])
        .collect();
    let is_corner: Vec<bool> = (0..r * t).map(|k| xf.is_held(k)).collect();
    let mut fams = Vec::with_capacity(QUANTITIES.len());
    for q in QUANTITIES {
        fams.push(
            plan.family(q.name())
                .ok_or_else(|| mismatch(m, format!("the model has no family `{}`", q.name())))?,
        );
    }
    let mut measurements = Vec::with_capacity(plan.num_vars);
    for (j, n, q, _) in global::each_measurement(ms) {
        let (first, f) = match q {
            Quantity::Ell => (0, fams[8]),
            _ => (
                1,
                fams[QUANTITIES.iter().position(|&x| x == q).unwrap_or(0)],
            ),
        };
        let k = j * (t - first) + (n - first);
        measurements.push(MeasurementRef {
            corridor: j,
            cell: n,
            quantity: q,
            var: VarId(f.var(k, 0)),
        });
    }
    ordered(planned.problem, (r, t), tree_vars, is_corner, measurements)
}

/// How many times the median tree's block count a tree's must exceed to be eliminated last.
const HUB_READS_FACTOR: usize = 3;

/// The global problem with the grid dissection as its elimination order.
fn ordered(
    mut problem: Problem,
    (rows, trees_per_row): (usize, usize),
    tree_vars: Vec<[VarId; 2]>,
    is_corner: Vec<bool>,
    measurements: Vec<MeasurementRef>,
) -> Result<GlobalProblem, Error> {
    // Trees that many more blocks read than the grid's stencil does (a row's end trees, which
    // every straight-row equation of the row reads) are eliminated last, after the grid's
    // dissection, as are the model's other free unknowns: eliminated early, each would join
    // all its neighbours into one dense block.
    let mut reads = vec![0usize; problem.num_vars()];
    for b in 0..problem.num_blocks() {
        for v in problem
            .block_vars(crate::engine::BlockId(b))
            .unwrap_or_default()
        {
            reads[v.0] += 1;
        }
    }
    let site_reads = |site: usize| reads[tree_vars[site][0].0].max(reads[tree_vars[site][1].0]);
    let mut by_reads: Vec<usize> = (0..tree_vars.len()).map(site_reads).collect();
    by_reads.sort_unstable();
    let hub = HUB_READS_FACTOR
        * by_reads
            .get(by_reads.len() / 2)
            .copied()
            .unwrap_or(0)
            .max(1);
    let (mut order, mut hubs): (Vec<VarId>, Vec<VarId>) = (Vec::new(), Vec::new());
    for site in global::grid_dissection(rows, trees_per_row, global::MEASUREMENT_REACH) {
        if site_reads(site) > hub {
            hubs.extend(tree_vars[site]);
        } else {
            order.extend(tree_vars[site]);
        }
    }
    order.append(&mut hubs);
    problem.set_elimination_order(&order)?;
    Ok(GlobalProblem {
        problem,
        rows,
        trees_per_row,
        tree_vars,
        is_corner,
        measurements,
    })
}

/// The global problem by stamped expansion (models the planner does not take).
fn build_stamped(
    m: &CheckedModel,
    ms: &MeasurementSet,
    inputs: &Inputs,
) -> Result<GlobalProblem, Error> {
    let (r, t) = (ms.rows, ms.trees_per_row);
    let inst = model::instantiate_stamped(m, inputs).map_err(|e| model_error(&m.source.name, e))?;
    let prog = &inst.program;
    let find = |name: &str| prog.outputs.iter().find(|o| o.name == name);
    let mut problem = inst.problem;
    // Tree positions: engine variables, or fixed variables for held members (so that every
    // site has ids, as in the hand-coded problem).
    let xo = find("x").ok_or_else(|| mismatch(m, "the model has no family `x`".into()))?;
    let mut tree_vars = Vec::with_capacity(r * t);
    let mut is_corner = Vec::with_capacity(r * t);
    for (k, (_, nodes)) in xo.entries.iter().enumerate() {
        let mut ids = [VarId(0); 2];
        let mut held = false;
        for (c, &n) in nodes.iter().enumerate().take(2) {
            let node = prog.graph.node(n);
            ids[c] = if node.op == Op::Var {
                inst.var_ids[node.a as usize]
            } else {
                held = true;
                let name = format!("x[{}, {}].{}", k / t, k % t, if c == 0 { "x" } else { "y" });
                problem.fixed(name, node.c)
            };
        }
        tree_vars.push(ids);
        is_corner.push(held);
    }
    // Measurements in the hand-coded order (per corridor ell_0, then the nine quantities of
    // each cell), each with its engine variable.
    let mut by_name: HashMap<&str, &lang::Output> = HashMap::new();
    for q in QUANTITIES {
        if let Some(o) = find(q.name()) {
            by_name.insert(q.name(), o);
        }
    }
    let mut measurements = Vec::new();
    for (j, n, q, _) in global::each_measurement(ms) {
        let o = by_name
            .get(q.name())
            .ok_or_else(|| mismatch(m, format!("the model has no family `{}`", q.name())))?;
        let first = if q == Quantity::Ell { 0 } else { 1 };
        let width = t - first;
        let k = j * width + (n - first);
        let var = o
            .entries
            .get(k)
            .and_then(|(_, nodes)| nodes.first())
            .map(|&nd| prog.graph.node(nd))
            .filter(|nd| nd.op == Op::Var)
            .map(|nd| inst.var_ids[nd.a as usize])
            .ok_or_else(|| {
                mismatch(
                    m,
                    format!(
                        "`{}[{j}, {n}]` is not a measured variable of the model",
                        q.name()
                    ),
                )
            })?;
        measurements.push(MeasurementRef {
            corridor: j,
            cell: n,
            quantity: q,
            var,
        });
    }
    ordered(problem, (r, t), tree_vars, is_corner, measurements)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grove::dead_reckoning::initial_positions;
    use crate::grove::synth::{NoiseModel, jittered_grove, noisy_measurements};

    #[test]
    fn the_shipped_model_is_planned_for_a_grove() {
        let g = jittered_grove(4, 6, 6.0, 4.0, 0.3, 3);
        let ms = noisy_measurements(&g, &NoiseModel::default(), 3).unwrap();
        let c = g.corners().unwrap();
        let init = initial_positions(&ms, &c);
        let m = GroveModel::shipped().unwrap();
        let inputs = grove_inputs(&ms, &c, &init).unwrap();
        let planned = model::instantiate_plan(m.checked(), &inputs).unwrap();
        assert!(
            planned.is_some(),
            "grove.lsq fell back to the stamped expansion"
        );
    }

    #[test]
    fn the_row_models_are_planned_for_a_grove() {
        let g = jittered_grove(4, 6, 6.0, 4.0, 0.3, 3);
        let ms = noisy_measurements(&g, &NoiseModel::default(), 3).unwrap();
        let c = g.corners().unwrap();
        let init = initial_positions(&ms, &c);
        for (name, text, family) in [
            (
                "models/grove_straight_rows.lsq",
                include_str!("../../models/grove_straight_rows.lsq"),
                "offset",
            ),
            (
                "models/grove_row_azimuth.lsq",
                include_str!("../../models/grove_row_azimuth.lsq"),
                "azimuth",
            ),
        ] {
            let json =
                format!(r#"{{"measured": {{"{family}": {{"value": 0.0, "variance": 1e-4}}}}}}"#);
            let extra = GroveExtra::from_json("e.json", &json).unwrap();
            let m = GroveModel::with_extra(&Source::new(name, text), Some(extra.clone())).unwrap();
            let mut inputs = grove_inputs(&ms, &c, &init).unwrap();
            extra.add_inputs(m.checked(), 4, 6, &mut inputs).unwrap();
            let planned = model::instantiate_plan(m.checked(), &inputs).unwrap();
            assert!(
                planned.is_some(),
                "{name} fell back to the stamped expansion"
            );
        }
    }

    #[test]
    fn row_end_trees_are_eliminated_last_only_where_rows_read_them() {
        // Rows long enough that their end trees are read by over 3 times the median tree's
        // blocks (as in a vineyard's rows of 100).
        let (r, t) = (3, 60);
        let g = jittered_grove(r, t, 6.0, 4.0, 0.3, 3);
        let ms = noisy_measurements(&g, &NoiseModel::default(), 3).unwrap();
        let c = g.corners().unwrap();
        let init = initial_positions(&ms, &c);
        let order = |gp: &GlobalProblem| -> Vec<usize> {
            let o = gp.problem.elimination_order.clone().unwrap();
            // Sites, in order of their x coordinate's elimination.
            o.iter()
                .filter_map(|v| gp.tree_vars.iter().position(|tv| tv[0] == *v))
                .collect()
        };
        let dissection = global::grid_dissection(r, t, global::MEASUREMENT_REACH);
        let plain = GroveModel::shipped()
            .unwrap()
            .build(&ms, &c, &init)
            .unwrap();
        assert_eq!(order(&plain), dissection);
        let json = r#"{"measured": {"offset": {"value": 0.0, "variance": 1e-4}}}"#;
        let extra = GroveExtra::from_json("e.json", json).unwrap();
        let src = Source::new(
            "s.lsq",
            include_str!("../../models/grove_straight_rows.lsq"),
        );
        let straight = GroveModel::with_extra(&src, Some(extra))
            .unwrap()
            .build(&ms, &c, &init)
            .unwrap();
        let o = order(&straight);
        assert_eq!(o.len(), r * t);
        let mut last: Vec<usize> = o[r * t - 2 * r..].to_vec();
        last.sort_unstable();
        let ends: Vec<usize> = (0..r).flat_map(|row| [row * t, row * t + t - 1]).collect();
        assert_eq!(last, ends);
    }

    #[test]
    fn every_grove_the_grove_accepts_is_within_the_planned_instance_cap() {
        // The largest groves grove::MAX_TREES admits, long and square-ish: grove.lsq's
        // instances (10 to 19 per tree) stay within the cap a planned model may have, and
        // exceed the general expansion's (the plan is what the grove uses).
        let m = GroveModel::shipped().unwrap();
        for (r, t) in [
            (1000, 10_000),
            (2, crate::grove::MAX_TREES / 2),
            (3162, 3162),
        ] {
            assert!(r * t <= crate::grove::MAX_TREES);
            let params: HashMap<String, i64> = [("R".into(), r as i64), ("T".into(), t as i64)]
                .into_iter()
                .collect();
            let n = lang::instance_count(m.checked(), &params).unwrap();
            assert!(n <= i128::from(lang::MAX_PLAN_INSTANCES), "{r} x {t}: {n}");
            assert!(n > 9 * (r * t) as i128, "{r} x {t}: {n}");
        }
        let big: HashMap<String, i64> = [("R".into(), 1000), ("T".into(), 10_000)]
            .into_iter()
            .collect();
        let n = lang::instance_count(m.checked(), &big).unwrap();
        assert!(n > i128::from(lang::MAX_TOTAL_INSTANCES));
    }

    #[test]
    fn a_grid_family_over_the_wrong_range_is_named() {
        let g = jittered_grove(3, 4, 6.0, 4.0, 0.3, 3);
        let ms = noisy_measurements(&g, &NoiseModel::default(), 3).unwrap();
        let c = g.corners().unwrap();
        let init = initial_positions(&ms, &c);
        let text = GROVE_MODEL.replace(
            "measured d2[j in 0..R-1, n in 1..T]",
            "measured d2[j in 0..R, n in 1..T]",
        );
        let m = GroveModel::from_source(&Source::new("wide.lsq", text)).unwrap();
        let e = build(m.checked(), &ms, &c, &init)
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("wide.lsq") && e.contains("`d2` has indices [0..=2, 1..=3]"),
            "{e}"
        );
        assert!(e.contains("[0..=1, 1..=3]"), "{e}");
    }
}
