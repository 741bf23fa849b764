//! The solution report: status, objective, every family's values and corrections, multipliers
//! per constraint family, and the engine's statistics; serialisable to JSON.

use std::collections::BTreeMap;

use serde::Serialize;

use super::{Instance, kind_name};
use crate::engine::{HessianMode, InequalityKind, KktStrategy, Settings, Solution, Status};
use crate::lang::{OutputRole, Role};

/// An instance's index in a report: a number for one dimension, an array for several.
#[derive(Debug, Clone, Serialize, PartialEq, Eq)]
#[serde(untagged)]
pub enum IndexValue {
    /// One dimension.
    One(i64),
    /// Several dimensions, in declaration order.
    Many(Vec<i64>),
}

impl IndexValue {
    fn of(idx: &[i64]) -> Self {
        match idx {
            [i] => IndexValue::One(*i),
            _ => IndexValue::Many(idx.to_vec()),
        }
    }
}

/// How a family enters the problem, as the report names it.
#[derive(Debug, Clone, Copy, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum FamilyRole {
    /// `measured`: observed, with a variance.
    Measured,
    /// `free`: unknown, no prior.
    Free,
    /// `fixed`: a known value.
    Fixed,
    /// `data`: an input read from the data file.
    Data,
    /// `let`: a definition.
    Let,
}

/// What a family's values are, as the report names it.
#[derive(Debug, Clone, Copy, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum FamilyKind {
    /// `angle`, radians.
    Angle,
    /// `length`, metres.
    Length,
    /// `scalar`: a number without a unit.
    Scalar,
    /// `point`: `[x, y]`, metres.
    Point,
}

impl FamilyKind {
    fn of(t: crate::lang::Ty) -> Self {
        match kind_name(t) {
            "angle" => Self::Angle,
            "length" => Self::Length,
            "point" => Self::Point,
            _ => Self::Scalar,
        }
    }
}

/// One family's results.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct FamilyResult {
    /// How the family enters the problem.
    pub role: FamilyRole,
    /// What its values are.
    pub kind: FamilyKind,
    /// First index (absent for unindexed families; one entry per dimension for families of
    /// several, whose values are listed row-major).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub first_index: Option<IndexValue>,
    /// Values at the solution, one per instance (`[x, y]` for points).
    pub values: Vec<serde_json::Value>,
    /// Corrections (value - observation) of measured families.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub corrections: Option<Vec<serde_json::Value>>,
    /// Standardized residuals (Baarda w) of measured families, when statistics exist.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub w: Option<Vec<serde_json::Value>>,
}

/// One constraint family's multipliers.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct MultiplierResult {
    /// Whether it is the definition of a lifted let.
    pub definition: bool,
    /// Per instance: its index (if any) and its multipliers.
    pub instances: Vec<(Option<IndexValue>, Vec<f64>)>,
}

/// One inequality family at the solution.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct InequalityResult {
    /// Per instance: its index (if any), the row's value `g` (`lhs - rhs` for `<=`, `rhs -
    /// lhs` for `>=`: `<= 0` when satisfied, 0 on the boundary), its multiplier (`>= 0`,
    /// 0 when inactive) and whether it is active at the solution.
    pub instances: Vec<InequalityInstance>,
}

/// One inequality instance at the solution.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct InequalityInstance {
    /// Index of the instance, if the family is indexed.
    pub index: Option<IndexValue>,
    /// Value of the row `g` (`<= 0` when satisfied).
    pub value: f64,
    /// Multiplier (Lagrangian `objective/2 + lambda^T c + mu^T g`, so `mu >= 0`).
    pub multiplier: f64,
    /// Held as an equality at the solution.
    pub active: bool,
}

/// The side of a bound, serialised `lower` or `upper`.
#[derive(Debug, Clone, Copy, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum BoundSide {
    /// `x >= lower`.
    Lower,
    /// `x <= upper`.
    Upper,
}

/// One side of a bounded variable at the solution.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct BoundResult {
    /// The variable, e.g. `s[3]`.
    pub variable: String,
    /// Which bound.
    pub side: BoundSide,
    /// The row: `lower - x` or `x - upper` (`<= 0` when satisfied).
    pub value: f64,
    /// Multiplier (`>= 0`, 0 when inactive).
    pub multiplier: f64,
    /// Held at the bound at the solution.
    pub active: bool,
}

