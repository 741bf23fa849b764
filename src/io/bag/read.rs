//! Reading bags: one pass for the topic summary and the odometry ([`read_info`]), a second
//! streaming pass for the scans ([`ScanStream`]).

use super::msgs::{
    LASER_SCAN, LaserScanMsg, ODOMETRY, OdometryMsg, STRING, StringMsg, TF_MESSAGE, TfMessage,
};
use super::{Error, MAX_BEAMS, PHASE_TOPIC, TF_STATIC_TOPIC};
use crate::io::odometry::{OdomSample, odometry_at};
use crate::perception::{LaserScan, Mount, NavPhase};
use byteorder::{BigEndian, LittleEndian};
use mcap::sans_io::LinearReaderOptions;
use serde::de::DeserializeOwned;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

/// Which topics to read.
#[derive(Debug, Clone, PartialEq)]
pub struct BagSettings {
    /// The `LaserScan` topic; `None` (default): the only one the bag has.
    pub scan_topic: Option<String>,
    /// The `Odometry` topic; `None` (default): the only one not named `*ground_truth`, or
    /// `/odom` among several.
    pub odom_topic: Option<String>,
    /// Use olivar's navigation phases ([`PHASE_TOPIC`]) when the bag has them. Default true;
    /// false makes the map segment the run from the data as for any other robot's bag.
    pub use_phase_topic: bool,
    /// Longest record accepted, bytes. Default 256 MiB.
    pub record_limit_bytes: usize,
    /// Take the LiDAR's mount from the bag's static transforms ([`TF_STATIC_TOPIC`]). Default
    /// true; false when the mount is given otherwise (`olivar map --lidar-mount`).
    pub use_tf_static: bool,
}

impl Default for BagSettings {
    fn default() -> Self {
        BagSettings {
            scan_topic: None,
            odom_topic: None,
            use_phase_topic: true,
            record_limit_bytes: 256 << 20,
            use_tf_static: true,
        }
    }
}

/// The first problem found in a topic's messages (kept by [`read_info`], raised by
/// [`BagInfo::select`] when the topic is used).
#[derive(Debug, Clone, PartialEq)]
struct Problem {
    index: usize,
    time_s: f64,
    why: String,
    decode: bool,
}

/// What a bag holds on one topic.
#[derive(Debug, Clone, PartialEq)]
pub struct TopicInfo {
    /// Topic name.
    pub topic: String,
    /// Schema name (the ROS type, e.g. `sensor_msgs/msg/LaserScan`), empty without a schema.
    pub msg_type: String,
    /// Message encoding (`cdr` for ROS 2).
    pub encoding: String,
    /// Messages.
    pub count: usize,
    /// Log time of the first message, seconds.
    pub first_log_s: f64,
    /// Log time of the last message, seconds.
    pub last_log_s: f64,
    /// Header stamps of the first and last decoded message (scans and odometry).
    pub stamps_s: Option<(f64, f64)>,
    /// Fewest and most beams of the scans (LaserScan topics).
    pub beams: Option<(usize, usize)>,
    /// The planar odometry (Odometry topics), in file order.
    pub odometry: Vec<OdomSample>,
    /// The header stamps of the scans (LaserScan topics), seconds, in file order.
    pub scan_stamps_s: Vec<f64>,
    /// The frame of the first decoded message: a scan's `header.frame_id` (the LiDAR's
    /// frame), an odometry message's `child_frame_id` (the robot's body frame).
    pub frame_id: Option<String>,
    problem: Option<Problem>,
}

impl TopicInfo {
    /// The first problem of the topic's messages, as an error (none when all decoded).
    pub fn problem(&self) -> Option<Error> {
        self.problem.as_ref().map(|p| self.error(p))
    }

    fn error(&self, p: &Problem) -> Error {
        if p.decode {
            Error::Decode {
                topic: self.topic.clone(),
                index: p.index,
                time_s: p.time_s,
                why: p.why.clone(),
            }
        } else {
            Error::Message {
                topic: self.topic.clone(),
                index: p.index,
                time_s: p.time_s,
                why: p.why.clone(),
            }
        }
    }
}

