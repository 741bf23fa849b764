#![allow(clippy::unwrap_used, clippy::needless_range_loop, missing_docs)]
//! Engine behaviour: free and fixed variables, covariances, statistics, redundant and
//! inconsistent constraints, the observer, and Gauss-Newton vs exact Hessian.

use num_dual::DualNum;
use olivar::engine::{
    Block, Error, HessianMode, KktStrategy, ObserverAction, Problem, Settings, Status, VarId,
    solve_with_observer,
};

use crate::checked::solve;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// x1 - x0 - h = 0 (levelling: height difference h between points 0 and 1).
struct HeightDiff;
impl Block for HeightDiff {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        out[0] = x[1] - x[0] - x[2];
    }
}

/// x0 - x1 = 0.
struct Equal;
impl Block for Equal {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        out[0] = x[0] - x[1];
    }
}

/// Levelling network: fixed benchmark H0 = 10, free heights H1..H3, lines with variances.
/// Returns the problem, the free ids, and the design (from, to, observed, variance).
#[allow(clippy::type_complexity)]
fn levelling(noise: &[f64]) -> (Problem, Vec<VarId>, Vec<(usize, usize, f64, f64)>) {
    let truth = [10.0, 11.5, 9.25, 12.0];
    let lines = [
        (0, 1, 0.01),
        (1, 2, 0.02),
        (2, 3, 0.01),
        (0, 3, 0.04),
        (0, 2, 0.01),
        (1, 3, 0.02),
    ];
    let mut p = Problem::new();
    let h0 = p.fixed("H0", truth[0]);
    let mut ids = vec![h0];
    for (i, t) in truth.iter().enumerate().skip(1) {
        ids.push(p.free(format!("H{i}"), t + 0.3));
    }
    let mut design = Vec::new();
    for (k, &(a, b, v)) in lines.iter().enumerate() {
        let obs = truth[b] - truth[a] + noise[k] * f64::sqrt(v);
        let h = p.measured(format!("h{a}{b}"), obs, v);
        p.add_block(format!("line{a}{b}"), &[ids[a], ids[b], h], HeightDiff)
            .unwrap();
        design.push((a, b, obs, v));
    }
    (p, ids, design)
}

/// Dense inverse by Gauss-Jordan (test oracle).
fn inverse(a: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let n = a.len();
    let mut m: Vec<Vec<f64>> = a
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let mut row = r.clone();
            row.extend((0..n).map(|j| if i == j { 1.0 } else { 0.0 }));
            row
        })
        .collect();
    for c in 0..n {
        let p = (c..n)
            .max_by(|&i, &j| m[i][c].abs().total_cmp(&m[j][c].abs()))
            .unwrap();
        m.swap(c, p);
        let d = m[c][c];
        for v in m[c].iter_mut() {
            *v /= d;
        }
        for r in 0..n {
            if r != c {
                let f = m[r][c];
                let rc = m[c].clone();
                for (v, w) in m[r].iter_mut().zip(rc) {
                    *v -= f * w;
                }
            }
        }
    }
    m.into_iter().map(|r| r[n..].to_vec()).collect()
}

/// Parametric adjustment oracle: normal equations for the levelling network.
fn levelling_oracle(design: &[(usize, usize, f64, f64)]) -> (Vec<f64>, Vec<Vec<f64>>) {
    // Unknowns H1..H3; H0 = 10. Observation h = H_b - H_a.
    let mut n = vec![vec![0.0; 3]; 3];
    let mut u = [0.0; 3];
    for &(a, b, obs, v) in design {
        let mut row = [0.0; 3];
        let mut rhs = obs;
        if a == 0 {
            rhs += 10.0;
        } else {
            row[a - 1] -= 1.0;
        }
        row[b - 1] += 1.0;
        for i in 0..3 {
            u[i] += row[i] * rhs / v;
            for j in 0..3 {
                n[i][j] += row[i] * row[j] / v;
            }
        }
    }
    let q = inverse(&n);
    let x = (0..3)
        .map(|i| (0..3).map(|j| q[i][j] * u[j]).sum())
        .collect();
    (x, q)
}

