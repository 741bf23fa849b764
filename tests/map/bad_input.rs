#![allow(clippy::unwrap_used, missing_docs)]
//! Bad input to the main job: clear errors naming the corridor or line.

use olivar::grove::check_corners;
use olivar::grove::{CornerTrees, MeasurementSet, Point, corridor_obs_exact};
use olivar::io::{Corners, CornersFile, Crs};
use olivar::perception::{
    CorridorView, DetectedTree, MeasureError, MeasureSettings, NavPhase, PerceptionSettings, Side,
    measure_log,
};
use olivar::pipeline::{self, map_log};

fn rows(r: usize, t: usize) -> Vec<Vec<Point>> {
    (0..r)
        .map(|j| (0..t).map(|n| [6.0 * j as f64, 4.0 * n as f64]).collect())
        .collect()
}

fn exact_set(r: usize, t: usize) -> MeasurementSet {
    let g = rows(r, t);
    MeasurementSet {
        rows: r,
        trees_per_row: t,
        corridors: (0..r - 1)
            .map(|j| corridor_obs_exact(&g[j], &g[j + 1], 1e-6, 1e-6).unwrap())
            .collect(),
        fictitious: vec![],
        correlations: Vec::new(),
    }
}

fn corners(c: [Point; 4], r: usize, t: usize) -> Corners {
    Corners {
        rows: r,
        trees_per_row: t,
        trees: CornerTrees {
            first_row_start: c[0],
            first_row_end: c[1],
            last_row_start: c[2],
            last_row_end: c[3],
        },
        frame: None,
    }
}

#[test]
fn corners_far_from_the_scanned_grove_name_the_line() {
    let ms = exact_set(4, 6);
    let good = [[0.0, 0.0], [0.0, 20.0], [18.0, 0.0], [18.0, 20.0]];
    check_corners(&ms, &corners(good, 4, 6).trees, 0.05).unwrap();
    // The last row's end surveyed 30 m too far.
    let bad = [[0.0, 0.0], [0.0, 20.0], [18.0, 0.0], [18.0, 50.0]];
    let e = check_corners(&ms, &corners(bad, 4, 6).trees, 0.05)
        .unwrap_err()
        .to_string();
    assert!(e.contains("row 3") && e.contains("last_row_end"), "{e}");
    // Tree line 0 too short (a corner of another grove).
    let bad = [[0.0, 0.0], [0.0, 20.0], [5.0, 0.0], [5.0, 20.0]];
    let e = check_corners(&ms, &corners(bad, 4, 6).trees, 0.05)
        .unwrap_err()
        .to_string();
    assert!(e.contains("tree line 0"), "{e}");
}

