//! The two-stage pipeline's corridors built from `models/stage1_corridor.lsq` and
//! `models/stage2_corridor.lsq` (the default) equal the hand-coded oracle
//! (`corridor_oracle.rs`): same maps to 1e-9 m with both stage-1 solvers, same covariances and
//! statistics; an edited corridor model changes what is computed; a model that does not fit
//! the pipeline is a clear error.
#![allow(clippy::unwrap_used, missing_docs)]

use olivar::engine;
use olivar::grove::corridor::{self, CorridorKind};
use olivar::grove::corridor_model::{CorridorModels, STAGE1_MODEL, STAGE2_MODEL};
use olivar::grove::synth::{NoiseModel, jittered_grove, noisy_measurements};
use olivar::grove::{
    AdjustSettings, CorridorProblem, Error, Formulation, Method, MethodResult, Stage1Solver,
    adjust, grove_engine_settings, stages,
};
use olivar::lang::Source;

use crate::corridor_oracle::{hand_build, hand_builder};

/// Groves of the equality tests: the smallest (2 x 2, 2 x 4, 5 x 2), square-ish and long.
const GROVES: [(usize, usize, u64); 6] = [
    (2, 2, 1),
    (2, 4, 2),
    (5, 2, 3),
    (3, 5, 4),
    (6, 9, 5),
    (4, 12, 6),
];

fn two_stage(
    rows: usize,
    trees: usize,
    seed: u64,
    stage1_solver: Stage1Solver,
    hand: bool,
) -> MethodResult {
    let g = jittered_grove(rows, trees, 6.0, 4.0, 0.3, seed);
    let ms = noisy_measurements(&g, &NoiseModel::default(), seed).unwrap();
    let settings = AdjustSettings {
        method: Method::TwoStage,
        stage1_solver,
        corridor_builder: hand.then(hand_builder),
        ..AdjustSettings::default()
    };
    adjust(&ms, &g.corners().unwrap(), &settings)
        .unwrap()
        .two_stage
        .unwrap()
}

/// Same positions to 1e-9 m and covariances to 1e-9 of the map's largest variance among the
/// trees that are not surveyed corners. A corner's covariance is round-off (about 1e-18 m^2)
/// in both maps, which depends on how each map's factor was ordered: it is checked to be
/// zero to 1e-15 m^2 in both, not equal (a 2 x 2 grove has only corners).
fn assert_same_maps(a: &MethodResult, b: &MethodResult, what: &str) {
    assert_eq!(a.map.trees.len(), b.map.trees.len());
    let (r, t) = (a.map.rows, a.map.trees_per_row);
    let corner = |id: olivar::grove::TreeId| {
        (id.row == 0 || id.row + 1 == r) && (id.pos == 0 || id.pos + 1 == t)
    };
    let scale = a
        .map
        .trees
        .iter()
        .filter(|t| !corner(t.id))
        .filter_map(|t| t.cov)
        .map(|c| c[0][0].max(c[1][1]))
        .fold(0.0, f64::max);
    for (x, y) in a.map.trees.iter().zip(&b.map.trees) {
        let d = (x.pos[0] - y.pos[0]).hypot(x.pos[1] - y.pos[1]);
        assert!(d < 1e-9, "{what}: tree {:?} differs by {d} m", x.id);
        assert_eq!(x.estimates, y.estimates, "{what}: tree {:?}", x.id);
        match (x.cov, y.cov) {
            (Some(p), Some(q)) if corner(x.id) => {
                for c in [p, q] {
                    assert!(
                        c.iter().flatten().all(|v| v.abs() <= 1e-15),
                        "{what}: surveyed corner {:?} has covariance {c:?}",
                        x.id
                    );
                }
            }
            (Some(p), Some(q)) => {
                for i in 0..2 {
                    for j in 0..2 {
                        let tol = 1e-9 * scale;
                        assert!(
                            (p[i][j] - q[i][j]).abs() < tol,
                            "{what}: tree {:?} covariance [{i}][{j}]: {} vs {} ({p:?})",
                            x.id,
                            p[i][j],
                            q[i][j]
                        );
                    }
                }
            }
            (None, None) => {}
            _ => panic!("{what}: tree {:?} has a covariance in one map only", x.id),
        }
    }
    assert_eq!(a.dof, b.dof, "{what}: degrees of freedom");
    assert!(
        (a.pvv - b.pvv).abs() <= 1e-9 * a.pvv.max(1.0),
        "{what}: pvv {} vs {}",
        a.pvv,
        b.pvv
    );
    assert_eq!(a.w_tested, b.w_tested, "{what}: w-tested measurements");
}

#[test]
fn corridor_models_give_the_hand_coded_two_stage_maps() {
    for (rows, trees, seed) in GROVES {
        for solver in [Stage1Solver::Kkt, Stage1Solver::Reduced] {
            let models = two_stage(rows, trees, seed, solver, false);
            let hand = two_stage(rows, trees, seed, solver, true);
            assert_same_maps(&models, &hand, &format!("{rows} x {trees}, {solver:?}"));
        }
    }
}

