//! Precision of a map: error ellipses from covariances, and blunder attribution from w-tests.

use std::collections::HashMap;

use super::types::TreeId;

/// A 1-sigma error ellipse.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ErrorEllipse {
    /// Semi-major axis, metres (square root of the larger eigenvalue).
    pub semi_major_m: f64,
    /// Semi-minor axis, metres.
    pub semi_minor_m: f64,
    /// Orientation of the major axis, radians counter-clockwise from the x (east) axis, in
    /// (-pi/2, pi/2].
    pub orientation_rad: f64,
}

/// The 1-sigma error ellipse of a 2 x 2 covariance (m^2). Negative round-off eigenvalues are
/// clamped to 0.
pub fn error_ellipse(cov: [[f64; 2]; 2]) -> ErrorEllipse {
    let (a, b, c) = (cov[0][0], 0.5 * (cov[0][1] + cov[1][0]), cov[1][1]);
    let mean = 0.5 * (a + c);
    let rad = (0.25 * (a - c) * (a - c) + b * b).sqrt();
    let l1 = (mean + rad).max(0.0);
    let l2 = (mean - rad).max(0.0);
    let orientation_rad = 0.5 * (2.0 * b).atan2(a - c);
    ErrorEllipse {
        semi_major_m: l1.sqrt(),
        semi_minor_m: l2.sqrt(),
        orientation_rad,
    }
}

/// Standard deviations `(sigma_x, sigma_y)` of a 2 x 2 covariance, metres.
pub fn sigmas(cov: [[f64; 2]; 2]) -> (f64, f64) {
    (cov[0][0].max(0.0).sqrt(), cov[1][1].max(0.0).sqrt())
}

/// Attribute flagged measurements to trees: every flagged measurement adds its |w| to each
/// tree it reads, then blames the tree with the largest total among its own trees (a
/// misdetected tree touches many flagged measurements; its neighbours touch few). Returns
/// the blamed trees.
pub fn blame(flagged: &[(f64, &[TreeId])]) -> Vec<TreeId> {
    let mut score: HashMap<TreeId, f64> = HashMap::new();
    for (w, trees) in flagged {
        for t in *trees {
            *score.entry(*t).or_default() += w.abs();
        }
    }
    let mut out: Vec<TreeId> = flagged
        .iter()
        .filter_map(|(_, trees)| {
            trees.iter().copied().max_by(|a, b| {
                let (sa, sb) = (score.get(a), score.get(b));
                sa.unwrap_or(&0.0)
                    .total_cmp(sb.unwrap_or(&0.0))
                    .then_with(|| b.cmp(a))
            })
        })
        .collect();
    out.sort();
    out.dedup();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ellipse_of_a_rotated_covariance() {
        // Axes 0.03 and 0.01 m, major axis at 30 deg.
        let (s, c) = (30f64.to_radians()).sin_cos();
        let (l1, l2) = (0.03f64.powi(2), 0.01f64.powi(2));
        let cov = [
            [c * c * l1 + s * s * l2, c * s * (l1 - l2)],
            [c * s * (l1 - l2), s * s * l1 + c * c * l2],
        ];
        let e = error_ellipse(cov);
        assert!((e.semi_major_m - 0.03).abs() < 1e-12);
        assert!((e.semi_minor_m - 0.01).abs() < 1e-12);
        assert!((e.orientation_rad - 30f64.to_radians()).abs() < 1e-12);
        let (sx, sy) = sigmas(cov);
        assert!((sx * sx - cov[0][0]).abs() < 1e-15 && (sy * sy - cov[1][1]).abs() < 1e-15);
    }

    #[test]
    fn blame_picks_the_common_tree() {
        let t = |pos| TreeId { row: 1, pos };
        let a = [t(2), t(3)];
        let b = [t(3), t(4)];
        let c = [t(1), t(3)];
        let d = [t(5), t(6)];
        let flagged = [(5.0, &a[..]), (4.0, &b[..]), (-6.0, &c[..]), (3.5, &d[..])];
        let blamed = blame(&flagged);
        assert!(blamed.contains(&t(3)));
        assert!(!blamed.contains(&t(2)) && !blamed.contains(&t(4)) && !blamed.contains(&t(1)));
        assert_eq!(blamed.len(), 2);
    }
}