#[test]
fn free_and_fixed_variables_match_parametric_adjustment() {
    let noise = [0.5, -1.2, 0.3, 2.0, -0.7, 0.1];
    let (p, ids, design) = levelling(&noise);
    let (x, q) = levelling_oracle(&design);
    for kkt in [KktStrategy::Reduced, KktStrategy::Full] {
        for hessian in [HessianMode::GaussNewton, HessianMode::Exact] {
            let settings = Settings {
                kkt,
                hessian,
                ..Settings::default()
            };
            let sol = solve(&p, &settings).unwrap();
            assert_eq!(sol.status, Status::Converged);
            assert_eq!(sol.value(ids[0]), 10.0, "fixed variable moved");
            for i in 0..3 {
                assert!(
                    (sol.value(ids[i + 1]) - x[i]).abs() < 1e-11,
                    "{kkt:?} {hessian:?}"
                );
            }
            let cov = sol.covariance(&ids).unwrap();
            for i in 0..4 {
                for j in 0..4 {
                    let want = if i == 0 || j == 0 {
                        0.0
                    } else {
                        q[i - 1][j - 1]
                    };
                    assert!(
                        (cov[i * 4 + j] - want).abs() < 1e-12,
                        "cov {i} {j}: {} vs {want}",
                        cov[i * 4 + j]
                    );
                }
            }
            let st = sol.statistics.unwrap();
            assert_eq!(st.dof, 3);
            let sum_r: f64 = st.redundancy.iter().flatten().sum();
            assert!(
                (sum_r - 3.0).abs() < 1e-9,
                "redundancy numbers sum to dof, got {sum_r}"
            );
            assert!(st.redundancy[ids[1].0].is_none());
        }
    }
}

#[test]
fn variance_factor_is_near_one_and_a_blunder_is_flagged() {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let n01 = Normal::new(0.0, 1.0).unwrap();
    let runs = 300;
    let mut sum = 0.0;
    for _ in 0..runs {
        let noise: Vec<f64> = (0..6).map(|_| n01.sample(&mut rng)).collect();
        let (p, _, _) = levelling(&noise);
        let sol = solve(&p, &Settings::default()).unwrap();
        sum += sol.statistics.unwrap().variance_factor;
    }
    let mean = sum / runs as f64;
    // E = 1, sd of the mean = sqrt(2/3 / 300) = 0.047.
    assert!((mean - 1.0).abs() < 0.2, "mean variance factor {mean}");

    let mut noise = [0.2, -0.4, 0.1, 0.3, -0.2, 0.0];
    noise[4] = 40.0; // a 40-sigma blunder on line 0-2
    let (p, _, _) = levelling(&noise);
    let sol = solve(&p, &Settings::default()).unwrap();
    let st = sol.statistics.unwrap();
    assert!(!st.chi2_passed);
    let flagged = st.flagged();
    assert!(!flagged.is_empty());
    assert_eq!(p.variables()[flagged[0].0.0].name, "h02");
}

#[test]
fn statistics_beyond_their_limits_say_why_and_leave_the_fit() {
    let noise = [0.2, -0.4, 0.1, 0.3, -0.2, 0.5];
    let (p, free, _) = levelling(&noise);
    let full = solve(&p, &Settings::default()).unwrap();
    let st = full.statistics.as_ref().unwrap();
    assert!(st.not_computed.is_none());
    let measured: Vec<usize> = (0..p.variables().len())
        .filter(|&i| st.redundancy[i].is_some())
        .collect();
    assert_eq!(measured.len(), 6);
    // No selected inversion (any factor is too large) but few enough measurements: the
    // per-measurement solves give the same redundancy numbers.
    let per_solve = Settings {
        selected_inverse_max_entries: 0,
        ..Settings::default()
    };
    let sol = solve(&p, &per_solve).unwrap();
    let st2 = sol.statistics.as_ref().unwrap();
    assert!(st2.not_computed.is_none());
    for &i in &measured {
        let (a, b) = (st.redundancy[i].unwrap(), st2.redundancy[i].unwrap());
        assert!((a - b).abs() < 1e-9, "r {a} vs {b}");
    }
    // Covariances fall back to solves: the same values.
    let (c1, c2) = (
        full.covariances(std::slice::from_ref(&free)).unwrap(),
        sol.covariances(std::slice::from_ref(&free)).unwrap(),
    );
    for (a, b) in c1[0].iter().zip(&c2[0]) {
        assert!((a - b).abs() <= 1e-12 * a.abs().max(1e-6), "cov {a} vs {b}");
    }
    // Neither: no redundancy numbers or w-tests, and the reason names both limits; the fit
    // is the same.
    let none = Settings {
        selected_inverse_max_entries: 0,
        redundancy_limit: 5,
        ..Settings::default()
    };
    let sol = solve(&p, &none).unwrap();
    let st3 = sol.statistics.as_ref().unwrap();
    let why = st3.not_computed.as_deref().expect("a reason");
    assert!(
        why.contains("6 measured variables")
            && why.contains("redundancy_limit = 5")
            && why.contains("selected_inverse_max_entries = 0"),
        "{why}"
    );
    assert!(st3.redundancy.iter().chain(&st3.w).all(Option::is_none));
    assert_eq!(st3.dof, st.dof);
    assert!((st3.variance_factor - st.variance_factor).abs() < 1e-12);
}

