//! The stamped expansion (each constraint case compiled once, its instances stamped by index
//! arithmetic) builds the problem the general expansion builds, and steps aside where it
//! cannot.
#![allow(clippy::unwrap_used)]

use std::collections::HashMap;

use olivar::engine::Settings;
use olivar::lang::{self, Formulation, Source};
use olivar::model;

/// A 3 x 4 grid in the shape of `models/grove.lsq`'s families, noisy, corners held.
fn grove_data() -> String {
    let (r, t) = (3usize, 4usize);
    let truth = |row: usize, k: usize| [6.0 * row as f64, 4.0 * k as f64];
    let mut x = Vec::new();
    for row in 0..r {
        for k in 0..t {
            let p = truth(row, k);
            let corner = (row == 0 || row == r - 1) && (k == 0 || k == t - 1);
            let off = if corner { 0.0 } else { 0.1 };
            x.push(serde_json::json!([p[0] + off, p[1] - off]));
        }
    }
    // Observations: the regular grid's values, perturbed deterministically.
    let cells = (r - 1) * (t - 1);
    let wiggle = |k: usize, s: f64| s * (((k * 7919) % 13) as f64 - 6.0) / 6.0;
    let angle = |base: f64, k0: usize| -> Vec<f64> {
        (0..cells).map(|k| base + wiggle(k + k0, 0.002)).collect()
    };
    let length = |base: f64, n: usize, k0: usize| -> Vec<f64> {
        (0..n).map(|k| base + wiggle(k + k0, 0.01)).collect()
    };
    let half = std::f64::consts::FRAC_PI_2;
    let alpha: Vec<f64> = (0..cells)
        .map(|k| if k % (t - 1) == 0 { half } else { 0.0 } + wiggle(k, 0.002))
        .collect();
    let beta: Vec<f64> = (0..cells)
        .map(|k| if k % (t - 1) == 0 { half } else { 0.0 } + wiggle(k + 3, 0.002))
        .collect();
    let m = |v: Vec<f64>, var: f64| serde_json::json!({"values": v, "variance": var});
    serde_json::json!({
        "params": {"R": r, "T": t},
        "free": {"x": x},
        "measured": {
            "alpha": m(alpha, 1e-6),
            "beta": m(beta, 1e-6),
            "gamma": m(angle(half, 1), 1e-6),
            "vartheta": m(angle(half, 2), 1e-6),
            "varsigma": m(angle((4.0f64 / 6.0).atan(), 4), 1e-6),
            "d1": m(length(4.0, cells, 5), 1e-4),
            "d2": m(length(4.0, cells, 6), 1e-4),
            "delta": m(length(52f64.sqrt(), cells, 7), 1e-4),
            "ell": m(length(6.0, (r - 1) * t, 8), 1e-4),
        }
    })
    .to_string()
}

