//! The ROS 2 messages a bag carries, as serde types laid out like their CDR encoding, and
//! their `.msg` definitions (the `ros2msg` schema text ROS tools expect in a schema record).

use serde::{Deserialize, Serialize};

/// `sensor_msgs/msg/LaserScan`.
pub const LASER_SCAN: &str = "sensor_msgs/msg/LaserScan";
/// `nav_msgs/msg/Odometry`.
pub const ODOMETRY: &str = "nav_msgs/msg/Odometry";
/// `std_msgs/msg/String` (olivar's own navigation phase topic).
pub const STRING: &str = "std_msgs/msg/String";
/// `tf2_msgs/msg/TFMessage` (`/tf_static`: the LiDAR's mount on the robot).
pub const TF_MESSAGE: &str = "tf2_msgs/msg/TFMessage";

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Time {
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds, `0..1_000_000_000`.
    pub nanosec: u32,
}

impl Time {
    /// Seconds as `f64`.
    pub fn seconds(self) -> f64 {
        f64::from(self.sec) + f64::from(self.nanosec) * 1e-9
    }

    /// The time of `t` seconds (rounded to the nanosecond; `None` outside `i32` seconds).
    pub fn from_seconds(t: f64) -> Option<Time> {
        let ns = (t * 1e9).round();
        if !(ns.is_finite() && ns >= f64::from(i32::MIN) * 1e9 && ns < f64::from(i32::MAX) * 1e9) {
            return None;
        }
        let ns = ns as i64;
        Some(Time {
            sec: i32::try_from(ns.div_euclid(1_000_000_000)).ok()?,
            nanosec: u32::try_from(ns.rem_euclid(1_000_000_000)).ok()?,
        })
    }

    /// Nanoseconds since the epoch as MCAP's `u64` log time (0 before the epoch).
    pub fn nanos(self) -> u64 {
        let ns = i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec);
        u64::try_from(ns).unwrap_or(0)
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Header {
    /// Acquisition time.
    pub stamp: Time,
    /// Coordinate frame.
    pub frame_id: String,
}

/// `sensor_msgs/msg/LaserScan`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct LaserScanMsg {
    /// Header (stamp of the first beam, the laser's frame).
    pub header: Header,
    /// Bearing of the first beam, radians.
    pub angle_min: f32,
    /// Bearing of the last beam, radians.
    pub angle_max: f32,
    /// Angle between beams, radians.
    pub angle_increment: f32,
    /// Time between beams, seconds.
    pub time_increment: f32,
    /// Time between scans, seconds.
    pub scan_time: f32,
    /// Minimum valid range, metres.
    pub range_min: f32,
    /// Maximum valid range, metres.
    pub range_max: f32,
    /// Ranges, metres (REP 117: +inf no return, -inf too close, NaN erroneous).
    pub ranges: Vec<f32>,
    /// Intensities (device units; may be empty).
    pub intensities: Vec<f32>,
}

/// `geometry_msgs/msg/Point` or `Vector3`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Vec3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

impl Quaternion {
    /// A rotation about z by `yaw` radians.
    pub fn from_yaw(yaw: f64) -> Self {
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: (0.5 * yaw).sin(),
            w: (0.5 * yaw).cos(),
        }
    }

    /// The heading (rotation about z) of the quaternion, radians (any tilt is ignored).
    pub fn yaw(&self) -> f64 {
        let (x, y, z, w) = (self.x, self.y, self.z, self.w);
        (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
    }
}

/// A 6 x 6 row-major covariance (`float64[36]`, a fixed array: no length in CDR). Serde
/// derives arrays up to 32 only, so it is stored as three rows of 12 (the same bytes).
pub type Covariance = ([f64; 12], [f64; 12], [f64; 12]);

/// `geometry_msgs/msg/PoseWithCovariance`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    /// Position.
    pub position: Vec3,
    /// Orientation.
    pub orientation: Quaternion,
    /// Covariance of (x, y, z, roll, pitch, yaw).
    pub covariance: Covariance,
}

/// `geometry_msgs/msg/TwistWithCovariance`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TwistWithCovariance {
    /// Linear velocity, m/s (child frame).
    pub linear: Vec3,
    /// Angular velocity, rad/s.
    pub angular: Vec3,
    /// Covariance.
    pub covariance: Covariance,
}

/// `nav_msgs/msg/Odometry`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OdometryMsg {
    /// Header (the pose's frame, usually `odom`).
    pub header: Header,
    /// The body frame (usually `base_link`).
    pub child_frame_id: String,
    /// Pose of the child frame in the header's frame.
    pub pose: PoseWithCovariance,
    /// Velocity in the child frame.
    pub twist: TwistWithCovariance,
}

