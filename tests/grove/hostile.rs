#![allow(clippy::unwrap_used, missing_docs)]
//! Hostile measurement sets and corners files: strict JSON (unknown keys named with the
//! nearest valid one, duplicate keys refused, a byte-order mark accepted), implausible values
//! refused where they enter, one corners reader for `olivar adjust` and `olivar map`, and
//! mutated files that never panic.

use std::path::PathBuf;
use std::process::Command;

use olivar::grove::synth::{exact_measurements, regular_grove};
use olivar::grove::{CornerTrees, Error, LENGTH_MAX_M, MeasurementSet, VarianceFloor, validate};
use olivar::io::parse_corners;
use proptest::prelude::*;

fn set() -> (MeasurementSet, CornerTrees) {
    let g = regular_grove(3, 5, 6.0, 4.0);
    (
        exact_measurements(&g, 1e-6, 1e-4, 20).unwrap(),
        g.corners().unwrap(),
    )
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("olivar-hostile-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `olivar adjust` on the two texts: (success, stderr).
fn adjust_cli(name: &str, ms: &str, corners: &str) -> (bool, String) {
    let d = tmp(name);
    std::fs::write(d.join("m.json"), ms).unwrap();
    std::fs::write(d.join("c.json"), corners).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_olivar"))
        .args(["adjust", "--measurements"])
        .arg(d.join("m.json"))
        .arg("--corners")
        .arg(d.join("c.json"))
        .arg("--out-dir")
        .arg(d.join("out"))
        .output()
        .unwrap();
    std::fs::remove_dir_all(&d).ok();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn a_misspelt_key_is_named_with_the_valid_one() {
    let (ms, _) = set();
    let text = ms
        .to_json()
        .unwrap()
        .replacen("\"fictitious\"", "\"fictitous\"", 1);
    let e = MeasurementSet::from_json(&text).unwrap_err().to_string();
    assert!(
        e.contains("`fictitous`") && e.contains("did you mean `fictitious`"),
        "{e}"
    );
    // Deep inside: the path is named too.
    let text = ms
        .to_json()
        .unwrap()
        .replacen("\"vartheta\"", "\"varteta\"", 1);
    let e = MeasurementSet::from_json(&text).unwrap_err().to_string();
    assert!(
        e.contains("corridors[0].cells[0]") && e.contains("`vartheta`"),
        "{e}"
    );
}

#[test]
fn duplicate_keys_are_refused_naming_the_key() {
    let (ms, _) = set();
    let text = ms.to_json().unwrap().replacen("{", "{\"rows\": 7,", 1);
    let e = MeasurementSet::from_json(&text).unwrap_err().to_string();
    assert!(e.contains("duplicate") && e.contains("`rows`"), "{e}");
}

#[test]
fn a_byte_order_mark_is_accepted() {
    let (ms, c) = set();
    let text = format!("\u{feff}{}", ms.to_json().unwrap());
    assert_eq!(MeasurementSet::from_json(&text).unwrap(), ms);
    let text = format!("\u{feff}{}", serde_json::to_string(&c).unwrap());
    assert_eq!(CornerTrees::from_json(&text).unwrap(), c);
}

#[test]
fn obvious_optional_fields_may_be_left_out() {
    let (ms, _) = set();
    let mut v: serde_json::Value = serde_json::from_str(&ms.to_json().unwrap()).unwrap();
    v.as_object_mut().unwrap().remove("fictitious");
    v["corridors"][0]["cells"][0]["alpha"]
        .as_object_mut()
        .unwrap()
        .remove("n");
    let got = MeasurementSet::from_json(&v.to_string()).unwrap();
    assert!(got.fictitious.is_empty());
    assert_eq!(got.corridors[0].cells[0].alpha.n, 1);
    assert_eq!(got.corridors[0].cells[0].beta.n, 20);
}

#[test]
fn implausible_lengths_and_variances_are_refused_where_they_enter() {
    let (ms, _) = set();
    let mut bad = ms.clone();
    bad.corridors[1].cells[2].d1.mean = 1e300;
    let e = validate(&mut bad, &VarianceFloor::default()).unwrap_err();
    assert!(
        matches!(
            e,
            Error::LengthTooLarge {
                corridor: 1,
                cell: 3,
                ..
            }
        ),
        "{e:?}"
    );
    let msg = e.to_string();
    assert!(
        msg.contains("corridors[1].cells[2].d1.mean") && msg.contains("metres"),
        "{msg}"
    );
    let mut bad = ms.clone();
    bad.corridors[0].ell0.var = 1e20;
    let e = validate(&mut bad, &VarianceFloor::default()).unwrap_err();
    assert!(
        matches!(
            e,
            Error::LengthVarianceTooLarge {
                corridor: 0,
                cell: 0,
                ..
            }
        ),
        "{e:?}"
    );
    assert!(e.to_string().contains("corridors[0].ell0.var"), "{e}");
    // Just inside the bound is accepted by this check.
    let mut ok = ms.clone();
    ok.corridors[0].ell0.mean = LENGTH_MAX_M;
    assert!(validate(&mut ok, &VarianceFloor::default()).is_ok());
}

#[test]
fn adjust_reads_corners_with_the_map_readers_checks() {
    let (ms, c) = set();
    let ms_text = ms.to_json().unwrap();
    // Coincident corners.
    let mut cc = c;
    cc.last_row_end = cc.last_row_start;
    let (ok, err) = adjust_cli("coincident", &ms_text, &serde_json::to_string(&cc).unwrap());
    assert!(!ok);
    assert!(
        err.contains("last_row_start") && err.contains("last_row_end"),
        "{err}"
    );
    // WGS84 degrees in a file without `"crs": "wgs84"` (local metres by default): the
    // corners are centimetres apart.
    let deg = r#"{"first_row_start":[-31.62,-68.54],"first_row_end":[-31.62,-68.5398],
                 "last_row_start":[-31.6199,-68.54],"last_row_end":[-31.6199,-68.5398]}"#;
    let (ok, err) = adjust_cli("degrees", &ms_text, deg);
    assert!(!ok);
    assert!(err.contains("apart"), "{err}");
    // A shape that disagrees with the measurement set.
    let mut v: serde_json::Value = serde_json::to_value(c).unwrap();
    v["rows"] = 9.into();
    let (ok, err) = adjust_cli("shape", &ms_text, &v.to_string());
    assert!(!ok);
    assert!(
        err.contains("`rows` = 9") && err.contains("rows = 3"),
        "{err}"
    );
    // The same file, shape given and right, with an explicit crs, is accepted.
    v["rows"] = 3.into();
    v["trees_per_row"] = 5.into();
    v["crs"] = "local".into();
    let (ok, err) = adjust_cli("good", &ms_text, &v.to_string());
    assert!(ok, "{err}");
}

#[test]
fn corners_40_m_off_blame_the_corners_not_a_quantity() {
    let (ms, c) = set();
    let mut far = c;
    for p in [&mut far.last_row_start, &mut far.last_row_end] {
        p[1] += 40.0;
    }
    let (ok, err) = adjust_cli(
        "far",
        &ms.to_json().unwrap(),
        &serde_json::to_string(&far).unwrap(),
    );
    assert!(!ok);
    assert!(
        err.contains("corners") && err.contains("scans measure"),
        "{err}"
    );
    assert!(
        !err.contains("never observed") && !err.contains("trunk-radius"),
        "{err}"
    );
}

/// Tokens a hostile or broken file is made of.
const JUNK: &[&str] = &[
    "{",
    "}",
    "[",
    "]",
    ",",
    ":",
    "\"",
    "-",
    "1e999",
    "NaN",
    "null",
    "0",
    "-1",
    "1e300",
    "\"rows\":",
    "\"fictitous\":[]",
    "\u{feff}",
    "\\",
    "tru",
    "\"n\":",
    "18446744073709551615",
];

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

    /// A measurement set cut or spliced anywhere: the reader and validation return (no panic),
    /// an error says something, and whatever validates has finite means and positive
    /// variances.
    #[test]
    fn mutated_measurement_sets_never_panic(
        cut in 0usize..4000, len in 0usize..30, tok in 0..JUNK.len(),
    ) {
        let (ms, _) = set();
        let text = ms.to_json().unwrap();
        let at = text.char_indices().map(|(i, _)| i).nth(cut % text.chars().count()).unwrap_or(0);
        let end = text[at..].char_indices().map(|(i, _)| at + i).nth(len).unwrap_or(text.len());
        let mutated = format!("{}{}{}", &text[..at], JUNK[tok], &text[end..]);
        match MeasurementSet::from_json(&mutated) {
            Err(e) => prop_assert!(!e.to_string().trim().is_empty()),
            Ok(mut got) => {
                // What was read prints and reads back to the same set.
                let again = MeasurementSet::from_json(&got.to_json().unwrap()).unwrap();
                prop_assert_eq!(&again, &got);
                match validate(&mut got, &VarianceFloor::default()) {
                Err(e) => prop_assert!(!e.to_string().trim().is_empty()),
                Ok(_) => {
                    for c in &got.corridors {
                        for o in std::iter::once(&c.ell0).chain(c.cells.iter().flat_map(|x| {
                            [&x.alpha, &x.beta, &x.gamma, &x.vartheta, &x.varsigma, &x.d1, &x.d2, &x.delta, &x.ell]
                        })) {
                            prop_assert!(o.mean.is_finite() && o.var > 0.0 && o.var.is_finite());
                        }
                    }
                }
                }
            }
        }
    }

    /// A corners file cut or spliced anywhere: an error or four well-separated corners.
    #[test]
    fn mutated_corners_files_never_panic(
        cut in 0usize..400, len in 0usize..20, tok in 0..JUNK.len(), wgs in any::<bool>(),
    ) {
        let text = if wgs {
            r#"{"crs":"wgs84","rows":3,"trees_per_row":5,"first_row_start":[-31.62,-68.54],"first_row_end":[-31.62,-68.5398],"last_row_start":[-31.6199,-68.54],"last_row_end":[-31.6199,-68.5398]}"#
        } else {
            r#"{"first_row_start":[0,0],"first_row_end":[0,24],"last_row_start":[12,0],"last_row_end":[12,24]}"#
        };
        let at = cut % text.len();
        let end = (at + len).min(text.len());
        let mutated = format!("{}{}{}", &text[..at], JUNK[tok], &text[end..]);
        match parse_corners(&mutated, Some((3, 5))) {
            Err(e) => prop_assert!(!e.to_string().trim().is_empty()),
            Ok(c) => {
                let t = c.trees;
                let pts = [t.first_row_start, t.first_row_end, t.last_row_start, t.last_row_end];
                for a in 0..4 {
                    for b in a + 1..4 {
                        let d = (pts[a][0] - pts[b][0]).hypot(pts[a][1] - pts[b][1]);
                        prop_assert!(d.is_finite() && d >= 0.1, "{pts:?}");
                    }
                }
                prop_assert_eq!((c.rows, c.trees_per_row), (3, 5));
            }
        }
    }
}
