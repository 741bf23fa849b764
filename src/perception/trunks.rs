//! Trunk detection in one scan: segmentation into clusters of consecutive echoes, and a
//! maximum-a-posteriori circle fit per cluster that estimates the trunk *centre* (the laser
//! hits the bark, so the nearest echo is about one radius short of the centre).
//!
//! Each cluster's points `p_i` are fitted by Gauss-Newton on
//! `sum_i (|p_i - c| - r)^2 / s^2 + (r - r0)^2 / s_r^2`: a free circle fit when the arc is
//! well covered (near trunks, many beams), falling back smoothly on the prior radius `r0` when
//! only one to three beams hit (far trunks), where the centre is then `range + r0` along the
//! beam.

use super::Error;
use super::settings::PerceptionSettings;
use crate::grove::Point;
use crate::perception::LaserScan;
use serde::{Deserialize, Serialize};

/// A trunk candidate in the robot's body frame (x forward, y left; the sensor frame moved by
/// [`PerceptionSettings::mount`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Trunk {
    /// Estimated centre, metres.
    pub centre: Point,
    /// Estimated radius, metres.
    pub radius_m: f64,
    /// Information the echoes alone carry on the radius (1 / m^2: the inverse variance of a
    /// radius fitted without the prior, the centre being free); 0 when the radius is the prior
    /// (one echo, or a degenerate fit). Lets later steps pool one trunk's radius over scans.
    #[serde(default)]
    pub radius_info: f64,
    /// The prior trunk radius the centre was estimated with, metres.
    #[serde(default)]
    pub prior_radius_m: f64,
    /// Derivative of the centre with respect to that prior radius, metres per metre: a better
    /// radius `r` for this trunk (learnt from other scans) moves the centre to about
    /// `centre + (r - prior_radius_m) * centre_per_radius`. About the unit bearing for a trunk
    /// hit by one beam (more where the beam grazes it), near zero when the echoes fix the
    /// radius themselves.
    #[serde(default)]
    pub centre_per_radius: Point,
    /// Number of echoes in the cluster.
    pub beams: usize,
    /// The scan's angle between beams, radians (0: unknown). A trunk of radius `r` whose
    /// centre is `d` away is hit by `2 asin(r / d) / increment` beams on average, which lets
    /// later steps estimate a trunk too thin for its echoes to fix its radius.
    #[serde(default)]
    pub beam_increment_rad: f64,
    /// The cluster touches the edge of the field of view or a nearer object (partly hidden).
    pub partial: bool,
}

/// Check that a scan's geometry is usable (ranges may be NaN or >= range_max: no echo).
pub fn validate_scan(scan: &LaserScan) -> Result<(), Error> {
    let bad = |why: String| {
        Err(Error::InvalidScan {
            stamp_s: scan.stamp_s,
            why,
        })
    };
    if scan.ranges_m.is_empty() {
        return bad("no beams".into());
    }
    if !(scan.angle_min_rad.is_finite()
        && scan.angle_increment_rad.is_finite()
        && scan.angle_increment_rad > 0.0)
    {
        return bad(format!(
            "angle_min {} rad, increment {} rad: need finite values and a positive increment",
            scan.angle_min_rad, scan.angle_increment_rad
        ));
    }
    if !(scan.range_max_m.is_finite() && scan.range_max_m > 0.0) {
        return bad(format!("range_max {} m must be positive", scan.range_max_m));
    }
    if !(scan.range_min_m.is_finite() && scan.range_min_m >= 0.0) {
        return bad(format!("range_min {} m must be >= 0", scan.range_min_m));
    }
    if let Some(i) = scan.ranges_m.iter().position(|r| *r < 0.0) {
        return bad(format!(
            "beam {i} has a negative range {}",
            scan.ranges_m[i]
        ));
    }
    Ok(())
}

