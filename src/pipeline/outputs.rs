//! The job's output files: the map (GeoJSON, CSV, SVG/PNG), the pictures, the measurement
//! set, the local corners and `report.json`.

use super::Error;
use super::run::MapOutcome;
use super::runs::{Report, RunFigures};
use crate::grove::{CornerTrees, MeasurementSet, TreeMap};
use crate::report::{
    detail_window, histogram_bin_cm, histogram_scene, map_detail_scene, map_exaggeration,
    map_scene, map_wants_detail, picture,
};
use std::path::Path;

fn write_err(path: &Path, e: impl Into<std::io::Error>) -> Error {
    Error::Write {
        path: path.display().to_string(),
        source: e.into(),
    }
}

/// Write the map files of one outcome into `dir`: `map.geojson` (when the frame is
/// geographic), `map.csv`, `map.svg`/`map.png` (and `map_detail.svg`/`.png` for a grove too
/// large to show its ellipses), `errors.svg`/`errors.png` (with a truth),
/// `wtest.svg`/`wtest.png` (when the adjustment computed w-tests), `measurements.json` and
/// `corners_local.json`. Returns the paths written.
pub fn write_outputs(o: &MapOutcome, dir: &Path, title: &str) -> Result<Vec<String>, Error> {
    std::fs::create_dir_all(dir).map_err(|e| write_err(dir, e))?;
    let mut written = Vec::new();
    let Some(best) = o.best() else {
        return Ok(written);
    };
    let map: &TreeMap = &best.map;
    let path = |name: &str| dir.join(name);
    if let Some(frame) = &o.corners.frame {
        crate::io::write_geojson(&path("map.geojson"), map, frame)?;
        written.push("map.geojson".to_string());
    }
    crate::io::write_csv(&path("map.csv"), map, o.corners.frame.as_ref())?;
    written.push("map.csv".into());
    write_measurements(&o.measurements, dir)?;
    written.push("measurements.json".into());
    write_local_corners(&o.corners.trees, dir)?;
    written.push("corners_local.json".into());
    let method = if o.adjustment.global.is_some() {
        "global"
    } else {
        "two-stage"
    };
    // Exaggeration from the data (the 95th-percentile error or 95 % ellipse at a fifth of the
    // tree spacing), spacing from the map's own rows.
    let mut lengths: Vec<f64> = map
        .trees
        .iter()
        .filter_map(|m| m.cov.and_then(crate::io::ellipse))
        .map(|e| 2.448 * e.semi_major_m)
        .collect();
    if let Some(g) = &o.truth {
        lengths.extend(map.trees.iter().filter(|m| !m.fictitious).filter_map(|m| {
            g.tree(m.id)
                .map(|t| (m.pos[0] - t.pos[0]).hypot(m.pos[1] - t.pos[1]))
        }));
    }
    let t = map.trees_per_row.max(1);
    let mut steps: Vec<f64> = map
        .trees
        .windows(2)
        .enumerate()
        .filter(|(i, _)| (i + 1) % t != 0)
        .map(|(_, w)| (w[1].pos[0] - w[0].pos[0]).hypot(w[1].pos[1] - w[0].pos[1]))
        .filter(|d| d.is_finite())
        .collect();
    steps.sort_by(f64::total_cmp);
    let spacing = steps.get(steps.len() / 2).copied().unwrap_or(1.0);
    let exaggeration = map_exaggeration(&lengths, spacing);
    let scene = map_scene(
        o.truth.as_ref(),
        map,
        exaggeration,
        &format!("{title}: {method} adjustment"),
    );
    scene.write_svg(&path("map.svg"))?;
    scene.write_png(&path("map.png"))?;
    written.extend(["map.svg".to_string(), "map.png".to_string()]);
    // A large grove's whole map draws trees a few pixels apart: a detail around its worst tree
    // shows the ellipses and error vectors at the same exaggeration.
    if map_wants_detail(map, spacing)
        && let Some(window) = detail_window(o.truth.as_ref(), map, 7)
    {
        let detail = map_detail_scene(
            o.truth.as_ref(),
            map,
            exaggeration,
            &format!("{title}: {method} adjustment, detail"),
            window,
        );
        detail.write_svg(&path("map_detail.svg"))?;
        detail.write_png(&path("map_detail.png"))?;
        written.extend(["map_detail.svg".to_string(), "map_detail.png".to_string()]);
    }
    let acc = if o.adjustment.global.is_some() {
        &o.global_accuracy
    } else {
        &o.two_stage_accuracy
    };
    if let Some(acc) = acc {
        let errs: Vec<f64> = acc.trees.iter().map(|t| t.error_m).collect();
        let bin_cm = histogram_bin_cm(&errs);
        let h = histogram_scene(&errs, bin_cm, &format!("{title}: {method} position errors"));
        h.write_svg(&path("errors.svg"))?;
        h.write_png(&path("errors.png"))?;
        written.extend(["errors.svg".to_string(), "errors.png".to_string()]);
    }
    if best.w_tested > 0 {
        let w: Vec<f64> = best
            .residuals
            .iter()
            .map(|r| r.w.unwrap_or(f64::NAN))
            .collect();
        let s = picture::wtest_scene(
            &w,
            o.w_critical,
            Some(best.blame_critical_w),
            &format!("{title}: {method} adjustment, w-tests of the data as given"),
        );
        s.write_svg(&path("wtest.svg"))?;
        s.write_png(&path("wtest.png"))?;
        written.extend(["wtest.svg".to_string(), "wtest.png".to_string()]);
    }
    Ok(written)
}

