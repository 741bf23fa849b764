//! Groves, cells and measurement sets; the paper's two-stage adjustment (Section 5), the
//! reduced 4N+1 fast path (Appendix A.1) and the whole-grove adjustment.
//!
//! Conventions (`../shared/design.md` section 5): rows `0..R`, trees `0..T` along a row; corridor
//! `j` lies between row `j` (the left row, points `p`) and row `j + 1` (the right row, `q`);
//! its cell `n` (1..=N, N = T - 1) is the quadrilateral `p_{n-1} q_{n-1} q_n p_n`. Angles are
//! radians, counter-clockwise.

mod adjust;
mod corners;
mod correlated;
pub mod corridor;
pub mod corridor_model;
pub mod dead_reckoning;
#[cfg(test)]
mod dense_oracle;
mod error;
pub mod extra;
mod geometry;
pub mod global;
mod measurements;
pub mod model_path;
mod precision;
pub mod reduced;
pub mod stages;
pub mod synth;
mod types;

pub use adjust::{
    AdjustSettings, Adjustment, Computed, CorridorBuilder, DownWeighted, Fit, FlaggedMeasurement,
    GlobalBuilder, MeasurementResidual, Method, MethodResult, Stage1Report, adjust, chi2_interval,
    family_critical_w, grove_engine_settings,
};
pub use corners::{
    ExtremalLine, SUSPECT_VARIANCE_FACTOR, SuspectCorner, check_corners, suspect_corner,
    suspect_from_flags,
};
pub use corridor::{
    CellVars, CorridorKind, CorridorProblem, CorridorSolution, Formulation, dead_reckoning_local,
};
pub use error::Error;
pub use geometry::{CorridorGeometryError, corridor_obs_exact};
pub use measurements::{
    ANGLE_SIGMA_MAX_RAD, ANGLE_TOLERANCE_RAD, FLOORED_LISTED, FlooredVariance, LENGTH_MAX_M,
    LENGTH_SIGMA_MAX_M, ValidationReport, VarianceFloor, angle_range, check_shape, validate,
};
pub use precision::{ErrorEllipse, blame, error_ellipse, sigmas};
pub use reduced::{
    CHUNK, Elimination, corridor_obs_flat, reduced_system, reduced_unknown_names, solve_reduced,
};
pub use stages::{Stage1Solver, Stage2Ends};
pub use types::{
    CellObs, Corner, CornerTrees, Correlation, CorridorObs, Grove, MAX_TREES, MappedTree,
    MeasurementSet, Obs, Point, Tree, TreeId, TreeMap, grove_size,
};