#[test]
fn corners_file_errors_name_the_corner() {
    let f = CornersFile {
        crs: Crs::Local,
        rows: Some(1),
        trees_per_row: Some(30),
        first_row_start: [0.0, 0.0],
        first_row_end: [0.0, 1.0],
        last_row_start: [1.0, 0.0],
        last_row_end: [1.0, 1.0],
    };
    assert!(
        f.resolve()
            .unwrap_err()
            .to_string()
            .contains("at least 2 rows")
    );
    let text =
        r#"{"crs": "wgs84", "rows": 3, "trees_per_row": 4, "first_row_start": [-31.6, -68.5]}"#;
    let dir = std::env::temp_dir().join(format!("olivar-corners-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("c.json");
    std::fs::write(&p, text).unwrap();
    let e = olivar::io::read_corners(&p).unwrap_err().to_string();
    assert!(e.contains("first_row_end") && e.contains("c.json"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn empty_log_is_an_error() {
    let c = corners([[0.0, 0.0], [0.0, 20.0], [18.0, 0.0], [18.0, 20.0]], 4, 6);
    let e = map_log(
        &[],
        &c,
        &PerceptionSettings::for_layout(6.0, 4.0, 0.15),
        &pipeline::Settings::default(),
    )
    .unwrap_err();
    assert!(matches!(
        e,
        pipeline::Error::Measure(MeasureError::NoCorridorScans)
    ));
    assert!(format!("{:#}", anyhow::Error::from(e)).contains("no scans"));
}

/// Views of a straight corridor walk (robot on the centre line), exact positions.
fn views(g: &[Vec<Point>], j: usize) -> Vec<(NavPhase, Option<CorridorView>)> {
    let t = g[0].len();
    let mut out = Vec::new();
    for k in 0..(4 * t * 10) {
        let y = -2.0 + 0.1 * k as f64;
        let mut trees = Vec::new();
        for (row, side) in [(j, Side::Left), (j + 1, Side::Right)] {
            for p in &g[row] {
                let rel = [p[1] - y, -(p[0] - (6.0 * j as f64 + 3.0))];
                if rel[0] > 0.1 && rel[0] < 20.0 {
                    trees.push(DetectedTree {
                        pos: rel,
                        side,
                        virtual_tree: false,
                        trunk: None,
                    });
                }
            }
        }
        out.push((
            NavPhase::Corridor {
                index: j,
                reversed: false,
            },
            Some(CorridorView {
                stamp_s: k as f64 * 0.1,
                trees,
                row_heading_rad: 0.0,
                spacing_m: 4.0,
            }),
        ));
    }
    out
}

#[test]
fn a_corridor_never_traversed_is_named() {
    let g = rows(4, 5);
    let mut v = views(&g, 0);
    v.extend(views(&g, 2));
    let e = measure_log(
        4,
        5,
        &MeasureSettings::default(),
        v.iter().map(|(p, v)| (*p, v.as_ref())),
    )
    .unwrap_err();
    assert_eq!(e, MeasureError::CorridorNotTraversed { corridor: 1 });
    assert!(e.to_string().contains("corridor 1 (between rows 1 and 2)"));
}

#[test]
fn a_truncated_walk_names_the_cell_never_seen() {
    // A 44 m corridor; the robot stops after 3 m and its log ends, so the trees beyond its
    // 20 m view (and the exit end) are never seen.
    let g = rows(2, 12);
    let mut v = views(&g, 0);
    v.truncate(30);
    let r = measure_log(
        2,
        12,
        &MeasureSettings::default(),
        v.iter().map(|(p, v)| (*p, v.as_ref())),
    );
    // The far cells' quantities were never seen, and measurement must say so.
    let e = r.unwrap_err();
    assert!(
        matches!(e, MeasureError::NotObserved { corridor: 0, .. }),
        "{e}"
    );
    assert!(e.to_string().starts_with("corridor 0, cell "), "{e}");
}

#[test]
fn huge_groves_are_refused_up_front() {
    let c = |rows, trees_per_row| CornersFile {
        crs: Crs::Local,
        rows: Some(rows),
        trees_per_row: Some(trees_per_row),
        first_row_start: [0.0, 0.0],
        first_row_end: [0.0, 36.0],
        last_row_start: [54.0, 0.0],
        last_row_end: [54.0, 36.0],
    };
    // rows x trees past the maximum, and a product that overflows usize.
    for (r, t) in [(1_000_000_000_000, 30), (4, 4_611_686_018_427_387_904)] {
        let e = c(r, t).resolve().unwrap_err().to_string();
        assert!(e.contains("exceeds the maximum of 10000000 trees"), "{e}");
        let e = olivar::perception::Measurer::new(r, t, MeasureSettings::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("exceeds the maximum"), "{e}");
        let mut spec = olivar::sim::GrovePreset::PaperRegular.spec();
        spec.rows = r;
        spec.trees_per_row = t;
        let e = olivar::sim::generate_grove(&spec, 1)
            .unwrap_err()
            .to_string();
        assert!(e.contains("exceeds the maximum"), "{e}");
    }
    // Within the maximum but not a fit for the corners: 100 000 trees along a 36 m row.
    let e = c(10, 100_000).resolve().unwrap_err().to_string();
    assert!(
        e.contains("trees_per_row = 100000 does not fit the corners"),
        "{e}"
    );
    let e = c(1000, 10).resolve().unwrap_err().to_string();
    assert!(e.contains("rows = 1000 does not fit the corners"), "{e}");
    c(10, 10).resolve().unwrap();
}

#[test]
fn a_corner_moved_3_m_is_named() {
    let ms = exact_set(4, 6);
    let good = [[0.0, 0.0], [0.0, 20.0], [18.0, 0.0], [18.0, 20.0]];
    assert_eq!(
        olivar::grove::suspect_corner(&ms, &corners(good, 4, 6).trees),
        None
    );
    // 3 m along its row and 3 m across the rows: both name the corner.
    for moved in [[18.0, 23.0], [21.0, 20.0]] {
        let bad = [good[0], good[1], good[2], moved];
        let s = olivar::grove::suspect_corner(&ms, &corners(bad, 4, 6).trees).unwrap();
        assert!(
            s.to_string().contains("corner `last_row_end` is 3.0"),
            "{s}"
        );
    }
    // A corner 5 m off across the rows also fails the gross line check, which names it.
    let bad = [good[0], good[1], good[2], [23.0, 20.0]];
    let e = check_corners(&ms, &corners(bad, 4, 6).trees, 0.05)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("tree line 5") && e.contains("corner `last_row_end`"),
        "{e}"
    );
    let bad = [good[0], [2.0, 22.0], good[2], good[3]];
    let s = olivar::grove::suspect_corner(&ms, &corners(bad, 4, 6).trees).unwrap();
    assert_eq!(s.corner, olivar::grove::Corner::FirstRowEnd);
}

#[test]
fn swapped_or_mirrored_corners_are_named() {
    let f = |c: [[f64; 2]; 4]| CornersFile {
        crs: Crs::Local,
        rows: Some(4),
        trees_per_row: Some(6),
        first_row_start: c[0],
        first_row_end: c[1],
        last_row_start: c[2],
        last_row_end: c[3],
    };
    let good = [[0.0, 0.0], [0.0, 20.0], [18.0, 0.0], [18.0, 20.0]];
    f(good).resolve().unwrap();
    let e = f([good[1], good[0], good[2], good[3]])
        .resolve()
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("`first_row_start` and `first_row_end` appear swapped"),
        "{e}"
    );
    let e = f([good[0], good[1], good[3], good[2]])
        .resolve()
        .unwrap_err()
        .to_string();
    assert!(e.contains("`last_row_start` and `last_row_end`"), "{e}");
    // Rows numbered from the other side: a mirror image of the grid.
    let e = f([good[2], good[3], good[0], good[1]])
        .resolve()
        .unwrap_err()
        .to_string();
    assert!(e.contains("mirrored"), "{e}");
}
