//! Seeded grove generator: regular or irregular grids, missing trees, trunk radii, row
//! curvature and skew, with presets for the paper's experiments and common layouts.

use super::Error;
use crate::grove::{Grove, Tree, TreeId};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// Named grove layouts: the paper's two experiences and common olive and vine plantings
/// (spacings and trunk sizes as listed in docs/simulator.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum GrovePreset {
    /// The paper's first experience: 10 rows x 30 trees, regular 6 m x 4 m grid.
    PaperRegular,
    /// The paper's second experience: the same grid, each tree displaced by sigma = 0.3 m.
    PaperIrregular,
    /// Traditional olive: 10 x 10 trees on a 10 m x 10 m grid, thick trunks, a few missing.
    TraditionalOlive,
    /// Intensive olive: 12 rows x 40 trees, 7.5 m x 5 m.
    IntensiveOlive,
    /// Super-intensive hedgerow olive: 12 rows x 100 trees, 4 m x 1.5 m, thin trunks.
    SuperIntensive,
    /// Vineyard: 12 rows x 100 vines, 2.5 m x 1.2 m, very thin trunks.
    Vineyard,
}

impl GrovePreset {
    /// Every preset, in CLI order.
    pub const ALL: [GrovePreset; 6] = [
        GrovePreset::PaperRegular,
        GrovePreset::PaperIrregular,
        GrovePreset::TraditionalOlive,
        GrovePreset::IntensiveOlive,
        GrovePreset::SuperIntensive,
        GrovePreset::Vineyard,
    ];

    /// The preset's CLI name (`paper-regular`, ...).
    pub fn name(self) -> &'static str {
        match self {
            GrovePreset::PaperRegular => "paper-regular",
            GrovePreset::PaperIrregular => "paper-irregular",
            GrovePreset::TraditionalOlive => "traditional-olive",
            GrovePreset::IntensiveOlive => "intensive-olive",
            GrovePreset::SuperIntensive => "super-intensive",
            GrovePreset::Vineyard => "vineyard",
        }
    }

    /// Look a preset up by its CLI name.
    pub fn from_name(name: &str) -> Option<GrovePreset> {
        GrovePreset::ALL.into_iter().find(|p| p.name() == name)
    }

    /// The generator specification of the preset.
    pub fn spec(self) -> GroveSpec {
        let base = GroveSpec::default();
        match self {
            GrovePreset::PaperRegular => base,
            GrovePreset::PaperIrregular => GroveSpec {
                position_sigma_m: 0.3,
                ..base
            },
            GrovePreset::TraditionalOlive => GroveSpec {
                rows: 10,
                trees_per_row: 10,
                row_spacing_m: 10.0,
                tree_spacing_m: 10.0,
                position_sigma_m: 0.2,
                trunk_radius_m: 0.2,
                trunk_radius_sigma_m: 0.04,
                missing_fraction: 0.03,
                ..base
            },
            GrovePreset::IntensiveOlive => GroveSpec {
                rows: 12,
                trees_per_row: 40,
                row_spacing_m: 7.5,
                tree_spacing_m: 5.0,
                position_sigma_m: 0.1,
                trunk_radius_m: 0.12,
                trunk_radius_sigma_m: 0.03,
                missing_fraction: 0.02,
                ..base
            },
            GrovePreset::SuperIntensive => GroveSpec {
                rows: 12,
                trees_per_row: 100,
                row_spacing_m: 4.0,
                tree_spacing_m: 1.5,
                position_sigma_m: 0.05,
                trunk_radius_m: 0.06,
                trunk_radius_sigma_m: 0.015,
                missing_fraction: 0.02,
                ..base
            },
            GrovePreset::Vineyard => GroveSpec {
                rows: 12,
                trees_per_row: 100,
                row_spacing_m: 2.5,
                tree_spacing_m: 1.2,
                position_sigma_m: 0.03,
                trunk_radius_m: 0.04,
                trunk_radius_sigma_m: 0.01,
                missing_fraction: 0.02,
                ..base
            },
        }
    }
}

