//! One run of the main job: a log (recorded or simulated) through perception and
//! measurement to the adjustment and its accuracy.

use super::Error;
use super::outputs::write_measurements;
use super::stream::{MeasureStream, StreamSink, rung_offset};
use crate::grove::{
    self, AdjustSettings, Adjustment, CornerTrees, DownWeighted, Fit, Grove, MeasurementSet,
    Method, MethodResult, SUSPECT_VARIANCE_FACTOR, SuspectCorner, TreeId, check_corners,
    suspect_corner, suspect_from_flags,
};
use crate::io::{Corners, LocalFrame};
use crate::perception::{
    LogRecord, MeasureError, MeasureSettings, MeasureSummary, PerceptionSettings,
};
use crate::report::{Accuracy, ErrorStats, accuracy};
use crate::sim::{self, RunReport, SimSettings};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Settings of the main job.
#[derive(Debug, Clone)]
pub struct Settings {
    /// Measurement settings.
    pub measure: MeasureSettings,
    /// Adjustment settings. Default: both methods.
    pub adjust: AdjustSettings,
    /// Corner trees whose surveyed distance disagrees with the scanned one by more than
    /// this fraction (plus 1 m) are rejected. Default 0.05.
    pub corner_tolerance: f64,
    /// Write `measurements.json` into this directory as soon as measurement succeeds (before
    /// the corner check and the adjustment, so a failure later still leaves it). Default none.
    pub measurements_dir: Option<std::path::PathBuf>,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            measure: MeasureSettings::default(),
            adjust: AdjustSettings {
                method: Method::Both,
                ..AdjustSettings::default()
            },
            corner_tolerance: 0.05,
            measurements_dir: None,
        }
    }
}

/// Wall-clock seconds of each stage.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StageTimes {
    /// Simulation (0 for a recorded log).
    pub simulate_s: f64,
    /// Perception over the log.
    pub perception_s: f64,
    /// Measurement.
    pub measure_s: f64,
    /// Adjustment (all methods).
    pub adjust_s: f64,
}

/// One method's figures, for the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MethodFigures {
    /// `two-stage` or `global`.
    pub method: String,
    /// Extremal trees' errors (with a truth).
    pub extremal: Option<ErrorStats>,
    /// All trees' errors (with a truth).
    pub all: Option<ErrorStats>,
    /// A-posteriori variance factor of the adjustment of the data as given.
    pub variance_factor: f64,
    /// Chi-square test of the variance factor passed.
    pub chi2_passed: bool,
    /// The variance factor's chi-square acceptance interval.
    #[serde(default = "nan_pair")]
    pub chi2_interval: (f64, f64),
    /// The objective `[pvv]` of the adjustment of the data as given.
    #[serde(default)]
    pub pvv: f64,
    /// Degrees of freedom.
    pub dof: usize,
    /// What the variance factor divides `pvv` by: `dof`, or the expected `[pvv]` of
    /// correlated measurements ([`MethodResult::expected_pvv`]).
    #[serde(default)]
    pub expected_pvv: f64,
    /// SQP iterations.
    pub iterations: usize,
    /// Measurements failing the per-measurement w-test (Baarda's 3.29).
    pub flagged_measurements: usize,
    /// Measurements w-tested.
    #[serde(default)]
    pub w_tested: usize,
    /// The family-wise critical |w| trees were blamed on (see
    /// [`MethodResult::blame_critical_w`]).
    #[serde(default)]
    pub blame_critical_w: f64,
    /// Trees blamed.
    pub flagged_trees: Vec<TreeId>,
    /// Measurements data snooping down-weighted (global method).
    #[serde(default)]
    pub downweighted: Vec<DownWeighted>,
    /// The final adjustment's fit, when snooping down-weighted measurements (the map is
    /// its; the figures above are the adjustment of the data as given).
    #[serde(default)]
    pub final_fit: Option<Fit>,
    /// Adjustment time, seconds.
    pub seconds: f64,
    /// How the method's parts were solved, when not by the default path (e.g. a stage 1 by
    /// the reduced 4N+1 system, or its fallback to the KKT solve).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub notes: Vec<String>,
}

fn nan_pair() -> (f64, f64) {
    (f64::NAN, f64::NAN)
}