/// Detect trunk candidates in a scan, in the robot's body frame ([`PerceptionSettings::mount`]
/// moves them from the scanner's frame).
pub fn detect_trunks(scan: &LaserScan, settings: &PerceptionSettings) -> Result<Vec<Trunk>, Error> {
    validate_scan(scan)?;
    let n = scan.ranges_m.len();
    let inc = scan.angle_increment_rad;
    let valid = |r: f64| r.is_finite() && r >= scan.range_min_m && r > 0.0 && r < scan.range_max_m;
    let point = |i: usize| {
        let a = scan.angle_min_rad + i as f64 * inc;
        let r = scan.ranges_m[i];
        [r * a.cos(), r * a.sin()]
    };
    let mut out = Vec::new();
    let mut i = 0;
    let mut pts: Vec<Point> = Vec::with_capacity(64);
    while i < n {
        if !valid(scan.ranges_m[i]) {
            i += 1;
            continue;
        }
        let start = i;
        pts.clear();
        pts.push(point(i));
        let mut j = i + 1;
        while j < n && valid(scan.ranges_m[j]) {
            let p = point(j);
            let Some(q) = pts.last() else { break };
            let gap = settings.segment_gap_m.max(2.5 * scan.ranges_m[j] * inc);
            if (p[0] - q[0]).hypot(p[1] - q[1]) > gap {
                break;
            }
            pts.push(p);
            j += 1;
        }
        let end = j - 1;
        i = j;
        let (first, last) = (pts[0], pts[pts.len() - 1]);
        let chord = (first[0] - last[0]).hypot(first[1] - last[1]);
        if chord > 2.0 * settings.max_trunk_radius_m {
            continue;
        }
        // Partly hidden: at the edge of the field of view, or a neighbour beam is nearer.
        let near_range = scan.ranges_m[start].min(scan.ranges_m[end]);
        let nearer = |k: usize| valid(scan.ranges_m[k]) && scan.ranges_m[k] < near_range;
        let partial = start == 0 || end == n - 1 || nearer(start - 1) || nearer(end + 1);
        let centre_at = |r0: f64| -> Option<(Point, f64, f64)> {
            let s = PerceptionSettings {
                trunk_radius_m: r0,
                ..settings.clone()
            };
            if pts.len() <= FEW_BEAMS {
                few_beam_centre(scan, start, end, &s).map(|(c, r)| (c, r, 0.0))
            } else {
                fit_circle_info(&pts, &s)
            }
        };
        // Too few echoes for a trunk at this distance (a post or a weed stem), when the
        // distance allows judging: a trunk of the prior radius would give `expected` beams.
        let dist = 0.5 * (scan.ranges_m[start] + scan.ranges_m[end]) + settings.trunk_radius_m;
        let expected = 2.0 * (settings.trunk_radius_m / dist).min(1.0).asin() / inc;
        if !partial && expected >= 3.0 && (pts.len() as f64) < 0.5 * expected {
            continue;
        }
        let r0 = settings.trunk_radius_m;
        if let Some(t) = centre_at(r0) {
            let wr = 1.0 / settings.trunk_radius_sigma_m.powi(2);
            let slope = if pts.len() > SLOPE_BY_DIFFERENCE && t.2 > 0.0 {
                // The echoes fix the radius: the prior only shrinks it by wr / (info + wr),
                // which moves the centre along the bearing by as much.
                let d = t.0[0].hypot(t.0[1]).max(1e-9);
                let k = wr / (t.2 + wr) / d;
                [t.0[0] * k, t.0[1] * k]
            } else {
                // Central difference over +-10 % of the prior radius.
                let h = 0.1 * r0;
                match (centre_at(r0 + h), centre_at(r0 - h)) {
                    (Some(a), Some(b)) => {
                        [(a.0[0] - b.0[0]) / (2.0 * h), (a.0[1] - b.0[1]) / (2.0 * h)]
                    }
                    _ => [0.0, 0.0],
                }
            };
            // A derivative beyond the bound says the perturbed fits left the linear range (the
            // tangent case of two echoes a prior diameter apart): no correction.
            let slope = if slope[0].hypot(slope[1]) <= MAX_CENTRE_PER_RADIUS {
                slope
            } else {
                [0.0, 0.0]
            };
            out.push(Trunk {
                centre: t.0,
                radius_m: t.1,
                radius_info: t.2,
                prior_radius_m: r0,
                centre_per_radius: slope,
                beams: pts.len(),
                beam_increment_rad: inc,
                partial,
            });
        }
    }
    let mount = &settings.mount;
    if !mount.is_identity() {
        for t in &mut out {
            t.centre = mount.to_body(t.centre);
            t.centre_per_radius = mount.rotate(t.centre_per_radius);
        }
    }
    Ok(out)
}

