//! The grove adjustment entry point: validate, check the corners, run the two-stage pipeline
//! and/or the global adjustment, and build [`TreeMap`]s with precision and blunder flags.

use std::time::Instant;

use statrs::distribution::{ChiSquared, ContinuousCDF, Normal};

use super::Error;
use super::correlated;
use super::corridor::{CellVars, CorridorSolution, Formulation, SolveFn};
use super::dead_reckoning::{corner_misclosure, corner_misclosure_spread, initial_positions};
use super::global::{self, Quantity};
use super::measurements::{ValidationReport, VarianceFloor, validate};
use super::precision::blame;
use super::reduced;
use super::stages::{self, ExtremalPair, Stage1, Stage1Solver, Stage2Ends, StageOptions};

/// Monte Carlo draws for the dead-reckoned corner misclosure's spread.
const MISCLOSURE_DRAWS: usize = 24;
/// The corner misclosure is accepted up to this many times its spread from the measurement
/// variances ([`corner_misclosure_spread`]), or the absolute-plus-relative tolerance of
/// [`AdjustSettings`], whichever is larger.
const MISCLOSURE_SIGMAS: f64 = 4.0;
use super::types::{
    CornerTrees, CorridorObs, MappedTree, MeasurementSet, Obs, Point, TreeId, TreeMap,
};
use crate::engine::{self, Solution, VarId};

/// Which adjustment to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Method {
    /// The paper's two-stage pipeline (stage 1 horizontal, stage 2 vertical, fusion).
    TwoStage,
    /// One whole-grove adjustment (statistically optimal).
    #[default]
    Global,
    /// Both, reported side by side.
    Both,
}

/// Settings of a grove adjustment.
#[derive(Debug, Clone, PartialEq)]
pub struct AdjustSettings {
    /// Which adjustment. Default [`Method::Global`].
    pub method: Method,
    /// Corridor formulation of the two-stage pipeline's KKT solves. Default
    /// [`Formulation::Lifted`].
    pub formulation: Formulation,
    /// Solver of the two-stage pipeline's stage 1 (the two turned horizontal corridors).
    /// Default [`Stage1Solver::Kkt`]. [`Stage1Solver::Reduced`] gives the same positions from
    /// the Appendix A.1 4N+1 system, without covariances, redundancy numbers or w-tests for
    /// stage 1 (see [`Stage1Report`]).
    pub stage1_solver: Stage1Solver,
    /// How the two-stage pipeline's stage 2 takes each corridor's four end trees. Default
    /// [`Stage2Ends::Fixed`] (the paper's); [`Stage2Ends::Measured`] needs
    /// [`Stage1Solver::Kkt`] and [`Formulation::Lifted`].
    pub stage2_ends: Stage2Ends,
    /// Settings of the reduced 4N+1 solver, used with [`Stage1Solver::Reduced`]. Default
    /// [`reduced::Settings::default`].
    pub reduced: reduced::Settings,
    /// Engine settings (tolerances, iteration limit, w-test critical value). Default
    /// [`grove_engine_settings`].
    pub engine: engine::Settings,
    /// Variance floors applied by validation. Default [`VarianceFloor::default`].
    pub floor: VarianceFloor,
    /// Compute per-tree covariances (one covariance query per tree). Default true.
    pub covariances: bool,
    /// Absolute part of the corner misclosure tolerance, metres. Default 1.0.
    pub misclosure_abs_m: f64,
    /// Global method: run data snooping (blame a tree, down-weight the measurements touching
    /// it that fail the family-wise test, re-adjust). When false the map is the adjustment of
    /// the data as given; trees are still flagged from that adjustment's family-wise tests.
    /// Default true.
    pub snooping: bool,
    /// Global method: at most this many rounds of data snooping; each blames the tree touched
    /// by the largest total |w| of the measurements failing the family-wise test,
    /// down-weights those touching it and re-adjusts. Default 5 (0 disables, as `snooping =
    /// false`).
    pub snooping_rounds: usize,
    /// Family-wise level of the blunder tests that blame trees: the probability that a clean
    /// grove has any measurement beyond the critical value [`family_critical_w`]. Default
    /// 0.05.
    pub snooping_alpha: f64,
    /// Relative part of the corner misclosure tolerance (times the largest corner distance).
    /// Default 0.05.
    pub misclosure_rel: f64,
    /// Global method: build the whole-grove problem from this model file
    /// ([`super::model_path`], e.g. a user's edited copy of `models/grove.lsq`). Default
    /// `None`: the shipped `models/grove.lsq`, embedded in the binary.
    pub model: Option<super::model_path::GroveModel>,
    /// Global method: build the whole-grove problem with this function instead of a model
    /// (a hand-written builder: the tests' oracle, the benchmarks' comparison). Takes
    /// precedence over `model`. Default `None`.
    pub global_builder: Option<GlobalBuilder>,
    /// Two-stage method: build the lifted corridor problems from these models
    /// ([`super::corridor_model`], e.g. a user's edited copies of `models/stage1_corridor.lsq`
    /// and `models/stage2_corridor.lsq`). Default `None`: the shipped ones, embedded.
    pub corridor_models: Option<super::corridor_model::CorridorModels>,
    /// Two-stage method: build the corridor problems with this function instead of the
    /// models (the tests' hand-written oracle, the benchmarks' comparison). Takes precedence
    /// over `corridor_models`. Default `None`.
    pub corridor_builder: Option<CorridorBuilder>,
}

/// A corridor problem builder: measurements, which adjustment, formulation. Compared by
/// address.
#[derive(Debug, Clone, Copy)]
pub struct CorridorBuilder(
    pub  fn(
        &super::types::CorridorObs,
        super::corridor::CorridorKind,
        Formulation,
    ) -> Result<super::corridor::CorridorProblem, Error>,
);

impl PartialEq for CorridorBuilder {
    fn eq(&self, other: &Self) -> bool {
        std::ptr::fn_addr_eq(self.0, other.0)
    }
}

