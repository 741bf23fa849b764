//! The whole-grove problem built from a model file (`models/grove.lsq`, embedded as
//! [`GROVE_MODEL`], or a user's edited copy) instead of the hand-coded blocks of
//! [`super::global`].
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
use super::global::{self, GlobalProblem, MeasurementRef, Quantity};
use super::types::{CornerTrees, MeasurementSet, Point};
use crate::engine::VarId;
use crate::lang::{self, CheckedModel, FamilyValues, Inputs, Op, Role, Source};
use crate::model;

/// `models/grove.lsq`, the whole-grove adjustment, as shipped.
pub const GROVE_MODEL: &str = include_str!("../../models/grove.lsq");

/// The measured families a grove measurement set provides, in [`Quantity`] order.
const QUANTITIES: [Quantity; 9] = [
    Quantity::Alpha,
    Quantity::Beta,
    Quantity::Gamma,
    Quantity::Vartheta,
    Quantity::Varsigma,
    Quantity::D1,
    Quantity::D2,
    Quantity::Delta,
    Quantity::Ell,
];

/// A checked grove model, shared (cheap to clone) and compared by its source.
#[derive(Debug, Clone)]
pub struct GroveModel {
    checked: std::sync::Arc<CheckedModel>,
}

impl PartialEq for GroveModel {
    fn eq(&self, other: &Self) -> bool {
        self.checked.source.name == other.checked.source.name
            && self.checked.source.text == other.checked.source.text
    }
}

impl GroveModel {
    /// `models/grove.lsq` as shipped (embedded in the binary).
    pub fn shipped() -> Result<Self, Error> {
        Self::from_source(&Source::new("models/grove.lsq", GROVE_MODEL))
    }

    /// Parse and check a grove model (diagnostics are rendered into the error), and check that
    /// it declares what a measurement set provides.
    pub fn from_source(source: &Source) -> Result<Self, Error> {
        let checked = load_model(source)?;
        check_shape(&checked)?;
        Ok(Self {
            checked: std::sync::Arc::new(checked),
        })
    }

    /// The checked model.
    pub fn checked(&self) -> &CheckedModel {
        &self.checked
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

/// Check that the model declares what a grove measurement set provides, and nothing it does
/// not: the parameters `R` and `T`, the nine measured families (of two indices), the free
/// point family `x` of two indices, and no other measured, fixed or data family.
fn check_shape(m: &CheckedModel) -> Result<(), Error> {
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
                return Err(mismatch(
                    m,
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
        _ => {
            return Err(mismatch(
                m,
                "the model has no free point family `x[r, k]` for the tree positions (declare `free x[r in 0..R, k in 0..T] : point`)".into(),
            ));
        }
    }
    let known: Vec<&str> = QUANTITIES.iter().map(|q| q.name()).chain(["x"]).collect();
    for f in &m.families {
        if f.role != Role::Free && !known.contains(&f.name.name.as_str()) {
            return Err(mismatch(
                m,
                format!(
                    "the model declares {} `{}`, which the measurement set does not provide (it provides {})",
                    f.role.keyword(),
                    f.name.name,
                    known.join(", ")
                ),
            ));
        }
    }
    Ok(())
}

/// Build the whole-grove problem from a checked grove model. `init` gives a starting position
/// for every grid site (row-major); the four corners start (and, as the shipped model holds
/// them, stay) at their surveyed positions.
pub fn build(
    m: &CheckedModel,
    ms: &MeasurementSet,
    corners: &CornerTrees,
    init: &[Point],
) -> Result<GlobalProblem, Error> {
    super::measurements::check_shape(ms)?;
    check_shape(m)?;
    let (r, t) = (ms.rows, ms.trees_per_row);
    let mut inputs = Inputs::default();
    inputs.params.insert("R".into(), r as i64);
    inputs.params.insert("T".into(), t as i64);
    // Measured families, row-major over [j, n].
    let mut fams: HashMap<&'static str, FamilyValues> = HashMap::new();
    for q in QUANTITIES {
        fams.insert(q.name(), FamilyValues::default());
    }
    for c in &ms.corridors {
        let ell = fams.entry("ell").or_default();
        ell.values.push(c.ell0.mean);
        ell.variances.push(c.ell0.var);
        for cell in &c.cells {
            for (q, o) in [
                (Quantity::Alpha, cell.alpha),
                (Quantity::Beta, cell.beta),
                (Quantity::Gamma, cell.gamma),
                (Quantity::Vartheta, cell.vartheta),
                (Quantity::Varsigma, cell.varsigma),
                (Quantity::D1, cell.d1),
                (Quantity::D2, cell.d2),
                (Quantity::Delta, cell.delta),
                (Quantity::Ell, cell.ell),
            ] {
                let f = fams.entry(q.name()).or_default();
                f.values.push(o.mean);
                f.variances.push(o.var);
            }
        }
    }
    for (k, v) in fams {
        inputs.families.insert(k.to_string(), v);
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
    let inst =
        model::instantiate_stamped(m, &inputs).map_err(|e| model_error(&m.source.name, e))?;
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
    let order: Vec<VarId> = global::grid_dissection(r, t, global::MEASUREMENT_REACH)
        .into_iter()
        .flat_map(|site| tree_vars[site])
        .collect();
    problem.set_elimination_order(&order)?;
    Ok(GlobalProblem {
        problem,
        rows: r,
        trees_per_row: t,
        tree_vars,
        is_corner,
        measurements,
    })
}
