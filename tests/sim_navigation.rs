#![allow(clippy::unwrap_used, missing_docs)]
//! The robot runs the serpentine through every corridor on its own perception.

use olivar::sim::{GrovePreset, RunStatus, SimSettings, generate_grove, simulate};

#[test]
fn robot_traverses_every_corridor_of_the_paper_grove() {
    let grove = generate_grove(&GrovePreset::PaperRegular.spec(), 1).unwrap();
    let t0 = std::time::Instant::now();
    let run = simulate(&grove, &SimSettings::default(), 7).unwrap();
    eprintln!("{:?} in {:?}", run.report, t0.elapsed());
    assert_eq!(run.report.status, RunStatus::Completed);
    assert_eq!(run.report.corridors_traversed, 9);
}