/// A whole-grove problem builder: measurements, corners, a starting position per grid site
/// (row-major). Compared by address.
#[derive(Debug, Clone, Copy)]
pub struct GlobalBuilder(
    pub fn(&MeasurementSet, &CornerTrees, &[Point]) -> Result<global::GlobalProblem, Error>,
);

impl PartialEq for GlobalBuilder {
    fn eq(&self, other: &Self) -> bool {
        std::ptr::fn_addr_eq(self.0, other.0)
    }
}

impl Default for AdjustSettings {
    fn default() -> Self {
        Self {
            method: Method::Global,
            formulation: Formulation::Lifted,
            stage1_solver: Stage1Solver::Kkt,
            stage2_ends: Stage2Ends::Fixed,
            reduced: reduced::Settings::default(),
            engine: grove_engine_settings(),
            floor: VarianceFloor::default(),
            covariances: true,
            misclosure_abs_m: 1.0,
            snooping: true,
            snooping_rounds: 5,
            snooping_alpha: 0.05,
            misclosure_rel: 0.05,
            model: None,
            global_builder: None,
            corridor_models: None,
            corridor_builder: None,
        }
    }
}

/// The engine settings the grove uses: the engine defaults (stationarity 1e-8 in standard
/// deviations of each measurement), except no dense rank check (`rank_check = false`): the
/// grove's constraint sets have full rank by construction (see [`super::corridor`] and
/// [`super::global`]), and the dense elimination costs over a minute on the paper's 10 x 30
/// grove (2358 rows).
pub fn grove_engine_settings() -> engine::Settings {
    engine::Settings {
        rank_check: false,
        ..engine::Settings::default()
    }
}

impl AdjustSettings {
    /// Check every field's range.
    pub fn validate(&self) -> Result<(), Error> {
        self.engine.validate()?;
        self.reduced
            .validate()
            .map_err(|e| Error::InvalidSettings {
                field: "reduced",
                reason: match e {
                    super::reduced::Error::Settings(e) => e.to_string(),
                    other => other.to_string(),
                },
            })?;
        if !(self.misclosure_abs_m.is_finite() && self.misclosure_abs_m >= 0.0) {
            return Err(Error::InvalidSettings {
                field: "misclosure_abs_m",
                reason: "must be finite and >= 0".into(),
            });
        }
        if !(self.snooping_alpha > 0.0 && self.snooping_alpha < 1.0) {
            return Err(Error::InvalidSettings {
                field: "snooping_alpha",
                reason: "must lie strictly between 0 and 1".into(),
            });
        }
        if !(self.misclosure_rel.is_finite() && self.misclosure_rel >= 0.0) {
            return Err(Error::InvalidSettings {
                field: "misclosure_rel",
                reason: "must be finite and >= 0".into(),
            });
        }
        Ok(())
    }
}

/// A measurement that failed the w-test.
#[derive(Debug, Clone, PartialEq)]
pub struct FlaggedMeasurement {
    /// Where it comes from, e.g. `corridor 3 gamma[7]` or `stage-1 bottom alpha'[2]`.
    pub label: String,
    /// Its standardized residual.
    pub w: f64,
    /// The trees it touches.
    pub trees: Vec<TreeId>,
}

/// One measurement's correction and test statistics in a method's adjustment of the data as
/// given.
#[derive(Debug, Clone, PartialEq)]
pub struct MeasurementResidual {
    /// Where it comes from, as in [`FlaggedMeasurement::label`].
    pub label: String,
    /// Its correction `v` (adjusted minus observed; metres or radians).
    pub correction: f64,
    /// Its redundancy number `r_i`, when the engine computed statistics.
    pub redundancy: Option<f64>,
    /// Its standardized residual `w_i = v_i / sigma_v,i`, when computed (and `r_i > 0`).
    pub w: Option<f64>,
}

/// A measurement data snooping down-weighted.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DownWeighted {
    /// Where it comes from, as in [`FlaggedMeasurement::label`].
    pub label: String,
    /// Its standardized residual in the round that blamed the tree.
    pub w: f64,
    /// The tree blamed.
    pub tree: TreeId,
    /// The snooping round (1-based) that down-weighted it.
    pub round: usize,
}

/// The fit figures of one adjustment.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Fit {
    /// The objective `[pvv]`.
    pub pvv: f64,
    /// Degrees of freedom.
    pub dof: usize,
    /// The expected `[pvv]` under the measurements' correlations
    /// ([`MeasurementSet::correlations`]); `dof` when they are independent.
    #[serde(default)]
    pub expected_pvv: f64,
    /// A-posteriori variance factor `[pvv] / expected [pvv]` (`[pvv] / dof` for independent
    /// measurements).
    pub variance_factor: f64,
    /// The chi-square acceptance interval of the variance factor (for correlated
    /// measurements, with Satterthwaite's degrees of freedom, docs/statistics.md).
    pub chi2_interval: (f64, f64),
    /// Whether the variance factor lies in it.
    pub chi2_passed: bool,
}

/// Which optional figures of a [`MethodResult`] were computed. Positions and corrections
/// always are; how many measurements got a w-test is [`MethodResult::w_tested`] and which
/// trees have a covariance is each [`MappedTree::cov`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Computed {
    /// The fit: `[pvv]`, degrees of freedom, variance factor and its chi-square test
    /// (`engine::Settings::statistics`). When false those fields are NaN or 0.
    pub fit: bool,
    /// Whether data snooping searched the w-tests for blamed trees (global method, with
    /// [`AdjustSettings::snooping`] and w-tests computed).
    pub snooping: bool,
}

