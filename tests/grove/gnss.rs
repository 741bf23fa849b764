//! `models/grove_gnss.lsq`: trees surveyed by RTK GNSS (`--extra`) georeference the map
//! instead of four fixed corners; a surveyed interior tree pulls the map there, and its sigma
//! in the map follows the survey's.
#![allow(clippy::unwrap_used, missing_docs)]

use olivar::grove::extra::GroveExtra;
use olivar::grove::model_path::GroveModel;
use olivar::grove::synth::{NoiseModel, jittered_grove, noisy_measurements};
use olivar::grove::{AdjustSettings, Grove, MeasurementSet, TreeMap, adjust};
use olivar::lang::Source;

const GNSS_MODEL: &str = "models/grove_gnss.lsq";

/// A survey entry of tree (row, pos) at `p` with covariance `cov`.
fn survey(row: usize, pos: usize, p: [f64; 2], cov: [[f64; 2]; 2]) -> serde_json::Value {
    serde_json::json!({"row": row, "pos": pos, "position": p, "covariance": cov})
}

fn gnss_model(surveys: &[serde_json::Value]) -> GroveModel {
    let text = std::fs::read_to_string(GNSS_MODEL).unwrap();
    let extra = serde_json::json!({ "gnss": surveys }).to_string();
    let extra = GroveExtra::from_json("extra.json", &extra).unwrap();
    GroveModel::with_extra(&Source::new(GNSS_MODEL, text), Some(extra)).unwrap()
}

fn global_map(ms: &MeasurementSet, g: &Grove, model: GroveModel) -> TreeMap {
    let settings = AdjustSettings {
        model: Some(model),
        snooping: false,
        ..AdjustSettings::default()
    };
    adjust(ms, &g.corners().unwrap(), &settings)
        .unwrap()
        .global
        .unwrap()
        .map
}

/// The four corners surveyed at their true positions, 1 cm sigma, correlated.
fn corner_surveys(g: &Grove) -> Vec<serde_json::Value> {
    let (r, t) = (g.rows, g.trees_per_row);
    let cov = [[1e-4, 3e-5], [3e-5, 1.5e-4]];
    [(0, 0), (0, t - 1), (r - 1, 0), (r - 1, t - 1)]
        .into_iter()
        .map(|(row, pos)| survey(row, pos, g.trees[row * t + pos].pos, cov))
        .collect()
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

fn sigma(map: &TreeMap, k: usize) -> f64 {
    let c = map.trees[k].cov.unwrap();
    (c[0][0] + c[1][1]).sqrt()
}

#[test]
fn a_surveyed_interior_tree_pulls_the_map_there() {
    let g = jittered_grove(5, 7, 6.0, 4.0, 0.2, 5);
    let ms = noisy_measurements(&g, &NoiseModel::default(), 5).unwrap();
    let corners = corner_surveys(&g);
    let plain = global_map(&ms, &g, gnss_model(&corners));
    // The corners are adjusted (not held): they have covariances, close to the survey's.
    for k in [0, 6, 28, 34] {
        let s = sigma(&plain, k);
        assert!(s > 1e-3 && s < 0.017, "corner {k}: sigma {s}");
    }
    // Survey interior tree (2, 3) 8 cm away from where the plain map has it.
    let k = 2 * 7 + 3;
    let target = [plain.trees[k].pos[0] + 0.06, plain.trees[k].pos[1] - 0.05];
    let (mut last_d, mut last_s) = (dist(plain.trees[k].pos, target), sigma(&plain, k));
    let neighbour = 2 * 7 + 4;
    let mut last_nd = dist(plain.trees[neighbour].pos, plain.trees[neighbour].pos);
    for s in [0.05, 0.01, 0.002] {
        let mut surveys = corners.clone();
        surveys.push(survey(2, 3, target, [[s * s, 0.0], [0.0, s * s]]));
        let map = global_map(&ms, &g, gnss_model(&surveys));
        let (d, sg) = (dist(map.trees[k].pos, target), sigma(&map, k));
        assert!(
            d < last_d,
            "sigma {s}: {d} m from the survey, before {last_d}"
        );
        assert!(sg < last_s, "sigma {s}: tree sigma {sg}, before {last_s}");
        // The map around it follows: the neighbour moves further as the survey tightens.
        let nd = dist(map.trees[neighbour].pos, plain.trees[neighbour].pos);
        assert!(
            nd > last_nd,
            "sigma {s}: neighbour moved {nd}, before {last_nd}"
        );
        (last_d, last_s, last_nd) = (d, sg, nd);
    }
    // With a 2 mm survey (the scans place the tree within about 7 mm) the tree goes more
    // than 90 % of the way to the survey, its sigma below the survey's.
    assert!(last_d < 0.1 * dist(plain.trees[k].pos, target), "{last_d}");
    assert!(last_s < 0.002 * 2f64.sqrt(), "{last_s}");
}

#[test]
fn surveyed_corners_map_like_fixed_corners() {
    // Corners surveyed at 0.1 mm give (nearly) the fixed-corner map of models/grove.lsq.
    let g = jittered_grove(4, 6, 6.0, 4.0, 0.2, 6);
    let ms = noisy_measurements(&g, &NoiseModel::default(), 6).unwrap();
    let tight: Vec<_> = corner_surveys(&g)
        .into_iter()
        .map(|mut v| {
            v["covariance"] = serde_json::json!([[1e-8, 0.0], [0.0, 1e-8]]);
            v
        })
        .collect();
    let surveyed = global_map(&ms, &g, gnss_model(&tight));
    let fixed = global_map(&ms, &g, GroveModel::shipped().unwrap());
    for (a, b) in surveyed.trees.iter().zip(&fixed.trees) {
        assert!(
            dist(a.pos, b.pos) < 1e-3,
            "{:?}: {:?} vs {:?}",
            a.id,
            a.pos,
            b.pos
        );
    }
}

#[test]
fn gnss_extra_errors_name_the_json_path_and_the_model() {
    let g = jittered_grove(3, 4, 6.0, 4.0, 0.2, 7);
    let ms = noisy_measurements(&g, &NoiseModel::default(), 7).unwrap();
    let mut surveys = corner_surveys(&g);
    surveys.push(survey(3, 1, [0.0, 0.0], [[1e-4, 0.0], [0.0, 1e-4]]));
    let settings = AdjustSettings {
        model: Some(gnss_model(&surveys)),
        ..AdjustSettings::default()
    };
    let e = adjust(&ms, &g.corners().unwrap(), &settings)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("extra.json") && e.contains("gnss[4].row"), "{e}");
    // The shipped model declares no GNSS families: naming the family, both files.
    let extra = serde_json::json!({ "gnss": corner_surveys(&g) }).to_string();
    let extra = GroveExtra::from_json("extra.json", &extra).unwrap();
    let src = Source::new("models/grove.lsq", olivar::grove::model_path::GROVE_MODEL);
    let e = GroveModel::with_extra(&src, Some(extra))
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("extra.json") && e.contains("models/grove.lsq") && e.contains("`gnss"),
        "{e}"
    );
    // The GNSS model without extra data: the families it lacks, named with both sides.
    let text = std::fs::read_to_string(GNSS_MODEL).unwrap();
    let e = GroveModel::from_source(&Source::new(GNSS_MODEL, text))
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains(GNSS_MODEL) && e.contains("no extra data") && e.contains("measurement set"),
        "{e}"
    );
}

