//! Stage 2's end trees fixed (the paper's) or measured (`Stage2Ends`): a long corridor whose
//! fixed ends are pulled in along the rows buckles; with measured ends it stays within its
//! own covariance. The pipeline with measured ends, its errors and the CLI flag.
#![allow(clippy::unwrap_used, missing_docs)]

use std::process::Command;

use olivar::grove::corridor::build;
use olivar::grove::synth::{NoiseModel, jittered_grove, noisy_measurements, regular_grove};
use olivar::grove::{
    AdjustSettings, CorridorKind, CorridorSolution, Error, Formulation, Method, MethodResult,
    Stage1Solver, Stage2Ends, adjust, grove_engine_settings,
};

/// Largest lateral distance (across the rows, x) of a corridor's trees from the truth
/// (left row at x = 0, right row at x = 6), and the largest such distance over the tree's
/// own lateral sigma.
fn bow(s: &CorridorSolution) -> (f64, f64) {
    let rows = [(&s.p, &s.p_cov, 0.0), (&s.q, &s.q_cov, 6.0)];
    let mut max = (0.0f64, 0.0f64);
    for (pos, cov, x) in rows {
        for (p, c) in pos.iter().zip(cov.iter()) {
            let e = (p[0] - x).abs();
            max.0 = max.0.max(e);
            if let Some(c) = c {
                max.1 = max.1.max(e / c[0][0].sqrt());
            }
        }
    }
    max
}

/// A straight 300-cell corridor (6 x 4 m, default noise) whose four ends are pulled in along
/// the rows by 1.2 m each, so the chord is 0.2 % short of the measured spacings (the stage-1
/// error behind the 300 x 300 grove's failure). Fixed ends: the chain buckles sideways by
/// tens of metres (25.9 m measured). Measured ends (each with a 1.2 m standard deviation,
/// the size of the error): the ends move back along the rows, in a few iterations (7), and
/// every tree stays within 3 of its own lateral sigmas of the truth (0.84 measured).
#[test]
fn pulled_in_fixed_ends_buckle_and_measured_ends_do_not() {
    let n = 300;
    let g = regular_grove(2, n + 1, 6.0, 4.0);
    let ms = noisy_measurements(&g, &NoiseModel::default(), 1).unwrap();
    let obs = &ms.corridors[0];
    let len = 4.0 * n as f64;
    let pull = 0.001 * len;
    let ends = [
        [0.0, pull],
        [6.0, pull],
        [0.0, len - pull],
        [6.0, len - pull],
    ];
    let settings = grove_engine_settings();
    let [p0, q0, pn, qn] = ends;
    let fixed = build(
        obs,
        CorridorKind::Vertical { p0, q0, pn, qn },
        Formulation::Lifted,
    )
    .unwrap()
    .solve(&settings)
    .unwrap();
    assert!(fixed.solution.converged(), "{:?}", fixed.solution.status);
    let (fixed_bow, _) = bow(&fixed);
    assert!(fixed_bow > 15.0, "fixed ends: bow {fixed_bow} m");

    let c = Some([[pull * pull, 0.0], [0.0, pull * pull]]);
    let measured = build(
        obs,
        CorridorKind::VerticalMeasured { ends, covs: [c; 4] },
        Formulation::Lifted,
    )
    .unwrap()
    .solve(&settings)
    .unwrap();
    assert!(
        measured.solution.converged(),
        "{:?}",
        measured.solution.status
    );
    assert!(
        measured.solution.iterations <= 12,
        "{} iterations",
        measured.solution.iterations
    );
    let (measured_bow, z) = bow(&measured);
    assert!(
        z < 3.0,
        "measured ends: bow {measured_bow} m, {z} lateral sigmas"
    );
    assert!(
        measured_bow < fixed_bow / 4.0,
        "{measured_bow} vs {fixed_bow}"
    );
    // The ends went back towards the truth along the rows.
    for (k, (a, b)) in [(0, (&measured.p, 0.0)), (n, (&measured.p, len))] {
        assert!((a[k][1] - b).abs() < 0.5 * pull, "p[{k}] at {:?}", a[k]);
    }
    // Same redundancy as with fixed ends (the ends add as many unknowns as observations).
    let dof = |s: &CorridorSolution| s.solution.statistics.as_ref().unwrap().dof;
    assert_eq!(dof(&measured), dof(&fixed));
}