/// The result of one method.
#[derive(Debug, Clone, PartialEq)]
pub struct MethodResult {
    /// [`Method::TwoStage`] or [`Method::Global`].
    pub method: Method,
    /// The map.
    pub map: TreeMap,
    /// Degrees of freedom (summed over the stages for the two-stage method).
    pub dof: usize,
    /// The expected `[pvv]` the variance factor divides by: `dof` for independent
    /// measurements; for the global method with [`MeasurementSet::correlations`], their
    /// expectation under the correlations (docs/statistics.md).
    pub expected_pvv: f64,
    /// A-posteriori variance factor `[pvv] / dof` of the data as given (the two-stage value sums all stages'
    /// `[pvv]` and `dof`: an approximation, as stage 1 reuses stage-2 cells; on correctly
    /// modelled noise stage 1 alone comes out near 0.89 and stage 2 near 1.02, see the
    /// docs/grove.md, "Two-stage variance factor").
    pub variance_factor: f64,
    /// The objective `[pvv]` (sum of squared corrections over variances) of the adjustment of
    /// the data as given (summed over the stages for the two-stage method).
    pub pvv: f64,
    /// The two-sided chi-square acceptance interval of the variance factor at the engine's
    /// confidence (`engine::Settings::confidence`); `(NaN, NaN)` for 0 degrees of freedom.
    pub chi2_interval: (f64, f64),
    /// Whether the variance factor passes the two-sided chi-square test.
    pub chi2_passed: bool,
    /// Measurements with |w| above the engine's per-measurement critical value (Baarda's
    /// 3.29) in the adjustment of the data as given, largest first. On a clean grove about
    /// 0.1 % of the measurements land here by chance; trees are blamed only on
    /// [`MethodResult::blame_critical_w`].
    pub flagged: Vec<FlaggedMeasurement>,
    /// The critical |w| against which trees are blamed: the family-wise value
    /// [`family_critical_w`] for the `w_tested` tests, times `sqrt(max(1, variance
    /// factor))` (the w-test against the a-posteriori variance). NaN when nothing was tested.
    pub blame_critical_w: f64,
    /// Every measurement's correction and standardized residual (for the two-stage method,
    /// per stage: stage-1 quantities are the turned corridors').
    pub residuals: Vec<MeasurementResidual>,
    /// How many measurements got a w-test (0 when the engine computed none: statistics off,
    /// or a problem too large for them, see `engine::Settings::redundancy_limit`).
    pub w_tested: usize,
    /// Global method: measurements down-weighted by data snooping (variance x 1e6) because
    /// they fail the family-wise test and touch a tree blamed for it; the map comes from the
    /// final, cleaned adjustment ([`MethodResult::final_fit`]). Empty for the two-stage method
    /// and when snooping found nothing.
    pub downweighted: Vec<DownWeighted>,
    /// Global method, when snooping down-weighted measurements: the fit of the final
    /// adjustment, whose map this is. The other figures of this result (`dof`,
    /// `variance_factor`, `pvv`, `residuals`, `flagged`) are the adjustment of the data as
    /// given.
    pub final_fit: Option<Fit>,
    /// SQP iterations (summed over the stages; a stage 1 solved by the reduced system counts
    /// its Newton iterations).
    pub iterations: usize,
    /// Wall time of the adjustment, seconds (solves and covariances).
    pub seconds: f64,
    /// Two-stage method: how each stage-1 corridor was solved (bottom, then top). Empty for
    /// the global method.
    pub stage1: Vec<Stage1Report>,
    /// Two-stage method: how stage 2 took the corridors' end trees. `None` for the global
    /// method.
    pub stage2_ends: Option<Stage2Ends>,
    /// Which optional figures were computed.
    pub computed: Computed,
    /// Why figures that were asked for were not computed (redundancy numbers and w-tests, tree
    /// covariances: a problem too large for them under the engine's
    /// `selected_inverse_max_entries` and `redundancy_limit`), one sentence each.
    pub not_computed: Vec<String>,
}

/// How one stage-1 corridor of the two-stage method was solved.
#[derive(Debug, Clone, PartialEq)]
pub struct Stage1Report {
    /// Which extremal pair of tree lines.
    pub side: ExtremalPair,
    /// The solver asked for ([`AdjustSettings::stage1_solver`]).
    pub requested: Stage1Solver,
    /// The solver whose positions the map holds.
    pub used: Stage1Solver,
    /// When [`Stage1Solver::Reduced`] was asked for and the engine's KKT solve was used
    /// instead: why, in words (how the reduced system ended, or that the corridor was too
    /// long for it, see [`stages::REDUCED_MAX_CELLS`]).
    pub fallback: Option<String>,
    /// Cells of the turned corridor (rows - 1).
    pub cells: usize,
    /// Iterations taken (reduced Newton and engine SQP, both after a fallback).
    pub iterations: usize,
}

impl Stage1Report {
    fn of(s: &Stage1, requested: Stage1Solver) -> Self {
        Self {
            side: s.side,
            requested,
            used: s.used(),
            fallback: s.fallback.clone(),
            cells: s.obs.cells.len(),
            iterations: s.iterations(),
        }
    }

    /// A one-line note for reports; `None` for the default path (KKT asked for and used).
    pub fn note(&self) -> Option<String> {
        let name = stages::stage1_name(self.side);
        match (self.requested, self.used, &self.fallback) {
            (Stage1Solver::Kkt, _, _) => None,
            (Stage1Solver::Reduced, Stage1Solver::Reduced, _) => Some(format!(
                "{name}: solved by the reduced 4N+1 system ({} cells, {} Newton iterations): \
                 positions and corrections only (no covariances for its trees, no w-tests for \
                 its quantities)",
                self.cells, self.iterations
            )),
            (Stage1Solver::Reduced, Stage1Solver::Kkt, reason) => Some(format!(
                "{name}: the reduced 4N+1 system was {}; solved by the engine's KKT instead",
                reason.as_deref().unwrap_or("without converging")
            )),
        }
    }
}

