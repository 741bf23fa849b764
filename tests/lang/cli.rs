//! The `olivar check` and `olivar solve` commands.
#![allow(clippy::unwrap_used, missing_docs)]

use std::process::Command;

fn olivar(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_olivar"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn check_summarises_a_good_model() {
    let out = olivar(&[
        "check",
        "models/stage1_corridor_inline.lsq",
        "--param",
        "N=30",
    ]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("ok") && text.contains("N = 30"), "{text}");
    // 14N + 3 = 423 equations in the paper: 9N + 1 = 271 measured, 5N + 2 = 152 constraints
    // (plus the gauge unknown theta).
    assert!(
        text.contains("inline: 272 unknowns (271 measured), 152 constraint rows"),
        "{text}"
    );
}

#[test]
fn check_reports_all_errors_and_fails() {
    let out = olivar(&["check", "tests/lang/err/unknown_name.lsq"]);
    assert_eq!(out.status.code(), Some(1));
    let text = String::from_utf8(out.stderr).unwrap();
    for needle in [
        "unknown name `alpah`",
        "unknown name `gama`",
        "unknown function `sinn`",
        "3 errors",
    ] {
        assert!(text.contains(needle), "missing {needle}: {text}");
    }
    assert!(text.contains("unknown_name.lsq:4:30"), "{text}");
}

