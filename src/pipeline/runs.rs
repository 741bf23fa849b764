//! Repeated runs (`--runs K`): per-run figures, their summary over runs and `report.json`.

use super::run::{MapOutcome, MethodFailure, MethodFigures, StageTimes, error_chain};
use crate::grove::{FlooredVariance, SuspectCorner, TreeId, VarianceFloor};
use crate::perception::MeasureSummary;
use crate::report::{PaperFigures, QuantityQuality, measurement_quality, pool_quality};
use crate::sim::RunReport;
use serde::{Deserialize, Serialize};

/// The paper's figures next to ours, for `report.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Report {
    /// What was mapped (preset name or log file).
    pub source: String,
    /// Seeds of the simulated runs.
    pub seeds: Vec<u64>,
    /// The paper's figures (cm), when the preset reproduces one of its experiences.
    pub paper: Option<PaperRef>,
    /// Per run, per method.
    pub runs: Vec<RunFigures>,
    /// Over runs: per method, mean and spread of each statistic (cm).
    pub summary: Vec<MethodSummary>,
    /// Runs that failed (`--runs K` goes on past them; the summary is over the others).
    #[serde(default)]
    pub failed_runs: Vec<FailedRun>,
    /// Per-quantity measurement errors against the truth pooled over the runs (simulated).
    #[serde(default)]
    pub pooled_measurement_quality: Option<Vec<QuantityQuality>>,
}

/// A run of `--runs K` that failed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FailedRun {
    /// Its seed.
    pub seed: u64,
    /// The error, with its causes.
    pub error: String,
}

/// The runs of `--runs K`, failed ones set aside.
#[derive(Debug)]
pub struct Runs {
    /// Figures of every successful run, in seed order.
    pub runs: Vec<RunFigures>,
    /// Seeds of the successful runs.
    pub seeds: Vec<u64>,
    /// The failed runs.
    pub failed: Vec<FailedRun>,
    /// The first successful run's outcome (for the map files).
    pub first: Option<MapOutcome>,
}

/// Run `map(seed)` for every seed; a failing seed is recorded and the others go on.
pub fn collect_runs<E: std::error::Error>(
    seeds: impl IntoIterator<Item = u64>,
    mut map: impl FnMut(u64) -> Result<MapOutcome, E>,
) -> Runs {
    let mut out = Runs {
        runs: Vec::new(),
        seeds: Vec::new(),
        failed: Vec::new(),
        first: None,
    };
    for seed in seeds {
        match map(seed) {
            Ok(o) => {
                out.runs.push(RunFigures::of(&o, Some(seed)));
                out.seeds.push(seed);
                if out.first.is_none() {
                    out.first = Some(o);
                }
            }
            Err(e) => out.failed.push(FailedRun {
                seed,
                error: error_chain(&e),
            }),
        }
    }
    out
}

/// The paper's figures, centimetres.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PaperRef {
    /// Which experience.
    pub name: String,
    /// Extremal trees mean error.
    pub extremal_mean_cm: Option<f64>,
    /// Extremal trees max error.
    pub extremal_max_cm: Option<f64>,
    /// All trees mean error.
    pub all_mean_cm: f64,
    /// All trees max error.
    pub all_max_cm: f64,
}

/// One run's figures.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunFigures {
    /// Seed (simulated runs).
    pub seed: Option<u64>,
    /// Simulator summary.
    pub sim: Option<RunReport>,
    /// Per method.
    pub methods: Vec<MethodFigures>,
    /// Missing trees removed from the map.
    pub removed_trees: Vec<TreeId>,
    /// Corridor bookkeeping.
    pub measurement: MeasureSummary,
    /// Largest corner misclosure of dead reckoning, metres.
    pub misclosure_m: f64,
    /// Variances raised to the grove's floor.
    pub floored_variances: usize,
    /// The first [`crate::grove::FLOORED_LISTED`] of them: corridor, cell, quantity, the
    /// variance given and the floor it was raised to.
    #[serde(default)]
    pub floored_variance_list: Vec<FlooredVariance>,
    /// Quantities seen in a single scan (`n = 1`, variance from the sensor model).
    pub single_sample_quantities: usize,
    /// The variance floors applied.
    #[serde(default)]
    pub variance_floor: VarianceFloor,
    /// Stage times.
    pub timings: StageTimes,
    /// Per-quantity errors of the measurement set against the truth (simulated runs).
    pub measurement_quality: Option<Vec<QuantityQuality>>,
    /// Methods that failed while another one mapped the grove.
    pub failures: Vec<MethodFailure>,
    /// A corner that disagrees with the other three (see [`MapOutcome::suspect_corner`]).
    pub suspect_corner: Option<SuspectCorner>,
}

