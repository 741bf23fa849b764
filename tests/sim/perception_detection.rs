#![allow(clippy::unwrap_used, missing_docs)]
//! Detection rate and trunk-centre error of the perception filter on simulated runs.

use olivar::grove::{Grove, Point, TreeId};
use olivar::perception::{NavPhase, Perception, PerceptionSettings};
use olivar::sim::{
    ClutterSettings, GrovePreset, GroveSpec, RunStatus, SimRun, SimSettings, generate_grove,
    nominal_layout, simulate,
};

#[derive(Debug, Default)]
struct Stats {
    detections: usize,
    virtual_trees: usize,
    virtual_at_missing: usize,
    wrong: usize,
    err_sum: f64,
    err_max: f64,
    /// Present trees of the corridor within 2..8 m ahead, and how many were reported.
    expected_near: usize,
    found_near: usize,
    /// Per tree: sum of world-frame estimates and their count.
    per_tree: std::collections::HashMap<TreeId, ([f64; 2], usize)>,
}

impl Stats {
    fn mean_err(&self) -> f64 {
        self.err_sum / (self.detections - self.wrong) as f64
    }

    /// Mean and largest error of the per-tree average of all its detections.
    fn averaged_err(&self, grove: &Grove) -> (f64, f64) {
        let errs: Vec<f64> = self
            .per_tree
            .iter()
            .map(|(id, (sum, n))| {
                let t = grove.tree(*id).unwrap();
                (sum[0] / *n as f64 - t.pos[0]).hypot(sum[1] / *n as f64 - t.pos[1])
            })
            .collect();
        let mean = errs.iter().sum::<f64>() / errs.len() as f64;
        (mean, errs.iter().cloned().fold(0.0, f64::max))
    }
}

fn world(pose: &olivar::sim::Pose, p: Point) -> Point {
    let (s, c) = pose.heading_rad.sin_cos();
    [
        pose.x_m + c * p[0] - s * p[1],
        pose.y_m + s * p[0] + c * p[1],
    ]
}

/// Replays the log through a fresh perception (as the mapping step does) and scores every
/// corridor view against the true grove.
fn score(grove: &Grove, run: &SimRun) -> Stats {
    let (r, t, rad) = nominal_layout(grove);
    let mut per = Perception::new(PerceptionSettings::for_layout(r, t, rad)).unwrap();
    let mut st = Stats::default();
    for (rec, pose) in run.records.iter().zip(&run.truth_poses) {
        let Some(view) = per.process_record(rec).unwrap() else {
            continue;
        };
        let NavPhase::Corridor { index, .. } = rec.phase else {
            panic!("a view outside a corridor");
        };
        let rows = [index, index + 1];
        for tree in &view.trees {
            let w = world(pose, tree.pos);
            let nearest = grove
                .trees
                .iter()
                .filter(|tr| rows.contains(&tr.id.row))
                .min_by(|a, b| {
                    let da = (a.pos[0] - w[0]).hypot(a.pos[1] - w[1]);
                    let db = (b.pos[0] - w[0]).hypot(b.pos[1] - w[1]);
                    da.total_cmp(&db)
                })
                .unwrap();
            let e = (nearest.pos[0] - w[0]).hypot(nearest.pos[1] - w[1]);
            if tree.virtual_tree {
                st.virtual_trees += 1;
                if nearest.missing && e < 0.5 {
                    st.virtual_at_missing += 1;
                }
                continue;
            }
            st.detections += 1;
            if nearest.missing || e > 0.3 {
                st.wrong += 1;
            } else {
                st.err_sum += e;
                st.err_max = st.err_max.max(e);
                let acc = st.per_tree.entry(nearest.id).or_insert(([0.0, 0.0], 0));
                acc.0[0] += w[0];
                acc.0[1] += w[1];
                acc.1 += 1;
            }
        }
        // Recall of present trees 2..8 m ahead in the corridor.
        let (s, c) = pose.heading_rad.sin_cos();
        for tr in grove
            .trees
            .iter()
            .filter(|tr| rows.contains(&tr.id.row) && !tr.missing)
        {
            let d = [tr.pos[0] - pose.x_m, tr.pos[1] - pose.y_m];
            let x = c * d[0] + s * d[1];
            if (2.0..8.0).contains(&x) {
                st.expected_near += 1;
                let found = view.trees.iter().any(|v| {
                    let w = world(pose, v.pos);
                    !v.virtual_tree && (w[0] - tr.pos[0]).hypot(w[1] - tr.pos[1]) < 0.3
                });
                if found {
                    st.found_near += 1;
                }
            }
        }
    }
    st
}

