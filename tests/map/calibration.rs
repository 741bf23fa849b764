#![allow(clippy::unwrap_used, missing_docs)]
//! The a-priori stochastic model against the truth, over seeds of the default run (the
//! paper's 10 x 30 grove, LMS-200): the persistent per-pass centre error is estimated from
//! the two corridors that see each tree, and with it the stated variances describe the
//! measurements' real errors; with the correlations of each pass's quantities the variance
//! factor passes issue 17's test (docs/statistics.md, "The a-priori stochastic model").
//! Four seeds per preset (about 25 s each in the test profile); the 20-seed run of the
//! criterion is a command in docs/statistics.md.

use olivar::grove::Method;
use olivar::pipeline::{self, simulate_and_map};
use olivar::report::{QuantityQuality, measurement_quality, pool_quality};
use olivar::sim::{GrovePreset, RealismPreset, SimSettings, generate_grove};
use rayon::prelude::*;

struct Run {
    variance_factor: f64,
    chi2_passed: bool,
    pvv: f64,
    dof: usize,
    persistent_sigma_m: f64,
    quality: Vec<QuantityQuality>,
}

/// One default run (`olivar map`'s grove, sensor and `realism`), global method only.
fn run(realism: RealismPreset, seed: u64) -> Run {
    let grove = generate_grove(&GrovePreset::PaperRegular.spec(), seed).unwrap();
    let sim = SimSettings {
        realism: realism.settings(),
        ..SimSettings::default()
    };
    let mut settings = pipeline::Settings::default();
    settings.adjust.method = Method::Global;
    settings.adjust.covariances = false;
    settings.adjust.snooping = false;
    let o = simulate_and_map(&grove, &sim, seed, None, &settings).unwrap();
    let global = o.adjustment.global.as_ref().unwrap();
    // The variance factor is tested against the expected [pvv] of the correlated quantities.
    assert!(!o.measurements.correlations.is_empty());
    assert!(global.expected_pvv < global.dof as f64);
    Run {
        variance_factor: global.variance_factor,
        chi2_passed: global.chi2_passed,
        pvv: global.pvv,
        dof: global.dof,
        persistent_sigma_m: o.measure_summary.persistent_sigma_m,
        quality: measurement_quality(&o.measurements, &grove).unwrap(),
    }
}

fn runs(realism: RealismPreset, seeds: std::ops::RangeInclusive<u64>) -> Vec<Run> {
    let seeds: Vec<u64> = seeds.collect();
    seeds.par_iter().map(|&s| run(realism, s)).collect()
}

/// Issue 17's test, scaled to the seeds run: the variance factors' mean within 0.9-1.1 and
/// at most one in ten (one of four) failing the 95 % chi-square test.
fn assert_calibrated(runs: &[Run]) {
    let vf: Vec<f64> = runs.iter().map(|r| r.variance_factor).collect();
    let mean = vf.iter().sum::<f64>() / vf.len() as f64;
    assert!((0.9..1.1).contains(&mean), "{vf:?}");
    let failed = runs.iter().filter(|r| !r.chi2_passed).count();
    assert!(failed <= runs.len().div_ceil(10), "{failed} failed: {vf:?}");
}

/// Pooled rms standardised error (measured - true) / sigma of every quantity, interior and
/// extremal cells.
fn rms_z(runs: &[Run]) -> Vec<(String, f64, f64)> {
    let tables: Vec<&[QuantityQuality]> = runs.iter().map(|r| r.quality.as_slice()).collect();
    pool_quality(&tables)
        .unwrap()
        .into_iter()
        .map(|q| (q.name, q.interior.rms_z, q.extremal.rms_z))
        .collect()
}