#[test]
fn duplicated_consistent_constraint_is_named_and_still_solved() {
    let mut p = Problem::new();
    let a = p.measured("a", 1.0, 1.0);
    let b = p.measured("b", 2.0, 1.0);
    p.add_block("eq", &[a, b], Equal).unwrap();
    p.add_block("eq again", &[a, b], Equal).unwrap();
    for kkt in [KktStrategy::Reduced, KktStrategy::Full] {
        let sol = solve(
            &p,
            &Settings {
                kkt,
                ..Settings::default()
            },
        )
        .unwrap();
        assert_eq!(
            sol.status,
            Status::RankDeficient {
                dependent: vec![("eq again".to_string(), 0)]
            }
        );
        assert!(sol.is_optimal());
        assert!((sol.value(a) - 1.5).abs() < 1e-10 && (sol.value(b) - 1.5).abs() < 1e-10);
        assert_eq!(sol.statistics.unwrap().dof, 1);
    }
}

/// x0 - c = 0.
struct Pin(f64);
impl Block for Pin {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        out[0] = x[0] - self.0;
    }
}

#[test]
fn inconsistent_constraints_are_not_reported_converged() {
    let mut p = Problem::new();
    let a = p.measured("a", 1.0, 1.0);
    p.add_block("a is 1", &[a], Pin(1.0)).unwrap();
    p.add_block("a is 2", &[a], Pin(2.0)).unwrap();
    let sol = solve(&p, &Settings::default()).unwrap();
    assert!(!sol.is_optimal(), "{:?}", sol.status);
    // Contradictory, not merely dependent: named, with the violation.
    match &sol.status {
        Status::Inconsistent {
            dependent,
            constraint_violation,
        } => {
            assert_eq!(dependent.len(), 1, "{dependent:?}");
            assert!(dependent[0].0 == "a is 1" || dependent[0].0 == "a is 2");
            assert!(*constraint_violation > 0.1, "{constraint_violation}");
        }
        other => panic!("expected Inconsistent, got {other:?}"),
    }
    assert!(sol.constraint_violation > 0.1);
}

/// `y = x` (two variables), for dependent-but-consistent rows.
struct Same;
impl Block for Same {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        out[0] = x[1] - x[0];
    }
}

#[test]
fn dependent_constraints_are_told_apart_from_contradictory_ones() {
    // a = b, b = c, a = c: the third row is the difference of the first two. Consistent
    // (a = b = c holds all three): rank-deficient at the optimum. With c = a + 1 instead the
    // rows contradict: inconsistent, the violation reported.
    for kkt in [KktStrategy::Reduced, KktStrategy::Full] {
        let settings = Settings {
            kkt,
            ..Settings::default()
        };
        let mut p = Problem::new();
        let a = p.measured("a", 1.0, 1.0);
        let b = p.measured("b", 2.0, 1.0);
        let c = p.measured("c", 4.0, 1.0);
        p.add_block("a=b", &[a, b], Same).unwrap();
        p.add_block("b=c", &[b, c], Same).unwrap();
        p.add_block("a=c", &[a, c], Same).unwrap();
        let sol = solve(&p, &settings).unwrap();
        assert!(sol.is_optimal(), "{:?}", sol.status);
        match &sol.status {
            Status::RankDeficient { dependent } => assert_eq!(dependent.len(), 1),
            other => panic!("expected RankDeficient, got {other:?}"),
        }
        for v in [a, b, c] {
            assert!((sol.value(v) - 7.0 / 3.0).abs() < 1e-9, "{}", sol.value(v));
        }
        let mut q = Problem::new();
        let a = q.measured("a", 1.0, 1.0);
        let b = q.measured("b", 2.0, 1.0);
        let c = q.measured("c", 4.0, 1.0);
        q.add_block("a=b", &[a, b], Same).unwrap();
        q.add_block("b=c", &[b, c], Same).unwrap();
        q.add_block("a+1=c", &[a, c], Offset(1.0)).unwrap();
        let sol = solve(&q, &settings).unwrap();
        assert!(!sol.is_optimal(), "{:?}", sol.status);
        match &sol.status {
            Status::Inconsistent {
                dependent,
                constraint_violation,
            } => {
                assert_eq!(dependent.len(), 1, "{dependent:?}");
                assert!(*constraint_violation > 0.1, "{constraint_violation}");
            }
            other => panic!("expected Inconsistent, got {other:?}"),
        }
    }
}

