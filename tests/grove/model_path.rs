//! The whole-grove problem built from `models/grove.lsq` (the default) equals the hand-coded
//! oracle (`oracle.rs`): same map to 1e-9 m, same statistics; an edited model changes what is
//! computed.
#![allow(clippy::unwrap_used, missing_docs)]

use olivar::grove::dead_reckoning::initial_positions;
use olivar::grove::model_path::{self, GroveModel};
use olivar::grove::synth::{NoiseModel, jittered_grove, noisy_measurements};
use olivar::grove::{AdjustSettings, Method, adjust, global, grove_engine_settings};

use crate::oracle::hand_build;
use olivar::lang::Source;

#[test]
fn grove_model_builds_the_hand_coded_global_problem() {
    let model = GroveModel::shipped().unwrap();
    for (rows, trees, seed) in [(2, 2, 1), (3, 5, 2), (6, 9, 3)] {
        let g = jittered_grove(rows, trees, 6.0, 4.0, 0.3, seed);
        let ms = noisy_measurements(&g, &NoiseModel::default(), seed).unwrap();
        let c = g.corners().unwrap();
        let init = initial_positions(&ms, &c);
        let hand = hand_build(&ms, &c, &init).unwrap();
        let built = model_path::build(model.checked(), &ms, &c, &init).unwrap();
        // The same measurements in the same order (variable numbering differs).
        let key = |m: &global::MeasurementRef| (m.corridor, m.cell, m.quantity);
        assert!(
            built
                .measurements
                .iter()
                .map(key)
                .eq(hand.measurements.iter().map(key))
        );
        assert_eq!(built.is_corner, hand.is_corner);
        let settings = grove_engine_settings();
        let (sh, sm) = (
            hand.solve(&settings).unwrap(),
            built.solve(&settings).unwrap(),
        );
        assert!(sh.converged() && sm.converged());
        let (eh, em) = (hand.estimate(&sh, true), built.estimate(&sm, true));
        for (k, (a, b)) in eh.pos.iter().zip(&em.pos).enumerate() {
            let d = (a[0] - b[0]).hypot(a[1] - b[1]);
            assert!(d < 1e-9, "{rows} x {trees}: tree {k} differs by {d} m");
        }
        for (a, b) in eh.cov.iter().zip(&em.cov) {
            match (a, b) {
                (Some(a), Some(b)) => {
                    for i in 0..2 {
                        for j in 0..2 {
                            assert!((a[i][j] - b[i][j]).abs() < 1e-9 * a[0][0].abs().max(1e-12));
                        }
                    }
                }
                (None, None) => {}
                _ => panic!("covariance present in one problem only"),
            }
        }
        let (th, tm) = (sh.statistics.unwrap(), sm.statistics.unwrap());
        assert_eq!(th.dof, tm.dof);
        assert!((th.pvv - tm.pvv).abs() < 1e-9 * th.pvv.max(1.0));
    }
}

#[test]
fn adjust_by_default_gives_the_hand_coded_map() {
    let g = jittered_grove(5, 8, 6.0, 4.0, 0.3, 11);
    let ms = noisy_measurements(&g, &NoiseModel::default(), 11).unwrap();
    let c = g.corners().unwrap();
    let plain = AdjustSettings {
        snooping: false,
        ..AdjustSettings::default()
    };
    let a = adjust(&ms, &c, &plain).unwrap().global.unwrap();
    assert_eq!(a.method, Method::Global);
    // The oracle's problem from the same start, solved with the same settings.
    let init = initial_positions(&ms, &c);
    let hand = hand_build(&ms, &c, &init).unwrap();
    let sol = hand.solve(&plain.engine).unwrap();
    assert!(sol.converged());
    let est = hand.estimate(&sol, false);
    for (x, p) in a.map.trees.iter().zip(&est.pos) {
        let d = (x.pos[0] - p[0]).hypot(x.pos[1] - p[1]);
        assert!(d < 1e-9, "{:?} differs by {d} m", x.id);
    }
    assert_eq!(a.dof, sol.statistics.unwrap().dof);
}

#[test]
fn adjust_with_the_model_file_gives_the_default_map() {
    let g = jittered_grove(5, 8, 6.0, 4.0, 0.3, 11);
    let ms = noisy_measurements(&g, &NoiseModel::default(), 11).unwrap();
    let c = g.corners().unwrap();
    let plain = AdjustSettings::default();
    let text = std::fs::read_to_string("models/grove.lsq").unwrap();
    let with_model = AdjustSettings {
        model: Some(GroveModel::from_source(&Source::new("models/grove.lsq", text)).unwrap()),
        ..AdjustSettings::default()
    };
    let a = adjust(&ms, &c, &plain).unwrap().global.unwrap();
    let b = adjust(&ms, &c, &with_model).unwrap().global.unwrap();
    for (x, y) in a.map.trees.iter().zip(&b.map.trees) {
        let d = (x.pos[0] - y.pos[0]).hypot(x.pos[1] - y.pos[1]);
        assert!(d < 1e-9, "{:?} differs by {d} m", x.id);
        assert_eq!(x.flagged, y.flagged);
    }
    assert_eq!(a.dof, b.dof);
}