/// How to generate a grove. Row `j` runs along +y at x = j * row_spacing; tree `n` of a row
/// stands at y = n * tree_spacing (before skew, curvature and displacement).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroveSpec {
    /// Number of rows R (>= 2). Default 10.
    pub rows: usize,
    /// Trees per row T (>= 2). Default 30.
    pub trees_per_row: usize,
    /// Distance between rows, metres. Default 6.
    pub row_spacing_m: f64,
    /// Distance between trees along a row, metres. Default 4.
    pub tree_spacing_m: f64,
    /// Standard deviation of each tree's random displacement (per axis), metres. Default 0.
    pub position_sigma_m: f64,
    /// Mean trunk radius, metres. Default 0.15.
    pub trunk_radius_m: f64,
    /// Standard deviation of trunk radii (clamped to +-50 % of the mean), metres. Default 0.02.
    pub trunk_radius_sigma_m: f64,
    /// Probability that a non-corner site is empty. Default 0.
    pub missing_fraction: f64,
    /// Sites forced empty (corner trees are never missing). Default none.
    pub missing: Vec<TreeId>,
    /// Sideways bow of every row at its middle (a sine over the row), metres. Default 0.
    pub row_bow_m: f64,
    /// Skew of the rows against the rungs (a parallelogram grid), radians. Default 0.
    pub skew_rad: f64,
}

impl Default for GroveSpec {
    fn default() -> Self {
        GroveSpec {
            rows: 10,
            trees_per_row: 30,
            row_spacing_m: 6.0,
            tree_spacing_m: 4.0,
            position_sigma_m: 0.0,
            trunk_radius_m: 0.15,
            trunk_radius_sigma_m: 0.02,
            missing_fraction: 0.0,
            missing: Vec::new(),
            row_bow_m: 0.0,
            skew_rad: 0.0,
        }
    }
}

fn bad(what: &'static str, why: String) -> Error {
    Error::InvalidGrove { what, why }
}

impl GroveSpec {
    /// Check that the grove is possible (trunks fit between neighbours, counts >= 2).
    pub fn validate(&self) -> Result<(), Error> {
        if self.rows < 2 {
            return Err(bad(
                "rows",
                format!("{} rows: a grove needs at least 2", self.rows),
            ));
        }
        if self.trees_per_row < 2 {
            return Err(bad(
                "trees_per_row",
                format!(
                    "{} trees per row: at least 2 are needed",
                    self.trees_per_row
                ),
            ));
        }
        if crate::grove::grove_size(self.rows, self.trees_per_row).is_none() {
            return Err(bad(
                "rows",
                format!(
                    "{} rows x {} trees per row exceeds the maximum of {} trees",
                    self.rows,
                    self.trees_per_row,
                    crate::grove::MAX_TREES
                ),
            ));
        }
        let finite_pos = |v: f64| v.is_finite() && v > 0.0;
        if !finite_pos(self.trunk_radius_m) {
            return Err(bad(
                "trunk_radius_m",
                format!("{} m: must be positive", self.trunk_radius_m),
            ));
        }
        if !(self.trunk_radius_sigma_m.is_finite() && self.trunk_radius_sigma_m >= 0.0) {
            return Err(bad(
                "trunk_radius_sigma_m",
                format!("{}: must be >= 0", self.trunk_radius_sigma_m),
            ));
        }
        let max_diameter = 3.0 * self.trunk_radius_m;
        for (what, v) in [
            ("row_spacing_m", self.row_spacing_m),
            ("tree_spacing_m", self.tree_spacing_m),
        ] {
            if !finite_pos(v) || v <= max_diameter + 6.0 * self.position_sigma_m {
                return Err(bad(
                    what,
                    format!(
                        "{v} m is not larger than the largest trunk diameter ({max_diameter} m) \
                         plus the displacement spread: trunks would overlap"
                    ),
                ));
            }
        }
        if !(self.position_sigma_m.is_finite() && self.position_sigma_m >= 0.0) {
            return Err(bad(
                "position_sigma_m",
                format!("{}: must be >= 0", self.position_sigma_m),
            ));
        }
        if !(0.0..1.0).contains(&self.missing_fraction) {
            return Err(bad(
                "missing_fraction",
                format!("{}: must be in [0, 1)", self.missing_fraction),
            ));
        }
        if !self.row_bow_m.is_finite() || self.row_bow_m.abs() > 0.25 * self.row_spacing_m {
            return Err(bad(
                "row_bow_m",
                format!("{} m: at most a quarter of the row spacing", self.row_bow_m),
            ));
        }
        if !self.skew_rad.is_finite() || self.skew_rad.abs() > 0.5 {
            return Err(bad(
                "skew_rad",
                format!("{} rad: at most 0.5 rad", self.skew_rad),
            ));
        }
        if let Some(id) = self
            .missing
            .iter()
            .find(|id| id.row >= self.rows || id.pos >= self.trees_per_row)
        {
            return Err(bad(
                "missing",
                format!(
                    "site (row {}, pos {}) lies outside the {} x {} grid",
                    id.row, id.pos, self.rows, self.trees_per_row
                ),
            ));
        }
        Ok(())
    }
}

