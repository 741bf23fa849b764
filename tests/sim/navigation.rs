#![allow(clippy::unwrap_used, missing_docs)]
//! The robot runs the serpentine through every corridor on its own perception.

use olivar::sim::{
    GrovePreset, GroveSpec, RunStatus, SensorPreset, SimSettings, generate_grove, simulate,
};

#[test]
fn robot_traverses_every_corridor_of_the_paper_grove() {
    let grove = generate_grove(&GrovePreset::PaperRegular.spec(), 1).unwrap();
    let run = simulate(&grove, &SimSettings::default(), 7).unwrap();
    let r = &run.report;
    eprintln!("{r:?}");
    assert_eq!(r.status, RunStatus::Completed);
    assert_eq!(r.corridors_traversed, 9);
    // Stated bounds: within 5 cm of the centre line in every corridor, and never closer than
    // 2.4 m (body to bark) to a trunk (corridor half-width 3 m - trunk 0.15 m - body 0.26 m
    // = 2.59 m when centred).
    assert!(r.max_lateral_error_m < 0.05);
    assert!(r.min_clearance_m > 2.4);
    // The log records the serpentine: corridors 0..9 in order, alternating direction.
    let mut seen = Vec::new();
    for rec in &run.records {
        if let olivar::perception::NavPhase::Corridor { index, reversed } = rec.phase
            && seen.last() != Some(&index)
        {
            assert_eq!(reversed, index % 2 == 1);
            seen.push(index);
        }
    }
    assert_eq!(seen, (0..9).collect::<Vec<_>>());
}

#[test]
fn robot_traverses_the_irregular_grove() {
    let grove = generate_grove(&GrovePreset::PaperIrregular.spec(), 2).unwrap();
    let run = simulate(&grove, &SimSettings::default(), 3).unwrap();
    let r = &run.report;
    eprintln!("{r:?}");
    assert_eq!(r.status, RunStatus::Completed);
    assert_eq!(r.corridors_traversed, 9);
    // Trees displaced by 0.3 m: the local row lines wander, and the robot enters a corridor
    // up to ~0.8 m off its centre after a turn around a displaced pivot; stated bounds: rms
    // below 0.2 m, maximum below 1 m.
    assert!(r.rms_lateral_error_m < 0.2);
    assert!(r.max_lateral_error_m < 1.0);
    assert!(r.min_clearance_m > 1.5);
}

#[test]
fn every_layout_preset_is_traversed() {
    for preset in [
        GrovePreset::TraditionalOlive,
        GrovePreset::IntensiveOlive,
        GrovePreset::SuperIntensive,
        GrovePreset::Vineyard,
    ] {
        let spec = GroveSpec {
            rows: 4,
            trees_per_row: preset.spec().trees_per_row.min(25),
            ..preset.spec()
        };
        let grove = generate_grove(&spec, 4).unwrap();
        let run = simulate(&grove, &SimSettings::default(), 5).unwrap();
        let r = &run.report;
        eprintln!("{preset:?}: {r:?}");
        assert_eq!(r.status, RunStatus::Completed, "{preset:?}: {r:?}");
        assert!(r.min_clearance_m > 0.3, "{preset:?}: {r:?}");
    }
}

#[test]
fn other_sensors_drive_the_grove_too() {
    let spec = GroveSpec {
        rows: 3,
        trees_per_row: 10,
        ..GrovePreset::PaperRegular.spec()
    };
    let grove = generate_grove(&spec, 6).unwrap();
    for sensor in [SensorPreset::Lms1xx, SensorPreset::Utm30lx] {
        let settings = SimSettings {
            lidar: sensor.settings(),
            ..SimSettings::default()
        };
        let run = simulate(&grove, &settings, 8).unwrap();
        eprintln!("{sensor:?}: {:?}", run.report);
        assert_eq!(run.report.status, RunStatus::Completed, "{sensor:?}");
        assert!(run.report.max_lateral_error_m < 0.1, "{sensor:?}");
    }
}