/// Every corridor problem of a grove, both stages, both formulations: the same sizes, and the
/// same trees and redundancy numbers after solving.
#[test]
fn corridor_models_build_the_hand_coded_problems() {
    let g = jittered_grove(4, 7, 6.0, 4.0, 0.3, 11);
    let ms = noisy_measurements(&g, &NoiseModel::default(), 11).unwrap();
    let corners = g.corners().unwrap();
    let mut kinds: Vec<(olivar::grove::CorridorObs, CorridorKind)> = Vec::new();
    for side in [stages::ExtremalPair::Bottom, stages::ExtremalPair::Top] {
        let (obs, p0, pn) = stages::stage1_corridor(&ms, &corners, side).unwrap();
        kinds.push((obs, CorridorKind::Horizontal { p0, pn }));
    }
    let two =
        stages::two_stage(&ms, &corners, Formulation::Lifted, &grove_engine_settings()).unwrap();
    for (j, c) in ms.corridors.iter().enumerate() {
        let [p0, q0] = [two.pos[j * 7], two.pos[(j + 1) * 7]];
        let [pn, qn] = [two.pos[j * 7 + 6], two.pos[(j + 1) * 7 + 6]];
        kinds.push((c.clone(), CorridorKind::Vertical { p0, q0, pn, qn }));
    }
    let settings = grove_engine_settings();
    let formulations = [Formulation::Lifted, Formulation::Inline];
    for ((obs, kind), formulation) in kinds
        .iter()
        .flat_map(|k| formulations.iter().map(move |f| (k, *f)))
    {
        let model = corridor::build(obs, *kind, formulation).unwrap();
        let hand = hand_build(obs, *kind, formulation).unwrap();
        let free = |cp: &CorridorProblem| {
            cp.problem
                .variables()
                .iter()
                .filter(|v| matches!(v.kind, engine::VarKind::Free { .. }))
                .count()
        };
        let measured = |cp: &CorridorProblem| {
            cp.problem
                .variables()
                .iter()
                .filter(|v| matches!(v.kind, engine::VarKind::Measured { .. }))
                .count()
        };
        assert_eq!(
            model.problem.num_constraints(),
            hand.problem.num_constraints()
        );
        assert_eq!(free(&model), free(&hand));
        assert_eq!(measured(&model), measured(&hand));
        let (sm, sh) = (
            model.solve(&settings).unwrap(),
            hand.solve(&settings).unwrap(),
        );
        assert!(sm.solution.converged() && sh.solution.converged());
        for (a, b) in sm.p.iter().chain(&sm.q).zip(sh.p.iter().chain(&sh.q)) {
            assert!((a[0] - b[0]).hypot(a[1] - b[1]) < 1e-9);
        }
        let (tm, th) = (
            sm.solution.statistics.as_ref().unwrap(),
            sh.solution.statistics.as_ref().unwrap(),
        );
        assert_eq!(tm.dof, th.dof);
        for (cm, ch) in sm.cells.iter().zip(&sh.cells) {
            for (vm, vh) in [(cm.alpha, ch.alpha), (cm.gamma, ch.gamma), (cm.d2, ch.d2)] {
                let (rm, rh) = (tm.redundancy[vm.0].unwrap(), th.redundancy[vh.0].unwrap());
                assert!((rm - rh).abs() < 1e-9, "redundancy {rm} vs {rh}");
            }
        }
    }
}

/// A user's edited stage-2 model changes the adjustment: without the basic constraints each
/// vertical corridor loses N constraint rows of redundancy.
#[test]
fn an_edited_corridor_model_changes_the_two_stage_adjustment() {
    let edited: String = STAGE2_MODEL
        .lines()
        .filter(|l| !l.starts_with("constraint basic") && !l.starts_with("    alpha[n] - beta[n]"))
        .collect::<Vec<_>>()
        .join("\n");
    let models = CorridorModels::from_sources(
        &Source::new("models/stage1_corridor.lsq", STAGE1_MODEL),
        &Source::new("edited_stage2.lsq", edited.as_str()),
    )
    .unwrap();
    let (rows, trees) = (4, 6);
    let g = jittered_grove(rows, trees, 6.0, 4.0, 0.3, 8);
    let ms = noisy_measurements(&g, &NoiseModel::default(), 8).unwrap();
    let run = |models: Option<CorridorModels>| {
        let settings = AdjustSettings {
            method: Method::TwoStage,
            corridor_models: models,
            ..AdjustSettings::default()
        };
        adjust(&ms, &g.corners().unwrap(), &settings)
            .unwrap()
            .two_stage
            .unwrap()
    };
    let (shipped, edited) = (run(None), run(Some(models)));
    assert_eq!(shipped.dof - edited.dof, (rows - 1) * (trees - 1));
    let moved = shipped
        .map
        .trees
        .iter()
        .zip(&edited.map.trees)
        .map(|(a, b)| (a.pos[0] - b.pos[0]).hypot(a.pos[1] - b.pos[1]))
        .fold(0.0, f64::max);
    assert!(moved > 1e-6, "dropping the basic constraints moved no tree");
}

#[test]
fn a_corridor_model_that_does_not_fit_is_an_error_naming_it() {
    let without_chord = STAGE1_MODEL.replace("data chord : point", "");
    let e = CorridorModels::from_sources(
        &Source::new("h.lsq", without_chord.as_str()),
        &Source::new("models/stage2_corridor.lsq", STAGE2_MODEL),
    )
    .unwrap_err();
    let text = e.to_string();
    assert!(matches!(e, Error::Model { .. }), "{text}");
    assert!(text.contains("h.lsq"), "{text}");
    assert!(text.contains("chord"), "{text}");
    // Stage 1's model in stage 2's place: stage 2 provides `ell0`, not `chord`.
    let e = CorridorModels::from_sources(
        &Source::new("models/stage1_corridor.lsq", STAGE1_MODEL),
        &Source::new("v.lsq", STAGE1_MODEL),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("v.lsq") && e.contains("ell0"), "{e}");
}
