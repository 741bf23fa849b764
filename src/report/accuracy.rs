//! Map accuracy against the truth, as in the paper's Section 6: errors of the extremal trees
//! (the two extremal tree lines, pos 0 and pos T-1 of every row, which the paper's horizontal
//! stage estimates) and of all trees.
//!
//! The four surveyed corner trees are fixed in both methods (zero error by construction) and
//! missing (fictitious) sites have no true tree: both are left out of every statistic, which
//! makes the means slightly larger than with the corners included.

use crate::grove::{Grove, TreeId, TreeMap};
use serde::{Deserialize, Serialize};

/// Why accuracy could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// Truth and map have different shapes.
    #[error("the map is {map_rows} x {map_trees} but the truth is {rows} x {trees}")]
    Shape {
        /// Map rows.
        map_rows: usize,
        /// Map trees per row.
        map_trees: usize,
        /// Truth rows.
        rows: usize,
        /// Truth trees per row.
        trees: usize,
    },
    /// A corridor of the true grove is degenerate (its quantities are undefined).
    #[error("true grove, corridor {corridor}: {message}")]
    Truth {
        /// Corridor index.
        corridor: usize,
        /// What is degenerate.
        message: String,
    },
    /// A picture could not be drawn or written.
    #[error("{path}: {message}")]
    Picture {
        /// The file.
        path: String,
        /// What went wrong.
        message: String,
    },
}

/// Summary of a set of position errors, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ErrorStats {
    /// Trees counted.
    pub count: usize,
    /// Mean distance error, metres.
    pub mean_m: f64,
    /// Largest distance error, metres.
    pub max_m: f64,
    /// Root mean square error, metres.
    pub rms_m: f64,
}

impl ErrorStats {
    /// Statistics of the given errors (all zero for an empty set).
    pub fn of(errors: &[f64]) -> Self {
        let count = errors.len();
        if count == 0 {
            return Self {
                count,
                mean_m: 0.0,
                max_m: 0.0,
                rms_m: 0.0,
            };
        }
        let k = count as f64;
        Self {
            count,
            mean_m: errors.iter().sum::<f64>() / k,
            max_m: errors.iter().copied().fold(0.0, f64::max),
            rms_m: (errors.iter().map(|e| e * e).sum::<f64>() / k).sqrt(),
        }
    }
}

/// One tree's error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TreeError {
    /// Grid site.
    pub id: TreeId,
    /// Distance between the estimate and the truth, metres.
    pub error_m: f64,
    /// On an extremal tree line (pos 0 or T-1).
    pub extremal: bool,
}

/// Accuracy of one map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Accuracy {
    /// Extremal trees (pos 0 or T-1), corners excluded.
    pub extremal: ErrorStats,
    /// All trees, corners excluded.
    pub all: ErrorStats,
    /// Every counted tree.
    pub trees: Vec<TreeError>,
}

/// Compare a map with the true grove.
pub fn accuracy(truth: &Grove, map: &TreeMap) -> Result<Accuracy, Error> {
    if truth.rows != map.rows || truth.trees_per_row != map.trees_per_row {
        return Err(Error::Shape {
            map_rows: map.rows,
            map_trees: map.trees_per_row,
            rows: truth.rows,
            trees: truth.trees_per_row,
        });
    }
    let (r, t) = (truth.rows, truth.trees_per_row);
    let corner = |id: TreeId| (id.row == 0 || id.row == r - 1) && (id.pos == 0 || id.pos == t - 1);
    let mut trees = Vec::new();
    for m in &map.trees {
        let Some(tr) = truth.tree(m.id) else { continue };
        if tr.missing || m.fictitious || corner(m.id) {
            continue;
        }
        trees.push(TreeError {
            id: m.id,
            error_m: (m.pos[0] - tr.pos[0]).hypot(m.pos[1] - tr.pos[1]),
            extremal: m.id.pos == 0 || m.id.pos == t - 1,
        });
    }
    let all: Vec<f64> = trees.iter().map(|e| e.error_m).collect();
    let ext: Vec<f64> = trees
        .iter()
        .filter(|e| e.extremal)
        .map(|e| e.error_m)
        .collect();
    Ok(Accuracy {
        extremal: ErrorStats::of(&ext),
        all: ErrorStats::of(&all),
        trees,
    })
}

/// The paper's published figures for one experience, centimetres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PaperFigures {
    /// Which experience.
    pub name: &'static str,
    /// Extremal trees mean / max error (not published for the irregular grove).
    pub extremal_cm: Option<(f64, f64)>,
    /// All trees mean / max error.
    pub all_cm: (f64, f64),
}

/// Section 6.1: 10 x 30 regular grove.
pub const PAPER_REGULAR: PaperFigures = PaperFigures {
    name: "Section 6.1, regular 10 x 30 grove",
    extremal_cm: Some((1.30, 2.61)),
    all_cm: (4.30, 11.67),
};

/// Section 6.2: irregular grove.
pub const PAPER_IRREGULAR: PaperFigures = PaperFigures {
    name: "Section 6.2, irregular grove",
    extremal_cm: None,
    all_cm: (13.76, 33.02),
};

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grove::{MappedTree, Tree};

    #[test]
    fn corners_and_missing_trees_are_not_counted() {
        let mut trees = Vec::new();
        let mut mapped = Vec::new();
        for row in 0..3 {
            for pos in 0..4 {
                let id = TreeId { row, pos };
                let p = [6.0 * row as f64, 4.0 * pos as f64];
                trees.push(Tree {
                    id,
                    pos: p,
                    radius_m: 0.1,
                    missing: id == TreeId { row: 1, pos: 2 },
                });
                mapped.push(MappedTree {
                    id,
                    pos: [p[0] + 0.01 * (row * 4 + pos) as f64, p[1]],
                    cov: None,
                    estimates: 1,
                    fictitious: id == TreeId { row: 1, pos: 2 },
                    flagged: false,
                });
            }
        }
        let g = Grove {
            rows: 3,
            trees_per_row: 4,
            trees,
        };
        let m = TreeMap {
            rows: 3,
            trees_per_row: 4,
            trees: mapped,
        };
        let a = accuracy(&g, &m).unwrap();
        // 12 sites - 4 corners - 1 missing.
        assert_eq!(a.all.count, 7);
        // Extremal non-corner trees: (1, 0) and (1, 3): errors 0.04 and 0.07.
        assert_eq!(a.extremal.count, 2);
        assert!((a.extremal.mean_m - 0.055).abs() < 1e-12);
        assert!((a.extremal.max_m - 0.07).abs() < 1e-12);
        assert!((a.all.max_m - 0.10).abs() < 1e-12);
        let bad = TreeMap {
            rows: 2,
            trees_per_row: 4,
            trees: vec![],
        };
        assert!(accuracy(&g, &bad).is_err());
    }
}