/// `y = x + d`.
struct Offset(f64);
impl Block for Offset {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        out[0] = x[1] - x[0] - self.0;
    }
}

/// `m = sin(theta)`: a measured length against a free angle.
struct SinOf;
impl Block for SinOf {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        out[0] = x[0] - x[1].sin();
    }
}

#[test]
fn a_start_too_large_to_check_is_refused_by_name() {
    // A free angle started at 1e15 rad: f64 values there are 0.125 apart, so no constraint
    // reading it can be verified to 1e-10. Refused, naming the variable and the bound.
    let mut p = Problem::new();
    let m = p.measured("m", 0.36, 1e-4);
    let _ = p.free("theta", 1e15);
    let theta = VarId(1);
    p.add_block("m=sin", &[m, theta], SinOf).unwrap();
    match solve(&p, &Settings::default()) {
        Err(e @ Error::ValueTooLarge { .. }) => {
            let Error::ValueTooLarge {
                name, index, limit, ..
            } = &e
            else {
                unreachable!()
            };
            assert_eq!((name.as_str(), *index), ("theta", 1));
            assert_eq!(*limit, 1e7);
            assert!(e.to_string().contains("theta"), "{e}");
        }
        Err(e) => panic!("expected ValueTooLarge, got {e:?}"),
        Ok(sol) => panic!("expected ValueTooLarge, got {:?}", sol.status),
    }
    // A value under the bound solves and the claim holds in the row's units (checked by
    // `solve`).
    let mut p = Problem::new();
    let m = p.measured("m", 0.36, 1e-4);
    let theta = p.free("theta", 1e5 + 0.3);
    p.add_block("m=sin", &[m, theta], SinOf).unwrap();
    let sol = solve(&p, &Settings::default()).unwrap();
    assert_eq!(sol.status, Status::Converged, "{:?}", sol.status);
    assert!((sol.value(theta).sin() - 0.36).abs() < 1e-9);
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(32))]

    /// Starts of every magnitude from 1 to 1e16 rad: above the documented bound the start is
    /// refused by name; below it, a `Converged` solve satisfies the row in radians (asserted
    /// by `solve`, and here on the angle itself). Never a violated row reported converged.
    #[test]
    fn starts_of_any_magnitude_are_refused_or_solved_in_the_rows_units(
        exponent in 0.0f64..16.0,
        negative in proptest::bool::ANY,
    ) {
        let start = if negative { -1.0 } else { 1.0 } * 10f64.powf(exponent);
        let mut p = Problem::new();
        let m = p.measured("m", 0.36, 1e-4);
        let theta = p.free("theta", start);
        p.add_block("m=sin", &[m, theta], SinOf).unwrap();
        match solve(&p, &Settings::default()) {
            Err(Error::ValueTooLarge { name, limit, .. }) => {
                proptest::prop_assert_eq!(name.as_str(), "theta");
                proptest::prop_assert!(start.abs() > limit, "{} refused under {}", start, limit);
            }
            Err(e) => proptest::prop_assert!(false, "{}", e),
            Ok(sol) => {
                proptest::prop_assert!(start.abs() <= 1e7, "{} accepted", start);
                if sol.status == Status::Converged {
                    // The documented allowance: 1e-10, or the round-off of the row's terms
                    // `min(1e-13 (|m| + |cos(theta) theta|), 1e-6)`.
                    let (mv, t) = (sol.value(m), sol.value(theta));
                    let r = mv - t.sin();
                    let allow = 1e-10f64.max((1e-13 * (mv.abs() + (t.cos() * t).abs())).min(1e-6));
                    proptest::prop_assert!(r.abs() <= allow, "row off by {:e} > {:e} at start {:e}", r, allow, start);
                }
            }
        }
    }
}

