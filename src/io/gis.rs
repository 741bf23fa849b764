//! Map export for GIS: RFC 7946 GeoJSON (WGS84 lon/lat, 7 decimals = about 1 cm) and CSV.
//!
//! Fictitious trees (sites where a tree is missing) are not exported. Tree ids are
//! `row-pos`, 0-based, as in [`crate::grove::TreeId`]. Error ellipses are 1-sigma (multiply by
//! 2.448 for 95 %); `ellipse_angle_deg` is the major axis' direction counter-clockwise from east.

use super::GisError;
use super::geodesy::LocalFrame;
use crate::grove::{ErrorEllipse, MappedTree, TreeMap, error_ellipse};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The 1-sigma ellipse of a covariance, None when it is not finite.
pub fn ellipse(c: [[f64; 2]; 2]) -> Option<ErrorEllipse> {
    c.iter()
        .flatten()
        .all(|x| x.is_finite())
        .then(|| error_ellipse(c))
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
        ellipse(c)?,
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
                f.set_property("ellipse_angle_deg", el.orientation_rad.to_degrees());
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
                ellipse_angle_deg: s.map(|s| s.2.orientation_rad.to_degrees()),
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
    use crate::grove::TreeId;

    #[test]
    fn fictitious_trees_are_not_exported_and_coordinates_have_7_decimals() {
        let t = |pos, fictitious| MappedTree {
            id: TreeId { row: 0, pos },
            pos: [1.0 + pos as f64, 2.0],
            cov: Some([[4e-4, 0.0], [0.0, 1e-4]]),
            estimates: 1,
            fictitious,
            flagged: false,
        };
        let map = TreeMap {
            rows: 1,
            trees_per_row: 2,
            trees: vec![t(0, false), t(1, true)],
        };
        let frame = LocalFrame::new(-31.62, -68.54).unwrap();
        let rows = csv_rows(&map, Some(&frame));
        assert_eq!(rows.len(), 1);
        assert_eq!(rows[0].tree_id, "0-0");
        assert!((rows[0].ellipse_a_m.unwrap() - 0.02).abs() < 1e-12);
        assert!((rows[0].ellipse_angle_deg.unwrap()).abs() < 1e-9);
        let fc = to_geojson(&map, &frame);
        assert_eq!(fc.features.len(), 1);
        let text = serde_json::to_string(&fc).unwrap();
        let lon = text
            .split("\"coordinates\":[")
            .nth(1)
            .unwrap()
            .split(',')
            .next()
            .unwrap();
        assert!(lon.split('.').nth(1).unwrap().len() <= 7, "{lon}");
        assert!(ellipse([[f64::NAN, 0.0], [0.0, 1.0]]).is_none());
    }
}
