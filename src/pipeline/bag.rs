//! Mapping a ROS 2 bag: choose its topics, take the LiDAR's mount from the command line or
//! the bag's static transforms, take the navigation phases from olivar's phase topic or
//! segment the run from the data, and stream the scans into the main job.

use super::{Error, MapOutcome, SegmentFailure, Settings, map_log_stream};
use crate::io::Corners;
use crate::io::bag::{self, BagInfo, BagSettings, MountFound, ScanStream, Selection};
use crate::io::odometry::{OdomSample, odometry_at};
use crate::perception::{
    LogRecord, Mount, NavPhase, PerceptionSettings, PlanarPose2, SegmentSettings, segment,
};
use std::path::Path;

/// Where a recorded run's navigation phases came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PhaseSource {
    /// The scan log's records (`log`).
    Log,
    /// The bag's phase topic (`phase topic`).
    PhaseTopic,
    /// Segmented from the odometry (`segmentation`).
    Segmentation,
}

impl std::fmt::Display for PhaseSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            PhaseSource::Log => "log",
            PhaseSource::PhaseTopic => "phase topic",
            PhaseSource::Segmentation => "segmentation",
        })
    }
}

/// Where a bag's LiDAR mount came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum MountSource {
    /// The settings (e.g. `--lidar-mount`); shown `settings`.
    Settings,
    /// The bag's static transforms, along this chain of frames; shown `/tf_static (a -> b)`.
    TfStatic {
        /// The frames from the body frame to the scans' frame.
        chain: Vec<String>,
    },
    /// None: the scans are in the body frame, or no transform reaches their frame; shown
    /// `none`.
    None,
}

impl std::fmt::Display for MountSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            MountSource::Settings => f.write_str("settings"),
            MountSource::TfStatic { chain } => {
                write!(f, "{} ({})", bag::TF_STATIC_TOPIC, chain.join(" -> "))
            }
            MountSource::None => f.write_str("none"),
        }
    }
}

/// A bag's map with what was read.
#[derive(Debug)]
pub struct BagMap {
    /// The map.
    pub outcome: MapOutcome,
    /// The bag's topics.
    pub info: BagInfo,
    /// The topics used.
    pub selection: Selection,
    /// Scans mapped.
    pub scans: usize,
    /// How the phases were obtained: the phase topic or segmentation.
    pub phases: PhaseSource,
    /// The LiDAR mount used.
    pub mount: Mount,
    /// Where the mount came from.
    pub mount_source: MountSource,
    /// Warnings (where the file stopped, odometry out of step with the scans, a scan frame
    /// without a transform).
    pub warnings: Vec<String>,
}

/// The navigation phase of every scan, segmented from the odometry interpolated at the scans'
/// stamps ([`segment`]); `what` names the input in errors. The odometry must cover the
/// scans' time span (one second of slack at each end).
pub fn phases_from_odometry(
    scan_stamps_s: &[f64],
    odometry: &[OdomSample],
    corners: &Corners,
    perception: &PerceptionSettings,
    what: &str,
) -> Result<Vec<NavPhase>, Error> {
    let fail = |reason| Error::Segment {
        input: what.to_string(),
        reason,
    };
    let (Some(&s0), Some(&s1)) = (scan_stamps_s.first(), scan_stamps_s.last()) else {
        return Err(fail(SegmentFailure::NoScans));
    };
    let (Some(o0), Some(o1)) = (odometry.first(), odometry.last()) else {
        return Err(fail(SegmentFailure::NoOdometry));
    };
    if o0.stamp_s > s0 + 1.0 || o1.stamp_s < s1 - 1.0 {
        return Err(fail(SegmentFailure::OutOfStep {
            odometry_s: (o0.stamp_s, o1.stamp_s),
            scans_s: (s0, s1),
        }));
    }
    let poses: Vec<PlanarPose2> = scan_stamps_s
        .iter()
        .filter_map(|&t| odometry_at(odometry, t))
        .map(|o| PlanarPose2 {
            x_m: o.x_m,
            y_m: o.y_m,
            heading_rad: o.heading_rad,
        })
        .collect();
    let s = SegmentSettings::new(corners.rows.saturating_sub(1), perception.row_spacing_m);
    segment(&poses, &s).map_err(|e| fail(e.into()))
}