/// Where a damaged or cut-off file stopped being readable.
#[derive(Debug, Clone, PartialEq)]
pub struct Stop {
    /// Messages read before it.
    pub after_messages: usize,
    /// Log time of the last message read, seconds.
    pub last_log_s: Option<f64>,
    /// Topic and 0-based index on it of the last message read.
    pub last_message: Option<(String, usize)>,
    /// What the MCAP reader said.
    pub why: String,
}

impl std::fmt::Display for Stop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the bag stops being readable after {} messages",
            self.after_messages
        )?;
        match (&self.last_message, self.last_log_s) {
            (Some((topic, index)), Some(t)) => write!(
                f,
                " (the last is {topic} message {index}, log time {t:.3} s)"
            )?,
            (None, Some(t)) => write!(f, " (last log time {t:.3} s)")?,
            _ => {}
        }
        write!(f, ": {}", self.why)
    }
}

/// What a bag holds.
#[derive(Debug, Clone, PartialEq)]
pub struct BagInfo {
    /// The file.
    pub path: PathBuf,
    /// Topics in order of first appearance.
    pub topics: Vec<TopicInfo>,
    /// Messages read.
    pub messages: usize,
    /// Where the file stopped being readable (a truncated or corrupted chunk or record); the
    /// messages before it are complete and used.
    pub stopped: Option<Stop>,
    /// The static transforms of [`TF_STATIC_TOPIC`], in file order.
    pub static_transforms: Vec<StaticTransform>,
}

/// One static transform (`geometry_msgs/TransformStamped` on [`TF_STATIC_TOPIC`]): the
/// child frame's pose in the parent frame.
#[derive(Debug, Clone, PartialEq)]
pub struct StaticTransform {
    /// Parent frame (`header.frame_id`).
    pub parent: String,
    /// Child frame.
    pub child: String,
    /// The child's origin in the parent frame (x, y, z), metres.
    pub translation_m: [f64; 3],
    /// The child's rotation in the parent frame, unit quaternion (x, y, z, w).
    pub rotation: [f64; 4],
}

/// What a bag says about the LiDAR's mount ([`BagInfo::mount`]).
#[derive(Debug, Clone, PartialEq)]
pub enum MountFound {
    /// The scans are stamped in the robot's body frame (or carry no frame): no transform.
    InBodyFrame,
    /// The static transforms chain the scans' frame to the body frame.
    Transform {
        /// The planar mount.
        mount: Mount,
        /// The frames from the body frame to the scans' frame.
        chain: Vec<String>,
    },
    /// The scans' frame differs from the body frame and no static transforms connect them.
    Missing {
        /// The scans' frame.
        scan_frame: String,
        /// The robot's body frame.
        body_frame: String,
    },
}

/// The topics a map reads ([`BagInfo::select`]).
#[derive(Debug)]
pub struct Selection {
    /// The LaserScan topic.
    pub scan: String,
    /// The Odometry topic, if the bag has one.
    pub odom: Option<String>,
    /// olivar's phase topic, when present and wanted.
    pub phase: Option<String>,
    /// The odometry does not cover the scans' time span (an error where odometry is needed).
    pub odometry_gap: Option<Error>,
    /// The scans' frame (`header.frame_id` of the first scan).
    pub scan_frame: Option<String>,
    /// The robot's body frame (the odometry's `child_frame_id`), if known.
    pub body_frame: Option<String>,
}

fn list(topics: &[&TopicInfo]) -> String {
    if topics.is_empty() {
        return "none".into();
    }
    topics
        .iter()
        .map(|t| format!("{} [{}]", t.topic, t.msg_type))
        .collect::<Vec<_>>()
        .join(", ")
}

impl BagInfo {
    /// A topic by name.
    pub fn topic(&self, name: &str) -> Option<&TopicInfo> {
        self.topics.iter().find(|t| t.topic == name)
    }

