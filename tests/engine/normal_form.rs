#![allow(clippy::unwrap_used, missing_docs)]
//! The normal KKT form (multipliers eliminated: a positive definite system in the free
//! variables) against the reduced and full forms, and the modified-Newton reuse of its
//! factorisation.

use num_dual::DualNum;
use olivar::engine::{
    Block, Error, KktStrategy, Problem, Settings, Solution, Status, VarId, VarKind,
};

use crate::checked::solve;

/// `|b - a| - d` over `[ax, ay, bx, by, d]` (also used by `datum.rs`).
pub(crate) struct Dist;
impl Block for Dist {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let (dx, dy) = (x[2] - x[0], x[3] - x[1]);
        out[0] = (dx * dx + dy * dy).sqrt() - x[4];
    }
}

/// Angle at `b` from `a` to `c` minus the measured one, over `[ax, ay, bx, by, cx, cy, t]`.
struct Angle;
impl Block for Angle {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let (ux, uy) = (x[0] - x[2], x[1] - x[3]);
        let (vx, vy) = (x[4] - x[2], x[5] - x[3]);
        out[0] = (ux * vy - uy * vx).atan2(ux * vx + uy * vy) - x[6];
    }
}

/// Turn from direction `b - a` to `c - b` minus the measured one, over
/// `[ax, ay, bx, by, cx, cy, t]` (also used by `datum.rs`).
pub(crate) struct Turn;
impl Block for Turn {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let (ux, uy) = (x[2] - x[0], x[3] - x[1]);
        let (vx, vy) = (x[4] - x[2], x[5] - x[3]);
        out[0] = (ux * vy - uy * vx).atan2(ux * vx + uy * vy) - x[6];
    }
}

/// A 4 x 3 grid of points, two of them fixed (or none), with every horizontal, vertical and
/// diagonal distance and one angle per interior point measured with deterministic "noise";
/// starts 0.3 m off.
fn network(fix: bool) -> (Problem, Vec<(VarId, VarId)>) {
    let mut p = Problem::new();
    let truth: Vec<(f64, f64)> = (0..12)
        .map(|k| {
            let (i, j) = ((k % 4) as f64, (k / 4) as f64);
            (
                6.0 * i + 0.2 * (j * 1.7).sin(),
                4.0 * j + 0.1 * (i * 2.3).cos(),
            )
        })
        .collect();
    let mut pts = Vec::new();
    for (k, &(x, y)) in truth.iter().enumerate() {
        if fix && (k == 0 || k == 3) {
            pts.push((p.fixed(format!("x{k}"), x), p.fixed(format!("y{k}"), y)));
        } else {
            let off = 0.3 * ((k as f64) * 0.77).sin();
            pts.push((
                p.free(format!("x{k}"), x + off),
                p.free(format!("y{k}"), y - off),
            ));
        }
    }
    let mut noise = 0.37f64;
    let mut next = || {
        noise = (noise * 7.13 + 0.19).fract();
        noise - 0.5
    };
    let mut pairs = Vec::new();
    for k in 0..12 {
        let (i, j) = (k % 4, k / 4);
        if i + 1 < 4 {
            pairs.push((k, k + 1));
        }
        if j + 1 < 3 {
            pairs.push((k, k + 4));
        }
        if i + 1 < 4 && j + 1 < 3 {
            pairs.push((k, k + 5));
        }
    }
    for (a, b) in pairs {
        let d = (truth[b].0 - truth[a].0).hypot(truth[b].1 - truth[a].1);
        let v = p.measured(format!("d{a}-{b}"), d + 0.02 * next(), 1e-4);
        let (pa, pb) = (pts[a], pts[b]);
        p.add_block(format!("dist{a}-{b}"), &[pa.0, pa.1, pb.0, pb.1, v], Dist)
            .unwrap();
    }
    for k in [5, 6] {
        let (a, b, c) = (k - 1, k, k + 4);
        let (ux, uy) = (truth[a].0 - truth[b].0, truth[a].1 - truth[b].1);
        let (vx, vy) = (truth[c].0 - truth[b].0, truth[c].1 - truth[b].1);
        let t = (ux * vy - uy * vx).atan2(ux * vx + uy * vy);
        let v = p.measured(format!("t{k}"), t + 2e-3 * next(), 1e-6);
        let (pa, pb, pc) = (pts[a], pts[b], pts[c]);
        p.add_block(
            format!("angle{k}"),
            &[pa.0, pa.1, pb.0, pb.1, pc.0, pc.1, v],
            Angle,
        )
        .unwrap();
    }
    (p, pts)
}

