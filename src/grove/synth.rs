//! Synthetic measurement sets from a known grove.
//!
//! - [`regular_grove`], [`jittered_grove`]: true groves for tests and benchmarks.
//! - [`exact_measurements`]: the Fig. 3 quantities of every cell (via
//!   [`super::corridor_obs_exact`]), with stated variances and sample counts.
//! - [`noisy_measurements`]: the same plus seeded Gaussian noise of exactly the stated variance
//!   (the variance is that of the reported mean), so an adjustment's variance factor should be
//!   near 1.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::Error;
use super::geometry::corridor_obs_exact;
use super::types::{CorridorObs, Grove, MeasurementSet, Obs, Point, Tree, TreeId};

/// Noise of synthetic measurements: standard deviations of the reported means.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseModel {
    /// Standard deviation of every angle, radians. Default 0.002 (about 0.11 deg).
    pub angle_sigma_rad: f64,
    /// Standard deviation of every length, metres. Default 0.01.
    pub length_sigma_m: f64,
    /// Sample count reported with every quantity. Default 30.
    pub samples: u32,
}

impl Default for NoiseModel {
    fn default() -> Self {
        Self {
            angle_sigma_rad: 0.002,
            length_sigma_m: 0.01,
            samples: 30,
        }
    }
}

/// A regular grove: row `r` at x = `r * row_spacing_m`, tree `k` at y = `k * tree_spacing_m`
/// (rows run north, the first row is the western one; corridors run "up" with the left row
/// `p` to the west).
pub fn regular_grove(
    rows: usize,
    trees_per_row: usize,
    row_spacing_m: f64,
    tree_spacing_m: f64,
) -> Grove {
    let trees = (0..rows)
        .flat_map(|row| {
            (0..trees_per_row).map(move |pos| Tree {
                id: TreeId { row, pos },
                pos: [row as f64 * row_spacing_m, pos as f64 * tree_spacing_m],
                radius_m: 0.1,
                missing: false,
            })
        })
        .collect();
    Grove {
        rows,
        trees_per_row,
        trees,
    }
}

/// A regular grove with every tree displaced uniformly in `[-jitter_m, jitter_m]^2` (seeded).
pub fn jittered_grove(
    rows: usize,
    trees_per_row: usize,
    row_spacing_m: f64,
    tree_spacing_m: f64,
    jitter_m: f64,
    seed: u64,
) -> Grove {
    let mut g = regular_grove(rows, trees_per_row, row_spacing_m, tree_spacing_m);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for t in &mut g.trees {
        t.pos[0] += rng.random_range(-jitter_m..=jitter_m);
        t.pos[1] += rng.random_range(-jitter_m..=jitter_m);
    }
    g
}

fn rows_of(grove: &Grove, row: usize) -> Vec<Point> {
    (0..grove.trees_per_row)
        .map(|pos| {
            grove
                .tree(TreeId { row, pos })
                .map_or([f64::NAN; 2], |t| t.pos)
        })
        .collect()
}

/// Exact measurements of every cell of `grove`, with variances `angle_var` (rad^2) and
/// `length_var` (m^2) and `samples` samples each. Missing trees become fictitious sites.
pub fn exact_measurements(
    grove: &Grove,
    angle_var: f64,
    length_var: f64,
    samples: u32,
) -> Result<MeasurementSet, Error> {
    if grove.rows < 2 || grove.trees_per_row < 2 {
        return Err(Error::GroveTooSmall {
            rows: grove.rows,
            trees_per_row: grove.trees_per_row,
        });
    }
    let mut corridors = Vec::with_capacity(grove.rows - 1);
    for j in 0..grove.rows - 1 {
        let mut c = corridor_obs_exact(
            &rows_of(grove, j),
            &rows_of(grove, j + 1),
            angle_var,
            length_var,
        )?;
        for_each_obs(&mut c, |o, _| o.n = samples);
        corridors.push(c);
    }
    Ok(MeasurementSet {
        rows: grove.rows,
        trees_per_row: grove.trees_per_row,
        corridors,
        fictitious: grove
            .trees
            .iter()
            .filter(|t| t.missing)
            .map(|t| t.id)
            .collect(),
        correlations: Vec::new(),
    })
}

/// Apply `f(obs, is_angle)` to every quantity of a corridor.
pub(crate) fn for_each_obs(c: &mut CorridorObs, mut f: impl FnMut(&mut Obs, bool)) {
    f(&mut c.ell0, false);
    for cell in &mut c.cells {
        for o in [
            &mut cell.alpha,
            &mut cell.beta,
            &mut cell.gamma,
            &mut cell.vartheta,
            &mut cell.varsigma,
        ] {
            f(o, true);
        }
        for o in [&mut cell.d1, &mut cell.d2, &mut cell.delta, &mut cell.ell] {
            f(o, false);
        }
    }
}