    fn pick(
        &self,
        named: Option<&str>,
        msg_type: &'static str,
        kind: &'static str,
        flag: &'static str,
        required: bool,
    ) -> Result<Option<&TopicInfo>, Error> {
        let path = self.path.display().to_string();
        if let Some(name) = named {
            let Some(t) = self.topic(name) else {
                return Err(Error::Topic {
                    path,
                    topic: name.into(),
                    why: format!(
                        "is not in the bag (topics: {})",
                        list(&self.topics.iter().collect::<Vec<_>>())
                    ),
                });
            };
            if t.msg_type != msg_type {
                return Err(Error::Topic {
                    path,
                    topic: name.into(),
                    why: format!("has type {:?}, not {msg_type}", t.msg_type),
                });
            }
            return Ok(Some(t));
        }
        let all: Vec<&TopicInfo> = self
            .topics
            .iter()
            .filter(|t| t.msg_type == msg_type)
            .collect();
        let cands: Vec<&TopicInfo> = if msg_type == ODOMETRY {
            all.iter()
                .copied()
                .filter(|t| !t.topic.ends_with("ground_truth"))
                .collect()
        } else {
            all.clone()
        };
        match cands.as_slice() {
            [] if required => Err(Error::NoTopic {
                path,
                kind,
                msg_type,
                topics: list(&self.topics.iter().collect::<Vec<_>>()),
            }),
            [] => Ok(None),
            [one] => Ok(Some(one)),
            many => {
                if msg_type == ODOMETRY
                    && let Some(t) = many.iter().find(|t| t.topic == "/odom")
                {
                    return Ok(Some(t));
                }
                Err(Error::Ambiguous {
                    path,
                    count: many.len(),
                    msg_type,
                    topics: list(many),
                    flag,
                })
            }
        }
    }

    /// Choose the scan, odometry and phase topics; a problem in a chosen topic's messages is
    /// an error here.
    pub fn select(&self, settings: &BagSettings) -> Result<Selection, Error> {
        let scan = self
            .pick(
                settings.scan_topic.as_deref(),
                LASER_SCAN,
                "scan",
                "--scan-topic",
                true,
            )?
            .ok_or_else(|| Error::NoTopic {
                path: self.path.display().to_string(),
                kind: "scan",
                msg_type: LASER_SCAN,
                topics: list(&self.topics.iter().collect::<Vec<_>>()),
            })?;
        if let Some(e) = scan.problem() {
            return Err(e);
        }
        let odom = self.pick(
            settings.odom_topic.as_deref(),
            ODOMETRY,
            "odometry",
            "--odom-topic",
            false,
        )?;
        if let Some(e) = odom.and_then(TopicInfo::problem) {
            return Err(e);
        }
        let phase = self
            .topic(PHASE_TOPIC)
            .filter(|t| settings.use_phase_topic && t.msg_type == STRING && t.count > 0);
        if let Some(e) = phase.and_then(TopicInfo::problem) {
            return Err(e);
        }
        let odometry_gap = match (odom, scan.stamps_s) {
            (Some(o), Some((s0, s1))) => match o.stamps_s {
                // One odometry period of slack at each end is normal.
                Some((o0, o1)) if o0 <= s0 + 1.0 && o1 >= s1 - 1.0 => None,
                stamps => {
                    let (o0, o1) = stamps.unwrap_or((f64::NAN, f64::NAN));
                    Some(Error::OdometryTime {
                        odom_topic: o.topic.clone(),
                        odom_start_s: o0,
                        odom_end_s: o1,
                        scan_topic: scan.topic.clone(),
                        scan_start_s: s0,
                        scan_end_s: s1,
                    })
                }
            },
            _ => None,
        };
        Ok(Selection {
            scan_frame: scan.frame_id.clone(),
            body_frame: odom.and_then(|o| o.frame_id.clone()),
            scan: scan.topic.clone(),
            odom: odom.map(|t| t.topic.clone()),
            phase: phase.map(|t| t.topic.clone()),
            odometry_gap,
        })
    }
}

