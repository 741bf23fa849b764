#![allow(clippy::unwrap_used, missing_docs)]
//! Datum defects: free variables the constraints do not determine must end
//! `Status::Underdetermined` naming them (never `Converged` with arbitrary values), in the
//! normal form (regularised pivots of its normal matrix) and in the full form (the rank
//! check's Gram factorisation of the free columns); determined problems, even badly
//! conditioned ones, must not be flagged.

use num_dual::DualNum;
use olivar::engine::{
    Block, Error, KktStrategy, Problem, Settings, Solution, Status, VarId, VarKind,
};

use crate::checked::solve;

use crate::normal_form::{Dist, Turn};

/// `m - (x + y)` over `[m, x, y]`.
struct Sum;
impl Block for Sum {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        out[0] = x[0] - x[1] - x[2];
    }
}

/// `m - a` over `[m, a, z]`: reads `z` but does not depend on it.
struct IgnoresLast;
impl Block for IgnoresLast {
    fn residuals(&self) -> usize {
        1
    }
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        out[0] = x[0] - x[1] + x[2] * 0.0;
    }
}

/// A 5 x 4 braced grid of points (every horizontal, vertical and diagonal distance
/// measured, deterministic noise), starting 0.3 m off. Coordinates named in `fixed`
/// (`x{k}`, `y{k}`) are fixed at their starting values, all others are free.
fn network(fixed: &[&str]) -> Problem {
    let (ni, nj) = (5, 4);
    let mut p = Problem::new();
    let truth: Vec<(f64, f64)> = (0..ni * nj)
        .map(|k| {
            let (i, j) = ((k % ni) as f64, (k / ni) as f64);
            (
                6.0 * i + 0.2 * (j * 1.7).sin() + 100.0,
                4.0 * j + 0.1 * (i * 2.3).cos() + 50.0,
            )
        })
        .collect();
    let mut coord = |name: String, value: f64| {
        if fixed.contains(&name.as_str()) {
            p.fixed(name, value)
        } else {
            p.free(name, value)
        }
    };
    let mut pts = Vec::new();
    for (k, &(x, y)) in truth.iter().enumerate() {
        let off = 0.3 * ((k as f64) * 0.77).sin();
        let cx = coord(format!("x{k}"), x + off);
        let cy = coord(format!("y{k}"), y - off);
        pts.push((cx, cy));
    }
    let mut noise = 0.37f64;
    let mut next = || {
        noise = (noise * 7.13 + 0.19).fract();
        noise - 0.5
    };
    for k in 0..ni * nj {
        let (i, j) = (k % ni, k / ni);
        let mut to = Vec::new();
        if i + 1 < ni {
            to.push(k + 1);
        }
        if j + 1 < nj {
            to.push(k + ni);
        }
        if i + 1 < ni && j + 1 < nj {
            to.push(k + ni + 1);
        }
        for b in to {
            let d = (truth[b].0 - truth[k].0).hypot(truth[b].1 - truth[k].1);
            let v = p.measured(format!("d{k}-{b}"), d + 0.02 * next(), 1e-4);
            let (pa, pb) = (pts[k], pts[b]);
            p.add_block(format!("dist{k}-{b}"), &[pa.0, pa.1, pb.0, pb.1, v], Dist)
                .unwrap();
        }
    }
    p
}

fn settings(kkt: KktStrategy) -> Settings {
    Settings {
        kkt,
        ..Settings::default()
    }
}

const FORMS: [KktStrategy; 2] = [KktStrategy::Normal, KktStrategy::Full];

/// Dimension of the factored KKT system in the given form (to check that a solve stayed in it).
fn dim(p: &Problem, kkt: KktStrategy) -> usize {
    let count = |f: fn(&VarKind) -> bool| p.variables().iter().filter(|v| f(&v.kind)).count();
    let nm = count(|k| matches!(k, VarKind::Measured { .. }));
    let nf = count(|k| matches!(k, VarKind::Free { .. }));
    match kkt {
        KktStrategy::Normal => nf,
        _ => nm + nf + p.num_constraints(),
    }
}

fn undetermined(sol: &Solution) -> &[String] {
    match &sol.status {
        Status::Underdetermined { free } => free,
        other => panic!("expected Underdetermined, got {other:?}"),
    }
}

fn measured_corrections(p: &Problem, sol: &Solution) -> Vec<f64> {
    p.variables()
        .iter()
        .zip(&sol.corrections)
        .filter(|(v, _)| matches!(v.kind, VarKind::Measured { .. }))
        .map(|(_, c)| *c)
        .collect()
}

