#![allow(clippy::unwrap_used, missing_docs)]
//! Hostile sizes and magnitudes: huge or wrongly scaled coordinates, overlapping trunks far
//! apart in the grid, corridor indices near the integer limit. Each gets a clear error, never
//! a panic, an abort or a huge allocation.

use olivar::perception::{MeasureError, MeasureSettings, Measurer, NavPhase};
use olivar::sim::{
    Circle, GrovePreset, GroveSpec, MAX_COORDINATE_M, SimSettings, World, generate_grove, simulate,
    validate_grove,
};
use proptest::prelude::*;

fn small() -> olivar::grove::Grove {
    generate_grove(
        &GroveSpec {
            rows: 3,
            trees_per_row: 5,
            ..GrovePreset::PaperRegular.spec()
        },
        1,
    )
    .unwrap()
}

#[test]
fn a_grove_at_1e300_m_is_refused_with_the_bound() {
    let mut grove = small();
    grove.trees[4].pos = [1e300, 3.0];
    let e = simulate(&grove, &SimSettings::default(), 1).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("row 0, pos 4"), "{msg}");
    assert!(msg.contains("1e6"), "{msg}");
}

#[test]
fn a_grove_scaled_by_1e6_is_refused() {
    let mut grove = small();
    for t in &mut grove.trees {
        t.pos = [t.pos[0] * 1e6, t.pos[1] * 1e6];
        t.radius_m *= 1e6;
    }
    let e = validate_grove(&grove).unwrap_err();
    assert!(e.to_string().contains("m"), "{e}");
}

#[test]
fn trunks_overlapping_far_apart_in_the_grid_are_found() {
    // Tree (2, 4) put on top of tree (0, 0): not grid neighbours.
    let mut grove = small();
    grove.trees[14].pos = grove.trees[0].pos;
    let e = validate_grove(&grove).unwrap_err().to_string();
    assert!(
        e.contains("(row 0, pos 0)") && e.contains("(row 2, pos 4)"),
        "{e}"
    );
    // A missing tree may sit anywhere.
    let mut grove = small();
    grove.trees[14].pos = grove.trees[0].pos;
    grove.trees[14].missing = true;
    validate_grove(&grove).unwrap();
}

#[test]
fn an_implausible_trunk_radius_is_refused() {
    let mut grove = small();
    grove.trees[3].radius_m = 50.0;
    let e = validate_grove(&grove).unwrap_err().to_string();
    assert!(e.contains("radius 50"), "{e}");
}

#[test]
fn a_corridor_index_near_the_integer_limit_is_an_error() {
    let mut m = Measurer::new(3, 4, MeasureSettings::default()).unwrap();
    for index in [usize::MAX, usize::MAX - 1, 2] {
        let e = m
            .push(
                NavPhase::Corridor {
                    index,
                    reversed: false,
                },
                None,
            )
            .unwrap_err();
        assert!(
            matches!(e, MeasureError::CorridorOutOfRange { corridor, corridors: 2, .. } if corridor == index),
            "{e}"
        );
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    /// Whatever the magnitudes, the world's grid is built without panicking or allocating
    /// beyond its cap, and a circle is still found next to its own centre.
    #[test]
    fn world_grid_survives_any_magnitude(
        exp in -3.0f64..308.0,
        xs in proptest::collection::vec((-1.0f64..1.0, -1.0f64..1.0), 1..40),
    ) {
        let scale = 10f64.powf(exp);
        let circles: Vec<Circle> = xs
            .iter()
            .map(|&(x, y)| Circle { centre: [x * scale, y * scale], radius_m: 0.1, trunk: true })
            .collect();
        let world = World::from_circles(circles.clone());
        for c in &circles {
            let mut found = false;
            world.for_each_near(c.centre, 0.5, |o| found |= o.centre == c.centre);
            prop_assert!(found, "circle at {:?} not found near itself", c.centre);
        }
    }

    /// Grove files within the bound pass the coordinate check; beyond it they are refused.
    #[test]
    fn grove_coordinates_are_bounded(shift in 0.0f64..2.0e6) {
        let mut grove = small();
        for t in &mut grove.trees {
            t.pos[0] += shift;
        }
        let far = grove.trees.iter().any(|t| t.pos[0].abs() > MAX_COORDINATE_M);
        prop_assert_eq!(validate_grove(&grove).is_err(), far);
    }
}

#[test]
fn a_scan_log_header_is_read_strictly() {
    use olivar::io::scan_log::read_scan_log;
    let good = "{\"format\":\"olivar-scan-log\",\"version\":1,\"beams\":3}\n";
    let rd = |t: &str| read_scan_log(std::io::Cursor::new(t.to_string()));
    // The real header line, with a BOM in front, is accepted.
    let header = olivar::io::scan_log::SCAN_LOG_FORMAT;
    let good = good.replace("olivar-scan-log", header);
    assert!(
        rd(&format!("\u{feff}{good}")).is_ok(),
        "{:?}",
        rd(&format!("\u{feff}{good}")).err()
    );
    let e = rd(&good.replace("\"beams\"", "\"beam\""))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("`beam`") && e.contains("did you mean `beams`"),
        "{e}"
    );
    let e = rd(&good.replace("\"beams\":3", "\"beams\":3,\"beams\":4"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("duplicate key `beams`"), "{e}");
}

#[test]
fn simulate_reads_grove_files_strictly_and_checks_them() {
    let d = std::env::temp_dir().join(format!("olivar-sim-hostile-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    let text = serde_json::to_string(&small()).unwrap();
    let run = |grove: &str| {
        std::fs::write(d.join("g.json"), grove).unwrap();
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_olivar"))
            .args(["simulate", "--grove"])
            .arg(d.join("g.json"))
            .arg("--out-dir")
            .arg(d.join("out"))
            .output()
            .unwrap();
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let err = run(&text.replacen("\"missing\"", "\"mising\"", 1));
    assert!(err.contains("did you mean `missing`"), "{err}");
    let err = run(&text.replacen("\"trees_per_row\":5", "\"trees_per_row\":5,\"rows\":4", 1));
    assert!(err.contains("duplicate key `rows`"), "{err}");
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["trees"][3]["pos"][0] = 1e300.into();
    let err = run(&v.to_string());
    assert!(err.contains("row 0, pos 3") && err.contains("1e6"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn a_grove_with_every_tree_missing_is_named_as_such() {
    let mut grove = small();
    for t in &mut grove.trees {
        t.missing = true;
    }
    let e = simulate(&grove, &SimSettings::default(), 1)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("every one of the 15 trees is marked missing"),
        "{e}"
    );
    assert!(!e.contains("trunk_radius_m"), "{e}");
}