/// Mean and spread of a statistic over runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    /// Mean over runs.
    pub mean: f64,
    /// Sample standard deviation over runs (0 for one run).
    pub std: f64,
    /// Smallest.
    pub min: f64,
    /// Largest.
    pub max: f64,
}

impl Spread {
    /// Of the given values (NaN for none).
    pub fn of(v: &[f64]) -> Self {
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        let std = if v.len() > 1 {
            (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
        } else {
            0.0
        };
        Self {
            mean,
            std,
            min: v.iter().copied().fold(f64::INFINITY, f64::min),
            max: v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        }
    }
}

/// One method over all runs, centimetres.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MethodSummary {
    /// `two-stage` or `global`.
    pub method: String,
    /// Extremal trees' mean error.
    pub extremal_mean_cm: Option<Spread>,
    /// Extremal trees' max error.
    pub extremal_max_cm: Option<Spread>,
    /// All trees' mean error.
    pub all_mean_cm: Option<Spread>,
    /// All trees' max error.
    pub all_max_cm: Option<Spread>,
    /// Variance factor.
    pub variance_factor: Spread,
    /// Runs whose variance factor passed its chi-square test.
    #[serde(default)]
    pub chi2_passed: usize,
    /// Runs of this method.
    #[serde(default)]
    pub runs: usize,
}

impl RunFigures {
    /// The figures of one outcome.
    pub fn of(o: &MapOutcome, seed: Option<u64>) -> Self {
        Self {
            seed,
            sim: o.sim_report.clone(),
            methods: o.figures(),
            removed_trees: o.removed.clone(),
            measurement: o.measure_summary.clone(),
            misclosure_m: o.adjustment.misclosure_m,
            floored_variances: o.adjustment.validation.floored,
            floored_variance_list: o.adjustment.validation.floored_variances.clone(),
            single_sample_quantities: o.adjustment.validation.single_sample,
            variance_floor: o.adjustment.floor,
            timings: o.timings,
            measurement_quality: o
                .truth
                .as_ref()
                .and_then(|g| measurement_quality(&o.measurements, g).ok()),
            failures: o.failures.clone(),
            suspect_corner: o.suspect_corner.clone(),
        }
    }
}

/// Summaries over runs.
pub fn summarize(runs: &[RunFigures]) -> Vec<MethodSummary> {
    summarize_methods(runs)
}

/// [`crate::report::pool_quality`] over the runs' measurement-quality tables.
pub fn pooled_quality(runs: &[RunFigures]) -> Option<Vec<QuantityQuality>> {
    let tables: Vec<&[QuantityQuality]> = runs
        .iter()
        .filter_map(|r| r.measurement_quality.as_deref())
        .collect();
    pool_quality(&tables)
}

fn summarize_methods(runs: &[RunFigures]) -> Vec<MethodSummary> {
    let mut out = Vec::new();
    for name in ["two-stage", "global"] {
        let ms: Vec<&MethodFigures> = runs
            .iter()
            .filter_map(|r| r.methods.iter().find(|m| m.method == name))
            .collect();
        if ms.is_empty() {
            continue;
        }
        let sp = |f: &dyn Fn(&MethodFigures) -> Option<f64>| -> Option<Spread> {
            let v: Option<Vec<f64>> = ms.iter().map(|m| f(m)).collect();
            v.map(|v| Spread::of(&v))
        };
        out.push(MethodSummary {
            method: name.into(),
            extremal_mean_cm: sp(&|m| m.extremal.map(|s| 100.0 * s.mean_m)),
            extremal_max_cm: sp(&|m| m.extremal.map(|s| 100.0 * s.max_m)),
            all_mean_cm: sp(&|m| m.all.map(|s| 100.0 * s.mean_m)),
            all_max_cm: sp(&|m| m.all.map(|s| 100.0 * s.max_m)),
            variance_factor: Spread::of(&ms.iter().map(|m| m.variance_factor).collect::<Vec<_>>()),
            chi2_passed: ms.iter().filter(|m| m.chi2_passed).count(),
            runs: ms.len(),
        });
    }
    out
}

impl PaperRef {
    /// From the published figures.
    pub fn of(p: &PaperFigures) -> Self {
        Self {
            name: p.name.into(),
            extremal_mean_cm: p.extremal_cm.map(|x| x.0),
            extremal_max_cm: p.extremal_cm.map(|x| x.1),
            all_mean_cm: p.all_cm.0,
            all_max_cm: p.all_cm.1,
        }
    }
}
