//! `olivar simulate` writes a scan log; `olivar map --log FILE --corners FILE` maps it. Runs the
//! built binary and checks every output: GeoJSON (through the geojson crate), CSV, report.json,
//! and the map's accuracy against the simulated truth.
#![allow(clippy::unwrap_used, missing_docs)]

use olivar::io::{CsvRow, LocalFrame};
use olivar::sim::{GrovePreset, generate_grove};
use std::path::PathBuf;
use std::process::{Command, Output};

fn ok(o: &Output) {
    assert!(
        o.status.success(),
        "stdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

struct Dir(PathBuf);

impl Drop for Dir {
    fn drop(&mut self) {
        std::fs::remove_dir_all(&self.0).ok();
    }
}

#[test]
fn simulated_log_is_mapped_from_the_cli_with_wgs84_corners() {
    let dir = Dir(std::env::temp_dir().join(format!("olivar-map-cli-{}", std::process::id())));
    let d = &dir.0;
    std::fs::create_dir_all(d).unwrap();
    let mut spec = GrovePreset::PaperRegular.spec();
    spec.rows = 4;
    spec.trees_per_row = 8;
    let grove = generate_grove(&spec, 2).unwrap();
    std::fs::write(d.join("grove.json"), serde_json::to_string(&grove).unwrap()).unwrap();

    // 1. Simulate: a scan log.
    let sim_dir = d.join("sim");
    let o = Command::new(env!("CARGO_BIN_EXE_olivar"))
        .args(["simulate", "--seed", "2", "--grove"])
        .arg(d.join("grove.json"))
        .arg("--out-dir")
        .arg(&sim_dir)
        .output()
        .unwrap();
    ok(&o);
    let log = sim_dir.join("scans.jsonl");
    assert!(log.is_file());

    // 2. The surveyed corners in WGS84; the map's local frame is the tangent plane at the
    //    first corner, which is tree (0, 0).
    let frame = LocalFrame::new(-31.62, -68.54).unwrap();
    let c = grove.corners().unwrap();
    let origin = c.first_row_start;
    let ll = |p: [f64; 2]| {
        let (lat, lon) = frame.to_wgs84([p[0] - origin[0], p[1] - origin[1]]);
        [lat, lon]
    };
    let corners = serde_json::json!({
        "crs": "wgs84", "rows": 4, "trees_per_row": 8,
        "first_row_start": ll(c.first_row_start), "first_row_end": ll(c.first_row_end),
        "last_row_start": ll(c.last_row_start), "last_row_end": ll(c.last_row_end),
    });
    std::fs::write(d.join("corners.json"), corners.to_string()).unwrap();

    // 3. Map the log.
    let out = d.join("out");
    let o = Command::new(env!("CARGO_BIN_EXE_olivar"))
        .args(["map", "--log"])
        .arg(&log)
        .arg("--corners")
        .arg(d.join("corners.json"))
        .arg("--out-dir")
        .arg(&out)
        .output()
        .unwrap();
    ok(&o);
    for f in [
        "map.geojson",
        "map.csv",
        "report.json",
        "measurements.json",
        "corners_local.json",
        "map.svg",
        "map.png",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    // No truth for a recorded log: no error histogram.
    assert!(!out.join("errors.svg").exists());
    // The measurement set and the local corners adjust again with `olivar adjust`.
    let again = out.join("again");
    let a = Command::new(env!("CARGO_BIN_EXE_olivar"))
        .args(["adjust", "--measurements"])
        .arg(out.join("measurements.json"))
        .arg("--corners")
        .arg(out.join("corners_local.json"))
        .arg("--out-dir")
        .arg(&again)
        .output()
        .unwrap();
    ok(&a);
    assert!(again.join("map_global.csv").is_file());

    // GeoJSON: a FeatureCollection of 32 points near the corners.
    let text = std::fs::read_to_string(out.join("map.geojson")).unwrap();
    let gj: geojson::GeoJson = text.parse().unwrap();
    let geojson::GeoJson::FeatureCollection(fc) = gj else {
        panic!("not a FeatureCollection")
    };
    assert_eq!(fc.features.len(), 32);
    let mut from_geojson = std::collections::HashMap::new();
    for f in &fc.features {
        let Some(geojson::GeometryValue::Point { coordinates: p }) =
            f.geometry.as_ref().map(|g| &g.value)
        else {
            panic!("not a point: {f:?}")
        };
        // RFC 7946: [lon, lat].
        assert!(
            (p[0] - -68.54).abs() < 1e-3 && (p[1] - -31.62).abs() < 1e-3,
            "{p:?}"
        );
        let id = f.property("tree_id").unwrap().as_str().unwrap().to_string();
        from_geojson.insert(id, (p[1], p[0]));
    }

    // CSV: every tree, within a few centimetres of the truth, lat/lon as in the GeoJSON.
    let mut rdr = csv::Reader::from_path(out.join("map.csv")).unwrap();
    let rows: Vec<CsvRow> = rdr.deserialize().map(Result::unwrap).collect();
    assert_eq!(rows.len(), 32);
    let mut errors = Vec::new();
    for r in &rows {
        let t = &grove.trees[r.row * 8 + r.pos];
        let truth = [t.pos[0] - origin[0], t.pos[1] - origin[1]];
        errors.push((r.east_m - truth[0]).hypot(r.north_m - truth[1]));
        let (lat, lon) = from_geojson[&r.tree_id];
        assert!((r.lat.unwrap() - lat).abs() < 1e-9 && (r.lon.unwrap() - lon).abs() < 1e-9);
        // The four surveyed corners are fixed (no sigma); every other tree has one.
        let corner = (r.row == 0 || r.row == 3) && (r.pos == 0 || r.pos == 7);
        match r.sigma_e_m {
            Some(s) => assert!(!corner && s > 0.0 && s < 0.05, "{}: sigma {s}", r.tree_id),
            None => assert!(corner, "{}: no sigma", r.tree_id),
        }
    }
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    let max = errors.iter().copied().fold(0.0, f64::max);
    assert!(mean < 0.02 && max < 0.05, "mean {mean} m, max {max} m");

    // report.json: both methods, a finite variance factor, the log as the source.
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert!(report["source"].as_str().unwrap().ends_with("scans.jsonl"));
    let methods = report["runs"][0]["methods"].as_array().unwrap();
    let names: Vec<&str> = methods
        .iter()
        .map(|m| m["method"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["two-stage", "global"]);
    for m in methods {
        let vf = m["variance_factor"].as_f64().unwrap();
        assert!(vf.is_finite() && vf > 0.0, "{m}");
        assert!(m["extremal"].is_null(), "no truth, no accuracy: {m}");
        // The surveyor's figures: [pvv] over its expectation (the dof for independent
        // measurements; less for the global method's correlated ones) is the variance
        // factor, with its interval.
        let (pvv, dof) = (m["pvv"].as_f64().unwrap(), m["dof"].as_f64().unwrap());
        let expected = m["expected_pvv"].as_f64().unwrap();
        assert!((pvv / expected - vf).abs() < 1e-9 * vf, "{m}");
        assert!(expected > 0.0 && expected <= dof, "{m}");
        let (lo, hi) = (
            m["chi2_interval"][0].as_f64().unwrap(),
            m["chi2_interval"][1].as_f64().unwrap(),
        );
        assert!(lo < 1.0 && 1.0 < hi, "{m}");
        assert_eq!(
            m["chi2_passed"].as_bool().unwrap(),
            lo <= vf && vf <= hi,
            "{m}"
        );
    }
    assert_eq!(report["runs"][0]["variance_floor"]["length_var"], 1e-6);
    // report.txt: the same run as printed, per method.
    let txt = std::fs::read_to_string(out.join("report.txt")).unwrap();
    assert!(
        txt.contains("[two-stage]") && txt.contains("[global]"),
        "{txt}"
    );
    assert!(
        txt.contains("chi-square interval [") && txt.contains("variance floors:"),
        "{txt}"
    );

    // The same corners in the local frame: no GeoJSON (and the reason printed) unless
    // --origin places the frame, which then gives the same lat/lon.
    let local = serde_json::json!({
        "crs": "local", "rows": 4, "trees_per_row": 8,
        "first_row_start": [0.0, 0.0],
        "first_row_end": [c.first_row_end[0] - origin[0], c.first_row_end[1] - origin[1]],
        "last_row_start": [c.last_row_start[0] - origin[0], c.last_row_start[1] - origin[1]],
        "last_row_end": [c.last_row_end[0] - origin[0], c.last_row_end[1] - origin[1]],
    });
    std::fs::write(d.join("local.json"), local.to_string()).unwrap();
    for (origin_arg, geojson) in [(None, false), (Some("-31.62,-68.54"), true)] {
        let out_l = d.join(format!("out-local-{geojson}"));
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_olivar"));
        cmd.args(["map", "--no-covariances", "--log"])
            .arg(&log)
            .arg("--corners")
            .arg(d.join("local.json"))
            .arg("--out-dir")
            .arg(&out_l);
        if let Some(a) = origin_arg {
            cmd.arg(format!("--origin={a}"));
        }
        let o = cmd.output().unwrap();
        ok(&o);
        let stdout = String::from_utf8_lossy(&o.stdout);
        assert_eq!(out_l.join("map.geojson").is_file(), geojson);
        assert_eq!(
            stdout.contains("map.geojson not written: the corners are in a local frame"),
            !geojson,
            "{stdout}"
        );
        if geojson {
            let mut rdr = csv::Reader::from_path(out_l.join("map.csv")).unwrap();
            let rows: Vec<CsvRow> = rdr.deserialize().map(Result::unwrap).collect();
            for r in &rows {
                let (lat, lon) = from_geojson[&r.tree_id];
                assert!((r.lat.unwrap() - lat).abs() < 1e-6 && (r.lon.unwrap() - lon).abs() < 1e-6);
            }
        }
    }

    // Simulation-only flags are refused with --log; --origin with WGS84 corners too.
    for extra in [
        vec!["--seed", "3"],
        vec!["--runs", "2", "--preset", "vineyard"],
        vec!["--origin", "1,2"],
        vec!["--trunk-radius", "1e300"],
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_olivar"))
            .args(["map", "--no-files", "--log"])
            .arg(&log)
            .arg("--corners")
            .arg(d.join("corners.json"))
            .args(&extra)
            .output()
            .unwrap();
        assert!(!o.status.success(), "{extra:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(extra[0]), "{extra:?}: {err}");
    }

    // A truncated log (the first half of its lines) names what was never traversed or seen.
    let text = std::fs::read_to_string(&log).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let half = lines[..lines.len() / 2].join("\n") + "\n";
    std::fs::write(d.join("half.jsonl"), half).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_olivar"))
        .args(["map", "--no-files", "--log"])
        .arg(d.join("half.jsonl"))
        .arg("--corners")
        .arg(d.join("corners.json"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("corridor"), "{err}");

    // --log without --corners is refused with a hint.
    let o = Command::new(env!("CARGO_BIN_EXE_olivar"))
        .args(["map", "--no-files", "--log"])
        .arg(&log)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--corners"));
}

#[test]
fn huge_simulated_groves_are_refused_with_a_message() {
    for args in [
        ["--rows", "1099511627776", "--trees", "30"],
        ["--rows", "4", "--trees", "4611686018427387904"],
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_olivar"))
            .arg("map")
            .args(args)
            .arg("--no-files")
            .output()
            .unwrap();
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains("exceeds the maximum of 10000000 trees"),
            "{err}"
        );
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn an_empty_log_file_is_refused_with_a_message() {
    let dir = Dir(std::env::temp_dir().join(format!("olivar-map-empty-{}", std::process::id())));
    let d = &dir.0;
    std::fs::create_dir_all(d).unwrap();
    std::fs::write(d.join("empty.jsonl"), "").unwrap();
    std::fs::write(
        d.join("c.json"),
        r#"{"crs": "local", "rows": 4, "trees_per_row": 6, "first_row_start": [0, 0],
            "first_row_end": [0, 20], "last_row_start": [18, 0], "last_row_end": [18, 20]}"#,
    )
    .unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_olivar"))
        .args(["map", "--no-files", "--log"])
        .arg(d.join("empty.jsonl"))
        .arg("--corners")
        .arg(d.join("c.json"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("empty.jsonl") && err.contains("scan log is empty"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn map_takes_the_reduced_stage1_solver_and_notes_it() {
    let map = |extra: &[&str]| {
        let o = Command::new(env!("CARGO_BIN_EXE_olivar"))
            .args([
                "map",
                "--rows",
                "4",
                "--trees",
                "6",
                "--method",
                "two-stage",
            ])
            .arg("--no-files")
            .args(extra)
            .output()
            .unwrap();
        ok(&o);
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    let kkt = map(&[]);
    let reduced = map(&["--stage1-solver", "reduced"]);
    for side in ["bottom", "top"] {
        let note = format!("note: stage-1 {side}: solved by the reduced 4N+1 system");
        assert!(reduced.contains(&note), "{reduced}");
    }
    assert!(!kkt.contains("note:"), "{kkt}");
    // The same map: the accuracy table's two-stage line is the same.
    let row = |s: &str| {
        s.lines()
            .find(|l| l.starts_with("two-stage  "))
            .map(str::to_string)
    };
    assert!(row(&kkt).is_some(), "{kkt}");
    assert_eq!(row(&kkt), row(&reduced));
    let o = Command::new(env!("CARGO_BIN_EXE_olivar"))
        .args(["map", "--rows", "4", "--trees", "6", "--no-files"])
        .args(["--method", "global", "--stage1-solver", "reduced"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("the global method has no stage 1"), "{err}");
}

#[test]
fn bad_realism_options_are_named() {
    for (args, needle) in [
        (&["--realism", "bogus"][..], "--realism `bogus`"),
        (&["--realism-off", "lean,bogus"][..], "bogus"),
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_olivar"))
            .args(["map", "--no-files", "--rows", "3", "--trees", "4"])
            .args(args)
            .output()
            .unwrap();
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(needle), "{err}");
    }
}
