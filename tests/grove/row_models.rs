//! The row models users extend the grove with: `models/grove_straight_rows.lsq` (each row's
//! trees on one free straight line, within a planting tolerance) and
//! `models/grove_row_azimuth.lsq` (each row's known azimuth), both fed through `--extra`.
#![allow(clippy::unwrap_used, missing_docs)]

use std::f64::consts::FRAC_PI_2;
use std::process::Command;

use olivar::grove::extra::GroveExtra;
use olivar::grove::model_path::GroveModel;
use olivar::grove::synth::{NoiseModel, jittered_grove, noisy_measurements};
use olivar::grove::{AdjustSettings, Grove, Method, MethodResult, TreeMap, adjust};
use olivar::lang::Source;
use olivar::pipeline::{self, simulate_and_map};
use olivar::report::accuracy;
use olivar::sim::{GrovePreset, RealismPreset, SimSettings, generate_grove};

const STRAIGHT: &str = "models/grove_straight_rows.lsq";
const AZIMUTH: &str = "models/grove_row_azimuth.lsq";

fn model(path: &str, extra: serde_json::Value) -> GroveModel {
    let text = std::fs::read_to_string(path).unwrap();
    let extra = GroveExtra::from_json("extra.json", &extra.to_string()).unwrap();
    GroveModel::with_extra(&Source::new(path, text), Some(extra)).unwrap()
}

/// Every tree's offset from its row's line measured as 0 with sigma `tol_m`.
fn straight_rows(tol_m: f64) -> GroveModel {
    model(
        STRAIGHT,
        serde_json::json!({"measured": {"offset": {"value": 0.0, "variance": tol_m * tol_m}}}),
    )
}

/// Row azimuths `az` (one per row), each with sigma `sigma_rad`.
fn row_azimuth(az: &[f64], sigma_rad: f64) -> GroveModel {
    model(
        AZIMUTH,
        serde_json::json!({"measured": {"azimuth": {"values": az, "variance": sigma_rad * sigma_rad}}}),
    )
}

fn global(
    ms: &olivar::grove::MeasurementSet,
    g: &Grove,
    model: Option<GroveModel>,
) -> MethodResult {
    let s = AdjustSettings {
        method: Method::Global,
        model,
        snooping: false,
        ..AdjustSettings::default()
    };
    adjust(ms, &g.corners().unwrap(), &s)
        .unwrap()
        .global
        .unwrap()
}

fn mean_error(truth: &Grove, map: &TreeMap) -> f64 {
    accuracy(truth, map).unwrap().all.mean_m
}

/// Direction of row `r` in a map, from its first tree to its last.
fn row_direction(map: &TreeMap, r: usize) -> f64 {
    let t = map.trees_per_row;
    let (a, b) = (map.trees[r * t].pos, map.trees[r * t + t - 1].pos);
    (b[1] - a[1]).atan2(b[0] - a[0])
}

/// Small vineyards (the preset's spacings, trunks and 3 cm planting scatter, shrunk to
/// 4 rows of 30 vines), simulated under the typical error sources: over seeds 1-3, the
/// straight-row model at the preset's planting tolerance maps the vines more accurately than
/// the plain model, on the same measurements, on every seed and by over 10 % in all; holding
/// the trees exactly on the lines (a micrometre tolerance) does less well, since the vines are
/// not on them.
#[test]
fn straight_rows_map_a_small_vineyard_more_accurately() {
    let mut spec = GrovePreset::Vineyard.spec();
    (spec.rows, spec.trees_per_row, spec.missing_fraction) = (4, 30, 0.0);
    let sim = SimSettings {
        realism: RealismPreset::Typical.settings(),
        ..SimSettings::default()
    };
    let mut settings = pipeline::Settings::default();
    settings.adjust.method = Method::Global;
    settings.adjust.covariances = false;
    let (mut plain, mut soft, mut hard) = (0.0, 0.0, 0.0);
    for seed in 1..=3 {
        let grove = generate_grove(&spec, seed).unwrap();
        let o = simulate_and_map(&grove, &sim, seed, None, &settings).unwrap();
        let remap = |m: GroveModel| {
            let s = AdjustSettings {
                model: Some(m),
                ..settings.adjust.clone()
            };
            let adj = adjust(&o.measurements, &o.corners.trees, &s).unwrap();
            mean_error(&grove, &adj.global.unwrap().map)
        };
        let (p, s, h) = (
            remap(GroveModel::shipped().unwrap()),
            remap(straight_rows(spec.position_sigma_m)),
            remap(straight_rows(1e-6)),
        );
        eprintln!("seed {seed}: plain {p:.4} m, straight rows {s:.4} m, exact lines {h:.4} m");
        assert!(s < p, "seed {seed}: straight rows {s} m vs plain {p} m");
        (plain, soft, hard) = (plain + p, soft + s, hard + h);
    }
    assert!(soft < 0.9 * plain, "straight rows {soft} vs plain {plain}");
    assert!(hard > soft, "exact lines {hard} vs straight rows {soft}");
}

