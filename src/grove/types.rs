//! Core grove types shared by the simulator, perception, adjustment and output.

use serde::{Deserialize, Serialize};

/// A 2-D point in a local metric frame, metres: `[east, north]` (or `[x, y]`).
pub use crate::geometry::Point;

/// A tree's place in the grove: row `0..R`, position along the row `0..T`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TreeId {
    /// Row index, 0-based.
    pub row: usize,
    /// Position along the row, 0-based.
    pub pos: usize,
}

/// A tree of a (true or simulated) grove.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tree {
    /// Where it stands in the grid.
    pub id: TreeId,
    /// Trunk centre, metres.
    pub pos: Point,
    /// Trunk radius, metres.
    pub radius_m: f64,
    /// A missing tree: the grid site is empty (a fictitious tree for the adjustment).
    /// Optional in files (default `false`).
    #[serde(default)]
    pub missing: bool,
}

fn one_sample() -> u32 {
    1
}

/// The largest grove olivar maps: 10^7 grid sites (rows x trees per row; a 1000 x 1000 grove
/// takes minutes and gigabytes, and sizes beyond this only come from mistyped input).
pub const MAX_TREES: usize = 10_000_000;

/// `rows x trees_per_row` when it is at most [`MAX_TREES`] (checked: no overflow).
pub fn grove_size(rows: usize, trees_per_row: usize) -> Option<usize> {
    rows.checked_mul(trees_per_row).filter(|&n| n <= MAX_TREES)
}

/// A grove of `rows x trees_per_row` grid sites (row-major in `trees`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Grove {
    /// Number of tree rows R.
    pub rows: usize,
    /// Number of trees per row T.
    pub trees_per_row: usize,
    /// Row-major: `trees[row * trees_per_row + pos]`.
    pub trees: Vec<Tree>,
}

impl Grove {
    /// The tree at a grid site.
    pub fn tree(&self, id: TreeId) -> Option<&Tree> {
        if id.row < self.rows && id.pos < self.trees_per_row {
            self.trees.get(id.row * self.trees_per_row + id.pos)
        } else {
            None
        }
    }

    /// The four corner trees, as the surveyor gives them.
    pub fn corners(&self) -> Option<CornerTrees> {
        let last_row = self.rows.checked_sub(1)?;
        let last_pos = self.trees_per_row.checked_sub(1)?;
        let at = |row, pos| self.tree(TreeId { row, pos }).map(|t| t.pos);
        Some(CornerTrees {
            first_row_start: at(0, 0)?,
            first_row_end: at(0, last_pos)?,
            last_row_start: at(last_row, 0)?,
            last_row_end: at(last_row, last_pos)?,
        })
    }
}

/// The four surveyed corner trees (the paper's P_{i,1}, P_{f,1}, P_{i,2}, P_{f,2}).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CornerTrees {
    /// Tree (0, 0).
    pub first_row_start: Point,
    /// Tree (0, T-1).
    pub first_row_end: Point,
    /// Tree (R-1, 0).
    pub last_row_start: Point,
    /// Tree (R-1, T-1).
    pub last_row_end: Point,
}

/// One of the four surveyed corner trees, named as in the corners file (serialised
/// `first_row_start`, ...).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Corner {
    /// Tree (0, 0).
    FirstRowStart,
    /// Tree (0, T-1).
    FirstRowEnd,
    /// Tree (R-1, 0).
    LastRowStart,
    /// Tree (R-1, T-1).
    LastRowEnd,
}

impl Corner {
    /// The four corners in the order of [`CornerTrees`]' fields.
    pub const ALL: [Corner; 4] = [
        Corner::FirstRowStart,
        Corner::FirstRowEnd,
        Corner::LastRowStart,
        Corner::LastRowEnd,
    ];

    /// The corners file's field name, e.g. `first_row_start`.
    pub fn name(self) -> &'static str {
        match self {
            Corner::FirstRowStart => "first_row_start",
            Corner::FirstRowEnd => "first_row_end",
            Corner::LastRowStart => "last_row_start",
            Corner::LastRowEnd => "last_row_end",
        }
    }
}

impl std::fmt::Display for Corner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One measured quantity: the mean of `n` samples and its variance (SI units).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Obs {
    /// Mean value (radians or metres).
    pub mean: f64,
    /// Variance used as the weight's inverse (rad^2 or m^2).
    pub var: f64,
    /// Number of samples averaged. Optional in files (default 1: a single sample, whose
    /// variance is the sensor model's).
    #[serde(default = "one_sample")]
    pub n: u32,
}