fn small(spec: GroveSpec) -> GroveSpec {
    GroveSpec {
        rows: 4,
        trees_per_row: 12,
        ..spec
    }
}

#[test]
fn regular_grove_trunk_centres_within_a_centimetre() {
    let grove = generate_grove(&GrovePreset::PaperRegular.spec(), 3).unwrap();
    let run = simulate(&grove, &SimSettings::default(), 11).unwrap();
    assert_eq!(run.report.status, RunStatus::Completed);
    let st = score(&grove, &run);
    let (avg_mean, avg_max) = st.averaged_err(&grove);
    eprintln!(
        "detections {} wrong {} virtual {} recall {}/{} per-scan mean {:.4} max {:.4}; \
         per-tree average mean {avg_mean:.4} max {avg_max:.4}",
        st.detections,
        st.wrong,
        st.virtual_trees,
        st.found_near,
        st.expected_near,
        st.mean_err(),
        st.err_max
    );
    // Stated rates: >= 99.9 % of present trees 2-8 m ahead reported, no wrong detection,
    // per-scan centre error below 2 cm on average (1-beam trunks at 12 m are the worst),
    // and the average of each tree's detections within 1 cm on average, 4 cm at most.
    assert!(st.found_near as f64 >= 0.999 * st.expected_near as f64);
    assert_eq!(st.wrong, 0);
    assert!(st.virtual_trees <= 2);
    assert!(st.mean_err() < 0.02);
    assert!(avg_mean < 0.01);
    assert!(avg_max < 0.04);
}

#[test]
fn clutter_and_a_missing_tree_are_handled() {
    let spec = GroveSpec {
        missing: vec![TreeId { row: 1, pos: 5 }, TreeId { row: 2, pos: 8 }],
        ..small(GrovePreset::PaperRegular.spec())
    };
    let grove = generate_grove(&spec, 5).unwrap();
    let settings = SimSettings {
        clutter: ClutterSettings {
            per_site: 0.5,
            ..ClutterSettings::default()
        },
        ..SimSettings::default()
    };
    let run = simulate(&grove, &settings, 13).unwrap();
    assert_eq!(run.report.status, RunStatus::Completed, "{:?}", run.report);
    assert!(!run.clutter.is_empty());
    let st = score(&grove, &run);
    let (avg_mean, avg_max) = st.averaged_err(&grove);
    eprintln!(
        "detections {} wrong {} virtual {} (at missing sites {}) recall {}/{} per-scan mean \
         {:.4}; per-tree average mean {avg_mean:.4} max {avg_max:.4}",
        st.detections,
        st.wrong,
        st.virtual_trees,
        st.virtual_at_missing,
        st.found_near,
        st.expected_near,
        st.mean_err(),
    );
    // Stated rates with 0.5 clutter objects per site: >= 99 % recall, < 0.5 % of reported
    // trees are clutter, virtual trees stand at the missing sites, centres as above.
    assert!(st.found_near as f64 >= 0.99 * st.expected_near as f64);
    assert!((st.wrong as f64) < 0.005 * st.detections as f64);
    assert!(st.virtual_at_missing > 0);
    assert!(st.virtual_trees - st.virtual_at_missing <= st.virtual_trees / 20);
    assert!(st.mean_err() < 0.02);
    assert!(avg_mean < 0.01);
}
