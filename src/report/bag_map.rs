//! Mapping a ROS 2 bag: choose its topics, take the navigation phases from olivar's phase
//! topic or segment the run from the data, and stream the scans into the main job.

use super::pipeline::{MapOutcome, PipelineError, PipelineSettings, map_log_stream};
use crate::io::Corners;
use crate::io::bag::{self, BagInfo, BagSettings, ScanStream, Selection};
use crate::perception::{LogRecord, PerceptionSettings};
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
    /// How the phases were obtained: `phase topic` or `segmented`.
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
    let selection = info.select(bag_settings)?;
    let mut warnings = Vec::new();
    if let Some(s) = &info.stopped {
        warnings.push(format!(
            "{}: {s}; mapping the complete messages before it",
            path.display()
        ));
    }
    let Some(_) = &selection.phase else {
        return Err(PipelineError::Corners(format!(
            "{}: the bag carries no navigation phases ({} topic) and segmentation is not available",
            path.display(),
            bag::PHASE_TOPIC
        )));
    };
    if let Some(e) = &selection.odometry_gap {
        warnings.push(format!("warning: {e}"));
    }
    let mut scans = 0usize;
    let stream = ScanStream::open(path, &selection, bag_settings)?.map(|r| {
        let s = r?;
        scans += 1;
        let phase = s.phase.ok_or_else(|| bag::Error::Message {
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
        phases: "phase topic",
        warnings,
    })
}
