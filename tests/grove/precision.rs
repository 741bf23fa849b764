//! The whole-grove solve with its normal matrix factored in single precision (the
//! preconditioner of conjugate gradients on the double-precision system) maps the same trees
//! as factoring every step in double precision, split across two threads or not.
#![allow(clippy::unwrap_used, missing_docs)]

use olivar::engine::Settings;
use olivar::grove::dead_reckoning::initial_positions;
use olivar::grove::synth::{NoiseModel, jittered_grove, noisy_measurements};
use olivar::grove::{VarianceFloor, global, grove_engine_settings, validate};

#[test]
fn single_precision_factors_map_the_grove_as_double_precision_ones() {
    // The last grove's normal matrix (10 366 rows) is large enough for the split.
    for (rows, trees, seed) in [(40, 40, 1), (12, 70, 2), (72, 72, 3)] {
        let g = jittered_grove(rows, trees, 6.0, 4.0, 0.2, seed);
        let mut ms = noisy_measurements(&g, &NoiseModel::default(), seed + 1).unwrap();
        validate(&mut ms, &VarianceFloor::default()).unwrap();
        let c = g.corners().unwrap();
        let gp = global::build(&ms, &c, &initial_positions(&ms, &c)).unwrap();
        let bare = Settings {
            statistics: false,
            ..grove_engine_settings()
        };
        let single = gp.solve(&bare).unwrap();
        let double = gp
            .solve(&Settings {
                reuse_factorization: false,
                ..bare.clone()
            })
            .unwrap();
        assert!(single.converged() && double.converged());
        let t = &single.timings;
        // No double-precision factorisation and no condition estimate were needed.
        assert_eq!(t.factorizations, t.single_factorizations, "{t:?}");
        assert!(t.single_factorizations >= 1);
        assert_eq!(t.normal_condition, None);
        assert_eq!(double.timings.single_factorizations, 0);
        let two_cores = std::thread::available_parallelism().map_or(1, usize::from) >= 2;
        if rows == 72 && two_cores {
            assert_eq!(t.split_factorizations, t.single_factorizations, "{t:?}");
        } else {
            assert_eq!(t.split_factorizations, 0, "{t:?}");
        }
        let (es, ed) = (gp.estimate(&single, false), gp.estimate(&double, false));
        for (k, (a, b)) in es.pos.iter().zip(&ed.pos).enumerate() {
            let d = (a[0] - b[0]).hypot(a[1] - b[1]);
            assert!(d < 1e-9, "{rows} x {trees}: tree {k} differs by {d} m");
        }
    }
}

#[test]
fn statistics_beyond_their_memory_bound_add_no_double_precision_factor() {
    let g = jittered_grove(15, 15, 6.0, 4.0, 0.2, 4);
    let mut ms = noisy_measurements(&g, &NoiseModel::default(), 5).unwrap();
    validate(&mut ms, &VarianceFloor::default()).unwrap();
    let c = g.corners().unwrap();
    let gp = global::build(&ms, &c, &initial_positions(&ms, &c)).unwrap();
    let bare = gp
        .solve(&Settings {
            statistics: false,
            ..grove_engine_settings()
        })
        .unwrap();
    // The solve ends on a single-precision factor: the statistics refactor in double
    // precision for the selected inversion...
    assert!(bare.timings.single_factorizations > 0);
    let full = gp.solve(&grove_engine_settings()).unwrap();
    assert_eq!(full.timings.factorizations, bare.timings.factorizations + 1);
    assert!(full.statistics.as_ref().unwrap().not_computed.is_none());
    // ... but not when they will compute no redundancy numbers.
    let bounded = gp
        .solve(&Settings {
            selected_inverse_max_entries: 0,
            redundancy_limit: 0,
            ..grove_engine_settings()
        })
        .unwrap();
    assert_eq!(bounded.timings.factorizations, bare.timings.factorizations);
    let st = bounded.statistics.as_ref().unwrap();
    assert!(st.not_computed.is_some() && st.w.iter().all(Option::is_none));
    let st_full = full.statistics.as_ref().unwrap();
    assert_eq!(st.dof, st_full.dof);
    assert!((st.variance_factor - st_full.variance_factor).abs() < 1e-12);
    assert_eq!(bounded.values, full.values);
}