/// With the ends at the truth and covariances of 1e-10 m^2, measured ends give the fixed
/// ends' adjustment (the ends move by less than a micrometre).
#[test]
fn tight_measured_ends_give_the_fixed_adjustment() {
    let g = jittered_grove(2, 21, 6.0, 4.0, 0.2, 3);
    let ms = noisy_measurements(&g, &NoiseModel::default(), 4).unwrap();
    let at = |row, pos| g.tree(olivar::grove::TreeId { row, pos }).unwrap().pos;
    let ends = [at(0, 0), at(1, 0), at(0, 20), at(1, 20)];
    let [p0, q0, pn, qn] = ends;
    let settings = grove_engine_settings();
    let fixed = build(
        &ms.corridors[0],
        CorridorKind::Vertical { p0, q0, pn, qn },
        Formulation::Lifted,
    )
    .unwrap()
    .solve(&settings)
    .unwrap();
    let c = Some([[1e-10, 2e-11], [2e-11, 1e-10]]);
    let measured = build(
        &ms.corridors[0],
        CorridorKind::VerticalMeasured {
            ends,
            covs: [c, None, c, None],
        },
        Formulation::Lifted,
    )
    .unwrap()
    .solve(&settings)
    .unwrap();
    assert!(measured.solution.converged());
    for (a, b) in fixed
        .p
        .iter()
        .chain(&fixed.q)
        .zip(measured.p.iter().chain(&measured.q))
    {
        let d = (a[0] - b[0]).hypot(a[1] - b[1]);
        assert!(d < 1e-5, "{a:?} vs {b:?}: {d:e} m");
    }
    // The known ends (None) are held exactly.
    for (x, y) in [(measured.q[0], q0), (measured.q[20], qn)] {
        assert!((x[0] - y[0]).hypot(x[1] - y[1]) < 1e-9, "{x:?} vs {y:?}");
    }
    let st = |s: &CorridorSolution| s.solution.statistics.as_ref().unwrap().pvv;
    assert!((st(&measured) - st(&fixed)).abs() < 1e-4 * st(&fixed));
}

/// A covariance that is not positive definite is an error naming the end tree; measured
/// ends need the lifted formulation.
#[test]
fn bad_end_covariances_and_the_inline_form_are_errors() {
    let g = regular_grove(2, 5, 6.0, 4.0);
    let ms = noisy_measurements(&g, &NoiseModel::default(), 1).unwrap();
    let ends = [[0.0, 0.0], [6.0, 0.0], [0.0, 16.0], [6.0, 16.0]];
    let bad = Some([[1e-2, 2e-2], [2e-2, 1e-2]]);
    let ok = Some([[1e-2, 0.0], [0.0, 1e-2]]);
    let kind = CorridorKind::VerticalMeasured {
        ends,
        covs: [ok, ok, bad, ok],
    };
    let err = build(&ms.corridors[0], kind, Formulation::Lifted)
        .err()
        .unwrap();
    assert!(matches!(err, Error::EndTree { .. }), "{err}");
    let text = err.to_string();
    assert!(
        text.contains("end tree pn") && text.contains("positive definite"),
        "{text}"
    );
    let kind = CorridorKind::VerticalMeasured {
        ends,
        covs: [ok; 4],
    };
    let err = build(&ms.corridors[0], kind, Formulation::Inline)
        .err()
        .unwrap();
    assert!(err.to_string().contains("lifted formulation"), "{err}");
}

fn two_stage(ends: Stage2Ends, statistics: bool) -> (MethodResult, olivar::grove::Grove) {
    let g = jittered_grove(5, 9, 6.0, 4.0, 0.2, 7);
    let ms = noisy_measurements(&g, &NoiseModel::default(), 8).unwrap();
    let mut s = AdjustSettings {
        method: Method::TwoStage,
        stage2_ends: ends,
        covariances: statistics,
        ..AdjustSettings::default()
    };
    s.engine.statistics = statistics;
    let r = adjust(&ms, &g.corners().unwrap(), &s).unwrap();
    (r.two_stage.unwrap(), g)
}

