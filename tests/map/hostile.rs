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