#[test]
fn stamped_grove_model_is_the_general_problem() {
    let text = std::fs::read_to_string("models/grove.lsq").unwrap();
    let src = Source::new("models/grove.lsq", text);
    let checked = lang::load(&src, None).unwrap();
    let inputs = model::parse_data(&checked, &grove_data(), &HashMap::new()).unwrap();
    let program = lang::expand_stamped(&checked, &inputs).expect("grove.lsq stamps");
    // One compiled case per constraint case, no per-instance graph.
    assert_eq!(program.stamped.len(), 11);
    assert!(program.instances.is_empty());
    let general = model::instantiate(&checked, &inputs, Formulation::Lifted).unwrap();
    let stamped = model::instantiate_stamped(&checked, &inputs).unwrap();
    assert!(stamped.program.instances.is_empty() && !stamped.program.stamped.is_empty());
    assert_eq!(stamped.program.num_rows(), general.program.num_rows());
    let (pg, ps) = (&general.problem, &stamped.problem);
    assert_eq!(pg.num_blocks(), ps.num_blocks());
    assert_eq!(pg.num_constraints(), ps.num_constraints());
    for b in 0..pg.num_blocks() {
        let id = olivar::engine::BlockId(b);
        assert_eq!(pg.block_name(id), ps.block_name(id));
    }
    // The four corners are fixed variables of the stamped problem (constants of the general
    // one); everything else matches by name.
    assert_eq!(ps.num_vars(), pg.num_vars() + 8);
    let settings = Settings {
        rank_check: false,
        ..Settings::default()
    };
    let (sg, ss) = (
        olivar::engine::solve(pg, &settings).unwrap(),
        olivar::engine::solve(ps, &settings).unwrap(),
    );
    assert!(sg.converged() && ss.converged());
    let by_name: HashMap<&str, usize> = ps
        .variables()
        .iter()
        .enumerate()
        .map(|(i, v)| (v.name.as_str(), i))
        .collect();
    for (i, v) in pg.variables().iter().enumerate() {
        let j = by_name[v.name.as_str()];
        let (a, b) = (sg.values[i], ss.values[j]);
        assert!((a - b).abs() < 1e-9, "{}: {a} vs {b}", v.name);
    }
    assert!((sg.objective - ss.objective).abs() < 1e-9 * sg.objective.max(1.0));
    // The report reads stamped instances' indices.
    let rep = model::solve(&stamped, &settings).unwrap();
    let side = &rep.multipliers["side_p"].instances;
    assert_eq!(side.len(), 2 * 3);
    let first = serde_json::to_value(&side[0].0).unwrap();
    assert_eq!(first, serde_json::json!([0, 1]));
}

#[test]
fn stamping_steps_aside_where_instances_differ() {
    let base = "
param T >= 3
free x[k in 0..T] : point
measured d[k in 1..T] : length
fixed x[0]
";
    let data = serde_json::json!({
        "params": {"T": 4},
        "free": {"x": [[0.0, 0.0], [1.1, 0.0], [2.0, 0.1], [3.0, 0.0]]},
        "measured": {"d": {"values": [1.0, 2.0, 3.0], "variance": 1e-4}},
    })
    .to_string();
    let stamps = |body: &str| {
        let src = Source::new("m.lsq", format!("{base}{body}"));
        let checked = lang::load(&src, None).unwrap();
        let inputs = model::parse_data(&checked, &data, &HashMap::new()).unwrap();
        let stamped = lang::expand_stamped(&checked, &inputs).is_some();
        // Either way, instantiate_stamped builds the general problem's blocks.
        let a = model::instantiate_stamped(&checked, &inputs).unwrap();
        let b = model::instantiate(&checked, &inputs, Formulation::Lifted).unwrap();
        assert_eq!(a.problem.num_constraints(), b.problem.num_constraints());
        stamped
    };
    // Distances from the first tree: x[k] and x[1] are one member at k = 1 only.
    assert!(!stamps(
        "constraint c[k in 1..T]: norm(x[k] - x[1]) + norm(x[k] - x[0]) = d[k] + d[1]\n"
    ));
    // Different members at every instance: stamped.
    assert!(stamps(
        "constraint c[k in 1..T]: norm(x[k] - x[k-1]) = d[k]\n"
    ));
    // The index used as a value: its arithmetic differs per instance.
    assert!(!stamps(
        "constraint c[k in 1..T]: norm(x[k] - x[0]) = k * 1 m + 0 * d[k]\n"
    ));
    // A let: not stamped.
    assert!(!stamps(
        "let s[k in 1..T] = norm(x[k] - x[k-1])\nconstraint c[k in 1..T]: s[k] = d[k]\n"
    ));
}