#[test]
fn observer_sees_iterations_and_can_stop() {
    let mut p = Problem::new();
    let x = p.measured("x", 3.0, 1.0);
    let y = p.measured("y", 4.0, 1.0);
    struct Circle;
    impl Block for Circle {
        fn residuals(&self) -> usize {
            1
        }
        fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
            out[0] = x[0] * x[0] + x[1] * x[1] - 1.0;
        }
    }
    p.add_block("circle", &[x, y], Circle).unwrap();
    let mut seen = Vec::new();
    let sol = solve_with_observer(&p, &Settings::default(), |i| {
        seen.push(i.clone());
        ObserverAction::Continue
    })
    .unwrap();
    assert_eq!(sol.status, Status::Converged);
    assert!(seen.len() >= 3);
    assert!(
        seen.windows(2)
            .all(|w| w[1].iteration == w[0].iteration + 1)
    );
    assert!(seen[seen.len() - 1].constraint_violation <= 1e-10);
    let stopped = solve_with_observer(&p, &Settings::default(), |_| ObserverAction::Stop).unwrap();
    assert_eq!(stopped.status, Status::Stopped);
    assert!(!stopped.converged());
}

#[test]
fn max_iterations_returns_last_iterate() {
    let mut p = Problem::new();
    let x = p.measured("x", 3.0, 1.0);
    let y = p.measured("y", 4.0, 1.0);
    struct Quartic;
    impl Block for Quartic {
        fn residuals(&self) -> usize {
            1
        }
        fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
            out[0] = (x[0] * x[0] + x[1] * x[1]).powi(2) - 1.0;
        }
    }
    p.add_block("q", &[x, y], Quartic).unwrap();
    let sol = solve(
        &p,
        &Settings {
            max_iterations: 1,
            ..Settings::default()
        },
    )
    .unwrap();
    assert_eq!(sol.status, Status::MaxIterations);
    assert_eq!(sol.iterations, 1);
    assert!(sol.value(x) != 3.0, "the step was taken");
    assert!(sol.statistics.is_none());
}

/// sqrt(x) - 1 with x measured negative: NaN from the block.
struct SqrtBlock;
impl Block for SqrtBlock {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        out[0] = x[0].sqrt() - 1.0;
    }
}

#[test]
fn non_finite_block_is_named() {
    let mut p = Problem::new();
    let x = p.measured("x", -4.0, 1.0);
    p.add_block("root", &[x], SqrtBlock).unwrap();
    let sol = solve(&p, &Settings::default()).unwrap();
    assert_eq!(
        sol.status,
        Status::NonFinite {
            block: "root".into()
        }
    );
}

