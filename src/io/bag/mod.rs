//! ROS 2 bags (MCAP files, the default storage of `ros2 bag`): reading `LaserScan` and
//! `Odometry` messages in the ROS 2 CDR encoding, and writing simulated runs.
//!
//! - [`read_info`] streams a bag once and returns what `olivar bag info` prints: every topic
//!   with its type, message count, time span and beam counts, the odometry of every
//!   `nav_msgs/msg/Odometry` topic (the pose prior of segmentation), and where the file
//!   stopped if a chunk or record is cut off or corrupted (the messages before it are kept).
//! - [`BagInfo::select`] picks the scan, odometry and phase topics ([`BagSettings`]; topics are
//!   found by message type when not named).
//! - [`ScanStream`] streams the chosen scan topic as [`BagScan`]s (a second pass: a bag of
//!   hours is never held in memory).
//! - [`BagWriter`] writes a run as a bag: `LaserScan` on `/scan`, `Odometry` on `/odom`, the
//!   true pose on `/ground_truth`, and olivar's navigation phase on `/olivar/phase`
//!   (`std_msgs/msg/String` holding the phase as JSON), with the ROS 2 message definitions in
//!   the schema records.
//!
//! Conversions: `header.stamp` is the scan's time; `float32` fields widen to `f64`; ranges
//! that are NaN or infinite (REP 117: no return, too close, erroneous) become "no echo"
//! (`range_max`); a negative finite range is an error. Every error names the topic, the
//! message's 0-based index on its topic and its time.
//!
//! Limits: a record longer than [`BagSettings::record_limit_bytes`] is refused (a corrupted
//! length field must not make the reader allocate gigabytes); scans have at most
//! [`MAX_BEAMS`] beams.

mod msgs;
mod read;
mod write;

pub use crate::io::odometry::OdomSample;
pub use msgs::{
    Covariance, Header, LASER_SCAN, LaserScanMsg, ODOMETRY, OdometryMsg, PoseWithCovariance,
    Quaternion, STRING, StringMsg, TF_MESSAGE, TfMessage, Time, TransformMsg, TransformStampedMsg,
    TwistWithCovariance, Vec3, laser_scan_definition, odometry_definition, string_definition,
    tf_message_definition,
};
pub use read::{
    BagInfo, BagScan, BagSettings, MountFound, ScanStream, Selection, StaticTransform, Stop,
    TopicInfo, read_info,
};
pub use write::{BagWriter, BagWriterSettings, PlanarPose};

/// Topic of the static transforms (the LiDAR's mount).
pub const TF_STATIC_TOPIC: &str = "/tf_static";
/// Topic of olivar's navigation phase in the bags it writes.
pub const PHASE_TOPIC: &str = "/olivar/phase";
/// Most beams a scan may have.
pub const MAX_BEAMS: usize = 1 << 20;

/// Why a bag could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The file could not be opened, read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// What the system said.
        source: std::io::Error,
    },
    /// The file is not an MCAP file (or is cut off before its first message).
    #[error("{path} is not a readable MCAP file (a ROS 2 bag's .mcap): {why}")]
    NotMcap {
        /// The file.
        path: String,
        /// What the MCAP reader said.
        why: String,
    },
    /// The MCAP writer failed.
    #[error("writing the bag failed: {0}")]
    Write(String),
    /// No topic of the needed type.
    #[error("{path}: no {kind} topic of type {msg_type} (topics: {topics})")]
    NoTopic {
        /// The file.
        path: String,
        /// `scan` or `odometry`.
        kind: &'static str,
        /// The ROS type looked for.
        msg_type: &'static str,
        /// The topics the bag has, with their types.
        topics: String,
    },
    /// Several topics of the needed type and none named.
    #[error("{path}: {count} {msg_type} topics ({topics}): choose one with {flag}")]
    Ambiguous {
        /// The file.
        path: String,
        /// How many.
        count: usize,
        /// The ROS type.
        msg_type: &'static str,
        /// The candidates.
        topics: String,
        /// The command-line flag that chooses.
        flag: &'static str,
    },
    /// A named topic is missing or of another type.
    #[error("{path}: topic {topic} {why}")]
    Topic {
        /// The file.
        path: String,
        /// The topic.
        topic: String,
        /// What is wrong.
        why: String,
    },
    /// A message could not be decoded.
    #[error("{topic} message {index} (t = {time_s:.3} s): {why}")]
    Decode {
        /// The topic.
        topic: String,
        /// 0-based index of the message on its topic.
        index: usize,
        /// The message's log time, seconds.
        time_s: f64,
        /// What is wrong.
        why: String,
    },
    /// A message's content is unusable (geometry, ranges, beam count, stamps).
    #[error("{topic} message {index} (stamp {time_s:.3} s): {why}")]
    Message {
        /// The topic.
        topic: String,
        /// 0-based index of the message on its topic.
        index: usize,
        /// The message's header stamp, seconds.
        time_s: f64,
        /// What is wrong.
        why: String,
    },
    /// Odometry does not cover the scans' time span.
    #[error(
        "odometry {odom_topic} covers {odom_start_s:.3}..{odom_end_s:.3} s but the scans of \
         {scan_topic} span {scan_start_s:.3}..{scan_end_s:.3} s (clocks out of step?)"
    )]
    OdometryTime {
        /// Odometry topic.
        odom_topic: String,
        /// First odometry stamp.
        odom_start_s: f64,
        /// Last odometry stamp.
        odom_end_s: f64,
        /// Scan topic.
        scan_topic: String,
        /// First scan stamp.
        scan_start_s: f64,
        /// Last scan stamp.
        scan_end_s: f64,
    },
}

impl Error {
    pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        Error::Io {
            path: path.display().to_string(),
            source,
        }
    }
}