#[test]
fn planned_grove_model_is_the_stamped_problem() {
    let text = std::fs::read_to_string("models/grove.lsq").unwrap();
    let src = Source::new("models/grove.lsq", text);
    let checked = lang::load(&src, None).unwrap();
    let inputs = model::parse_data(&checked, &grove_data(), &HashMap::new()).unwrap();
    let planned = model::instantiate_plan(&checked, &inputs)
        .unwrap()
        .expect("grove.lsq plans");
    // One compiled case per constraint case; variables laid out family by family.
    assert_eq!(planned.plan.cases.len(), 11);
    assert_eq!(planned.plan.num_vars, planned.problem.num_vars());
    let stamped = model::instantiate_stamped(&checked, &inputs).unwrap();
    let (pp, ps) = (&planned.problem, &stamped.problem);
    assert_eq!(pp.num_vars(), ps.num_vars());
    assert_eq!(pp.num_blocks(), ps.num_blocks());
    assert_eq!(pp.num_constraints(), ps.num_constraints());
    // Same blocks in the same order, reading the same variables (by name), with the same
    // residuals at the starting values.
    let names = |p: &olivar::engine::Problem, b| -> Vec<String> {
        p.block_vars(b)
            .unwrap()
            .iter()
            .map(|v| p.variables()[v.0].name.to_string())
            .collect()
    };
    let start = |p: &olivar::engine::Problem| -> Vec<f64> {
        p.variables()
            .iter()
            .map(|v| match v.kind {
                olivar::engine::VarKind::Measured { obs, .. } => obs,
                olivar::engine::VarKind::Free { init } => init,
                olivar::engine::VarKind::Fixed { value } => value,
            })
            .collect()
    };
    let (xp, xs) = (start(pp), start(ps));
    for b in 0..pp.num_blocks() {
        let id = olivar::engine::BlockId(b);
        assert_eq!(pp.block_name(id), ps.block_name(id));
        assert_eq!(
            names(pp, id),
            names(ps, id),
            "block {:?}",
            pp.block_name(id)
        );
        let (rp, rs) = (
            pp.eval_block(id, &xp).unwrap(),
            ps.eval_block(id, &xs).unwrap(),
        );
        assert_eq!(rp, rs, "block {:?}", pp.block_name(id));
    }
    // The plan names a variable when asked, and finds members by index arithmetic.
    let x = planned.plan.family("x").unwrap();
    assert_eq!(x.dims, vec![(0, 2), (0, 3)]);
    let v = planned.var("x", 4 + 3, 1).unwrap();
    assert_eq!(planned.plan.member_name(v.0), "x[1, 3].y");
    assert_eq!(pp.variables()[v.0].name, "x[1, 3].y");
    assert!(x.is_held(3) && x.is_held(8) && !x.is_held(7));
    let settings = Settings {
        rank_check: false,
        ..Settings::default()
    };
    let (sp, ss) = (
        olivar::engine::solve(pp, &settings).unwrap(),
        olivar::engine::solve(ps, &settings).unwrap(),
    );
    assert!(sp.converged() && ss.converged());
    assert!((sp.objective - ss.objective).abs() < 1e-12 * ss.objective.max(1.0));
}

#[test]
fn planning_steps_aside_where_a_subscript_is_not_a_fixed_offset() {
    let base = "
param T >= 3
free x[k in 0..T] : point
measured d[k in 1..T] : length
fixed x[0]
";
    let data = serde_json::json!({
        "params": {"T": 4},
        "free": {"x": [[0.0, 0.0], [1.1, 0.0], [2.0, 0.1], [3.0, 0.0]]},
        "measured": {"d": {"values": [1.0, 2.0, 3.0], "variance": 1e-4}},
    })
    .to_string();
    let plans = |body: &str| {
        let src = Source::new("m.lsq", format!("{base}{body}"));
        let checked = lang::load(&src, None).unwrap();
        let inputs = model::parse_data(&checked, &data, &HashMap::new()).unwrap();
        let planned = model::instantiate_plan(&checked, &inputs).unwrap();
        // Either way the problem has the general expansion's constraints.
        let b = model::instantiate(&checked, &inputs, Formulation::Lifted).unwrap();
        if let Some(p) = &planned {
            assert_eq!(p.problem.num_constraints(), b.problem.num_constraints());
        }
        planned.is_some()
    };
    // x[k] and x[1] are one member at k = 1 only: not a fixed offset.
    assert!(!plans(
        "constraint c[k in 1..T]: norm(x[k] - x[1]) + norm(x[k] - x[0]) = d[k] + d[1]\n"
    ));
    // Fixed offsets, through a user function and with arithmetic in the subscript.
    assert!(plans(
        "fn dist(a, b) = norm(a - b)\nconstraint c[k in 1..T]: dist(x[2 * k - k], x[(k - 1)]) = d[T - 1 - (T - 1 - k)]\n"
    ));
    // A product of indices is not affine.
    assert!(!plans(
        "constraint c[k in 1..T]: norm(x[k * k - k * k + k] - x[k-1]) = d[k]\n"
    ));
    // The index used as a value.
    assert!(!plans(
        "constraint c[k in 1..T]: norm(x[k] - x[0]) = k * 1 m + 0 * d[k]\n"
    ));
    // An instance that reads only held members: left to the general expansion.
    assert!(!plans(
        "fixed x[1]\nconstraint c[k in 1..T]: norm(x[k] - x[k-1]) = d[k]\nconstraint e[k in 1..2]: norm(x[k] - x[k - 1]) = 1.1 m\n"
    ));
}