#[test]
fn bad_inputs_get_named_errors() {
    let with = |f: &dyn Fn(&mut Problem) -> VarId| {
        let mut p = Problem::new();
        let a = p.measured("a", 1.0, 1.0);
        let b = f(&mut p);
        p.add_block("eq", &[a, b], Equal).unwrap();
        solve(&p, &Settings::default())
    };
    assert!(
        matches!(with(&|p| p.measured("b", f64::NAN, 1.0)), Err(Error::NonFiniteObservation { name, .. }) if name == "b")
    );
    assert!(matches!(
        with(&|p| p.measured("b", f64::INFINITY, 1.0)),
        Err(Error::NonFiniteObservation { .. })
    ));
    assert!(
        matches!(with(&|p| p.measured("b", 1.0, 0.0)), Err(Error::BadVariance { name, .. }) if name == "b")
    );
    assert!(matches!(
        with(&|p| p.measured("b", 1.0, -1.0)),
        Err(Error::BadVariance { .. })
    ));
    assert!(matches!(
        with(&|p| p.measured("b", 1.0, f64::NAN)),
        Err(Error::BadVariance { .. })
    ));
    assert!(
        matches!(with(&|p| p.free("b", f64::NAN)), Err(Error::NonFiniteValue { name, .. }) if name == "b")
    );
    assert!(matches!(
        with(&|p| p.fixed("b", f64::NEG_INFINITY)),
        Err(Error::NonFiniteValue { .. })
    ));

    let mut p = Problem::new();
    p.measured("a", 1.0, 1.0);
    assert_eq!(
        solve(&p, &Settings::default()).err(),
        Some(Error::NoConstraints)
    );

    let mut p = Problem::new();
    let a = p.free("a", 1.0);
    let b = p.fixed("b", 1.0);
    p.add_block("eq", &[a, b], Equal).unwrap();
    assert_eq!(
        solve(&p, &Settings::default()).err(),
        Some(Error::NoMeasurements)
    );

    let mut p = Problem::new();
    let a = p.measured("a", 1.0, 1.0);
    let b = p.measured("b", 1.0, 1.0);
    p.free("lonely", 0.0);
    p.add_block("eq", &[a, b], Equal).unwrap();
    assert!(
        matches!(solve(&p, &Settings::default()), Err(Error::UnconstrainedFree { name, .. }) if name == "lonely")
    );

    let mut p = Problem::new();
    let a = p.measured("a", 1.0, 1.0);
    assert!(matches!(
        p.add_block("bad", &[a, VarId(7)], Equal),
        Err(Error::UnknownVariable { index: 7, .. })
    ));
    assert!(matches!(
        p.add_block("rep", &[a, a], Equal),
        Err(Error::RepeatedVariable { .. })
    ));
    assert!(matches!(
        p.add_block("empty", &[], Equal),
        Err(Error::EmptyBlock { .. })
    ));

    let mut p = Problem::new();
    let a = p.measured("a", 1.0, 1.0);
    let b = p.measured("b", 2.0, 1.0);
    p.add_block("eq", &[a, b], Equal).unwrap();
    let bad = Settings {
        feasibility_tol: 0.0,
        ..Settings::default()
    };
    assert!(matches!(
        solve(&p, &bad),
        Err(Error::InvalidSettings {
            field: "feasibility_tol",
            ..
        })
    ));
    let sol = solve(&p, &Settings::default()).unwrap();
    assert!(matches!(
        sol.covariance(&[VarId(9)]),
        Err(Error::CovarianceIndex { index: 9, .. })
    ));
}

#[test]
fn large_problem_names_dependent_row_and_matches_closed_form() {
    // A levelling line of n free heights from a fixed start, each leg measured twice (two
    // independent lines), plus one duplicated block: > 2 * 8192 blocks, so the evaluation
    // runs in parallel and the rank check uses the sparse Gram factorisation.
    let n = 9000;
    let mut p = Problem::new();
    let mut h = vec![p.fixed("H0", 0.0)];
    for i in 1..=n {
        h.push(p.free(format!("H{i}"), 0.0));
    }
    let mut legs = Vec::new();
    for i in 1..=n {
        let a = 1.0 + 0.001 * (i % 7) as f64;
        let b = a + 0.002 * ((i % 3) as f64 - 1.0);
        let ma = p.measured(format!("a{i}"), a, 1e-4);
        let mb = p.measured(format!("b{i}"), b, 1e-4);
        p.add_block(format!("la{i}"), &[h[i - 1], h[i], ma], HeightDiff)
            .unwrap();
        p.add_block(format!("lb{i}"), &[h[i - 1], h[i], mb], HeightDiff)
            .unwrap();
        legs.push((a + b) / 2.0);
        if i == 4321 {
            p.add_block("la4321 again", &[h[i - 1], h[i], ma], HeightDiff)
                .unwrap();
        }
    }
    let sol = solve(
        &p,
        &Settings {
            statistics: false,
            ..Settings::default()
        },
    )
    .unwrap();
    match &sol.status {
        Status::RankDeficient { dependent } => {
            assert_eq!(dependent.len(), 1, "{dependent:?}");
            assert!(dependent[0].0 == "la4321" || dependent[0].0 == "la4321 again");
        }
        other => panic!("expected RankDeficient, got {other:?}"),
    }
    assert!(sol.is_optimal());
    // Equal weights: each leg is the mean of its two measurements. Heights reach ~1e4 m along
    // a 9000-leg chain (condition ~ n^2), so compare to 1e-12 relative.
    let mut acc = 0.0;
    for i in 1..=n {
        acc += legs[i - 1];
        assert!(
            (sol.value(h[i]) - acc).abs() < 1e-12 * acc.max(1.0),
            "H{i}: {} vs {acc}",
            sol.value(h[i])
        );
    }
}