/// Statistics of the adjustment.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct StatisticsReport {
    /// Degrees of freedom.
    pub dof: usize,
    /// Weighted sum of squared corrections.
    pub pvv: f64,
    /// A-posteriori variance factor.
    pub variance_factor: f64,
    /// Chi-square acceptance interval.
    pub chi2_interval: (f64, f64),
    /// Whether the test passed.
    pub chi2_passed: bool,
    /// Measured variables with |w| above the critical value: (name, w).
    pub flagged: Vec<(String, f64)>,
    /// Why no redundancy numbers or w-tests were computed (`null` when they were).
    pub not_computed: Option<String>,
}

/// How the solve ended, as the report names it (the engine's [`Status`] without its data,
/// which goes to [`SolutionReport::status_detail`]); serialised in snake case.
#[derive(Debug, Clone, Copy, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum ReportStatus {
    /// `converged`.
    Converged,
    /// `max_iterations`.
    MaxIterations,
    /// `stalled` (detail: the constraint violation).
    Stalled,
    /// `rank_deficient` (detail: the dependent, consistent rows).
    RankDeficient,
    /// `inconsistent` (detail: the dependent rows of contradictory constraints and the
    /// violation).
    Inconsistent,
    /// `underdetermined` (detail: the undetermined free variables).
    Underdetermined,
    /// `non_finite` (detail: the offending block).
    NonFinite,
    /// `stopped` by the observer.
    Stopped,
    /// `infeasible` (detail: the constraints of the certificate).
    Infeasible,
}

impl ReportStatus {
    /// The name the report serialises (`converged`, `max_iterations`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Self::Converged => "converged",
            Self::MaxIterations => "max_iterations",
            Self::Stalled => "stalled",
            Self::RankDeficient => "rank_deficient",
            Self::Inconsistent => "inconsistent",
            Self::Underdetermined => "underdetermined",
            Self::NonFinite => "non_finite",
            Self::Stopped => "stopped",
            Self::Infeasible => "infeasible",
        }
    }
}

impl std::fmt::Display for ReportStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A solved model.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SolutionReport {
    /// How the solve ended.
    pub status: ReportStatus,
    /// Details of the status (dependent constraints, offending block, ...).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub status_detail: Option<String>,
    /// The solver settings used.
    pub settings: SettingsReport,
    /// How lets entered the problem (`inline` or `lifted`).
    pub formulation: crate::lang::Formulation,
    /// Objective sum (x - z)^2 / V.
    pub objective: f64,
    /// SQP iterations.
    pub iterations: usize,
    /// Infinity norm of the constraint residuals.
    pub constraint_violation: f64,
    /// Parameters.
    pub params: BTreeMap<String, i64>,
    /// Values per family (declared families and lets).
    pub families: BTreeMap<String, FamilyResult>,
    /// Multipliers per constraint family.
    pub multipliers: BTreeMap<String, MultiplierResult>,
    /// Inequality families: value, multiplier and active mark per instance.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub inequalities: BTreeMap<String, InequalityResult>,
    /// Bounds of bounded families (`in [lower, upper]`): every finite side.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub bounds: Vec<BoundResult>,
    /// Statistics, when computed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub statistics: Option<StatisticsReport>,
}

/// The engine settings a solution was computed with (recorded in the solution file).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SettingsReport {
    /// Maximum SQP iterations.
    pub max_iterations: usize,
    /// Feasibility tolerance (rows' own units).
    pub feasibility_tol: f64,
    /// Scaled stationarity tolerance.
    pub stationarity_tol: f64,
    /// `auto`, `gauss-newton`, `exact` or `quasi-newton`.
    pub hessian: &'static str,
    /// `auto`, `normal`, `reduced` or `full`.
    pub kkt: &'static str,
    /// Whether statistics were asked for.
    pub statistics: bool,
    /// Largest factor (entries) inverted selectively for statistics and covariances.
    pub selected_inverse_max_entries: usize,
}

impl SettingsReport {
    /// The report of `settings`.
    pub fn of(settings: &Settings) -> Self {
        Self {
            max_iterations: settings.max_iterations,
            feasibility_tol: settings.feasibility_tol,
            stationarity_tol: settings.stationarity_tol,
            hessian: match settings.hessian {
                HessianMode::Auto => "auto",
                HessianMode::GaussNewton => "gauss-newton",
                HessianMode::Exact => "exact",
                HessianMode::QuasiNewton => "quasi-newton",
            },
            kkt: match settings.kkt {
                KktStrategy::Auto => "auto",
                KktStrategy::Normal => "normal",
                KktStrategy::Reduced => "reduced",
                KktStrategy::Full => "full",
            },
            statistics: settings.statistics,
            selected_inverse_max_entries: settings.selected_inverse_max_entries,
        }
    }
}

fn json_val(v: &[f64]) -> serde_json::Value {
    if v.len() == 1 {
        serde_json::json!(v[0])
    } else {
        serde_json::json!(v)
    }
}