/// Everything one run of the main job produced.
#[derive(Debug, Clone)]
pub struct MapOutcome {
    /// Grove shape and corners, local frame.
    pub corners: Corners,
    /// The true grove, when simulated.
    pub truth: Option<Grove>,
    /// The simulator's run report, when simulated.
    pub sim_report: Option<RunReport>,
    /// The measurement set.
    pub measurements: MeasurementSet,
    /// What measurement saw.
    pub measure_summary: MeasureSummary,
    /// The adjustment.
    pub adjustment: Adjustment,
    /// Methods that failed while another one mapped the grove.
    pub failures: Vec<MethodFailure>,
    /// Accuracy of the two-stage map (with a truth).
    pub two_stage_accuracy: Option<Accuracy>,
    /// Accuracy of the global map (with a truth).
    pub global_accuracy: Option<Accuracy>,
    /// Fictitious (missing) trees removed from the maps.
    pub removed: Vec<TreeId>,
    /// A corner that disagrees with the other three, when the preferred map's variance factor
    /// exceeds [`SUSPECT_VARIANCE_FACTOR`].
    pub suspect_corner: Option<SuspectCorner>,
    /// Stage times.
    pub timings: StageTimes,
    /// The w-test's critical value the adjustment used (`engine::Settings::w_critical`).
    pub w_critical: f64,
}

impl MapOutcome {
    /// The preferred map: global when computed, else two-stage.
    pub fn best(&self) -> Option<&MethodResult> {
        self.adjustment
            .global
            .as_ref()
            .or(self.adjustment.two_stage.as_ref())
    }

    /// Per-method figures.
    pub fn figures(&self) -> Vec<MethodFigures> {
        let mut out = Vec::new();
        let pairs = [
            (
                "two-stage",
                &self.adjustment.two_stage,
                &self.two_stage_accuracy,
            ),
            ("global", &self.adjustment.global, &self.global_accuracy),
        ];
        for (name, res, acc) in pairs {
            let Some(r) = res else { continue };
            let mut trees: Vec<TreeId> = r
                .map
                .trees
                .iter()
                .filter(|t| t.flagged)
                .map(|t| t.id)
                .collect();
            trees.sort();
            out.push(MethodFigures {
                method: name.into(),
                extremal: acc.as_ref().map(|a| a.extremal),
                all: acc.as_ref().map(|a| a.all),
                variance_factor: r.variance_factor,
                chi2_passed: r.chi2_passed,
                chi2_interval: r.chi2_interval,
                pvv: r.pvv,
                dof: r.dof,
                expected_pvv: r.expected_pvv,
                iterations: r.iterations,
                flagged_measurements: r.flagged.len(),
                w_tested: r.w_tested,
                blame_critical_w: r.blame_critical_w,
                flagged_trees: trees,
                downweighted: r.downweighted.clone(),
                final_fit: r.final_fit,
                seconds: r.seconds,
                notes: r
                    .stage1
                    .iter()
                    .filter_map(|s| s.note())
                    .chain(
                        (r.stage2_ends == Some(grove::Stage2Ends::Measured)).then(|| {
                            "stage 2: measured ends (stage 1's estimates with their \
                             covariances, corners held)"
                                .to_string()
                        }),
                    )
                    .collect(),
            });
        }
        out
    }
}

/// Run the requested methods. With both, either method's failure (a two-stage corridor that
/// does not converge on a large grove, a global problem that does not) is kept as a message
/// while the other method's map stands; both failing, or the only method requested failing,
/// is an error (the global method's, when both fail).
fn adjust_methods(
    ms: &MeasurementSet,
    corners: &Corners,
    settings: &AdjustSettings,
) -> Result<(Adjustment, Vec<MethodFailure>), Error> {
    adjust_methods_with(ms, corners, settings, &grove::adjust)
}

type AdjustFn<'a> =
    &'a dyn Fn(&MeasurementSet, &CornerTrees, &AdjustSettings) -> Result<Adjustment, grove::Error>;

