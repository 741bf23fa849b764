//! Bad grove models and extra data through `olivar adjust --model M.lsq --extra E.json`: each
//! is refused with a message naming the file and the line and column (models) or the JSON
//! path (extra data), never a panic.
#![allow(clippy::unwrap_used, missing_docs)]

use std::path::{Path, PathBuf};
use std::process::Command;

use olivar::grove::model_path::GROVE_MODEL;
use olivar::grove::synth::{NoiseModel, jittered_grove, noisy_measurements};

/// A directory with a 3 x 4 grove's measurement set and corners.
fn grove_dir(name: &str) -> PathBuf {
    let g = jittered_grove(3, 4, 6.0, 4.0, 0.2, 3);
    let ms = noisy_measurements(&g, &NoiseModel::default(), 3).unwrap();
    crate::inputs::input_dir(&format!("model-bad-{name}"), &ms, &g.corners().unwrap())
}

/// `olivar adjust` on the grove of `d` with the model `model` (and extra data): it fails,
/// without a panic; its stderr.
fn refused(d: &Path, model: &Path, extra: Option<&Path>) -> String {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_olivar"));
    cmd.args(["adjust", "--method", "global", "--measurements"])
        .arg(d.join("m.json"))
        .arg("--corners")
        .arg(d.join("c.json"))
        .arg("--model")
        .arg(model)
        .arg("--out-dir")
        .arg(d.join("out"));
    if let Some(e) = extra {
        cmd.arg("--extra").arg(e);
    }
    let o = cmd.output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    err
}

/// `file:line:column` of the first occurrence of `needle` in `text`.
fn at(file: &Path, text: &str, needle: &str) -> String {
    let off = text.find(needle).unwrap();
    let line = text[..off].matches('\n').count() + 1;
    let col = off - text[..off].rfind('\n').map_or(0, |i| i + 1) + 1;
    format!("{}:{line}:{col}", file.display())
}

/// Line and column of `needle`, as the grove's shape checks write them.
fn line_col(text: &str, needle: &str) -> String {
    let off = text.find(needle).unwrap();
    let line = text[..off].matches('\n').count() + 1;
    let col = off - text[..off].rfind('\n').map_or(0, |i| i + 1) + 1;
    format!("line {line}, column {col}")
}

/// The shipped model with `from` replaced by `to` (which must occur), written to `d/name`.
fn edited(d: &Path, name: &str, from: &str, to: &str) -> (PathBuf, String) {
    assert!(GROVE_MODEL.contains(from), "{from}");
    let text = GROVE_MODEL.replacen(from, to, 1);
    let p = d.join(name);
    std::fs::write(&p, &text).unwrap();
    (p, text)
}