#[test]
fn network_without_fixed_point_names_three_undetermined_coordinates() {
    // Minimal constraints: point 0 and the direction to point 1 (y1) fixed.
    let minimal = network(&["x0", "y0", "y1"]);
    let free = network(&[]);
    for kkt in FORMS {
        let reference = solve(&minimal, &settings(kkt)).unwrap();
        assert_eq!(reference.status, Status::Converged, "{kkt:?}");
        let sol = solve(&free, &settings(kkt)).unwrap();
        assert_eq!(sol.timings.kkt_dim, dim(&free, kkt), "{kkt:?}: form left");
        // 2 translations + 1 rotation.
        let names = undetermined(&sol);
        assert_eq!(names.len(), 3, "{kkt:?}: {names:?}");
        assert!(!sol.is_optimal() && !sol.converged());
        assert!(sol.constraint_violation <= 1e-10);
        // What stays valid: the measured corrections and the statistics are datum-invariant,
        // equal to those of the minimally constrained network.
        let (a, b) = (
            measured_corrections(&free, &sol),
            measured_corrections(&minimal, &reference),
        );
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-8, "{kkt:?}: {x} vs {y}");
        }
        let (sa, sb) = (
            sol.statistics.as_ref().unwrap(),
            reference.statistics.as_ref().unwrap(),
        );
        assert_eq!(sa.dof, sb.dof, "{kkt:?}");
        assert!((sa.variance_factor - sb.variance_factor).abs() < 1e-8 * sb.variance_factor);
        // Holding the named coordinates fixed determines the rest.
        let names: Vec<&str> = names.iter().map(String::as_str).collect();
        let held = solve(&network(&names), &settings(kkt)).unwrap();
        assert_eq!(held.status, Status::Converged, "{kkt:?} holding {names:?}");
    }
}

#[test]
fn undetermined_free_covariances_are_refused() {
    let p = network(&[]);
    let sol = solve(&p, &settings(KktStrategy::Normal)).unwrap();
    let names = undetermined(&sol).to_vec();
    let free = VarId(p.variables().iter().position(|v| v.name == "x7").unwrap());
    match sol.covariance(&[free]) {
        Err(Error::UndeterminedCovariance {
            index,
            undetermined,
        }) => {
            assert_eq!(index, free.0);
            assert_eq!(undetermined, names);
        }
        other => panic!("expected UndeterminedCovariance, got {other:?}"),
    }
    assert!(matches!(
        sol.covariances(&[vec![free]]),
        Err(Error::UndeterminedCovariance { .. })
    ));
    // A measured variable's covariance is datum-invariant and still given (positive, at
    // most its a-priori variance).
    let m = VarId(
        p.variables()
            .iter()
            .position(|v| matches!(v.kind, VarKind::Measured { .. }))
            .unwrap(),
    );
    let c = sol.covariance(&[m]).unwrap();
    assert!(c[0] > 0.0 && c[0] <= 1e-4 * (1.0 + 1e-9), "{}", c[0]);
}

#[test]
fn free_variable_no_residual_depends_on_is_named_exactly() {
    let mut p = Problem::new();
    let a = p.free("a", 1.0);
    let z = p.free("z", 5.0);
    for k in 0..3 {
        let m = p.measured(format!("m{k}"), 2.0 + 0.01 * k as f64, 1e-2);
        p.add_block(format!("obs{k}"), &[m, a, z], IgnoresLast)
            .unwrap();
    }
    for kkt in FORMS {
        let sol = solve(&p, &settings(kkt)).unwrap();
        assert_eq!(sol.timings.kkt_dim, dim(&p, kkt), "{kkt:?}: form left");
        assert_eq!(undetermined(&sol), ["z"], "{kkt:?}");
        // The determined free variable is right: the mean of the observations.
        assert!((sol.value(a) - 2.01).abs() < 1e-9, "{kkt:?}");
    }
    // A free variable no block reads at all is a named error before solving.
    let mut q = Problem::new();
    let a = q.free("a", 1.0);
    q.free("lonely", 0.0);
    let m = q.measured("m", 2.0, 1e-2);
    let z = q.free("z", 0.0);
    q.add_block("obs", &[m, a, z], Sum).unwrap();
    for kkt in FORMS {
        match solve(&q, &settings(kkt)) {
            Err(Error::UnconstrainedFree { name, .. }) => assert_eq!(name, "lonely"),
            other => panic!(
                "expected UnconstrainedFree, got {:?}",
                other.map(|s| s.status)
            ),
        }
    }
}

#[test]
fn sum_of_two_free_variables_names_one_of_them() {
    let mut p = Problem::new();
    let x = p.free("x", 0.5);
    let y = p.free("y", -2.0);
    for k in 0..4 {
        let m = p.measured(format!("m{k}"), 3.0 + 0.01 * k as f64, 1e-2);
        p.add_block(format!("sum{k}"), &[m, x, y], Sum).unwrap();
    }
    for kkt in FORMS {
        let sol = solve(&p, &settings(kkt)).unwrap();
        assert_eq!(sol.timings.kkt_dim, dim(&p, kkt), "{kkt:?}: form left");
        let names = undetermined(&sol);
        assert!(names == ["x"] || names == ["y"], "{kkt:?}: {names:?}");
        // The sum is determined (the mean of the observations), and the dof count it once.
        assert!(
            (sol.value(x) + sol.value(y) - 3.015).abs() < 1e-9,
            "{kkt:?}"
        );
        assert_eq!(sol.statistics.as_ref().unwrap().dof, 3, "{kkt:?}");
    }
}