impl BagInfo {
    /// The LiDAR's mount from the static transforms: the chain from the scans' frame up to
    /// the body frame (the odometry's `child_frame_id`, else `base_link`), composed in 3-D
    /// and reduced to a planar [`Mount`]. A tilted scanner is an error naming the frames.
    pub fn mount(&self, selection: &Selection) -> Result<MountFound, Error> {
        if let Some(e) = self.topic(TF_STATIC_TOPIC).and_then(TopicInfo::problem) {
            return Err(e);
        }
        let body = selection.body_frame.as_deref().unwrap_or("base_link");
        let body = body.trim_start_matches('/');
        let Some(scan_frame) = selection.scan_frame.as_deref() else {
            return Ok(MountFound::InBodyFrame);
        };
        let scan_frame = scan_frame.trim_start_matches('/');
        if scan_frame.is_empty() || scan_frame == body {
            return Ok(MountFound::InBodyFrame);
        }
        type Iso = nalgebra::Isometry3<f64>;
        let iso = |t: &StaticTransform| {
            let [x, y, z, w] = t.rotation;
            Iso::from_parts(
                nalgebra::Translation3::new(
                    t.translation_m[0],
                    t.translation_m[1],
                    t.translation_m[2],
                ),
                nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z)),
            )
        };
        let mut pose = Iso::identity();
        let mut chain = vec![scan_frame.to_string()];
        let mut frame = scan_frame.to_string();
        while frame != body {
            // The last transform published for a child wins (as tf does).
            let Some(t) = self
                .static_transforms
                .iter()
                .rev()
                .find(|t| t.child.trim_start_matches('/') == frame)
            else {
                return Ok(MountFound::Missing {
                    scan_frame: scan_frame.into(),
                    body_frame: body.into(),
                });
            };
            if chain.len() > 64 {
                return Err(Error::Topic {
                    path: self.path.display().to_string(),
                    topic: TF_STATIC_TOPIC.into(),
                    why: format!("has a loop of frames: {}", chain.join(" <- ")),
                });
            }
            pose = iso(t) * pose;
            frame = t.parent.trim_start_matches('/').to_string();
            chain.push(frame.clone());
        }
        chain.reverse();
        let tr = pose.translation.vector;
        let q = pose.rotation.quaternion();
        let mount =
            Mount::from_transform([tr.x, tr.y, tr.z], [q.i, q.j, q.k, q.w]).map_err(|why| {
                Error::Topic {
                    path: self.path.display().to_string(),
                    topic: TF_STATIC_TOPIC.into(),
                    why: format!("mounts the LiDAR ({}) unusably: {why}", chain.join(" -> ")),
                }
            })?;
        Ok(MountFound::Transform { mount, chain })
    }
}

/// Decode a ROS 2 CDR message: the 4-byte encapsulation header (plain CDR, little or big
/// endian), then the body.
pub(crate) fn decode<T: DeserializeOwned>(data: &[u8]) -> Result<T, String> {
    if data.len() < 4 {
        return Err(format!(
            "{} bytes: shorter than the 4-byte CDR encapsulation header",
            data.len()
        ));
    }
    let body = &data[4..];
    let r = match (data[0], data[1]) {
        (0, 1) => cdr_encoding::from_bytes::<T, LittleEndian>(body),
        (0, 0) => cdr_encoding::from_bytes::<T, BigEndian>(body),
        (a, b) => {
            return Err(format!(
                "CDR encapsulation {a:02x} {b:02x} is not plain CDR (00 00 or 00 01); \
                 XCDR2 and parameter lists are not read"
            ));
        }
    };
    r.map(|(v, _)| v)
        .map_err(|e| format!("CDR decoding failed: {e}"))
}

