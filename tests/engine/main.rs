//! Integration tests of the sparse equality-constrained least-squares engine.
//!
//! One test binary per part of the crate (each links the whole library, so fewer
//! binaries keep CI's link time and disk use down); each file is one module.
#![allow(missing_docs)]

mod behaviour;
mod checked;
mod closed_form;
mod corridor_regression;
mod datum;
mod inequalities;
mod normal_form;
mod properties;
mod robustness;