pub(super) fn adjust_methods_with(
    ms: &MeasurementSet,
    corners: &Corners,
    settings: &AdjustSettings,
    adjust: AdjustFn<'_>,
) -> Result<(Adjustment, Vec<MethodFailure>), Error> {
    if settings.method != Method::Both {
        return Ok((adjust(ms, &corners.trees, settings)?, Vec::new()));
    }
    let one = |method| {
        let s = AdjustSettings {
            method,
            ..settings.clone()
        };
        adjust(ms, &corners.trees, &s)
    };
    let failure = |method: &str, e: &grove::Error| MethodFailure {
        method: method.into(),
        error: error_chain(e),
    };
    match (one(Method::Global), one(Method::TwoStage)) {
        (Ok(mut adjustment), Ok(a)) => {
            adjustment.two_stage = a.two_stage;
            Ok((adjustment, Vec::new()))
        }
        (Ok(adjustment), Err(e)) => Ok((adjustment, vec![failure("two-stage", &e)])),
        (Err(e), Ok(adjustment)) => Ok((adjustment, vec![failure("global", &e)])),
        (Err(e), Err(_)) => Err(e.into()),
    }
}

pub(super) fn error_chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        text.push_str(": ");
        text.push_str(&c.to_string());
        cause = c.source();
    }
    text
}

/// A method that failed while another one mapped the grove.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MethodFailure {
    /// `two-stage` or `global`.
    pub method: String,
    /// The error, with its causes.
    pub error: String,
}

/// Adjust measurements and compare with the truth when there is one.
pub(super) fn adjust_and_score(
    ms: MeasurementSet,
    summary: MeasureSummary,
    corners: Corners,
    truth: Option<Grove>,
    sim_report: Option<RunReport>,
    settings: &Settings,
    mut timings: StageTimes,
) -> Result<MapOutcome, Error> {
    if let Some(dir) = &settings.measurements_dir {
        write_measurements(&ms, dir)?;
    }
    if corners.rows != ms.rows || corners.trees_per_row != ms.trees_per_row {
        return Err(Error::CornersShape {
            corners: (corners.rows, corners.trees_per_row),
            measurements: (ms.rows, ms.trees_per_row),
        });
    }
    check_corners(&ms, &corners.trees, settings.corner_tolerance).map_err(Error::CornerCheck)?;
    let t0 = Instant::now();
    let (adjustment, failures) = adjust_methods(&ms, &corners, &settings.adjust)?;
    timings.adjust_s = t0.elapsed().as_secs_f64();
    let score = |r: &Option<MethodResult>| -> Result<Option<Accuracy>, Error> {
        match (r, &truth) {
            (Some(r), Some(g)) => Ok(Some(accuracy(g, &r.map)?)),
            _ => Ok(None),
        }
    };
    let two_stage_accuracy = score(&adjustment.two_stage)?;
    let global_accuracy = score(&adjustment.global)?;
    let mut removed = ms.fictitious.clone();
    removed.sort();
    let vf = adjustment
        .global
        .as_ref()
        .or(adjustment.two_stage.as_ref())
        .map_or(0.0, |r| r.variance_factor);
    let suspect_corner = if vf > SUSPECT_VARIANCE_FACTOR {
        suspect_corner(&ms, &corners.trees).or_else(|| {
            adjustment
                .global
                .as_ref()
                .or(adjustment.two_stage.as_ref())
                .and_then(|r| {
                    suspect_from_flags(
                        r.map.rows,
                        r.map.trees_per_row,
                        &r.flagged,
                        settings.adjust.engine.w_critical,
                        vf,
                    )
                })
        })
    } else {
        None
    };
    Ok(MapOutcome {
        corners,
        truth,
        sim_report,
        measurements: ms,
        measure_summary: summary,
        adjustment,
        failures,
        two_stage_accuracy,
        global_accuracy,
        removed,
        suspect_corner,
        timings,
        w_critical: settings.adjust.engine.w_critical,
    })
}

/// Map a recorded log with its corner trees.
pub fn map_log(
    records: &[LogRecord],
    corners: &Corners,
    perception: &PerceptionSettings,
    settings: &Settings,
) -> Result<MapOutcome, Error> {
    map_log_stream(
        records.iter().map(Ok::<_, Error>),
        corners,
        perception,
        settings,
    )
}

