//! # olivar: fruit-grove mapping by sparse equality-constrained weighted least squares
//!
//! olivar maps fruit groves (olive orchards, vineyards, any row crop) from a robot's 2-D LiDAR,
//! following Gimenez et al. (2015), "Optimization methodology to fruit grove mapping in
//! precision agriculture", and goes beyond it with a whole-grove adjustment.
//!
//! ## The problem
//!
//! Given measured quantities `z_i` with variances `V_i`, free unknowns and fixed (known)
//! values, olivar finds
//!
//! ```text
//!     minimise   sum_i (x_i - z_i)^2 / V_i        over the measured variables i
//!     subject to c_k(x) = 0                        for every constraint block k
//! ```
//!
//! | symbol | type |
//! |---|---|
//! | `x_i`, `z_i`, `V_i` | a variable of [`engine::Problem`] (measured, free or fixed) |
//! | `c_k` | a constraint block implementing [`engine::Block`] |
//! | `x*`, multipliers, status, statistics | [`engine::Solution`] |
//!
//! ## Modules
//!
//! - [`engine`]: the SQP / Newton-KKT solver on sparse KKT systems (faer), with dual-number
//!   Jacobians (num-dual) and adjustment statistics.
//! - [`lang`]: the declarative model language of `models/*.lsq` (parser, checker, diagnostics).
//! - [`model`]: instantiation of a checked model onto the engine (inline or lifted).
//! - [`grove`]: groves, cells, measurement sets, the paper's two-stage adjustment, the reduced
//!   4N+1 fast path, the whole-grove adjustment and the resulting tree map.
//! - [`perception`]: scans to trunk detections (Appendix A.2 filter) and cell measurements.
//! - [`sim`]: grove generator, 2-D LiDAR and the robot's corridor-following navigation.
//! - [`io`]: file formats (scan logs, GeoJSON, CSV).
//! - [`report`]: accuracy reports and pictures.

pub mod engine;
pub mod grove;
pub mod io;
pub mod lang;
pub mod model;
pub mod perception;
pub mod report;
pub mod sim;
