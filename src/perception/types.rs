//! Scans in and detections out: the types perception shares with the simulator and measurement.

use super::trunks::Trunk;
use crate::grove::Point;
use serde::{Deserialize, Serialize};

/// One 2-D laser scan, close to ROS `sensor_msgs/LaserScan`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LaserScan {
    /// Time stamp, seconds.
    pub stamp_s: f64,
    /// Bearing of the first beam in the sensor frame (x forward, y left), radians.
    pub angle_min_rad: f64,
    /// Angle between consecutive beams, radians.
    pub angle_increment_rad: f64,
    /// Minimum valid range, metres.
    pub range_min_m: f64,
    /// Maximum range, metres; a return at or beyond it is "no echo".
    pub range_max_m: f64,
    /// One range per beam, metres (NaN or >= range_max_m: no echo).
    pub ranges_m: Vec<f64>,
}

/// Which row of the current corridor a tree belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Side {
    /// The row on the robot's left.
    Left,
    /// The row on the robot's right.
    Right,
}

/// A trunk detected in the current corridor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DetectedTree {
    /// Estimated trunk centre in the robot frame (x forward, y left), metres.
    pub pos: Point,
    /// Which row it belongs to.
    pub side: Side,
    /// A virtual tree inserted where the fitted spacing expects one and none was seen.
    pub virtual_tree: bool,
    /// The trunk candidate it was detected as (`None` for a virtual tree): its fitted radius
    /// and how the centre depends on the radius let measurement re-estimate the centre with
    /// the radius pooled over many scans.
    #[serde(default)]
    pub trunk: Option<Trunk>,
}

/// What perception reports for one scan: the current corridor's trees in the robot frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CorridorView {
    /// Time stamp of the scan, seconds.
    pub stamp_s: f64,
    /// Detected trees of the left and right rows, sorted by x (along the corridor).
    pub trees: Vec<DetectedTree>,
    /// Filtered row heading in the robot frame, radians.
    pub row_heading_rad: f64,
    /// Fitted tree spacing along the rows (the sigma of eq. 33), metres.
    pub spacing_m: f64,
}

/// The robot's own navigation phase when a scan was taken. The robot logs it (it decided
/// when to turn), so a real robot's log carries it too; it is not ground truth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum NavPhase {
    /// Following corridor `index` (between rows `index` and `index + 1`); `reversed` when
    /// driving from tree T-1 towards tree 0.
    Corridor {
        /// Corridor index.
        index: usize,
        /// Direction of travel.
        reversed: bool,
    },
    /// Turning at the end of a row from corridor `from` into corridor `to`.
    Turn {
        /// Corridor left.
        from: usize,
        /// Corridor entered.
        to: usize,
    },
}

/// One record of a scan log: the scan and the robot's navigation phase.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogRecord {
    /// The laser scan.
    pub scan: LaserScan,
    /// Navigation phase logged by the robot.
    pub phase: NavPhase,
}
