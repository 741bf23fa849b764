#![allow(clippy::unwrap_used, missing_docs)]
//! Inequalities and bounds: the Clarabel QP path of the engine.

use num_dual::DualNum;
use olivar::engine::{Block, Error, InequalityKind, Problem, Settings, Status, solve};

/// `x0 + x1 - c = 0`.
struct SumIs(f64);
impl Block for SumIs {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        out[0] = x[0] + x[1] - self.0;
    }
}

/// `x0^2 + x1^2 - r^2` (`<= 0`: inside the circle of radius r).
struct InsideCircle(f64);
impl Block for InsideCircle {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        out[0] = x[0] * x[0] + x[1] * x[1] - self.0 * self.0;
    }
}

/// Distance between two points `(x0, x1)`, `(x2, x3)` equals `x4`.
struct Distance;
impl Block for Distance {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let dx = x[2] - x[0];
        let dy = x[3] - x[1];
        out[0] = (dx * dx + dy * dy).sqrt() - x[4];
    }
}

#[test]
fn active_bound_gives_the_closed_form_optimum() {
    // min (x-1)^2 + (y-1)^2 s.t. x + y = 1, x <= 0.2: x = 0.2, y = 0.8,
    // lambda = 0.2 (from y), mu = 0.6 (from x), [pvv] = 0.68 with dof 2.
    let mut p = Problem::new();
    let x = p.measured("x", 1.0, 1.0);
    let y = p.measured("y", 1.0, 1.0);
    let b = p.add_block("sum", &[x, y], SumIs(1.0)).unwrap();
    p.set_bounds(x, f64::NEG_INFINITY, 0.2).unwrap();
    let sol = solve(&p, &Settings::default()).unwrap();
    assert_eq!(sol.status, Status::Converged);
    assert!((sol.value(x) - 0.2).abs() < 1e-12, "{}", sol.value(x));
    assert!((sol.value(y) - 0.8).abs() < 1e-12);
    assert!((sol.multipliers(b)[0] - 0.2).abs() < 1e-10);
    assert_eq!(sol.inequalities.len(), 1);
    let row = &sol.inequalities[0];
    assert_eq!(row.kind, InequalityKind::UpperBound);
    assert_eq!(row.name, "x");
    assert!(row.active);
    assert!((row.multiplier - 0.6).abs() < 1e-10, "{}", row.multiplier);
    assert!(row.value.abs() < 1e-12);
    let st = sol.statistics.as_ref().unwrap();
    assert_eq!(st.dof, 2);
    assert!((st.pvv - 0.68).abs() < 1e-12);
}

#[test]
fn weighted_lower_bound_and_inactive_upper() {
    // min (x-1)^2/4 + (y-1)^2 s.t. x + y = 0, x in [0.5, 10]:
    // free optimum x = 0.6 (weights 1/4, 1): inside [0.5, 10]? Solve: stationarity
    // (x-1)/4 = (y-1) with y = -x -> x - 1 = -4x - 4 -> x = -0.6 < 0.5, so x = 0.5, y = -0.5.
    let mut p = Problem::new();
    let x = p.measured("x", 1.0, 4.0);
    let y = p.measured("y", 1.0, 1.0);
    p.add_block("sum", &[x, y], SumIs(0.0)).unwrap();
    p.set_bounds(x, 0.5, 10.0).unwrap();
    let sol = solve(&p, &Settings::default()).unwrap();
    assert_eq!(sol.status, Status::Converged);
    assert!((sol.value(x) - 0.5).abs() < 1e-12);
    assert!((sol.value(y) + 0.5).abs() < 1e-12);
    let lower = &sol.inequalities[0];
    let upper = &sol.inequalities[1];
    assert_eq!(lower.kind, InequalityKind::LowerBound);
    assert!(lower.active && lower.multiplier > 0.0);
    // x: (x-1)/4 + lambda - mu = 0, y: (y-1) + lambda = 0 -> lambda = 1.5, mu = 1.375.
    assert!(
        (lower.multiplier - 1.375).abs() < 1e-10,
        "{}",
        lower.multiplier
    );
    assert!(!upper.active && upper.multiplier == 0.0);
    assert!((upper.value - (0.5 - 10.0)).abs() < 1e-12);
}

#[test]
fn nonlinear_inequality_projects_onto_the_circle() {
    // min |p - (3, 4)|^2 s.t. |p| <= 1: p = (0.6, 0.8), mu from 2 mu p = (3,4) - p.
    let mut p = Problem::new();
    let a = p.measured("px", 3.0, 1.0);
    let b = p.measured("py", 4.0, 1.0);
    let id = p
        .add_inequality("circle", &[a, b], InsideCircle(1.0))
        .unwrap();
    assert_eq!(p.inequality_name(id), Some("circle"));
    let sol = solve(&p, &Settings::default()).unwrap();
    assert_eq!(sol.status, Status::Converged);
    assert!((sol.value(a) - 0.6).abs() < 1e-10, "{}", sol.value(a));
    assert!((sol.value(b) - 0.8).abs() < 1e-10);
    let row = &sol.inequalities[0];
    assert!(row.active);
    // (x - z) + 2 mu x = 0 -> mu = (3 - 0.6) / (2 * 0.6) = 2.
    assert!((row.multiplier - 2.0).abs() < 1e-8, "{}", row.multiplier);
}

