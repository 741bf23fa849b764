#![allow(clippy::unwrap_used, missing_docs)]
//! Ray casting: analytic distances, occlusion, max range, noise bounds and presets.

use olivar::sim::{Circle, LidarSettings, Noise, SensorPreset, World, cast, ray_circle, scan};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;

fn trunk(x: f64, y: f64, r: f64) -> Circle {
    Circle {
        centre: [x, y],
        radius_m: r,
        trunk: true,
    }
}

#[test]
fn beam_against_a_circle_returns_the_analytic_distance() {
    // Head-on: distance to the centre minus the radius.
    let t = ray_circle([0.0, 0.0], [1.0, 0.0], [5.0, 0.0], 0.2).unwrap();
    assert!((t - 4.8).abs() < 1e-12);
    // Off-axis by b: t = d cos - sqrt(r^2 - (d sin)^2) with the chord geometry.
    let (d, b, r) = (7.0f64, 0.1f64, 0.15f64);
    let a = (b / d).asin();
    let t = ray_circle([0.0, 0.0], [a.cos(), a.sin()], [d, 0.0], r).unwrap();
    let want = d * a.cos() - (r * r - (d * a.sin()).powi(2)).sqrt();
    assert!((t - want).abs() < 1e-12);
    // A miss and a circle behind the sensor.
    assert!(ray_circle([0.0, 0.0], [0.0, 1.0], [5.0, 0.0], 0.2).is_none());
    assert!(ray_circle([0.0, 0.0], [-1.0, 0.0], [5.0, 0.0], 0.2).is_none());
}

#[test]
fn scan_beams_hit_at_exact_ranges_from_a_rotated_pose() {
    let world = World::from_circles(vec![trunk(10.0, 10.0, 0.3)]);
    // Robot at (10, 4) facing +y (heading pi/2): the trunk is dead ahead, 6 m away.
    let angles: Vec<f64> = (-90..=90).map(|d| (d as f64).to_radians()).collect();
    let ranges = cast(&world, [10.0, 4.0, PI / 2.0], &angles, 32.767);
    assert!((ranges[90].unwrap() - 5.7).abs() < 1e-12);
    let hits = ranges.iter().filter(|r| r.is_some()).count();
    // The trunk subtends 2 asin(0.3 / 6) = 5.7 deg: beams -2..=2.
    assert_eq!(hits, 5);
}

#[test]
fn a_nearer_trunk_occludes_a_farther_one() {
    let world = World::from_circles(vec![trunk(10.0, 0.0, 0.2), trunk(5.0, 0.0, 0.2)]);
    let r = cast(&world, [0.0, 0.0, 0.0], &[0.0], 32.767);
    assert!((r[0].unwrap() - 4.8).abs() < 1e-12);
    // Move the near one aside: the far one is seen.
    let world = World::from_circles(vec![trunk(10.0, 0.0, 0.2), trunk(5.0, 1.0, 0.2)]);
    let r = cast(&world, [0.0, 0.0, 0.0], &[0.0], 32.767);
    assert!((r[0].unwrap() - 9.8).abs() < 1e-12);
}

#[test]
fn beyond_max_range_reports_max_range() {
    let world = World::from_circles(vec![trunk(40.0, 0.0, 0.2), trunk(0.0, 3.0, 0.1)]);
    let settings = LidarSettings::default();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let s = scan(&settings, &world, [0.0, 0.0, 0.0], 0.0, &mut rng);
    assert_eq!(s.ranges_m.len(), 181);
    // Beam 90 points at the far trunk (39.8 m > 32.767 m): no echo.
    assert_eq!(s.ranges_m[90], settings.range_max_m);
    // Beam 180 (bearing +90 deg) sees the near trunk at 2.9 m within the noise.
    assert!((s.ranges_m[180] - 2.9).abs() <= 0.0055 + 0.001);
    assert_eq!(s.angle_min_rad, -PI / 2.0);
}

#[test]
fn range_noise_stays_within_the_uniform_bound_and_averages_out() {
    let world = World::from_circles(vec![trunk(6.0, 0.0, 0.2)]);
    let settings = LidarSettings {
        angle_noise: Noise::None,
        range_resolution_m: 0.0,
        ..LidarSettings::default()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut sum = 0.0;
    let n = 2000;
    for k in 0..n {
        let s = scan(&settings, &world, [0.0, 0.0, 0.0], k as f64, &mut rng);
        let e = s.ranges_m[90] - 5.8;
        assert!(e.abs() <= 0.005 + 1e-12, "{e}");
        sum += e;
    }
    // Mean of uniform(+-5 mm) over 2000 samples: sd 0.065 mm.
    assert!((sum / n as f64).abs() < 0.0004);
    // A systematic bias shifts every echo.
    let biased = LidarSettings {
        range_noise: Noise::None,
        range_bias_m: 0.03,
        ..settings
    };
    let s = scan(&biased, &world, [0.0, 0.0, 0.0], 0.0, &mut rng);
    assert!((s.ranges_m[90] - 5.83).abs() < 1e-9);
}

#[test]
fn dropouts_remove_echoes_at_the_stated_rate() {
    let world = World::from_circles(vec![trunk(3.0, 0.0, 2.5)]);
    let settings = LidarSettings {
        dropout_prob: 0.25,
        ..LidarSettings::default()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (mut hit, mut beams) = (0, 0);
    for _ in 0..50 {
        let s = scan(&settings, &world, [0.0, 0.0, 0.0], 0.0, &mut rng);
        for r in &s.ranges_m[80..=100] {
            beams += 1;
            if *r < settings.range_max_m {
                hit += 1;
            }
        }
    }
    let rate = 1.0 - hit as f64 / beams as f64;
    assert!((rate - 0.25).abs() < 0.05, "{rate}");
}

#[test]
fn presets_are_valid_and_match_their_datasheets() {
    let lms = SensorPreset::Lms200.settings();
    assert_eq!(lms.beams, 181);
    assert_eq!(lms.range_max_m, 32.767);
    assert_eq!(lms.rate_hz, 10.0);
    let utm = SensorPreset::Utm30lx.settings();
    assert_eq!(utm.beams, 1081);
    assert!(((utm.beams - 1) as f64 * utm.angle_increment_rad - 1.5 * PI).abs() < 1e-9);
    for p in [
        SensorPreset::Lms200,
        SensorPreset::Lms1xx,
        SensorPreset::Utm30lx,
    ] {
        p.settings().validate().unwrap();
        assert_eq!(SensorPreset::from_name(p.name()), Some(p));
    }
}
