//! The whole-grove (global) adjustment: one sparse problem over every cell's measurements.
//!
//! Every grid site's position `(x, y)` is a free unknown except the four surveyed corners,
//! which are fixed. Every measured quantity `z` of every cell becomes a measured variable with
//! one constraint `z_hat - f(tree positions) = 0`, where `f` is its definition from design.md
//! section 5 (turns, interior angles, sides, rungs, diagonals). Angle residuals are wrapped to
//! `(-pi, pi]` on the real part only, so the derivative is unaffected.
//!
//! Each block reads one measurement and at most three trees, so the constraint Jacobian has at
//! most 7 nonzeros per row and the KKT matrix has the sparsity of the 2-D grid: a
//! fill-reducing ordering keeps the factor near `O(n log n)`.
//!
//! Redundancy: `9N + 1` quantities per corridor (`N = T - 1`), `2 (R T - 4)` unknowns.

use super::Error;
use super::types::{CornerTrees, MeasurementSet, Obs, Point, TreeId};
use crate::engine::{Problem, Settings, Solution, VarId, func};

/// Which Fig. 3 quantity a measurement is (serialized by its [`Quantity::name`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Quantity {
    /// Left turn alpha_n.
    Alpha,
    /// Right turn beta_n.
    Beta,
    /// Interior angle gamma_n at p_n.
    Gamma,
    /// Interior angle vartheta_n at q_n.
    Vartheta,
    /// Diagonal angle varsigma_n at p_{n-1}.
    Varsigma,
    /// Left side d1_n.
    D1,
    /// Right side d2_n.
    D2,
    /// Diagonal delta_n.
    Delta,
    /// Rung ell_n (n = 0..=N).
    Ell,
}

impl Quantity {
    /// Every quantity, in declaration order (the order of a cell's measurements).
    pub const ALL: [Quantity; 9] = [
        Quantity::Alpha,
        Quantity::Beta,
        Quantity::Gamma,
        Quantity::Vartheta,
        Quantity::Varsigma,
        Quantity::D1,
        Quantity::D2,
        Quantity::Delta,
        Quantity::Ell,
    ];

    /// The name used in variable names and reports.
    pub fn name(self) -> &'static str {
        match self {
            Quantity::Alpha => "alpha",
            Quantity::Beta => "beta",
            Quantity::Gamma => "gamma",
            Quantity::Vartheta => "vartheta",
            Quantity::Varsigma => "varsigma",
            Quantity::D1 => "d1",
            Quantity::D2 => "d2",
            Quantity::Delta => "delta",
            Quantity::Ell => "ell",
        }
    }

    /// Whether the quantity is an angle.
    pub fn is_angle(self) -> bool {
        !matches!(
            self,
            Quantity::D1 | Quantity::D2 | Quantity::Delta | Quantity::Ell
        )
    }
}

/// One measurement of the global problem and the trees its definition reads.
#[derive(Debug, Clone, PartialEq)]
pub struct MeasurementRef {
    /// Corridor index j.
    pub corridor: usize,
    /// Cell index n (0 for ell_0).
    pub cell: usize,
    /// Which quantity.
    pub quantity: Quantity,
    /// Its measured variable.
    pub var: VarId,
}

impl MeasurementRef {
    /// The trees its definition reads.
    pub fn trees(&self) -> Vec<TreeId> {
        trees_of(self.quantity, self.corridor, self.cell)
    }
}

/// The geometry of one quantity: points are numbered within the block; angles are from
/// vector `a1 - a0` to vector `b1 - b0`, distances `|b - a|`.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Geom {
    Angle { a0: u8, a1: u8, b0: u8, b1: u8 },
    Dist { a: u8, b: u8 },
}

/// The two or three trees one quantity reads, without allocating (the global problem's build
/// and its starting-point misfit look up ~17 million of them on a million-tree grove).
#[derive(Debug, Clone, Copy)]
struct Reads {
    ids: [TreeId; 3],
    len: usize,
}

impl Reads {
    fn two(a: TreeId, b: TreeId) -> Self {
        Self {
            ids: [a, b, b],
            len: 2,
        }
    }