/// A LaserScan message as olivar's scan; `Err` says what is wrong.
fn to_scan(m: &LaserScanMsg) -> Result<LaserScan, String> {
    let (amin, inc) = (f64::from(m.angle_min), f64::from(m.angle_increment));
    let (rmin, rmax) = (f64::from(m.range_min), f64::from(m.range_max));
    if m.ranges.is_empty() || m.ranges.len() > MAX_BEAMS {
        return Err(format!("{} ranges: need 1 to {MAX_BEAMS}", m.ranges.len()));
    }
    if !(amin.is_finite() && inc.is_finite() && inc > 0.0) {
        return Err(format!(
            "angle_min {amin} rad, angle_increment {inc} rad: need finite values and a positive \
             increment (a scan turning clockwise is not read)"
        ));
    }
    if !(rmax.is_finite() && rmax > 0.0 && rmin.is_finite() && rmin >= 0.0 && rmin < rmax) {
        return Err(format!(
            "range_min {rmin} m, range_max {rmax} m: need 0 <= range_min < range_max"
        ));
    }
    let mut ranges = Vec::with_capacity(m.ranges.len());
    for (beam, &r) in m.ranges.iter().enumerate() {
        let r = f64::from(r);
        if r.is_finite() {
            if r < 0.0 {
                return Err(format!("beam {beam} has a negative range {r} m"));
            }
            ranges.push(r);
        } else {
            ranges.push(rmax);
        }
    }
    Ok(LaserScan {
        stamp_s: m.header.stamp.seconds(),
        angle_min_rad: amin,
        angle_increment_rad: inc,
        range_min_m: rmin,
        range_max_m: rmax,
        ranges_m: ranges,
    })
}

fn to_odom(m: &OdometryMsg) -> Result<OdomSample, String> {
    let p = &m.pose;
    let s = OdomSample {
        stamp_s: m.header.stamp.seconds(),
        x_m: p.position.x,
        y_m: p.position.y,
        heading_rad: p.orientation.yaw(),
    };
    if !(s.x_m.is_finite() && s.y_m.is_finite() && s.heading_rad.is_finite()) {
        return Err(format!(
            "pose ({}, {}) m, heading {} rad is not finite",
            s.x_m, s.y_m, s.heading_rad
        ));
    }
    Ok(s)
}

fn to_phase(m: &StringMsg) -> Result<NavPhase, String> {
    serde_json::from_str(&m.data).map_err(|e| format!("phase {:?}: {e}", m.data))
}

fn open(
    path: &Path,
    settings: &BagSettings,
) -> Result<mcap::io::MessageReader<BufReader<File>>, Error> {
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let options = LinearReaderOptions::default()
        .with_prevalidate_chunk_crcs(true)
        .with_record_length_limit(settings.record_limit_bytes);
    Ok(mcap::io::MessageReader::new_with_options(
        BufReader::new(file),
        options,
    ))
}

fn log_s(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

/// Read a bag once: its topics, their counts, time spans, beam counts and first problems,
/// and the odometry of every Odometry topic. A file whose first record already fails is an
/// error ([`Error::NotMcap`]); a later failure ends the reading and is kept in
/// [`BagInfo::stopped`].
pub fn read_info(path: &Path, settings: &BagSettings) -> Result<BagInfo, Error> {
    let reader = open(path, settings)?;
    let mut topics: Vec<TopicInfo> = Vec::new();
    let mut by_channel: BTreeMap<u16, usize> = BTreeMap::new();
    let mut messages = 0usize;
    let mut last_log = None;
    let mut stopped = None;
    let mut static_transforms = Vec::new();
    // (topic slot, index on the topic) of the last message read.
    let mut last_message: Option<(usize, usize)> = None;
    for m in reader {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                if messages == 0 {
                    return Err(Error::NotMcap {
                        path: path.display().to_string(),
                        why: e.to_string(),
                    });
                }
                stopped = Some(Stop {
                    after_messages: messages,
                    last_log_s: last_log,
                    last_message: last_message.map(|(k, i)| (topics[k].topic.clone(), i)),
                    why: e.to_string(),
                });
                break;
            }
        };
        messages += 1;
        let t_log = log_s(m.log_time);
        last_log = Some(t_log);
        let k = *by_channel.entry(m.channel.id).or_insert_with(|| {
            topics.push(topic_info(&m.channel, t_log));
            topics.len() - 1
        });
        let t = &mut topics[k];
        let index = t.count;
        t.count += 1;
        t.last_log_s = t_log;
        last_message = Some((k, index));
        let known = [LASER_SCAN, ODOMETRY, STRING].contains(&t.msg_type.as_str())
            || (t.msg_type == TF_MESSAGE && t.topic == TF_STATIC_TOPIC);
        if !known || t.problem.is_some() {
            continue;
        }
        match read_message(t, &m.data, index, t_log, &mut static_transforms) {
            Err(p) => t.problem = Some(p),
            Ok(None) => {}
            Ok(Some(s)) => track_stamp(t, index, s),
        }
    }
    Ok(BagInfo {
        path: path.to_path_buf(),
        static_transforms,
        topics,
        messages,
        stopped,
    })
}

