//! Error sources of a real grove: non-circular trunks with bark relief, leaning trunks, terrain
//! slope with robot roll and pitch, suckers and low branches at scan height, weeds, mixed
//! pixels at trunk edges, wheel slip on turns and RTK-surveyed corner trees.
//!
//! Every source has a switch (its magnitude; 0 turns it off) and a documented default
//! (`docs/simulator.md` gives the sources of each figure). [`Realism::none`] reproduces the
//! ideal simulator bit for bit; [`Realism::typical`] and [`Realism::harsh`] are the presets of
//! `olivar map --realism`.
//!
//! Geometry. The tree's true position (the grove's `Tree::pos`) is its trunk's centroid at the
//! ground. A trunk's cross-section is an ellipse (semi-axes `r (1 + e)`, `r (1 - e)`, random
//! orientation) plus bark relief `sum_k A_k cos(k theta + phi_k)` (k = 5, 7, 11: no k = 1 term,
//! so the centroid stays at the centre); it leans by `lambda` towards a random azimuth, so at
//! height `z` its centre is displaced by `z tan(lambda)`. The scanner, `scan_height_m` above
//! the ground, scans a plane tilted by the robot's roll and pitch: the terrain's cross- and
//! along-row slopes (the sign of each follows the robot's heading) plus a per-scan jitter.
//! A beam at sensor bearing `beta` then travels along
//! `d = R_pitch R_roll (cos beta, sin beta, 0)`; it is cast horizontally along `(d_x, d_y)` and
//! its range is the horizontal distance over `|(d_x, d_y)|`, at height `h + t d_z / |(d_x, d_y)|`
//! above the sensor's ground plane (the terrain slope itself is parallel to the robot, so only
//! the jitter changes the height above the local ground).

use super::Error;
use crate::grove::Point;
use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

/// Names of the error sources, for per-source switches (`--realism-off NAME,...`).
pub const SOURCES: [&str; 8] = [
    "trunk-shape",
    "lean",
    "slope",
    "suckers",
    "weeds",
    "mixed-pixels",
    "slip",
    "gnss",
];

/// Named realism presets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum RealismPreset {
    /// The ideal simulator: circular upright trunks, level ground, no artefacts.
    None,
    /// A well-kept grove on gentle ground (the defaults of `olivar map`).
    Typical,
    /// Old trees on a hillside, weedy rows.
    Harsh,
}

impl RealismPreset {
    /// CLI name (`none`, `typical`, `harsh`).
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Typical => "typical",
            Self::Harsh => "harsh",
        }
    }

    /// Look a preset up by its CLI name.
    pub fn from_name(name: &str) -> Option<Self> {
        [Self::None, Self::Typical, Self::Harsh]
            .into_iter()
            .find(|p| p.name() == name)
    }

    /// The preset's settings.
    pub fn settings(self) -> Realism {
        match self {
            Self::None => Realism::none(),
            Self::Typical => Realism::typical(),
            Self::Harsh => Realism::harsh(),
        }
    }
}