#[test]
fn bad_grove_models_are_refused_at_their_line_and_column() {
    let d = grove_dir("models");
    // A constraint reading a family the model does not declare.
    let (p, text) = edited(
        &d,
        "unknown.lsq",
        "d1[j, n] = norm(x[j, n] - x[j, n-1])",
        "d1[j, n] = norm(y[j, n] - x[j, n-1])",
    );
    let e = refused(&d, &p, None);
    assert!(e.contains("unknown") && e.contains("`y`"), "{e}");
    assert!(e.contains(&at(&p, &text, "y[j, n]")), "{e}");

    // A grid family over the wrong range (three corridors for a three-row grove).
    let (p, text) = edited(
        &d,
        "range.lsq",
        "measured d2[j in 0..R-1, n in 1..T]",
        "measured d2[j in 0..R, n in 1..T]",
    );
    let e = refused(&d, &p, None);
    assert!(
        e.contains(&p.display().to_string())
            && e.contains(&line_col(&text, "d2[j in 0..R,"))
            && e.contains("`d2` has indices [0..=2, 1..=3]")
            && e.contains("the grove gives it [0..=1, 1..=3]"),
        "{e}"
    );

    // A function called with the wrong number of arguments.
    let (p, text) = edited(
        &d,
        "arity.lsq",
        "at(x[j, n], x[j, n-1], x[j+1, n])",
        "at(x[j, n], x[j, n-1])",
    );
    let e = refused(&d, &p, None);
    assert!(
        e.contains("`at` takes 3 arguments, but 2 were given"),
        "{e}"
    );
    assert!(e.contains(&at(&p, &text, "at(x[j, n], x[j, n-1])")), "{e}");

    // A function calling itself.
    let (p, text) = edited(
        &d,
        "recursion.lsq",
        "fn at(c, a, b) = angle(a - c, b - c)",
        "fn at(c, a, b) = angle(a - c, b - c) + at(c, b, a)",
    );
    let e = refused(&d, &p, None);
    assert!(e.contains("recursive function: `at` calls `at`"), "{e}");
    assert!(e.contains(&at(&p, &text, "at(c, b, a)")), "{e}");

    // A held member past the grid's edge.
    let (p, text) = edited(&d, "hold.lsq", "x[R-1, T-1]", "x[R, T-1]");
    let e = refused(&d, &p, None);
    assert!(
        e.contains("`fixed` names `x[2, 1]`, which does not exist"),
        "{e}"
    );
    assert!(e.contains(&at(&p, &text, "x[R, T-1]")), "{e}");

    // A measured family the measurement set does not provide.
    let (p, text) = edited(
        &d,
        "extra_family.lsq",
        "free x[r in 0..R, k in 0..T] : point",
        "free x[r in 0..R, k in 0..T] : point\nmeasured azimuth[r in 0..R] : angle",
    );
    let e = refused(&d, &p, None);
    assert!(
        e.contains(&p.display().to_string())
            && e.contains(&line_col(&text, "azimuth[r in"))
            && e.contains("`azimuth`")
            && e.contains("no extra data"),
        "{e}"
    );

    // The tree positions declared with the wrong kind: the kind errors of the constraints
    // that read them, each at its line and column.
    let (p, text) = edited(
        &d,
        "x_kind.lsq",
        "free x[r in 0..R, k in 0..T] : point",
        "free x[r in 0..R, k in 0..T] : length",
    );
    let e = refused(&d, &p, None);
    assert!(
        e.contains("`cross` needs a point, but this is a length")
            && e.contains(&at(&p, &text, "u, v), dot")),
        "{e}"
    );
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn bad_extra_data_is_refused_naming_its_json_path() {
    let d = grove_dir("extra");
    let write = |name: &str, json: serde_json::Value| {
        let p = d.join(name);
        std::fs::write(&p, serde_json::to_string_pretty(&json).unwrap()).unwrap();
        p
    };
    let cov = [[1e-4, 0.0], [0.0, 1e-4]];
    let survey = |row: usize, pos: usize, cov: [[f64; 2]; 2]| serde_json::json!({"row": row, "pos": pos, "position": [0.0, 0.0], "covariance": cov});
    let gnss = Path::new("models/grove_gnss.lsq");

    // A surveyed tree that is not in the 3 x 4 grove.
    let p = write(
        "unknown_tree.json",
        serde_json::json!({"gnss": [survey(0, 0, cov), survey(2, 4, cov)]}),
    );
    let e = refused(&d, gnss, Some(&p));
    assert!(
        e.contains(&p.display().to_string())
            && e.contains("gnss[1].pos")
            && e.contains("tree (row 2, pos 4) is not in the grove"),
        "{e}"
    );

    // Covariances that are not positive: zero, negative, and correlated beyond the variances.
    for (k, bad) in [
        [[0.0, 0.0], [0.0, 1e-4]],
        [[-1e-4, 0.0], [0.0, 1e-4]],
        [[1e-4, 2e-4], [2e-4, 1e-4]],
    ]
    .into_iter()
    .enumerate()
    {
        let p = write(
            &format!("cov{k}.json"),
            serde_json::json!({"gnss": [survey(0, 0, cov), survey(2, 3, bad)]}),
        );
        let e = refused(&d, gnss, Some(&p));
        assert!(
            e.contains("gnss[1].covariance") && e.contains("not positive definite"),
            "{bad:?}: {e}"
        );
    }

    // An extra measured family with both "values" and "value", then a zero variance.
    let p = write(
        "variance.json",
        serde_json::json!({"measured": {"azimuth": {"value": 1.6, "values": [1.6, 1.6, 1.6], "variance": 1e-6}}}),
    );
    let e = refused(&d, Path::new("models/grove_row_azimuth.lsq"), Some(&p));
    assert!(e.contains("exactly one of \"values\""), "{e}");
    let p = write(
        "variance.json",
        serde_json::json!({"measured": {"azimuth": {"values": [1.6, 1.6, 1.6], "variances": [1e-6, 0.0, 1e-6]}}}),
    );
    let e = refused(&d, Path::new("models/grove_row_azimuth.lsq"), Some(&p));
    assert!(
        e.contains("measured.azimuth") && e.contains("`azimuth[1]` has variance 0"),
        "{e}"
    );

    // A family the model does not declare, and a misspelt key.
    let p = write(
        "undeclared.json",
        serde_json::json!({"measured": {"azimuth": {"value": 1.6, "variance": 1e-6}}}),
    );
    let e = refused(&d, Path::new("models/grove.lsq"), Some(&p));
    assert!(
        e.contains("measured.azimuth") && e.contains("is not declared by the grove model"),
        "{e}"
    );
    let p = write(
        "typo.json",
        serde_json::json!({"gnss": [{"row": 0, "pos": 0, "positon": [0.0, 0.0], "covariance": cov}]}),
    );
    let e = refused(&d, gnss, Some(&p));
    assert!(e.contains("gnss[0]") && e.contains("positon"), "{e}");
    std::fs::remove_dir_all(&d).ok();
}
