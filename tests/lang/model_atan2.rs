//! The language's `atan2` has exact, finite derivatives at a right angle (x = 0), where
//! num-dual 0.15's own `atan2` gives NaN: Jacobians agree with central differences there, and
//! both Hessian modes solve a right-angle constraint to the same answer.
#![allow(clippy::unwrap_used, missing_docs)]

use std::collections::HashMap;

use olivar::engine::{self, BlockId, HessianMode, Settings, VarKind};
use olivar::lang::{Formulation, Source};
use olivar::model;

const MODEL: &str = "measured u : point
measured v : point
constraint right: atan2(cross(u, v), dot(u, v)) = 90 deg
";

fn instance(u: [f64; 2], v: [f64; 2]) -> model::Instance {
    let json = serde_json::json!({
        "measured": {
            "u": {"values": u, "variance": 1e-4},
            "v": {"values": v, "variance": 1e-4},
        },
    });
    let src = Source::new("right.lsq", MODEL);
    model::instantiate_files(
        &src,
        &json.to_string(),
        &HashMap::new(),
        Formulation::Lifted,
    )
    .unwrap()
}

fn block_inputs(inst: &model::Instance, b: usize) -> Vec<f64> {
    let vals: Vec<f64> = inst
        .problem
        .variables()
        .iter()
        .map(|v| match v.kind {
            VarKind::Measured { obs, .. } => obs,
            VarKind::Free { init } => init,
            VarKind::Fixed { value } => value,
        })
        .collect();
    inst.problem
        .block_vars(BlockId(b))
        .unwrap()
        .iter()
        .map(|v| vals[v.0])
        .collect()
}

#[test]
fn jacobian_at_a_right_angle_is_finite_and_matches_finite_differences() {
    // dot(u, v) = 0 exactly: atan2's x argument is 0.
    for (u, v) in [
        ([1.0, 0.0], [0.0, 1.0]),
        ([0.6, 0.8], [-1.6, 1.2]),
        ([0.0, -2.0], [3.0, 0.0]),
    ] {
        let inst = instance(u, v);
        assert_eq!(inst.blocks.len(), 1);
        let x = block_inputs(&inst, 0);
        let c = engine::check_jacobian(&inst.blocks[0], &x, 1e-6);
        assert!(c.residuals[0].abs() < 1e-15, "{:?}", c.residuals);
        assert!(c.jacobian.iter().all(|j| j.is_finite()), "{:?}", c.jacobian);
        assert!(c.jacobian.iter().any(|j| j.abs() > 0.1), "{:?}", c.jacobian);
        assert!(c.max_rel_err < 1e-8, "at u = {u:?}, v = {v:?}: {c:?}");
    }
}

#[test]
fn both_hessian_modes_solve_a_right_angle_constraint_alike() {
    let inst = instance([1.0, 0.03], [-0.02, 1.1]);
    let mut sols = Vec::new();
    for hessian in [HessianMode::GaussNewton, HessianMode::Exact] {
        let settings = Settings {
            hessian,
            ..Settings::default()
        };
        let s = engine::solve(&inst.problem, &settings).unwrap();
        assert!(s.converged(), "{hessian:?}: {:?}", s.status);
        let x = &s.values;
        // u, v in declaration order: u.x, u.y, v.x, v.y.
        let dot = x[0] * x[2] + x[1] * x[3];
        assert!(dot.abs() < 1e-10, "{hessian:?}: dot = {dot}");
        assert!(x[0] * x[3] - x[1] * x[2] > 0.0);
        sols.push(s.values.clone());
    }
    for (a, b) in sols[0].iter().zip(&sols[1]) {
        assert!((a - b).abs() < 1e-9, "{:?} vs {:?}", sols[0], sols[1]);
    }
}

#[test]
fn hyper_dual_second_derivatives_at_a_right_angle_match_finite_differences() {
    use num_dual::HyperDual64;
    use olivar::engine::Block;
    let inst = instance([0.6, 0.8], [-1.6, 1.2]);
    let blk = &inst.blocks[0];
    let x = block_inputs(&inst, 0);
    let k = x.len();
    let f = |y: &[f64]| {
        let mut o = [0.0];
        blk.eval(y, &mut o);
        o[0]
    };
    let h = 1e-4;
    for a in 0..k {
        for b in 0..k {
            let xs: Vec<HyperDual64> = (0..k)
                .map(|j| {
                    let mut d = HyperDual64::from(x[j]);
                    if j == a {
                        d = d.derivative1();
                    }
                    if j == b {
                        d = d.derivative2();
                    }
                    d
                })
                .collect();
            let mut o = [HyperDual64::from(0.0)];
            blk.eval(&xs, &mut o);
            let at = |sa: f64, sb: f64| {
                let mut y = x.clone();
                y[a] += sa * h;
                y[b] += sb * h;
                f(&y)
            };
            let fd =
                (at(1.0, 1.0) - at(1.0, -1.0) - at(-1.0, 1.0) + at(-1.0, -1.0)) / (4.0 * h * h);
            let hd = o[0].eps1eps2;
            assert!(hd.is_finite(), "d2/dx{a}dx{b}");
            assert!(
                (hd - fd).abs() < 1e-5 * (1.0 + fd.abs()),
                "d2/dx{a}dx{b}: {hd} vs {fd}"
            );
        }
    }
}