/// The report of `sol`, a solution of `inst` computed with `settings`.
pub(crate) fn report(inst: &Instance, sol: &Solution, settings: &Settings) -> SolutionReport {
    let prog = &inst.program;
    let (status, status_detail) = status_of(sol);
    SolutionReport {
        status,
        status_detail,
        settings: SettingsReport::of(settings),
        formulation: prog.formulation,
        objective: sol.objective,
        iterations: sol.iterations,
        constraint_violation: sol.constraint_violation,
        params: prog.params.iter().cloned().collect(),
        families: family_results(inst, sol),
        multipliers: multiplier_results(inst, sol),
        inequalities: inequality_results(inst, sol),
        bounds: bound_results(sol),
        statistics: statistics_report(inst, sol),
    }
}

/// The report's status and its detail in words.
fn status_of(sol: &Solution) -> (ReportStatus, Option<String>) {
    let rows = |dependent: &[(String, usize)]| {
        dependent
            .iter()
            .map(|(b, r)| format!("{b} row {r}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    match &sol.status {
        Status::Converged => (ReportStatus::Converged, None),
        Status::MaxIterations => (ReportStatus::MaxIterations, None),
        Status::Stalled {
            constraint_violation,
        } => (
            ReportStatus::Stalled,
            Some(format!("constraint violation {constraint_violation:e}")),
        ),
        Status::RankDeficient { dependent } => (
            ReportStatus::RankDeficient,
            Some(format!(
                "dependent constraints: {} depend on the others{}",
                rows(dependent),
                if sol.is_optimal() {
                    " and hold with them (consistent; the estimate is the optimum)"
                } else {
                    " (the line search stalled at a feasible point)"
                }
            )),
        ),
        Status::Inconsistent {
            dependent,
            constraint_violation,
        } => (
            ReportStatus::Inconsistent,
            Some(format!(
                "contradictory constraints: {} depend on the others but cannot hold with them \
                 (constraint violation {constraint_violation:e})",
                rows(dependent)
            )),
        ),
        Status::Underdetermined { free } => (ReportStatus::Underdetermined, Some(free.join(", "))),
        Status::NonFinite { block } => (ReportStatus::NonFinite, Some(block.clone())),
        Status::Stopped => (ReportStatus::Stopped, None),
        Status::Infeasible { constraints } => {
            (ReportStatus::Infeasible, Some(constraints.join(", ")))
        }
    }
}

/// Values (and, for measured families, corrections and w-tests) of every output family.
fn family_results(inst: &Instance, sol: &Solution) -> BTreeMap<String, FamilyResult> {
    let prog = &inst.program;
    let x: Vec<f64> = inst.var_ids.iter().map(|&v| sol.values[v.0]).collect();
    let node_vals = prog.graph.values_at(&x);
    let nodes_of = prog.graph.nodes();
    // The engine variable a measured family's node reads.
    let var_of = |n: u32| inst.var_ids[nodes_of[n as usize].a as usize].0;
    let mut families = BTreeMap::new();
    for o in &prog.outputs {
        let role = match o.role {
            OutputRole::Declared(Role::Measured) => FamilyRole::Measured,
            OutputRole::Declared(Role::Free) => FamilyRole::Free,
            OutputRole::Declared(Role::Fixed) => FamilyRole::Fixed,
            OutputRole::Declared(Role::Data) => FamilyRole::Data,
            OutputRole::Let => FamilyRole::Let,
        };
        let measured = role == FamilyRole::Measured;
        let per_entry = |f: &dyn Fn(u32) -> f64| -> Vec<serde_json::Value> {
            o.entries
                .iter()
                .map(|(_, nodes)| json_val(&nodes.iter().map(|&n| f(n)).collect::<Vec<_>>()))
                .collect()
        };
        let w =
            sol.statistics.as_ref().filter(|_| measured).map(|st| {
                per_entry(&|n| st.w.get(var_of(n)).copied().flatten().unwrap_or(f64::NAN))
            });
        let first_index = o
            .entries
            .first()
            .filter(|_| o.indexed)
            .and_then(|e| e.0.as_deref().map(IndexValue::of));
        families.insert(
            o.name.clone(),
            FamilyResult {
                role,
                kind: FamilyKind::of(o.ty),
                first_index,
                values: per_entry(&|n| node_vals[n as usize]),
                corrections: measured.then(|| per_entry(&|n| sol.corrections[var_of(n)])),
                w,
            },
        );
    }
    families
}

/// Multipliers of every equality constraint family (lifted lets' definitions as `def NAME`).
fn multiplier_results(inst: &Instance, sol: &Solution) -> BTreeMap<String, MultiplierResult> {
    let prog = &inst.program;
    let mut multipliers = BTreeMap::new();
    for (fi, f) in prog.constraint_families.iter().enumerate() {
        let instances = inst.family_blocks[fi]
            .iter()
            .map(|&b| {
                let k = inst.block_instance[b.0];
                (
                    prog.instance_index(k).as_deref().map(IndexValue::of),
                    sol.multipliers(b).to_vec(),
                )
            })
            .collect();
        let key = if f.definition {
            format!("def {}", f.name)
        } else {
            f.name.clone()
        };
        multipliers.insert(
            key,
            MultiplierResult {
                definition: f.definition,
                instances,
            },
        );
    }
    multipliers
}

/// Value, multiplier and active mark of every inequality family's instances.
fn inequality_results(inst: &Instance, sol: &Solution) -> BTreeMap<String, InequalityResult> {
    let prog = &inst.program;
    let mut inequalities = BTreeMap::new();
    for (fi, f) in prog.constraint_families.iter().enumerate() {
        if !f.inequality {
            continue;
        }
        // The engine lists inequality blocks' rows first, in the order they were added, one
        // row per (scalar) instance.
        let instances = inst.family_inequalities[fi]
            .iter()
            .filter_map(|&id| {
                let k = inst.inequality_instance[id.0];
                let row = sol.inequalities.get(id.0)?;
                Some(InequalityInstance {
                    index: prog.instances[k].index.as_deref().map(IndexValue::of),
                    value: row.value,
                    multiplier: row.multiplier,
                    active: row.active,
                })
            })
            .collect();
        inequalities.insert(f.name.clone(), InequalityResult { instances });
    }
    inequalities
}

/// Every finite side of every bounded variable.
fn bound_results(sol: &Solution) -> Vec<BoundResult> {
    sol.inequalities
        .iter()
        .filter_map(|r| {
            let side = match r.kind {
                InequalityKind::LowerBound => BoundSide::Lower,
                InequalityKind::UpperBound => BoundSide::Upper,
                InequalityKind::Constraint => return None,
            };
            Some(BoundResult {
                variable: r.name.clone(),
                side,
                value: r.value,
                multiplier: r.multiplier,
                active: r.active,
            })
        })
        .collect()
}

/// The adjustment's statistics, when the solve computed them.
fn statistics_report(inst: &Instance, sol: &Solution) -> Option<StatisticsReport> {
    sol.statistics.as_ref().map(|st| {
        let names = inst.problem.variables();
        StatisticsReport {
            dof: st.dof,
            pvv: st.pvv,
            variance_factor: st.variance_factor,
            chi2_interval: st.chi2_interval,
            chi2_passed: st.chi2_passed,
            flagged: st
                .flagged()
                .into_iter()
                .map(|(v, w)| (names[v.0].name.to_string(), w))
                .collect(),
            not_computed: st.not_computed.clone(),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn name(v: impl Serialize) -> String {
        serde_json::to_value(v)
            .ok()
            .and_then(|j| j.as_str().map(str::to_string))
            .unwrap_or_default()
    }

    #[test]
    fn report_enums_serialise_as_the_names_the_report_used() {
        let statuses = [
            (ReportStatus::Converged, "converged"),
            (ReportStatus::MaxIterations, "max_iterations"),
            (ReportStatus::Stalled, "stalled"),
            (ReportStatus::RankDeficient, "rank_deficient"),
            (ReportStatus::Inconsistent, "inconsistent"),
            (ReportStatus::Underdetermined, "underdetermined"),
            (ReportStatus::NonFinite, "non_finite"),
            (ReportStatus::Stopped, "stopped"),
            (ReportStatus::Infeasible, "infeasible"),
        ];
        for (s, want) in statuses {
            assert_eq!(
                (name(s), s.to_string()),
                (want.to_string(), want.to_string())
            );
        }
        let roles = [
            (FamilyRole::Measured, "measured"),
            (FamilyRole::Free, "free"),
            (FamilyRole::Fixed, "fixed"),
            (FamilyRole::Data, "data"),
            (FamilyRole::Let, "let"),
        ];
        for (r, want) in roles {
            assert_eq!(name(r), want);
        }
        for (k, want) in [
            (FamilyKind::Angle, "angle"),
            (FamilyKind::Length, "length"),
            (FamilyKind::Scalar, "scalar"),
            (FamilyKind::Point, "point"),
        ] {
            assert_eq!(name(k), want);
        }
        assert_eq!(name(BoundSide::Lower), "lower");
        assert_eq!(name(BoundSide::Upper), "upper");
        assert_eq!(name(crate::lang::Formulation::Inline), "inline");
        assert_eq!(name(crate::lang::Formulation::Lifted), "lifted");
    }
}
