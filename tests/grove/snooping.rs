//! Data snooping against a family-wise critical value: clean groves blame no tree in at least
//! 19 of 20 seeds, a tree misdetected by 0.3 m is still found, snooping can be turned off, and
//! when it acts the result lists what it down-weighted and the objective before and after.
#![allow(clippy::unwrap_used, missing_docs)]

use olivar::grove::synth::{NoiseModel, jittered_grove, noisy_measurements};
use olivar::grove::{
    AdjustSettings, Grove, Method, MethodResult, TreeId, adjust, family_critical_w,
};

fn blamed(res: &MethodResult) -> Vec<TreeId> {
    res.map
        .trees
        .iter()
        .filter(|t| t.flagged)
        .map(|t| t.id)
        .collect()
}

/// The misdetected-tree case: corridor `corridor`'s measurements come from a grove with tree
/// `bad` moved by `shift` (its detections in that corridor only).
fn with_blunder(
    g: &Grove,
    bad: TreeId,
    shift: [f64; 2],
    corridor: usize,
    seed: u64,
) -> olivar::grove::MeasurementSet {
    let mut moved = g.clone();
    let i = bad.row * g.trees_per_row + bad.pos;
    moved.trees[i].pos[0] += shift[0];
    moved.trees[i].pos[1] += shift[1];
    let noise = NoiseModel::default();
    let mut ms = noisy_measurements(g, &noise, seed).unwrap();
    ms.corridors[corridor] =
        noisy_measurements(&moved, &noise, seed).unwrap().corridors[corridor].clone();
    ms
}

#[test]
fn family_critical_value_grows_with_the_number_of_tests() {
    // Bonferroni: z_{1 - 0.05 / (2 m)}.
    assert!((family_critical_w(1000, 0.05, 0.0) - 4.0556).abs() < 1e-3);
    assert!((family_critical_w(100_000, 0.05, 0.0) - 5.0263).abs() < 1e-3);
    // Never below the per-measurement value.
    assert_eq!(family_critical_w(10, 0.05, 3.29), 3.29);
    assert!(family_critical_w(0, 0.05, 3.29).is_nan());
}

#[test]
fn clean_paper_size_groves_blame_no_tree_in_19_of_20_seeds() {
    let settings = AdjustSettings {
        method: Method::Both,
        covariances: false,
        ..AdjustSettings::default()
    };
    let mut accused = [0usize; 2];
    let mut chance = 0usize;
    for seed in 0..20 {
        let g = jittered_grove(10, 30, 6.0, 4.0, 0.25, 100 + seed);
        let ms = noisy_measurements(&g, &NoiseModel::default(), seed).unwrap();
        let out = adjust(&ms, &g.corners().unwrap(), &settings).unwrap();
        let (two, glob) = (out.two_stage.unwrap(), out.global.unwrap());
        accused[0] += usize::from(!blamed(&two).is_empty());
        accused[1] += usize::from(!blamed(&glob).is_empty());
        assert!(glob.downweighted.is_empty() == glob.final_fit.is_none());
        // The per-measurement test still fails ~0.1 % of the ~2600 measurements by chance.
        chance += glob.flagged.len();
        assert!(glob.blame_critical_w > 4.0, "{}", glob.blame_critical_w);
    }
    assert!(
        accused[0] <= 1 && accused[1] <= 1,
        "seeds with a tree blamed: {accused:?}"
    );
    assert!(
        chance > 0,
        "no chance exceedance of 3.29 in 20 seeds: the per-test flags look dead"
    );
}

#[test]
fn a_tree_misdetected_by_30_cm_is_still_found() {
    let g = jittered_grove(10, 30, 6.0, 4.0, 0.25, 7);
    let corners = g.corners().unwrap();
    let settings = AdjustSettings {
        covariances: false,
        ..AdjustSettings::default()
    };
    let mut found = 0;
    let cases = [
        (TreeId { row: 4, pos: 12 }, [0.3, 0.0], 4),
        (TreeId { row: 6, pos: 20 }, [0.0, 0.3], 5),
        (TreeId { row: 3, pos: 7 }, [0.21, 0.21], 3),
    ];
    for (k, (bad, shift, corridor)) in cases.into_iter().enumerate() {
        let ms = with_blunder(&g, bad, shift, corridor, 11 + k as u64);
        let glob = adjust(&ms, &corners, &settings).unwrap().global.unwrap();
        let b = blamed(&glob);
        assert!(b.len() <= 2, "case {k}: too many trees blamed: {b:?}");
        if b.contains(&bad) {
            found += 1;
            // Snooping acted: it lists what it down-weighted, and the final objective is
            // below the first (the blunder's measurements no longer count).
            assert!(!glob.downweighted.is_empty());
            assert!(
                glob.downweighted
                    .iter()
                    .all(|d| d.tree == bad && d.round >= 1)
            );
            let fit = glob.final_fit.unwrap();
            assert!(fit.pvv < glob.pvv, "{} vs {}", fit.pvv, glob.pvv);
            assert!(
                fit.chi2_passed,
                "final variance factor {}",
                fit.variance_factor
            );
            assert!(
                !glob.chi2_passed,
                "first variance factor {}",
                glob.variance_factor
            );
        }
    }
    assert_eq!(found, 3, "a 0.3 m misdetection found in {found} of 3 cases");
}