    fn three(a: TreeId, b: TreeId, c: TreeId) -> Self {
        Self {
            ids: [a, b, c],
            len: 3,
        }
    }

    fn as_slice(&self) -> &[TreeId] {
        &self.ids[..self.len]
    }
}

/// Trees and geometry of quantity `q` of cell `n` of corridor `j` (`n = 0` only for ell).
fn definition(q: Quantity, j: usize, n: usize) -> (Reads, Geom) {
    let p = |k: usize| TreeId { row: j, pos: k };
    let qq = |k: usize| TreeId { row: j + 1, pos: k };
    use Geom::{Angle, Dist};
    match q {
        Quantity::Alpha if n == 1 => (
            // from q0 - p0 to p1 - p0
            Reads::three(p(0), qq(0), p(1)),
            Angle {
                a0: 0,
                a1: 1,
                b0: 0,
                b1: 2,
            },
        ),
        Quantity::Alpha => (
            Reads::three(p(n - 2), p(n - 1), p(n)),
            Angle {
                a0: 0,
                a1: 1,
                b0: 1,
                b1: 2,
            },
        ),
        Quantity::Beta if n == 1 => (
            // from q0 - p0 to q1 - q0
            Reads::three(p(0), qq(0), qq(1)),
            Angle {
                a0: 0,
                a1: 1,
                b0: 1,
                b1: 2,
            },
        ),
        Quantity::Beta => (
            Reads::three(qq(n - 2), qq(n - 1), qq(n)),
            Angle {
                a0: 0,
                a1: 1,
                b0: 1,
                b1: 2,
            },
        ),
        Quantity::Gamma => (
            // at p_n from p_{n-1} - p_n to q_n - p_n
            Reads::three(p(n), p(n - 1), qq(n)),
            Angle {
                a0: 0,
                a1: 1,
                b0: 0,
                b1: 2,
            },
        ),
        Quantity::Vartheta => (
            // at q_n from p_n - q_n to q_{n-1} - q_n
            Reads::three(qq(n), p(n), qq(n - 1)),
            Angle {
                a0: 0,
                a1: 1,
                b0: 0,
                b1: 2,
            },
        ),
        Quantity::Varsigma => (
            // at p_{n-1} from q_{n-1} - p_{n-1} to q_n - p_{n-1}
            Reads::three(p(n - 1), qq(n - 1), qq(n)),
            Angle {
                a0: 0,
                a1: 1,
                b0: 0,
                b1: 2,
            },
        ),
        Quantity::D1 => (Reads::two(p(n - 1), p(n)), Dist { a: 0, b: 1 }),
        Quantity::D2 => (Reads::two(qq(n - 1), qq(n)), Dist { a: 0, b: 1 }),
        Quantity::Delta => (Reads::two(p(n - 1), qq(n)), Dist { a: 0, b: 1 }),
        Quantity::Ell => (Reads::two(p(n), qq(n)), Dist { a: 0, b: 1 }),
    }
}

/// `z - f(points)` for vars `[z, x_0, y_0, x_1, y_1, ...]`: the angle residual wrapped to
/// the nearest branch, as the model's `wrap` does.
fn residual(geom: Geom, x: &[f64]) -> f64 {
    let pt = |i: u8| {
        let k = 1 + 2 * i as usize;
        (x[k], x[k + 1])
    };
    match geom {
        Geom::Angle { a0, a1, b0, b1 } => {
            let (p0, p1, p2, p3) = (pt(a0), pt(a1), pt(b0), pt(b1));
            let (ux, uy) = (p1.0 - p0.0, p1.1 - p0.1);
            let (vx, vy) = (p3.0 - p2.0, p3.1 - p2.1);
            // The engine's atan2, as the blocks evaluate it.
            let ang = func::atan2(ux * vy - uy * vx, ux * vx + uy * vy);
            let r = x[0] - ang;
            let two_pi = 2.0 * std::f64::consts::PI;
            r - (r / two_pi).round() * two_pi
        }
        Geom::Dist { a, b } => {
            let (pa, pb) = (pt(a), pt(b));
            x[0] - (pb.0 - pa.0).hypot(pb.1 - pa.1)
        }
    }
}

