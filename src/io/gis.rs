//! Map export for GIS: RFC 7946 GeoJSON (WGS84 lon/lat, 7 decimals = about 1 cm) and CSV.
//!
//! Fictitious trees (sites where a tree is missing) are not exported. Tree ids are
//! `row-pos`, 0-based, as in [`crate::grove::TreeId`]. Error ellipses are 1-sigma (multiply by
//! 2.448 for 95 %); `ellipse_angle_deg` is the major axis' direction counter-clockwise from east.

use super::GisError;
use super::geodesy::LocalFrame;
use crate::grove::{MappedTree, TreeMap};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A 1-sigma error ellipse from a 2 x 2 covariance.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ErrorEllipse {
    /// Semi-major axis, metres.
    pub semi_major_m: f64,
    /// Semi-minor axis, metres.
    pub semi_minor_m: f64,
    /// Major axis direction, radians counter-clockwise from east (x).
    pub angle_rad: f64,
}

impl ErrorEllipse {
    /// The ellipse of a symmetric positive semi-definite covariance (m^2); None if not finite.
    pub fn from_cov(c: [[f64; 2]; 2]) -> Option<Self> {
        let (a, b, d) = (c[0][0], 0.5 * (c[0][1] + c[1][0]), c[1][1]);
        if !(a.is_finite() && b.is_finite() && d.is_finite()) {
            return None;
        }
        let mean = 0.5 * (a + d);
        let r = (0.25 * (a - d).powi(2) + b * b).sqrt();
        let (l1, l2) = (mean + r, (mean - r).max(0.0));
        Some(Self {
            semi_major_m: l1.max(0.0).sqrt(),
            semi_minor_m: l2.sqrt(),
            angle_rad: 0.5 * (2.0 * b).atan2(a - d),
        })
    }
}

/// Round to 7 decimals (GeoJSON coordinates: about 1.1 cm of latitude).
fn round7(x: f64) -> f64 {
    (x * 1e7).round() / 1e7
}

fn tree_id(t: &MappedTree) -> String {
    format!("{}-{}", t.id.row, t.id.pos)
}

fn exported(map: &TreeMap) -> impl Iterator<Item = &MappedTree> {
    map.trees.iter().filter(|t| !t.fictitious)
}

fn sigmas(t: &MappedTree) -> Option<(f64, f64, ErrorEllipse)> {
    let c = t.cov?;
    Some((
        c[0][0].max(0.0).sqrt(),
        c[1][1].max(0.0).sqrt(),
        ErrorEllipse::from_cov(c)?,
    ))
}

/// The map as an RFC 7946 FeatureCollection of points.
pub fn to_geojson(map: &TreeMap, frame: &LocalFrame) -> geojson::FeatureCollection {
    let features = exported(map)
        .map(|t| {
            let (lat, lon) = frame.to_wgs84(t.pos);
            let mut f =
                geojson::Feature::from(geojson::Geometry::new_point([round7(lon), round7(lat)]));
            f.set_property("tree_id", tree_id(t));
            f.set_property("row", t.id.row);
            f.set_property("pos", t.id.pos);
            f.set_property("east_m", (t.pos[0] * 1e4).round() / 1e4);
            f.set_property("north_m", (t.pos[1] * 1e4).round() / 1e4);
            if let Some((se, sn, el)) = sigmas(t) {
                f.set_property("sigma_e_m", se);
                f.set_property("sigma_n_m", sn);
                f.set_property("ellipse_a_m", el.semi_major_m);
                f.set_property("ellipse_b_m", el.semi_minor_m);
                f.set_property("ellipse_angle_deg", el.angle_rad.to_degrees());
            }
            f.set_property("estimates", t.estimates);
            f.set_property("flagged", t.flagged);
            f
        })
        .collect();
    geojson::FeatureCollection {
        bbox: None,
        features,
        foreign_members: None,
    }
}