fn with(kkt: KktStrategy, reuse: bool) -> Settings {
    Settings {
        kkt,
        reuse_factorization: reuse,
        ..Settings::default()
    }
}

fn assert_same(a: &Solution, b: &Solution, pts: &[(VarId, VarId)]) {
    assert_eq!(a.status, Status::Converged);
    assert_eq!(b.status, Status::Converged);
    for (x, y) in a.values.iter().zip(&b.values) {
        assert!((x - y).abs() < 1e-9, "{x} vs {y}");
    }
    let (sa, sb) = (
        a.statistics.as_ref().unwrap(),
        b.statistics.as_ref().unwrap(),
    );
    assert_eq!(sa.dof, sb.dof);
    assert!((sa.variance_factor - sb.variance_factor).abs() < 1e-9 * sa.variance_factor);
    for (ra, rb) in sa.redundancy.iter().zip(&sb.redundancy) {
        match (ra, rb) {
            (Some(ra), Some(rb)) => assert!((ra - rb).abs() < 1e-9, "{ra} vs {rb}"),
            (None, None) => {}
            _ => panic!("redundancy present in one form only"),
        }
    }
    let vars = [pts[6].0, pts[6].1, pts[9].0];
    let (ca, cb) = (a.covariance(&vars).unwrap(), b.covariance(&vars).unwrap());
    let scale = ca.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(scale > 0.0);
    for (u, v) in ca.iter().zip(&cb) {
        assert!((u - v).abs() < 1e-9 * scale, "{u} vs {v}");
    }
}

#[test]
fn normal_form_matches_reduced_and_full_forms() {
    let (p, pts) = network(true);
    let normal = solve(&p, &with(KktStrategy::Normal, false)).unwrap();
    // The normal system has one row per free variable (10 points x 2).
    assert_eq!(normal.timings.kkt_dim, 20);
    for kkt in [KktStrategy::Reduced, KktStrategy::Full] {
        let other = solve(&p, &with(kkt, false)).unwrap();
        assert!(other.timings.kkt_dim > 20);
        assert_same(&normal, &other, &pts);
    }
    // Observation equations: Auto picks the normal form.
    let auto = solve(&p, &Settings::default()).unwrap();
    assert_eq!(auto.timings.kkt_dim, 20);
}

#[test]
fn reusing_the_factorisation_gives_the_same_solution() {
    let (p, pts) = network(true);
    let fresh = solve(&p, &with(KktStrategy::Normal, false)).unwrap();
    let reused = solve(&p, &with(KktStrategy::Normal, true)).unwrap();
    assert_eq!(fresh.timings.stale_steps, 0);
    assert!(reused.timings.stale_steps > 0, "{:?}", reused.timings);
    assert!(reused.timings.factorizations < fresh.timings.factorizations + 1);
    assert_same(&fresh, &reused, &pts);
}

#[test]
fn normal_form_refuses_rows_without_measurements() {
    // A constraint on free variables only: no measured variable in its row.
    let (mut p, pts) = network(true);
    struct Sum;
    impl Block for Sum {
        fn residuals(&self) -> usize {
            1
        }
        fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
            out[0] = x[0] + x[1] - 10.0;
        }
    }
    p.add_block("sum", &[pts[5].0, pts[5].1], Sum).unwrap();
    match solve(&p, &with(KktStrategy::Normal, true)) {
        Err(Error::Factorization(msg)) => assert!(msg.contains("measured variable"), "{msg}"),
        Err(e) => panic!("expected a factorisation error, got {e}"),
        Ok(s) => panic!("expected a factorisation error, got {:?}", s.status),
    }
    // Auto falls back to another form and solves it.
    let s = solve(&p, &Settings::default()).unwrap();
    assert_eq!(s.status, Status::Converged);
    assert!((s.value(pts[5].0) + s.value(pts[5].1) - 10.0).abs() < 1e-10);
}

