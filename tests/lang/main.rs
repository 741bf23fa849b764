//! Integration tests of the model language: front end, golden files, instantiation, CLI.
//!
//! One test binary per part of the crate (each links the whole library, so fewer
//! binaries keep CI's link time and disk use down); each file is one module.
#![allow(missing_docs)]

mod cli;
mod common;
/// The hand-coded corridor blocks the production corridor models are checked against.
#[path = "../grove/corridor_oracle.rs"]
mod corridor_oracle;
mod deep_lets;
mod fuzz;
mod golden;
mod model_atan2;
mod model_data;
mod model_exact;
mod model_grid;
mod model_inequalities;
mod model_noisy;
mod stamped;
