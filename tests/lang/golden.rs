//! Golden tests of the model language: `tests/lang/ok/*.lsq` check and summarise as recorded
//! in their `.out` files; `tests/lang/err/*.lsq` render the recorded diagnostics (with a
//! sibling `.json`, the diagnostics of instantiating with that data file). Every file in
//! `models/` and `models/examples/` is checked. Set `UPDATE_GOLDEN=1` to rewrite the `.out` files.
#![allow(clippy::unwrap_used, missing_docs)]

use std::collections::HashMap;
use std::fmt::Write;
use std::path::{Path, PathBuf};

use olivar::lang::{self, Formulation, Source};
use olivar::model;

fn files(dir: &str, ext: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == ext))
        .collect();
    v.sort();
    assert!(!v.is_empty(), "no .{ext} files in {dir}");
    v
}

fn source(path: &Path) -> Source {
    let name = path.to_string_lossy().replace('\\', "/");
    Source::new(name, std::fs::read_to_string(path).unwrap())
}

fn compare(path: &Path, actual: &str) {
    let out = path.with_extension("out");
    if std::env::var_os("UPDATE_GOLDEN").is_some() {
        std::fs::write(&out, actual).unwrap();
        return;
    }
    let expected = std::fs::read_to_string(&out)
        .unwrap_or_else(|_| panic!("missing golden file {}", out.display()));
    assert_eq!(
        actual,
        expected,
        "output of {} differs from {}",
        path.display(),
        out.display()
    );
}

fn summary_text(checked: &lang::CheckedModel, params: &HashMap<String, i64>) -> String {
    let s = model::summary(checked, params).unwrap();
    let mut t = String::new();
    for (k, v) in &s.params {
        writeln!(t, "param {k} = {v}").unwrap();
    }
    for f in &s.families {
        writeln!(
            t,
            "{} {} {}: {} instances, {} scalars",
            f.what, f.name, f.kind, f.instances, f.scalars
        )
        .unwrap();
    }
    writeln!(
        t,
        "inline: {} unknowns, {} measured, {} rows",
        s.inline.0, s.inline.2, s.inline.1
    )
    .unwrap();
    writeln!(
        t,
        "lifted: {} unknowns, {} measured, {} rows",
        s.lifted.0, s.lifted.2, s.lifted.1
    )
    .unwrap();
    t
}

fn small_params(checked: &lang::CheckedModel) -> HashMap<String, i64> {
    checked
        .params
        .iter()
        .map(|p| (p.name.name.clone(), p.min.max(3)))
        .collect()
}

#[test]
fn ok_files_check_and_summarise_as_recorded() {
    for path in files("tests/lang/ok", "lsq") {
        let src = source(&path);
        let checked = match lang::load(&src, None) {
            Ok(c) => c,
            Err(lang::Error::Diagnostics { diagnostics, .. }) => {
                panic!("{}:\n{}", path.display(), lang::render_plain(&diagnostics))
            }
        };
        compare(&path, &summary_text(&checked, &small_params(&checked)));
    }
}

#[test]
fn err_files_render_the_recorded_diagnostics() {
    for path in files("tests/lang/err", "lsq") {
        let src = source(&path);
        let json = path.with_extension("json");
        let diags = if json.exists() {
            let data = std::fs::read_to_string(&json).unwrap();
            match model::instantiate_files(&src, &data, &HashMap::new(), Formulation::Lifted) {
                Err(model::Error::Lang(lang::Error::Diagnostics { diagnostics, .. })) => {
                    diagnostics
                }
                Err(e) => panic!("{}: expected diagnostics, got {e}", path.display()),
                Ok(_) => panic!("{}: expected diagnostics, got none", path.display()),
            }
        } else {
            match lang::load(&src, None) {
                Err(lang::Error::Diagnostics { diagnostics, .. }) => diagnostics,
                Ok(_) => panic!("{}: expected diagnostics, got none", path.display()),
            }
        };
        assert!(!diags.is_empty());
        for d in &diags {
            assert!(
                d.help_text().is_some_and(|h| !h.is_empty()),
                "{}: no help line for `{}`",
                path.display(),
                d.message()
            );
        }
        compare(&path, &lang::render_plain(&diags));
    }
}

#[test]
fn syntax_errors_are_all_reported_with_line_and_column() {
    let src = source(Path::new("tests/lang/err/syntax.lsq"));
    let Err(lang::Error::Diagnostics { diagnostics, .. }) = lang::load(&src, None) else {
        panic!("expected errors");
    };
    let where_: Vec<(usize, usize)> = diagnostics
        .iter()
        .map(|d| src.line_col(d.span().offset))
        .collect();
    assert_eq!(where_, vec![(3, 23), (6, 30), (7, 41), (9, 1)]);
}

#[test]
fn every_model_file_checks_and_expands() {
    let examples = files("models/examples", "lsq");
    for path in files("models", "lsq").into_iter().chain(examples) {
        let src = source(&path);
        let checked = match lang::load(&src, None) {
            Ok(c) => c,
            Err(lang::Error::Diagnostics { diagnostics, .. }) => {
                panic!("{}:\n{}", path.display(), lang::render_plain(&diagnostics))
            }
        };
        for n in [1, 2, 10] {
            let params: HashMap<String, i64> = checked
                .params
                .iter()
                .map(|p| (p.name.name.clone(), p.min.max(n)))
                .collect();
            let s = model::summary(&checked, &params).unwrap();
            assert!(
                s.inline.1 > 0 && s.lifted.1 >= s.inline.1,
                "{}",
                path.display()
            );
            // Lifting adds one variable per lifted scalar and one row per definition.
            assert_eq!(
                s.lifted.0 - s.inline.0,
                s.lifted.1 - s.inline.1,
                "{}",
                path.display()
            );
        }
    }
}

#[test]
fn every_error_class_is_reported_in_one_run() {
    let src = source(Path::new("tests/lang/err/every_class.lsq"));
    let Err(lang::Error::Diagnostics { diagnostics, .. }) = lang::load(&src, None) else {
        panic!("expected errors");
    };
    let found: Vec<(&str, usize)> = diagnostics
        .iter()
        .map(|d| (d.code_str(), src.line_col(d.span().offset).0))
        .collect();
    // Parse and check errors (lines 13-16) and expansion errors of the clean statements:
    // circular let (10), duplicate let case (12), index out of range (17), undefined let
    // index (19), duplicate constraint case (21).
    let expected = [
        ("olivar::lang::circular", 10),
        ("olivar::lang::duplicate", 12),
        ("olivar::lang::syntax", 13),
        ("olivar::lang::unknown-name", 14),
        ("olivar::lang::arity", 15),
        ("olivar::lang::kind", 16),
        ("olivar::lang::index", 17),
        ("olivar::lang::index", 19),
        ("olivar::lang::duplicate", 21),
    ];
    assert_eq!(found, expected, "{}", lang::render_plain(&diagnostics));
}