#[test]
fn solve_writes_a_solution_file() {
    let dir = std::env::temp_dir().join(format!("olivar-lang-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out_path = dir.join("trellis.sol.json");
    for form in ["lifted", "inline"] {
        let out = olivar(&[
            "solve",
            "--model",
            "models/vineyard_trellis.lsq",
            "--data",
            "models/examples/vineyard_trellis.json",
            "--formulation",
            form,
            "--out",
            out_path.to_str().unwrap(),
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let sol: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&out_path).unwrap()).unwrap();
        assert_eq!(sol["status"], "converged");
        assert_eq!(sol["formulation"], form);
        assert_eq!(sol["families"]["P"]["values"].as_array().unwrap().len(), 9);
        assert_eq!(
            sol["multipliers"]["on_wire"]["instances"]
                .as_array()
                .unwrap()
                .len(),
            9
        );
        let phi = sol["families"]["phi"]["values"][0].as_f64().unwrap();
        assert!((phi - 0.35).abs() < 0.01, "{phi}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn solve_reports_bad_data_by_family_and_index() {
    let dir = std::env::temp_dir().join(format!("olivar-lang-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let data = dir.join("bad.json");
    std::fs::write(
        &data,
        r#"{"params": {"M": 2}, "measured": {"P": {"values": [[0,0],[1,1],[2,2]], "variance": 1e-4},
            "s": {"values": [1, 1], "variances": [1e-4, -1]}}}"#,
    )
    .unwrap();
    let out = olivar(&[
        "solve",
        "--model",
        "models/vineyard_trellis.lsq",
        "--data",
        data.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    let text = String::from_utf8(out.stderr).unwrap();
    assert!(
        text.contains("s[2]") && text.contains("variance -1"),
        "{text}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn check_defaults_each_missing_param() {
    let out = olivar(&["check", "tests/lang/ok/two_params.lsq", "--param", "R=4"]);
    let (stdout, stderr) = (
        String::from_utf8(out.stdout).unwrap(),
        String::from_utf8(out.stderr).unwrap(),
    );
    assert!(out.status.success(), "{stderr}");
    // T was not given: max(10, its minimum 2).
    assert!(stdout.contains("for R = 4, T = 10:"), "{stdout}");
    assert!(
        stdout.contains("inline: 14 unknowns (14 measured), 1 constraint rows"),
        "{stdout}"
    );
    // A given value below its minimum is still an error.
    let out = olivar(&["check", "tests/lang/ok/two_params.lsq", "--param", "T=1"]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert!(
        stderr.contains("parameter `T` = 1 is below its minimum 2"),
        "{stderr}"
    );
}

#[test]
fn unknown_params_are_errors_in_check_and_solve() {
    let out = olivar(&["check", "tests/lang/ok/two_params.lsq", "--param", "X=3"]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert!(
        stderr.contains("tests/lang/ok/two_params.lsq has no parameter `X`"),
        "{stderr}"
    );
    assert!(!stderr.contains("did you mean"), "{stderr}");
    let out = olivar(&["check", "tests/lang/ok/two_params.lsq", "--param", "r=3"]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert!(
        stderr.contains("no parameter `r`; did you mean `R`?"),
        "{stderr}"
    );
    for bad in ["X=3", "m=3"] {
        let out = olivar(&[
            "solve",
            "--model",
            "models/vineyard_trellis.lsq",
            "--data",
            "models/examples/vineyard_trellis.json",
            "--param",
            bad,
        ]);
        assert_eq!(out.status.code(), Some(1));
        let stderr = String::from_utf8(out.stderr).unwrap();
        let name = &bad[..1];
        assert!(
            stderr.contains(&format!(
                "models/vineyard_trellis.lsq has no parameter `{name}`"
            )),
            "{stderr}"
        );
        assert_eq!(
            stderr.contains("did you mean `M`?"),
            name == "m",
            "{stderr}"
        );
    }
}

#[cfg(unix)]
#[test]
fn a_closed_pipe_ends_the_output_quietly() {
    use std::os::unix::process::ExitStatusExt;
    use std::process::Stdio;
    let mut child = Command::new(env!("CARGO_BIN_EXE_olivar"))
        .args([
            "solve",
            "--model",
            "models/vineyard_trellis.lsq",
            "--data",
            "models/examples/vineyard_trellis.json",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Close the reading end before the solution is printed, as `| head -0` would.
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    // Killed by SIGPIPE, or done writing before the pipe closed: never a panic's code 101.
    assert!(
        out.status.signal() == Some(libc::SIGPIPE) || out.status.success(),
        "{:?}: {stderr}",
        out.status
    );
}

#[test]
fn solve_controls_are_honoured_logged_and_recorded() {
    let dir = std::env::temp_dir().join(format!("olivar-lang-ctl-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out_path = dir.join("ctl.sol.json");
    let out = olivar(&[
        "solve",
        "--model",
        "models/vineyard_trellis.lsq",
        "--data",
        "models/examples/vineyard_trellis.json",
        "--max-iterations",
        "7",
        "--tolerance",
        "1e-7",
        "--feasibility-tolerance",
        "1e-9",
        "--hessian",
        "exact",
        "--log",
        "--no-statistics",
        "--statistics-memory",
        "2",
        "--out",
        out_path.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert!(out.status.success(), "{stderr}");
    let sol: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out_path).unwrap()).unwrap();
    assert_eq!(sol["status"], "converged");
    let s = &sol["settings"];
    assert_eq!(s["selected_inverse_max_entries"], 125_000_000);
    assert_eq!(s["max_iterations"], 7);
    assert_eq!(s["stationarity_tol"], 1e-7);
    assert_eq!(s["feasibility_tol"], 1e-9);
    assert_eq!(s["hessian"], "exact");
    assert_eq!(s["statistics"], false);
    assert!(sol.get("statistics").is_none(), "{sol}");
    // The log: a header and one line per iteration (0 ..= iterations).
    let iterations = sol["iterations"].as_u64().unwrap() as usize;
    assert!(
        stderr.contains("objective") && stderr.contains("facts"),
        "{stderr}"
    );
    let lines = stderr
        .lines()
        .filter(|l| {
            l.split_whitespace()
                .next()
                .is_some_and(|w| w.parse::<usize>().is_ok())
        })
        .count();
    assert_eq!(lines, iterations + 1, "{stderr}");
    // Out-of-range controls are refused by name.
    let out = olivar(&[
        "solve",
        "--model",
        "models/vineyard_trellis.lsq",
        "--data",
        "models/examples/vineyard_trellis.json",
        "--max-iterations",
        "0",
    ]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert!(stderr.contains("max_iterations"), "{stderr}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `olivar solve` on a one-line model: (exit code, stderr).
fn solve_text(name: &str, model: &str, data: &str) -> (Option<i32>, String) {
    let dir = std::env::temp_dir().join(format!("olivar-lang-cli-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("m.lsq"), model).unwrap();
    std::fs::write(dir.join("d.json"), data).unwrap();
    let out = olivar(&[
        "solve",
        "--model",
        dir.join("m.lsq").to_str().unwrap(),
        "--data",
        dir.join("d.json").to_str().unwrap(),
        "--out",
        dir.join("s.json").to_str().unwrap(),
    ]);
    std::fs::remove_dir_all(&dir).ok();
    (out.status.code(), String::from_utf8(out.stderr).unwrap())
}

#[test]
fn solve_names_contradictory_and_dependent_constraints() {
    let data = r#"{"measured": {"a": {"values": 1.0, "variance": 1e-2}, "b": {"values": 2.1, "variance": 1e-2}}}"#;
    // The same sum required twice with different values: contradictory.
    let (_, err) = solve_text(
        "contradictory",
        "measured a, b : length\nconstraint s1: a + b = 3 m\nconstraint s2: a + b = 3.5 m\n",
        data,
    );
    assert!(
        err.contains("inconsistent") && err.contains("contradictory constraints"),
        "{err}"
    );
    assert!(err.contains("s1") || err.contains("s2"), "{err}");
    // Twice the same requirement: dependent, consistent, the optimum.
    let (_, err) = solve_text(
        "dependent",
        "measured a, b : length\nconstraint s1: a + b = 3 m\nconstraint s2: 2 * a + 2 * b = 6 m\n",
        data,
    );
    assert!(
        err.contains("rank_deficient") && err.contains("consistent"),
        "{err}"
    );
    assert!(
        err.contains("s1 row 0") || err.contains("s2 row 0"),
        "{err}"
    );
    assert!(!err.contains("contradictory"), "{err}");
}

#[test]
fn check_refuses_a_model_too_large_in_all() {
    let dir = std::env::temp_dir().join(format!("olivar-lang-cli-{}-big", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut text = String::from("param N >= 1\n");
    for k in 0..20 {
        text.push_str(&format!("measured a{k}[1..=N] : length\n"));
    }
    text.push_str("constraint c[n in 1..=N]: a0[n] = a1[n]\n");
    std::fs::write(dir.join("big.lsq"), text).unwrap();
    let path = dir.join("big.lsq");
    let out = olivar(&["check", path.to_str().unwrap(), "--param", "N=9999999"]);
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("209999979 instances in all") && err.contains("50000000"),
        "{err}"
    );
}
