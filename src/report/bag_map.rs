//! Mapping a ROS 2 bag: choose its topics, take the navigation phases from olivar's phase
//! topic or segment the run from the data, and stream the scans into the main job.

use super::pipeline::{MapOutcome, PipelineError, PipelineSettings, map_log_stream};
use crate::io::Corners;
use crate::io::bag::{self, BagInfo, BagSettings, ScanStream, Selection};
use crate::perception::{LogRecord, PerceptionSettings, PlanarPose2, SegmentSettings, segment};
use std::path::Path;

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
    /// How the phases were obtained: `phase topic` or `segmentation`.
    pub phases: &'static str,
    /// Warnings (where the file stopped, odometry out of step with the scans).
    pub warnings: Vec<String>,
}

/// Map a bag with its corner trees ([`bag::read_info`], [`BagInfo::select`], then a
/// streaming pass over the scans).
pub fn map_bag(
    path: &Path,
    corners: &Corners,
    perception: &PerceptionSettings,
    settings: &PipelineSettings,
    bag_settings: &BagSettings,
) -> Result<BagMap, PipelineError> {
    let info = bag::read_info(path, bag_settings)?;
    let mut selection = info.select(bag_settings)?;
    let mut warnings = Vec::new();
    if let Some(s) = &info.stopped {
        warnings.push(format!(
            "{}: {s}; mapping the complete messages before it",
            path.display()
        ));
    }
    let segmented = match &selection.phase {
        Some(_) => None,
        None => {
            let no_odom = || {
                PipelineError::Segment(format!(
                    "{}: the bag carries no navigation phases and no odometry to segment the run \
                     from (name the odometry topic with --odom-topic)",
                    path.display()
                ))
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
            let poses: Vec<PlanarPose2> = scan
                .scan_stamps_s
                .iter()
                .filter_map(|&t| odom.odometry_at(t))
                .map(|o| PlanarPose2 {
                    x_m: o.x_m,
                    y_m: o.y_m,
                    heading_rad: o.heading_rad,
                })
                .collect();
            let s = SegmentSettings::new(corners.rows.saturating_sub(1), perception.row_spacing_m);
            Some(segment(&poses, &s).map_err(|e| PipelineError::Segment(e.to_string()))?)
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
        Ok::<_, PipelineError>(LogRecord {
            scan: s.scan,
            phase,
        })
    });
    let outcome = map_log_stream(stream, corners, perception, settings)?;
    Ok(BagMap {
        outcome,
        info,
        selection,
        scans,
        phases: if segmented.is_some() {
            "segmentation"
        } else {
            "phase topic"
        },
        warnings,
    })
}
