//! Tests of the measurement step.

use super::accumulation::Acc;
use super::tracking::{Det, Pass, Track};
use super::*;
use crate::geometry::{Rigid, norm, rotate, sub, wrap_angle};
use crate::grove::{Point, TreeId, corridor_obs_exact};
use crate::perception::trunks::Trunk;
use crate::perception::types::{DetectedTree, Side};
use std::f64::consts::PI;

/// An entry tree seen only while turning, through turn poses with a 14 degree heading
/// error: its mean pass-frame position is over a fifth of a spacing off along the row (a
/// vineyard's was 0.7 m, over half a spacing, and went on the next rung), while
/// `along_row` places it from its row's trees seen with it to a centimetre.
#[test]
fn an_entry_tree_is_placed_from_its_row_not_from_the_turn_poses() {
    let spacing = 1.2;
    // Travel along +x; left row at y = 1.2, right row at y = -1.2; sites x = k * spacing.
    let tree = |side: Side, k: usize| {
        let y = if side == Side::Left { 1.2 } else { -1.2 };
        [k as f64 * spacing, y]
    };
    let mut pass = Pass::new(0, false);
    // Tracks 0..6: left then right, sites 1..=3; track 6: the right row's entry tree, site 0.
    let mut sites = Vec::new();
    for side in [Side::Left, Side::Right] {
        for k in 1..=3 {
            sites.push((side, k));
        }
    }
    sites.push((Side::Right, 0));
    for &(side, _) in &sites {
        pass.tracks.push(Track {
            side,
            last: [0.0; 2],
            sum: [0.0; 2],
            first: [0.0; 2],
            hits: 0,
            virtual_hits: 0,
        });
    }
    let record = |pass: &mut Pass, turn: bool, truth: Rigid, est: Rigid| {
        let mut scan = Vec::new();
        for (k, &(side, site)) in sites.iter().enumerate() {
            if !turn && k == 6 {
                continue;
            }
            // Robot-frame detection from the true pose; pass frame from the estimated one.
            let w = tree(side, site);
            let d = truth.to_local(w);
            let t = &mut pass.tracks[k];
            let e = est.apply(d);
            t.sum = [t.sum[0] + e[0], t.sum[1] + e[1]];
            t.hits += 1;
            scan.push(Det::new(k, d, false, None));
        }
        if turn {
            pass.pre_scans.push(scan);
            pass.pre_poses.push(est);
        } else {
            pass.scans.push(scan);
            pass.poses.push(est);
        }
    };
    for i in 0..5 {
        let x = -1.0 + 0.1 * i as f64;
        record(
            &mut pass,
            true,
            Rigid::new(0.0, [x, 0.0]),
            Rigid::new(0.25, [x, 0.0]),
        );
    }
    for i in 0..10 {
        let at = Rigid::new(0.0, [0.2 * i as f64, 0.0]);
        record(&mut pass, false, at, at);
    }
    let along = pass.along_row([1.0, 0.0]);
    let t = &pass.tracks[6];
    let naive = t.sum[0] / t.hits as f64;
    assert!(
        naive.abs() > 0.2 * spacing,
        "the turn poses must mislead: {naive}"
    );
    assert!(along[6].abs() < 0.01, "entry tree along {}", along[6]);
    for (k, &(side, site)) in sites.iter().enumerate().take(6) {
        assert!(
            (along[k] - tree(side, site)[0]).abs() < 1e-9,
            "track {k}: {}",
            along[k]
        );
    }
}

