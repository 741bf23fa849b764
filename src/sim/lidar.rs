//! 2-D LiDAR model: ray casting against circles with field of view, angular resolution, range
//! limits, statistical and systematic range error, angle noise, dropouts and occlusion.

use super::Error;
use super::world::World;
use crate::perception::LaserScan;
use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// A zero-mean random error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Noise {
    /// No error.
    None,
    /// Uniform on [-half_width, +half_width].
    Uniform {
        /// Half width (metres or radians).
        half_width: f64,
    },
    /// Normal with standard deviation `sigma`.
    Gaussian {
        /// Standard deviation (metres or radians).
        sigma: f64,
    },
}

impl Noise {
    fn scale(self) -> f64 {
        match self {
            Noise::None => 0.0,
            Noise::Uniform { half_width } => half_width,
            Noise::Gaussian { sigma } => sigma,
        }
    }

    /// Standard deviation of the error.
    pub fn sigma(self) -> f64 {
        match self {
            Noise::None => 0.0,
            Noise::Uniform { half_width } => half_width / 3f64.sqrt(),
            Noise::Gaussian { sigma } => sigma,
        }
    }

    fn sample<R: Rng + ?Sized>(self, rng: &mut R) -> f64 {
        match self {
            Noise::None => 0.0,
            Noise::Uniform { half_width } => {
                if half_width > 0.0 {
                    rng.random_range(-half_width..=half_width)
                } else {
                    0.0
                }
            }
            Noise::Gaussian { sigma } => {
                let z: f64 = rand_distr::Distribution::sample(&rand_distr::StandardNormal, rng);
                sigma * z
            }
        }
    }
}

/// Named scanner models (figures from the vendors' data sheets, as listed in
/// docs/simulator.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum SensorPreset {
    /// MobileSim's SICK LMS-200 (the paper's): 181 beams over 180 deg, 32.767 m, uniform
    /// +-5 mm range and +-0.0007 rad angle noise, 10 Hz.
    Lms200,
    /// SICK LMS1xx (LMS111): 541 beams over 270 deg (0.5 deg), 20 m, 25 Hz, statistical
    /// 12 mm (Gaussian) and a systematic +20 mm range bias.
    Lms1xx,
    /// Hokuyo UTM-30LX: 1081 beams over 270 deg (0.25 deg), 30 m, 40 Hz, 10 mm Gaussian.
    Utm30lx,
}

impl SensorPreset {
    /// CLI name (`lms200`, `lms1xx`, `utm30lx`).
    pub fn name(self) -> &'static str {
        match self {
            SensorPreset::Lms200 => "lms200",
            SensorPreset::Lms1xx => "lms1xx",
            SensorPreset::Utm30lx => "utm30lx",
        }
    }

    /// Look a preset up by its CLI name.
    pub fn from_name(name: &str) -> Option<SensorPreset> {
        [
            SensorPreset::Lms200,
            SensorPreset::Lms1xx,
            SensorPreset::Utm30lx,
        ]
        .into_iter()
        .find(|p| p.name() == name)
    }

    /// The preset's settings.
    pub fn settings(self) -> LidarSettings {
        match self {
            SensorPreset::Lms200 => LidarSettings::default(),
            SensorPreset::Lms1xx => LidarSettings {
                beams: 541,
                angle_min_rad: -0.75 * PI,
                angle_increment_rad: 0.5f64.to_radians(),
                range_min_m: 0.5,
                range_max_m: 20.0,
                rate_hz: 25.0,
                range_noise: Noise::Gaussian { sigma: 0.012 },
                range_bias_m: 0.02,
                angle_noise: Noise::Uniform { half_width: 0.0007 },
                dropout_prob: 0.0,
                range_resolution_m: 0.001,
            },
            SensorPreset::Utm30lx => LidarSettings {
                beams: 1081,
                angle_min_rad: -0.75 * PI,
                angle_increment_rad: 0.25f64.to_radians(),
                range_min_m: 0.1,
                range_max_m: 30.0,
                rate_hz: 40.0,
                range_noise: Noise::Gaussian { sigma: 0.01 },
                range_bias_m: 0.0,
                angle_noise: Noise::Uniform { half_width: 0.0007 },
                dropout_prob: 0.0,
                range_resolution_m: 0.001,
            },
        }
    }
}

