//! Integration tests of the simulator and perception.
//!
//! One test binary per part of the crate (each links the whole library, so fewer
//! binaries keep CI's link time and disk use down); each file is one module.
#![allow(missing_docs)]

mod bad_input;
mod fuzz_readers;
mod hostile;
mod lidar;
mod navigation;
mod perception_cosine;
mod perception_detection;
mod realism;
mod reproducible;
mod scan_log;