/// The error sources' magnitudes (0 turns a source off).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Realism {
    /// Standard deviation of the trunk ellipticity `e = (a - b) / (a + b)` (absolute value
    /// taken). Typical 0.08, harsh 0.15.
    pub ellipticity_sigma: f64,
    /// Bark relief: amplitude of each of the three relief harmonics, metres. Typical 0.005,
    /// harsh 0.012 (peak-to-valley up to 6 A).
    pub bark_relief_m: f64,
    /// Standard deviation of the trunk lean, degrees (absolute value taken, random azimuth).
    /// Typical 3, harsh 6.
    pub lean_sigma_deg: f64,
    /// Height of the scan plane above the ground, metres (a Pioneer 3-DX with an LMS-200 on
    /// its top plate). 0.4 in every preset.
    pub scan_height_m: f64,
    /// Terrain slope across the rows (robot roll), degrees, in [-30, 30]. Typical 2, harsh 8.
    pub cross_slope_deg: f64,
    /// Terrain slope along the rows (robot pitch), degrees, in [-30, 30]. Typical 1, harsh 5.
    pub along_slope_deg: f64,
    /// Standard deviation of the per-scan roll and pitch jitter (ground roughness), degrees;
    /// an AR(1) process with correlation time 0.5 s. Typical 0.5, harsh 1.5.
    pub tilt_jitter_deg: f64,
    /// Mean number of suckers and low branches per tree crossing the scan plane within
    /// 0.05-0.5 m of the trunk (radius 1-3 cm). Typical 0.3, harsh 1.
    pub suckers_per_tree: f64,
    /// Mean number of weed stems per grid site within 0.6 m of the rows (radius 0.5-2 cm),
    /// added to the clutter. Typical 0.2, harsh 1.
    pub weeds_per_site: f64,
    /// Beam divergence for mixed pixels at trunk edges, milliradians (a beam whose footprint
    /// straddles an edge returns a range between the trunk and what is behind it). Typical
    /// 4.4 (0.25 deg), harsh 8.7 (0.5 deg).
    pub beam_divergence_mrad: f64,
    /// Fraction of the commanded rotation lost to wheel slip while turning at a row end
    /// (odometry still integrates the commanded one). Typical 0.03, harsh 0.1.
    pub turn_slip: f64,
    /// Standard deviation of each coordinate of the RTK-GNSS survey of the corner trees,
    /// metres, in (0, 1]; `None`: surveyed exactly. Typical 0.014 (2 cm horizontal rms),
    /// harsh 0.03.
    pub corner_gnss_sigma_m: Option<f64>,
}

impl Default for Realism {
    fn default() -> Self {
        Self::none()
    }
}

impl Realism {
    /// No error source.
    pub fn none() -> Self {
        Self {
            ellipticity_sigma: 0.0,
            bark_relief_m: 0.0,
            lean_sigma_deg: 0.0,
            scan_height_m: 0.4,
            cross_slope_deg: 0.0,
            along_slope_deg: 0.0,
            tilt_jitter_deg: 0.0,
            suckers_per_tree: 0.0,
            weeds_per_site: 0.0,
            beam_divergence_mrad: 0.0,
            turn_slip: 0.0,
            corner_gnss_sigma_m: None,
        }
    }

    /// A well-kept grove on gentle ground.
    pub fn typical() -> Self {
        Self {
            ellipticity_sigma: 0.08,
            bark_relief_m: 0.005,
            lean_sigma_deg: 3.0,
            scan_height_m: 0.4,
            cross_slope_deg: 2.0,
            along_slope_deg: 1.0,
            tilt_jitter_deg: 0.5,
            suckers_per_tree: 0.3,
            weeds_per_site: 0.2,
            beam_divergence_mrad: 4.4,
            turn_slip: 0.03,
            corner_gnss_sigma_m: Some(0.014),
        }
    }

    /// Old trees on a hillside, weedy rows.
    pub fn harsh() -> Self {
        Self {
            ellipticity_sigma: 0.15,
            bark_relief_m: 0.012,
            lean_sigma_deg: 6.0,
            scan_height_m: 0.4,
            cross_slope_deg: 8.0,
            along_slope_deg: 5.0,
            tilt_jitter_deg: 1.5,
            suckers_per_tree: 1.0,
            weeds_per_site: 1.0,
            beam_divergence_mrad: 8.7,
            turn_slip: 0.1,
            corner_gnss_sigma_m: Some(0.03),
        }
    }

    /// Whether every source is off (the ideal simulator's code path).
    pub fn is_none(&self) -> bool {
        let n = Self::none();
        Self {
            scan_height_m: n.scan_height_m,
            ..self.clone()
        } == n
    }

