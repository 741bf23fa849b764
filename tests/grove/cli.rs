//! `olivar adjust` end to end: JSON in, map JSON + CSV + report out.
#![allow(clippy::unwrap_used, missing_docs)]

use std::process::Command;

use olivar::grove::synth::{NoiseModel, jittered_grove, noisy_measurements};
use olivar::grove::{
    AdjustSettings, CornerTrees, FLOORED_LISTED, MeasurementSet, Method, TreeId, TreeMap, adjust,
};

#[test]
fn adjust_writes_maps_and_report() {
    let g = jittered_grove(3, 6, 6.0, 4.0, 0.2, 4);
    let ms = noisy_measurements(&g, &NoiseModel::default(), 8).unwrap();
    let d = crate::inputs::input_dir("cli", &ms, &g.corners().unwrap());
    let out_dir = d.join("out");
    let out = Command::new(env!("CARGO_BIN_EXE_olivar"))
        .args(["adjust", "--method", "both", "--measurements"])
        .arg(d.join("m.json"))
        .arg("--corners")
        .arg(d.join("c.json"))
        .arg("--out-dir")
        .arg(&out_dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for stem in ["global", "two_stage"] {
        let csv = std::fs::read_to_string(out_dir.join(format!("map_{stem}.csv"))).unwrap();
        assert_eq!(csv.lines().count(), 1 + 18);
        assert!(csv.starts_with("row,pos,x_m,y_m,sigma_x_m"));
        let map: TreeMap = serde_json::from_str(
            &std::fs::read_to_string(out_dir.join(format!("map_{stem}.json"))).unwrap(),
        )
        .unwrap();
        assert_eq!(map.trees.len(), 18);
        for (m, t) in map.trees.iter().zip(&g.trees) {
            assert!((m.pos[0] - t.pos[0]).hypot(m.pos[1] - t.pos[1]) < 0.2);
        }
        // Sigmas and ellipses are filled for every adjusted (non-corner) tree.
        let filled = csv
            .lines()
            .skip(1)
            .filter(|l| l.split(',').nth(4).is_some_and(|v| !v.is_empty()))
            .count();
        assert!(filled >= 18 - 4, "{stem}: {filled} trees with sigmas");
        // One line per measurement with its correction, redundancy and w.
        let res = std::fs::read_to_string(out_dir.join(format!("residuals_{stem}.csv"))).unwrap();
        let mut lines = res.lines();
        assert_eq!(
            lines.next(),
            Some("measurement,correction,redundancy,w,flagged")
        );
        let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
        assert!(rows.len() > 5 * 9, "{stem}: {} residual rows", rows.len());
        for r in &rows {
            assert_eq!(r.len(), 5, "{r:?}");
            let red: f64 = r[2].parse().unwrap();
            assert!((0.0..=1.0 + 1e-9).contains(&red), "{r:?}");
            let w: f64 = r[3].parse().unwrap();
            assert_eq!(r[4] == "true", w.abs() > 3.29, "{r:?}");
        }
    }
    assert_eq!(
        std::fs::read_to_string(out_dir.join("residuals_global.csv"))
            .unwrap()
            .lines()
            .count(),
        1 + 2 * (1 + 9 * 5)
    );
    let report = std::fs::read_to_string(out_dir.join("report.txt")).unwrap();
    assert!(report.contains("[global]") && report.contains("[two_stage]"));
    assert!(report.contains("variance factor"));
    assert!(report.contains("variances floored to the sensor minimum: 0\n"));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("report.json")).unwrap())
            .unwrap();
    let methods: Vec<&str> = json["methods"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["method"].as_str().unwrap())
        .collect();
    assert_eq!(methods, ["two_stage", "global"]);
    assert_eq!(json["validation"]["floored"], 0);
}

/// Runs `olivar adjust` on a set and returns (report.txt, report.json).
fn adjust_cli(
    name: &str,
    ms: &MeasurementSet,
    corners: &CornerTrees,
) -> (String, serde_json::Value) {
    adjust_cli_with(name, ms, corners, &[])
}

