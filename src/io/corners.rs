//! The corner-trees file of `olivar map --corners C.json`: the grove's shape and its four
//! surveyed corner trees, in WGS84 or in a local metric frame.
//!
//! ```json
//! { "crs": "wgs84", "rows": 10, "trees_per_row": 30,
//!   "first_row_start": [-31.62, -68.54], "first_row_end": [-31.619, -68.54],
//!   "last_row_start": [-31.62, -68.5394], "last_row_end": [-31.619, -68.5394] }
//! ```
//!
//! With `"crs": "wgs84"` each corner is `[lat, lon]` in degrees and the local frame is the
//! tangent plane at `first_row_start`; with `"crs": "local"` each corner is `[east, north]` in
//! metres and no geographic output is possible (GeoJSON is skipped, the CSV has no lat/lon).

use super::geodesy::{LocalFrame, check_latlon};
use super::{CoordinateSite, GisError};
use crate::grove::{Corner, CornerTrees, Point};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Coordinate reference of a corners file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Crs {
    /// `[lat, lon]` degrees on WGS84.
    Wgs84,
    /// `[east, north]` metres in a local metric frame (the default when `crs` is absent).
    #[default]
    Local,
}

/// A field of a corners file that gives the grove's shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ShapeField {
    /// `rows`.
    Rows,
    /// `trees_per_row`.
    TreesPerRow,
}

impl std::fmt::Display for ShapeField {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ShapeField::Rows => "rows",
            ShapeField::TreesPerRow => "trees_per_row",
        })
    }
}

/// Why the corner trees of a corners file are unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CornersError {
    /// Row R-1 lies to the left of row 0.
    #[error(
        "the corners are mirrored: row R-1 lies to the left of row 0 when looking from tree \
         0 to tree T-1 (olivar numbers rows so that corridor 0 has row 0 on its left); \
         exchange first_row_* with last_row_*"
    )]
    Mirrored,
    /// The corners are not in grid order; exchanging one of the `swapped` pairs restores it.
    #[error("the corners are not in grid order{}", swapped_text(swapped))]
    NotInGridOrder {
        /// The pairs whose exchange would put the corners in order (empty: none does).
        swapped: Vec<(Corner, Corner)>,
    },
    /// The file's `rows` or `trees_per_row` disagrees with the measurement set.
    #[error(
        "`{field}` = {file} in the corners file, but the measurement set has {field} = {known} \
         (the corners of another grove?)"
    )]
    ShapeDisagrees {
        /// The field.
        field: ShapeField,
        /// Its value in the file.
        file: usize,
        /// The measurement set's value.
        known: usize,
    },
    /// The file leaves out `rows` or `trees_per_row` and nothing else gives it.
    #[error(
        "`{field}` is missing: the corners file must give the grove's `rows` and `trees_per_row`"
    )]
    ShapeMissing {
        /// The field.
        field: ShapeField,
    },
    /// Fewer than 2 rows or 2 trees per row.
    #[error(
        "the grove needs at least 2 rows of 2 trees (got rows = {rows}, trees_per_row = {trees_per_row})"
    )]
    TooSmall {
        /// Rows R.
        rows: usize,
        /// Trees per row T.
        trees_per_row: usize,
    },
    /// More trees than [`crate::grove::MAX_TREES`].
    #[error(
        "rows = {rows} x trees_per_row = {trees_per_row} exceeds the maximum of {} trees",
        crate::grove::MAX_TREES
    )]
    TooLarge {
        /// Rows R.
        rows: usize,
        /// Trees per row T.
        trees_per_row: usize,
    },
    /// A local corner is not finite or out of range.
    #[error("corner `{corner}` = {value:?} is not a finite local coordinate (metres, |x| < 1e7)")]
    NotFinite {
        /// The corner.
        corner: Corner,
        /// Its coordinates as given.
        value: [f64; 2],
    },
    /// Two corners less than 0.1 m apart.
    #[error("corners `{a}` and `{b}` are only {distance_m:.3} m apart")]
    TooClose {
        /// One corner.
        a: Corner,
        /// The other.
        b: Corner,
        /// Their distance, metres.
        distance_m: f64,
    },
    /// Two corners more than 50 km apart.
    #[error("corners `{a}` and `{b}` are {:.1} km apart: not one grove", distance_m / 1000.0)]
    TooFar {
        /// One corner.
        a: Corner,
        /// The other.
        b: Corner,
        /// Their distance, metres.
        distance_m: f64,
    },
    /// The shape puts neighbouring trees closer than [`MIN_SPACING_M`].
    #[error(
        "{field} = {count} does not fit the corners: the {} are at most {length_m:.2} m long, \
         which puts neighbouring trees {spacing_m:.3} m apart (at least {MIN_SPACING_M} m)",
        match field {
            ShapeField::TreesPerRow => "rows",
            ShapeField::Rows => "tree lines 0 and T-1",
        }
    )]
    TooDense {
        /// The field whose count is too large.
        field: ShapeField,
        /// Its value.
        count: usize,
        /// The longer of the two lines it divides, metres.
        length_m: f64,
        /// The spacing it implies, metres.
        spacing_m: f64,
    },
}