    /// Turn one source off by its name in [`SOURCES`].
    pub fn turn_off(&mut self, source: &str) -> Result<(), Error> {
        match source {
            "trunk-shape" => {
                self.ellipticity_sigma = 0.0;
                self.bark_relief_m = 0.0;
            }
            "lean" => self.lean_sigma_deg = 0.0,
            "slope" => {
                self.cross_slope_deg = 0.0;
                self.along_slope_deg = 0.0;
                self.tilt_jitter_deg = 0.0;
            }
            "suckers" => self.suckers_per_tree = 0.0,
            "weeds" => self.weeds_per_site = 0.0,
            "mixed-pixels" => self.beam_divergence_mrad = 0.0,
            "slip" => self.turn_slip = 0.0,
            "gnss" => self.corner_gnss_sigma_m = None,
            other => {
                return Err(Error::InvalidSettings {
                    what: "realism source",
                    why: format!("`{other}` is not one of {}", SOURCES.join(", ")),
                });
            }
        }
        Ok(())
    }

    /// Check every field's range; the error names the field.
    pub fn validate(&self) -> Result<(), Error> {
        let check = |what: &'static str, v: f64, lo: f64, hi: f64, unit: &str| {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                Err(Error::InvalidSettings {
                    what,
                    why: format!("{v}{unit}: must be in [{lo}, {hi}]{unit}"),
                })
            }
        };
        check(
            "realism.ellipticity_sigma",
            self.ellipticity_sigma,
            0.0,
            0.3,
            "",
        )?;
        check("realism.bark_relief_m", self.bark_relief_m, 0.0, 0.03, " m")?;
        check(
            "realism.lean_sigma_deg",
            self.lean_sigma_deg,
            0.0,
            20.0,
            " deg",
        )?;
        check("realism.scan_height_m", self.scan_height_m, 0.05, 2.0, " m")?;
        check(
            "realism.cross_slope_deg",
            self.cross_slope_deg,
            -30.0,
            30.0,
            " deg",
        )?;
        check(
            "realism.along_slope_deg",
            self.along_slope_deg,
            -30.0,
            30.0,
            " deg",
        )?;
        check(
            "realism.tilt_jitter_deg",
            self.tilt_jitter_deg,
            0.0,
            5.0,
            " deg",
        )?;
        check(
            "realism.suckers_per_tree",
            self.suckers_per_tree,
            0.0,
            5.0,
            "",
        )?;
        check("realism.weeds_per_site", self.weeds_per_site, 0.0, 10.0, "")?;
        check(
            "realism.beam_divergence_mrad",
            self.beam_divergence_mrad,
            0.0,
            20.0,
            " mrad",
        )?;
        check("realism.turn_slip", self.turn_slip, 0.0, 0.5, "")?;
        if let Some(sigma) = self.corner_gnss_sigma_m
            && !(sigma.is_finite() && sigma > 0.0 && sigma <= 1.0)
        {
            return Err(Error::InvalidSettings {
                what: "realism.corner_gnss_sigma_m",
                why: format!(
                    "{sigma} m: must be in (0, 1] m (an RTK survey is good to centimetres; \
                     None for corners surveyed exactly)"
                ),
            });
        }
        Ok(())
    }
}

/// One trunk's cross-section and lean.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrunkShape {
    /// Centroid at the ground, metres.
    pub centre: Point,
    /// Semi-axes `(a, b)`, metres.
    pub axes: (f64, f64),
    /// Orientation of the `a` axis, radians.
    pub orientation_rad: f64,
    /// Bark relief harmonics `(k, amplitude_m, phase_rad)`.
    pub relief: [(f64, f64, f64); 3],
    /// Horizontal displacement of the centre per metre of height (`tan(lean)` along the lean
    /// azimuth).
    pub lean_per_m: Point,
}

impl TrunkShape {
    /// A circle of radius `r` at `centre`, upright.
    pub fn circle(centre: Point, r: f64) -> Self {
        Self {
            centre,
            axes: (r, r),
            orientation_rad: 0.0,
            relief: [(5.0, 0.0, 0.0), (7.0, 0.0, 0.0), (11.0, 0.0, 0.0)],
            lean_per_m: [0.0, 0.0],
        }
    }