/// Clusters of more echoes get [`Trunk::centre_per_radius`] in closed form (the radius is the
/// data's); smaller ones by refitting with a perturbed prior radius.
const SLOPE_BY_DIFFERENCE: usize = 4;

/// The largest [`Trunk::centre_per_radius`] taken as a derivative, metres per metre: two
/// echoes a chord `k` apart on a circle of radius `r` move the centre by `r / sqrt(r^2 -
/// k^2 / 4)` per metre of radius, 20 at `k = 0.9987 (2 r)`; beyond it the central difference
/// over +-10 % of the prior radius moves the centre by more than two prior radii and is no
/// derivative.
const MAX_CENTRE_PER_RADIUS: f64 = 20.0;

/// Clusters of at most this many echoes use [`few_beam_centre`].
const FEW_BEAMS: usize = 1;

/// Centre of a trunk hit by only a few beams (beams `start..=end`), with the prior radius
/// `r0`: the centre's bearing is the middle of the bearings compatible with the hits and with
/// the misses on either side (a beam at bearing `a` hits iff `|a - b| < asin(r0 / d)`), and its
/// distance solves `|t u(a) - d u(b)| = r0` for each hit range `t`, averaged. Unlike "nearest
/// echo + r0" this has no outward bias when a beam grazes the trunk off-centre.
fn few_beam_centre(
    scan: &LaserScan,
    start: usize,
    end: usize,
    settings: &PerceptionSettings,
) -> Option<(Point, f64)> {
    let r0 = settings.trunk_radius_m;
    let inc = scan.angle_increment_rad;
    let angle = |i: usize| scan.angle_min_rad + i as f64 * inc;
    let hits = &scan.ranges_m[start..=end];
    let mean_t = hits.iter().sum::<f64>() / hits.len() as f64;
    let d_est = mean_t + r0;
    if d_est <= r0 {
        return None;
    }
    let h = (r0 / d_est).asin();
    // A neighbour beam constrains the bearing unless it hit something nearer (an occluder).
    let misses = |k: usize| {
        let r = scan.ranges_m[k];
        !(r.is_finite() && r >= scan.range_min_m && r < scan.range_max_m && r < mean_t)
    };
    let mut lo = angle(end) - h;
    let mut hi = angle(start) + h;
    if start > 0 && misses(start - 1) {
        lo = lo.max(angle(start - 1) + h);
    }
    if end + 1 < scan.ranges_m.len() && misses(end + 1) {
        hi = hi.min(angle(end + 1) - h);
    }
    let (lo, hi) = if lo <= hi {
        (lo, hi)
    } else {
        let mid = (angle(start) + angle(end)) / 2.0;
        (mid, mid)
    };
    let b = (lo + hi) / 2.0;
    // The distance, averaged over the compatible bearings (the centre's bearing is uniform
    // there): the distance at the middle bearing alone is the largest, hence biased.
    const STEPS: usize = 8;
    let mut d = 0.0;
    for step in 0..STEPS {
        let bk = lo + (hi - lo) * (step as f64 + 0.5) / STEPS as f64;
        for (k, &t) in hits.iter().enumerate() {
            let delta = angle(start + k) - bk;
            d += t * delta.cos() + (r0 * r0 - (t * delta.sin()).powi(2)).max(0.0).sqrt();
        }
    }
    d /= (STEPS * hits.len()) as f64;
    d.is_finite().then(|| ([d * b.cos(), d * b.sin()], r0))
}

