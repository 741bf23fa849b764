//! Bad measurement sets and corners give clear errors (never a panic), through the library
//! and through `olivar adjust`.
#![allow(clippy::unwrap_used, missing_docs)]

use std::path::PathBuf;
use std::process::Command;

use olivar::grove::global::Quantity;
use olivar::grove::synth::{exact_measurements, regular_grove};
use olivar::grove::{AdjustSettings, CornerTrees, Error, MeasurementSet, adjust};

fn set() -> (MeasurementSet, CornerTrees) {
    let g = regular_grove(4, 6, 6.0, 4.0);
    (
        exact_measurements(&g, 1e-6, 1e-4, 20).unwrap(),
        g.corners().unwrap(),
    )
}

#[test]
fn missing_cell_is_named() {
    let (mut ms, c) = set();
    ms.corridors[2].cells.remove(3);
    let e = adjust(&ms, &c, &AdjustSettings::default()).unwrap_err();
    assert_eq!(
        e,
        Error::CellCount {
            corridor: 2,
            expected: 5,
            found: 4
        }
    );
    assert!(e.to_string().contains("corridor 2"));
}

#[test]
fn zero_samples_nan_and_one_row_are_errors() {
    let (mut ms, c) = set();
    ms.corridors[0].cells[1].vartheta.n = 0;
    let e = adjust(&ms, &c, &AdjustSettings::default()).unwrap_err();
    assert!(e.to_string().contains("vartheta[2]"), "{e}");
    // A quantity seen once is accepted with its sensor-model variance, and counted.
    let (mut ms, c) = set();
    ms.corridors[0].cells[1].vartheta.n = 1;
    let a = adjust(&ms, &c, &AdjustSettings::default()).unwrap();
    assert_eq!(a.validation.single_sample, 1);
    let (mut ms, c) = set();
    ms.corridors[1].cells[0].delta.var = f64::NAN;
    assert!(matches!(
        adjust(&ms, &c, &AdjustSettings::default()),
        Err(Error::NonFinite { corridor: 1, .. })
    ));
    let g = regular_grove(1, 6, 6.0, 4.0);
    assert!(matches!(
        exact_measurements(&g, 1e-6, 1e-4, 20),
        Err(Error::GroveTooSmall { rows: 1, .. })
    ));
    let (mut ms, c) = set();
    ms.trees_per_row = 1;
    assert!(matches!(
        adjust(&ms, &c, &AdjustSettings::default()),
        Err(Error::GroveTooSmall { .. })
    ));
    let (ms, mut c) = set();
    c.first_row_end[1] = f64::INFINITY;
    assert!(adjust(&ms, &c, &AdjustSettings::default()).is_err());
}

#[test]
fn zero_variances_are_floored_and_reported() {
    let (mut ms, c) = set();
    ms.corridors[0].cells[0].gamma.var = 0.0;
    ms.corridors[2].ell0.var = -1.0;
    let out = adjust(&ms, &c, &AdjustSettings::default()).unwrap();
    assert_eq!(out.validation.floored, 2);
    let listed: Vec<(usize, usize, Quantity, f64)> = out
        .validation
        .floored_variances
        .iter()
        .map(|f| (f.corridor, f.cell, f.quantity, f.given_var))
        .collect();
    assert_eq!(
        listed,
        [(0, 1, Quantity::Gamma, 0.0), (2, 0, Quantity::Ell, -1.0)]
    );
}

#[test]
fn an_angle_in_degrees_is_refused_naming_where() {
    let (mut ms, c) = set();
    ms.corridors[2].cells[3].vartheta.mean = 90.0;
    let e = adjust(&ms, &c, &AdjustSettings::default()).unwrap_err();
    assert!(
        matches!(
            e,
            Error::AngleOutOfRange {
                corridor: 2,
                cell: 4,
                quantity: Quantity::Vartheta,
                ..
            }
        ),
        "{e:?}"
    );
    // Through the CLI: the file, the place in it and the unit, never a panic.
    let d = tmp("degrees");
    std::fs::write(d.join("m.json"), ms.to_json().unwrap()).unwrap();
    std::fs::write(d.join("c.json"), serde_json::to_string(&c).unwrap()).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_olivar"))
        .args(["adjust", "--measurements"])
        .arg(d.join("m.json"))
        .arg("--corners")
        .arg(d.join("c.json"))
        .arg("--out-dir")
        .arg(d.join("out"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    for part in [
        "m.json",
        "corridor 2, cell 4, vartheta",
        "corridors[2].cells[3].vartheta.mean",
        "radians",
    ] {
        assert!(err.contains(part), "{part:?} not in {err}");
    }
    assert!(!err.contains("panicked"), "{err}");
    assert!(!d.join("out").exists());
}

#[test]
fn contradicting_corners_report_the_misclosure() {
    let (ms, mut c) = set();
    c.last_row_start = [c.last_row_start[0], c.last_row_start[1] + 12.0];
    match adjust(&ms, &c, &AdjustSettings::default()) {
        Err(Error::CornerMisclosure { misclosure_m, .. }) => assert!(misclosure_m > 5.0),
        other => panic!("{other:?}"),
    }
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("olivar-grove-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn cli_rejects_bad_json_with_a_message() {
    let d = tmp("bad");
    std::fs::write(d.join("m.json"), "{\"rows\": 3, \"corridors\": 7}").unwrap();
    std::fs::write(d.join("c.json"), "{}").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_olivar"))
        .args(["adjust", "--measurements"])
        .arg(d.join("m.json"))
        .arg("--corners")
        .arg(d.join("c.json"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("m.json"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn json_errors_name_the_quantity_and_the_file_kind() {
    let (ms, _) = set();
    // JSON has no NaN: written as null it is named by corridor, cell and quantity.
    let mut v: serde_json::Value = serde_json::from_str(&ms.to_json().unwrap()).unwrap();
    v["corridors"][1]["cells"][2]["gamma"]["mean"] = serde_json::Value::Null;
    let e = MeasurementSet::from_json(&v.to_string()).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("corridors[1].cells[2].gamma.mean"), "{msg}");
    assert!(msg.starts_with("measurement set JSON"), "{msg}");
    let e = CornerTrees::from_json("{\"first_row_start\": [0, 0]}").unwrap_err();
    let msg = e.to_string();
    assert!(msg.starts_with("corner trees JSON"), "{msg}");
    assert!(msg.contains("first_row_end"), "{msg}");
    // Trailing garbage after a valid document is still an error.
    assert!(MeasurementSet::from_json(&format!("{} x", ms.to_json().unwrap())).is_err());
}
