//! Why the main job failed.

use crate::grove;
use crate::io::GisError;
use crate::perception::{self, MeasureError};
use crate::sim;

/// Why the main job failed.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The simulation could not run.
    #[error("simulation failed")]
    Sim(#[from] sim::Error),
    /// Perception failed on a record.
    #[error("perception failed on log record {record}")]
    Perception {
        /// 0-based record index.
        record: usize,
        /// The cause.
        source: perception::Error,
    },
    /// Measurement failed.
    #[error("measurement failed")]
    Measure(#[from] MeasureError),
    /// The adjustment failed.
    #[error("adjustment failed")]
    Adjust(#[from] grove::Error),
    /// The simulated robot did not finish its run, and measurement failed because of it.
    #[error("the simulated run ended early ({status}), so measurement failed")]
    SimEnded {
        /// How the run ended.
        status: sim::RunStatus,
        /// The measurement error.
        #[source]
        cause: MeasureError,
    },
    /// The corners file describes a grove of another shape than the measurements'.
    #[error(
        "corner trees: the corners file describes a {} x {} grove but the measurements are {} x {}",
        corners.0, corners.1, measurements.0, measurements.1
    )]
    CornersShape {
        /// Rows and trees per row in the corners file.
        corners: (usize, usize),
        /// Rows and trees per row of the measurement set.
        measurements: (usize, usize),
    },
    /// The simulated grove has no corner trees (no rows or no trees).
    #[error("corner trees: the simulated grove has no corners")]
    NoCorners,
    /// The corner trees fail the check against the measurements ([`grove::check_corners`]).
    #[error("corner trees: {0}")]
    CornerCheck(grove::Error),
    /// Measurement of a recorded log failed in a way a wrong corners file causes (a quantity
    /// never observed): the grove the corners describe is named.
    #[error(
        "the scans do not fit the grove the corners file describes ({rows} rows of {trees_per_row} trees, rows {row_spacing_m:.2} m and trees {tree_spacing_m:.2} m apart): check its corner coordinates, `rows` and `trees_per_row`"
    )]
    CornersMisfit {
        /// Rows R from the corners file.
        rows: usize,
        /// Trees per row T from the corners file.
        trees_per_row: usize,
        /// Row spacing the corners imply, metres.
        row_spacing_m: f64,
        /// Tree spacing the corners imply, metres.
        tree_spacing_m: f64,
        /// The measurement error.
        #[source]
        cause: MeasureError,
    },
    /// An input or output file.
    #[error(transparent)]
    Gis(#[from] GisError),
    /// Accuracy or pictures.
    #[error(transparent)]
    Report(#[from] crate::report::Error),
    /// A log without navigation phases could not be segmented.
    #[error("{input}: {reason}")]
    Segment {
        /// The input: a file, or a bag with its scan and odometry topics.
        input: String,
        /// Why.
        reason: SegmentFailure,
    },
    /// An input file could not be opened.
    #[error("{path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// What the system said.
        source: std::io::Error,
    },
    /// A ROS 2 bag could not be read.
    #[error(transparent)]
    Bag(#[from] crate::io::bag::Error),
    /// A scan log could not be read.
    #[error("reading {path}")]
    ScanLog {
        /// The file.
        path: String,
        /// The cause.
        source: crate::io::scan_log::Error,
    },
    /// An odometry file could not be read.
    #[error(transparent)]
    Odometry(#[from] crate::io::odometry::Error),
    /// An output file could not be written (or its JSON not encoded).
    #[error("{path}: {source}")]
    Write {
        /// The file.
        path: String,
        /// What went wrong.
        source: std::io::Error,
    },
}

/// Why a run could not be segmented into navigation phases.
#[derive(Debug, thiserror::Error)]
pub enum SegmentFailure {
    /// There are no scans.
    #[error("no scans to segment")]
    NoScans,
    /// There are no odometry poses.
    #[error("no odometry poses to segment the run from")]
    NoOdometry,
    /// The odometry does not cover the scans' time span (one second of slack at each end).
    #[error(
        "the odometry covers {:.3}..{:.3} s but the scans span {:.3}..{:.3} s (clocks out of \
         step?): the run cannot be segmented",
        odometry_s.0, odometry_s.1, scans_s.0, scans_s.1
    )]
    OutOfStep {
        /// First and last odometry stamp, seconds.
        odometry_s: (f64, f64),
        /// First and last scan stamp, seconds.
        scans_s: (f64, f64),
    },
    /// A bag with neither a phase topic nor an odometry topic.
    #[error(
        "the bag carries no navigation phases and no odometry to segment the run from (name \
         the odometry topic with --odom-topic)"
    )]
    NoOdometryTopic,
    /// A scan log to segment, and no odometry file given.
    #[error(
        "{}: give the robot's odometry with --odometry FILE (JSON lines of \
         {{\"stamp_s\",\"x_m\",\"y_m\",\"heading_rad\"}}, like olivar simulate's \
         odometry.jsonl) to segment the run into corridor passes and turns",
        if *phased { "segmentation asked for" } else { "the records carry no navigation phase" }
    )]
    NoOdometryFile {
        /// The records carry phases (segmentation was asked for all the same).
        phased: bool,
    },
    /// Segmentation itself failed.
    #[error(transparent)]
    Segmentation(#[from] perception::SegmentError),
}
