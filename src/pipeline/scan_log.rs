//! Mapping a scan log file: with the phases the robot logged, or, for a log without
//! `phase` fields (or when asked), with phases segmented from an odometry file.

use super::bag::{PhaseSource, phases_from_odometry};
use super::{Error, MapOutcome, SegmentFailure, Settings, map_log};
use crate::io::Corners;
use crate::io::odometry::read_odometry;
use crate::io::scan_log::read_scans_keeping_complete;
use crate::perception::{LogRecord, PerceptionSettings};
use std::path::{Path, PathBuf};

/// How to read a scan log ([`map_scan_log`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LogSettings {
    /// The robot's odometry (JSON lines, [`crate::io::odometry`]); needed to segment a log
    /// without phases. Default none.
    pub odometry: Option<PathBuf>,
    /// Segment the run from the odometry even when the log carries phases. Default false.
    pub segment: bool,
}

/// A scan log's map with what was read.
#[derive(Debug)]
pub struct LogMap {
    /// The map.
    pub outcome: MapOutcome,
    /// Records mapped.
    pub records: usize,
    /// How the phases were obtained: the log's records or segmentation.
    pub phases: PhaseSource,
    /// Warnings (a truncated final line).
    pub warnings: Vec<String>,
}

/// Map a scan log file with its corner trees. A log whose records carry no `phase` (or any
/// log with `log_settings.segment`) is segmented from `log_settings.odometry`; without it
/// that is an error saying so.
pub fn map_scan_log(
    path: &Path,
    corners: &Corners,
    perception: &PerceptionSettings,
    settings: &Settings,
    log_settings: &LogSettings,
) -> Result<LogMap, Error> {
    let shown = path.display().to_string();
    let file = std::fs::File::open(path).map_err(|source| Error::Read {
        path: shown.clone(),
        source,
    })?;
    let (_, records, truncated) = read_scans_keeping_complete(std::io::BufReader::new(file))
        .map_err(|source| Error::ScanLog {
            path: shown.clone(),
            source,
        })?;
    let mut warnings = Vec::new();
    if let Some(w) = truncated {
        warnings.push(format!(
            "{shown}: {w}; mapping the {} complete records before it",
            records.len()
        ));
    }
    let phased = records.first().is_some_and(|r| r.phase.is_some());
    let segment = log_settings.segment || !phased;
    let phases = if segment {
        let Some(opath) = &log_settings.odometry else {
            return Err(Error::Segment {
                input: shown,
                reason: SegmentFailure::NoOdometryFile { phased },
            });
        };
        let oshown = opath.display().to_string();
        let ofile = std::fs::File::open(opath).map_err(|source| Error::Read {
            path: oshown.clone(),
            source,
        })?;
        let odometry = read_odometry(std::io::BufReader::new(ofile), &oshown)?;
        let stamps: Vec<f64> = records.iter().map(|r| r.scan.stamp_s).collect();
        phases_from_odometry(
            &stamps,
            &odometry,
            corners,
            perception,
            &format!("{shown} with {oshown}"),
        )?
    } else {
        records.iter().filter_map(|r| r.phase).collect()
    };
    let records: Vec<LogRecord> = records
        .into_iter()
        .zip(phases)
        .map(|(r, phase)| LogRecord {
            scan: r.scan,
            phase,
        })
        .collect();
    let outcome = map_log(&records, corners, perception, settings)?;
    Ok(LogMap {
        outcome,
        records: records.len(),
        phases: if segment {
            PhaseSource::Segmentation
        } else {
            PhaseSource::Log
        },
        warnings,
    })
}
