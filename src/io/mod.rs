//! File formats: scan logs, odometry, ROS 2 bags, GeoJSON, CSV, Matrix Market.

pub mod bag;
mod corners;
mod geodesy;
mod gis;
pub mod mtx;
pub mod odometry;
pub mod scan_log;

pub use corners::{
    Corners, CornersFile, Crs, MIN_SPACING_M, parse_corners, read_corners, read_corners_for,
};
pub use geodesy::LocalFrame;
pub use gis::{CsvRow, csv_rows, ellipse, to_geojson, write_csv, write_geojson};

/// Errors of the map's input and output files (corners, GeoJSON, CSV).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GisError {
    /// A file could not be read or written.
    #[error("{path}: {message}")]
    Io {
        /// The file.
        path: String,
        /// What the system said.
        message: String,
    },
    /// A file is not valid JSON of the expected shape.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// What the parser said (with line and column).
        message: String,
    },
    /// A coordinate is out of range.
    #[error("{what}: {detail}")]
    Coordinate {
        /// Which coordinate.
        what: String,
        /// What is wrong.
        detail: String,
    },
    /// The corner trees are unusable.
    #[error("corner trees: {0}")]
    Corners(String),
}