fn swapped_text(swapped: &[(Corner, Corner)]) -> String {
    if swapped.is_empty() {
        " (tree (0,0), (0,T-1), (R-1,0), (R-1,T-1))".to_string()
    } else {
        let pairs: Vec<String> = swapped
            .iter()
            .map(|(a, b)| format!("`{a}` and `{b}`"))
            .collect();
        format!(": {} appear swapped", pairs.join(", or "))
    }
}

/// The file as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CornersFile {
    /// Coordinate reference of the four corners (optional: default `local`).
    #[serde(default)]
    pub crs: Crs,
    /// Number of tree rows R (optional when the grove's shape comes from elsewhere, as in
    /// `olivar adjust`, whose measurement set has it; then it must agree).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rows: Option<usize>,
    /// Trees per row T (optional like `rows`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trees_per_row: Option<usize>,
    /// Tree (0, 0).
    pub first_row_start: [f64; 2],
    /// Tree (0, T-1).
    pub first_row_end: [f64; 2],
    /// Tree (R-1, 0).
    pub last_row_start: [f64; 2],
    /// Tree (R-1, T-1).
    pub last_row_end: [f64; 2],
}

/// Corner trees in the local metric frame, with the geographic frame when known.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Corners {
    /// Number of tree rows R.
    pub rows: usize,
    /// Trees per row T.
    pub trees_per_row: usize,
    /// The corners, local metres.
    pub trees: CornerTrees,
    /// The tangent plane the local frame lives in (None: a purely local frame).
    pub frame: Option<LocalFrame>,
}

/// Smallest tree or row spacing a corners file may imply, metres (vines stand >= 0.5 m apart).
pub const MIN_SPACING_M: f64 = 0.25;

/// The corners must be in grid order: both rows run the same way (tree 0 to T-1), both
/// extremal tree lines run the same way (row 0 to R-1), and row R-1 lies to the *right* of row
/// 0 when driving along a row from tree 0 to tree T-1 (the serpentine's corridor 0 has row 0 on
/// its left: olivar's numbering). Otherwise the pair of corners whose exchange restores the
/// order is named.
fn check_order(pts: &[Point; 4]) -> Result<(), GisError> {
    let v = |a: Point, b: Point| [b[0] - a[0], b[1] - a[1]];
    let dot = |a: Point, b: Point| a[0] * b[0] + a[1] * b[1];
    let cross = |a: Point, b: Point| a[0] * b[1] - a[1] * b[0];
    let ordered = |p: &[Point; 4]| {
        let (u0, u1) = (v(p[0], p[1]), v(p[2], p[3]));
        let (w0, w1) = (v(p[0], p[2]), v(p[1], p[3]));
        dot(u0, u1) > 0.0 && dot(w0, w1) > 0.0 && cross(u0, w0) < 0.0 && cross(u1, w1) < 0.0
    };
    if ordered(pts) {
        return Ok(());
    }
    let (u0, u1) = (v(pts[0], pts[1]), v(pts[2], pts[3]));
    let (w0, w1) = (v(pts[0], pts[2]), v(pts[1], pts[3]));
    if dot(u0, u1) > 0.0 && dot(w0, w1) > 0.0 && cross(u0, w0) > 0.0 && cross(u1, w1) > 0.0 {
        return Err(CornersError::Mirrored.into());
    }
    let mut swapped = Vec::new();
    for (a, &corner_a) in Corner::ALL.iter().enumerate() {
        for (b, &corner_b) in Corner::ALL.iter().enumerate().skip(a + 1) {
            let mut q = *pts;
            q.swap(a, b);
            if ordered(&q) {
                swapped.push((corner_a, corner_b));
            }
        }
    }
    Err(CornersError::NotInGridOrder { swapped }.into())
}

