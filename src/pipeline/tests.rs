//! Tests of the main job.

use super::run::{adjust_and_score, adjust_methods_with};
use super::*;
use crate::grove::synth::{exact_measurements, regular_grove};
use crate::grove::{
    self, AdjustSettings, CornerTrees, MeasurementSet, Method, SUSPECT_VARIANCE_FACTOR,
};
use crate::io::Corners;
use crate::perception::{MeasureSummary, PerceptionSettings};
use crate::sim::{self, SimSettings};

fn setup() -> (MeasurementSet, Corners) {
    let g = regular_grove(3, 5, 6.0, 4.0);
    let ms = exact_measurements(&g, 1e-6, 1e-8, 20).unwrap();
    let corners = Corners {
        rows: 3,
        trees_per_row: 5,
        trees: g.corners().unwrap(),
        frame: None,
    };
    (ms, corners)
}

#[test]
fn a_failed_seed_is_recorded_and_the_others_go_on() {
    let mut spec = crate::sim::GrovePreset::PaperRegular.spec();
    spec.rows = 3;
    spec.trees_per_row = 5;
    let mut settings = Settings::default();
    settings.adjust.covariances = false;
    let runs = collect_runs([1, 2, 3], |seed| {
        if seed == 2 {
            return Err(Error::NoCorners);
        }
        let grove = crate::sim::generate_grove(&spec, seed)?;
        simulate_and_map(&grove, &SimSettings::default(), seed, None, &settings)
    });
    assert_eq!(runs.seeds, vec![1, 3]);
    assert_eq!(runs.runs.len(), 2);
    assert_eq!(runs.failed.len(), 1);
    assert_eq!(runs.failed[0].seed, 2);
    assert!(runs.failed[0].error.contains("no corners"));
    assert_eq!(
        runs.first
            .as_ref()
            .and_then(|o| o.sim_report.as_ref())
            .map(|_| ()),
        Some(())
    );
    let summary = summarize(&runs.runs);
    assert!(summary.iter().all(|m| m.variance_factor.mean.is_finite()));
}

#[test]
fn measurements_are_written_even_when_the_corner_check_fails() {
    let mut spec = crate::sim::GrovePreset::PaperRegular.spec();
    spec.rows = 3;
    spec.trees_per_row = 5;
    let grove = crate::sim::generate_grove(&spec, 1).unwrap();
    let dir = std::env::temp_dir().join(format!("olivar-ms-early-{}", std::process::id()));
    let settings = Settings {
        measurements_dir: Some(dir.clone()),
        ..Settings::default()
    };
    // Corners 40 m off: measurement succeeds, the corner check fails.
    let run = sim::simulate(&grove, &SimSettings::default(), 1).unwrap();
    let mut c = grove.corners().unwrap();
    c.last_row_end[1] += 40.0;
    let corners = Corners {
        rows: 3,
        trees_per_row: 5,
        trees: c,
        frame: None,
    };
    let (row, tree, radius) = sim::nominal_layout(&grove);
    let perception = PerceptionSettings::for_layout(row, tree, radius);
    let e = map_log(&run.records, &corners, &perception, &settings).unwrap_err();
    assert!(matches!(e, Error::CornerCheck(_)), "{e}");
    let text = std::fs::read_to_string(dir.join("measurements.json")).unwrap();
    let ms = MeasurementSet::from_json(&text).unwrap();
    assert_eq!((ms.rows, ms.trees_per_row), (3, 5));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_corner_surveyed_3_m_off_is_named_after_the_adjustment() {
    let mut spec = crate::sim::GrovePreset::PaperRegular.spec();
    spec.rows = 4;
    spec.trees_per_row = 16;
    let grove = crate::sim::generate_grove(&spec, 2).unwrap();
    let run = sim::simulate(&grove, &SimSettings::default(), 2).unwrap();
    let (row, tree, radius) = sim::nominal_layout(&grove);
    let perception = PerceptionSettings::for_layout(row, tree, radius);
    let mut settings = Settings::default();
    settings.adjust.covariances = false;
    let mut c = grove.corners().unwrap();
    let corners = |c| Corners {
        rows: 4,
        trees_per_row: 16,
        trees: c,
        frame: None,
    };
    let o = map_log(&run.records, &corners(c), &perception, &settings).unwrap();
    assert_eq!(o.suspect_corner, None);
    // 3 m along row 0 (60 m): within the gross line check's 1 m + 5 %.
    c.first_row_end[1] += 3.0;
    let o = map_log(&run.records, &corners(c), &perception, &settings).unwrap();
    let vf = o.best().unwrap().variance_factor;
    assert!(vf > SUSPECT_VARIANCE_FACTOR, "{vf}");
    let s = o.suspect_corner.unwrap();
    assert_eq!(s.corner, crate::grove::Corner::FirstRowEnd, "{s}");
}

#[test]
fn floored_variances_are_listed_in_the_run_figures() {
    // setup()'s lengths have variance 1e-8 m^2, below the 1e-6 floor: 2 corridors of
    // 1 + 4 * 4 lengths.
    let (ms, corners) = setup();
    let mut settings = Settings::default();
    settings.adjust.covariances = false;
    let summary = MeasureSummary {
        corridors: Vec::new(),
        skipped_records: 0,
        persistent_sigma_m: 0.0,
        persistent_pairs: 0,
    };
    let o = adjust_and_score(
        ms,
        summary,
        corners,
        None,
        None,
        &settings,
        StageTimes::default(),
    )
    .unwrap();
    let f = RunFigures::of(&o, None);
    assert_eq!(f.floored_variances, 2 * 17);
    assert_eq!(f.floored_variance_list.len(), 2 * 17);
    assert_eq!(
        f.floored_variance_list,
        o.adjustment.validation.floored_variances
    );
    let first = f.floored_variance_list[0];
    assert_eq!((first.corridor, first.cell), (0, 0));
    assert_eq!((first.given_var, first.floored_var), (1e-8, 1e-6));
    let json = serde_json::to_value(&f).unwrap();
    assert_eq!(json["floored_variance_list"][0]["quantity"], "ell");
}

#[test]
fn either_method_failing_leaves_the_other_map() {
    let (ms, corners) = setup();
    let settings = AdjustSettings {
        method: Method::Both,
        covariances: false,
        ..AdjustSettings::default()
    };
    for broken in [Method::Global, Method::TwoStage] {
        let adjust = |ms: &MeasurementSet, c: &CornerTrees, s: &AdjustSettings| {
            if s.method == broken {
                Err(grove::Error::NotConverged {
                    stage: "test".into(),
                    status: crate::engine::Status::MaxIterations,
                    fallback: None,
                })
            } else {
                grove::adjust(ms, c, s)
            }
        };
        let (a, failures) = adjust_methods_with(&ms, &corners, &settings, &adjust).unwrap();
        assert_eq!(failures.len(), 1);
        let (name, kept) = match broken {
            Method::Global => ("global", a.two_stage.is_some() && a.global.is_none()),
            _ => ("two-stage", a.global.is_some() && a.two_stage.is_none()),
        };
        assert_eq!(failures[0].method, name);
        assert!(
            failures[0]
                .error
                .contains("did not converge: the iteration limit was reached"),
            "{}",
            failures[0].error
        );
        assert!(kept, "{name} failed: the other map must stand");
    }
    // Both failing is an error.
    let fail =
        |_: &MeasurementSet, _: &CornerTrees, _: &AdjustSettings| Err(grove::Error::NonFiniteKnown);
    assert!(adjust_methods_with(&ms, &corners, &settings, &fail).is_err());
}
