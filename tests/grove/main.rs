//! Integration tests of the grove adjustment: two-stage, global, the 4N+1 fast path, CLI.
//!
//! One test binary per part of the crate (each links the whole library, so fewer
//! binaries keep CI's link time and disk use down); each file is one module.
#![allow(missing_docs)]

mod bad_input;
mod cli;
mod correlated;
mod corridor_oracle;
mod corridors;
mod exact;
mod gnss;
mod hostile;
mod inequalities;
mod inputs;
mod kkt_files;
mod lifted_cost;
mod line_search;
mod model_bad_input;
mod model_path;
mod noise;
mod oracle;
mod precision;
mod props;
mod reduced_exact;
mod reduced_vs_kkt;
mod row_models;
mod snooping;
mod stage1_reduced;
mod stage2_ends;