impl CornersFile {
    /// Validate and convert to the local frame; the file must give `rows` and
    /// `trees_per_row`.
    pub fn resolve(&self) -> Result<Corners, GisError> {
        self.resolve_for(None)
    }

    /// Validate and convert to the local frame, for a grove whose shape `(rows,
    /// trees_per_row)` is known from elsewhere (a measurement set): the file may then leave
    /// `rows` and `trees_per_row` out, and where it gives them they must agree.
    pub fn resolve_for(&self, shape: Option<(usize, usize)>) -> Result<Corners, GisError> {
        let pick =
            |field: ShapeField, file: Option<usize>, known: Option<usize>| match (file, known) {
                (Some(file), Some(known)) if file != known => {
                    Err(CornersError::ShapeDisagrees { field, file, known })
                }
                (Some(v), _) | (None, Some(v)) => Ok(v),
                (None, None) => Err(CornersError::ShapeMissing { field }),
            };
        let rows = pick(ShapeField::Rows, self.rows, shape.map(|s| s.0))?;
        let trees_per_row = pick(
            ShapeField::TreesPerRow,
            self.trees_per_row,
            shape.map(|s| s.1),
        )?;
        if rows < 2 || trees_per_row < 2 {
            return Err(CornersError::TooSmall {
                rows,
                trees_per_row,
            }
            .into());
        }
        if crate::grove::grove_size(rows, trees_per_row).is_none() {
            return Err(CornersError::TooLarge {
                rows,
                trees_per_row,
            }
            .into());
        }
        let raw = [
            self.first_row_start,
            self.first_row_end,
            self.last_row_start,
            self.last_row_end,
        ];
        let (pts, frame): ([Point; 4], Option<LocalFrame>) = match self.crs {
            Crs::Wgs84 => {
                for (corner, p) in Corner::ALL.iter().zip(&raw) {
                    check_latlon(CoordinateSite::Corner(*corner), p[0], p[1])?;
                }
                let f = LocalFrame::new(raw[0][0], raw[0][1])?;
                (raw.map(|p| f.to_local(p[0], p[1])), Some(f))
            }
            Crs::Local => {
                for (&corner, &value) in Corner::ALL.iter().zip(&raw) {
                    if !(value[0].is_finite()
                        && value[1].is_finite()
                        && value[0].abs() < 1e7
                        && value[1].abs() < 1e7)
                    {
                        return Err(CornersError::NotFinite { corner, value }.into());
                    }
                }
                (raw, None)
            }
        };
        for a in 0..4 {
            for b in a + 1..4 {
                let distance_m = (pts[a][0] - pts[b][0]).hypot(pts[a][1] - pts[b][1]);
                let (a, b) = (Corner::ALL[a], Corner::ALL[b]);
                if distance_m < 0.1 {
                    return Err(CornersError::TooClose { a, b, distance_m }.into());
                }
                if distance_m > 50_000.0 {
                    return Err(CornersError::TooFar { a, b, distance_m }.into());
                }
            }
        }
        check_order(&pts)?;
        // The shape must fit the corners: no two trees closer than MIN_SPACING_M.
        let d = |a: usize, b: usize| (pts[a][0] - pts[b][0]).hypot(pts[a][1] - pts[b][1]);
        for (field, count, length_m) in [
            (ShapeField::TreesPerRow, trees_per_row, d(0, 1).max(d(2, 3))),
            (ShapeField::Rows, rows, d(0, 2).max(d(1, 3))),
        ] {
            let spacing_m = length_m / (count - 1) as f64;
            if spacing_m < MIN_SPACING_M {
                return Err(CornersError::TooDense {
                    field,
                    count,
                    length_m,
                    spacing_m,
                }
                .into());
            }
        }
        Ok(Corners {
            rows,
            trees_per_row,
            trees: CornerTrees {
                first_row_start: pts[0],
                first_row_end: pts[1],
                last_row_start: pts[2],
                last_row_end: pts[3],
            },
            frame,
        })
    }
}