    /// A seeded random shape for a trunk of mean radius `r`.
    pub fn random<R: Rng + ?Sized>(centre: Point, r: f64, realism: &Realism, rng: &mut R) -> Self {
        let gauss = |rng: &mut R| -> f64 {
            rand_distr::Distribution::sample(&rand_distr::StandardNormal, rng)
        };
        let e = (realism.ellipticity_sigma * gauss(rng)).abs().min(0.5);
        let orientation_rad = rng.random_range(0.0..std::f64::consts::PI);
        let mut relief = [(5.0, 0.0, 0.0), (7.0, 0.0, 0.0), (11.0, 0.0, 0.0)];
        for h in &mut relief {
            h.1 = realism.bark_relief_m;
            h.2 = rng.random_range(0.0..std::f64::consts::TAU);
        }
        let lean = (realism.lean_sigma_deg * gauss(rng))
            .abs()
            .to_radians()
            .tan();
        let az = rng.random_range(0.0..std::f64::consts::TAU);
        Self {
            centre,
            axes: (r * (1.0 + e), r * (1.0 - e)),
            orientation_rad,
            relief,
            lean_per_m: [lean * az.cos(), lean * az.sin()],
        }
    }

    /// Radius of the cross-section towards polar angle `theta` (from the centre).
    pub fn radius_at(&self, theta: f64) -> f64 {
        let (a, b) = self.axes;
        let (s, c) = (theta - self.orientation_rad).sin_cos();
        let ell = a * b / ((b * c).powi(2) + (a * s).powi(2)).sqrt();
        ell + self
            .relief
            .iter()
            .map(|(k, amp, ph)| amp * (k * theta + ph).cos())
            .sum::<f64>()
    }

    /// An upper bound of [`TrunkShape::radius_at`].
    pub fn max_radius(&self) -> f64 {
        self.axes.0.max(self.axes.1) + self.relief.iter().map(|h| h.1.abs()).sum::<f64>()
    }

    /// The centre at height `z` above the ground.
    pub fn centre_at(&self, z: f64) -> Point {
        [
            self.centre[0] + z * self.lean_per_m[0],
            self.centre[1] + z * self.lean_per_m[1],
        ]
    }

    /// Distance along the horizontal unit ray `(o, u)` to the section at height `z`, if the
    /// ray hits it from outside; also the ray's closest approach to its centre.
    pub fn hit(&self, o: Point, u: Point, z: f64) -> Option<(f64, f64)> {
        let c = self.centre_at(z);
        let f = [c[0] - o[0], c[1] - o[1]];
        let t_ca = f[0] * u[0] + f[1] * u[1];
        let d2 = (f[0] * f[0] + f[1] * f[1] - t_ca * t_ca).max(0.0);
        let rmax = self.max_radius();
        if t_ca <= 0.0 || d2 > rmax * rmax {
            return None;
        }
        let half = (rmax * rmax - d2).sqrt();
        // Sphere tracing: g(t) = |p(t) - c| - r(theta(t)) falls at most at rate L per metre
        // of t, with L bounded by 1 + |dr/dtheta| / r over the section.
        let rmin = (self.axes.0.min(self.axes.1)
            - self.relief.iter().map(|h| h.1.abs()).sum::<f64>())
        .max(1e-3);
        let slope = {
            let (a, b) = self.axes;
            (a - b).abs() / b.max(1e-3) * a
                + self.relief.iter().map(|h| h.0 * h.1.abs()).sum::<f64>()
        };
        let lip = 1.0 + slope / rmin;
        let mut t = (t_ca - half).max(0.0);
        let end = t_ca + half;
        while t <= end {
            let p = [o[0] + t * u[0] - c[0], o[1] + t * u[1] - c[1]];
            let g = p[0].hypot(p[1]) - self.radius_at(p[1].atan2(p[0]));
            if g < 1e-5 {
                return Some((t, d2.sqrt()));
            }
            t += (g / lip).max(2e-5);
        }
        None
    }
}