#[test]
fn datum_defect_ends_as_with_the_full_form() {
    // No fixed points: the network can translate and rotate freely and the normal matrix is
    // singular; the measured corrections are still determined. Auto (which tries the normal
    // form first) must end as the full form does: both `Underdetermined` naming 3
    // coordinates, same objective and corrections.
    let (p, _) = network(false);
    let auto = solve(&p, &Settings::default()).unwrap();
    let full = solve(&p, &with(KktStrategy::Full, false)).unwrap();
    for s in [&auto, &full] {
        match &s.status {
            Status::Underdetermined { free } => assert_eq!(free.len(), 3, "{free:?}"),
            other => panic!("expected Underdetermined, got {other:?}"),
        }
    }
    assert!((auto.objective - full.objective).abs() <= 1e-9 * full.objective);
    for (v, (a, b)) in p
        .variables()
        .iter()
        .zip(auto.corrections.iter().zip(&full.corrections))
    {
        if matches!(v.kind, VarKind::Measured { .. }) {
            assert!((a - b).abs() < 1e-8, "{a} vs {b}");
        }
    }
}

#[test]
fn ill_conditioned_normal_matrix_falls_back_to_the_reduced_form() {
    // A 1000-point chain fixed at one end only (distances and turn angles): its normal matrix
    // behaves like a free beam's, condition ~ n^4, beyond what the normal form may square.
    let n = 1000;
    let mut p = Problem::new();
    let mut pts = vec![
        (p.fixed("x0", -4.0), p.fixed("y0", 0.0)),
        (p.fixed("x1", 0.0), p.fixed("y1", 0.0)),
    ];
    let truth: Vec<(f64, f64)> = (0..n)
        .map(|i| {
            let h = 0.01 * (i as f64 * 0.05).sin();
            (
                4.0 * (i as f64 + 1.0) * h.cos(),
                4.0 * (i as f64 + 1.0) * h.sin(),
            )
        })
        .collect();
    let mut prev = (0.0, 0.0);
    let mut prev2 = (-4.0, 0.0);
    for (i, &(x, y)) in truth.iter().enumerate() {
        let q = (
            p.free(format!("x{}", i + 2), x + 0.03),
            p.free(format!("y{}", i + 2), y - 0.02),
        );
        let d = (x - prev.0).hypot(y - prev.1);
        let dv = p.measured(format!("d{i}"), d + 0.001 * (i as f64).sin(), 1e-4);
        let a = pts[pts.len() - 1];
        p.add_block(format!("dist{i}"), &[a.0, a.1, q.0, q.1, dv], Dist)
            .unwrap();
        let (ux, uy) = (prev.0 - prev2.0, prev.1 - prev2.1);
        let (vx, vy) = (x - prev.0, y - prev.1);
        let t = (ux * vy - uy * vx).atan2(ux * vx + uy * vy);
        let tv = p.measured(format!("t{i}"), t + 1e-4 * (i as f64).cos(), 1e-6);
        let b = pts[pts.len() - 2];
        p.add_block(
            format!("turn{i}"),
            &[b.0, b.1, a.0, a.1, q.0, q.1, tv],
            Turn,
        )
        .unwrap();
        pts.push(q);
        prev2 = prev;
        prev = (x, y);
    }
    let s = solve(&p, &Settings::default()).unwrap();
    assert_eq!(s.status, Status::Converged, "{:?}", s.status);
    let c = s.timings.normal_condition.unwrap();
    assert!(c > 1e12, "condition estimate {c:e}");
    assert!(s.timings.kkt_dim > 2 * n, "still in the normal form");
    // The single-precision factor was tried once and failed: the estimate decided.
    assert_eq!(s.timings.single_factorizations, 1, "{:?}", s.timings);
    // The well-conditioned network stays in the normal form, and needs no estimate: its
    // single-precision factor preconditions every step to convergence.
    let (p, _) = network(true);
    let s = solve(&p, &Settings::default()).unwrap();
    assert_eq!(s.timings.normal_condition, None);
    assert!(s.timings.single_factorizations >= 1, "{:?}", s.timings);
    assert_eq!(s.timings.kkt_dim, 20);
    // Without modified Newton every step is factored in double precision, and the estimate
    // is made as before.
    let s = solve(&p, &with(KktStrategy::Auto, false)).unwrap();
    assert!(s.timings.normal_condition.unwrap() < 1e12);
    assert_eq!(s.timings.single_factorizations, 0);
}