/// The Fig. 3 quantities of cell `n` of a corridor (quadrilateral p_{n-1} q_{n-1} q_n p_n).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CellObs {
    /// Left turn hp_n - hp_{n-1}.
    pub alpha: Obs,
    /// Right turn hq_n - hq_{n-1}.
    pub beta: Obs,
    /// Interior angle at p_n, from p_{n-1} - p_n to q_n - p_n.
    pub gamma: Obs,
    /// Interior angle at q_n, from p_n - q_n to q_{n-1} - q_n.
    pub vartheta: Obs,
    /// Angle at p_{n-1} from the rung q_{n-1} - p_{n-1} to the diagonal q_n - p_{n-1}.
    pub varsigma: Obs,
    /// Left side |p_n - p_{n-1}|.
    pub d1: Obs,
    /// Right side |q_n - q_{n-1}|.
    pub d2: Obs,
    /// Diagonal |q_n - p_{n-1}|.
    pub delta: Obs,
    /// Top rung ell_n = |q_n - p_n|.
    pub ell: Obs,
}

impl CellObs {
    /// The nine quantities, mutably, in the order alpha, beta, gamma, vartheta, varsigma, d1,
    /// d2, delta, ell.
    pub fn quantities_mut(&mut self) -> [&mut Obs; 9] {
        [
            &mut self.alpha,
            &mut self.beta,
            &mut self.gamma,
            &mut self.vartheta,
            &mut self.varsigma,
            &mut self.d1,
            &mut self.d2,
            &mut self.delta,
            &mut self.ell,
        ]
    }
}

/// The measurements of one corridor: the base rung ell_0 and cells 1..=N.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CorridorObs {
    /// Base rung ell_0 = |q_0 - p_0|.
    pub ell0: Obs,
    /// `cells[n - 1]` is cell n.
    pub cells: Vec<CellObs>,
}

/// Every corridor's measurements for a grove of `rows x trees_per_row` sites.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeasurementSet {
    /// Number of tree rows R.
    pub rows: usize,
    /// Number of trees per row T.
    pub trees_per_row: usize,
    /// `corridors[j]` lies between row j and row j + 1 (R - 1 corridors).
    pub corridors: Vec<CorridorObs>,
    /// Sites where perception inserted a virtual tree (missing trees). They are adjusted like
    /// the others and stay in the [`TreeMap`], marked [`MappedTree::fictitious`]; the map
    /// exports leave them out. Optional in files (default: none).
    #[serde(default)]
    pub fictitious: Vec<TreeId>,
    /// The correlations of measured quantities whose errors are not independent (quantities
    /// of one corridor's pass computed from shared trees, docs/statistics.md). The adjustment
    /// weights every quantity by its own variance alone; the correlations give the expected
    /// `[pvv]` the variance factor is tested against. Optional in files (default: none, every
    /// quantity independent).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub correlations: Vec<Correlation>,
}

/// The correlation coefficient of the errors of two measured quantities of one corridor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Correlation {
    /// Corridor index j.
    pub corridor: usize,
    /// The first quantity: cell index n (0 only for `ell`) and which quantity.
    pub a: (usize, super::global::Quantity),
    /// The second quantity, likewise.
    pub b: (usize, super::global::Quantity),
    /// Their correlation coefficient, in [-1, 1].
    pub rho: f64,
}

/// One tree of the resulting map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MappedTree {
    /// Grid site.
    pub id: TreeId,
    /// Estimated trunk centre, local metric frame.
    pub pos: Point,
    /// Covariance of `pos` (m^2), row-major 2 x 2, when available.
    pub cov: Option<[[f64; 2]; 2]>,
    /// How many position estimates were fused into `pos`.
    pub estimates: usize,
    /// Whether the site is fictitious (a missing tree: listed in
    /// [`MeasurementSet::fictitious`]). Its position is the adjusted virtual tree's, not a
    /// tree's; exports (GeoJSON, GIS CSV, pictures, accuracy) leave it out.
    pub fictitious: bool,
    /// Whether a measurement touching this tree failed the w-test.
    pub flagged: bool,
}

/// A grove map: every grid site's estimate, fictitious (missing) trees included.
///
/// The paper's fusion step removes fictitious trees; this map keeps them, marked
/// [`MappedTree::fictitious`], so that it stays a full row-major grid
/// (`trees[row * trees_per_row + pos]` is site `(row, pos)`, as in [`Grove`]) that can be
/// zipped with the truth or with another method's map. The removal happens at the edges:
/// `io::to_geojson` / `io::csv_rows`, the map pictures and `report::accuracy` skip them
/// (`olivar map`'s outputs, whose `report.json` lists them as `removed_trees`), while
/// `olivar adjust`'s `map_*.json` / `map_*.csv` keep every site with its `fictitious` flag.
/// Filter on `!t.fictitious` for the trees that exist.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TreeMap {
    /// Number of tree rows R.
    pub rows: usize,
    /// Number of trees per row T.
    pub trees_per_row: usize,
    /// Row-major, as in [`Grove`].
    pub trees: Vec<MappedTree>,
}
