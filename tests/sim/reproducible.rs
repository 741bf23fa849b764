#![allow(clippy::unwrap_used, missing_docs)]
//! Seeds reproduce groves and runs exactly; different seeds differ.

use olivar::sim::{GrovePreset, GroveSpec, SimSettings, generate_grove, simulate};

fn small() -> GroveSpec {
    GroveSpec {
        rows: 3,
        trees_per_row: 8,
        ..GrovePreset::PaperIrregular.spec()
    }
}

#[test]
fn same_seed_same_grove_and_run() {
    let a = generate_grove(&small(), 42).unwrap();
    let b = generate_grove(&small(), 42).unwrap();
    assert_eq!(a, b);
    let ra = simulate(&a, &SimSettings::default(), 9).unwrap();
    let rb = simulate(&b, &SimSettings::default(), 9).unwrap();
    assert_eq!(ra, rb);
    assert!(!ra.records.is_empty());
}

#[test]
fn different_seeds_differ() {
    let a = generate_grove(&small(), 1).unwrap();
    let b = generate_grove(&small(), 2).unwrap();
    assert_ne!(a, b);
    let ra = simulate(&a, &SimSettings::default(), 1).unwrap();
    let rb = simulate(&a, &SimSettings::default(), 2).unwrap();
    assert_ne!(ra.records[5].scan.ranges_m, rb.records[5].scan.ranges_m);
    assert_ne!(ra.truth_poses, rb.truth_poses);
}
