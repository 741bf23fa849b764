//! The simulated world: trunk and clutter circles in a uniform grid for fast ray casting.

use super::Error;
use super::realism::{Realism, TrunkShape};
use crate::grove::{Grove, Point};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// A circular obstacle (trunk, post, weed stem).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Circle {
    /// Centre, metres.
    pub centre: Point,
    /// Radius, metres.
    pub radius_m: f64,
    /// Whether it is a tree trunk (false: clutter).
    pub trunk: bool,
}

/// Clutter scattered along the rows: posts and weed stems that return small spurious echoes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClutterSettings {
    /// Expected number of clutter objects per grid site (Poisson mean). Default 0.
    pub per_site: f64,
    /// Smallest clutter radius, metres. Default 0.01.
    pub min_radius_m: f64,
    /// Largest clutter radius, metres. Default 0.04.
    pub max_radius_m: f64,
    /// Largest sideways distance from the row line, metres. Default 0.6.
    pub max_offset_m: f64,
}

impl Default for ClutterSettings {
    fn default() -> Self {
        ClutterSettings {
            per_site: 0.0,
            min_radius_m: 0.01,
            max_radius_m: 0.04,
            max_offset_m: 0.6,
        }
    }
}

impl ClutterSettings {
    /// Check ranges.
    pub fn validate(&self) -> Result<(), Error> {
        let bad = |what: &'static str, why: String| Err(Error::InvalidSettings { what, why });
        if !(self.per_site.is_finite() && (0.0..=10.0).contains(&self.per_site)) {
            return bad(
                "clutter.per_site",
                format!("{}: must be in [0, 10]", self.per_site),
            );
        }
        if !(self.min_radius_m > 0.0
            && self.max_radius_m >= self.min_radius_m
            && self.max_radius_m < 1.0)
        {
            return bad(
                "clutter.radius",
                format!(
                    "[{}, {}] m: need 0 < min <= max < 1",
                    self.min_radius_m, self.max_radius_m
                ),
            );
        }
        if !(self.max_offset_m.is_finite() && self.max_offset_m >= 0.0) {
            return bad(
                "clutter.max_offset_m",
                format!("{}: must be >= 0", self.max_offset_m),
            );
        }
        Ok(())
    }
}

/// Most cells the world's uniform grid may have (the grid coarsens beyond it).
const MAX_GRID_CELLS: usize = 1 << 24;

/// All obstacles, bucketed in a uniform grid.
#[derive(Debug, Clone)]
pub struct World {
    circles: Vec<Circle>,
    origin: Point,
    cell_m: f64,
    nx: usize,
    ny: usize,
    /// `cells[iy * nx + ix]` lists indices into `circles`.
    cells: Vec<Vec<u32>>,
    max_radius_m: f64,
    /// Per circle, its non-circular or leaning trunk shape ([`World::with_realism`]); empty
    /// for an ideal world.
    shapes: Vec<Option<TrunkShape>>,
}

