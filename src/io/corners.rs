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

use super::GisError;
use super::geodesy::{LocalFrame, check_latlon};
use crate::grove::{CornerTrees, Point};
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

const NAMES: [&str; 4] = [
    "first_row_start",
    "first_row_end",
    "last_row_start",
    "last_row_end",
];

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
        return Err(GisError::Corners(
            "the corners are mirrored: row R-1 lies to the left of row 0 when looking from tree \
             0 to tree T-1 (olivar numbers rows so that corridor 0 has row 0 on its left); \
             exchange first_row_* with last_row_*"
                .into(),
        ));
    }
    let mut fixes = Vec::new();
    for (a, name_a) in NAMES.iter().enumerate() {
        for (b, name_b) in NAMES.iter().enumerate().skip(a + 1) {
            let mut q = *pts;
            q.swap(a, b);
            if ordered(&q) {
                fixes.push(format!("`{name_a}` and `{name_b}`"));
            }
        }
    }
    let what = if fixes.is_empty() {
        "the corners are not in grid order (tree (0,0), (0,T-1), (R-1,0), (R-1,T-1))".to_string()
    } else {
        format!(
            "the corners are not in grid order: {} appear swapped",
            fixes.join(", or ")
        )
    };
    Err(GisError::Corners(what))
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
        let pick = |name: &str, file: Option<usize>, known: Option<usize>| match (file, known) {
            (Some(f), Some(k)) if f != k => Err(GisError::Corners(format!(
                "`{name}` = {f} in the corners file, but the measurement set has {name} = {k} \
                 (the corners of another grove?)"
            ))),
            (Some(v), _) | (None, Some(v)) => Ok(v),
            (None, None) => Err(GisError::Corners(format!(
                "`{name}` is missing: the corners file must give the grove's `rows` and \
                 `trees_per_row`"
            ))),
        };
        let rows = pick("rows", self.rows, shape.map(|s| s.0))?;
        let trees_per_row = pick("trees_per_row", self.trees_per_row, shape.map(|s| s.1))?;
        if rows < 2 || trees_per_row < 2 {
            return Err(GisError::Corners(format!(
                "the grove needs at least 2 rows of 2 trees (got rows = {rows}, trees_per_row = {trees_per_row})"
            )));
        }
        if crate::grove::grove_size(rows, trees_per_row).is_none() {
            return Err(GisError::Corners(format!(
                "rows = {rows} x trees_per_row = {trees_per_row} exceeds the maximum of {} trees",
                crate::grove::MAX_TREES
            )));
        }
        let raw = [
            self.first_row_start,
            self.first_row_end,
            self.last_row_start,
            self.last_row_end,
        ];
        let (pts, frame): ([Point; 4], Option<LocalFrame>) = match self.crs {
            Crs::Wgs84 => {
                for (name, p) in NAMES.iter().zip(&raw) {
                    check_latlon(name, p[0], p[1])?;
                }
                let f = LocalFrame::new(raw[0][0], raw[0][1])?;
                (raw.map(|p| f.to_local(p[0], p[1])), Some(f))
            }
            Crs::Local => {
                for (name, p) in NAMES.iter().zip(&raw) {
                    if !(p[0].is_finite()
                        && p[1].is_finite()
                        && p[0].abs() < 1e7
                        && p[1].abs() < 1e7)
                    {
                        return Err(GisError::Corners(format!(
                            "corner `{name}` = {p:?} is not a finite local coordinate (metres, |x| < 1e7)"
                        )));
                    }
                }
                (raw, None)
            }
        };
        for a in 0..4 {
            for b in a + 1..4 {
                let d = (pts[a][0] - pts[b][0]).hypot(pts[a][1] - pts[b][1]);
                if d < 0.1 {
                    return Err(GisError::Corners(format!(
                        "corners `{}` and `{}` are only {d:.3} m apart",
                        NAMES[a], NAMES[b]
                    )));
                }
                if d > 50_000.0 {
                    return Err(GisError::Corners(format!(
                        "corners `{}` and `{}` are {:.1} km apart: not one grove",
                        NAMES[a],
                        NAMES[b],
                        d / 1000.0
                    )));
                }
            }
        }
        check_order(&pts)?;
        // The shape must fit the corners: no two trees closer than MIN_SPACING_M.
        let d = |a: usize, b: usize| (pts[a][0] - pts[b][0]).hypot(pts[a][1] - pts[b][1]);
        for (what, count, steps, line) in [
            ("trees_per_row", trees_per_row, d(0, 1).max(d(2, 3)), "rows"),
            ("rows", rows, d(0, 2).max(d(1, 3)), "tree lines 0 and T-1"),
        ] {
            let spacing = steps / (count - 1) as f64;
            if spacing < MIN_SPACING_M {
                return Err(GisError::Corners(format!(
                    "{what} = {count} does not fit the corners: the {line} are at most {steps:.2} m long, \
                     which puts neighbouring trees {spacing:.3} m apart (at least {MIN_SPACING_M} m)"
                )));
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