/// On a grove whose rows are straight, the straight-row model adds one equation per tree
/// less two per row, straightens the rows and brings the map closer to the truth; a tight
/// tolerance puts every tree on its row's line.
#[test]
fn straight_rows_straighten_the_rows() {
    let (r, t) = (4, 12);
    let g = jittered_grove(r, t, 2.5, 1.2, 0.0, 9);
    let noise = NoiseModel {
        angle_sigma_rad: 4e-3,
        length_sigma_m: 1e-2,
        ..NoiseModel::default()
    };
    let ms = noisy_measurements(&g, &noise, 9).unwrap();
    let plain = global(&ms, &g, None);
    let tight = global(&ms, &g, Some(straight_rows(1e-4)));
    assert_eq!(tight.dof, plain.dof + r * (t - 2));
    assert!(
        mean_error(&g, &tight.map) < 0.7 * mean_error(&g, &plain.map),
        "{} vs {}",
        mean_error(&g, &tight.map),
        mean_error(&g, &plain.map)
    );
    // Every tree within a fraction of a millimetre of the line through its row's ends
    // (the lines' own offsets from the end trees are tiny too at this tolerance).
    for row in 0..r {
        let (a, b) = (
            tight.map.trees[row * t].pos,
            tight.map.trees[row * t + t - 1].pos,
        );
        let (ux, uy) = (b[0] - a[0], b[1] - a[1]);
        for k in 0..t {
            let p = tight.map.trees[row * t + k].pos;
            let off = (ux * (p[1] - a[1]) - uy * (p[0] - a[0])) / ux.hypot(uy);
            assert!(
                off.abs() < 1e-3,
                "tree ({row}, {k}): {off} m off its row's line"
            );
        }
    }
}

/// Known row azimuths turn the rows: the map's rows run in the given directions (to within
/// the azimuth's sigma, far below the plain map's row-direction error), an azimuth given 2
/// mrad off turns that row by nearly as much, and the redundancy rises by one per row.
#[test]
fn known_row_azimuths_turn_the_rows() {
    let (r, t) = (5, 15);
    let g = jittered_grove(r, t, 6.0, 4.0, 0.0, 4);
    let noise = NoiseModel {
        angle_sigma_rad: 4e-3,
        length_sigma_m: 1e-2,
        ..NoiseModel::default()
    };
    let ms = noisy_measurements(&g, &noise, 4).unwrap();
    let plain = global(&ms, &g, None);
    let truth = vec![FRAC_PI_2; r];
    let known = global(&ms, &g, Some(row_azimuth(&truth, 1e-4)));

    assert_eq!(known.dof, plain.dof + r);
    let worst = |m: &TreeMap| {
        (1..r - 1)
            .map(|row| (row_direction(m, row) - FRAC_PI_2).abs())
            .fold(0.0, f64::max)
    };
    assert!(worst(&known.map) < 2e-4, "{}", worst(&known.map));
    assert!(
        worst(&plain.map) > 3.0 * worst(&known.map),
        "{}",
        worst(&plain.map)
    );
    assert!(mean_error(&g, &known.map) < mean_error(&g, &plain.map));
    // Row 2 given 2 mrad counter-clockwise of the truth: it turns by as much as the weights
    // say, nearly all of it at 20 microradians (the scans fix its direction to about 0.2
    // mrad), about two thirds at 0.1 mrad.
    let mut turned = truth.clone();
    turned[2] += 2e-3;
    let turn = |sigma: f64| {
        let pulled = global(&ms, &g, Some(row_azimuth(&turned, sigma)));
        (
            row_direction(&pulled.map, 2) - row_direction(&known.map, 2),
            row_direction(&pulled.map, 1) - row_direction(&known.map, 1),
        )
    };
    let (loose, _) = turn(1e-4);
    let (tight, next) = turn(2e-5);
    assert!(loose > 1e-3 && loose < tight, "{loose} then {tight}");
    assert!(tight > 1.85e-3 && tight < 2.05e-3, "{tight}");
    // Its neighbour, held by its own azimuth, turns far less.
    assert!(next.abs() < 0.25 * tight, "{next}");
}

/// `olivar map --model M.lsq --extra E.json` runs both row models on a small simulated
/// vineyard, with the example extra data of `models/examples/`: the report's redundancy is the
/// plain model's plus the rows' `T - 2` offsets (straight rows) or their azimuths.
#[test]
fn row_models_run_from_olivar_map() {
    let bin = env!("CARGO_BIN_EXE_olivar");
    let (rows, trees) = (3, 12);
    let dof = |model: &[&str]| {
        let dir = std::env::temp_dir().join(format!(
            "olivar-row-models-{}-{}",
            std::process::id(),
            model.len() + model.first().map_or(0, |m| m.len())
        ));
        let o = Command::new(bin)
            .args([
                "map", "--preset", "vineyard", "--rows", "3", "--trees", "12",
            ])
            .args(["--method", "global", "--no-covariances", "--out-dir"])
            .arg(&dir)
            .args(model)
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{model:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let csv = std::fs::read_to_string(dir.join("map.csv")).unwrap();
        assert!(csv.lines().count() > rows * trees - 3, "{model:?}: {csv}");
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap())
                .unwrap();
        std::fs::remove_dir_all(&dir).ok();
        report["runs"][0]["methods"][0]["dof"].as_u64().unwrap() as usize
    };
    let plain = dof(&[]);
    assert_eq!(
        plain,
        (rows - 1) * (9 * (trees - 1) + 1) - 2 * (rows * trees - 4)
    );
    for (m, e, more) in [
        (
            STRAIGHT,
            "models/examples/grove_straight_rows.json",
            rows * (trees - 2),
        ),
        (AZIMUTH, "models/examples/grove_row_azimuth.json", rows),
    ] {
        let o = Command::new(bin).args(["check", m]).output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert_eq!(dof(&["--model", m, "--extra", e]), plain + more, "{m}");
    }
}