/// A topic's entry, at the first message on its channel (logged at `t_log` s).
fn topic_info(channel: &mcap::Channel<'_>, t_log: f64) -> TopicInfo {
    TopicInfo {
        topic: channel.topic.clone(),
        msg_type: channel
            .schema
            .as_ref()
            .map_or(String::new(), |s| s.name.clone()),
        encoding: channel.message_encoding.clone(),
        count: 0,
        first_log_s: t_log,
        last_log_s: t_log,
        stamps_s: None,
        beams: None,
        odometry: Vec::new(),
        scan_stamps_s: Vec::new(),
        frame_id: None,
        problem: None,
    }
}

/// Decode message `index` of topic `t` (of a type olivar reads), logged at `t_log` s, and
/// record what it holds in `t` (beams, frame, odometry, scan stamps) or in
/// `static_transforms`: its header stamp (`None` for types without one), or the topic's
/// first problem.
fn read_message(
    t: &mut TopicInfo,
    data: &[u8],
    index: usize,
    t_log: f64,
    static_transforms: &mut Vec<StaticTransform>,
) -> Result<Option<f64>, Problem> {
    let fail = |why: String, decode: bool, time_s: f64| Problem {
        index,
        time_s,
        why,
        decode,
    };
    if t.encoding != "cdr" {
        let why = format!("message encoding {:?} is not cdr", t.encoding);
        return Err(fail(why, true, t_log));
    }
    match t.msg_type.as_str() {
        LASER_SCAN => {
            let msg = decode::<LaserScanMsg>(data).map_err(|why| fail(why, true, t_log))?;
            let scan = to_scan(&msg).map_err(|why| fail(why, false, msg.header.stamp.seconds()))?;
            let n = scan.ranges_m.len();
            if let Some((lo, _)) = t.beams
                && lo != n
            {
                let why = format!(
                    "{n} beams, but the topic's earlier scans have {lo} (a changing beam count \
                     is not read)"
                );
                return Err(fail(why, false, scan.stamp_s));
            }
            if t.frame_id.is_none() {
                t.frame_id = Some(msg.header.frame_id.clone());
            }
            t.beams = Some((n, n));
            t.scan_stamps_s.push(scan.stamp_s);
            Ok(Some(scan.stamp_s))
        }
        ODOMETRY => {
            let msg = decode::<OdometryMsg>(data).map_err(|why| fail(why, true, t_log))?;
            let s = to_odom(&msg).map_err(|why| fail(why, false, msg.header.stamp.seconds()))?;
            if t.frame_id.is_none() {
                t.frame_id = Some(msg.child_frame_id.clone());
            }
            t.odometry.push(s);
            Ok(Some(s.stamp_s))
        }
        TF_MESSAGE => {
            let msg = decode::<TfMessage>(data).map_err(|why| fail(why, true, t_log))?;
            static_transforms.extend(msg.transforms.into_iter().map(|x| StaticTransform {
                parent: x.header.frame_id,
                child: x.child_frame_id,
                translation_m: [
                    x.transform.translation.x,
                    x.transform.translation.y,
                    x.transform.translation.z,
                ],
                rotation: [
                    x.transform.rotation.x,
                    x.transform.rotation.y,
                    x.transform.rotation.z,
                    x.transform.rotation.w,
                ],
            }));
            Ok(None)
        }
        _ => {
            let msg = decode::<StringMsg>(data).map_err(|why| fail(why, true, t_log))?;
            if t.topic == PHASE_TOPIC {
                to_phase(&msg).map_err(|why| fail(why, false, t_log))?;
            }
            Ok(None)
        }
    }
}