/// The result of [`adjust`].
#[derive(Debug, Clone, PartialEq)]
pub struct Adjustment {
    /// What validation changed (floored variances).
    pub validation: ValidationReport,
    /// The variance floors validation applied ([`AdjustSettings::floor`]).
    pub floor: VarianceFloor,
    /// Largest distance between a surveyed corner and its dead-reckoned position, metres.
    pub misclosure_m: f64,
    /// The two-stage result, when requested.
    pub two_stage: Option<MethodResult>,
    /// The global result, when requested.
    pub global: Option<MethodResult>,
}

/// Adjust a measurement set with the four surveyed corners.
///
/// Validates (and floors) the set, checks the corners against dead reckoning (an error names
/// the misclosure when it exceeds both `misclosure_abs_m + misclosure_rel * extent` and four
/// times the misclosure's spread propagated from the measurement variances), then runs
/// the requested methods. A method that does not converge is an error naming its stage.
pub fn adjust(
    ms: &MeasurementSet,
    corners: &CornerTrees,
    settings: &AdjustSettings,
) -> Result<Adjustment, Error> {
    adjust_with(ms, corners, settings, &engine::solve)
}

pub(crate) fn adjust_with(
    ms: &MeasurementSet,
    corners: &CornerTrees,
    settings: &AdjustSettings,
    solver: SolveFn<'_>,
) -> Result<Adjustment, Error> {
    settings.validate()?;
    let mut ms = ms.clone();
    let validation = validate(&mut ms, &settings.floor)?;
    let cs = [
        corners.first_row_start,
        corners.first_row_end,
        corners.last_row_start,
        corners.last_row_end,
    ];
    if cs.iter().any(|p| !(p[0].is_finite() && p[1].is_finite())) {
        return Err(Error::NonFiniteKnown);
    }
    let extent = cs
        .iter()
        .flat_map(|a| cs.iter().map(move |b| (a[0] - b[0]).hypot(a[1] - b[1])))
        .fold(0.0, f64::max);
    let misclosure_m = corner_misclosure(&ms, corners);
    // Over a long chain of small cells dead reckoning itself drifts by metres (a 12 x 100
    // vineyard: 8-11 m at the a-priori variances), so the tolerance is never below what the
    // measurements' own variances explain.
    let spread_m = corner_misclosure_spread(&ms, corners, MISCLOSURE_DRAWS);
    let tolerance_m = (settings.misclosure_abs_m + settings.misclosure_rel * extent)
        .max(MISCLOSURE_SIGMAS * spread_m);
    if misclosure_m.is_nan() || misclosure_m > tolerance_m {
        return Err(Error::CornerMisclosure {
            misclosure_m,
            tolerance_m,
        });
    }
    let two_stage = match settings.method {
        Method::TwoStage | Method::Both => Some(run_two_stage(&ms, corners, settings, solver)?),
        Method::Global => None,
    };
    let global = match settings.method {
        Method::Global | Method::Both => Some(run_global(&ms, corners, settings, solver)?),
        Method::TwoStage => None,
    };
    Ok(Adjustment {
        validation,
        floor: settings.floor,
        misclosure_m,
        two_stage,
        global,
    })
}

/// The two-sided chi-square acceptance interval of a variance factor with `dof` degrees of
/// freedom at `confidence`: `(chi2_{(1-c)/2}, chi2_{(1+c)/2}) / dof`; NaNs for 0 dof.
pub fn chi2_interval(dof: usize, confidence: f64) -> (f64, f64) {
    let Ok(d) = ChiSquared::new(dof as f64) else {
        return (f64::NAN, f64::NAN);
    };
    if dof == 0 {
        return (f64::NAN, f64::NAN);
    }
    (
        d.inverse_cdf(0.5 * (1.0 - confidence)) / dof as f64,
        d.inverse_cdf(0.5 * (1.0 + confidence)) / dof as f64,
    )
}

fn chi2(dof: usize, vf: f64, confidence: f64) -> bool {
    let (lo, hi) = chi2_interval(dof, confidence);
    vf.is_finite() && vf >= lo && vf <= hi
}

/// The family-wise critical value of `tests` standardized residuals at level `alpha`: the
/// Bonferroni-adjusted two-sided normal quantile `z_{1 - alpha / (2 tests)}`, never below
/// `per_test` (Baarda's per-measurement value, 3.29 at 0.1 %). A clean adjustment then has
/// any |w| beyond it with probability at most `alpha` (Bonferroni is conservative for the
/// correlated w of an adjustment). 1000 tests at 5 %: 4.06; 10^5 tests: 5.03. NaN for no
/// tests.
pub fn family_critical_w(tests: usize, alpha: f64, per_test: f64) -> f64 {
    if tests == 0 {
        return f64::NAN;
    }
    let Ok(n) = Normal::new(0.0, 1.0) else {
        return per_test;
    };
    let z = n.inverse_cdf(1.0 - alpha / (2.0 * tests as f64));
    if z.is_finite() {
        z.max(per_test)
    } else {
        per_test
    }
}

impl Fit {
    fn of(pvv: f64, dof: usize, confidence: f64) -> Self {
        let variance_factor = if dof > 0 { pvv / dof as f64 } else { f64::NAN };
        Self {
            pvv,
            dof,
            expected_pvv: dof as f64,
            variance_factor,
            chi2_interval: chi2_interval(dof, confidence),
            chi2_passed: chi2(dof, variance_factor, confidence),
        }
    }

    /// The fit tested against the expected `[pvv]` of correlated measurements
    /// ([`correlated::expected_pvv`]): the variance factor `[pvv] / expected`, its interval
    /// that of a chi-square variable with `round(nu)` degrees of freedom (Satterthwaite's).
    fn against(self, (expected, nu): (f64, f64), confidence: f64) -> Self {
        let nu = if nu.is_finite() && nu >= 0.5 && expected > 0.0 {
            nu.round() as usize
        } else {
            0
        };
        let variance_factor = if nu > 0 {
            self.pvv / expected
        } else {
            f64::NAN
        };
        Self {
            expected_pvv: expected,
            variance_factor,
            chi2_interval: chi2_interval(nu, confidence),
            chi2_passed: chi2(nu, variance_factor, confidence),
            ..self
        }
    }
}