/// MAP circle fit of a cluster (see the module docs); `None` if it degenerates.
pub fn fit_circle(pts: &[Point], settings: &PerceptionSettings) -> Option<(Point, f64)> {
    fit_circle_info(pts, settings).map(|(c, r, _)| (c, r))
}

/// [`fit_circle`] with the echoes' information on the radius ([`Trunk::radius_info`]).
///
/// Gauss-Newton from one prior radius beyond the echoes' mean. A fit is kept only if it lies
/// in the physical range (radius within `(0.2 r0, max_trunk_radius_m]`, centre beyond the
/// echoes) and every echo lies on its bark to half the prior radius: two echoes farther apart
/// than the fitted diameter leave the normal matrix nearly singular along their bisector, and
/// full steps then end metres away from the echoes. Such a cluster is refitted with steps cut
/// to half the prior radius; if that fails too, the centre is the nearest echo plus `r0`
/// along its beam.
fn fit_circle_info(pts: &[Point], settings: &PerceptionSettings) -> Option<(Point, f64, f64)> {
    let m = pts.len() as f64;
    if pts.is_empty() {
        return None;
    }
    let mean = pts
        .iter()
        .fold([0.0, 0.0], |a, p| [a[0] + p[0] / m, a[1] + p[1] / m]);
    let dist = mean[0].hypot(mean[1]);
    if dist <= 0.0 {
        return None;
    }
    let r0 = settings.trunk_radius_m;
    let w = 1.0 / settings.range_sigma_m.powi(2);
    let u = [mean[0] / dist, mean[1] / dist];
    let start = [mean[0] + r0 * u[0], mean[1] + r0 * u[1]];
    let ok = |(c, r): (Point, f64)| {
        c.iter().all(|v| v.is_finite())
            && r > 0.2 * r0
            && r <= settings.max_trunk_radius_m
            && c[0].hypot(c[1]) > dist
            && pts
                .iter()
                .all(|p| ((p[0] - c[0]).hypot(p[1] - c[1]) - r).abs() <= 0.5 * r0)
    };
    let fit = match gauss_newton(pts, settings, start, None, 12)? {
        f if ok(f) => Some(f),
        _ => gauss_newton(pts, settings, start, Some(0.5 * r0), 40).filter(|f| ok(*f)),
    };
    if let Some((c, r)) = fit {
        Some((c, r, radius_information(pts, c, w)))
    } else {
        // Fixed-radius fallback: nearest echo plus r0 along its beam.
        let near = pts
            .iter()
            .min_by(|a, b| a[0].hypot(a[1]).total_cmp(&b[0].hypot(b[1])))?;
        let nd = near[0].hypot(near[1]);
        let k = (nd + r0) / nd;
        Some(([near[0] * k, near[1] * k], r0, 0.0))
    }
}