/// `geometry_msgs/msg/Transform`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TransformMsg {
    /// Translation of the child frame's origin in the parent frame, metres.
    pub translation: Vec3,
    /// Rotation of the child frame in the parent frame.
    pub rotation: Quaternion,
}

/// `geometry_msgs/msg/TransformStamped`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TransformStampedMsg {
    /// Header (`frame_id`: the parent frame).
    pub header: Header,
    /// The child frame.
    pub child_frame_id: String,
    /// The child frame in the parent frame.
    pub transform: TransformMsg,
}

/// `tf2_msgs/msg/TFMessage`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TfMessage {
    /// The transforms.
    pub transforms: Vec<TransformStampedMsg>,
}

/// `std_msgs/msg/String`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StringMsg {
    /// The text.
    pub data: String,
}

const SEP: &str =
    "================================================================================\n";

fn with_deps(main: &str, deps: &[(&str, &str)]) -> String {
    let mut s = String::from(main);
    for (name, text) in deps {
        s.push_str(SEP);
        s.push_str("MSG: ");
        s.push_str(name);
        s.push('\n');
        s.push_str(text);
    }
    s
}

const TIME_MSG: &str = "int32 sec\nuint32 nanosec\n";
const HEADER_MSG: &str = "builtin_interfaces/Time stamp\nstring frame_id\n";
const POINT_MSG: &str = "float64 x\nfloat64 y\nfloat64 z\n";
const QUATERNION_MSG: &str = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n";

/// The `ros2msg` schema text of `sensor_msgs/msg/LaserScan` with its dependencies.
pub fn laser_scan_definition() -> String {
    with_deps(
        "std_msgs/Header header\nfloat32 angle_min\nfloat32 angle_max\nfloat32 angle_increment\n\
         float32 time_increment\nfloat32 scan_time\nfloat32 range_min\nfloat32 range_max\n\
         float32[] ranges\nfloat32[] intensities\n",
        &[
            ("std_msgs/Header", HEADER_MSG),
            ("builtin_interfaces/Time", TIME_MSG),
        ],
    )
}

/// The `ros2msg` schema text of `nav_msgs/msg/Odometry` with its dependencies.
pub fn odometry_definition() -> String {
    with_deps(
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n\
         geometry_msgs/TwistWithCovariance twist\n",
        &[
            ("std_msgs/Header", HEADER_MSG),
            ("builtin_interfaces/Time", TIME_MSG),
            (
                "geometry_msgs/PoseWithCovariance",
                "Pose pose\nfloat64[36] covariance\n",
            ),
            (
                "geometry_msgs/Pose",
                "Point position\nQuaternion orientation\n",
            ),
            ("geometry_msgs/Point", POINT_MSG),
            ("geometry_msgs/Quaternion", QUATERNION_MSG),
            (
                "geometry_msgs/TwistWithCovariance",
                "Twist twist\nfloat64[36] covariance\n",
            ),
            ("geometry_msgs/Twist", "Vector3 linear\nVector3 angular\n"),
            ("geometry_msgs/Vector3", POINT_MSG),
        ],
    )
}

/// The `ros2msg` schema text of `tf2_msgs/msg/TFMessage` with its dependencies.
pub fn tf_message_definition() -> String {
    with_deps(
        "geometry_msgs/TransformStamped[] transforms\n",
        &[
            (
                "geometry_msgs/TransformStamped",
                "std_msgs/Header header\nstring child_frame_id\nTransform transform\n",
            ),
            ("std_msgs/Header", HEADER_MSG),
            ("builtin_interfaces/Time", TIME_MSG),
            (
                "geometry_msgs/Transform",
                "Vector3 translation\nQuaternion rotation\n",
            ),
            ("geometry_msgs/Vector3", POINT_MSG),
            ("geometry_msgs/Quaternion", QUATERNION_MSG),
        ],
    )
}

/// The `ros2msg` schema text of `std_msgs/msg/String`.
pub fn string_definition() -> String {
    "string data\n".into()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_round_trips_through_seconds() {
        for t in [0.0, 0.1, 12.3, 1_700_000_000.125, -1.5] {
            let s = Time::from_seconds(t).unwrap();
            assert!((s.seconds() - t).abs() < 1e-9 * t.abs().max(1.0), "{t}");
            assert!(s.nanosec < 1_000_000_000);
        }
        assert!(Time::from_seconds(f64::NAN).is_none());
        assert!(Time::from_seconds(3e9).is_none());
    }

    #[test]
    fn quaternion_yaw_round_trips() {
        for yaw in [-3.0, -1.0, 0.0, 0.5, 3.1] {
            assert!((Quaternion::from_yaw(yaw).yaw() - yaw).abs() < 1e-12);
        }
    }
}
