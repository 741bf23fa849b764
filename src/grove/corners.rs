//! The surveyed corners checked against the measurements: a gross check along the grove's
//! extremal lines, and the search for a corner that disagrees with the other three.

use super::Error;
use super::adjust::FlaggedMeasurement;
use super::dead_reckoning::{corner_misclosure_spread, dead_reckoning};
use super::types::{Corner, CornerTrees, MeasurementSet, TreeId};
use crate::geometry::{dist, procrustes};
use serde::{Deserialize, Serialize};

/// An extremal line of the grid: one of the two outer rows or the two outer tree lines.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ExtremalLine {
    /// Row 0, from `first_row_start` to `first_row_end`.
    FirstRow,
    /// Row `R - 1`, from `last_row_start` to `last_row_end`.
    LastRow {
        /// Its index, `R - 1`.
        row: usize,
    },
    /// Tree line 0 (every row's first tree), from `first_row_start` to `last_row_start`.
    FirstTreeLine,
    /// Tree line `T - 1` (every row's last tree), from `first_row_end` to `last_row_end`.
    LastTreeLine {
        /// Its index, `T - 1`.
        pos: usize,
    },
}

impl std::fmt::Display for ExtremalLine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::FirstRow => write!(f, "row 0 (first_row_start to first_row_end)"),
            Self::LastRow { row } => write!(f, "row {row} (last_row_start to last_row_end)"),
            Self::FirstTreeLine => write!(f, "tree line 0 (first_row_start to last_row_start)"),
            Self::LastTreeLine { pos } => {
                write!(f, "tree line {pos} (first_row_end to last_row_end)")
            }
        }
    }
}

/// Check the surveyed corners against the scanned grove: the length of each extremal line
/// (rows 0 and R-1, tree lines 0 and T-1) between its two corners against the sum of its
/// measured segments (a gross check, `tolerance` a fraction of the scanned length, plus
/// 1 m); [`Error::CornersOffLine`] names the line (and the corner that disagrees with the
/// other three, [`suspect_corner`], if one does).
pub fn check_corners(
    ms: &MeasurementSet,
    corners: &CornerTrees,
    tolerance: f64,
) -> Result<(), Error> {
    let c = corners;
    let (Some(first), Some(last)) = (ms.corridors.first(), ms.corridors.last()) else {
        return Err(Error::CorridorCount {
            rows: ms.rows,
            expected: ms.rows.saturating_sub(1),
            found: 0,
        });
    };
    let lines = [
        (
            ExtremalLine::FirstRow,
            dist(c.first_row_start, c.first_row_end),
            first.cells.iter().map(|x| x.d1.mean).sum::<f64>(),
        ),
        (
            ExtremalLine::LastRow { row: ms.rows - 1 },
            dist(c.last_row_start, c.last_row_end),
            last.cells.iter().map(|x| x.d2.mean).sum::<f64>(),
        ),
        (
            ExtremalLine::FirstTreeLine,
            dist(c.first_row_start, c.last_row_start),
            ms.corridors.iter().map(|x| x.ell0.mean).sum::<f64>(),
        ),
        (
            ExtremalLine::LastTreeLine {
                pos: ms.trees_per_row - 1,
            },
            dist(c.first_row_end, c.last_row_end),
            ms.corridors
                .iter()
                .filter_map(|x| x.cells.last().map(|l| l.ell.mean))
                .sum::<f64>(),
        ),
    ];
    for (line, surveyed_m, scanned_m) in lines {
        // A bent line is longer than its chord, never shorter.
        let tol = 1.0 + tolerance * scanned_m;
        if !(surveyed_m.is_finite()
            && surveyed_m <= scanned_m + tol
            && surveyed_m >= scanned_m - tol - 0.05 * scanned_m)
        {
            return Err(Error::CornersOffLine {
                line,
                surveyed_m,
                scanned_m,
                suspect: suspect_corner(ms, corners),
            });
        }
    }
    Ok(())
}

/// Above this a-posteriori variance factor of the preferred map, a corner that disagrees with
/// the other three ([`suspect_corner`]) is reported (`pipeline::MapOutcome::suspect_corner`). The
/// corners stay fixed and the map is kept: dead reckoning is only as good as the a-priori
/// variances, and on the traditional-olive preset (seed 2) it put a true corner 9.6 m off
/// while the global map was within 2.6 cm.
pub const SUSPECT_VARIANCE_FACTOR: f64 = 5.0;

/// A corner that disagrees with the measurements while the other three agree.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SuspectCorner {
    /// The corner (serialised `first_row_start`, ...).
    pub corner: Corner,
    /// The evidence, a sentence continuing "corner `name` ...".
    pub evidence: String,
}