/// Map a log streamed record by record (a bag of hours is never held in memory); the first
/// `Err` of the stream stops the job and is returned.
pub fn map_log_stream<R, E>(
    records: impl IntoIterator<Item = Result<R, E>>,
    corners: &Corners,
    perception: &PerceptionSettings,
    settings: &Settings,
) -> Result<MapOutcome, Error>
where
    R: std::borrow::Borrow<LogRecord>,
    Error: From<E>,
{
    let mut stream = MeasureStream::new(
        corners.rows,
        corners.trees_per_row,
        perception,
        &settings.measure,
        rung_offset(corners),
    )?;
    let mut any = false;
    for r in records {
        stream.push(r?.borrow())?;
        any = true;
    }
    if !any {
        return Err(MeasureError::NoCorridorScans.into());
    }
    let (ms, summary, tp, tm) = stream.finish().map_err(|cause| match cause {
        MeasureError::NotObserved { .. } => Error::CornersMisfit {
            rows: corners.rows,
            trees_per_row: corners.trees_per_row,
            row_spacing_m: perception.row_spacing_m,
            tree_spacing_m: perception.tree_spacing_m,
            cause,
        },
        cause => cause.into(),
    })?;
    let timings = StageTimes {
        perception_s: tp,
        measure_s: tm,
        ..StageTimes::default()
    };
    adjust_and_score(ms, summary, *corners, None, None, settings, timings)
}

/// Perception settings for a recorded grove from its corners: nominal spacings from the
/// extremal lines, and the given mean trunk radius.
pub fn perception_for_corners(corners: &Corners, trunk_radius_m: f64) -> PerceptionSettings {
    let c = &corners.trees;
    use crate::geometry::dist;
    let row = 0.5
        * (dist(c.first_row_start, c.last_row_start) + dist(c.first_row_end, c.last_row_end))
        / (corners.rows - 1) as f64;
    let tree = 0.5
        * (dist(c.first_row_start, c.first_row_end) + dist(c.last_row_start, c.last_row_end))
        / (corners.trees_per_row - 1) as f64;
    PerceptionSettings::for_layout(row, tree, trunk_radius_m)
}

/// Simulate the robot in `grove` (seeded), then map it and compare with the truth.
pub fn simulate_and_map(
    grove: &Grove,
    sim_settings: &SimSettings,
    seed: u64,
    frame: Option<LocalFrame>,
    settings: &Settings,
) -> Result<MapOutcome, Error> {
    let t0 = Instant::now();
    let (row, tree, radius) = sim::nominal_layout(grove);
    let psettings = sim_settings
        .perception
        .clone()
        .unwrap_or_else(|| PerceptionSettings::for_layout(row, tree, radius));
    let corner_trees = grove.corners().ok_or(Error::NoCorners)?;
    sim_settings.validate()?;
    let corner_trees = sim::survey_corners(corner_trees, &sim_settings.realism, seed);
    let corners = Corners {
        rows: grove.rows,
        trees_per_row: grove.trees_per_row,
        trees: corner_trees,
        frame,
    };
    // Perception and measurement run on each scan as the simulator makes it.
    let mut sink = StreamSink {
        stream: MeasureStream::new(
            grove.rows,
            grove.trees_per_row,
            &psettings,
            &settings.measure,
            rung_offset(&corners),
        )?,
        error: None,
    };
    let (report, _clutter) =
        sim::simulate_into(grove, sim_settings, seed, &mut sink, &mut |_| true)?;
    if let Some(e) = sink.error {
        return Err(e);
    }
    let (ms, summary, tp, tm) = match sink.stream.finish() {
        Ok(x) => x,
        Err(e) if report.status != sim::RunStatus::Completed => {
            return Err(Error::SimEnded {
                status: report.status,
                cause: e,
            });
        }
        Err(e) => return Err(e.into()),
    };
    let simulate_s = (t0.elapsed().as_secs_f64() - tp - tm).max(0.0);
    let timings = StageTimes {
        simulate_s,
        perception_s: tp,
        measure_s: tm,
        adjust_s: 0.0,
    };
    adjust_and_score(
        ms,
        summary,
        corners,
        Some(grove.clone()),
        Some(report),
        settings,
        timings,
    )
}