/// Read and resolve a corners file (`olivar map --corners`): it must give the grove's shape.
pub fn read_corners(path: &Path) -> Result<Corners, GisError> {
    read_corners_for(path, None)
}

/// Read and resolve a corners file for a grove of known shape `(rows, trees_per_row)`
/// (`olivar adjust`, whose measurement set gives it): one reader, the same checks, for both
/// commands. The JSON is read strictly ([`crate::json`]).
pub fn read_corners_for(path: &Path, shape: Option<(usize, usize)>) -> Result<Corners, GisError> {
    let text = std::fs::read_to_string(path).map_err(|e| GisError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    parse_corners(&text, shape).map_err(|e| match e {
        GisError::Parse { message, .. } => GisError::Parse {
            path: path.display().to_string(),
            message,
        },
        other => other,
    })
}

/// Parse and resolve a corners file's text (see [`read_corners_for`]).
pub fn parse_corners(text: &str, shape: Option<(usize, usize)>) -> Result<Corners, GisError> {
    let file: CornersFile = crate::json::from_str(text).map_err(|e| GisError::Parse {
        path: "corners file".into(),
        message: e.to_string(),
    })?;
    file.resolve_for(shape)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(crs: Crs, pts: [[f64; 2]; 4]) -> CornersFile {
        CornersFile {
            crs,
            rows: Some(10),
            trees_per_row: Some(30),
            first_row_start: pts[0],
            first_row_end: pts[1],
            last_row_start: pts[2],
            last_row_end: pts[3],
        }
    }

    #[test]
    fn wgs84_corners_become_local_metres() {
        let f = LocalFrame::new(-31.62, -68.54).unwrap();
        let local = [[0.0, 0.0], [0.0, 116.0], [54.0, 0.0], [54.0, 116.0]];
        let ll = local.map(|p| {
            let (a, b) = f.to_wgs84(p);
            [a, b]
        });
        let c = file(Crs::Wgs84, ll).resolve().unwrap();
        assert!(c.frame.is_some());
        let got = c.trees.last_row_end;
        assert!((got[0] - 54.0).abs() < 1e-6 && (got[1] - 116.0).abs() < 1e-6);
    }

    #[test]
    fn bad_corners_are_named() {
        let pts = [[0.0, 0.0], [0.0, 116.0], [54.0, 0.0], [0.0, 116.05]];
        let e = file(Crs::Local, pts).resolve().unwrap_err().to_string();
        assert!(
            e.contains("first_row_end") && e.contains("last_row_end"),
            "{e}"
        );
        let pts = [[0.0, 0.0], [0.0, 116.0], [54.0, 0.0], [f64::NAN, 1.0]];
        let e = file(Crs::Local, pts).resolve().unwrap_err().to_string();
        assert!(e.contains("last_row_end"), "{e}");
        let pts = [
            [-31.6, -68.5],
            [-31.6, 200.0],
            [-31.5, -68.5],
            [-31.5, -68.4],
        ];
        let e = file(Crs::Wgs84, pts).resolve().unwrap_err().to_string();
        assert!(e.contains("first_row_end"), "{e}");
        let pts = [
            [-31.6, -68.5],
            [-31.6, -67.4],
            [-31.5, -68.5],
            [-31.5, -67.4],
        ];
        let e = file(Crs::Wgs84, pts).resolve().unwrap_err().to_string();
        assert!(e.contains("km apart"), "{e}");
    }
}