#[test]
fn typical_realism_variances_carry_the_persistent_centre_error() {
    let runs = runs(RealismPreset::Typical, 1..=4);
    let z = rms_z(&runs);
    let vf: Vec<f64> = runs.iter().map(|r| r.variance_factor).collect();
    let sp: Vec<f64> = runs.iter().map(|r| r.persistent_sigma_m).collect();
    println!("variance factors {vf:.3?}, persistent sigma {sp:.4?} m, rms z {z:.2?}");
    // The trunks' shape, lean and merged suckers: about 2 cm per coordinate per pass.
    for s in &sp {
        assert!((0.015..0.03).contains(s), "{sp:?}");
    }
    // Without the persistent term the stated sigmas were 5-14 times too small (rms z) and
    // the variance factor about 25; with it every quantity's rms z is near 1 (the rest is the
    // lean, which both corridors see alike, and heavy-tailed merged suckers).
    for (name, interior, extremal) in &z {
        assert!((0.8..1.7).contains(interior), "{name}: {interior}");
        assert!((0.5..1.9).contains(extremal), "{name}: {extremal}");
    }
    assert_calibrated(&runs);
}

#[test]
fn ideal_runs_show_no_persistent_centre_error() {
    let runs = runs(RealismPreset::None, 1..=4);
    let z = rms_z(&runs);
    let vf: Vec<f64> = runs.iter().map(|r| r.variance_factor).collect();
    let sp: Vec<f64> = runs.iter().map(|r| r.persistent_sigma_m).collect();
    println!("variance factors {vf:.3?}, persistent sigma {sp:.4?} m, rms z {z:.2?}");
    // Under a millimetre (the mean-square estimate sees the sub-millimetre persistent part
    // of the ideal scans that the median alone put at 0), against 2 cm under `typical`.
    for s in &sp {
        assert!(*s < 0.001, "{sp:?}");
    }
    for (name, interior, _) in &z {
        assert!((0.6..1.4).contains(interior), "{name}: {interior}");
    }
    // Treated as independent the variance factor was about 0.6: the quantities of a pass
    // share their trees, and tested against the expected [pvv] of those correlations it is 1.
    let independent: Vec<f64> = runs.iter().map(|r| r.pvv / r.dof as f64).collect();
    let mean = independent.iter().sum::<f64>() / independent.len() as f64;
    assert!(mean < 0.8, "{independent:?}");
    assert_calibrated(&runs);
}

/// Intensive-olive geometry (rows 7.5 m apart, trees 5 m, trunks 0.12 m, LMS-200): a trunk
/// of half the prior radius is never hit by three beams (3.7 m away at its closest), so
/// its echoes never fix its radius. Fitted with the prior radius its centre sat 6 cm beyond
/// the bark along every beam and the four sides at it were 4-6 cm off; its radius from how
/// many beams hit it (`perception::measure`, tracking) puts them within 1.5 cm.
#[test]
fn a_thin_trunk_on_the_intensive_preset_is_measured_without_the_prior_radius_bias() {
    let spec = olivar::sim::GroveSpec {
        rows: 3,
        trees_per_row: 10,
        missing_fraction: 0.0,
        ..GrovePreset::IntensiveOlive.spec()
    };
    let mut grove = generate_grove(&spec, 3).unwrap();
    let thin = [(1, 3), (1, 6)];
    for t in &mut grove.trees {
        t.radius_m = if thin.contains(&(t.id.row, t.id.pos)) {
            0.06
        } else {
            0.12
        };
    }
    let mut settings = pipeline::Settings::default();
    settings.adjust.method = Method::Global;
    settings.adjust.covariances = false;
    let o = simulate_and_map(&grove, &SimSettings::default(), 3, None, &settings).unwrap();
    let pos = |row: usize, n: usize| {
        let t = grove
            .trees
            .iter()
            .find(|t| t.id.row == row && t.id.pos == n)
            .unwrap();
        t.pos
    };
    let side = |row: usize, n: usize| {
        let (a, b) = (pos(row, n - 1), pos(row, n));
        (a[0] - b[0]).hypot(a[1] - b[1])
    };
    let ms = &o.measurements;
    let mut worst: f64 = 0.0;
    for (_, n) in thin {
        // Row 1 is corridor 0's right row (d2) and corridor 1's left row (d1).
        for cell in [n, n + 1] {
            let truth = side(1, cell);
            worst = worst
                .max((ms.corridors[0].cells[cell - 1].d2.mean - truth).abs())
                .max((ms.corridors[1].cells[cell - 1].d1.mean - truth).abs());
        }
    }
    assert!(worst < 0.015, "worst side at a thin trunk {worst} m");
}