fn network(with_inequality: bool) -> Problem {
    let mut p = Problem::new();
    let a = [p.fixed("ax", 0.0), p.fixed("ay", 0.0)];
    let b = [p.fixed("bx", 10.0), p.fixed("by", 0.0)];
    let c = [p.free("cx", 4.0), p.free("cy", 7.0)];
    let dac = p.measured("dac", 8.1, 0.01);
    let dbc = p.measured("dbc", 7.9, 0.02);
    let dab = p.measured("dab", 10.05, 0.01);
    let dab2 = p.measured("dab2", 9.97, 0.04);
    p.add_block("ac", &[a[0], a[1], c[0], c[1], dac], Distance)
        .unwrap();
    p.add_block("bc", &[b[0], b[1], c[0], c[1], dbc], Distance)
        .unwrap();
    p.add_block("ab", &[a[0], a[1], b[0], b[1], dab], Distance)
        .unwrap();
    p.add_block("ab2", &[a[0], a[1], b[0], b[1], dab2], Distance)
        .unwrap();
    if with_inequality {
        // c stays within 100 m of the origin, and dac below 20: both far from active.
        p.add_inequality("radius", &[c[0], c[1]], InsideCircle(100.0))
            .unwrap();
        p.set_bounds(dac, 0.0, 20.0).unwrap();
    }
    p
}

#[test]
fn inactive_inequalities_give_todays_answer_bit_for_bit() {
    let plain = solve(&network(false), &Settings::default()).unwrap();
    let ineq = solve(&network(true), &Settings::default()).unwrap();
    assert_eq!(plain.status, Status::Converged);
    assert_eq!(ineq.status, Status::Converged);
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&plain.values), bits(&ineq.values));
    assert_eq!(bits(plain.all_multipliers()), bits(ineq.all_multipliers()));
    let (sp, si) = (plain.statistics.unwrap(), ineq.statistics.unwrap());
    assert_eq!(sp.dof, si.dof);
    assert_eq!(sp.variance_factor.to_bits(), si.variance_factor.to_bits());
    assert_eq!(ineq.inequalities.len(), 3);
    assert!(ineq.inequalities.iter().all(|r| !r.active && r.value < 0.0));
}

#[test]
fn active_inequality_changes_the_network() {
    // Pull c inside a circle of radius 5 around a: the distance ac is corrected to 5.
    let mut p = network(false);
    let cx = olivar::engine::VarId(4);
    let cy = olivar::engine::VarId(5);
    p.add_inequality("radius", &[cx, cy], InsideCircle(5.0))
        .unwrap();
    let sol = solve(&p, &Settings::default()).unwrap();
    assert_eq!(sol.status, Status::Converged);
    let r = sol.value(cx).hypot(sol.value(cy));
    assert!((r - 5.0).abs() < 1e-9, "{r}");
    assert!(sol.inequalities[0].active && sol.inequalities[0].multiplier > 0.0);
    assert!(sol.constraint_violation < 1e-9);
}

#[test]
fn infeasible_bounds_are_reported_with_their_names() {
    // x + y = 1 with x >= 0.8 and y >= 0.5: no feasible point.
    let mut p = Problem::new();
    let x = p.measured("x", 1.0, 1.0);
    let y = p.measured("y", 1.0, 1.0);
    p.add_block("sum", &[x, y], SumIs(1.0)).unwrap();
    p.set_bounds(x, 0.8, f64::INFINITY).unwrap();
    p.set_bounds(y, 0.5, f64::INFINITY).unwrap();
    let sol = solve(&p, &Settings::default()).unwrap();
    let Status::Infeasible { constraints } = &sol.status else {
        panic!("expected Infeasible, got {:?}", sol.status);
    };
    assert!(constraints.contains(&"sum".to_string()), "{constraints:?}");
    assert!(constraints.contains(&"lower bound of x".to_string()));
    assert!(constraints.contains(&"lower bound of y".to_string()));
    assert!(!sol.converged());
    assert!(sol.statistics.is_none());
}

#[test]
fn bad_bounds_are_refused() {
    let mut p = Problem::new();
    let x = p.measured("x", 1.0, 1.0);
    let k = p.fixed("k", 1.0);
    for (v, lo, hi, what) in [
        (x, f64::NAN, 1.0, "NaN"),
        (x, 2.0, 1.0, "exceeds"),
        (k, 0.0, 1.0, "fixed"),
        (olivar::engine::VarId(9), 0.0, 1.0, "not a variable"),
    ] {
        let e = p.set_bounds(v, lo, hi).unwrap_err();
        assert!(matches!(e, Error::InvalidBound { .. }));
        assert!(e.to_string().contains(what), "{e}");
    }
    assert!(!p.has_inequalities());
}