#[test]
fn planned_reads_of_a_row_anchor_are_the_stamped_problem() {
    // Every instance reads the row's first member x[r, 0] and its own x[r, k], k >= 1: never
    // the same member, though not at a fixed offset (the straight-row pattern of
    // models/grove_straight_rows.lsq). Planned, it is the stamped problem.
    let text = "
param R >= 1, T >= 3
free x[r in 0..R, k in 0..T] : point
measured d[r in 0..R, k in 1..T] : length
fixed x[0, 0]
constraint c[r in 0..R, k in 1..T]: norm(x[r, k] - x[r, 0]) = d[r, k]
constraint h[r in 0..R, k in 1..T]: x[r, k].y - x[r, 0].y = 0 m
";
    let data = serde_json::json!({
        "params": {"R": 2, "T": 4},
        "free": {"x": [[0.0, 0.0], [1.1, 0.0], [2.0, 0.1], [3.0, 0.0],
                       [0.1, 5.0], [1.0, 5.1], [2.1, 5.0], [2.9, 4.9]]},
        "measured": {"d": {"values": [1.0, 2.0, 3.0, 1.0, 2.0, 3.0], "variance": 1e-4}},
    })
    .to_string();
    let checked = lang::load(&Source::new("anchor.lsq", text), None).unwrap();
    let inputs = model::parse_data(&checked, &data, &HashMap::new()).unwrap();
    let planned = model::instantiate_plan(&checked, &inputs)
        .unwrap()
        .expect("the anchored model plans");
    let stamped = model::instantiate_stamped(&checked, &inputs).unwrap();
    let (pp, ps) = (&planned.problem, &stamped.problem);
    assert_eq!(pp.num_blocks(), ps.num_blocks());
    for b in 0..pp.num_blocks() {
        let id = olivar::engine::BlockId(b);
        let names = |p: &olivar::engine::Problem| -> Vec<String> {
            p.block_vars(id)
                .unwrap()
                .iter()
                .map(|v| p.variables()[v.0].name.to_string())
                .collect()
        };
        assert_eq!(names(pp), names(ps), "block {:?}", pp.block_name(id));
    }
    let settings = Settings {
        rank_check: false,
        ..Settings::default()
    };
    let (sp, ss) = (
        olivar::engine::solve(pp, &settings).unwrap(),
        olivar::engine::solve(ps, &settings).unwrap(),
    );
    assert!(sp.converged() && ss.converged());
    assert!((sp.objective - ss.objective).abs() < 1e-12 * ss.objective.max(1.0));
    // Over k in 0..T the two reads are one member at k = 0: not planned.
    let overlapping = text.replace(
        "constraint h[r in 0..R, k in 1..T]",
        "constraint h[r in 0..R, k in 0..T]",
    );
    let checked = lang::load(&Source::new("overlap.lsq", overlapping), None).unwrap();
    let inputs = model::parse_data(&checked, &data, &HashMap::new()).unwrap();
    assert!(
        model::instantiate_plan(&checked, &inputs)
            .unwrap()
            .is_none()
    );
}