/// Gauss-Newton on the MAP objective of the module docs from the centre `start` and the
/// prior radius, at most `iterations` steps, each cut to `max_step` (centre and radius) when
/// given; `None` if a step is singular or an echo sits on the centre.
fn gauss_newton(
    pts: &[Point],
    settings: &PerceptionSettings,
    start: Point,
    max_step: Option<f64>,
    iterations: usize,
) -> Option<(Point, f64)> {
    let r0 = settings.trunk_radius_m;
    let w = 1.0 / settings.range_sigma_m.powi(2);
    let wr = 1.0 / settings.trunk_radius_sigma_m.powi(2);
    let mut c = start;
    let mut r = r0;
    for _ in 0..iterations {
        // Normal equations A d = -g for (cx, cy, r).
        let mut a = [[0.0f64; 3]; 3];
        let mut g = [0.0f64; 3];
        for p in pts {
            let v = [p[0] - c[0], p[1] - c[1]];
            let d = v[0].hypot(v[1]);
            if d <= 1e-12 {
                return None;
            }
            let e = d - r;
            let jac = [-v[0] / d, -v[1] / d, -1.0];
            for k in 0..3 {
                g[k] += w * jac[k] * e;
                for l in 0..3 {
                    a[k][l] += w * jac[k] * jac[l];
                }
            }
        }
        a[2][2] += wr;
        g[2] += wr * (r - r0);
        // Tiny damping keeps a one-point cluster (rank 1 in c) solvable: it stays on the beam.
        for (k, row) in a.iter_mut().enumerate() {
            row[k] += 1e-6 * w.max(1.0) * 1e-6;
        }
        let mut d = solve3(a, [-g[0], -g[1], -g[2]])?;
        if let Some(max) = max_step {
            let step = d[0].hypot(d[1]).max(d[2].abs());
            if step > max {
                d = d.map(|x| x * max / step);
            }
        }
        c[0] += d[0];
        c[1] += d[1];
        r += d[2];
        if d[0].abs() + d[1].abs() + d[2].abs() < 1e-9 {
            break;
        }
    }
    Some((c, r))
}

/// The echoes' information on the radius at the fitted centre `c`: the Schur complement
/// `A_rr - A_rc A_cc^-1 A_cr` of the data-only Gauss-Newton matrix (weight `w` per echo).
fn radius_information(pts: &[Point], c: Point, w: f64) -> f64 {
    let mut a = [[0.0f64; 3]; 3];
    for p in pts {
        let v = [p[0] - c[0], p[1] - c[1]];
        let d = v[0].hypot(v[1]);
        if d <= 1e-12 {
            return 0.0;
        }
        let jac = [-v[0] / d, -v[1] / d, -1.0];
        for k in 0..3 {
            for l in 0..3 {
                a[k][l] += w * jac[k] * jac[l];
            }
        }
    }
    let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
    // Fewer than three echoes (or collinear ones) leave the centre and radius confounded.
    if !(det.is_finite() && det > 1e-9 * (a[0][0] + a[1][1]).powi(2)) {
        return 0.0;
    }
    let (b0, b1) = (a[0][2], a[1][2]);
    let q = (a[1][1] * b0 * b0 - 2.0 * a[0][1] * b0 * b1 + a[0][0] * b1 * b1) / det;
    let info = a[2][2] - q;
    if info.is_finite() { info.max(0.0) } else { 0.0 }
}