/// The pipeline with measured ends: the corners stay where they were surveyed, the extremal
/// lines' other trees are fused from stage 2 (two estimates between interior rows, one on
/// the first and last rows), every tree has a covariance, the redundancy is the fixed ends'
/// and the report says which; without statistics the map is the same.
#[test]
fn measured_ends_in_the_pipeline() {
    let (fixed, g) = two_stage(Stage2Ends::Fixed, true);
    let (measured, _) = two_stage(Stage2Ends::Measured, true);
    let (bare, _) = two_stage(Stage2Ends::Measured, false);
    assert_eq!(fixed.stage2_ends, Some(Stage2Ends::Fixed));
    assert_eq!(measured.stage2_ends, Some(Stage2Ends::Measured));
    assert_eq!(measured.dof, fixed.dof);
    let (r, t) = (5, 9);
    for (tree, truth) in measured.map.trees.iter().zip(&g.trees) {
        let (row, pos) = (tree.id.row, tree.id.pos);
        let corner = (row == 0 || row == r - 1) && (pos == 0 || pos == t - 1);
        if corner {
            let d = (tree.pos[0] - truth.pos[0]).hypot(tree.pos[1] - truth.pos[1]);
            assert!(d < 1e-9, "corner {:?} moved {d:e} m", tree.id);
            assert_eq!(tree.estimates, 1);
        } else {
            let interior_row = row > 0 && row < r - 1;
            assert_eq!(
                tree.estimates,
                1 + usize::from(interior_row),
                "{:?}",
                tree.id
            );
            assert!(tree.cov.is_some(), "{:?}", tree.id);
        }
    }
    let far = measured
        .map
        .trees
        .iter()
        .zip(&bare.map.trees)
        .map(|(a, b)| (a.pos[0] - b.pos[0]).hypot(a.pos[1] - b.pos[1]))
        .fold(0.0, f64::max);
    assert!(far < 1e-9, "with and without statistics: {far:e} m");
}

/// Measured ends need stage 1's covariances: the reduced stage-1 solver is refused.
#[test]
fn measured_ends_refuse_the_reduced_stage1() {
    let g = jittered_grove(3, 5, 6.0, 4.0, 0.2, 7);
    let ms = noisy_measurements(&g, &NoiseModel::default(), 8).unwrap();
    let s = AdjustSettings {
        method: Method::TwoStage,
        stage2_ends: Stage2Ends::Measured,
        stage1_solver: Stage1Solver::Reduced,
        ..AdjustSettings::default()
    };
    let err = adjust(&ms, &g.corners().unwrap(), &s).err().unwrap();
    assert!(
        matches!(
            err,
            Error::InvalidSettings {
                field: "stage2_ends",
                ..
            }
        ),
        "{err}"
    );
}

/// `--stage2-ends measured` reaches the adjustment and both reports; the global method and
/// an unknown value are refused, naming the flag.
#[test]
fn stage2_ends_flag() {
    let g = jittered_grove(4, 6, 6.0, 4.0, 0.2, 21);
    let ms = noisy_measurements(&g, &NoiseModel::default(), 22).unwrap();
    let d = crate::inputs::input_dir("cli-s2ends", &ms, &g.corners().unwrap());
    let run = |extra: &[&str], out: &str| {
        Command::new(env!("CARGO_BIN_EXE_olivar"))
            .args(["adjust", "--measurements"])
            .arg(d.join("m.json"))
            .arg("--corners")
            .arg(d.join("c.json"))
            .arg("--out-dir")
            .arg(d.join(out))
            .args(extra)
            .output()
            .unwrap()
    };
    for (value, json, text) in [
        ("measured", "measured", "stage-2 ends: measured"),
        ("fixed", "fixed", "stage-2 ends: fixed"),
    ] {
        let o = run(&["--method", "both", "--stage2-ends", value], value);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let txt = std::fs::read_to_string(d.join(value).join("report.txt")).unwrap();
        assert!(txt.contains(text), "{txt}");
        let report: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(d.join(value).join("report.json")).unwrap(),
        )
        .unwrap();
        let methods = report["methods"].as_array().unwrap();
        assert_eq!(methods[0]["method"], "two_stage");
        assert_eq!(methods[0]["stage2_ends"], json);
        assert!(methods[1].get("stage2_ends").is_none(), "{}", methods[1]);
    }
    let bad = run(&["--method", "global", "--stage2-ends", "measured"], "bad");
    assert_eq!(bad.status.code(), Some(1));
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        err.contains("--stage2-ends applies to the two-stage method"),
        "{err}"
    );
    let unknown = run(&["--method", "both", "--stage2-ends", "floating"], "bad");
    assert!(!unknown.status.success());
    let err = String::from_utf8_lossy(&unknown.stderr);
    assert!(
        err.contains("invalid value 'floating'") && err.contains("--stage2-ends"),
        "{err}"
    );
    std::fs::remove_dir_all(&d).ok();
}