fn write_err(path: &Path, e: impl std::fmt::Display) -> GisError {
    GisError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Write `map.geojson`.
pub fn write_geojson(path: &Path, map: &TreeMap, frame: &LocalFrame) -> Result<(), GisError> {
    let fc = to_geojson(map, frame);
    let text = serde_json::to_string_pretty(&fc).map_err(|e| write_err(path, e))?;
    std::fs::write(path, text).map_err(|e| write_err(path, e))
}

/// One CSV row.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CsvRow {
    /// `row-pos`, 0-based.
    pub tree_id: String,
    /// Row index.
    pub row: usize,
    /// Position along the row.
    pub pos: usize,
    /// Local east (or x), metres.
    pub east_m: f64,
    /// Local north (or y), metres.
    pub north_m: f64,
    /// WGS84 latitude, degrees (when the frame is geographic).
    pub lat: Option<f64>,
    /// WGS84 longitude, degrees.
    pub lon: Option<f64>,
    /// Standard deviation east, metres.
    pub sigma_e_m: Option<f64>,
    /// Standard deviation north, metres.
    pub sigma_n_m: Option<f64>,
    /// 1-sigma ellipse semi-major axis, metres.
    pub ellipse_a_m: Option<f64>,
    /// 1-sigma ellipse semi-minor axis, metres.
    pub ellipse_b_m: Option<f64>,
    /// Major axis, degrees counter-clockwise from east.
    pub ellipse_angle_deg: Option<f64>,
    /// Position estimates fused.
    pub estimates: usize,
    /// A measurement touching the tree failed the w-test.
    pub flagged: bool,
}

/// The CSV rows of a map.
pub fn csv_rows(map: &TreeMap, frame: Option<&LocalFrame>) -> Vec<CsvRow> {
    exported(map)
        .map(|t| {
            let ll = frame.map(|f| f.to_wgs84(t.pos));
            let s = sigmas(t);
            CsvRow {
                tree_id: tree_id(t),
                row: t.id.row,
                pos: t.id.pos,
                east_m: t.pos[0],
                north_m: t.pos[1],
                lat: ll.map(|l| round7(l.0)),
                lon: ll.map(|l| round7(l.1)),
                sigma_e_m: s.map(|s| s.0),
                sigma_n_m: s.map(|s| s.1),
                ellipse_a_m: s.map(|s| s.2.semi_major_m),
                ellipse_b_m: s.map(|s| s.2.semi_minor_m),
                ellipse_angle_deg: s.map(|s| s.2.angle_rad.to_degrees()),
                estimates: t.estimates,
                flagged: t.flagged,
            }
        })
        .collect()
}

/// Write `map.csv`.
pub fn write_csv(path: &Path, map: &TreeMap, frame: Option<&LocalFrame>) -> Result<(), GisError> {
    let mut w = csv::Writer::from_path(path).map_err(|e| write_err(path, e))?;
    for row in csv_rows(map, frame) {
        w.serialize(row).map_err(|e| write_err(path, e))?;
    }
    w.flush().map_err(|e| write_err(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ellipse_of_rotated_covariance() {
        // Axes 0.02 and 0.01 m, major axis at 30 degrees.
        let (a, b, th) = (0.02f64, 0.01f64, 30f64.to_radians());
        let (s, c) = th.sin_cos();
        let cov = [
            [a * a * c * c + b * b * s * s, (a * a - b * b) * s * c],
            [(a * a - b * b) * s * c, a * a * s * s + b * b * c * c],
        ];
        let e = ErrorEllipse::from_cov(cov).unwrap();
        assert!((e.semi_major_m - a).abs() < 1e-12);
        assert!((e.semi_minor_m - b).abs() < 1e-12);
        assert!((e.angle_rad - th).abs() < 1e-9);
        assert!(ErrorEllipse::from_cov([[f64::NAN, 0.0], [0.0, 1.0]]).is_none());
    }
}