/// Generate a grove from `spec`, reproducibly from `seed`.
pub fn generate_grove(spec: &GroveSpec, seed: u64) -> Result<Grove, Error> {
    spec.validate()?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (rows, t) = (spec.rows, spec.trees_per_row);
    let mut trees = Vec::with_capacity(rows * t);
    let along = [spec.skew_rad.sin(), spec.skew_rad.cos()];
    for row in 0..rows {
        for pos in 0..t {
            let id = TreeId { row, pos };
            let corner = (row == 0 || row == rows - 1) && (pos == 0 || pos == t - 1);
            let s = pos as f64 * spec.tree_spacing_m;
            let bow = spec.row_bow_m * (std::f64::consts::PI * pos as f64 / (t - 1) as f64).sin();
            let zx: f64 = StandardNormal.sample(&mut rng);
            let zy: f64 = StandardNormal.sample(&mut rng);
            let zr: f64 = StandardNormal.sample(&mut rng);
            let u: f64 = rng.random();
            let x =
                row as f64 * spec.row_spacing_m + s * along[0] + bow + spec.position_sigma_m * zx;
            let y = s * along[1] + spec.position_sigma_m * zy;
            let r = (spec.trunk_radius_m + spec.trunk_radius_sigma_m * zr)
                .clamp(0.5 * spec.trunk_radius_m, 1.5 * spec.trunk_radius_m);
            let missing = !corner && (u < spec.missing_fraction || spec.missing.contains(&id));
            trees.push(Tree {
                id,
                pos: [x, y],
                radius_m: r,
                missing,
            });
        }
    }
    Ok(Grove {
        rows,
        trees_per_row: t,
        trees,
    })
}

