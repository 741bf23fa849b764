//! Maximum-likelihood fit of the paper's cosine density (Appendix A.2, eq. 33):
//! `f(x) ~ cos(2 pi (x - mu) / sigma) + 1`, the phase `mu` and spacing `sigma` of the tree
//! sites along a row from projected observations.
//!
//! With `theta_i = pi (x_i - mu) / sigma` the log-likelihood is, up to a constant,
//! `L = sum_i ln cos^2(theta_i)` (the normaliser over `[0, M]` is `M` for `M >> sigma`), and
//! `dL/dmu = 0`, `dL/dsigma = 0` are exactly eq. (33): `sum tan(theta_i) = 0` and
//! `sum x_i tan(theta_i) = 0`. We maximise `L` by Newton's method with a backtracking line
//! search, started from the periodogram maximum within a bracket around a prior spacing: every
//! sub-harmonic `sigma / m` fits peaked data equally well, so the spacing is kept within that
//! bracket.

use super::Error;
use std::f64::consts::PI;

/// Result of [`fit_cosine_density`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CosineFit {
    /// Phase: a peak of the density, reduced to `[0, sigma)`.
    pub mu: f64,
    /// Distance between consecutive peaks.
    pub sigma: f64,
    /// Newton iterations used.
    pub iterations: usize,
    /// Whether the gradient vanished to tolerance.
    pub converged: bool,
}

fn loglik(xs: &[f64], mu: f64, sigma: f64) -> f64 {
    xs.iter()
        .map(|&x| {
            let c = (PI * (x - mu) / sigma).cos();
            (c * c).max(1e-300).ln()
        })
        .sum()
}

/// Fit `mu` and `sigma` to the samples `xs`, starting from the spacing `sigma0` and keeping
/// `sigma` within `[sigma0 / bracket, sigma0 * bracket]` (`bracket > 1`, e.g. 1.4).
/// The start is the periodogram maximum in the bracket and its circular-mean phase.
pub fn fit_cosine_density(xs: &[f64], sigma0: f64, bracket: f64) -> Result<CosineFit, Error> {
    if xs.len() < 2 {
        return Err(Error::TooFewSamples {
            need: 2,
            got: xs.len(),
        });
    }
    if !(sigma0.is_finite() && sigma0 > 0.0 && bracket.is_finite() && bracket > 1.0) {
        return Err(Error::InvalidSettings {
            what: "sigma0",
            why: format!(
                "prior spacing {sigma0} with bracket {bracket}: need sigma0 > 0, bracket > 1"
            ),
        });
    }
    let (lo, hi) = (sigma0 / bracket, sigma0 * bracket);
    // Start: the spacing maximising the periodogram |sum exp(2 pi i x / sigma)| on a grid over
    // the bracket (the log-likelihood itself has a -inf spike wherever a sample sits midway
    // between peaks, so Newton needs a start near the right peak), and its circular-mean phase.
    // Grid step: a quarter of the periodogram peak's width sigma^2 / span.
    let (xmin, xmax) = xs
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    let span = (xmax - xmin).max(sigma0);
    let steps = ((hi - lo) / (0.25 * sigma0 * sigma0 / span)).ceil();
    let grid = if steps.is_finite() {
        (steps as usize).clamp(8, 400)
    } else {
        8
    };
    let power = |sg: f64| {
        let (s, c) = xs.iter().fold((0.0, 0.0), |(s, c), &x| {
            let a = 2.0 * PI * x / sg;
            (s + a.sin(), c + a.cos())
        });
        (s * s + c * c, s.atan2(c) * sg / (2.0 * PI))
    };
    let mut best = (f64::NEG_INFINITY, sigma0, 0.0);
    for k in 0..=grid {
        let sg = lo * (hi / lo).powf(k as f64 / grid as f64);
        let (p, phase) = power(sg);
        if p > best.0 {
            best = (p, sg, phase);
        }
    }
    let (_, mut sigma, phase) = best;
    // Centre the phase near the data to keep theta (and the sigma derivatives) small.
    let mean = xs.iter().sum::<f64>() / xs.len() as f64;
    let mut mu = phase + ((mean - phase) / sigma).round() * sigma;
    let mut l = loglik(xs, mu, sigma);
    let mut converged = false;
    let mut iterations = 0;
    for it in 0..50 {
        iterations = it + 1;
        let (mut g0, mut g1, mut h00, mut h01, mut h11) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for &x in xs {
            let th = PI * (x - mu) / sigma;
            let t = th.tan();
            let sec2 = 1.0 + t * t;
            g0 += 2.0 * PI * t / sigma;
            g1 += 2.0 * th * t / sigma;
            h00 += -2.0 * sec2 * (PI / sigma).powi(2);
            h01 += -2.0 * PI * (th * sec2 + t) / (sigma * sigma);
            h11 += -2.0 * th * (2.0 * t + th * sec2) / (sigma * sigma);
        }
        let scale = xs.len() as f64;
        if g0.abs() / scale < 1e-10 && g1.abs() / scale < 1e-10 {
            converged = true;
            break;
        }
        // Newton direction on -L (use it if -H is positive definite, else gradient ascent).
        let (a, b, d) = (-h00, -h01, -h11);
        let det = a * d - b * b;
        let (mut dmu, mut dsig) = if a > 0.0 && det > 0.0 {
            ((d * g0 - b * g1) / det, (a * g1 - b * g0) / det)
        } else {
            let k = 1e-3 * sigma * sigma / scale;
            (k * g0, k * g1)
        };
        // Keep steps small relative to the spacing.
        let cap = 0.1 * sigma;
        let big = dmu.abs().max(dsig.abs());
        if big > cap {
            dmu *= cap / big;
            dsig *= cap / big;
        }
        let mut step = 1.0;
        let mut accepted = false;
        for _ in 0..30 {
            let m = mu + step * dmu;
            let sg = (sigma + step * dsig).clamp(lo, hi);
            let ln = loglik(xs, m, sg);
            if ln >= l {
                let moved = (m - mu).abs() + (sg - sigma).abs();
                mu = m;
                sigma = sg;
                l = ln;
                accepted = true;
                if moved < 1e-12 * sigma {
                    converged = true;
                }
                break;
            }
            step *= 0.5;
        }
        if !accepted || converged {
            converged = true;
            break;
        }
    }
    Ok(CosineFit {
        mu: mu.rem_euclid(sigma),
        sigma,
        iterations,
        converged,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_sites_give_exact_fit() {
        let xs: Vec<f64> = (0..8).map(|k| 1.3 + 4.0 * k as f64).collect();
        let fit = fit_cosine_density(&xs, 3.8, 1.3).unwrap();
        assert!((fit.sigma - 4.0).abs() < 1e-9, "{fit:?}");
        assert!((fit.mu - 1.3).abs() < 1e-9, "{fit:?}");
    }

    #[test]
    fn too_few_samples_is_an_error() {
        assert_eq!(
            fit_cosine_density(&[1.0], 4.0, 1.3),
            Err(Error::TooFewSamples { need: 2, got: 1 })
        );
    }
}