/// Exact measurements plus Gaussian noise of the stated variance, seeded.
pub fn noisy_measurements(
    grove: &Grove,
    noise: &NoiseModel,
    seed: u64,
) -> Result<MeasurementSet, Error> {
    let av = noise.angle_sigma_rad * noise.angle_sigma_rad;
    let lv = noise.length_sigma_m * noise.length_sigma_m;
    let mut ms = exact_measurements(grove, av, lv, noise.samples)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let bad = |what: &str| Error::InvalidSettings {
        field: "noise",
        reason: format!("{what} must be finite and >= 0"),
    };
    let na = Normal::new(0.0, noise.angle_sigma_rad).map_err(|_| bad("angle_sigma_rad"))?;
    let nl = Normal::new(0.0, noise.length_sigma_m).map_err(|_| bad("length_sigma_m"))?;
    for c in &mut ms.corridors {
        for_each_obs(c, |o, angle| {
            o.mean += if angle {
                na.sample(&mut rng)
            } else {
                nl.sample(&mut rng)
            };
        });
    }
    Ok(ms)
}

/// SplitMix64 uniforms and Box-Muller normals: a tiny generator independent of the rand crates,
/// so that benchmarks and regression tests keep exactly the same data across dependency updates.
struct SplitMix(u64);

impl SplitMix {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }

    fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * self.uniform()).cos()
    }
}

/// A noisy near-regular corridor of `n` cells: 6 m rungs, 4 m tree spacing, every tree
/// displaced by up to 5 cm, measured with 1 mrad (angles) and 1 cm (lengths) Gaussian noise,
/// reproducible from `seed`. Returns the measurements and the known ends `p_0`, `p_N`
/// (the workload of the corridor benchmarks and regression tests).
pub fn noisy_corridor(n: usize, seed: u64) -> Result<(CorridorObs, Point, Point), Error> {
    corridor_with_variances(n, seed, 0.05, 1e-6, 1e-4)
}

/// [`noisy_corridor`] with every tree displaced by up to `jitter_m` and Gaussian measurement
/// noise of `angle_sigma_rad` and `length_sigma_m` (the robustness tests use 0.5 degree).
pub fn noisy_corridor_with(
    n: usize,
    seed: u64,
    jitter_m: f64,
    angle_sigma_rad: f64,
    length_sigma_m: f64,
) -> Result<(CorridorObs, Point, Point), Error> {
    corridor_with_variances(
        n,
        seed,
        jitter_m,
        angle_sigma_rad * angle_sigma_rad,
        length_sigma_m * length_sigma_m,
    )
}

fn corridor_with_variances(
    n: usize,
    seed: u64,
    jitter_m: f64,
    angle_var: f64,
    length_var: f64,
) -> Result<(CorridorObs, Point, Point), Error> {
    let mut rng = SplitMix(seed);
    let mut jitter = || jitter_m * (2.0 * rng.uniform() - 1.0);
    let p: Vec<Point> = (0..=n)
        .map(|k| [jitter(), 4.0 * k as f64 + jitter()])
        .collect();
    let q: Vec<Point> = (0..=n)
        .map(|k| [6.0 + jitter(), 4.0 * k as f64 + jitter()])
        .collect();
    let mut obs = corridor_obs_exact(&p, &q, angle_var, length_var)?;
    obs.ell0.mean += obs.ell0.var.sqrt() * rng.normal();
    for c in &mut obs.cells {
        for o in c.quantities_mut() {
            o.mean += o.var.sqrt() * rng.normal();
        }
    }
    Ok((obs, p[0], p[n]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_has_the_stated_spread() {
        let g = regular_grove(3, 40, 6.0, 4.0);
        let noise = NoiseModel::default();
        let exact = exact_measurements(&g, 0.0, 0.0, 30).unwrap();
        let noisy = noisy_measurements(&g, &noise, 3).unwrap();
        let mut ss = 0.0;
        let mut n = 0usize;
        for (a, b) in exact.corridors.iter().zip(&noisy.corridors) {
            for (ca, cb) in a.cells.iter().zip(&b.cells) {
                ss += (ca.d1.mean - cb.d1.mean).powi(2);
                n += 1;
            }
        }
        let sd = (ss / n as f64).sqrt();
        assert!((sd / noise.length_sigma_m - 1.0).abs() < 0.25, "sd {sd}");
        assert_eq!(noisy.corridors[0].cells[0].d1.n, 30);
    }
}