/// A 2-D scanner. The sensor sits at the robot's origin looking along its x axis; beam `i`
/// points at `angle_min_rad + i * angle_increment_rad` (counter-clockwise).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LidarSettings {
    /// Number of beams (1..=10000). Default 181.
    pub beams: usize,
    /// Bearing of the first beam, radians. Default -pi/2.
    pub angle_min_rad: f64,
    /// Angle between beams, radians. Default 1 deg.
    pub angle_increment_rad: f64,
    /// Minimum valid range, metres. Default 0.
    pub range_min_m: f64,
    /// Maximum range (reported for "no echo"), metres. Default 32.767.
    pub range_max_m: f64,
    /// Scan rate, hertz (also the control rate). Default 10.
    pub rate_hz: f64,
    /// Statistical range error, metres. Default uniform +-0.005.
    pub range_noise: Noise,
    /// Systematic range error added to every echo, metres. Default 0.
    pub range_bias_m: f64,
    /// Beam direction error, radians. Default uniform +-0.0007.
    pub angle_noise: Noise,
    /// Probability that a beam returns no echo. Default 0.
    pub dropout_prob: f64,
    /// Range quantum of the output, metres (0: none). Default 0.001.
    pub range_resolution_m: f64,
}

impl Default for LidarSettings {
    fn default() -> Self {
        LidarSettings {
            beams: 181,
            angle_min_rad: -PI / 2.0,
            angle_increment_rad: PI / 180.0,
            range_min_m: 0.0,
            range_max_m: 32.767,
            rate_hz: 10.0,
            range_noise: Noise::Uniform { half_width: 0.005 },
            range_bias_m: 0.0,
            angle_noise: Noise::Uniform { half_width: 0.0007 },
            dropout_prob: 0.0,
            range_resolution_m: 0.001,
        }
    }
}