#[test]
fn dropping_a_constraint_family_drops_the_redundancy_by_its_rows() {
    let (rows, trees) = (4, 6);
    let g = jittered_grove(rows, trees, 6.0, 4.0, 0.3, 5);
    let ms = noisy_measurements(&g, &NoiseModel::default(), 5).unwrap();
    let c = g.corners().unwrap();
    let text = model_path::GROVE_MODEL;
    // Without the diagonal-length constraint family: the measured delta stays declared (the
    // measurement set provides it) but no equation reads it.
    let start = text.find("constraint diagonal[").unwrap();
    let end = start + text[start..].find('\n').unwrap() + 1;
    let edited = format!("{}{}", &text[..start], &text[end..]);
    let full = GroveModel::shipped().unwrap();
    let cut = GroveModel::from_source(&Source::new("edited_grove.lsq", edited)).unwrap();
    let dof = |m: GroveModel| {
        let s = AdjustSettings {
            model: Some(m),
            snooping: false,
            covariances: false,
            ..AdjustSettings::default()
        };
        adjust(&ms, &c, &s).unwrap().global.unwrap().dof
    };
    let delta_rows = (rows - 1) * (trees - 1);
    assert_eq!(dof(full) - dof(cut), delta_rows);
}

#[test]
fn a_model_that_does_not_fit_the_measurement_set_is_named() {
    let text = model_path::GROVE_MODEL;
    let no_gamma = text.replace("measured gamma[", "measured gamma_renamed[");
    let e = GroveModel::from_source(&Source::new("g1.lsq", no_gamma))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("g1.lsq") && e.contains("gamma"), "{e}");
    let extra = format!("{text}\nmeasured gnss[0..R] : point\n");
    let e = GroveModel::from_source(&Source::new("g2.lsq", extra))
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("g2.lsq") && e.contains("`gnss`") && e.contains("does not provide"),
        "{e}"
    );
    let broken = text.replace(
        "at(x[j, n], x[j, n-1], x[j+1, n])",
        "at(x[j, n], x[j, n-1])",
    );
    let e = GroveModel::from_source(&Source::new("g3.lsq", broken))
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("g3.lsq") && e.contains("takes 3 arguments"),
        "{e}"
    );
}

/// `olivar solve --model models/grove.lsq` builds the grove by the general instantiation
/// (`model::instantiate`), which sees that the model's unknowns are the two-index family `x`
/// and suggests the grid dissection, its separators as wide as the constraints reach (one
/// row, two trees along a row: `global::MEASUREMENT_REACH`, what the grove path sets): the
/// same order, so the same factor, as the grove path's problem.
#[test]
fn the_general_grove_instance_is_ordered_by_the_grid_dissection() {
    let model = GroveModel::shipped().unwrap();
    let settings = olivar::engine::Settings {
        max_iterations: 1,
        statistics: false,
        rank_check: false,
        ..olivar::engine::Settings::default()
    };
    for (rows, trees) in [(9, 9), (40, 40), (100, 101)] {
        let g = jittered_grove(rows, trees, 6.0, 4.0, 0.2, 1);
        let ms = noisy_measurements(&g, &NoiseModel::default(), 2).unwrap();
        let c = g.corners().unwrap();
        let init = initial_positions(&ms, &c);
        let inputs = model_path::grove_inputs(&ms, &c, &init).unwrap();
        let generic =
            olivar::model::instantiate(model.checked(), &inputs, olivar::lang::Formulation::Lifted)
                .unwrap()
                .problem;
        // The suggested order: the trees' free coordinates in the grid's dissection order.
        let name = |v: &olivar::engine::VarId| generic.variables()[v.0].name.to_string();
        let order: Vec<String> = generic
            .elimination_order()
            .unwrap_or_else(|| panic!("{rows} x {trees}: no order"))
            .iter()
            .map(name)
            .collect();
        let corner = |s: usize| {
            let (r, k) = (s / trees, s % trees);
            (r == 0 || r == rows - 1) && (k == 0 || k == trees - 1)
        };
        let expected: Vec<String> = global::grid_dissection(rows, trees, global::MEASUREMENT_REACH)
            .into_iter()
            .filter(|&s| !corner(s))
            .flat_map(|s| ["x", "y"].map(|c| format!("x[{}, {}].{c}", s / trees, s % trees)))
            .collect();
        assert_eq!(order, expected, "{rows} x {trees}");
        let grid = model_path::build(model.checked(), &ms, &c, &init)
            .unwrap()
            .problem;
        let (e, d) = (
            olivar::engine::solve(&generic, &settings).unwrap().timings,
            olivar::engine::solve(&grid, &settings).unwrap().timings,
        );
        // The same normal matrix (the free tree coordinates), ordered alike.
        assert_eq!(e.kkt_dim, 2 * (rows * trees - 4), "{rows} x {trees}");
        assert_eq!(
            (e.kkt_dim, e.kkt_nnz, e.factor_nnz),
            (d.kkt_dim, d.kkt_nnz, d.factor_nnz),
            "{rows} x {trees}"
        );
    }
}
