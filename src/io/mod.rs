//! File formats: scan logs, odometry, ROS 2 bags, GeoJSON, CSV, Matrix Market.

pub mod bag;
mod corners;
mod geodesy;
mod gis;
pub mod mtx;
pub mod odometry;
pub mod scan_log;

pub use corners::{
    Corners, CornersError, CornersFile, Crs, MIN_SPACING_M, ShapeField, parse_corners,
    read_corners, read_corners_for,
};
pub use geodesy::LocalFrame;
pub use gis::{CsvRow, csv_rows, ellipse, to_geojson, write_csv, write_geojson};

/// Where a WGS84 coordinate was given.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CoordinateSite {
    /// The origin of a local tangent plane.
    FrameOrigin,
    /// A corner of a corners file.
    Corner(crate::grove::Corner),
}

impl std::fmt::Display for CoordinateSite {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CoordinateSite::FrameOrigin => f.write_str("frame origin"),
            CoordinateSite::Corner(c) => write!(f, "{c}"),
        }
    }
}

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
    /// A latitude/longitude pair is out of range.
    #[error(
        "{site}: ({lat_deg}, {lon_deg}) is not a WGS84 latitude/longitude in degrees (|lat| <= 90, |lon| <= 180)"
    )]
    Coordinate {
        /// Where it was given.
        site: CoordinateSite,
        /// Latitude as given, degrees.
        lat_deg: f64,
        /// Longitude as given, degrees.
        lon_deg: f64,
    },
    /// A tangent plane's origin too near a pole.
    #[error("frame origin: latitude {lat_deg} must be within +-89 degrees for a tangent plane")]
    PolarOrigin {
        /// Latitude as given, degrees.
        lat_deg: f64,
    },
    /// The corner trees are unusable.
    #[error("corner trees: {0}")]
    Corners(#[from] CornersError),
}
