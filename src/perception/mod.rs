//! Perception: laser scans to trunk detections (the paper's Appendix A.2 filter).
//!
//! This module knows nothing of the simulator: real scans take the same path.

mod types;

pub use types::{CorridorView, DetectedTree, LaserScan, LogRecord, NavPhase, Side};