#[test]
fn single_precision_preconditioner_reaches_the_double_precision_optimum() {
    // Every step by CG on the double-precision normal matrix, preconditioned by a
    // single-precision factor: the same optimum as factoring every step in double precision,
    // with no double-precision factorisation at all (statistics off: they would need one).
    let (p, pts) = network(true);
    let bare = |reuse| Settings {
        statistics: false,
        ..with(KktStrategy::Normal, reuse)
    };
    let single = solve(&p, &bare(true)).unwrap();
    let double = solve(&p, &bare(false)).unwrap();
    assert_eq!(single.status, Status::Converged);
    assert_eq!(double.status, Status::Converged);
    let t = &single.timings;
    assert!(t.single_factorizations >= 1, "{t:?}");
    assert_eq!(t.factorizations, t.single_factorizations, "{t:?}");
    assert!(t.refinements >= single.iterations, "{t:?}");
    assert_eq!(double.timings.single_factorizations, 0);
    for (x, y) in single.values.iter().zip(&double.values) {
        assert!((x - y).abs() < 1e-9, "{x} vs {y}");
    }
    // With statistics the kept factor is redone in double precision once, at the end.
    let stats = solve(&p, &with(KktStrategy::Normal, true)).unwrap();
    let reference = solve(&p, &with(KktStrategy::Normal, false)).unwrap();
    assert_eq!(
        stats.timings.factorizations,
        stats.timings.single_factorizations + 1,
        "{:?}",
        stats.timings
    );
    assert_same(&stats, &reference, &pts);
}

#[test]
fn blocked_covariances_equal_one_set_at_a_time() {
    let (p, pts) = network(true);
    for kkt in [KktStrategy::Normal, KktStrategy::Reduced] {
        let s = solve(&p, &with(kkt, true)).unwrap();
        assert_eq!(s.status, Status::Converged);
        // Every free point, plus one set mixing two points (cross-covariances).
        let mut sets: Vec<Vec<VarId>> = pts[1..3]
            .iter()
            .chain(&pts[4..])
            .map(|&(x, y)| vec![x, y])
            .collect();
        sets.push(vec![pts[5].0, pts[10].1, pts[6].1]);
        let blocked = s.covariances(&sets).unwrap();
        assert_eq!(blocked.len(), sets.len());
        for (set, c) in sets.iter().zip(&blocked) {
            let one = s.covariance(set).unwrap();
            let scale = one.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(scale > 0.0);
            for (u, v) in c.iter().zip(&one) {
                assert!((u - v).abs() <= 1e-10 * scale, "{kkt:?}: {u} vs {v}");
            }
        }
    }
}

#[test]
fn modified_newton_keeps_ill_conditioned_normal_steps_accurate() {
    // A 333-link chain fixed at one end, started up to 0.3 m off: its normal matrix has
    // condition ~1e10 but stays in the normal form. Solves with a stale factor are inexact; a
    // residual tolerance that ignores the conditioning (a fixed 1e-4 far from the optimum)
    // made the steps no better than noise here and the run did not converge (18 iterations
    // from 0.1 m off).
    let p = crate::datum::chain_with(333, true, 0.3);
    let sol = solve(
        &p,
        &Settings {
            kkt: KktStrategy::Normal,
            statistics: false,
            ..Settings::default()
        },
    )
    .unwrap();
    assert_eq!(sol.status, Status::Converged);
    assert!(sol.iterations <= 6, "{} iterations", sol.iterations);
    assert!(sol.timings.normal_condition.unwrap() > 1e9);
}

#[test]
fn an_elimination_order_changes_the_factor_not_the_solution() {
    let (mut p, pts) = network(true);
    let own = solve(&p, &with(KktStrategy::Normal, false)).unwrap();
    // Points column by column, the fixed ones and a measured variable in between (skipped);
    // point 11 left out (eliminated last).
    let mut order: Vec<VarId> = Vec::new();
    for i in 0..4 {
        for j in 0..3 {
            let k = 4 * j + i;
            if k != 11 {
                order.extend([pts[k].0, pts[k].1]);
            }
        }
    }
    order.push(VarId(p.num_vars() - 1));
    p.set_elimination_order(&order).unwrap();
    let given = solve(&p, &with(KktStrategy::Normal, false)).unwrap();
    assert_same(&own, &given, &pts);
    // The factor is the given order's, not AMD's.
    assert_ne!(own.timings.factor_nnz, given.timings.factor_nnz);

    let n = p.num_vars();
    let err = p.set_elimination_order(&[pts[1].0, VarId(n)]).unwrap_err();
    assert!(
        matches!(err, Error::InvalidEliminationOrder { position: 1, index, .. } if index == n),
        "{err}"
    );
    let err = p
        .set_elimination_order(&[pts[1].0, pts[2].1, pts[1].0])
        .unwrap_err();
    assert!(err.to_string().contains("entry 2"), "{err}");
    assert!(err.to_string().contains("repeats"), "{err}");
}