fn map_from(
    ms: &MeasurementSet,
    pos: &[Point],
    cov: &[Option<[[f64; 2]; 2]>],
    estimates: &[usize],
    flagged: &[TreeId],
) -> TreeMap {
    let t = ms.trees_per_row;
    let trees = (0..ms.rows * t)
        .map(|i| {
            let id = TreeId {
                row: i / t,
                pos: i % t,
            };
            MappedTree {
                id,
                pos: pos.get(i).copied().unwrap_or([f64::NAN; 2]),
                cov: cov.get(i).copied().flatten(),
                estimates: estimates.get(i).copied().unwrap_or(0),
                fictitious: ms.fictitious.contains(&id),
                flagged: flagged.contains(&id),
            }
        })
        .collect();
    TreeMap {
        rows: ms.rows,
        trees_per_row: t,
        trees,
    }
}

/// Sort the flagged measurements (largest |w| first) and blame trees for those beyond
/// `critical` ([`blame`]).
fn finish_flags(
    mut flagged: Vec<FlaggedMeasurement>,
    critical: f64,
) -> (Vec<FlaggedMeasurement>, Vec<TreeId>) {
    flagged.sort_by(|a, b| b.w.abs().total_cmp(&a.w.abs()));
    let pairs: Vec<(f64, &[TreeId])> = flagged
        .iter()
        .filter(|f| f.w.abs() > critical)
        .map(|f| (f.w, &f.trees[..]))
        .collect();
    let blamed = blame(&pairs);
    (flagged, blamed)
}

/// The critical |w| trees are blamed on: [`family_critical_w`] scaled by the a-posteriori
/// sigma when the variance factor exceeds 1 (the w-test against the a-posteriori variance,
/// Pope's tau test in effect): with a variance factor of 15 nearly every measurement fails
/// the a-priori test, and down-weighting all of a blamed tree's measurements left it 2.4 m off.
fn blame_critical(tests: usize, variance_factor: f64, settings: &AdjustSettings) -> f64 {
    let scale = if variance_factor.is_finite() {
        variance_factor.max(1.0).sqrt()
    } else {
        1.0
    };
    family_critical_w(tests, settings.snooping_alpha, settings.engine.w_critical) * scale
}

/// A tree is blamed by data snooping only when at least this many flagged measurements
/// touch it. A misdetected tree fails most of the measurements it enters (dozens for 0.5 m);
/// a chance exceedance of the critical value (0.1 % of all w-tests: ~20 on a 45 x 55 grove)
/// touches each of its trees once. Blaming on one flag down-weighted three innocent trees
/// there.
const SNOOP_MIN_FLAGS: usize = 2;

/// The tree touched by the largest total |w| of the flagged measurements, among those touched
/// by at least [`SNOOP_MIN_FLAGS`] of them.
fn top_tree(flagged: &[FlaggedMeasurement]) -> Option<TreeId> {
    let mut score: std::collections::HashMap<TreeId, (f64, usize)> =
        std::collections::HashMap::new();
    for f in flagged {
        for t in &f.trees {
            let e = score.entry(*t).or_default();
            e.0 += f.w.abs();
            e.1 += 1;
        }
    }
    score
        .into_iter()
        .filter(|(_, (_, n))| *n >= SNOOP_MIN_FLAGS)
        .max_by(|a, b| a.1.0.total_cmp(&b.1.0).then_with(|| b.0.cmp(&a.0)))
        .map(|(t, _)| t)
}

fn global_flags(gp: &global::GlobalProblem, sol: &Solution) -> Vec<(usize, FlaggedMeasurement)> {
    let mut flagged = Vec::new();
    if let Some(st) = &sol.statistics {
        for (i, m) in gp.measurements.iter().enumerate() {
            if let Some(Some(w)) = st.w.get(m.var.0)
                && w.abs() > st.w_critical
            {
                flagged.push((
                    i,
                    FlaggedMeasurement {
                        label: global_label(m),
                        w: *w,
                        trees: m.trees(),
                    },
                ));
            }
        }
    }
    flagged.sort_by(|a, b| b.1.w.abs().total_cmp(&a.1.w.abs()));
    flagged
}

/// Variance inflation of a measurement blamed on a misdetected tree (sigma x 1000).
const DOWNWEIGHT: f64 = 1e6;

