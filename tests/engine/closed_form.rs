#![allow(clippy::unwrap_used, clippy::needless_range_loop, missing_docs)]
//! Closed-form checks of the engine: linear projection, triangle angles, a distance constraint.

use num_dual::DualNum;
use olivar::engine::{HessianMode, KktStrategy, Problem, Settings, Status, VarId};

use crate::checked::solve;
use std::f64::consts::PI;

/// Sum of the block's variables equals `target`.
struct SumIs(f64);
impl olivar::engine::Block for SumIs {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let mut s = D::from(-self.0);
        for v in x {
            s += *v;
        }
        out[0] = s;
    }
}

fn all_strategies() -> Vec<Settings> {
    let mut v = Vec::new();
    for kkt in [KktStrategy::Reduced, KktStrategy::Full] {
        for hessian in [HessianMode::GaussNewton, HessianMode::Exact] {
            v.push(Settings {
                kkt,
                hessian,
                ..Settings::default()
            });
        }
    }
    v
}

#[test]
fn triangle_angles_close_in_proportion_to_variances() {
    let obs = [1.0, 1.2, 0.9];
    let var = [1e-4, 4e-4, 2e-4];
    for settings in all_strategies() {
        let mut p = Problem::new();
        let ids: Vec<_> = (0..3)
            .map(|i| p.measured(format!("a{i}"), obs[i], var[i]))
            .collect();
        p.add_block("closure", &ids, SumIs(PI)).unwrap();
        let sol = solve(&p, &settings).unwrap();
        assert_eq!(sol.status, Status::Converged, "{settings:?}");
        let mis = PI - obs.iter().sum::<f64>();
        let vs: f64 = var.iter().sum();
        for i in 0..3 {
            let want = mis * var[i] / vs;
            assert!(
                (sol.corrections[ids[i].0] - want).abs() < 1e-13,
                "{settings:?}"
            );
        }
        assert!(sol.constraint_violation <= 1e-10);
        let st = sol.statistics.as_ref().unwrap();
        assert_eq!(st.dof, 1);
        let pvv = mis * mis / vs;
        assert!((st.pvv - pvv).abs() < 1e-12 * pvv.max(1.0));
        for i in 0..3 {
            // r_i = V_i / sum V.
            let ri = st.redundancy[ids[i].0].unwrap();
            assert!((ri - var[i] / vs).abs() < 1e-9, "{ri}");
        }
    }
}

/// A x = b: two linear rows over four measured values.
struct Linear;
impl olivar::engine::Block for Linear {
    fn residuals(&self) -> usize {
        2
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        out[0] = x[0] + x[1] * 2.0 - x[3] - 1.0;
        out[1] = x[1] - x[2] * 3.0 + x[3] * 0.5 + 2.0;
    }
}

#[test]
fn linear_constraints_give_the_weighted_projection() {
    let z = [0.3, -0.7, 1.1, 2.0];
    let v = [0.5, 1.0, 2.0, 0.25];
    let a = [[1.0, 2.0, 0.0, -1.0], [0.0, 1.0, -3.0, 0.5]];
    let b = [1.0, -2.0];
    // x = z - V A^T (A V A^T)^-1 (A z - b)
    let az: Vec<f64> = (0..2)
        .map(|i| (0..4).map(|j| a[i][j] * z[j]).sum::<f64>() - b[i])
        .collect();
    let mut n = [[0.0; 2]; 2];
    for i in 0..2 {
        for k in 0..2 {
            n[i][k] = (0..4).map(|j| a[i][j] * v[j] * a[k][j]).sum();
        }
    }
    let det = n[0][0] * n[1][1] - n[0][1] * n[1][0];
    let l = [
        (n[1][1] * az[0] - n[0][1] * az[1]) / det,
        (-n[1][0] * az[0] + n[0][0] * az[1]) / det,
    ];
    let want: Vec<f64> = (0..4)
        .map(|j| z[j] - v[j] * (a[0][j] * l[0] + a[1][j] * l[1]))
        .collect();
    for settings in all_strategies() {
        let mut p = Problem::new();
        let ids: Vec<_> = (0..4)
            .map(|i| p.measured(format!("x{i}"), z[i], v[i]))
            .collect();
        let bid = p.add_block("lin", &ids, Linear).unwrap();
        let sol = solve(&p, &settings).unwrap();
        assert_eq!(sol.status, Status::Converged);
        for j in 0..4 {
            assert!((sol.values[j] - want[j]).abs() < 1e-12, "{settings:?}");
        }
        // Lagrangian obj/2 + lambda^T c: W (x - z) + A^T lambda = 0 -> lambda = (A V A^T)^-1 (A z - b)... sign:
        // x - z = -V A^T lambda, so lambda = l.
        let mult = sol.multipliers(bid);
        assert!(
            (mult[0] - l[0]).abs() < 1e-9 && (mult[1] - l[1]).abs() < 1e-9,
            "{mult:?} {l:?}"
        );
    }
}

