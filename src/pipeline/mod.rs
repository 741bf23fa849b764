//! The main job end to end: scan log (simulated or recorded) -> perception -> measurement
//! (Section 4) -> adjustment (two-stage and/or global) -> map, accuracy and report.
//!
//! [`map_log`] maps a recorded log with its corner trees; [`simulate_and_map`] first simulates
//! the robot in a known grove (so the map can be compared with the truth). Both return a
//! [`MapOutcome`] that [`write_outputs`] turns into files. The library never prints.

//! - [`run`](map_log): one run, from the records to the adjusted maps and their accuracy
//!   ([`MapOutcome`]);
//! - the measure stream: perception and measurement fed one record at a time
//!   ([`measure_records`]);
//! - outputs: the map files, pictures and `report.json` ([`write_outputs`], [`write_report`]);
//! - repeated runs and their summary ([`collect_runs`], [`summarize`]);
//! - the two recorded inputs: ROS 2 bags ([`map_bag`]) and scan log files ([`map_scan_log`]).

mod bag;
mod error;
mod outputs;
mod run;
mod runs;
mod scan_log;
mod stream;
#[cfg(test)]
mod tests;

pub use bag::{BagMap, MountSource, PhaseSource, map_bag, phases_from_odometry};
pub use error::{Error, SegmentFailure};
pub use outputs::{
    write_local_corners, write_measurements, write_outputs, write_report, write_seed_plot,
};
pub use run::{
    MapOutcome, MethodFailure, MethodFigures, Settings, StageTimes, map_log, map_log_stream,
    perception_for_corners, simulate_and_map,
};
pub use runs::{
    FailedRun, MethodSummary, PaperRef, Report, RunFigures, Runs, Spread, collect_runs,
    pooled_quality, summarize,
};
pub use scan_log::{LogMap, LogSettings, map_scan_log};
pub use stream::{measure_records, rung_offset};