/// Small deterministic noise in [-1, 1).
fn noise(state: &mut u64) -> f64 {
    *state = state
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    ((*state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
}

/// Tree positions of a rows x trees grid (row spacing 6 m along x, tree spacing 4 m along y),
/// optionally displaced.
pub(crate) fn grid(rows: usize, trees: usize, displace: f64, seed: u64) -> Vec<Vec<Point>> {
    let mut s = seed;
    (0..rows)
        .map(|r| {
            (0..trees)
                .map(|t| {
                    [
                        6.0 * r as f64 + displace * noise(&mut s),
                        4.0 * t as f64 + displace * noise(&mut s),
                    ]
                })
                .collect()
        })
        .collect()
}

/// A serpentine run: views every 0.1 m along each corridor's centre line.
pub(crate) fn views(
    g: &[Vec<Point>],
    noise_m: f64,
    seed: u64,
    skip: &[usize],
    virt: &[(usize, usize)],
) -> Vec<(NavPhase, Option<CorridorView>)> {
    views_without(g, noise_m, seed, skip, virt, &[])
}

/// [`views`] of a grove whose sites `gone` (row, pos) hold no tree (and no virtual one).
pub(crate) fn views_without(
    g: &[Vec<Point>],
    noise_m: f64,
    seed: u64,
    skip: &[usize],
    virt: &[(usize, usize)],
    gone: &[(usize, usize)],
) -> Vec<(NavPhase, Option<CorridorView>)> {
    let mut s = seed;
    let rows = g.len();
    let t = g[0].len();
    let mut out = Vec::new();
    for j in 0..rows - 1 {
        if skip.contains(&j) {
            continue;
        }
        let reversed = j % 2 == 1;
        let len = 4.0 * (t - 1) as f64;
        let steps = ((len + 4.0) / 0.1) as usize;
        for k in 0..=steps {
            let y = if reversed {
                len + 2.0 - 0.1 * k as f64
            } else {
                -2.0 + 0.1 * k as f64
            };
            let x = 6.0 * j as f64 + 3.0 + 0.1 * (0.3 * y).sin();
            let th = if reversed { -PI / 2.0 } else { PI / 2.0 } + 0.02 * (0.2 * y).cos();
            let mut trees = Vec::new();
            for row in [j, j + 1] {
                for (tn, tp) in g[row].iter().enumerate() {
                    if gone.contains(&(row, tn)) {
                        continue;
                    }
                    let d = [tp[0] - x, tp[1] - y];
                    let r = rotate(-th, d);
                    if r[0] > 0.05 && norm(r) < 20.0 {
                        trees.push(DetectedTree {
                            pos: [
                                r[0] + noise_m * noise(&mut s),
                                r[1] + noise_m * noise(&mut s),
                            ],
                            side: if r[1] > 0.0 { Side::Left } else { Side::Right },
                            virtual_tree: virt.contains(&(row, tn)),
                            trunk: None,
                        });
                    }
                }
            }
            trees.sort_by(|a, b| a.pos[0].total_cmp(&b.pos[0]));
            out.push((
                NavPhase::Corridor { index: j, reversed },
                Some(CorridorView {
                    stamp_s: out.len() as f64 * 0.1,
                    trees,
                    row_heading_rad: 0.0,
                    spacing_m: 4.0,
                }),
            ));
        }
        out.push((NavPhase::Turn { from: j, to: j + 1 }, None));
    }
    out
}

fn run(
    g: &[Vec<Point>],
    v: &[(NavPhase, Option<CorridorView>)],
) -> Result<(MeasurementSet, MeasureSummary), Error> {
    measure_log(
        g.len(),
        g[0].len(),
        &MeasureSettings::default(),
        v.iter().map(|(p, v)| (*p, v.as_ref())),
    )
}

fn assert_close(set: &MeasurementSet, g: &[Vec<Point>], tol_len: f64, tol_ang: f64) {
    for (j, c) in set.corridors.iter().enumerate() {
        let exact = corridor_obs_exact(&g[j], &g[j + 1], 1.0, 1.0).unwrap();
        assert!(
            (c.ell0.mean - exact.ell0.mean).abs() < tol_len,
            "corridor {j} ell0: {} vs {}",
            c.ell0.mean,
            exact.ell0.mean
        );
        for (n, (a, b)) in c.cells.iter().zip(&exact.cells).enumerate() {
            let pairs = [
                (a.alpha, b.alpha, tol_ang, "alpha"),
                (a.beta, b.beta, tol_ang, "beta"),
                (a.gamma, b.gamma, tol_ang, "gamma"),
                (a.vartheta, b.vartheta, tol_ang, "vartheta"),
                (a.varsigma, b.varsigma, tol_ang, "varsigma"),
                (a.d1, b.d1, tol_len, "d1"),
                (a.d2, b.d2, tol_len, "d2"),
                (a.delta, b.delta, tol_len, "delta"),
                (a.ell, b.ell, tol_len, "ell"),
            ];
            for (x, y, tol, name) in pairs {
                assert!(
                    wrap_angle(x.mean - y.mean).abs() < tol,
                    "corridor {j} cell {} {name}: {} vs {}",
                    n + 1,
                    x.mean,
                    y.mean
                );
                assert!(x.var > 0.0 && x.var.is_finite());
            }
        }
    }
}

#[test]
fn exact_views_give_exact_quantities_both_directions() {
    let g = grid(4, 6, 0.3, 7);
    let v = views(&g, 0.0, 1, &[], &[]);
    let (set, summary) = run(&g, &v).unwrap();
    assert_eq!(set.corridors.len(), 3);
    assert!(set.fictitious.is_empty());
    assert_close(&set, &g, 1e-9, 1e-9);
    for s in &summary.corridors {
        assert_eq!((s.trees_left_row, s.trees_right_row), (6, 6));
        assert_eq!(s.derived_turns, 0);
    }
}

#[test]
fn noisy_views_average_towards_truth_with_floored_variances() {
    let g = grid(3, 8, 0.2, 3);
    let v = views(&g, 0.01, 5, &[], &[]);
    let (set, _) = run(&g, &v).unwrap();
    assert_close(&set, &g, 0.005, 0.003);
    let floor = 2.0 * 0.001f64.powi(2);
    for c in &set.corridors {
        for cell in &c.cells {
            assert!(cell.d1.var >= floor * (1.0 - 1e-12));
            assert!(cell.d1.n > 10);
        }
    }
}

/// Give every detection a trunk of true radius `r_true`: near ones (within `near` m) fit
/// it exactly with high radius information and a centre independent of the prior, far ones
/// use the prior radius 0.15 m, so their centres sit `r_true - 0.15` short along the
/// bearing (as one-beam centres do).
fn with_trunks(v: &mut [(NavPhase, Option<CorridorView>)], r_true: f64, near: f64) {
    for view in v.iter_mut().filter_map(|(_, v)| v.as_mut()) {
        for t in view.trees.iter_mut() {
            let len = norm(t.pos);
            let u = [t.pos[0] / len, t.pos[1] / len];
            let (radius, info, centre) = if len < near {
                (r_true, 1e6, t.pos)
            } else {
                let short = r_true - 0.15;
                (
                    0.15,
                    0.0,
                    [t.pos[0] - short * u[0], t.pos[1] - short * u[1]],
                )
            };
            t.pos = centre;
            t.trunk = Some(Trunk {
                centre,
                radius_m: radius,
                radius_info: info,
                prior_radius_m: 0.15,
                // The echoes fix a near trunk's radius: its centre ignores the prior.
                centre_per_radius: if len < near { [0.0, 0.0] } else { u },
                beams: if len < near { 6 } else { 1 },
                beam_increment_rad: 0.0,
                partial: false,
            });
        }
    }
}

#[test]
fn pooled_trunk_radius_removes_the_prior_radius_bias() {
    let g = grid(3, 6, 0.2, 9);
    let mut v = views(&g, 0.0, 1, &[], &[]);
    with_trunks(&mut v, 0.18, 4.5);
    let (set, _) = run(&g, &v).unwrap();
    assert_close(&set, &g, 1e-9, 1e-9);
    // Without enough radius information the far centres stay 3 cm short and the
    // quantities are biased.
    let mut v = views(&g, 0.0, 1, &[], &[]);
    with_trunks(&mut v, 0.18, 0.0);
    let (set, _) = run(&g, &v).unwrap();
    let exact = corridor_obs_exact(&g[0], &g[1], 1.0, 1.0).unwrap();
    let worst = set.corridors[0]
        .cells
        .iter()
        .zip(&exact.cells)
        .map(|(a, b)| (a.d1.mean - b.d1.mean).abs())
        .fold(0.0, f64::max);
    assert!(worst > 1e-3, "d1 error {worst}");
}

/// Mark tree `n` of the left row of corridor 0 partly hidden and 5 cm off in every view
/// where `hide(robot-frame position)` holds.
fn hide_tree(
    v: &mut [(NavPhase, Option<CorridorView>)],
    g: &[Vec<Point>],
    n: usize,
    hide: impl Fn(Point) -> bool,
) {
    for (k, view) in v.iter_mut().enumerate() {
        let (NavPhase::Corridor { index: 0, .. }, Some(view)) = (view.0, view.1.as_mut()) else {
            continue;
        };
        let y = -2.0 + 0.1 * k as f64;
        for t in view.trees.iter_mut().filter(|t| t.side == Side::Left) {
            // Robot-frame position of the true tree n (see `views`).
            let x = 3.0 + 0.1 * (0.3 * y).sin();
            let th = PI / 2.0 + 0.02 * (0.2 * y).cos();
            let want = rotate(-th, [g[0][n][0] - x, g[0][n][1] - y]);
            if norm(sub(t.pos, want)) < 1e-9 && hide(t.pos) {
                t.pos[0] += 0.05;
                t.trunk = Some(Trunk {
                    centre: t.pos,
                    radius_m: 0.15,
                    radius_info: 0.0,
                    prior_radius_m: 0.15,
                    centre_per_radius: [0.0, 0.0],
                    beams: 2,
                    beam_increment_rad: 0.0,
                    partial: true,
                });
            }
        }
    }
}

#[test]
fn partly_hidden_trunks_are_used_only_when_nothing_else_sees_the_tree() {
    let g = grid(2, 6, 0.0, 1);
    // Hidden at the edge of the view (beside the robot) only: the clean views alone give
    // the truth.
    let mut v = views(&g, 0.0, 1, &[], &[]);
    hide_tree(&mut v, &g, 3, |p| p[0] < 1.0);
    let (set, _) = run(&g, &v).unwrap();
    assert_close(&set, &g, 1e-9, 1e-9);
    // Hidden in every view: its quantities are biased, and their variances say so.
    let mut v = views(&g, 0.0, 1, &[], &[]);
    hide_tree(&mut v, &g, 3, |_| true);
    let (set, _) = run(&g, &v).unwrap();
    let exact = corridor_obs_exact(&g[0], &g[1], 1.0, 1.0).unwrap();
    let (m, x) = (&set.corridors[0].cells[2], &exact.cells[2]);
    assert!(
        (m.d1.mean - x.d1.mean).abs() > 0.01,
        "{} vs {}",
        m.d1.mean,
        x.d1.mean
    );
    assert!(
        m.d1.var >= 2.0 * 0.03f64.powi(2) * (1.0 - 1e-12),
        "var {}",
        m.d1.var
    );
    // Quantities without that tree keep the clean floor.
    assert!(set.corridors[0].cells[0].d1.var < 1e-4);
}

#[test]
fn derived_turns_match_direct_ones() {
    // Keep only the nearest four trees of each scan (the paper's perception).
    let g = grid(3, 6, 0.3, 11);
    let mut v = views(&g, 0.0, 1, &[], &[]);
    for (_, view) in v.iter_mut() {
        if let Some(view) = view {
            for side in [Side::Left, Side::Right] {
                let mut k = 0;
                view.trees.retain(|t| {
                    if t.side != side {
                        return true;
                    }
                    k += 1;
                    k <= 2
                });
            }
        }
    }
    let (set, summary) = run(&g, &v).unwrap();
    assert!(summary.corridors.iter().all(|s| s.derived_turns > 0));
    assert_close(&set, &g, 1e-9, 1e-9);
}

#[test]
fn never_traversed_corridor_is_named() {
    let g = grid(4, 5, 0.0, 1);
    let v = views(&g, 0.0, 1, &[1], &[]);
    assert_eq!(
        run(&g, &v).unwrap_err(),
        Error::CorridorNotTraversed { corridor: 1 }
    );
}

#[test]
fn welford_mean_and_s2_match_a_two_pass_computation() {
    let mut state = 42;
    // Large offset, small spread: where a naive sum of squares loses digits.
    let xs: Vec<f64> = (0..500).map(|_| 1e4 + 0.01 * noise(&mut state)).collect();
    let mut acc = Acc::default();
    for (k, &x) in (0u32..).zip(&xs) {
        acc.push(x, 0.0, 0.0, false, k);
    }
    assert_eq!(acc.span(), (0, 499));
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let s2 = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    assert_eq!(acc.n, 500);
    assert!((acc.mean - mean).abs() < 1e-10, "{} vs {mean}", acc.mean);
    let s2_welford = acc.m2 / (n - 1.0);
    assert!((s2_welford - s2).abs() < 1e-9 * s2, "{s2_welford} vs {s2}");
    // Angles across +-pi are unwrapped against the running mean.
    let mut acc = Acc::default();
    let angles = [PI - 0.01, -PI + 0.01, PI - 0.02, -PI + 0.02];
    for a in angles {
        acc.push(a, 0.0, 0.0, true, 0);
    }
    let o = acc.obs(0.0).unwrap();
    assert!(wrap_angle(o.mean - PI).abs() < 1e-12, "{}", o.mean);
    let unwrapped = [PI - 0.01, PI + 0.01, PI - 0.02, PI + 0.02];
    let m = unwrapped.iter().sum::<f64>() / 4.0;
    let s2 = unwrapped.iter().map(|x| (x - m).powi(2)).sum::<f64>() / 3.0;
    assert!(
        (acc.m2 / 3.0 - s2).abs() < 1e-15,
        "{} vs {s2}",
        acc.m2 / 3.0
    );
}

#[test]
fn every_corridor_never_traversed_is_named_at_once() {
    let g = grid(7, 5, 0.0, 1);
    let v = views(&g, 0.0, 1, &[1, 3, 4, 5], &[]);
    let e = run(&g, &v).unwrap_err();
    assert_eq!(e.to_string(), "corridors 1, 3-5 were never traversed");
    // The last corridors only: perhaps the corners file's rows are too many.
    let v = views(&g, 0.0, 1, &[5], &[]);
    let e = run(&g, &v).unwrap_err().to_string();
    assert!(
        e.starts_with("corridor 5 was never traversed (the log ends after corridor 4: if the grove has 6 rows, not 7"),
        "{e}"
    );
}

#[test]
fn empty_log_and_bad_corridor_are_errors() {
    let g = grid(3, 5, 0.0, 1);
    assert_eq!(run(&g, &[]).unwrap_err(), Error::NoCorridorScans);
    let bad = vec![(
        NavPhase::Corridor {
            index: 5,
            reversed: false,
        },
        None,
    )];
    assert!(matches!(
        run(&g, &bad).unwrap_err(),
        Error::CorridorOutOfRange { corridor: 5, .. }
    ));
    assert!(Measurer::new(1, 5, MeasureSettings::default()).is_err());
}

#[test]
fn a_complete_log_without_trees_says_so() {
    // Both corridors driven, perception never made out the rows: not an empty log.
    let g = grid(3, 5, 0.0, 1);
    let blind: Vec<_> = (0..2)
        .flat_map(|index| {
            (0..10).map(move |_| {
                (
                    NavPhase::Corridor {
                        index,
                        reversed: false,
                    },
                    None,
                )
            })
        })
        .collect();
    let e = run(&g, &blind).unwrap_err();
    assert_eq!(e, Error::NoTreesDetected { scans: 20 });
    let text = e.to_string();
    assert!(
        text.contains("20 scans taken inside a corridor") && !text.contains("truncated"),
        "{text}"
    );
}

#[test]
fn missing_trees_at_row_ends_and_in_runs_become_fictitious_sites() {
    // Ends of interior rows (entry and exit of both directions), and a run of two.
    let g = grid(4, 7, 0.1, 5);
    let gone = [(1, 0), (2, 6), (1, 3), (1, 4)];
    let v = views_without(&g, 0.0, 1, &[], &[], &gone);
    let (set, summary) = run(&g, &v).unwrap();
    let mut want: Vec<TreeId> = gone.iter().map(|&(row, pos)| TreeId { row, pos }).collect();
    want.sort();
    let mut got = set.fictitious.clone();
    got.sort();
    assert_eq!(got, want);
    // The real trees are indexed right: cells without a missing tree are exact.
    let exact = corridor_obs_exact(&g[0], &g[1], 1.0, 1.0).unwrap();
    let c = &set.corridors[0];
    for n in [2, 6] {
        let (a, b) = (&c.cells[n - 1], &exact.cells[n - 1]);
        assert!((a.d1.mean - b.d1.mean).abs() < 1e-9, "cell {n}");
        assert!((a.gamma.mean - b.gamma.mean).abs() < 1e-9, "cell {n}");
    }
    let exact = corridor_obs_exact(&g[2], &g[3], 1.0, 1.0).unwrap();
    for (a, b) in set.corridors[2].cells.iter().zip(&exact.cells).take(5) {
        assert!((a.ell.mean - b.ell.mean).abs() < 1e-9);
    }
    assert!(summary.corridors.iter().all(|s| s.passes == 1));
}

#[test]
fn a_missing_corner_tree_is_not_fictitious() {
    let g = grid(3, 5, 0.0, 1);
    let v = views_without(&g, 0.0, 1, &[], &[], &[(0, 4)]);
    let (set, _) = run(&g, &v).unwrap();
    assert!(set.fictitious.is_empty(), "{:?}", set.fictitious);
}

#[test]
fn virtual_trees_become_fictitious_sites() {
    let g = grid(3, 6, 0.1, 1);
    let v = views(&g, 0.0, 1, &[], &[(1, 3), (2, 2)]);
    let (set, _) = run(&g, &v).unwrap();
    assert_eq!(
        set.fictitious,
        vec![TreeId { row: 1, pos: 3 }, TreeId { row: 2, pos: 2 }]
    );
    // Their (virtual) positions still give the cells' quantities.
    assert_close(&set, &g, 1e-9, 1e-9);
}

#[test]
fn a_persistent_per_pass_centre_offset_is_estimated_from_the_corridor_pairs() {
    let g = grid(5, 10, 0.2, 3);
    let corridors = g.len() - 1;
    // Every corridor sees every tree displaced by an offset of its own, the same in all its
    // scans (normal, 1 cm per coordinate), plus 2 mm of scan-to-scan noise.
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(99);
    let mut z = || -> f64 {
        let x: f64 = StandardNormal.sample(&mut rng);
        0.01 * x
    };
    let mut v = Vec::new();
    for j in 0..corridors {
        let seen: Vec<Vec<Point>> = g
            .iter()
            .map(|row| row.iter().map(|p| [p[0] + z(), p[1] + z()]).collect())
            .collect();
        let skip: Vec<usize> = (0..corridors).filter(|&k| k != j).collect();
        v.extend(views(&seen, 0.002, 5 + j as u64, &skip, &[]));
    }
    let (set, summary) = run(&g, &v).unwrap();
    // 3 interior rows: 27 side pairs and 24 turn pairs.
    assert_eq!(summary.persistent_pairs, 51);
    let sp = summary.persistent_sigma_m;
    assert!((sp / 0.01 - 1.0).abs() < 0.3, "{sp}");
    // Every side's variance holds the persistent part 2 s_p^2 of its two trees.
    for c in &set.corridors {
        for cell in &c.cells {
            assert!(cell.d1.var >= 2.0 * sp * sp, "{} {sp}", cell.d1.var);
        }
    }
    // Scan-to-scan noise alone shows no persistent part; a given value is used as given.
    let (_, clean) = run(&g, &views(&g, 0.002, 5, &[], &[])).unwrap();
    assert!(
        clean.persistent_sigma_m < 0.001,
        "{}",
        clean.persistent_sigma_m
    );
    let settings = MeasureSettings {
        persistent_sigma_m: Some(0.004),
        ..MeasureSettings::default()
    };
    let (_, given) = measure_log(
        g.len(),
        g[0].len(),
        &settings,
        v.iter().map(|(p, v)| (*p, v.as_ref())),
    )
    .unwrap();
    assert_eq!(
        (given.persistent_sigma_m, given.persistent_pairs),
        (0.004, 0)
    );
    let bad = MeasureSettings {
        persistent_sigma_m: Some(-0.01),
        ..MeasureSettings::default()
    };
    let e = measure_log(
        g.len(),
        g[0].len(),
        &bad,
        v.iter().map(|(p, v)| (*p, v.as_ref())),
    );
    assert!(e.unwrap_err().to_string().contains("persistent_sigma_m"));
}

/// A spurious trunk candidate tracked in two scans halfway between two rungs (a branch, seen
/// on a 40 x 40 run) takes no rung: before, it took one, shifted every rung behind it by one,
/// dropped the row's first tree and left a cell unobserved.
#[test]
fn a_short_spurious_track_between_two_rungs_takes_no_rung() {
    let mut g = grid(3, 8, 0.0, 1);
    // Trees 3 and 4 of the first corridor's rows 4.4 m apart, the candidate midway, so that it
    // is more than half a spacing from both rungs.
    for row in g.iter_mut().take(2) {
        row[3][1] = 11.8;
        row[4][1] = 16.2;
    }
    let spurious = [0.1, 14.0];
    let mut v = views(&g, 0.0, 1, &[], &[]);
    // Corridor 0 runs forward from y = -2 in 0.1 m steps (as `views_without` poses it).
    let mut added = 0;
    for (k, (phase, view)) in v.iter_mut().enumerate() {
        let (NavPhase::Corridor { index: 0, .. }, Some(view)) = (phase, view.as_mut()) else {
            continue;
        };
        if !(60..62).contains(&k) {
            continue;
        }
        let y = -2.0 + 0.1 * k as f64;
        let x = 3.0 + 0.1 * (0.3 * y).sin();
        let th = PI / 2.0 + 0.02 * (0.2 * y).cos();
        let r = rotate(-th, [spurious[0] - x, spurious[1] - y]);
        view.trees.push(DetectedTree {
            pos: r,
            side: Side::Left,
            virtual_tree: false,
            trunk: None,
        });
        view.trees.sort_by(|a, b| a.pos[0].total_cmp(&b.pos[0]));
        added += 1;
    }
    assert_eq!(added, 2);
    let (set, summary) = run(&g, &v).unwrap();
    let exact = corridor_obs_exact(&g[0], &g[1], 1.0, 1.0).unwrap();
    let c = &set.corridors[0];
    assert!((c.ell0.mean - exact.ell0.mean).abs() < 1e-9);
    for (n, (a, b)) in c.cells.iter().zip(&exact.cells).enumerate() {
        for (x, y) in [
            (a.alpha, b.alpha),
            (a.d1, b.d1),
            (a.d2, b.d2),
            (a.gamma, b.gamma),
            (a.ell, b.ell),
        ] {
            assert!(
                (x.mean - y.mean).abs() < 1e-9,
                "cell {}: {x:?} vs {y:?}",
                n + 1
            );
        }
    }
    assert!(summary.corridors[0].discarded_tracks >= 1);
    assert!(set.fictitious.is_empty(), "{:?}", set.fictitious);
}

/// Put a left-row trunk candidate at `at` (grove frame) into corridor 0's scans `scans`
/// (corridor 0 runs forward from y = -2 in 0.1 m steps, as `views_without` poses it).
fn add_left_candidate(
    v: &mut [(NavPhase, Option<CorridorView>)],
    at: Point,
    scans: std::ops::Range<usize>,
) -> usize {
    let mut added = 0;
    for (k, (phase, view)) in v.iter_mut().enumerate() {
        let (NavPhase::Corridor { index: 0, .. }, Some(view)) = (phase, view.as_mut()) else {
            continue;
        };
        if !scans.contains(&k) {
            continue;
        }
        let y = -2.0 + 0.1 * k as f64;
        let x = 3.0 + 0.1 * (0.3 * y).sin();
        let th = PI / 2.0 + 0.02 * (0.2 * y).cos();
        let r = rotate(-th, [at[0] - x, at[1] - y]);
        if r[0] <= 0.05 {
            continue;
        }
        view.trees.push(DetectedTree {
            pos: r,
            side: Side::Left,
            virtual_tree: false,
            trunk: None,
        });
        view.trees.sort_by(|a, b| a.pos[0].total_cmp(&b.pos[0]));
        added += 1;
    }
    added
}

/// Seed 6 of the default run: a candidate 1.5 m from the entry rung's left tree, towards the
/// next tree, seen in more scans than the tree, joined the entry rung on the tree's side (a
/// rung gathers what lies within half a spacing of its running mean). The measurement took it
/// for the tree wherever it was the better-seen of the two, and the entry cell's side came out
/// 1.4 m short. It is dropped now, and the cell is measured from the tree.
#[test]
fn a_candidate_beside_the_entry_tree_is_not_taken_for_it() {
    let g = grid(3, 8, 0.0, 1);
    let mut v = views(&g, 0.0, 1, &[], &[]);
    // Tree (0, 0) at y = 0 is ahead of the robot in scans 0..20; the candidate in 0..36.
    let added = add_left_candidate(&mut v, [0.05, 1.5], 0..60);
    assert_eq!(added, 36);
    let (set, summary) = run(&g, &v).unwrap();
    let exact = corridor_obs_exact(&g[0], &g[1], 1.0, 1.0).unwrap();
    let (a, b) = (&set.corridors[0].cells[0], &exact.cells[0]);
    let (mut a, mut b) = (*a, *b);
    for (k, (x, y)) in a
        .quantities_mut()
        .into_iter()
        .zip(b.quantities_mut())
        .enumerate()
    {
        assert!(
            (x.mean - y.mean).abs() < 1e-9,
            "cell 1, quantity {k}: {x:?} vs {y:?}"
        );
    }
    assert!(summary.corridors[0].discarded_tracks >= 1);
}

/// A quantity whose trees no scan sees together (an entry tree seen only while turning, never
/// with its neighbour along the row) is taken from the pass's mean tree positions with the
/// turn pose's sigma, 0.7 m per coordinate: it closes its cell with next to no weight, where
/// before the whole measurement failed ("never observed").
#[test]
fn a_quantity_no_scan_sees_comes_from_the_mean_positions_with_a_rough_variance() {
    let g = grid(3, 8, 0.0, 1);
    let mut v = views(&g, 0.0, 1, &[], &[]);
    // Tree (0, 1) at y = 4 is hidden while tree (0, 0) at y = 0 is ahead (scans 0..21: the
    // robot's heading wobbles by 0.02 rad).
    for (k, (phase, view)) in v.iter_mut().enumerate() {
        let (NavPhase::Corridor { index: 0, .. }, Some(view)) = (phase, view.as_mut()) else {
            continue;
        };
        if k < 25 {
            let y = -2.0 + 0.1 * k as f64;
            view.trees
                .retain(|t| !(t.side == Side::Left && (t.pos[0] - (4.0 - y)).abs() < 0.5));
        }
    }
    let (set, _) = run(&g, &v).unwrap();
    let exact = corridor_obs_exact(&g[0], &g[1], 1.0, 1.0).unwrap();
    let (a, b) = (&set.corridors[0].cells[0], &exact.cells[0]);
    for (x, y) in [(a.d1, b.d1), (a.alpha, b.alpha), (a.gamma, b.gamma)] {
        assert!((x.mean - y.mean).abs() < 1e-6, "{x:?} vs {y:?}");
        assert_eq!(x.n, 1);
    }
    // A side's geometry factor is 2: variance 2 x 0.7^2.
    assert!((a.d1.var - 2.0 * 0.49).abs() < 1e-3, "{:?}", a.d1);
    // The cell's quantities seen in scans keep their own variances.
    assert!(a.d2.var < 1e-3 && a.d2.n > 10, "{:?}", a.d2);
}