/// Extend topic `t`'s stamp span with message `index`'s stamp `s`; a stamp earlier than the
/// last becomes the topic's problem.
fn track_stamp(t: &mut TopicInfo, index: usize, s: f64) {
    match t.stamps_s {
        Some((_, prev)) if s < prev => {
            t.problem = Some(Problem {
                index,
                time_s: s,
                why: format!("stamp goes backwards from {prev:.6} s to {s:.6} s"),
                decode: false,
            });
        }
        Some((first, _)) => t.stamps_s = Some((first, s)),
        None => t.stamps_s = Some((s, s)),
    }
}

/// One scan from a bag.
#[derive(Debug, Clone, PartialEq)]
pub struct BagScan {
    /// 0-based index on the scan topic.
    pub index: usize,
    /// Log time, seconds.
    pub log_time_s: f64,
    /// The scan.
    pub scan: LaserScan,
    /// olivar's navigation phase (the last phase message before the scan), when the phase
    /// topic is read.
    pub phase: Option<NavPhase>,
}

/// Streams the chosen scan topic of a bag (and its phases), in file order. It ends where
/// [`read_info`] found the file unreadable.
pub struct ScanStream {
    reader: mcap::io::MessageReader<BufReader<File>>,
    scan_topic: String,
    phase_topic: Option<String>,
    index: usize,
    phase: Option<NavPhase>,
    done: bool,
}

impl ScanStream {
    /// Open the bag for the selected topics.
    pub fn open(path: &Path, selection: &Selection, settings: &BagSettings) -> Result<Self, Error> {
        Ok(ScanStream {
            reader: open(path, settings)?,
            scan_topic: selection.scan.clone(),
            phase_topic: selection.phase.clone(),
            index: 0,
            phase: None,
            done: false,
        })
    }
}

impl Iterator for ScanStream {
    type Item = Result<BagScan, Error>;

    fn next(&mut self) -> Option<Self::Item> {
        while !self.done {
            let Some(Ok(m)) = self.reader.next() else {
                self.done = true;
                return None;
            };
            let topic = m.channel.topic.as_str();
            if Some(topic) == self.phase_topic.as_deref() {
                match decode::<StringMsg>(&m.data).and_then(|s| to_phase(&s)) {
                    Ok(p) => self.phase = Some(p),
                    Err(why) => {
                        self.done = true;
                        return Some(Err(Error::Decode {
                            topic: topic.into(),
                            index: 0,
                            time_s: log_s(m.log_time),
                            why,
                        }));
                    }
                }
                continue;
            }
            if topic != self.scan_topic {
                continue;
            }
            let index = self.index;
            self.index += 1;
            let out = decode::<LaserScanMsg>(&m.data)
                .and_then(|msg| to_scan(&msg))
                .map(|scan| BagScan {
                    index,
                    log_time_s: log_s(m.log_time),
                    scan,
                    phase: self.phase,
                })
                .map_err(|why| Error::Decode {
                    topic: self.scan_topic.clone(),
                    index,
                    time_s: log_s(m.log_time),
                    why,
                });
            if out.is_err() {
                self.done = true;
            }
            return Some(out);
        }
        None
    }
}

impl TopicInfo {
    /// The odometry interpolated at time `t` (clamped to the first and last pose); the
    /// samples must be in time order (as [`read_info`] checks).
    pub fn odometry_at(&self, t: f64) -> Option<OdomSample> {
        odometry_at(&self.odometry, t)
    }
}
