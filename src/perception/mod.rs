//! Perception: laser scans to trunk detections (the paper's Appendix A.2 filter).
//!
//! This module knows nothing of the simulator: real scans take the same path.

mod measure;
mod types;

pub use measure::{
    CorridorSummary, Error as MeasureError, MeasureSettings, MeasureSummary, Measurer, measure_log,
};
pub use types::{CorridorView, DetectedTree, LaserScan, LogRecord, NavPhase, Side};