impl LidarSettings {
    /// Check every field's range.
    pub fn validate(&self) -> Result<(), Error> {
        let bad = |what: &'static str, why: String| Err(Error::InvalidSettings { what, why });
        if !(1..=10_000).contains(&self.beams) {
            return bad(
                "lidar.beams",
                format!("{}: must be in 1..=10000", self.beams),
            );
        }
        if !(self.angle_increment_rad.is_finite() && self.angle_increment_rad > 0.0) {
            return bad(
                "lidar.angle_increment_rad",
                format!("{}: must be positive", self.angle_increment_rad),
            );
        }
        let fov = self.angle_increment_rad * (self.beams - 1) as f64;
        if fov > 2.0 * PI - self.angle_increment_rad + 1e-9 {
            return bad(
                "lidar.beams",
                format!(
                    "the beams span {:.1} deg, more than a full turn",
                    fov.to_degrees()
                ),
            );
        }
        if !(self.angle_min_rad.is_finite() && self.angle_min_rad >= -PI - 1e-9)
            || self.angle_min_rad + fov > PI + 1e-9
        {
            return bad(
                "lidar.angle_min_rad",
                format!(
                    "beams from {} rad over {} rad leave [-pi, pi]",
                    self.angle_min_rad, fov
                ),
            );
        }
        if !(self.range_max_m.is_finite() && self.range_max_m > 0.0 && self.range_max_m <= 1000.0) {
            return bad(
                "lidar.range_max_m",
                format!("{}: must be in (0, 1000]", self.range_max_m),
            );
        }
        if !(self.range_min_m.is_finite()
            && self.range_min_m >= 0.0
            && self.range_min_m < self.range_max_m)
        {
            return bad(
                "lidar.range_min_m",
                format!("{}: must be in [0, range_max_m)", self.range_min_m),
            );
        }
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0 && self.rate_hz <= 1000.0) {
            return bad(
                "lidar.rate_hz",
                format!("{}: must be in (0, 1000]", self.rate_hz),
            );
        }
        for (what, n) in [
            ("lidar.range_noise", self.range_noise),
            ("lidar.angle_noise", self.angle_noise),
        ] {
            let s = n.scale();
            if !(0.0..1.0).contains(&s) {
                return bad(what, format!("scale {s}: must be in [0, 1)"));
            }
        }
        if !(self.range_bias_m.is_finite() && self.range_bias_m.abs() < 1.0) {
            return bad(
                "lidar.range_bias_m",
                format!("{}: must be below 1 m in size", self.range_bias_m),
            );
        }
        if !(0.0..1.0).contains(&self.dropout_prob) {
            return bad(
                "lidar.dropout_prob",
                format!("{}: must be in [0, 1)", self.dropout_prob),
            );
        }
        if !(self.range_resolution_m.is_finite()
            && self.range_resolution_m >= 0.0
            && self.range_resolution_m < 0.1)
        {
            return bad(
                "lidar.range_resolution_m",
                format!("{}: must be in [0, 0.1)", self.range_resolution_m),
            );
        }
        Ok(())
    }

    /// The range a beam reports for the true distance `t` (`None`: no return, or a
    /// dropped one) with range noise `noise`: biased, quantised to `range_resolution_m`,
    /// at most `range_max_m` (which also stands for no return).
    fn reading(&self, t: Option<f64>, noise: f64) -> f64 {
        let Some(t) = t else {
            return self.range_max_m;
        };
        let r = (t + self.range_bias_m + noise).max(0.0);
        let quantum = self.range_resolution_m;
        let r = if quantum > 0.0 {
            (r / quantum).round() * quantum
        } else {
            r
        };
        r.min(self.range_max_m)
    }

    /// A scan at `stamp_s` with these settings' beam layout and `ranges_m`.
    fn laser_scan(&self, stamp_s: f64, ranges_m: Vec<f64>) -> LaserScan {
        LaserScan {
            stamp_s,
            angle_min_rad: self.angle_min_rad,
            angle_increment_rad: self.angle_increment_rad,
            range_min_m: self.range_min_m,
            range_max_m: self.range_max_m,
            ranges_m,
        }
    }
}

/// Distance along the unit ray `(o, u)` to the circle `(c, r)`, if it hits from outside.
pub fn ray_circle(o: [f64; 2], u: [f64; 2], c: [f64; 2], r: f64) -> Option<f64> {
    let f = [c[0] - o[0], c[1] - o[1]];
    let t_ca = f[0] * u[0] + f[1] * u[1];
    let d2 = f[0] * f[0] + f[1] * f[1] - t_ca * t_ca;
    let r2 = r * r;
    if t_ca <= 0.0 || d2 > r2 {
        return None;
    }
    let t = t_ca - (r2 - d2).sqrt();
    (t > 0.0).then_some(t)
}

/// Exact (noise-free) ranges of every beam from sensor pose `(x, y, theta)`, `None` for no
/// echo within `range_max`; `angles` are the beam bearings in the sensor frame.
pub fn cast(world: &World, pose: [f64; 3], angles: &[f64], range_max: f64) -> Vec<Option<f64>> {
    let mut out: Vec<Option<f64>> = vec![None; angles.len()];
    let (Some(&a0), Some(&a1)) = (angles.first(), angles.last()) else {
        return out;
    };
    let n = angles.len();
    let inc = if n > 1 {
        (a1 - a0) / (n - 1) as f64
    } else {
        1.0
    };
    let o = [pose[0], pose[1]];
    let dirs: Vec<[f64; 2]> = angles
        .iter()
        .map(|a| [(pose[2] + a).cos(), (pose[2] + a).sin()])
        .collect();
    world.for_each_near(o, range_max, |c| {
        let f = [c.centre[0] - o[0], c.centre[1] - o[1]];
        let d = f[0].hypot(f[1]);
        if d <= c.radius_m || d - c.radius_m >= range_max {
            return;
        }
        let half = (c.radius_m / d).asin();
        let bearing = crate::geometry::wrap_angle(f[1].atan2(f[0]) - pose[2]);
        // Beams whose nominal bearing is within the circle's angular extent (+ a margin for
        // angle noise and for fields of view that wrap at +-pi).
        for shift in [0.0, 2.0 * PI, -2.0 * PI] {
            let b = bearing + shift;
            let lo = ((b - half - a0) / inc).floor() as i64 - 1;
            let hi = ((b + half - a0) / inc).ceil() as i64 + 1;
            let lo = lo.max(0);
            let hi = hi.min(n as i64 - 1);
            for i in lo..=hi {
                let i = i as usize;
                if let Some(t) = ray_circle(o, dirs[i], c.centre, c.radius_m)
                    && t < range_max
                    && out[i].is_none_or(|prev| t < prev)
                {
                    out[i] = Some(t);
                }
            }
        }
    });
    out
}

