#![allow(clippy::unwrap_used, clippy::needless_range_loop, missing_docs)]
//! Property tests: dual-number Jacobians vs finite differences, circle fits (constraints hold,
//! Gauss-Newton and exact Hessian agree), and random malformed problems never panic.

use num_dual::DualNum;
use olivar::engine::{
    Block, HessianMode, KktStrategy, Problem, Settings, Status, VarId, check_jacobian,
};

use crate::checked::solve;
use proptest::prelude::*;

/// A random smooth block of any arity >= 3 with coefficients `a`.
struct Random {
    a: Vec<f64>,
}
impl Block for Random {
    fn residuals(&self) -> usize {
        3
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let a = &self.a;
        out[0] = (x[0] * x[1]).sin() * a[0]
            + (x[2] * 0.3).exp() * a[1]
            + x[0] * x[0] / (x[1] * x[1] + 1.0) * a[2];
        out[1] =
            x[1].atan2(x[2] + 3.0) * a[3] + (x[0] * x[0] + 1.0).sqrt() * a[4] + x[2].cos() * x[1];
        let mut s = D::from(0.0);
        for (j, xj) in x.iter().enumerate() {
            s += *xj * *xj * a[j % a.len()] + xj.tanh() * (j as f64);
        }
        out[2] = s;
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn dual_jacobians_match_central_differences(
        a in proptest::collection::vec(-2.0f64..2.0, 5),
        x in proptest::collection::vec(-1.5f64..1.5, 3..40),
    ) {
        let c = check_jacobian(&Random { a }, &x, 1e-6);
        prop_assert!(c.max_rel_err < 1e-6, "rel err {} at arity {}", c.max_rel_err, x.len());
    }
}

/// (x - cx)^2 + (y - cy)^2 - r^2 = 0 over [x, y, cx, cy, r].
struct OnCircle;
impl Block for OnCircle {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let dx = x[0] - x[2];
        let dy = x[1] - x[3];
        out[0] = dx * dx + dy * dy - x[4] * x[4];
    }
}

fn circle_fit(angles: &[f64], noise: &[f64], r0: f64) -> (Problem, Vec<VarId>) {
    let mut p = Problem::new();
    let cx = p.free("cx", 0.3);
    let cy = p.free("cy", -0.2);
    let r = p.free("r", r0 * 1.1);
    for (i, t) in angles.iter().enumerate() {
        let x = p.measured(format!("x{i}"), 1.0 + r0 * t.cos() + noise[2 * i], 1e-2);
        let y = p.measured(
            format!("y{i}"),
            -0.5 + r0 * t.sin() + noise[2 * i + 1],
            2e-2,
        );
        p.add_block(format!("c{i}"), &[x, y, cx, cy, r], OnCircle)
            .unwrap();
    }
    (p, vec![cx, cy, r])
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    // Regression: near the optimum the merit function's predicted decrease falls below its
    // round-off noise; the line search used to reject the full step there, and Gauss-Newton then
    // ended MaxIterations with stationarity just above tolerance.
    #[test]
    fn circle_fits_converge_and_hessian_modes_agree(
        raw in proptest::collection::vec(0.0f64..1.0, 6..20),
        noise in proptest::collection::vec(-0.05f64..0.05, 40),
        r0 in 1.0f64..5.0,
    ) {
        // Spread the points over the circle so the fit is well posed.
        let n = raw.len();
        let angles: Vec<f64> = raw.iter().enumerate()
            .map(|(i, u)| 2.0 * std::f64::consts::PI * (i as f64 + 0.8 * u) / n as f64)
            .collect();
        let (p, params) = circle_fit(&angles, &noise, r0);
        let mut sols = Vec::new();
        for (kkt, hessian) in [
            (KktStrategy::Reduced, HessianMode::GaussNewton),
            (KktStrategy::Full, HessianMode::GaussNewton),
            (KktStrategy::Auto, HessianMode::Exact),
        ] {
            let s = solve(&p, &Settings { kkt, hessian, ..Settings::default() }).unwrap();
            prop_assert_eq!(&s.status, &Status::Converged);
            prop_assert!(s.constraint_violation <= 1e-10);
            // Every block residual, re-evaluated, holds.
            for b in 0..p.num_blocks() {
                let c = p.eval_block(olivar::engine::BlockId(b), &s.values).unwrap();
                prop_assert!(c[0].abs() <= 1e-10);
            }
            prop_assert_eq!(s.statistics.as_ref().unwrap().dof, n - 3);
            sols.push(s);
        }
        for s in &sols[1..] {
            for v in &params {
                prop_assert!((s.value(*v) - sols[0].value(*v)).abs() < 1e-8,
                    "{} vs {}", s.value(*v), sols[0].value(*v));
            }
            prop_assert!((s.objective - sols[0].objective).abs() <= 1e-9 * sols[0].objective.max(1e-12));
        }
    }
}

/// x0 * x1 - x2 (bilinear; reads 3 variables).
struct Bilinear;
impl Block for Bilinear {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        out[0] = x[0] * x[1] - x[2];
    }
}

fn special() -> impl Strategy<Value = f64> {
    prop_oneof![
        6 => -3.0f64..3.0,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(0.0),
        1 => Just(-1.0),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn malformed_problems_never_panic(
        kinds in proptest::collection::vec(0u8..3, 0..7),
        vals in proptest::collection::vec(special(), 7),
        vars in proptest::collection::vec(special(), 7),
        blocks in proptest::collection::vec(proptest::collection::vec(0usize..9, 3), 0..6),
        hessian in prop_oneof![Just(HessianMode::GaussNewton), Just(HessianMode::Exact)],
    ) {
        let mut p = Problem::new();
        for (i, k) in kinds.iter().enumerate() {
            match k {
                0 => p.measured(format!("m{i}"), vals[i], vars[i]),
                1 => p.free(format!("f{i}"), vals[i]),
                _ => p.fixed(format!("c{i}"), vals[i]),
            };
        }
        for (bi, b) in blocks.iter().enumerate() {
            let ids: Vec<VarId> = b.iter().map(|&v| VarId(v)).collect();
            let _ = p.add_block(format!("b{bi}"), &ids, Bilinear);
        }
        let settings = Settings { hessian, max_iterations: 20, ..Settings::default() };
        if let Ok(sol) = solve(&p, &settings)
            && sol.converged()
        {
            prop_assert!(sol.constraint_violation <= settings.feasibility_tol);
            prop_assert!(sol.values.iter().all(|v| v.is_finite()));
        }
    }
}
