//! Correlated measurements: each corridor's quantities computed from its own noisy view of the
//! tree centres (as a pass computes them), with the correlations that view implies. The
//! variance factor against the dof is far below 1; against the expected `[pvv]` it passes
//! the test (docs/statistics.md, "Correlated quantities and the expected [pvv]").
#![allow(clippy::unwrap_used, missing_docs)]

use olivar::grove::global::{Quantity, evaluate, gradient, trees_of};
use olivar::grove::synth::{exact_measurements, jittered_grove};
use olivar::grove::{AdjustSettings, Correlation, Grove, MeasurementSet, Method, Point, adjust};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

const QUANTITIES: [Quantity; 9] = Quantity::ALL;

/// Every quantity of corridor `j`: `(cell, quantity)`, `ell_0` first.
fn corridor_quantities(t: usize) -> Vec<(usize, Quantity)> {
    std::iter::once((0, Quantity::Ell))
        .chain((1..t).flat_map(|n| QUANTITIES.map(|q| (n, q))))
        .collect()
}

/// Measurements of `g` in which corridor `j` sees every centre of its two rows off by its own
/// isotropic N(0, sigma^2) error (the same in all its quantities), the variances and
/// correlations that error implies.
fn pass_measurements(g: &Grove, sigma: f64, seed: u64) -> MeasurementSet {
    let (r, t) = (g.rows, g.trees_per_row);
    let truth: Vec<Point> = g.trees.iter().map(|x| x.pos).collect();
    let mut ms = exact_measurements(g, 1e-6, 1e-6, 30).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let normal = Normal::new(0.0, sigma).unwrap();
    for j in 0..r - 1 {
        let mut seen = truth.clone();
        for row in [j, j + 1] {
            for p in &mut seen[row * t..(row + 1) * t] {
                for c in p.iter_mut() {
                    *c += normal.sample(&mut rng);
                }
            }
        }
        let qs = corridor_quantities(t);
        let grads: Vec<Vec<(olivar::grove::TreeId, Point)>> = qs
            .iter()
            .map(|&(n, q)| gradient(q, j, n, t, &truth).unwrap())
            .collect();
        let norm2 = |k: usize| -> f64 {
            grads[k]
                .iter()
                .map(|(_, d)| d[0] * d[0] + d[1] * d[1])
                .sum()
        };
        let c = &mut ms.corridors[j];
        for (k, &(n, q)) in qs.iter().enumerate() {
            let o = if n == 0 {
                &mut c.ell0
            } else {
                let cell = &mut c.cells[n - 1];
                match q {
                    Quantity::Alpha => &mut cell.alpha,
                    Quantity::Beta => &mut cell.beta,
                    Quantity::Gamma => &mut cell.gamma,
                    Quantity::Vartheta => &mut cell.vartheta,
                    Quantity::Varsigma => &mut cell.varsigma,
                    Quantity::D1 => &mut cell.d1,
                    Quantity::D2 => &mut cell.d2,
                    Quantity::Delta => &mut cell.delta,
                    Quantity::Ell => &mut cell.ell,
                }
            };
            let exact = evaluate(q, j, n, t, &truth);
            o.mean += evaluate(q, j, n, t, &seen) - exact;
            o.var = sigma * sigma * norm2(k);
        }
        for a in 0..qs.len() {
            for b in a + 1..qs.len() {
                let gram: f64 = grads[a]
                    .iter()
                    .flat_map(|(ta, da)| {
                        grads[b]
                            .iter()
                            .filter(move |(tb, _)| tb == ta)
                            .map(move |(_, db)| da[0] * db[0] + da[1] * db[1])
                    })
                    .sum();
                let share = trees_of(qs[a].1, j, qs[a].0)
                    .iter()
                    .any(|x| trees_of(qs[b].1, j, qs[b].0).contains(x));
                if share && gram != 0.0 {
                    ms.correlations.push(Correlation {
                        corridor: j,
                        a: qs[a],
                        b: qs[b],
                        rho: gram / (norm2(a) * norm2(b)).sqrt(),
                    });
                }
            }
        }
    }
    ms
}

#[test]
fn correlated_quantities_pass_the_variance_factor_test_against_their_expected_pvv() {
    let settings = AdjustSettings {
        method: Method::Global,
        covariances: false,
        snooping: false,
        ..AdjustSettings::default()
    };
    let (mut against_expected, mut against_dof, mut failed) = (Vec::new(), Vec::new(), 0);
    for seed in 0..20 {
        let g = jittered_grove(6, 12, 6.0, 4.0, 0.2, 300 + seed);
        let ms = pass_measurements(&g, 0.01, seed);
        let res = adjust(&ms, &g.corners().unwrap(), &settings).unwrap();
        let r = res.global.unwrap();
        // 5 corridors of 100 quantities each hold only 4 T - 3 = 45 independent errors.
        assert!(
            r.expected_pvv < 0.5 * r.dof as f64,
            "{} {}",
            r.expected_pvv,
            r.dof
        );
        against_expected.push(r.variance_factor);
        against_dof.push(r.pvv / r.dof as f64);
        failed += usize::from(!r.chi2_passed);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    println!(
        "variance factor against expected [pvv] {:.3} (failed {failed} of 20), against dof {:.3}",
        mean(&against_expected),
        mean(&against_dof)
    );
    // The test: mean within 0.9-1.1, at most 2 of 20 fail at 95 %.
    assert!(
        (0.9..1.1).contains(&mean(&against_expected)),
        "{against_expected:?}"
    );
    assert!(failed <= 2, "{failed}: {against_expected:?}");
    // Treated as independent, the same data look twice too precise.
    assert!(mean(&against_dof) < 0.6, "{against_dof:?}");
}

#[test]
fn bad_correlations_are_named() {
    let g = jittered_grove(3, 4, 6.0, 4.0, 0.0, 1);
    let corners = g.corners().unwrap();
    let settings = AdjustSettings::default();
    let base = pass_measurements(&g, 0.01, 1);
    for (c, needle) in [
        (
            Correlation {
                corridor: 2,
                a: (1, Quantity::D1),
                b: (1, Quantity::Ell),
                rho: 0.1,
            },
            "corridor 2",
        ),
        (
            Correlation {
                corridor: 0,
                a: (0, Quantity::D1),
                b: (1, Quantity::Ell),
                rho: 0.1,
            },
            "d1[0]",
        ),
        (
            Correlation {
                corridor: 0,
                a: (1, Quantity::D1),
                b: (1, Quantity::Ell),
                rho: 1.5,
            },
            "rho 1.5",
        ),
        (
            Correlation {
                corridor: 0,
                a: (2, Quantity::Gamma),
                b: (2, Quantity::Gamma),
                rho: 0.5,
            },
            "both gamma[2]",
        ),
    ] {
        let mut ms = base.clone();
        ms.correlations.push(c);
        let e = adjust(&ms, &corners, &settings).unwrap_err().to_string();
        let index = ms.correlations.len() - 1;
        assert!(e.contains(&format!("correlations[{index}]")), "{e}");
        assert!(e.contains(needle), "{e}");
    }
}