impl std::fmt::Display for SuspectCorner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "corner `{}` {}: check its survey",
            self.corner, self.evidence
        )
    }
}

/// The corner whose quarter of the grid (rows and positions nearer to it than to the other
/// end) holds most of the trees touched by the measurements that fail the adjustment's
/// w-tests against the a-posteriori variance (`|w| > w_critical sqrt(max(1, vf))`, as data
/// snooping tests): at least 3 and more than twice any other corner's. A surveyed corner held
/// fixed in the wrong place bends the grid around it, so the worst measurements gather there
/// (a corner 3 m off a 4 x 16 grove failed 365 of its 408 plain w-tests, all over the grove;
/// of the ten beyond the a-posteriori threshold, nine lie along its row's far half).
pub fn suspect_from_flags(
    rows: usize,
    trees_per_row: usize,
    flagged: &[FlaggedMeasurement],
    w_critical: f64,
    variance_factor: f64,
) -> Option<SuspectCorner> {
    let critical = w_critical * variance_factor.max(1.0).sqrt();
    let (r, t) = (rows, trees_per_row);
    let mut touched: Vec<TreeId> = flagged
        .iter()
        .filter(|f| f.w.abs() > critical)
        .flat_map(|f| f.trees.iter().copied())
        .collect();
    touched.sort();
    touched.dedup();
    let mut counts = [0usize; 4];
    for id in &touched {
        let far_row = 2 * id.row + 1 > r;
        let far_pos = 2 * id.pos + 1 > t;
        let k = usize::from(far_row) * 2 + usize::from(far_pos);
        let centre = 2 * id.row + 1 == r || 2 * id.pos + 1 == t;
        if !centre {
            counts[k] += 1;
        }
    }
    let total = touched.len();
    let (best, &n) = counts.iter().enumerate().max_by_key(|(_, c)| **c)?;
    let second = counts
        .iter()
        .enumerate()
        .filter(|(k, _)| *k != best)
        .map(|(_, c)| *c)
        .max()
        .unwrap_or(0);
    (n >= 3 && n > 2 * second).then(|| SuspectCorner {
        corner: Corner::ALL[best],
        evidence: format!(
            "is suspect: {n} of the {total} trees touched by the measurements worst failing \
             the adjustment's w-tests are in its quarter of the grove (variance factor \
             {variance_factor:.1})"
        ),
    })
}

/// Leave-one-out test of the corners against dead reckoning: the dead-reckoned grid is fitted
/// (rigid motion, least squares) to three surveyed corners and the fourth's distance from its
/// fitted position is its misclosure. A corner is suspect when its misclosure exceeds
/// `0.5 m + 5 s` (`s` the misclosure's spread propagated from the measurement variances,
/// [`corner_misclosure_spread`]) while the other three fit within that
/// tolerance. On long rows of small cells dead reckoning drifts by metres and `s` with it, so
/// a displaced corner there is caught only by the adjustment's variance factor.
pub fn suspect_corner(ms: &MeasurementSet, corners: &CornerTrees) -> Option<SuspectCorner> {
    let (r, t) = (ms.rows, ms.trees_per_row);
    let c = corners;
    let surveyed = [
        c.first_row_start,
        c.first_row_end,
        c.last_row_start,
        c.last_row_end,
    ];
    let dr = dead_reckoning(ms, c);
    let at = |i: usize| dr.get(i).copied();
    let reckoned = [at(0)?, at(t - 1)?, at((r - 1) * t)?, at(r * t - 1)?];
    if reckoned.iter().flatten().any(|x| !x.is_finite()) {
        return None;
    }
    let spread = corner_misclosure_spread(ms, c, 16);
    let tolerance_m = 0.5 + 5.0 * spread;
    let mut worst: Option<SuspectCorner> = None;
    let mut margin = f64::NEG_INFINITY;
    for (k, &corner) in Corner::ALL.iter().enumerate() {
        let others: Vec<usize> = (0..4).filter(|&i| i != k).collect();
        let pairs: Vec<_> = others.iter().map(|&i| (reckoned[i], surveyed[i])).collect();
        let Some(fit) = procrustes(&pairs) else {
            continue;
        };
        let miss = |i: usize| dist(fit.apply(reckoned[i]), surveyed[i]);
        let others_m = others.iter().map(|&i| miss(i)).fold(0.0, f64::max);
        let misclosure_m = miss(k);
        if misclosure_m > tolerance_m && others_m <= tolerance_m && misclosure_m - others_m > margin
        {
            worst = Some(SuspectCorner {
                corner,
                evidence: format!(
                    "is {misclosure_m:.2} m from where the measurements and the other three \
                     corners put it (they agree within {others_m:.2} m; allowed {tolerance_m:.2} m)"
                ),
            });
            margin = misclosure_m - others_m;
        }
    }
    worst
}