/// [`adjust_cli`] with extra arguments.
fn adjust_cli_with(
    name: &str,
    ms: &MeasurementSet,
    corners: &CornerTrees,
    extra: &[&str],
) -> (String, serde_json::Value) {
    let d = crate::inputs::input_dir(&format!("cli-{name}"), ms, corners);
    let out = Command::new(env!("CARGO_BIN_EXE_olivar"))
        .args(["adjust", "--measurements"])
        .arg(d.join("m.json"))
        .arg("--corners")
        .arg(d.join("c.json"))
        .arg("--out-dir")
        .arg(d.join("out"))
        .args(extra)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let txt = std::fs::read_to_string(d.join("out/report.txt")).unwrap();
    assert_eq!(
        String::from_utf8_lossy(&out.stdout).lines().next(),
        txt.lines().next()
    );
    let json =
        serde_json::from_str(&std::fs::read_to_string(d.join("out/report.json")).unwrap()).unwrap();
    std::fs::remove_dir_all(&d).ok();
    (txt, json)
}

#[test]
fn floored_variances_are_listed_in_the_reports() {
    let g = jittered_grove(3, 6, 6.0, 4.0, 0.2, 4);
    let corners = g.corners().unwrap();
    let mut ms = noisy_measurements(&g, &NoiseModel::default(), 8).unwrap();
    ms.corridors[1].cells[2].gamma.var = 0.0;
    ms.corridors[0].ell0.var = -2.0;
    let (txt, json) = adjust_cli("floored", &ms, &corners);
    assert!(
        txt.contains("variances floored to the sensor minimum: 2 (report.json lists the first 2"),
        "{txt}"
    );
    assert!(
        txt.contains("  corridor 0, cell 0, ell: -2e0 -> 1e-6 m^2\n"),
        "{txt}"
    );
    assert!(
        txt.contains("  corridor 1, cell 3, gamma: 0e0 -> 1e-8 rad^2\n"),
        "{txt}"
    );
    let v = &json["validation"];
    assert_eq!(v["floored"], 2);
    assert_eq!(
        v["floored_variances"],
        serde_json::json!([
            {"corridor": 0, "cell": 0, "quantity": "ell", "given_var": -2.0, "floored_var": 1e-6},
            {"corridor": 1, "cell": 3, "quantity": "gamma", "given_var": 0.0, "floored_var": 1e-8},
        ])
    );
    // Every variance zero: the count is all of them, the lists are bounded.
    let g = jittered_grove(3, 13, 6.0, 4.0, 0.2, 4);
    let corners = g.corners().unwrap();
    let mut ms = noisy_measurements(&g, &NoiseModel::default(), 8).unwrap();
    for c in &mut ms.corridors {
        c.ell0.var = 0.0;
        for cell in &mut c.cells {
            for o in cell.quantities_mut() {
                o.var = 0.0;
            }
        }
    }
    let total = 2 * (1 + 9 * 12);
    assert!(total > FLOORED_LISTED);
    let (txt, json) = adjust_cli("floored-all", &ms, &corners);
    assert!(
        txt.contains(&format!(
            "variances floored to the sensor minimum: {total} (report.json lists the first {FLOORED_LISTED}"
        )),
        "{txt}"
    );
    assert!(
        txt.contains(&format!("  ... and {} more\n", total - 10)),
        "{txt}"
    );
    assert_eq!(json["validation"]["floored"], total);
    assert_eq!(
        json["validation"]["floored_variances"]
            .as_array()
            .unwrap()
            .len(),
        FLOORED_LISTED
    );
}