#[test]
fn a_shared_block_object_solves_as_separate_ones() {
    // A point located from two fixed ones by two measured distances.
    let build = |shared: bool| {
        let mut p = Problem::new();
        let a = [p.fixed("ax", 0.0), p.fixed("ay", 0.0)];
        let b = [p.free("bx", 1.8), p.free("by", 0.2)];
        let c = [p.fixed("cx", 3.0), p.fixed("cy", 2.5)];
        let d1 = p.measured("d1", 2.07, 1e-4);
        let d2 = p.measured("d2", 2.23, 4e-4);
        let one = std::sync::Arc::new(Dist);
        for (name, u, v, d) in [("ab", a, b, d1), ("bc", b, c, d2)] {
            let vars = [u[0], u[1], v[0], v[1], d];
            if shared {
                p.add_shared_block(name, &vars, &one).unwrap();
            } else {
                p.add_block(name, &vars, Dist).unwrap();
            }
        }
        (p, vec![(b[0], b[1])])
    };
    let ((own, pts), (shared, _)) = (build(false), build(true));
    assert_eq!(
        shared.block_vars(olivar::engine::BlockId(1)),
        own.block_vars(olivar::engine::BlockId(1))
    );
    let s = Settings::default();
    let (a, b) = (solve(&own, &s).unwrap(), solve(&shared, &s).unwrap());
    assert_eq!(a.status, Status::Converged);
    assert_eq!(a.values, b.values);
    // Two distances, two unknowns: both met exactly.
    let (bx, by) = (a.values[pts[0].0.0], a.values[pts[0].1.0]);
    assert!((bx.hypot(by) - 2.07).abs() < 1e-9, "{bx} {by}");
    assert!(
        ((3.0 - bx).hypot(2.5 - by) - 2.23).abs() < 1e-9,
        "{bx} {by}"
    );
}

/// `[d1 + d2 - (|p - a| + |p - b|), d1 - d2 - (|p - a| - |p - b|)]` over
/// `[px, py, ax, ay, bx, by, d1, d2]`: two rows sharing two measured variables (a group whose
/// `Q_g` is a full 2 x 2 matrix).
struct SumDiff;
impl Block for SumDiff {
    fn residuals(&self) -> usize {
        2
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let ra = ((x[0] - x[2]) * (x[0] - x[2]) + (x[1] - x[3]) * (x[1] - x[3])).sqrt();
        let rb = ((x[0] - x[4]) * (x[0] - x[4]) + (x[1] - x[5]) * (x[1] - x[5])).sqrt();
        out[0] = x[6] + x[7] - (ra + rb);
        out[1] = x[6] - x[7] - (ra - rb);
    }
}

#[test]
fn selected_inversion_gives_the_redundancy_numbers_of_every_measurement() {
    let (mut p, pts) = network(true);
    // A group of two rows: point 5 against fixed points 0 and 3.
    let (a, b, q) = (pts[0], pts[3], pts[5]);
    let d1 = p.measured("sd1", 6.3, 1e-4);
    let d2 = p.measured("sd2", 13.1, 2e-4);
    p.add_block("sumdiff", &[q.0, q.1, a.0, a.1, b.0, b.1, d1, d2], SumDiff)
        .unwrap();
    // The normal form with no measurement under the per-measurement limit: all from the
    // selected inverse; the reduced form's one solve per measurement as the reference.
    let normal = solve(
        &p,
        &Settings {
            redundancy_limit: 0,
            ..with(KktStrategy::Normal, false)
        },
    )
    .unwrap();
    let reduced = solve(&p, &with(KktStrategy::Reduced, false)).unwrap();
    assert_same(&normal, &reduced, &pts);
    let st = normal.statistics.as_ref().unwrap();
    for v in [d1, d2] {
        let r = st.redundancy[v.0].unwrap();
        assert!(r > 1e-3 && r < 1.0, "redundancy {r}");
    }
    // The reduced form inverts its own factor the same way: the limit does not apply.
    let unlimited = solve(
        &p,
        &Settings {
            redundancy_limit: 0,
            ..with(KktStrategy::Reduced, false)
        },
    )
    .unwrap();
    assert_same(&unlimited, &reduced, &pts);
}