fn run_global(
    ms: &MeasurementSet,
    corners: &CornerTrees,
    settings: &AdjustSettings,
    solver: SolveFn<'_>,
) -> Result<MethodResult, Error> {
    let start = Instant::now();
    // The first adjustment starts from dead reckoning; each snooping round from the previous
    // round's map, which differs from the new optimum only around the blamed tree.
    let mut init = initial_positions(ms, corners);
    let mut work = ms.clone();
    let mut blamed = Vec::new();
    struct First {
        fit: Fit,
        flagged: Vec<FlaggedMeasurement>,
        tested: usize,
        residuals: Vec<MeasurementResidual>,
        critical: f64,
    }
    let mut first: Option<First> = None;
    let mut downweighted: Vec<DownWeighted> = Vec::new();
    let mut iterations = 0;
    let rounds = if settings.snooping {
        settings.snooping_rounds
    } else {
        0
    };
    let confidence = settings.engine.confidence;
    loop {
        let gp = match (settings.global_builder, &settings.model) {
            (Some(build), _) => (build.0)(&work, corners, &init)?,
            (None, Some(m)) => m.build(&work, corners, &init)?,
            (None, None) => global::build(&work, corners, &init)?,
        };
        let sol = solver(&gp.problem, &settings.engine)?;
        iterations += sol.iterations;
        if !sol.converged() {
            return Err(Error::NotConverged {
                stage: "global".into(),
                status: sol.status.clone(),
                fallback: None,
            });
        }
        let indexed = global_flags(&gp, &sol);
        let fit = sol.statistics.as_ref().map_or(
            Fit {
                pvv: f64::NAN,
                dof: 0,
                expected_pvv: f64::NAN,
                variance_factor: f64::NAN,
                chi2_interval: (f64::NAN, f64::NAN),
                chi2_passed: false,
            },
            |s| Fit {
                pvv: s.pvv,
                dof: s.dof,
                expected_pvv: s.dof as f64,
                variance_factor: s.variance_factor,
                chi2_interval: s.chi2_interval,
                chi2_passed: s.chi2_passed,
            },
        );
        // Correlated measurements: test against their expected [pvv], not the dof.
        let fit = if sol.statistics.is_some() && fit.dof > 0 && !work.correlations.is_empty() {
            let pos = gp.estimate(&sol, false).pos;
            let expected = correlated::expected_pvv(&gp, &sol, &work, &pos, fit.dof)?;
            fit.against(expected, confidence)
        } else {
            fit
        };
        let tested = gp
            .measurements
            .iter()
            .filter(|m| {
                sol.statistics
                    .as_ref()
                    .is_some_and(|st| matches!(st.w.get(m.var.0), Some(Some(_))))
            })
            .count();
        // Every round tests against the family-wise value of the first adjustment's tests,
        // scaled by this round's a-posteriori sigma.
        let n_tests = first.as_ref().map_or(tested, |f| f.tested);
        let critical = blame_critical(n_tests, fit.variance_factor, settings);
        if first.is_none() {
            let residuals: Vec<MeasurementResidual> = gp
                .measurements
                .iter()
                .map(|m| residual_of(global_label(m), &sol, m.var))
                .collect();
            first = Some(First {
                fit,
                flagged: indexed.iter().map(|x| x.1.clone()).collect(),
                tested,
                residuals,
                critical,
            });
        }
        let suspects: Vec<&(usize, FlaggedMeasurement)> = indexed
            .iter()
            .filter(|(_, f)| f.w.abs() > critical)
            .collect();
        let list: Vec<FlaggedMeasurement> = suspects.iter().map(|x| x.1.clone()).collect();
        let top = if blamed.len() < rounds {
            top_tree(&list)
        } else {
            None
        };
        let Some(tree) = top else {
            if rounds == 0 {
                // No snooping: flag the trees the first adjustment's family-wise tests blame.
                let pairs: Vec<(f64, &[TreeId])> =
                    list.iter().map(|f| (f.w, &f.trees[..])).collect();
                blamed = blame(&pairs);
            }
            let (with_cov, not_computed) = global_not_computed(&sol, settings);
            let est = gp.estimate(&sol, with_cov);
            let estimates = vec![1; ms.rows * ms.trees_per_row];
            let map = map_from(ms, &est.pos, &est.cov, &estimates, &blamed);
            let final_fit = (!downweighted.is_empty()).then_some(fit);
            let f = first.unwrap_or(First {
                fit,
                flagged: Vec::new(),
                tested: 0,
                residuals: Vec::new(),
                critical: f64::NAN,
            });
            return Ok(MethodResult {
                method: Method::Global,
                map,
                dof: f.fit.dof,
                expected_pvv: f.fit.expected_pvv,
                variance_factor: f.fit.variance_factor,
                pvv: f.fit.pvv,
                chi2_interval: if f.fit.dof > 0 {
                    f.fit.chi2_interval
                } else {
                    chi2_interval(0, confidence)
                },
                chi2_passed: f.fit.chi2_passed,
                flagged: f.flagged,
                blame_critical_w: f.critical,
                residuals: f.residuals,
                w_tested: f.tested,
                downweighted,
                final_fit,
                stage2_ends: None,
                iterations,
                seconds: start.elapsed().as_secs_f64(),
                stage1: Vec::new(),
                computed: Computed {
                    fit: settings.engine.statistics,
                    snooping: rounds > 0 && f.tested > 0,
                },
                not_computed,
            });
        };
        blamed.push(tree);
        let round = blamed.len();
        for (i, f) in suspects {
            if f.trees.contains(&tree) {
                downweighted.push(DownWeighted {
                    label: f.label.clone(),
                    w: f.w,
                    tree,
                    round,
                });
                let m = &gp.measurements[*i];
                if let Some(o) = obs_mut(&mut work, m.corridor, m.cell, m.quantity) {
                    o.var *= DOWNWEIGHT;
                }
            }
        }
        init = gp.estimate(&sol, false).pos;
    }
}

fn obs_mut(
    ms: &mut MeasurementSet,
    corridor: usize,
    cell: usize,
    q: Quantity,
) -> Option<&mut super::types::Obs> {
    let c = ms.corridors.get_mut(corridor)?;
    if cell == 0 {
        return (q == Quantity::Ell).then_some(&mut c.ell0);
    }
    let x = c.cells.get_mut(cell - 1)?;
    Some(match q {
        Quantity::Alpha => &mut x.alpha,
        Quantity::Beta => &mut x.beta,
        Quantity::Gamma => &mut x.gamma,
        Quantity::Vartheta => &mut x.vartheta,
        Quantity::Varsigma => &mut x.varsigma,
        Quantity::D1 => &mut x.d1,
        Quantity::D2 => &mut x.d2,
        Quantity::Delta => &mut x.delta,
        Quantity::Ell => &mut x.ell,
    })
}

/// A corridor's observations with their cell index (0 for ell_0), in the order of
/// [`corridor_quantities`] for a horizontal corridor.
fn obs_quantities(obs: &CorridorObs) -> Vec<(usize, Quantity, Obs)> {
    let mut out = vec![(0, Quantity::Ell, obs.ell0)];
    for (k, c) in obs.cells.iter().enumerate() {
        let n = k + 1;
        out.extend([
            (n, Quantity::Alpha, c.alpha),
            (n, Quantity::Beta, c.beta),
            (n, Quantity::Gamma, c.gamma),
            (n, Quantity::Vartheta, c.vartheta),
            (n, Quantity::D1, c.d1),
            (n, Quantity::D2, c.d2),
            (n, Quantity::Ell, c.ell),
            (n, Quantity::Varsigma, c.varsigma),
            (n, Quantity::Delta, c.delta),
        ]);
    }
    out
}