/// Check a grove read from a file: shape, ids in row-major order, finite positions, positive
/// radii, coordinates within [`MAX_COORDINATE_M`], radii within [`MAX_TRUNK_RADIUS_M`], and no
/// two present trunks overlapping anywhere in the grove.
pub fn validate_grove(grove: &Grove) -> Result<(), Error> {
    if grove.rows < 2 || grove.trees_per_row < 2 {
        return Err(bad(
            "rows",
            format!(
                "{} x {}: a grove needs at least 2 rows of 2 trees",
                grove.rows, grove.trees_per_row
            ),
        ));
    }
    if crate::grove::grove_size(grove.rows, grove.trees_per_row).is_none() {
        return Err(bad(
            "rows",
            format!(
                "{} x {} exceeds the maximum of {} trees",
                grove.rows,
                grove.trees_per_row,
                crate::grove::MAX_TREES
            ),
        ));
    }
    if grove.trees.len() != grove.rows * grove.trees_per_row {
        return Err(bad(
            "trees",
            format!(
                "{} trees listed for a {} x {} grid",
                grove.trees.len(),
                grove.rows,
                grove.trees_per_row
            ),
        ));
    }
    for (i, tree) in grove.trees.iter().enumerate() {
        let want = TreeId {
            row: i / grove.trees_per_row,
            pos: i % grove.trees_per_row,
        };
        if tree.id != want {
            return Err(bad(
                "trees",
                format!(
                    "entry {i} has id (row {}, pos {}), expected (row {}, pos {}) (row-major)",
                    tree.id.row, tree.id.pos, want.row, want.pos
                ),
            ));
        }
        if !tree.pos.iter().all(|v| v.is_finite()) {
            return Err(bad(
                "trees",
                format!(
                    "tree (row {}, pos {}) has a non-finite position",
                    want.row, want.pos
                ),
            ));
        }
        if !tree.pos.iter().all(|v| v.abs() <= MAX_COORDINATE_M) {
            return Err(bad(
                "trees",
                format!(
                    "tree (row {}, pos {}) is at ({}, {}) m: coordinates are metres in the \
                     grove's local frame and must lie within +-{MAX_COORDINATE_M:e} m \
                     (check the units, or subtract a local origin)",
                    want.row, want.pos, tree.pos[0], tree.pos[1]
                ),
            ));
        }
        if !(tree.missing
            || tree.radius_m.is_finite()
                && tree.radius_m > 0.0
                && tree.radius_m <= MAX_TRUNK_RADIUS_M)
        {
            return Err(bad(
                "trees",
                format!(
                    "tree (row {}, pos {}) has radius {} m: a present trunk's radius must be \
                     in (0, {MAX_TRUNK_RADIUS_M}] m",
                    want.row, want.pos, tree.radius_m
                ),
            ));
        }
    }
    if grove.trees.iter().all(|t| t.missing) {
        return Err(bad(
            "trees",
            format!(
                "every one of the {} trees is marked missing: there is nothing to scan (check \
                 the `missing` flags)",
                grove.trees.len()
            ),
        ));
    }
    check_overlaps(&grove.trees)
}

/// Largest coordinate magnitude accepted in a grove file, metres (1000 km: a local frame
/// spans one grove, and the simulator's spatial grid is sized from the extent).
pub const MAX_COORDINATE_M: f64 = 1.0e6;

/// Largest trunk radius accepted in a grove file, metres.
pub const MAX_TRUNK_RADIUS_M: f64 = 5.0;

/// Every pair of present trunks is compared (an R*-tree of their bounding boxes finds the
/// candidates), not only grid neighbours: a tree misplaced into another row still overlaps.
fn check_overlaps(trees: &[Tree]) -> Result<(), Error> {
    use rstar::primitives::{GeomWithData, Rectangle};
    use rstar::{AABB, RTree};
    let boxes: Vec<GeomWithData<Rectangle<[f64; 2]>, usize>> = trees
        .iter()
        .enumerate()
        .filter(|(_, t)| !t.missing)
        .map(|(i, t)| {
            let r = t.radius_m;
            GeomWithData::new(
                Rectangle::from_corners([t.pos[0] - r, t.pos[1] - r], [t.pos[0] + r, t.pos[1] + r]),
                i,
            )
        })
        .collect();
    let tree = RTree::bulk_load(boxes);
    for (i, a) in trees.iter().enumerate().filter(|(_, t)| !t.missing) {
        let r = a.radius_m;
        let env = AABB::from_corners([a.pos[0] - r, a.pos[1] - r], [a.pos[0] + r, a.pos[1] + r]);
        for hit in tree.locate_in_envelope_intersecting(env) {
            let j = hit.data;
            if j <= i {
                continue;
            }
            let b = &trees[j];
            let d = (a.pos[0] - b.pos[0]).hypot(a.pos[1] - b.pos[1]);
            if d <= a.radius_m + b.radius_m {
                return Err(bad(
                    "trees",
                    format!(
                        "trunks (row {}, pos {}) and (row {}, pos {}) overlap: centres {d:.3} m \
                         apart, radii {} and {} m (two trees at one place, or spacing smaller \
                         than the trunks)",
                        a.id.row, a.id.pos, b.id.row, b.id.pos, a.radius_m, b.radius_m
                    ),
                ));
            }
        }
    }
    Ok(())
}
