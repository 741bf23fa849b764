//! The crate-level error: every module's error in one enum, so that `?` works across modules
//! (a function that reads a scan log, measures it and adjusts the grove can return
//! `Result<_, olivar::Error>`).
//!
//! Each variant wraps one module's error unchanged (its message is the module error's); match
//! on the variant, then on the module error, to get the typed data.

use crate::{engine, grove, io, lang, model, perception, pipeline, report, sim};

/// Any error olivar's library returns.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The engine ([`engine::Error`]).
    #[error(transparent)]
    Engine(#[from] engine::Error),
    /// The model language ([`lang::Error`]).
    #[error(transparent)]
    Lang(#[from] lang::Error),
    /// Instantiating a model ([`model::Error`]).
    #[error(transparent)]
    Model(#[from] model::Error),
    /// The grove adjustment ([`grove::Error`]).
    #[error(transparent)]
    Grove(#[from] grove::Error),
    /// A corridor's quantities from tree positions ([`grove::CorridorGeometryError`]).
    #[error(transparent)]
    CorridorGeometry(#[from] grove::CorridorGeometryError),
    /// The reduced 4N+1 solver ([`grove::reduced::Error`]).
    #[error(transparent)]
    Reduced(#[from] grove::reduced::Error),
    /// Perception ([`perception::Error`]).
    #[error(transparent)]
    Perception(#[from] perception::Error),
    /// Segmenting a run into phases ([`perception::SegmentError`]).
    #[error(transparent)]
    Segment(#[from] perception::SegmentError),
    /// Measurement ([`perception::MeasureError`]).
    #[error(transparent)]
    Measure(#[from] perception::MeasureError),
    /// The simulator ([`sim::Error`]).
    #[error(transparent)]
    Sim(#[from] sim::Error),
    /// GIS and corners files ([`io::GisError`]).
    #[error(transparent)]
    Gis(#[from] io::GisError),
    /// Scan logs ([`io::scan_log::Error`]).
    #[error(transparent)]
    ScanLog(#[from] io::scan_log::Error),
    /// Odometry files ([`io::odometry::Error`]).
    #[error(transparent)]
    Odometry(#[from] io::odometry::Error),
    /// ROS 2 bags ([`io::bag::Error`]).
    #[error(transparent)]
    Bag(#[from] io::bag::Error),
    /// Matrix Market files ([`io::mtx::MtxError`]).
    #[error(transparent)]
    Mtx(#[from] io::mtx::MtxError),
    /// Accuracy and pictures ([`report::Error`]).
    #[error(transparent)]
    Report(#[from] report::Error),
    /// The main job ([`pipeline::Error`]).
    #[error(transparent)]
    Pipeline(#[from] pipeline::Error),
}

#[cfg(test)]
mod tests {
    use super::Error;
    use crate::grove::{self, CornerTrees, MeasurementSet};
    use crate::perception::{MeasureError, MeasureSettings};

    /// Two modules' fallible steps in one function, joined by `?`.
    fn measure_then_check(gate_fraction: f64, ms: &MeasurementSet) -> Result<(), Error> {
        MeasureSettings {
            gate_fraction,
            ..MeasureSettings::default()
        }
        .validate()?;
        let corners = CornerTrees {
            first_row_start: [0.0, 0.0],
            first_row_end: [0.0, 4.0],
            last_row_start: [6.0, 0.0],
            last_row_end: [6.0, 4.0],
        };
        grove::check_corners(ms, &corners, 0.05)?;
        Ok(())
    }

    #[test]
    fn question_mark_lifts_each_module_error_with_its_data() {
        let empty = MeasurementSet {
            rows: 2,
            trees_per_row: 2,
            corridors: Vec::new(),
            fictitious: Vec::new(),
            correlations: Vec::new(),
        };
        match measure_then_check(0.9, &empty) {
            Err(Error::Measure(MeasureError::Setting { name, value, .. })) => {
                assert_eq!((name, value), ("gate_fraction", 0.9));
            }
            other => panic!("expected the measurement setting error, got {other:?}"),
        }
        match measure_then_check(0.35, &empty) {
            Err(e @ Error::Grove(grove::Error::CorridorCount { found: 0, .. })) => {
                assert!(e.to_string().contains("has 1 corridors"), "{e}");
            }
            other => panic!("expected the grove's corridor count, got {other:?}"),
        }
    }
}
