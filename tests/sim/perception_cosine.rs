#![allow(clippy::unwrap_used, missing_docs)]
//! The ML fit of eq. (33) recovers the phase and spacing of the cosine density.

use olivar::perception::fit_cosine_density;
use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;

/// Samples of f(x) ~ cos(2 pi (x - mu) / sigma) + 1 on [0, m] by rejection.
fn draw(mu: f64, sigma: f64, m: f64, n: usize, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut xs = Vec::with_capacity(n);
    while xs.len() < n {
        let x: f64 = rng.random_range(0.0..m);
        let u: f64 = rng.random_range(0.0..2.0);
        if u < (2.0 * PI * (x - mu) / sigma).cos() + 1.0 {
            xs.push(x);
        }
    }
    xs
}

fn phase_err(a: f64, b: f64, sigma: f64) -> f64 {
    let d = (a - b).rem_euclid(sigma);
    d.min(sigma - d)
}

#[test]
fn recovers_mu_and_sigma_from_cosine_samples() {
    let (mu, sigma) = (1.7, 4.0);
    let xs = draw(mu, sigma, 32.0, 3000, 1);
    let fit = fit_cosine_density(&xs, 3.7, 1.3).unwrap();
    assert!(fit.converged);
    assert!((fit.sigma - sigma).abs() < 0.02, "{fit:?}");
    assert!(phase_err(fit.mu, mu, sigma) < 0.1, "{fit:?}");
}

#[test]
fn stationary_point_satisfies_eq_33() {
    let xs = draw(0.4, 1.5, 12.0, 2000, 2);
    let fit = fit_cosine_density(&xs, 1.45, 1.2).unwrap();
    let th = |x: f64| (PI * (x - fit.mu) / fit.sigma).tan();
    let s0: f64 = xs.iter().map(|&x| th(x)).sum::<f64>() / xs.len() as f64;
    let s1: f64 = xs.iter().map(|&x| x * th(x)).sum::<f64>() / xs.len() as f64;
    assert!(s0.abs() < 1e-6 && s1.abs() < 1e-5, "{s0} {s1}");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    #[test]
    fn trunk_sites_with_jitter_give_the_spacing(
        mu in 0.0f64..4.0,
        sigma in 1.0f64..8.0,
        prior in 0.9f64..1.1,
        seed in 0u64..1000,
    ) {
        // Detections: 2 per site (both rows) with 2 % of the spacing of jitter.
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let xs: Vec<f64> = (0..16)
            .map(|k| mu + (k / 2) as f64 * sigma + rng.random_range(-0.02..0.02) * sigma)
            .collect();
        let fit = fit_cosine_density(&xs, prior * sigma, 1.3).unwrap();
        prop_assert!((fit.sigma - sigma).abs() < 0.01 * sigma, "{:?}", fit);
        prop_assert!(phase_err(fit.mu, mu, sigma) < 0.03 * sigma, "{:?}", fit);
    }
}