/// Write `seeds.svg`/`seeds.png` into `dir`: each method's mean and largest tree error per
/// seed of repeated simulated runs (runs without a truth or a seed are left out). Returns the
/// paths written (none when no run has errors to show).
pub fn write_seed_plot(runs: &[RunFigures], dir: &Path, title: &str) -> Result<Vec<String>, Error> {
    let mut methods: Vec<picture::SeedErrors> = Vec::new();
    for r in runs {
        let Some(seed) = r.seed else { continue };
        for m in &r.methods {
            let Some(all) = &m.all else { continue };
            let row = (seed, all.mean_m * 100.0, all.max_m * 100.0);
            match methods.iter_mut().find(|(n, _)| *n == m.method) {
                Some((_, v)) => v.push(row),
                None => methods.push((m.method.clone(), vec![row])),
            }
        }
    }
    if methods.is_empty() {
        return Ok(Vec::new());
    }
    std::fs::create_dir_all(dir).map_err(|e| write_err(dir, e))?;
    let s = picture::seeds_scene(title, &methods);
    s.write_svg(&dir.join("seeds.svg"))?;
    s.write_png(&dir.join("seeds.png"))?;
    Ok(vec!["seeds.svg".to_string(), "seeds.png".to_string()])
}

/// Write `measurements.json` (the measurement set) into `dir`.
pub fn write_measurements(ms: &MeasurementSet, dir: &Path) -> Result<(), Error> {
    std::fs::create_dir_all(dir).map_err(|e| write_err(dir, e))?;
    let p = dir.join("measurements.json");
    let text = serde_json::to_string(ms).map_err(|e| write_err(&p, e))?;
    std::fs::write(&p, text).map_err(|e| write_err(&p, e))
}

/// Write `corners_local.json`: the corner trees in the local metric frame of
/// `measurements.json`, so that `olivar adjust --measurements measurements.json --corners
/// corners_local.json` adjusts the same set again.
pub fn write_local_corners(c: &CornerTrees, dir: &Path) -> Result<(), Error> {
    let p = dir.join("corners_local.json");
    let text = serde_json::to_string_pretty(c).map_err(|e| write_err(&p, e))?;
    std::fs::write(&p, text).map_err(|e| write_err(&p, e))
}

/// Write `report.json`.
pub fn write_report(report: &Report, dir: &Path) -> Result<(), Error> {
    let p = dir.join("report.json");
    let text = serde_json::to_string_pretty(report).map_err(|e| write_err(&p, e))?;
    std::fs::write(&p, text).map_err(|e| write_err(&p, e))
}
