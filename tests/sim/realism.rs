#![allow(clippy::unwrap_used, missing_docs)]
//! Each error source of `sim::Realism` against its analytic effect, and bad realism
//! parameters named.

use olivar::sim::{
    Circle, LidarSettings, Noise, Realism, RealismPreset, Tilt, TrunkShape, World, scan_realistic,
    survey_corners,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn trunk(x: f64, y: f64, r: f64) -> Circle {
    Circle {
        centre: [x, y],
        radius_m: r,
        trunk: true,
    }
}

/// A noise-free LMS-200 (0.25 deg beams for dense arcs).
fn exact_lidar() -> LidarSettings {
    LidarSettings {
        beams: 721,
        angle_increment_rad: 0.25f64.to_radians(),
        range_noise: Noise::None,
        angle_noise: Noise::None,
        range_resolution_m: 0.0,
        ..LidarSettings::default()
    }
}

/// The echoes of a scan from pose (0, 0, 0) as points in the sensor frame, as perception
/// projects them (range along the beam's nominal bearing, in the scan plane).
fn points(realism: &Realism, world: &World, tilt: &Tilt) -> Vec<[f64; 2]> {
    let l = exact_lidar();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let s = scan_realistic(&l, world, [0.0, 0.0, 0.0], 0.0, tilt, realism, &mut rng);
    s.ranges_m
        .iter()
        .enumerate()
        .filter(|(_, r)| **r < l.range_max_m)
        .map(|(i, r)| {
            let b = l.angle_min_rad + i as f64 * l.angle_increment_rad;
            [r * b.cos(), r * b.sin()]
        })
        .collect()
}

/// Algebraic (Kasa) circle fit: centre and radius.
fn fit_circle(p: &[[f64; 2]]) -> ([f64; 2], f64) {
    // Solve [x y 1] [D E F]^T = -(x^2 + y^2) in least squares (normal equations).
    let mut a = [[0.0f64; 3]; 3];
    let mut b = [0.0f64; 3];
    for q in p {
        let row = [q[0], q[1], 1.0];
        let rhs = -(q[0] * q[0] + q[1] * q[1]);
        for i in 0..3 {
            for j in 0..3 {
                a[i][j] += row[i] * row[j];
            }
            b[i] += row[i] * rhs;
        }
    }
    // Cramer's rule.
    let det3 = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det3(a);
    let mut x = [0.0; 3];
    for k in 0..3 {
        let mut m = a;
        for i in 0..3 {
            m[i][k] = b[i];
        }
        x[k] = det3(m) / d;
    }
    let c = [-x[0] / 2.0, -x[1] / 2.0];
    (c, (c[0] * c[0] + c[1] * c[1] - x[2]).sqrt())
}

#[test]
fn an_elliptic_trunk_is_hit_at_its_semi_axes() {
    // a = 0.18 along x, b = 0.12: a beam along x meets it at d - a, one along y at d - b.
    let s = TrunkShape {
        axes: (0.18, 0.12),
        ..TrunkShape::circle([5.0, 0.0], 0.15)
    };
    let (t, dca) = s.hit([0.0, 0.0], [1.0, 0.0], 0.4).unwrap();
    assert!((t - (5.0 - 0.18)).abs() < 1e-4, "{t}");
    assert!(dca.abs() < 1e-12);
    let (t, _) = s.hit([5.0, -3.0], [0.0, 1.0], 0.4).unwrap();
    assert!((t - (3.0 - 0.12)).abs() < 1e-4, "{t}");
    // A ray passing 0.15 m to the side misses the 0.12 m semi-axis... of the rotated one.
    assert!(s.hit([0.0, 0.15], [1.0, 0.0], 0.4).is_none());
    let r = TrunkShape {
        orientation_rad: std::f64::consts::FRAC_PI_2,
        ..s
    };
    assert!(r.hit([0.0, 0.15], [1.0, 0.0], 0.4).is_some());
}

#[test]
fn an_elliptic_trunk_fitted_as_a_circle_is_off_by_the_analytic_amount() {
    // An ellipse seen along its major axis: to first order in e its polar radius is
    // r0 (1 + e cos 2 phi), phi from the direction to the sensor. A circle fit (free radius)
    // over the visible half phi in (-pi/2, pi/2), the echoes evenly spread in the lateral
    // coordinate (weight cos phi), fits R + u cos phi with the normal equations
    // [2, pi/2; pi/2, 4/3] [R; u] = r0 e [2/3; pi/4]: u = (pi/6) / (8/3 - pi^2/4) r0 e
    // = 2.63 r0 e, the fitted centre's shift towards the sensor.
    let (r0, e) = (0.15, 0.1);
    let s = TrunkShape {
        axes: (r0 * (1.0 + e), r0 * (1.0 - e)),
        ..TrunkShape::circle([3.0, 0.0], r0)
    };
    let realism = Realism {
        ellipticity_sigma: 0.1,
        ..Realism::none()
    };
    let world = World::from_circles(vec![trunk(3.0, 0.0, r0)]).with_shapes(vec![Some(s)]);
    let p = points(&realism, &world, &Tilt::default());
    assert!(p.len() > 20, "{} echoes", p.len());
    let (c, _) = fit_circle(&p);
    let shift = 3.0 - c[0];
    let pi = std::f64::consts::PI;
    let predicted = (pi / 6.0) / (8.0 / 3.0 - pi * pi / 4.0) * r0 * e;
    assert!((predicted - 0.0394).abs() < 1e-4, "{predicted}");
    // Second order in e and the finite distance (3 m) leave about 6 %.
    assert!(
        (shift - predicted).abs() < 0.1 * predicted,
        "centre {:.4} m towards the sensor, predicted {predicted:.4}",
        shift
    );
    assert!(c[1].abs() < 1e-3, "{c:?}");
}

#[test]
fn a_five_degree_roll_shifts_a_trunk_outwards_by_y_over_cos() {
    // A trunk 3 m to the left: on a scan plane rolled by 5 deg a beam at bearing beta
    // reaches horizontal lateral distance r sin(beta) cos(roll), so perception (which
    // projects in the scan plane) sees the section stretched by 1 / cos(roll) across the
    // robot, its centre at y / cos(roll): 11.4 mm further out.
    let world = World::from_circles(vec![trunk(0.0, 3.0, 0.15)]);
    let realism = Realism {
        cross_slope_deg: 5.0,
        ..Realism::none()
    };
    // Driving up a row (heading +y) across a 5 deg cross slope rising towards +x: the
    // right side is up, roll -5 deg.
    let mut tilt = Tilt::default();
    tilt.set_heading(&realism, std::f64::consts::FRAC_PI_2);
    assert!(
        (tilt.total().0 + 5f64.to_radians()).abs() < 1e-12,
        "{:?}",
        tilt
    );
    assert!(tilt.total().1.abs() < 1e-12);
    let level = fit_circle(&points(&realism, &world, &Tilt::default())).0;
    let rolled = fit_circle(&points(&realism, &world, &tilt)).0;
    let shift = rolled[1] - level[1];
    let stretch = 1.0 / 5f64.to_radians().cos();
    let centre_shift = 3.0 * (stretch - 1.0);
    assert!((centre_shift - 0.0114).abs() < 1e-4, "{centre_shift}");
    // The stretched section is an ellipse (ellipticity (s - 1) / (s + 1) = 0.0019, major axis
    // along the view), whose circle fit sits about 2.63 r0 e = 0.75 mm nearer (the
    // elliptic-trunk test); to 0.3 mm.
    let pi = std::f64::consts::PI;
    let e = (stretch - 1.0) / (stretch + 1.0);
    let predicted = centre_shift - (pi / 6.0) / (8.0 / 3.0 - pi * pi / 4.0) * 0.15 * e;
    assert!(
        (shift - predicted).abs() < 3e-4,
        "shift {shift}, predicted {predicted}"
    );
    assert!(
        (rolled[0] - level[0]).abs() < 5e-4,
        "{rolled:?} vs {level:?}"
    );
}

#[test]
fn a_leaning_trunk_is_cut_at_the_scan_height() {
    // 5 deg lean towards +x: at 0.4 m the centre is 0.4 tan(5 deg) = 35 mm off its base.
    let lean = 5f64.to_radians().tan();
    let s = TrunkShape {
        lean_per_m: [lean, 0.0],
        ..TrunkShape::circle([0.0, 3.0], 0.15)
    };
    let realism = Realism {
        lean_sigma_deg: 5.0,
        ..Realism::none()
    };
    let world = World::from_circles(vec![trunk(0.0, 3.0, 0.15)]).with_shapes(vec![Some(s)]);
    let (c, r) = fit_circle(&points(&realism, &world, &Tilt::default()));
    assert!((c[0] - 0.4 * lean).abs() < 5e-4, "{c:?}");
    assert!(
        (c[1] - 3.0).abs() < 5e-4 && (r - 0.15).abs() < 1e-3,
        "{c:?} {r}"
    );
}

#[test]
fn mixed_pixels_fall_between_a_trunk_edge_and_the_background() {
    // A trunk at 4 m in front of a wide "wall" (a big circle) at 10 m.
    let world = World::from_circles(vec![trunk(4.0, 0.0, 0.15), trunk(20.0, 0.0, 10.0)]);
    let l = exact_lidar();
    let between = |realism: &Realism| {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let s = scan_realistic(
            &l,
            &world,
            [0.0; 3],
            0.0,
            &Tilt::default(),
            realism,
            &mut rng,
        );
        s.ranges_m.iter().filter(|r| **r > 3.9 && **r < 9.9).count()
    };
    let off = Realism {
        ellipticity_sigma: 0.0,
        ..Realism::none()
    };
    // Without divergence every echo is the trunk (3.85..4.0 m) or the wall (10 m).
    let none = {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let s = scan_realistic(&l, &world, [0.0; 3], 0.0, &Tilt::default(), &off, &mut rng);
        s.ranges_m
            .iter()
            .filter(|r| **r > 4.01 && **r < 9.99)
            .count()
    };
    assert_eq!(none, 0);
    let mixed = Realism {
        beam_divergence_mrad: 8.7,
        ..Realism::none()
    };
    assert!(between(&mixed) >= 1, "no mixed pixel at the trunk's edges");
}

#[test]
fn suckers_and_weeds_stand_beside_the_trunks_and_rows() {
    let g = olivar::grove::synth::regular_grove(4, 10, 6.0, 4.0);
    let plain = World::new(&g, &Default::default(), 3).unwrap();
    let r = Realism {
        suckers_per_tree: 1.0,
        ..Realism::none()
    };
    let w = World::with_realism(&g, &Default::default(), &r, 3).unwrap();
    let extra: Vec<&Circle> = w.circles().iter().filter(|c| !c.trunk).collect();
    assert_eq!(plain.circles().len(), 40);
    // Poisson(1) per tree over 40 trees: 40 +- 6.3.
    assert!((20..=60).contains(&extra.len()), "{}", extra.len());
    for c in &extra {
        let d = g
            .trees
            .iter()
            .map(|t| (t.pos[0] - c.centre[0]).hypot(t.pos[1] - c.centre[1]) - t.radius_m)
            .fold(f64::INFINITY, f64::min);
        assert!(d > c.radius_m && d < 0.5 + 2.0 * c.radius_m + 1e-9, "{d}");
    }
}

#[test]
fn gnss_corners_are_off_by_the_stated_sigma() {
    let g = olivar::grove::synth::regular_grove(3, 5, 6.0, 4.0);
    let c = g.corners().unwrap();
    assert_eq!(survey_corners(c, &Realism::none(), 1), c);
    let r = Realism {
        corner_gnss_sigma_m: Some(0.02),
        ..Realism::none()
    };
    let mut ss = 0.0;
    let n = 500;
    for seed in 0..n {
        let s = survey_corners(c, &r, seed);
        ss += (s.first_row_start[0] - c.first_row_start[0]).powi(2)
            + (s.last_row_end[1] - c.last_row_end[1]).powi(2);
    }
    let rms = (ss / (2 * n) as f64).sqrt();
    assert!((rms - 0.02).abs() < 0.002, "{rms}");
}

#[test]
fn presets_validate_and_bad_parameters_are_named() {
    for p in [
        RealismPreset::None,
        RealismPreset::Typical,
        RealismPreset::Harsh,
    ] {
        p.settings().validate().unwrap();
        assert_eq!(RealismPreset::from_name(p.name()), Some(p));
    }
    assert!(Realism::none().is_none() && !Realism::typical().is_none());
    let named = |r: Realism, field: &str| {
        let e = r.validate().unwrap_err().to_string();
        assert!(e.contains(field), "{e}");
    };
    named(
        Realism {
            bark_relief_m: -0.01,
            ..Realism::none()
        },
        "realism.bark_relief_m",
    );
    named(
        Realism {
            cross_slope_deg: 31.0,
            ..Realism::none()
        },
        "realism.cross_slope_deg",
    );
    named(
        Realism {
            corner_gnss_sigma_m: Some(0.0),
            ..Realism::none()
        },
        "realism.corner_gnss_sigma_m",
    );
    named(
        Realism {
            corner_gnss_sigma_m: Some(-0.02),
            ..Realism::none()
        },
        "realism.corner_gnss_sigma_m",
    );
    let mut r = Realism::typical();
    assert!(
        r.turn_off("bogus")
            .unwrap_err()
            .to_string()
            .contains("bogus")
    );
    for s in olivar::sim::SOURCES {
        r.turn_off(s).unwrap();
    }
    assert!(r.is_none());
}