impl World {
    /// Build the world from a grove's present trees plus seeded clutter near the rows.
    pub fn new(grove: &Grove, clutter: &ClutterSettings, seed: u64) -> Result<World, Error> {
        clutter.validate()?;
        let mut circles: Vec<Circle> = grove
            .trees
            .iter()
            .filter(|t| !t.missing)
            .map(|t| Circle {
                centre: t.pos,
                radius_m: t.radius_m,
                trunk: true,
            })
            .collect();
        if clutter.per_site > 0.0 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xC1u64.rotate_left(40));
            let t = grove.trees_per_row;
            for row in 0..grove.rows {
                for pos in 0..t.saturating_sub(1) {
                    let (Some(a), Some(b)) = (
                        grove.trees.get(row * t + pos),
                        grove.trees.get(row * t + pos + 1),
                    ) else {
                        continue;
                    };
                    let d = [b.pos[0] - a.pos[0], b.pos[1] - a.pos[1]];
                    let len = d[0].hypot(d[1]);
                    if len <= 0.0 {
                        continue;
                    }
                    let u = [d[0] / len, d[1] / len];
                    let n = [-u[1], u[0]];
                    // Poisson count by inversion (per_site is small).
                    let mut k = 0;
                    let mut p = (-clutter.per_site).exp();
                    let mut cum = p;
                    let draw: f64 = rng.random();
                    while draw > cum && k < 50 {
                        k += 1;
                        p *= clutter.per_site / k as f64;
                        cum += p;
                    }
                    for _ in 0..k {
                        let s: f64 = rng.random_range(0.0..1.0);
                        let off: f64 = rng.random_range(-1.0..=1.0) * clutter.max_offset_m;
                        let r: f64 = rng.random_range(clutter.min_radius_m..=clutter.max_radius_m);
                        let c = [
                            a.pos[0] + s * d[0] + off * n[0],
                            a.pos[1] + s * d[1] + off * n[1],
                        ];
                        // Keep clutter off the trunks themselves.
                        let clear = [a, b].iter().all(|t| {
                            t.missing
                                || (c[0] - t.pos[0]).hypot(c[1] - t.pos[1]) > t.radius_m + r + 0.05
                        });
                        if clear {
                            circles.push(Circle {
                                centre: c,
                                radius_m: r,
                                trunk: false,
                            });
                        }
                    }
                }
            }
        }
        Ok(World::from_circles(circles))
    }

    /// Build a world from explicit circles.
    pub fn from_circles(circles: Vec<Circle>) -> World {
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        let mut max_radius_m: f64 = 0.0;
        for c in &circles {
            for k in 0..2 {
                lo[k] = lo[k].min(c.centre[k]);
                hi[k] = hi[k].max(c.centre[k]);
            }
            max_radius_m = max_radius_m.max(c.radius_m);
        }
        if circles.is_empty() {
            lo = [0.0; 2];
            hi = [0.0; 2];
        }
        // Cells of 4 m, coarsened (doubled) until the grid has at most `limit` cells, so a
        // huge or wrongly scaled extent cannot size an enormous allocation; a non-finite
        // extent (only reachable by calling this directly) gets a single cell.
        let ext = [hi[0] - lo[0], hi[1] - lo[1]];
        let limit = circles.len().saturating_mul(4).clamp(1024, MAX_GRID_CELLS) as f64;
        let cells_at = |c: f64| ((ext[0] / c).floor() + 1.0) * ((ext[1] / c).floor() + 1.0);
        let mut cell_m: f64 = 4.0;
        let (nx, ny) = if ext.iter().all(|e| e.is_finite()) {
            while cells_at(cell_m) > limit {
                cell_m *= 2.0;
            }
            (
                (ext[0] / cell_m).floor() as usize + 1,
                (ext[1] / cell_m).floor() as usize + 1,
            )
        } else {
            cell_m = f64::INFINITY;
            (1, 1)
        };
        let mut cells = vec![Vec::new(); nx * ny];
        for (i, c) in circles.iter().enumerate() {
            let ix = (((c.centre[0] - lo[0]) / cell_m) as usize).min(nx - 1);
            let iy = (((c.centre[1] - lo[1]) / cell_m) as usize).min(ny - 1);
            cells[iy * nx + ix].push(i as u32);
        }
        World {
            circles,
            origin: lo,
            cell_m,
            nx,
            ny,
            cells,
            max_radius_m,
            shapes: Vec::new(),
        }
    }

    /// The world of [`World::new`] with the error sources of `realism`: weeds added to the
    /// clutter, suckers and low branches beside the trunks, and every trunk's shape and lean
    /// (seeded). With every source off it is [`World::new`].
    pub fn with_realism(
        grove: &Grove,
        clutter: &ClutterSettings,
        realism: &Realism,
        seed: u64,
    ) -> Result<World, Error> {
        realism.validate()?;
        let mut clutter = clutter.clone();
        if realism.weeds_per_site > 0.0 {
            clutter.per_site += realism.weeds_per_site;
            clutter.min_radius_m = clutter.min_radius_m.min(0.005);
        }
        let base = World::new(grove, &clutter, seed)?;
        if realism.is_none() {
            return Ok(base);
        }
        let mut circles = base.circles;
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5EA1u64.rotate_left(24));
        let shaped = realism.ellipticity_sigma > 0.0
            || realism.bark_relief_m > 0.0
            || realism.lean_sigma_deg > 0.0;
        let mut shapes: Vec<Option<TrunkShape>> = circles
            .iter()
            .map(|c| {
                (c.trunk && shaped)
                    .then(|| TrunkShape::random(c.centre, c.radius_m, realism, &mut rng))
            })
            .collect();
        if realism.suckers_per_tree > 0.0 {
            let trunks: Vec<Circle> = circles.iter().filter(|c| c.trunk).copied().collect();
            for t in trunks {
                let k = poisson(realism.suckers_per_tree, &mut rng);
                for _ in 0..k {
                    let r: f64 = rng.random_range(0.01..=0.03);
                    let gap: f64 = rng.random_range(0.05..=0.5);
                    let az: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                    let d = t.radius_m + r + gap;
                    circles.push(Circle {
                        centre: [t.centre[0] + d * az.cos(), t.centre[1] + d * az.sin()],
                        radius_m: r,
                        trunk: false,
                    });
                    shapes.push(None);
                }
            }
        }
        Ok(World::from_circles(circles).with_shapes(shapes))
    }

    /// Give circle `i` the trunk shape `shapes[i]` (`None`: its circle), for
    /// [`super::scan_realistic`]; missing entries are circles.
    pub fn with_shapes(mut self, shapes: Vec<Option<TrunkShape>>) -> World {
        self.max_radius_m = shapes
            .iter()
            .flatten()
            .map(|s| s.max_radius() + 2.0 * s.lean_per_m[0].hypot(s.lean_per_m[1]))
            .fold(self.max_radius_m, f64::max);
        self.shapes = shapes;
        self
    }

    /// The trunk shape of circle `i`, when the world has realism.
    pub fn shape(&self, i: usize) -> Option<&TrunkShape> {
        self.shapes.get(i).and_then(Option::as_ref)
    }

    /// [`World::for_each_near`] with each circle's index.
    pub fn for_each_near_indexed(&self, p: Point, radius: f64, mut f: impl FnMut(usize, &Circle)) {
        let r = radius + self.max_radius_m;
        let to_cell = |v: f64, o: f64, n: usize| -> Option<(usize, usize)> {
            let lo = ((v - r - o) / self.cell_m).floor();
            let hi = ((v + r - o) / self.cell_m).floor();
            if hi < 0.0 || lo > (n - 1) as f64 {
                return None;
            }
            Some((lo.max(0.0) as usize, (hi as usize).min(n - 1)))
        };
        let (Some((x0, x1)), Some((y0, y1))) = (
            to_cell(p[0], self.origin[0], self.nx),
            to_cell(p[1], self.origin[1], self.ny),
        ) else {
            return;
        };
        for iy in y0..=y1 {
            for ix in x0..=x1 {
                for &i in &self.cells[iy * self.nx + ix] {
                    f(i as usize, &self.circles[i as usize]);
                }
            }
        }
    }

    /// Every obstacle.
    pub fn circles(&self) -> &[Circle] {
        &self.circles
    }

    /// Call `f` on every circle whose centre may lie within `radius` of `p`.
    pub fn for_each_near(&self, p: Point, radius: f64, mut f: impl FnMut(&Circle)) {
        self.for_each_near_indexed(p, radius, |_, c| f(c));
    }

    /// Distance from `p` to the nearest trunk surface (negative inside; clutter is ignored),
    /// searching within `radius`; `None` when no trunk is that close.
    pub fn clearance(&self, p: Point, radius: f64) -> Option<f64> {
        let mut best: Option<f64> = None;
        self.for_each_near(p, radius, |c| {
            if !c.trunk {
                return;
            }
            let d = (p[0] - c.centre[0]).hypot(p[1] - c.centre[1]) - c.radius_m;
            if best.is_none_or(|b| d < b) {
                best = Some(d);
            }
        });
        best
    }
}

/// A Poisson count by inversion (small means).
fn poisson(mean: f64, rng: &mut ChaCha8Rng) -> usize {
    let mut k = 0;
    let mut p = (-mean).exp();
    let mut cum = p;
    let draw: f64 = rng.random();
    while draw > cum && k < 50 {
        k += 1;
        p *= mean / k as f64;
        cum += p;
    }
    k
}
