#![allow(clippy::unwrap_used, missing_docs)]
//! Hostile command lines and files for `olivar map` / `olivar adjust`: refused up front with a
//! message naming the flag or the file's field, never started, never a panic.

use std::process::Command;

fn olivar(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_olivar"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn a_billion_runs_are_refused_before_starting() {
    let (ok, err) = olivar(&["map", "--runs", "1000000000", "--no-files"]);
    assert!(!ok);
    assert!(
        err.contains("--runs 1000000000") && err.contains("10000"),
        "{err}"
    );
}

#[test]
fn seeds_that_would_wrap_are_refused() {
    let max = u64::MAX.to_string();
    let (ok, err) = olivar(&["map", "--seed", &max, "--runs", "2", "--no-files"]);
    assert!(!ok);
    assert!(err.contains("--seed"), "{err}");
}

/// A 3 x 6 grove (rows 6 m apart, trees 4 m apart) simulated through the CLI: the directory
/// with its scan log `sim/scans.jsonl`, and its true corners file.
fn simulated_log(name: &str) -> (std::path::PathBuf, serde_json::Value) {
    let d = std::env::temp_dir().join(format!("olivar-map-hostile-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    let trees: Vec<serde_json::Value> = (0..3)
        .flat_map(|r| {
            (0..6).map(move |k| {
                serde_json::json!({"id": {"row": r, "pos": k}, "pos": [6.0 * r as f64, 4.0 * k as f64], "radius_m": 0.15})
            })
        })
        .collect();
    let grove = serde_json::json!({"rows": 3, "trees_per_row": 6, "trees": trees});
    std::fs::write(d.join("g.json"), grove.to_string()).unwrap();
    let g = d.join("g.json");
    let out = d.join("sim");
    let (ok, err) = olivar(&[
        "simulate",
        "--grove",
        g.to_str().unwrap(),
        "--out-dir",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let corners = serde_json::json!({"rows": 3, "trees_per_row": 6,
        "first_row_start": [0, 0], "first_row_end": [0, 20],
        "last_row_start": [12, 0], "last_row_end": [12, 20]});
    (d, corners)
}

/// `olivar map --log LOG --corners` with the corners given: (success, stderr).
fn map_with(d: &std::path::Path, log: &str, corners: &serde_json::Value) -> (bool, String) {
    std::fs::write(d.join("c.json"), corners.to_string()).unwrap();
    let (l, c) = (d.join(log), d.join("c.json"));
    olivar(&[
        "map",
        "--no-files",
        "--log",
        l.to_str().unwrap(),
        "--corners",
        c.to_str().unwrap(),
    ])
}

#[test]
fn a_wrong_corners_file_is_blamed_in_the_users_words() {
    let (d, good) = simulated_log("corners");
    let (ok, err) = map_with(&d, "sim/scans.jsonl", &good);
    assert!(ok, "{err}");
    // The last row's corners 40 m off, and 16 trees per row where there are 6: the corners
    // file is blamed, with the grove it describes (not only "`ell` was never observed").
    let mut far = good.clone();
    far["last_row_start"] = serde_json::json!([12, 40]);
    far["last_row_end"] = serde_json::json!([12, 60]);
    let mut trees = good.clone();
    trees["trees_per_row"] = 16.into();
    trees["first_row_end"] = serde_json::json!([0, 60]);
    trees["last_row_end"] = serde_json::json!([12, 60]);
    for (what, c) in [("40 m off", &far), ("16 trees", &trees)] {
        let (ok, err) = map_with(&d, "sim/scans.jsonl", c);
        assert!(!ok, "{what}");
        assert!(
            err.contains("the scans do not fit the grove the corners file describes")
                && err.contains("check its corner coordinates, `rows` and `trees_per_row`"),
            "{what}: {err}"
        );
    }
    assert!(
        map_with(&d, "sim/scans.jsonl", &trees)
            .1
            .contains("3 rows of 16 trees")
    );
    // 16 trees per row between the true corners: a map, but most sites empty is said.
    let mut dense = good.clone();
    dense["trees_per_row"] = 16.into();
    std::fs::write(d.join("c.json"), dense.to_string()).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_olivar"))
        .args(["map", "--no-files", "--log"])
        .arg(d.join("sim/scans.jsonl"))
        .arg("--corners")
        .arg(d.join("c.json"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("of the 48 grid sites have no tree") && text.contains("`trees_per_row`"),
        "{text}"
    );
    // Rows 0.25 m apart by the corners: the corners are blamed, not the --trunk-radius the
    // user never set.
    let mut near = good.clone();
    near["last_row_start"] = serde_json::json!([0.5, 0]);
    near["last_row_end"] = serde_json::json!([0.5, 20]);
    let (ok, err) = map_with(&d, "sim/scans.jsonl", &near);
    assert!(!ok);
    assert!(
        err.contains("puts neighbouring rows 0.25 m") && err.contains("the --trunk-radius default"),
        "{err}"
    );
    assert!(!err.contains("must be positive"), "{err}");
    // A radius the user did give is still named as theirs.
    std::fs::write(d.join("c.json"), good.to_string()).unwrap();
    let (l, c) = (d.join("sim/scans.jsonl"), d.join("c.json"));
    let (ok, err) = olivar(&[
        "map",
        "--no-files",
        "--log",
        l.to_str().unwrap(),
        "--corners",
        c.to_str().unwrap(),
        "--trunk-radius",
        "2",
    ]);
    assert!(!ok && err.contains("--trunk-radius 2 m"), "{err}");
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn a_complete_log_in_which_no_tree_was_detected_says_so() {
    let (d, good) = simulated_log("blind");
    // Every beam without an echo: the run is complete, no trunk is seen.
    let text = std::fs::read_to_string(d.join("sim/scans.jsonl")).unwrap();
    let mut out = String::new();
    for (i, line) in text.lines().enumerate() {
        if i == 0 {
            out.push_str(line);
        } else {
            let mut r: serde_json::Value = serde_json::from_str(line).unwrap();
            let max = r["range_max_m"].clone();
            let n = r["ranges_m"].as_array().unwrap().len();
            r["ranges_m"] = serde_json::Value::Array(vec![max; n]);
            out.push_str(&r.to_string());
        }
        out.push('\n');
    }
    std::fs::write(d.join("blind.jsonl"), out).unwrap();
    let (ok, err) = map_with(&d, "blind.jsonl", &good);
    assert!(!ok);
    assert!(
        err.contains("scans taken inside a corridor shows the rows of trees")
            && err.contains("no trunk detected"),
        "{err}"
    );
    assert!(!err.contains("truncated"), "{err}");
    std::fs::remove_dir_all(&d).ok();
}