/// Map a bag with its corner trees ([`bag::read_info`], [`BagInfo::select`], then a
/// streaming pass over the scans). The LiDAR's mount is `perception.mount` when
/// `bag_settings.use_tf_static` is false, else the bag's static transforms (identity when
/// the scans are stamped in the body frame).
pub fn map_bag(
    path: &Path,
    corners: &Corners,
    perception: &PerceptionSettings,
    settings: &Settings,
    bag_settings: &BagSettings,
) -> Result<BagMap, Error> {
    let info = bag::read_info(path, bag_settings)?;
    let mut selection = info.select(bag_settings)?;
    let mut warnings = Vec::new();
    if let Some(s) = &info.stopped {
        warnings.push(format!(
            "{}: {s}; mapping the complete messages before it",
            path.display()
        ));
    }
    let mut perception = perception.clone();
    let mount_source = if bag_settings.use_tf_static {
        match info.mount(&selection)? {
            MountFound::InBodyFrame => MountSource::None,
            MountFound::Transform { mount, chain } => {
                perception.mount = mount;
                MountSource::TfStatic { chain }
            }
            MountFound::Missing {
                scan_frame,
                body_frame,
            } => {
                warnings.push(format!(
                    "{}: the scans are in frame {scan_frame:?} but {} has no transform from \
                     {body_frame:?} to it: taking the LiDAR to sit at the robot's origin, level \
                     and looking forward (give --lidar-mount X,Y,YAW_DEG if it does not)",
                    path.display(),
                    bag::TF_STATIC_TOPIC
                ));
                MountSource::None
            }
        }
    } else {
        MountSource::Settings
    };
    let segmented = match &selection.phase {
        Some(_) => None,
        None => {
            let no_odom = || Error::Segment {
                input: path.display().to_string(),
                reason: SegmentFailure::NoOdometryTopic,
            };
            let odom = selection
                .odom
                .as_deref()
                .and_then(|t| info.topic(t))
                .ok_or_else(no_odom)?;
            if let Some(e) = selection.odometry_gap.take() {
                return Err(e.into());
            }
            let scan = info.topic(&selection.scan).ok_or_else(no_odom)?;
            let what = format!("{} ({} and {})", path.display(), scan.topic, odom.topic);
            Some(phases_from_odometry(
                &scan.scan_stamps_s,
                &odom.odometry,
                corners,
                &perception,
                &what,
            )?)
        }
    };
    if let Some(e) = &selection.odometry_gap {
        warnings.push(e.to_string());
    }
    let mut scans = 0usize;
    let stream = ScanStream::open(path, &selection, bag_settings)?.map(|r| {
        let s = r?;
        scans += 1;
        let phase = match &segmented {
            Some(p) => p.get(s.index).copied(),
            None => s.phase,
        };
        let phase = phase.ok_or_else(|| bag::Error::Message {
            topic: selection.scan.clone(),
            index: s.index,
            time_s: s.scan.stamp_s,
            why: format!("no {} message precedes this scan", bag::PHASE_TOPIC),
        })?;
        Ok::<_, Error>(LogRecord {
            scan: s.scan,
            phase,
        })
    });
    let outcome = map_log_stream(stream, corners, &perception, settings)?;
    Ok(BagMap {
        outcome,
        info,
        selection,
        scans,
        phases: if segmented.is_some() {
            PhaseSource::Segmentation
        } else {
            PhaseSource::PhaseTopic
        },
        mount: perception.mount,
        mount_source,
        warnings,
    })
}