/// The example (`models/examples/grove_gnss*.json`, written from the test's data with
/// `UPDATE_EXAMPLES=1`) through `olivar check` and `olivar adjust --model --extra`: the surveyed
/// interior tree's sigma is in the map files.
#[test]
fn gnss_model_runs_from_the_cli_on_the_example() {
    use std::process::Command;

    let g = jittered_grove(5, 7, 6.0, 4.0, 0.2, 5);
    let ms = noisy_measurements(&g, &NoiseModel::default(), 5).unwrap();
    let mut surveys = corner_surveys(&g);
    let k = 2 * 7 + 3;
    let truth = g.trees[k].pos;
    surveys.push(survey(
        2,
        3,
        [truth[0] + 0.004, truth[1] - 0.003],
        [[4e-6, 1e-6], [1e-6, 9e-6]],
    ));
    let paths = [
        "models/examples/grove_gnss_measurements.json",
        "models/examples/grove_gnss_corners.json",
        "models/examples/grove_gnss.json",
    ];
    let texts = [
        ms.to_json().unwrap(),
        serde_json::to_string_pretty(&g.corners().unwrap()).unwrap(),
        serde_json::to_string_pretty(&serde_json::json!({ "gnss": surveys })).unwrap(),
    ];
    for (p, t) in paths.iter().zip(&texts) {
        if std::env::var_os("UPDATE_EXAMPLES").is_some() {
            std::fs::write(p, t).unwrap();
        }
        assert_eq!(&std::fs::read_to_string(p).unwrap(), t, "{p}");
    }
    let bin = env!("CARGO_BIN_EXE_olivar");
    let o = Command::new(bin)
        .args(["check", GNSS_MODEL])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let dir = std::env::temp_dir().join(format!("olivar-gnss-cli-{}", std::process::id()));
    let o = Command::new(bin)
        .args(["adjust", "--measurements", paths[0], "--corners", paths[1]])
        .args(["--model", GNSS_MODEL, "--extra", paths[2], "--out-dir"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let map: TreeMap =
        serde_json::from_str(&std::fs::read_to_string(dir.join("map_global.json")).unwrap())
            .unwrap();
    // The surveyed tree is within a few mm of the truth, with a sigma near the survey's.
    assert!(
        dist(map.trees[k].pos, truth) < 0.01,
        "{:?}",
        map.trees[k].pos
    );
    let s = sigma(&map, k);
    assert!(s > 1e-3 && s < (13e-6f64).sqrt(), "{s}");
    // ... and its precision columns in the CSV are filled, as are the (surveyed) corners'.
    let csv = std::fs::read_to_string(dir.join("map_global.csv")).unwrap();
    let line = csv.lines().find(|l| l.starts_with("2,3,")).unwrap();
    let sx: f64 = line.split(',').nth(4).unwrap().parse().unwrap();
    assert!(
        (sx - map.trees[k].cov.unwrap()[0][0].sqrt()).abs() < 1e-6,
        "{line}"
    );
    let corner = csv.lines().find(|l| l.starts_with("0,0,")).unwrap();
    assert!(
        corner.split(',').nth(4).is_some_and(|v| !v.is_empty()),
        "{corner}"
    );
    // The report counts the surveys: 2 equations each, and no tree held (2 R T unknowns).
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap();
    let global = report["methods"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["method"] == "global")
        .unwrap();
    let (r, t) = (5, 7);
    let dof = (r - 1) * (9 * (t - 1) + 1) + 2 * surveys.len() - 2 * r * t;
    assert_eq!(global["dof"].as_u64(), Some(dof as u64), "{global}");
    let txt = std::fs::read_to_string(dir.join("report.txt")).unwrap();
    assert!(txt.contains(&format!("dof {dof} ")), "{txt}");
    std::fs::remove_dir_all(&dir).ok();
}