/// A chain of `n` links (distances, turn angles and diagonals, as in the engine bench). With
/// `fixed_end`, its first two points are fixed: determined, but its normal matrix behaves like
/// a cantilever's (condition ~ n^4). Without, every point is free (and the first link's
/// distance measured too): a rigid chain that can translate and rotate.
fn chain(n: usize, fixed_end: bool) -> Problem {
    chain_with(n, fixed_end, 0.02)
}

/// [`chain`] with free points started `offset` (metres, at most) away from the truth.
pub(crate) fn chain_with(n: usize, fixed_end: bool, offset: f64) -> Problem {
    let mut p = Problem::new();
    let mut pts = vec![(-4.0f64, 0.0f64), (0.0, 0.0)];
    let mut h = 0.0f64;
    for i in 0..n {
        h += 0.01 * ((i as f64) * 0.7).sin();
        let (x, y) = pts[pts.len() - 1];
        pts.push((x + 4.0 * h.cos(), y + 4.0 * h.sin()));
    }
    let ids: Vec<(VarId, VarId)> = pts
        .iter()
        .enumerate()
        .map(|(i, &(x, y))| {
            if i < 2 && fixed_end {
                (p.fixed(format!("x{i}"), x), p.fixed(format!("y{i}"), y))
            } else {
                let off = offset * ((i as f64) * 0.37).sin();
                (
                    p.free(format!("x{i}"), x + off),
                    p.free(format!("y{i}"), y - off),
                )
            }
        })
        .collect();
    let dist = |a: (f64, f64), b: (f64, f64)| (b.0 - a.0).hypot(b.1 - a.1);
    for i in 2..pts.len() {
        let (a, b, c) = (pts[i - 2], pts[i - 1], pts[i]);
        let e = 0.003 * ((i as f64) * 1.3).sin();
        let d = p.measured(format!("d{i}"), dist(b, c) + e, 1e-4);
        let (pb, pc, pa) = (ids[i - 1], ids[i], ids[i - 2]);
        p.add_block(format!("dist{i}"), &[pb.0, pb.1, pc.0, pc.1, d], Dist)
            .unwrap();
        let (ux, uy, vx, vy) = (b.0 - a.0, b.1 - a.1, c.0 - b.0, c.1 - b.1);
        let turn = (ux * vy - uy * vx).atan2(ux * vx + uy * vy);
        let t = p.measured(format!("t{i}"), turn + 0.3 * e, 1e-6);
        p.add_block(
            format!("turn{i}"),
            &[pa.0, pa.1, pb.0, pb.1, pc.0, pc.1, t],
            Turn,
        )
        .unwrap();
        let dd = p.measured(format!("dd{i}"), dist(a, c) - e, 1e-4);
        p.add_block(format!("diag{i}"), &[pa.0, pa.1, pc.0, pc.1, dd], Dist)
            .unwrap();
    }
    if !fixed_end {
        let d = p.measured("d1", dist(pts[0], pts[1]), 1e-4);
        let (a, b) = (ids[0], ids[1]);
        p.add_block("dist1", &[a.0, a.1, b.0, b.1, d], Dist)
            .unwrap();
    }
    p
}

#[test]
fn ill_conditioned_but_determined_chains_are_not_flagged() {
    // 500 links: the normal matrix (condition ~1e11) stays in the normal form, whose pivots
    // are checked; 2000 links (~4e13) and 3333 (10^4 rows, as the engine bench, ~3e14): the
    // normal form is left for the reduced one and the rank check's Gram factorisation of the
    // free columns decides. None is a defect.
    for (n, kkt) in [
        (500, KktStrategy::Normal),
        (3333, KktStrategy::Auto),
        (2000, KktStrategy::Full),
    ] {
        let sol = solve(
            &chain(n, true),
            &Settings {
                kkt,
                statistics: false,
                ..Settings::default()
            },
        )
        .unwrap();
        assert_eq!(sol.status, Status::Converged, "{n} links, {kkt:?}");
        match kkt {
            KktStrategy::Normal => {
                let c = sol.timings.normal_condition.unwrap();
                assert!(c > 1e9 && c < 1e12, "{c:e}");
            }
            // The normal form was tried and left: the Gram check decided.
            KktStrategy::Auto => assert!(sol.timings.normal_condition.unwrap() > 1e12),
            _ => {}
        }
    }
}

#[test]
fn rotation_of_a_long_free_chain_is_found() {
    // All three rigid motions of a 500-point chain with no fixed point. The rotation's pivot
    // carries round-off that grows with the chain's length (1e-9 of its diagonal in the Gram
    // matrix, above the factorisation's 1e-11 regularisation threshold); the check verifies
    // small pivots by inverse iteration instead.
    for kkt in [KktStrategy::Auto, KktStrategy::Full] {
        let sol = solve(
            &chain(500, false),
            &Settings {
                kkt,
                statistics: false,
                ..Settings::default()
            },
        )
        .unwrap();
        assert_eq!(undetermined(&sol).len(), 3, "{kkt:?}: {:?}", sol.status);
    }
}