#[test]
fn corridor_command_compares_the_reduced_and_full_systems() {
    let out = Command::new(env!("CARGO_BIN_EXE_olivar"))
        .args(["corridor", "--cells", "12", "--seed", "3"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}");
    assert!(stdout.contains("4N+1 = 49 reduced unknowns"), "{stdout}");
    // One line per system, each converged; the full systems' corrections match the reduced
    // ones (the printed difference is parsed back).
    for name in ["reduced", "lifted", "inline"] {
        let line = stdout
            .lines()
            .find(|l| l.starts_with(name))
            .unwrap_or_else(|| panic!("no {name} line in {stdout}"));
        assert!(line.contains("Converged"), "{line}");
        if name != "reduced" {
            let diff: f64 = line.rsplit(' ').next().unwrap().parse().unwrap();
            assert!(diff < 1e-8, "{line}");
        }
    }
    let bad = Command::new(env!("CARGO_BIN_EXE_olivar"))
        .args(["corridor", "--cells", "0"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--cells must be between 1 and"));
    // Far too large: refused before anything is allocated (was a capacity-overflow panic).
    let huge = Command::new(env!("CARGO_BIN_EXE_olivar"))
        .args(["corridor", "--cells", "18446744073709551615"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&huge.stderr);
    assert_eq!(huge.status.code(), Some(1), "{err}");
    assert!(err.contains("--cells must be between 1 and"), "{err}");
}

#[test]
fn fictitious_sites_stay_in_the_map_flagged_and_only_exports_drop_them() {
    let mut g = jittered_grove(4, 7, 6.0, 4.0, 0.2, 5);
    let gone = [TreeId { row: 1, pos: 3 }, TreeId { row: 2, pos: 6 }];
    for id in gone {
        g.trees[id.row * 7 + id.pos].missing = true;
    }
    let ms = noisy_measurements(&g, &NoiseModel::default(), 2).unwrap();
    assert_eq!(ms.fictitious, gone);
    let settings = AdjustSettings {
        method: Method::Both,
        ..AdjustSettings::default()
    };
    let out = adjust(&ms, &g.corners().unwrap(), &settings).unwrap();
    for res in [out.global.unwrap(), out.two_stage.unwrap()] {
        // The library's map is the full row-major grid; the missing sites are in it, adjusted
        // and marked.
        let map = &res.map;
        assert_eq!(map.trees.len(), 4 * 7);
        for (i, t) in map.trees.iter().enumerate() {
            assert_eq!(
                t.id,
                TreeId {
                    row: i / 7,
                    pos: i % 7
                }
            );
            assert_eq!(t.fictitious, gone.contains(&t.id), "{:?}", t.id);
            assert!(t.pos.iter().all(|x| x.is_finite()) && t.estimates >= 1);
        }
        // GIS exports leave them out.
        let rows = olivar::io::csv_rows(map, None);
        assert_eq!(rows.len(), 4 * 7 - gone.len());
        assert!(
            !rows
                .iter()
                .any(|r| r.tree_id == "1-3" || r.tree_id == "2-6")
        );
    }
    // `olivar adjust` writes every site, with the flag.
    let d = crate::inputs::input_dir("cli-fict", &ms, &g.corners().unwrap());
    let o = Command::new(env!("CARGO_BIN_EXE_olivar"))
        .args(["adjust", "--measurements"])
        .arg(d.join("m.json"))
        .arg("--corners")
        .arg(d.join("c.json"))
        .arg("--out-dir")
        .arg(d.join("out"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(d.join("out/map_global.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 4 * 7);
    let fict: Vec<&str> = csv
        .lines()
        .skip(1)
        .filter(|l| l.split(',').nth(10) == Some("true"))
        .collect();
    assert_eq!(fict.len(), 2, "{csv}");
    assert!(
        fict[0].starts_with("1,3,") && fict[1].starts_with("2,6,"),
        "{fict:?}"
    );
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn adjust_with_the_reduced_stage1_solver_gives_the_kkt_map() {
    let g = jittered_grove(4, 7, 6.0, 4.0, 0.2, 11);
    let ms = noisy_measurements(&g, &NoiseModel::default(), 12).unwrap();
    let d = crate::inputs::input_dir("cli-s1", &ms, &g.corners().unwrap());
    let run = |extra: &[&str], out: &str| {
        Command::new(env!("CARGO_BIN_EXE_olivar"))
            .args(["adjust", "--measurements"])
            .arg(d.join("m.json"))
            .arg("--corners")
            .arg(d.join("c.json"))
            .arg("--out-dir")
            .arg(d.join(out))
            .args(extra)
            .output()
            .unwrap()
    };
    let kkt = run(&["--method", "two-stage"], "kkt");
    let red = run(
        &["--method", "two-stage", "--stage1-solver", "reduced"],
        "reduced",
    );
    for o in [&kkt, &red] {
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let map = |dir: &str| -> TreeMap {
        let p = d.join(dir).join("map_two_stage.json");
        serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
    };
    let (a, b) = (map("kkt"), map("reduced"));
    for (x, y) in a.trees.iter().zip(&b.trees) {
        let dist = (x.pos[0] - y.pos[0]).hypot(x.pos[1] - y.pos[1]);
        assert!(dist < 1e-8, "tree {:?}: {dist:e} m", x.id);
    }
    // The report says how stage 1 was solved; the default path has no note.
    let report = String::from_utf8_lossy(&red.stdout);
    for side in ["bottom", "top"] {
        assert!(
            report.contains(&format!(
                "note: stage-1 {side}: solved by the reduced 4N+1 system"
            )),
            "{report}"
        );
    }
    assert!(!String::from_utf8_lossy(&kkt.stdout).contains("note:"));
    let file = std::fs::read_to_string(d.join("reduced").join("report.txt")).unwrap();
    assert!(file.contains("no covariances for its trees"), "{file}");
    // Stage-1 rows: corrections, no redundancy or w (not computed, left empty).
    let res = std::fs::read_to_string(d.join("reduced").join("residuals_two_stage.csv")).unwrap();
    let stage1: Vec<&str> = res.lines().filter(|l| l.starts_with("stage-1")).collect();
    assert_eq!(stage1.len(), 2 * (1 + 9 * 3));
    for l in &stage1 {
        let f: Vec<&str> = l.split(',').collect();
        assert!(f[1].parse::<f64>().unwrap().is_finite(), "{l}");
        assert_eq!((f[2], f[3], f[4]), ("", "", "false"), "{l}");
    }
    // Map CSV: no sigmas on the stage-1 lines (first and last tree of each row), sigmas on
    // the stage-2 trees.
    let csv = std::fs::read_to_string(d.join("reduced").join("map_two_stage.csv")).unwrap();
    for l in csv.lines().skip(1) {
        let f: Vec<&str> = l.split(',').collect();
        let pos: usize = f[1].parse().unwrap();
        assert_eq!(f[4].is_empty(), pos == 0 || pos == 6, "{l}");
    }
    // A method without stage 1 refuses the flag; an unknown solver is a usage error.
    let bad = run(&["--method", "global", "--stage1-solver", "reduced"], "bad");
    assert_eq!(bad.status.code(), Some(1));
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        err.contains("--stage1-solver applies to the two-stage method"),
        "{err}"
    );
    let unknown = run(&["--method", "both", "--stage1-solver", "dense"], "bad");
    assert!(!unknown.status.success());
    assert!(String::from_utf8_lossy(&unknown.stderr).contains("invalid value 'dense'"));
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn reports_carry_the_fit_and_what_snooping_down_weighted() {
    let g = jittered_grove(5, 10, 6.0, 4.0, 0.25, 9);
    let noise = NoiseModel::default();
    let bad = TreeId { row: 2, pos: 4 };
    let mut moved = g.clone();
    moved.trees[bad.row * g.trees_per_row + bad.pos].pos[0] += 0.5;
    let mut ms = noisy_measurements(&g, &noise, 3).unwrap();
    ms.corridors[2] = noisy_measurements(&moved, &noise, 3).unwrap().corridors[2].clone();
    let corners = g.corners().unwrap();
    let (txt, json) = adjust_cli("snoop", &ms, &corners);
    let m = &json["methods"][0];
    assert_eq!(m["method"], "global");
    let (pvv, dof) = (m["pvv"].as_f64().unwrap(), m["dof"].as_u64().unwrap());
    assert!((pvv / dof as f64 - m["variance_factor"].as_f64().unwrap()).abs() < 1e-9);
    let lo = m["chi2_interval"][0].as_f64().unwrap();
    let hi = m["chi2_interval"][1].as_f64().unwrap();
    assert!(lo < 1.0 && 1.0 < hi, "{lo} {hi}");
    assert_eq!(json["variance_floor"]["length_var"], 1e-6);
    assert_eq!(json["variance_floor"]["angle_var"], 1e-8);
    assert_eq!(m["flagged_trees"][0]["row"], 2);
    let down = m["downweighted"].as_array().unwrap();
    assert!(!down.is_empty());
    assert!(down.iter().all(|d| d["tree"]["pos"] == 4));
    let fin = &m["final_fit"];
    assert!(fin["pvv"].as_f64().unwrap() < pvv);
    assert_eq!(m["residuals_of"], "data as given");
    assert!(txt.contains("variance floors: angles 1e-8 rad^2"), "{txt}");
    assert!(
        txt.contains("adjustment of the data as given: [pvv]"),
        "{txt}"
    );
    assert!(txt.contains("final adjustment (the map's): [pvv]"), "{txt}");
    let label = down[0]["label"].as_str().unwrap();
    assert!(txt.contains(&format!("round 1: {label}")), "{txt}");
    // --no-snooping: the map is the first adjustment's, the tree is still flagged.
    let (txt, json) = adjust_cli_with("nosnoop", &ms, &corners, &["--no-snooping"]);
    let m = &json["methods"][0];
    assert_eq!(m["pvv"].as_f64().unwrap(), pvv);
    assert!(m["downweighted"].as_array().unwrap().is_empty());
    assert!(m["final_fit"].is_null());
    assert_eq!(m["flagged_trees"][0]["row"], 2);
    assert!(!txt.contains("final adjustment"), "{txt}");
}

#[test]
fn adjust_runs_the_two_stage_method_on_given_corridor_models() {
    let g = jittered_grove(3, 5, 6.0, 4.0, 0.2, 21);
    let ms = noisy_measurements(&g, &NoiseModel::default(), 21).unwrap();
    let d = crate::inputs::input_dir("cli-cm", &ms, &g.corners().unwrap());
    // Stage 2 without its ell_N rows: framing[N] is left out.
    let v = std::fs::read_to_string("models/stage2_corridor.lsq").unwrap();
    let edited = v.replace(
        "constraint framing[n in 1..=N]:",
        "constraint framing[n in 1..N]:",
    );
    assert_ne!(edited, v);
    std::fs::write(d.join("v.lsq"), edited).unwrap();
    std::fs::write(d.join("bad.lsq"), v.replace("data ell0 : length", "")).unwrap();
    let run = |extra: &[&str], out: &str| {
        Command::new(env!("CARGO_BIN_EXE_olivar"))
            .args(["adjust", "--method", "two-stage", "--measurements"])
            .arg(d.join("m.json"))
            .arg("--corners")
            .arg(d.join("c.json"))
            .arg("--out-dir")
            .arg(d.join(out))
            .args(extra)
            .output()
            .unwrap()
    };
    let shipped = "models/stage1_corridor.lsq,models/stage2_corridor.lsq";
    let edited = format!("models/stage1_corridor.lsq,{}", d.join("v.lsq").display());
    let default = run(&[], "default");
    let same = run(&["--corridor-models", shipped], "same");
    let other = run(&["--corridor-models", &edited], "edited");
    for o in [&default, &same, &other] {
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let read = |dir: &str, file: &str| std::fs::read_to_string(d.join(dir).join(file)).unwrap();
    assert_eq!(
        read("default", "map_two_stage.json"),
        read("same", "map_two_stage.json")
    );
    let dof = |dir: &str| -> u64 {
        let j: serde_json::Value = serde_json::from_str(&read(dir, "report.json")).unwrap();
        j["methods"][0]["dof"].as_u64().unwrap()
    };
    // Each of the two stage-2 corridors loses framing[N]'s two rows.
    assert_eq!(dof("default") - dof("edited"), 2 * 2);
    // Bad input: a model that lacks a family, one file, the global method.
    let bad = run(
        &[
            "--corridor-models",
            &format!("models/stage1_corridor.lsq,{}", d.join("bad.lsq").display()),
        ],
        "bad",
    );
    let err = String::from_utf8_lossy(&bad.stderr);
    assert_eq!(bad.status.code(), Some(1), "{err}");
    assert!(err.contains("bad.lsq") && err.contains("ell0"), "{err}");
    let one = run(&["--corridor-models", "models/stage1_corridor.lsq"], "bad");
    let err = String::from_utf8_lossy(&one.stderr);
    assert!(err.contains("takes two files"), "{err}");
    let global = Command::new(env!("CARGO_BIN_EXE_olivar"))
        .args(["adjust", "--measurements"])
        .arg(d.join("m.json"))
        .arg("--corners")
        .arg(d.join("c.json"))
        .args(["--corridor-models", shipped])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&global.stderr);
    assert!(
        err.contains("--corridor-models applies to the two-stage method"),
        "{err}"
    );
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn statistics_memory_bounds_the_covariances_and_the_report_says_why() {
    let g = jittered_grove(4, 8, 6.0, 4.0, 0.2, 5);
    let ms = noisy_measurements(&g, &NoiseModel::default(), 6).unwrap();
    let corners = g.corners().unwrap();
    let (_, full) = adjust_cli_with("mem-full", &ms, &corners, &[]);
    // 1e-5 GB (625 entries): the factor does not fit. The few measurements still get their w-tests, one solve each;
    // the trees get no covariances, and both reports say why.
    let (txt, small) =
        adjust_cli_with("mem-small", &ms, &corners, &["--statistics-memory", "1e-5"]);
    let (f, s) = (&full["methods"][0], &small["methods"][0]);
    assert_eq!(s["method"], "global");
    assert!(f["trees_with_covariance"].as_u64().unwrap() > 0);
    assert_eq!(f["not_computed"].as_array().unwrap().len(), 0);
    assert_eq!(s["trees_with_covariance"], 0);
    assert_eq!(s["w_tested"], f["w_tested"]);
    let why = s["not_computed"][0].as_str().unwrap();
    assert!(
        why.starts_with("tree covariances not computed: a factor of")
            && why.contains("selected_inverse_max_entries = 625"),
        "{why}"
    );
    assert!(
        txt.contains("tree covariances not computed")
            && txt.contains("(raise --statistics-memory to compute them)"),
        "{txt}"
    );
    assert_eq!(f["variance_factor"], s["variance_factor"]);
    // A size that is none is refused by name.
    let d = crate::inputs::input_dir("cli-mem-bad", &ms, &corners);
    let out = Command::new(env!("CARGO_BIN_EXE_olivar"))
        .args(["adjust", "--measurements"])
        .arg(d.join("m.json"))
        .arg("--corners")
        .arg(d.join("c.json"))
        .args(["--statistics-memory", "0"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("--statistics-memory") && err.contains("not a memory size in GB above 0"),
        "{err}"
    );
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn no_statistics_gives_the_bare_solve_and_the_report_says_so() {
    let g = jittered_grove(4, 8, 6.0, 4.0, 0.2, 5);
    let ms = noisy_measurements(&g, &NoiseModel::default(), 6).unwrap();
    let corners = g.corners().unwrap();
    let (full_txt, full) = adjust_cli_with("stats", &ms, &corners, &["--method", "both"]);
    let (txt, bare) = adjust_cli_with(
        "nostats",
        &ms,
        &corners,
        &["--method", "both", "--no-statistics"],
    );
    for (k, method) in ["two_stage", "global"].into_iter().enumerate() {
        let (f, b) = (&full["methods"][k], &bare["methods"][k]);
        assert_eq!(b["method"], method);
        // The default run computes every figure; the bare one none of them.
        assert_eq!(f["computed"]["fit"], true, "{method}");
        assert!(f["w_tested"].as_u64().unwrap() > 100, "{method}");
        assert!(f["trees_with_covariance"].as_u64().unwrap() > 0, "{method}");
        assert_eq!(b["computed"]["fit"], false, "{method}");
        assert_eq!(b["computed"]["snooping"], false, "{method}");
        assert_eq!(b["w_tested"], 0, "{method}");
        assert_eq!(b["trees_with_covariance"], 0, "{method}");
        assert!(b["variance_factor"].is_null(), "{method}");
    }
    assert_eq!(full["methods"][1]["computed"]["snooping"], true);
    assert!(
        full_txt.contains("computed: positions and corrections, fit"),
        "{full_txt}"
    );
    assert!(full_txt.contains("data snooping"), "{full_txt}");
    assert_eq!(
        txt.matches("computed: positions and corrections only (statistics off)")
            .count(),
        2,
        "{txt}"
    );
    assert!(!txt.contains("[pvv]"), "{txt}");
    assert!(
        txt.contains("w-tests not computed (statistics off)"),
        "{txt}"
    );
    // The same maps either way (the statistics do not move a tree; nothing was blamed).
    assert_eq!(
        full["methods"][1]["flagged_trees"]
            .as_array()
            .unwrap()
            .len(),
        0
    );
    assert_eq!(
        full["two_stage_vs_global"]["max_m"],
        bare["two_stage_vs_global"]["max_m"]
    );
}