fn solve3(a: [[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let det = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(a);
    if !d.is_finite() || d.abs() < 1e-300 {
        return None;
    }
    let mut x = [0.0; 3];
    for (k, xk) in x.iter_mut().enumerate() {
        let mut m = a;
        for row in 0..3 {
            m[row][k] = b[row];
        }
        *xk = det(m) / d;
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::dist;

    /// A noise-free scan of one trunk of radius `r` centred at `c` (sensor at the origin).
    fn scan_of(c: Point, r: f64, increment_deg: f64) -> LaserScan {
        let inc = increment_deg.to_radians();
        let n = (180.0 / increment_deg) as usize + 1;
        let amin = -std::f64::consts::FRAC_PI_2;
        let ranges = (0..n)
            .map(|i| {
                let a = amin + i as f64 * inc;
                let u = [a.cos(), a.sin()];
                // |t u - c| = r: t^2 - 2 t (u.c) + |c|^2 - r^2 = 0, nearest root.
                let b = u[0] * c[0] + u[1] * c[1];
                let disc = b * b - (c[0] * c[0] + c[1] * c[1] - r * r);
                if disc >= 0.0 && b > 0.0 {
                    b - disc.sqrt()
                } else {
                    f64::NAN
                }
            })
            .collect();
        LaserScan {
            stamp_s: 0.0,
            angle_min_rad: amin,
            angle_increment_rad: inc,
            range_min_m: 0.0,
            range_max_m: 30.0,
            ranges_m: ranges,
        }
    }

    #[test]
    fn near_trunk_fixes_its_radius_and_far_one_reports_how_its_centre_moves() {
        let s = PerceptionSettings::default();
        // Near, many echoes: the radius is the data's, the prior hardly moves the centre.
        let c = [2.0, 2.2];
        let t = detect_trunks(&scan_of(c, 0.18, 1.0), &s).unwrap();
        assert_eq!(t.len(), 1);
        let t = t[0];
        assert!(t.beams >= 4, "{} beams", t.beams);
        assert!(t.radius_info > 1e4, "info {}", t.radius_info);
        assert!((t.radius_m - 0.18).abs() < 0.005, "radius {}", t.radius_m);
        let slope = t.centre_per_radius[0].hypot(t.centre_per_radius[1]);
        assert!(slope < 0.3, "slope {slope}");
        assert_eq!(t.prior_radius_m, 0.15);
        // Far, one or two echoes: the prior radius sets the centre; moving to the true radius
        // along the reported derivative brings it closer to the truth.
        let c = [9.5, 1.3];
        let t = detect_trunks(&scan_of(c, 0.18, 1.0), &s).unwrap();
        assert_eq!(t.len(), 1);
        let t = t[0];
        assert!(t.beams <= 2, "{} beams", t.beams);
        // Two echoes cannot separate the radius from the centre: (almost) no information.
        assert!(t.radius_info < 100.0, "info {}", t.radius_info);
        let slope = t.centre_per_radius;
        assert!(slope[0] * c[0] + slope[1] * c[1] > 0.5 * dist(c, [0.0, 0.0]));
        let moved = [t.centre[0] + 0.03 * slope[0], t.centre[1] + 0.03 * slope[1]];
        assert!(
            dist(moved, c) < dist(t.centre, c),
            "{moved:?} vs {:?}",
            t.centre
        );
    }

    /// Two echoes about a prior diameter apart (seed 20 of the default run, a trunk 17 m away):
    /// Gauss-Newton's full steps went 1.8 m beyond the echoes at 90 % of the prior radius, and
    /// the central difference made the centre move 54 km per metre of radius.
    #[test]
    fn two_echoes_a_diameter_apart_keep_their_centre_on_the_bark() {
        let pts = [
            [17.232_198_478_363_37, 2.729_312_111_556_908],
            [17.204_591_445_123_274, 3.033_633_663_841_273],
        ];
        let prior = 0.149_737_765_395_479_26;
        for r0 in [0.9 * prior, prior, 1.1 * prior] {
            let s = PerceptionSettings {
                trunk_radius_m: r0,
                ..PerceptionSettings::default()
            };
            let (c, r) = fit_circle(&pts, &s).unwrap();
            for p in pts {
                assert!(
                    (dist(p, c) - r).abs() <= 0.5 * r0,
                    "r0 {r0}: centre {c:?} radius {r} is {} m from echo {p:?}",
                    dist(p, c)
                );
            }
        }
        // The same cluster in a scan (1-degree beams from -90 degrees; beams 98-101).
        let mut ranges = vec![f64::NAN; 181];
        ranges[98..=101].copy_from_slice(&[21.416, 17.447, 17.47, 32.767]);
        let scan = LaserScan {
            stamp_s: 0.0,
            angle_min_rad: -std::f64::consts::FRAC_PI_2,
            angle_increment_rad: 1f64.to_radians(),
            range_min_m: 0.0,
            range_max_m: 32.767,
            ranges_m: ranges,
        };
        let s = PerceptionSettings {
            trunk_radius_m: prior,
            ..PerceptionSettings::default()
        };
        let trunks = detect_trunks(&scan, &s).unwrap();
        let t = trunks
            .iter()
            .find(|t| t.beams == 2 && dist(t.centre, pts[0]) < 0.5)
            .expect("the two-echo trunk");
        let slope = t.centre_per_radius[0].hypot(t.centre_per_radius[1]);
        assert!(slope <= MAX_CENTRE_PER_RADIUS, "slope {slope}");
    }
}