/// The trees whose positions define quantity `q` of cell `n` of corridor `j`.
pub fn trees_of(q: Quantity, j: usize, n: usize) -> Vec<TreeId> {
    definition(q, j, n).0.as_slice().to_vec()
}

/// The value of quantity `q` of cell `n` of corridor `j` at the given tree positions
/// (row-major, as [`super::Grove::trees`]); used for misclosures and tests.
pub fn evaluate(q: Quantity, j: usize, n: usize, trees_per_row: usize, pos: &[Point]) -> f64 {
    let (ids, geom) = definition(q, j, n);
    let mut x = [0.0; 7];
    for (k, id) in ids.as_slice().iter().enumerate() {
        let p = pos
            .get(id.row * trees_per_row + id.pos)
            .copied()
            .unwrap_or([f64::NAN; 2]);
        x[1 + 2 * k] = p[0];
        x[2 + 2 * k] = p[1];
    }
    -residual(geom, &x[..1 + 2 * ids.len])
}

/// The gradient of quantity `q` of cell `n` of corridor `j` with respect to the centres of
/// the trees it reads, at the given tree positions (row-major, as [`evaluate`]): one
/// `(tree, d value / d (x, y))` per tree. A length's is the unit vector along it at its far
/// end (and minus that at its near end); an angle from `u` to `v`'s is
/// `(-v_y, v_x) / |v|^2` at `v`'s end and `(u_y, -u_x) / |u|^2` at `u`'s end, minus those at
/// their starts. `None` when a tree lies outside `pos`.
pub fn gradient(
    q: Quantity,
    j: usize,
    n: usize,
    trees_per_row: usize,
    pos: &[Point],
) -> Option<Vec<(TreeId, Point)>> {
    let (ids, geom) = definition(q, j, n);
    let ids = ids.as_slice();
    let pts: Vec<Point> = ids
        .iter()
        .map(|id| pos.get(id.row * trees_per_row + id.pos).copied())
        .collect::<Option<_>>()?;
    let mut g = vec![[0.0; 2]; ids.len()];
    let mut add = |k: u8, d: Point, sign: f64| {
        g[k as usize][0] += sign * d[0];
        g[k as usize][1] += sign * d[1];
    };
    match geom {
        Geom::Angle { a0, a1, b0, b1 } => {
            let (p0, p1, p2, p3) = (
                pts[a0 as usize],
                pts[a1 as usize],
                pts[b0 as usize],
                pts[b1 as usize],
            );
            let u = [p1[0] - p0[0], p1[1] - p0[1]];
            let v = [p3[0] - p2[0], p3[1] - p2[1]];
            let (uu, vv) = (u[0] * u[0] + u[1] * u[1], v[0] * v[0] + v[1] * v[1]);
            if !(uu > 0.0 && vv > 0.0) {
                return None;
            }
            let du = [u[1] / uu, -u[0] / uu];
            let dv = [-v[1] / vv, v[0] / vv];
            add(a1, du, 1.0);
            add(a0, du, -1.0);
            add(b1, dv, 1.0);
            add(b0, dv, -1.0);
        }
        Geom::Dist { a, b } => {
            let (pa, pb) = (pts[a as usize], pts[b as usize]);
            let d = [pb[0] - pa[0], pb[1] - pa[1]];
            let l = d[0].hypot(d[1]);
            if l.is_nan() || l <= 0.0 {
                return None;
            }
            let e = [d[0] / l, d[1] / l];
            add(b, e, 1.0);
            add(a, e, -1.0);
        }
    }
    Some(ids.iter().copied().zip(g).collect())
}