/// Take one scan at `stamp_s` from the true robot pose `(x, y, theta)`.
pub fn scan<R: Rng + ?Sized>(
    settings: &LidarSettings,
    world: &World,
    pose: [f64; 3],
    stamp_s: f64,
    rng: &mut R,
) -> LaserScan {
    let angles: Vec<f64> = (0..settings.beams)
        .map(|i| {
            settings.angle_min_rad
                + i as f64 * settings.angle_increment_rad
                + settings.angle_noise.sample(rng)
        })
        .collect();
    let exact = cast(world, pose, &angles, settings.range_max_m);
    let ranges_m = exact
        .into_iter()
        .map(|hit| {
            let noise = settings.range_noise.sample(rng);
            let drop = settings.dropout_prob > 0.0 && rng.random::<f64>() < settings.dropout_prob;
            settings.reading(hit.filter(|_| !drop), noise)
        })
        .collect();
    settings.laser_scan(stamp_s, ranges_m)
}

/// One beam's nearest exact hits and its nearest edge straddled by the beam footprint.
#[derive(Clone, Copy)]
struct BeamHits {
    /// Nearest and second-nearest exact hits `(horizontal distance, circle index)`.
    first: Option<(f64, usize)>,
    second: Option<(f64, usize)>,
    /// Nearest object whose edge the footprint straddles: `(distance, coverage, index)`.
    edge: Option<(f64, f64, usize)>,
}

impl BeamHits {
    fn push(&mut self, t: f64, i: usize) {
        match self.first {
            Some((t1, _)) if t >= t1 => {
                if self.second.is_none_or(|(t2, _)| t < t2) {
                    self.second = Some((t, i));
                }
            }
            _ => {
                self.second = self.first;
                self.first = Some((t, i));
            }
        }
    }
}