#[test]
fn no_snooping_keeps_the_adjustment_of_the_data_as_given() {
    let g = jittered_grove(6, 15, 6.0, 4.0, 0.25, 5);
    let bad = TreeId { row: 3, pos: 6 };
    let ms = with_blunder(&g, bad, [0.5, 0.0], 2, 4);
    let corners = g.corners().unwrap();
    let on = AdjustSettings {
        covariances: false,
        ..AdjustSettings::default()
    };
    let off = AdjustSettings {
        snooping: false,
        ..on.clone()
    };
    let snooped = adjust(&ms, &corners, &on).unwrap().global.unwrap();
    let plain = adjust(&ms, &corners, &off).unwrap().global.unwrap();
    assert!(!snooped.downweighted.is_empty());
    assert!(plain.downweighted.is_empty() && plain.final_fit.is_none());
    // The tree is still flagged without snooping, from the first adjustment's tests.
    assert!(blamed(&plain).contains(&bad), "{:?}", blamed(&plain));
    // The first adjustment's figures agree; only the snooped map moved.
    assert_eq!(plain.pvv, snooped.pvv);
    assert_eq!(plain.dof, snooped.dof);
    let i = bad.row * g.trees_per_row + bad.pos;
    // The snooped map is the final adjustment's: the blamed tree moved. (Which of the two
    // corridors' detections of it is wrong, the w-tests cannot tell: corridor 2's beta and
    // corridor 3's alpha at it fail with equal |w|, so both go.)
    let (a, b) = (snooped.map.trees[i].pos, plain.map.trees[i].pos);
    assert!((a[0] - b[0]).hypot(a[1] - b[1]) > 0.01);
    assert!(snooped.final_fit.unwrap().pvv < plain.pvv);
    // pvv / dof is the variance factor, inside or outside its chi-square interval.
    assert!((plain.pvv / plain.dof as f64 - plain.variance_factor).abs() < 1e-12);
    let (lo, hi) = plain.chi2_interval;
    assert!(lo < 1.0 && 1.0 < hi);
    assert_eq!(
        plain.chi2_passed,
        lo <= plain.variance_factor && plain.variance_factor <= hi
    );
}

/// Clean 100 x 100 groves (88308 w-tests each, family-wise critical value 5.0): no tree
/// blamed, though the per-measurement test fails ~90 measurements by chance. `seeds` runs
/// take about 5 s each in the test profile.
fn clean_100_by_100(seeds: std::ops::Range<u64>) -> usize {
    let settings = AdjustSettings {
        covariances: false,
        ..AdjustSettings::default()
    };
    let mut accused = 0;
    for seed in seeds {
        let g = jittered_grove(100, 100, 6.0, 4.0, 0.25, 300 + seed);
        let ms = noisy_measurements(&g, &NoiseModel::default(), seed).unwrap();
        let glob = adjust(&ms, &g.corners().unwrap(), &settings)
            .unwrap()
            .global
            .unwrap();
        assert_eq!(glob.w_tested, 88308);
        assert!(glob.flagged.len() > 20, "{}", glob.flagged.len());
        assert!(
            (glob.blame_critical_w - 5.0).abs() < 0.1,
            "{}",
            glob.blame_critical_w
        );
        accused += usize::from(!blamed(&glob).is_empty());
    }
    accused
}

#[test]
fn clean_100_by_100_groves_blame_no_tree() {
    assert_eq!(clean_100_by_100(0..2), 0);
}

/// The 20-seed version (about 100 s): `cargo test --test grove -- --ignored
/// clean_100_by_100_groves_over_20_seeds`.
#[test]
#[ignore = "about 100 s; run with --ignored"]
fn clean_100_by_100_groves_over_20_seeds() {
    let accused = clean_100_by_100(0..20);
    assert!(accused <= 1, "{accused} of 20 seeds blamed a tree");
}