/// All measurements of a set, in a fixed order: per corridor `ell_0`, then per cell the nine
/// quantities in [`super::CellObs`] order. An iterator: collected, the million-tree grove's
/// 8 million entries took 380 MB for the length of the build.
pub fn each_measurement(
    ms: &MeasurementSet,
) -> impl Iterator<Item = (usize, usize, Quantity, Obs)> + '_ {
    ms.corridors.iter().enumerate().flat_map(|(j, c)| {
        let cells = c.cells.iter().enumerate().flat_map(move |(k, cell)| {
            [
                (Quantity::Alpha, cell.alpha),
                (Quantity::Beta, cell.beta),
                (Quantity::Gamma, cell.gamma),
                (Quantity::Vartheta, cell.vartheta),
                (Quantity::Varsigma, cell.varsigma),
                (Quantity::D1, cell.d1),
                (Quantity::D2, cell.d2),
                (Quantity::Delta, cell.delta),
                (Quantity::Ell, cell.ell),
            ]
            .into_iter()
            .map(move |(q, o)| (j, k + 1, q, o))
        });
        std::iter::once((j, 0, Quantity::Ell, c.ell0)).chain(cells)
    })
}

/// The global problem and the ids to read it back.
#[derive(Clone)]
pub struct GlobalProblem {
    /// The engine problem.
    pub problem: Problem,
    /// Rows R.
    pub rows: usize,
    /// Trees per row T.
    pub trees_per_row: usize,
    /// Position variables of every grid site, row-major (fixed for the four corners).
    pub tree_vars: Vec<[VarId; 2]>,
    /// Whether each site is one of the four fixed corners.
    pub is_corner: Vec<bool>,
    /// Every measurement, in the order of the measured variables.
    pub measurements: Vec<MeasurementRef>,
}

/// Build the global problem from the shipped `models/grove.lsq`
/// ([`super::model_path::build`]). `init` gives a starting position for every grid site
/// (row-major), e.g. [`super::dead_reckoning::dead_reckoning_warped`].
///
/// The measurement set must have been validated (shape, finite values, positive variances).
pub fn build(
    ms: &MeasurementSet,
    corners: &CornerTrees,
    init: &[Point],
) -> Result<GlobalProblem, Error> {
    let model = super::model_path::GroveModel::shipped()?;
    super::model_path::build(model.checked(), ms, corners, init)
}

/// How far apart (in rows, in positions along a row) two trees read by one measurement can
/// be: a cell joins two rows, and a turn angle reads three consecutive trees of a row
/// (`alpha_n`: p_{n-2}, p_{n-1}, p_n). The normal matrix joins every two trees one
/// measurement reads, so a separator across the rows takes one grid line of trees and one
/// across the positions two.
pub const MEASUREMENT_REACH: (usize, usize) = (1, 2);

pub use crate::model::grid_dissection;

/// Positions and (optionally) covariances of every grid site from a global solution.
pub struct GlobalEstimate {
    /// Row-major positions.
    pub pos: Vec<Point>,
    /// Row-major covariances (`None` for the fixed corners, or when not computed).
    pub cov: Vec<Option<[[f64; 2]; 2]>>,
}

impl GlobalProblem {
    /// Solve with the engine.
    pub fn solve(&self, settings: &Settings) -> Result<Solution, Error> {
        Ok(crate::engine::solve(&self.problem, settings)?)
    }