/// The measured quantities of a corridor solution with their cell index (0 for ell_0).
fn corridor_quantities(cells: &[CellVars], ell0: VarId) -> Vec<(usize, Quantity, VarId)> {
    let mut out = vec![(0, Quantity::Ell, ell0)];
    for (k, c) in cells.iter().enumerate() {
        let n = k + 1;
        out.extend([
            (n, Quantity::Alpha, c.alpha),
            (n, Quantity::Beta, c.beta),
            (n, Quantity::Gamma, c.gamma),
            (n, Quantity::Vartheta, c.vartheta),
            (n, Quantity::D1, c.d1),
            (n, Quantity::D2, c.d2),
            (n, Quantity::Ell, c.ell),
        ]);
        if let Some(v) = c.varsigma {
            out.push((n, Quantity::Varsigma, v));
        }
        if let Some(v) = c.delta {
            out.push((n, Quantity::Delta, v));
        }
    }
    out
}

fn global_label(m: &global::MeasurementRef) -> String {
    format!("corridor {} {}[{}]", m.corridor, m.quantity.name(), m.cell)
}

fn residual_of(label: String, sol: &Solution, var: VarId) -> MeasurementResidual {
    let st = sol.statistics.as_ref();
    MeasurementResidual {
        label,
        correction: sol.corrections.get(var.0).copied().unwrap_or(f64::NAN),
        redundancy: st.and_then(|st| st.redundancy.get(var.0).copied().flatten()),
        w: st.and_then(|st| st.w.get(var.0).copied().flatten()),
    }
}

fn w_of(sol: &Solution, var: VarId) -> Option<(f64, f64)> {
    let st = sol.statistics.as_ref()?;
    let w = (*st.w.get(var.0)?)?;
    Some((w, st.w_critical))
}

fn run_two_stage(
    ms: &MeasurementSet,
    corners: &CornerTrees,
    settings: &AdjustSettings,
    solver: SolveFn<'_>,
) -> Result<MethodResult, Error> {
    let start = Instant::now();
    let models = match &settings.corridor_models {
        Some(m) => m.clone(),
        None => super::corridor_model::CorridorModels::shipped()?,
    };
    let from_models =
        |obs: &super::types::CorridorObs, kind: super::corridor::CorridorKind, f: Formulation| {
            super::corridor::build_with(&models, obs, kind, f)
        };
    let build: super::corridor::BuildFn<'_> = match &settings.corridor_builder {
        Some(b) => &b.0,
        None => &from_models,
    };
    let ts = stages::two_stage_with(
        ms,
        corners,
        &StageOptions {
            build,
            covariances: settings.covariances,
            formulation: settings.formulation,
            stage1_solver: settings.stage1_solver,
            stage2_ends: settings.stage2_ends,
            keep_factors: false,
            reduced: &settings.reduced,
            reduced_max_cells: stages::REDUCED_MAX_CELLS,
            solver,
            engine: &settings.engine,
        },
    )?;
    let (r, t) = (ms.rows, ms.trees_per_row);
    let nn = t - 1;
    let mut flagged = Vec::new();
    let mut residuals = Vec::new();
    let mut w_tested = 0usize;
    let mut pvv = 0.0;
    let mut dof = 0usize;
    let mut iterations = 0usize;
    let mut stage1 = Vec::with_capacity(2);
    let stats = |s: &CorridorSolution| {
        s.solution
            .statistics
            .as_ref()
            .map_or((0.0, 0), |st| (st.pvv, st.dof))
    };
    for s1 in &ts.stage1 {
        iterations += s1.iterations();
        stage1.push(Stage1Report::of(s1, settings.stage1_solver));
        let name = stages::stage1_name(s1.side);
        let Some(kkt) = &s1.kkt else {
            // Solved by the reduced system: the same minimiser as the engine's, so its
            // corrections and their [pvv] are the adjustment's (redundancy 5M + 1: 5M + 2
            // constraint rows, one free base heading); redundancy numbers and w need the
            // inverse of the KKT matrix, which it does not form.
            if settings.engine.statistics
                && let Some(red) = &s1.reduced
            {
                pvv += red.pvv(&s1.obs);
                dof += 5 * s1.obs.cells.len() + 1;
            }
            let corrected = obs_quantities(&s1.corrected);
            for ((m, q, o), (_, _, c)) in obs_quantities(&s1.obs).into_iter().zip(corrected) {
                residuals.push(MeasurementResidual {
                    label: format!("{name} {}'[{m}]", q.name()),
                    correction: c.mean - o.mean,
                    redundancy: None,
                    w: None,
                });
            }
            continue;
        };
        let (p, d) = stats(kkt);
        pvv += p;
        dof += d;
        let site = |m: usize, second: bool| match s1.side {
            ExtremalPair::Bottom => TreeId {
                row: m,
                pos: usize::from(second),
            },
            ExtremalPair::Top => TreeId {
                row: r - 1 - m,
                pos: if second { nn - 1 } else { nn },
            },
        };
        for (m, q, var) in corridor_quantities(&kkt.cells, kkt.ell0) {
            residuals.push(residual_of(
                format!("{name} {}'[{m}]", q.name()),
                &kkt.solution,
                var,
            ));
            let wc = w_of(&kkt.solution, var);
            w_tested += usize::from(wc.is_some());
            if let Some((w, crit)) = wc
                && w.abs() > crit
            {
                let trees = if m == 0 {
                    vec![site(0, false), site(0, true)]
                } else {
                    vec![
                        site(m - 1, false),
                        site(m, false),
                        site(m - 1, true),
                        site(m, true),
                    ]
                };
                flagged.push(FlaggedMeasurement {
                    label: format!("{name} {}'[{m}]", q.name()),
                    w,
                    trees,
                });
            }
        }
    }
    for (j, s) in ts.stage2.iter().enumerate() {
        iterations += s.solution.iterations;
        let (p, d) = stats(s);
        pvv += p;
        dof += d;
        for (n, q, var) in corridor_quantities(&s.cells, s.ell0) {
            if n == 0 {
                continue; // ell_0 is fixed in stage 2
            }
            residuals.push(residual_of(
                format!("corridor {j} {}[{n}]", q.name()),
                &s.solution,
                var,
            ));
            let wc = w_of(&s.solution, var);
            w_tested += usize::from(wc.is_some());
            if let Some((w, crit)) = wc
                && w.abs() > crit
            {
                let trees = global_trees(q, j, n);
                flagged.push(FlaggedMeasurement {
                    label: format!("corridor {j} {}[{n}]", q.name()),
                    w,
                    trees,
                });
            }
        }
    }
    let fit = Fit::of(pvv, dof, settings.engine.confidence);
    let critical = blame_critical(w_tested, fit.variance_factor, settings);
    let (flagged, blamed) = finish_flags(flagged, critical);
    let map = map_from(ms, &ts.pos, &ts.cov, &ts.estimates, &blamed);
    Ok(MethodResult {
        method: Method::TwoStage,
        map,
        dof,
        expected_pvv: fit.expected_pvv,
        variance_factor: fit.variance_factor,
        pvv,
        chi2_interval: fit.chi2_interval,
        chi2_passed: fit.chi2_passed,
        flagged,
        blame_critical_w: critical,
        residuals,
        w_tested,
        downweighted: Vec::new(),
        final_fit: None,
        iterations,
        seconds: start.elapsed().as_secs_f64(),
        stage1,
        stage2_ends: Some(ts.stage2_ends),
        computed: Computed {
            fit: settings.engine.statistics,
            snooping: false,
        },
        not_computed: Vec::new(),
    })
}