/// Take one scan with the error sources of `realism` (the world built by
/// [`World::with_realism`]): the scan plane tilted by `tilt` (every beam cast along its
/// horizontal projection, its range the slant distance), non-circular leaning trunks cut at
/// the beam's height, and mixed pixels where the beam footprint (`beam_divergence_mrad`)
/// straddles an edge: the range returned is the coverage-weighted mean of the edge and the
/// nearest surface behind it (no surface behind: the edge's range when it covers at least half
/// the footprint, else no echo).
pub fn scan_realistic<R: Rng + ?Sized>(
    settings: &LidarSettings,
    world: &World,
    pose: [f64; 3],
    stamp_s: f64,
    tilt: &super::Tilt,
    realism: &super::Realism,
    rng: &mut R,
) -> LaserScan {
    let (roll, pitch) = tilt.total();
    let n = settings.beams;
    let o = [pose[0], pose[1]];
    let h = realism.scan_height_m;
    let div = realism.beam_divergence_mrad * 1e-3;
    // Per beam: world direction, slant factor, height gain per horizontal metre.
    let beams: Vec<([f64; 2], f64, f64)> = (0..n)
        .map(|i| {
            let beta = settings.angle_min_rad
                + i as f64 * settings.angle_increment_rad
                + settings.angle_noise.sample(rng);
            let (bh, s, dz) = super::tilted_beam(beta, roll, pitch);
            let (_, s0, dz0) = super::tilted_beam(beta, tilt.base_roll_rad, tilt.base_pitch_rad);
            let a = pose[2] + bh;
            ([a.cos(), a.sin()], s, dz / s - dz0 / s0)
        })
        .collect();
    let a0 = settings.angle_min_rad;
    let inc = settings.angle_increment_rad;
    let range_max = settings.range_max_m;
    let mut hits = vec![
        BeamHits {
            first: None,
            second: None,
            edge: None,
        };
        n
    ];
    world.for_each_near_indexed(o, range_max, |ci, c| {
        let shape = world.shape(ci);
        let centre = shape.map_or(c.centre, |s| s.centre_at(h));
        let reach = shape.map_or(c.radius_m, |s| s.max_radius());
        let f = [centre[0] - o[0], centre[1] - o[1]];
        let d = f[0].hypot(f[1]);
        if d <= reach || d - reach >= range_max {
            return;
        }
        let margin = reach + 0.5 * div * d;
        let half = (margin / d).min(1.0).asin() + roll.abs().max(pitch.abs()) + 0.02;
        let bearing = crate::geometry::wrap_angle(f[1].atan2(f[0]) - pose[2]);
        for shift in [0.0, 2.0 * PI, -2.0 * PI] {
            let b = bearing + shift;
            let lo = (((b - half - a0) / inc).floor() as i64 - 1).max(0);
            let hi = (((b + half - a0) / inc).ceil() as i64 + 1).min(n as i64 - 1);
            for i in lo..=hi {
                let i = i as usize;
                let (u, _, gain) = beams[i];
                let z = h + d * gain;
                let exact = match shape {
                    Some(s) => s.hit(o, u, z).map(|(t, _)| t),
                    None => ray_circle(o, u, c.centre, c.radius_m),
                };
                if let Some(t) = exact
                    && t < range_max
                {
                    hits[i].push(t, ci);
                }
                if div > 0.0 {
                    let cz = shape.map_or(c.centre, |s| s.centre_at(z));
                    let g = [cz[0] - o[0], cz[1] - o[1]];
                    let t_ca = g[0] * u[0] + g[1] * u[1];
                    if t_ca <= 0.0 {
                        continue;
                    }
                    let dca = (g[0] * g[0] + g[1] * g[1] - t_ca * t_ca).max(0.0).sqrt();
                    let w = 0.5 * div * t_ca;
                    let cover = 0.5 + (c.radius_m - dca) / (2.0 * w);
                    if cover > 0.0 && cover < 1.0 {
                        let t_edge = exact.unwrap_or(t_ca);
                        if hits[i].edge.is_none_or(|(te, _, _)| t_edge < te) {
                            hits[i].edge = Some((t_edge, cover, ci));
                        }
                    }
                }
            }
        }
    });
    let ranges_m = hits
        .iter()
        .zip(&beams)
        .map(|(bh, (_, s, _))| {
            let noise = settings.range_noise.sample(rng);
            let drop = settings.dropout_prob > 0.0 && rng.random::<f64>() < settings.dropout_prob;
            // The horizontal distance seen, after mixed pixels.
            let seen = match bh.edge {
                Some((te, cover, ci)) if bh.first.is_none_or(|(t1, _)| te <= t1 + 1e-9) => {
                    let behind = [bh.first, bh.second]
                        .into_iter()
                        .flatten()
                        .find(|(_, j)| *j != ci)
                        .map(|(t, _)| t);
                    match behind {
                        Some(tb) => Some(cover * te + (1.0 - cover) * tb),
                        None => (cover >= 0.5).then_some(te),
                    }
                }
                _ => bh.first.map(|(t, _)| t),
            };
            settings.reading(seen.filter(|_| !drop).map(|t| t / s), noise)
        })
        .collect();
    settings.laser_scan(stamp_s, ranges_m)
}