    /// Read positions (and covariances if `with_cov`) from a solution.
    pub fn estimate(&self, sol: &Solution, with_cov: bool) -> GlobalEstimate {
        let v = |id: VarId| sol.values.get(id.0).copied().unwrap_or(f64::NAN);
        let pos = self.tree_vars.iter().map(|[x, y]| [v(*x), v(*y)]).collect();
        let mut cov: Vec<Option<[[f64; 2]; 2]>> = vec![None; self.tree_vars.len()];
        if with_cov && sol.converged() {
            // Every non-corner tree's (x, y), in blocked solves.
            let trees: Vec<usize> = (0..self.tree_vars.len())
                .filter(|&t| !self.is_corner[t])
                .collect();
            let sets: Vec<Vec<VarId>> = trees.iter().map(|&t| self.tree_vars[t].to_vec()).collect();
            if let Ok(cs) = sol.covariances(&sets) {
                for (&t, c) in trees.iter().zip(cs) {
                    cov[t] = Some([[c[0], c[1]], [c[2], c[3]]]);
                }
            }
        }
        GlobalEstimate { pos, cov }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grove::corridor_obs_exact;

    #[test]
    fn grid_dissection_orders_every_site_once_and_separates_what_it_splits() {
        for (r, t) in [(1, 1), (1, 7), (2, 2), (5, 3), (13, 40), (64, 9)] {
            let order = grid_dissection(r, t, MEASUREMENT_REACH);
            let mut seen = vec![false; r * t];
            for &s in &order {
                assert!(!seen[s], "{r} x {t}: site {s} twice");
                seen[s] = true;
            }
            assert!(seen.iter().all(|&v| v), "{r} x {t}: a site left out");
        }
        // The last sites eliminated in a 20 x 20 grid are its first separator, the smaller
        // one: a single tree row (20 sites), not two grid lines across the positions (40).
        let (r, t) = (20, 20);
        let order = grid_dissection(r, t, MEASUREMENT_REACH);
        let last: Vec<usize> = order[order.len() - t..].to_vec();
        let row = last[0] / t;
        assert!(last.iter().all(|&s| s / t == row), "{last:?}");
        // Every measurement's trees lie within the reach the separators assume.
        for q in Quantity::ALL {
            for n in 1..5 {
                let ids = trees_of(q, 2, n);
                for a in &ids {
                    for b in &ids {
                        assert!(a.row.abs_diff(b.row) <= MEASUREMENT_REACH.0);
                        assert!(a.pos.abs_diff(b.pos) <= MEASUREMENT_REACH.1);
                    }
                }
            }
        }
    }

    #[test]
    fn gradients_match_finite_differences() {
        let t = 5;
        let pos: Vec<Point> = (0..3 * t)
            .map(|i| {
                let (r, k) = ((i / t) as f64, (i % t) as f64);
                [
                    6.0 * r + 0.1 * (k * 1.7).sin(),
                    4.0 * k + 0.2 * (r * 2.3 + k).cos(),
                ]
            })
            .collect();
        for j in 0..2 {
            for n in 1..t {
                for q in Quantity::ALL {
                    let g = gradient(q, j, n, t, &pos).unwrap();
                    assert_eq!(g.len(), trees_of(q, j, n).len());
                    for (id, d) in g {
                        for c in 0..2 {
                            let h = 1e-6;
                            let mut a = pos.clone();
                            let mut b = pos.clone();
                            a[id.row * t + id.pos][c] += h;
                            b[id.row * t + id.pos][c] -= h;
                            let fd =
                                (evaluate(q, j, n, t, &a) - evaluate(q, j, n, t, &b)) / (2.0 * h);
                            assert!(
                                (fd - d[c]).abs() < 1e-6,
                                "{q:?} {j} {n} {id:?} {c}: {fd} {}",
                                d[c]
                            );
                        }
                    }
                }
            }
        }
        assert!(gradient(Quantity::Ell, 5, 1, t, &pos).is_none());
    }

    #[test]
    fn definitions_reproduce_corridor_geometry() {
        // 3 rows x 5 trees, irregular.
        let (r, t) = (3, 5);
        let pos: Vec<Point> = (0..r * t)
            .map(|i| {
                let (row, k) = ((i / t) as f64, (i % t) as f64);
                [
                    6.0 * row + 0.2 * (1.7 * k + row).sin(),
                    4.0 * k + 0.3 * (0.9 * k * row).cos(),
                ]
            })
            .collect();
        for j in 0..r - 1 {
            let p: Vec<Point> = (0..t).map(|k| pos[j * t + k]).collect();
            let q: Vec<Point> = (0..t).map(|k| pos[(j + 1) * t + k]).collect();
            let c = corridor_obs_exact(&p, &q, 1.0, 1.0).unwrap();
            let ms = MeasurementSet {
                rows: 2,
                trees_per_row: t,
                corridors: vec![c],
                fictitious: vec![],
                correlations: Vec::new(),
            };
            for (_, n, qn, o) in each_measurement(&ms) {
                let f = evaluate(qn, j, n, t, &pos);
                let d = crate::geometry::wrap_angle(f - o.mean);
                assert!(d.abs() < 1e-12, "{} [{n}] {f} vs {}", qn.name(), o.mean);
            }
        }
    }
}