/// Whether the global method computes its trees' covariances, and why the figures asked for
/// but not computed were not: the engine's redundancy numbers and w-tests, and the
/// covariances when the factor is beyond the selected inversion's limit (triangular solves
/// for every tree would take hours on a million trees).
fn global_not_computed(sol: &engine::Solution, settings: &AdjustSettings) -> (bool, Vec<String>) {
    let mut out: Vec<String> = sol
        .statistics
        .as_ref()
        .and_then(|s| s.not_computed.clone())
        .into_iter()
        .collect();
    let refusal = sol.selected_inverse_refusal();
    let with_cov = settings.covariances && refusal.is_none();
    if let Some(why) = refusal.filter(|_| settings.covariances) {
        out.push(format!("tree covariances not computed: {why}"));
    }
    (with_cov, out)
}

fn global_trees(q: Quantity, j: usize, n: usize) -> Vec<TreeId> {
    global::trees_of(q, j, n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chi2_interval_brackets_one() {
        assert!(chi2(100, 1.0, 0.95));
        assert!(!chi2(100, 2.0, 0.95));
        assert!(!chi2(100, 0.5, 0.95));
        assert!(!chi2(0, 1.0, 0.95));
    }

    /// Measurements 4x noisier than their stated sigmas and no blunder: the plain w-test fails
    /// for about 40 % of them, and snooping on it blamed trees and down-weighted nearly all
    /// of their measurements. Against the a-posteriori variance it blames none, and the map
    /// is the plain adjustment's (a uniform variance scale does not move the estimate).
    #[test]
    fn snooping_ignores_uniformly_understated_variances() {
        use super::super::synth::{NoiseModel, for_each_obs, jittered_grove, noisy_measurements};
        let g = jittered_grove(8, 20, 6.0, 4.0, 0.2, 3);
        let loud = NoiseModel {
            angle_sigma_rad: 0.008,
            length_sigma_m: 0.04,
            ..NoiseModel::default()
        };
        let mut ms = noisy_measurements(&g, &loud, 5).unwrap();
        for c in &mut ms.corridors {
            for_each_obs(c, |o, _| o.var /= 16.0);
        }
        let corners = g.corners().unwrap();
        let settings = AdjustSettings {
            covariances: false,
            ..AdjustSettings::default()
        };
        let snooped = adjust(&ms, &corners, &settings).unwrap().global.unwrap();
        assert!(snooped.variance_factor > 8.0, "{}", snooped.variance_factor);
        assert!(snooped.flagged.len() > 100, "{}", snooped.flagged.len());
        let plain = adjust(
            &ms,
            &corners,
            &AdjustSettings {
                snooping: false,
                ..settings
            },
        )
        .unwrap()
        .global
        .unwrap();
        let blamed: Vec<TreeId> = snooped
            .map
            .trees
            .iter()
            .filter(|t| t.flagged)
            .map(|t| t.id)
            .collect();
        assert!(blamed.is_empty(), "blamed {blamed:?}");
        for (a, b) in snooped.map.trees.iter().zip(&plain.map.trees) {
            let d = (a.pos[0] - b.pos[0]).hypot(a.pos[1] - b.pos[1]);
            assert!(d < 1e-9, "tree {:?} moved {d} m", a.id);
        }
    }

    #[test]
    fn gross_corner_misclosure_is_reported() {
        let g = super::super::synth::regular_grove(3, 5, 6.0, 4.0);
        let ms = super::super::synth::exact_measurements(&g, 1e-6, 1e-4, 10).unwrap();
        let mut c = g.corners().unwrap();
        c.last_row_end = [c.last_row_end[0] + 30.0, c.last_row_end[1]];
        match adjust(&ms, &c, &AdjustSettings::default()) {
            Err(Error::CornerMisclosure { misclosure_m, .. }) => {
                assert!((misclosure_m - 30.0).abs() < 1e-9)
            }
            other => panic!("{other:?}"),
        }
    }
}