/// The robot's roll and pitch: the terrain's part (by heading) plus an AR(1) jitter.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Tilt {
    /// Roll from the terrain, radians (positive: the left side up).
    pub base_roll_rad: f64,
    /// Pitch from the terrain, radians (positive: nose down).
    pub base_pitch_rad: f64,
    /// Jitter roll, radians.
    pub jitter_roll_rad: f64,
    /// Jitter pitch, radians.
    pub jitter_pitch_rad: f64,
}

impl Tilt {
    /// The terrain part for a robot heading `heading_rad` (world frame, rows along +y): the
    /// cross slope rises towards +x, the along slope towards +y.
    pub fn set_heading(&mut self, realism: &Realism, heading_rad: f64) {
        let (s, c) = heading_rad.sin_cos();
        let gx = realism.cross_slope_deg.to_radians().tan();
        let gy = realism.along_slope_deg.to_radians().tan();
        // Terrain gradient in the robot frame: forward (c, s), left (-s, c).
        let forward = gx * c + gy * s;
        let left = -gx * s + gy * c;
        self.base_pitch_rad = -forward.atan();
        self.base_roll_rad = left.atan();
    }

    /// Advance the jitter by one scan of `dt` seconds.
    pub fn step<R: Rng + ?Sized>(&mut self, realism: &Realism, dt: f64, rng: &mut R) {
        let sigma = realism.tilt_jitter_deg.to_radians();
        if sigma == 0.0 {
            return;
        }
        let rho = (-dt / 0.5f64).exp();
        let k = sigma * (1.0 - rho * rho).sqrt();
        let mut g =
            || -> f64 { rand_distr::Distribution::sample(&rand_distr::StandardNormal, rng) };
        self.jitter_roll_rad = rho * self.jitter_roll_rad + k * g();
        self.jitter_pitch_rad = rho * self.jitter_pitch_rad + k * g();
    }

    /// Total roll and pitch, radians.
    pub fn total(&self) -> (f64, f64) {
        (
            self.base_roll_rad + self.jitter_roll_rad,
            self.base_pitch_rad + self.jitter_pitch_rad,
        )
    }
}

/// Direction of a beam at sensor bearing `beta` on a scanner with roll and pitch:
/// `(horizontal bearing in the robot frame, horizontal length |(d_x, d_y)|, d_z)`.
pub fn tilted_beam(beta: f64, roll_rad: f64, pitch_rad: f64) -> (f64, f64, f64) {
    let (sb, cb) = beta.sin_cos();
    let (sr, cr) = roll_rad.sin_cos();
    let (sp, cp) = pitch_rad.sin_cos();
    // R_roll about x: (cb, sb cr, sb sr); then R_pitch about y (nose down positive).
    let (x, y, z) = (cb, sb * cr, sb * sr);
    let dx = x * cp + z * sp;
    let dz = -x * sp + z * cp;
    (y.atan2(dx), dx.hypot(y), dz)
}

/// The four corner trees as an RTK-GNSS survey gives them: each coordinate off by a seeded
/// Gaussian error of `corner_gnss_sigma_m` (exact when `None`).
pub fn survey_corners(
    corners: crate::grove::CornerTrees,
    realism: &Realism,
    seed: u64,
) -> crate::grove::CornerTrees {
    let Some(sigma) = realism.corner_gnss_sigma_m else {
        return corners;
    };
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(
        seed ^ 0x6E55u64.rotate_left(36),
    );
    let mut off = |p: Point| -> Point {
        let mut g =
            || -> f64 { rand_distr::Distribution::sample(&rand_distr::StandardNormal, &mut rng) };
        [p[0] + sigma * g(), p[1] + sigma * g()]
    };
    crate::grove::CornerTrees {
        first_row_start: off(corners.first_row_start),
        first_row_end: off(corners.first_row_end),
        last_row_start: off(corners.last_row_start),
        last_row_end: off(corners.last_row_end),
    }
}
