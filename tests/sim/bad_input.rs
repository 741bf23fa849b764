#![allow(clippy::unwrap_used, missing_docs)]
//! Impossible groves, out-of-range settings and failing runs give clear errors or statuses.

use olivar::grove::TreeId;
use olivar::perception::PerceptionSettings;
use olivar::sim::{
    Error, GrovePreset, GroveSpec, LidarSettings, RunStatus, SimSettings, generate_grove, simulate,
};

fn small() -> GroveSpec {
    GroveSpec {
        rows: 3,
        trees_per_row: 8,
        ..GrovePreset::PaperRegular.spec()
    }
}

#[test]
fn impossible_groves_are_rejected() {
    let e = generate_grove(&GroveSpec { rows: 0, ..small() }, 1).unwrap_err();
    assert!(matches!(e, Error::InvalidGrove { what: "rows", .. }), "{e}");
    let e = generate_grove(
        &GroveSpec {
            tree_spacing_m: 0.3,
            ..small()
        },
        1,
    )
    .unwrap_err();
    assert!(e.to_string().contains("tree_spacing_m"), "{e}");
    assert!(e.to_string().contains("overlap"), "{e}");
    let e = generate_grove(
        &GroveSpec {
            missing: vec![TreeId { row: 9, pos: 0 }],
            ..small()
        },
        1,
    )
    .unwrap_err();
    assert!(e.to_string().contains("outside"), "{e}");
    // A grove file with two overlapping trunks.
    let mut grove = generate_grove(&small(), 1).unwrap();
    grove.trees[1].pos = [grove.trees[0].pos[0] + 0.1, grove.trees[0].pos[1]];
    let e = simulate(&grove, &SimSettings::default(), 1).unwrap_err();
    assert!(e.to_string().contains("overlap"), "{e}");
    let mut grove = generate_grove(&small(), 1).unwrap();
    grove.trees.pop();
    assert!(simulate(&grove, &SimSettings::default(), 1).is_err());
}

#[test]
fn sensor_settings_out_of_range_are_rejected() {
    let cases = [
        LidarSettings {
            beams: 0,
            ..LidarSettings::default()
        },
        LidarSettings {
            range_max_m: -1.0,
            ..LidarSettings::default()
        },
        LidarSettings {
            rate_hz: 0.0,
            ..LidarSettings::default()
        },
        LidarSettings {
            beams: 800,
            ..LidarSettings::default()
        },
        LidarSettings {
            dropout_prob: 1.5,
            ..LidarSettings::default()
        },
    ];
    for lidar in cases {
        let e = lidar.validate().unwrap_err();
        assert!(matches!(e, Error::InvalidSettings { .. }), "{e}");
        let settings = SimSettings {
            lidar,
            ..SimSettings::default()
        };
        let grove = generate_grove(&small(), 1).unwrap();
        assert!(simulate(&grove, &settings, 1).is_err());
    }
    let bad_perception = SimSettings {
        perception: Some(PerceptionSettings {
            row_spacing_m: f64::NAN,
            ..PerceptionSettings::default()
        }),
        ..SimSettings::default()
    };
    let e = simulate(&generate_grove(&small(), 1).unwrap(), &bad_perception, 1).unwrap_err();
    assert!(e.to_string().contains("row_spacing_m"), "{e}");
}

#[test]
fn a_run_is_bounded_in_time() {
    let grove = generate_grove(&small(), 1).unwrap();
    let settings = SimSettings {
        max_time_s: Some(5.0),
        ..SimSettings::default()
    };
    let run = simulate(&grove, &settings, 1).unwrap();
    assert!(matches!(run.report.status, RunStatus::TimedOut { .. }));
    assert!(run.records.len() <= 52);
}

#[test]
fn a_robot_that_cannot_see_its_rows_reports_lost() {
    // The robot is told rows are 20 m apart: it never finds its corridor's rows.
    let grove = generate_grove(&small(), 1).unwrap();
    let settings = SimSettings {
        perception: Some(PerceptionSettings::for_layout(20.0, 4.0, 0.15)),
        ..SimSettings::default()
    };
    let run = simulate(&grove, &settings, 1).unwrap();
    assert!(
        matches!(run.report.status, RunStatus::Lost { .. }),
        "{:?}",
        run.report
    );
}

#[test]
fn a_trunk_in_the_corridor_is_a_collision() {
    // A tree of row 0 moved onto corridor 0's centre line, far from its row.
    let mut grove = generate_grove(&small(), 1).unwrap();
    grove.trees[4].pos = [3.0, grove.trees[4].pos[1]];
    let run = simulate(&grove, &SimSettings::default(), 1).unwrap();
    match run.report.status {
        RunStatus::Collided { tree, .. } => assert_eq!(tree, Some(TreeId { row: 0, pos: 4 })),
        other => panic!("expected a collision, got {other:?}"),
    }
    assert!(run.report.min_clearance_m < 0.0);
}