/// |p - q| = d for a 2-D point p (free or measured) and q.
struct Distance;
impl olivar::engine::Block for Distance {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let dx = x[0] - x[2];
        let dy = x[1] - x[3];
        out[0] = (dx * dx + dy * dy).sqrt() - x[4];
    }
}

/// Measured point (3, 4) with variances 0.01 that must lie on the unit circle about the fixed
/// origin: the problem and the point's two variables.
fn point_and_unit_circle() -> (Problem, VarId, VarId) {
    let mut p = Problem::new();
    let px = p.measured("px", 3.0, 0.01);
    let py = p.measured("py", 4.0, 0.01);
    let cx = p.fixed("cx", 0.0);
    let cy = p.fixed("cy", 0.0);
    let r = p.fixed("r", 1.0);
    p.add_block("on circle", &[px, py, cx, cy, r], Distance)
        .unwrap();
    (p, px, py)
}

#[test]
fn point_projected_onto_circle() {
    // Measured point (3, 4) with equal variances, fixed centre (0,0), fixed radius 1:
    // optimum is (0.6, 0.8).
    for settings in all_strategies() {
        let (p, px, py) = point_and_unit_circle();
        let sol = solve(&p, &settings).unwrap();
        assert_eq!(sol.status, Status::Converged, "{settings:?}");
        assert!((sol.value(px) - 0.6).abs() < 1e-10);
        assert!((sol.value(py) - 0.8).abs() < 1e-10);
        assert!(sol.constraint_violation <= 1e-10);
    }
}

#[test]
fn covariance_after_an_exact_hessian_solve_is_the_projection_onto_the_tangent() {
    // The point of the circle test: Q_xhat = V (I - n n^T) with n = (0.6, 0.8) the normal at
    // the optimum. With the exact Hessian, no statistics and a Gauss-Newton form other than
    // the normal one, the Gauss-Newton system is built only when the covariance is asked for;
    // otherwise during the solve.
    for (statistics, kkt) in [
        (false, KktStrategy::Reduced),
        (false, KktStrategy::Full),
        (false, KktStrategy::Auto),
        (true, KktStrategy::Reduced),
    ] {
        let (p, px, py) = point_and_unit_circle();
        let settings = Settings {
            hessian: HessianMode::Exact,
            statistics,
            kkt,
            ..Settings::default()
        };
        let sol = solve(&p, &settings).unwrap();
        assert_eq!(sol.status, Status::Converged);
        let c = sol.covariance(&[px, py]).unwrap();
        let expect = [0.0064, -0.0048, -0.0048, 0.0036];
        for (a, e) in c.iter().zip(expect) {
            assert!(
                (a - e).abs() < 1e-12,
                "statistics {statistics}, {kkt:?}: {c:?}"
            );
        }
    }
}
