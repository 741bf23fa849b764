#![allow(clippy::unwrap_used, missing_docs)]
//! A robot's own logs: scan logs without phases segmented from an odometry file, bags from an
//! independent writer (a simulated run laid out byte by byte), the LiDAR's mount from the
//! command line or `/tf_static`, and segmentation of runs that pause, reverse briefly, or skip
//! a corridor and come back to it.

use super::bags::{corners_of, fast, hand, max_diff, perception_of, small_run, write_bag};
use olivar::io::bag::{BagSettings, BagWriterSettings, MountFound, read_info};
use olivar::io::scan_log::{ScanLogWriter, read_scan_log};
use olivar::perception::{LogRecord, Mount, NavPhase, PlanarPose2, SegmentSettings, segment};
use olivar::pipeline::{LogSettings, MountSource, PhaseSource, map_bag, map_log, map_scan_log};
use olivar::sim::{Pose, SimRun};
use std::f64::consts::PI;
use std::path::{Path, PathBuf};

struct Dir(PathBuf);

impl Dir {
    fn new(name: &str) -> Self {
        let d = std::env::temp_dir().join(format!("olivar-robot-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        Dir(d)
    }
    fn join(&self, f: &str) -> PathBuf {
        self.0.join(f)
    }
}

impl Drop for Dir {
    fn drop(&mut self) {
        std::fs::remove_dir_all(&self.0).ok();
    }
}

fn write_log(run: &SimRun, path: &Path, phases: bool) {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let w = ScanLogWriter::new(file, run.records[0].scan.ranges_m.len(), "test").unwrap();
    let mut w = if phases { w } else { w.without_phases() };
    for r in &run.records {
        w.write(r).unwrap();
    }
    w.finish().unwrap();
}

fn write_odometry(poses: &[Pose], path: &Path) {
    let text: String = poses
        .iter()
        .map(|p| serde_json::to_string(p).unwrap() + "\n")
        .collect();
    std::fs::write(path, text).unwrap();
}

#[test]
fn a_scan_log_without_phases_is_segmented_from_its_odometry() {
    let (grove, run) = small_run(4, 10, 5);
    let dir = Dir::new("nophase-log");
    let (log, odom) = (dir.join("scans.jsonl"), dir.join("odometry.jsonl"));
    write_log(&run, &log, false);
    write_odometry(&run.odometry, &odom);
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(!text.contains("phase"));
    let (corners, perception, pipeline) = (corners_of(&grove), perception_of(&grove), fast());

    // Without odometry: an error saying what to give.
    let e = map_scan_log(
        &log,
        &corners,
        &perception,
        &pipeline,
        &LogSettings::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("carry no navigation phase") && e.contains("--odometry"),
        "{e}"
    );
    // The strict reader names the line.
    let e = read_scan_log(std::io::Cursor::new(text.clone()))
        .unwrap_err()
        .to_string();
    assert!(e.contains("line 2 has no phase"), "{e}");

    let settings = LogSettings {
        odometry: Some(odom.clone()),
        segment: false,
    };
    let m = map_scan_log(&log, &corners, &perception, &pipeline, &settings).unwrap();
    assert_eq!(
        (m.phases, m.records),
        (PhaseSource::Segmentation, run.records.len())
    );
    let truth = map_log(&run.records, &corners, &perception, &pipeline).unwrap();
    let d = max_diff(&m.outcome, &truth);
    assert!(d < 1e-3, "{d}");

    // A log with phases maps from them, or from the odometry when asked: the same map.
    let phased = dir.join("phased.jsonl");
    write_log(&run, &phased, true);
    let asked = LogSettings {
        odometry: Some(odom.clone()),
        segment: true,
    };
    let m2 = map_scan_log(&phased, &corners, &perception, &pipeline, &asked).unwrap();
    assert_eq!(m2.phases, PhaseSource::Segmentation);
    assert!(max_diff(&m2.outcome, &m.outcome) < 1e-9);

    // Odometry on another clock cannot segment the run: both spans are named.
    let shifted: Vec<Pose> = run
        .odometry
        .iter()
        .map(|p| Pose {
            stamp_s: p.stamp_s + 500.0,
            ..*p
        })
        .collect();
    write_odometry(&shifted, &odom);
    let e = map_scan_log(&log, &corners, &perception, &pipeline, &settings)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("odometry covers 500.000..") && e.contains("scans span 0.000.."),
        "{e}"
    );

    // Phases on some records only: the first inconsistent line is named.
    let mut lines: Vec<String> = std::fs::read_to_string(&phased)
        .unwrap()
        .lines()
        .map(String::from)
        .collect();
    let plain: Vec<String> = text.lines().map(String::from).collect();
    lines[5] = plain[5].clone();
    std::fs::write(&phased, lines.join("\n") + "\n").unwrap();
    let e = map_scan_log(&phased, &corners, &perception, &pipeline, &settings).unwrap_err();
    assert!(e.to_string().contains("phased.jsonl"), "{e}");
    let e = std::error::Error::source(&e).unwrap().to_string();
    assert!(
        e.contains("line 6 has no phase, but the log's first record has one"),
        "{e}"
    );
}

/// A LiDAR scan as `sensor_msgs/LaserScan` CDR bytes laid out by hand, in `frame`.
fn scan_cdr(stamp_s: f64, frame: &str, angle_min: f32, inc: f32, ranges: &[f32]) -> Vec<u8> {
    let ns = (stamp_s * 1e9).round() as i64;
    let mut c = hand::Cdr::new();
    c.header(
        (ns / 1_000_000_000) as i32,
        (ns % 1_000_000_000) as u32,
        frame,
    );
    c.f32(angle_min);
    c.f32(angle_min + inc * (ranges.len() as f32 - 1.0));
    c.f32(inc);
    c.f32(0.0);
    c.f32(0.1);
    c.f32(0.0); // range_min
    c.f32(32.767); // range_max
    c.u32(ranges.len() as u32);
    for &r in ranges {
        c.f32(r);
    }
    c.u32(0); // no intensities
    c.finish()
}

/// One `geometry_msgs/TransformStamped` of a `tf2_msgs/TFMessage`.
struct Tf<'a> {
    parent: &'a str,
    child: &'a str,
    t: [f64; 3],
    q: [f64; 4],
}

fn tf_cdr(tfs: &[Tf<'_>]) -> Vec<u8> {
    let mut c = hand::Cdr::new();
    c.u32(tfs.len() as u32);
    for t in tfs {
        c.header(0, 0, t.parent);
        c.string(t.child);
        for v in t.t.iter().chain(&t.q) {
            c.f64(*v);
        }
    }
    c.finish()
}

/// A simulated run as a bag written by hand (no olivar or mcap writer, no cdr-encoding): the
/// scans as a LiDAR in `frame` sees them when mounted with `mount` (a yaw and a flip about
/// the robot's origin are exact transformations of the simulated scans), odometry on
/// `/odom` (child frame `base_link`), and `tf` on `/tf_static` when given.
fn hand_bag(run: &SimRun, frame: &str, mount: Mount, tf: &[Tf<'_>]) -> Vec<u8> {
    let mut m = hand::Mcap::new();
    m.schema(1, "sensor_msgs/msg/LaserScan");
    m.schema(2, "nav_msgs/msg/Odometry");
    m.schema(3, "tf2_msgs/msg/TFMessage");
    m.channel(1, 1, "/scan");
    m.channel(2, 2, "/odom");
    if !tf.is_empty() {
        m.channel(3, 3, "/tf_static");
        m.message(3, 0, 1, &tf_cdr(tf));
    }
    for (k, (r, o)) in run.records.iter().zip(&run.odometry).enumerate() {
        let s = &r.scan;
        let log_ns = (s.stamp_s * 1e9).round() as u64 + 1_000;
        let ns = (o.stamp_s * 1e9).round() as i64;
        m.message(
            2,
            k as u32,
            log_ns,
            &hand::odom(
                (ns / 1_000_000_000) as i32,
                (ns % 1_000_000_000) as u32,
                o.x_m,
                o.y_m,
                o.heading_rad,
            ),
        );
        let n = s.ranges_m.len();
        let mut ranges: Vec<f32> = s
            .ranges_m
            .iter()
            .map(|&x| {
                if x.is_finite() && x < s.range_max_m {
                    x as f32
                } else {
                    f32::INFINITY
                }
            })
            .collect();
        let amax = s.angle_min_rad + (n - 1) as f64 * s.angle_increment_rad;
        let amin = if mount.upside_down {
            ranges.reverse();
            mount.yaw_rad - amax
        } else {
            s.angle_min_rad - mount.yaw_rad
        };
        m.message(
            1,
            k as u32,
            log_ns,
            &scan_cdr(
                s.stamp_s,
                frame,
                amin as f32,
                s.angle_increment_rad as f32,
                &ranges,
            ),
        );
    }
    m.finish()
}

#[test]
fn a_hand_written_bag_of_a_simulated_run_maps_like_olivars_own_bag() {
    let (grove, run) = small_run(4, 10, 5);
    let dir = Dir::new("hand-run");
    let hand_path = dir.join("hand.mcap");
    std::fs::write(
        &hand_path,
        hand_bag(&run, "base_link", Mount::default(), &[]),
    )
    .unwrap();
    let own = dir.join("own.mcap");
    write_bag(
        &run,
        &own,
        BagWriterSettings {
            phases: false,
            ..BagWriterSettings::default()
        },
    );
    let (corners, perception, pipeline) = (corners_of(&grove), perception_of(&grove), fast());
    let a = map_bag(
        &hand_path,
        &corners,
        &perception,
        &pipeline,
        &BagSettings::default(),
    )
    .unwrap();
    let b = map_bag(
        &own,
        &corners,
        &perception,
        &pipeline,
        &BagSettings::default(),
    )
    .unwrap();
    assert_eq!(
        (a.phases, a.scans),
        (PhaseSource::Segmentation, run.records.len())
    );
    assert!(a.warnings.is_empty(), "{:?}", a.warnings);
    assert_eq!(a.mount_source, MountSource::None);
    // The same float32 scans and odometry: the same map.
    let d = max_diff(&a.outcome, &b.outcome);
    assert!(d < 1e-9, "{d}");
    let d = max_diff(
        &a.outcome,
        &map_log(&run.records, &corners, &perception, &pipeline).unwrap(),
    );
    assert!(d < 1e-3, "{d}");
}

#[test]
fn a_rotated_upside_down_lidar_is_mounted_from_tf_static_or_the_command_line() {
    let (grove, run) = small_run(4, 10, 5);
    let dir = Dir::new("mount");
    let yaw = 0.6;
    let mount = Mount {
        x_m: 0.0,
        y_m: 0.0,
        yaw_rad: yaw,
        upside_down: true,
    };
    // base_link -> plate (0.6 m up, yawed) -> laser (rolled by half a turn).
    let tf = [
        Tf {
            parent: "plate",
            child: "laser",
            t: [0.0; 3],
            q: [1.0, 0.0, 0.0, 0.0],
        },
        Tf {
            parent: "base_link",
            child: "plate",
            t: [0.0, 0.0, 0.6],
            q: [0.0, 0.0, (0.5 * yaw).sin(), (0.5 * yaw).cos()],
        },
    ];
    let path = dir.join("mounted.mcap");
    std::fs::write(&path, hand_bag(&run, "laser", mount, &tf)).unwrap();
    let info = read_info(&path, &BagSettings::default()).unwrap();
    assert_eq!(info.static_transforms.len(), 2);
    let sel = info.select(&BagSettings::default()).unwrap();
    assert_eq!(
        (sel.scan_frame.as_deref(), sel.body_frame.as_deref()),
        (Some("laser"), Some("base_link"))
    );
    let MountFound::Transform {
        mount: found,
        chain,
    } = info.mount(&sel).unwrap()
    else {
        panic!("no mount found");
    };
    assert_eq!(chain, ["base_link", "plate", "laser"]);
    assert!(
        found.upside_down && (found.yaw_rad - yaw).abs() < 1e-12,
        "{found:?}"
    );
    assert!(found.x_m.abs() < 1e-12 && found.y_m.abs() < 1e-12);

    let (corners, perception, pipeline) = (corners_of(&grove), perception_of(&grove), fast());
    let truth = map_log(&run.records, &corners, &perception, &pipeline).unwrap();
    let m = map_bag(
        &path,
        &corners,
        &perception,
        &pipeline,
        &BagSettings::default(),
    )
    .unwrap();
    assert_eq!(
        m.mount_source.to_string(),
        "/tf_static (base_link -> plate -> laser)"
    );
    let d = max_diff(&m.outcome, &truth);
    assert!(d < 1e-3, "{d}");

    // The same mount given as settings (olivar map --lidar-mount 0,0,34.38,upside-down).
    let no_tf = BagSettings {
        use_tf_static: false,
        ..BagSettings::default()
    };
    let mut given = perception.clone();
    given.mount = mount;
    let g = map_bag(&path, &corners, &given, &pipeline, &no_tf).unwrap();
    assert_eq!(g.mount_source, MountSource::Settings);
    assert!(max_diff(&g.outcome, &m.outcome) < 1e-9);

    // Ignoring the mount, the rows are mirrored and turned: no usable map.
    match map_bag(&path, &corners, &perception, &pipeline, &no_tf) {
        Err(_) => {}
        Ok(w) => {
            let d = max_diff(&w.outcome, &truth);
            assert!(d > 0.05, "an ignored mount still mapped within {d} m");
        }
    }

    // A scan frame with no transform: mapped as if in the body frame, with a warning.
    let bare = dir.join("bare.mcap");
    std::fs::write(&bare, hand_bag(&run, "laser", Mount::default(), &[])).unwrap();
    let b = map_bag(
        &bare,
        &corners,
        &perception,
        &pipeline,
        &BagSettings::default(),
    )
    .unwrap();
    assert!(
        b.warnings.iter().any(|w| w.contains("frame \"laser\"")
            && w.contains("no transform from \"base_link\"")
            && w.contains("--lidar-mount")),
        "{:?}",
        b.warnings
    );
    assert!(max_diff(&b.outcome, &truth) < 1e-3);

    // A tilted scanner is refused, naming the chain.
    let p = (PI / 12.0).sin_cos();
    let tilted = [Tf {
        parent: "base_link",
        child: "laser",
        t: [0.2, 0.0, 0.5],
        q: [0.0, p.0, 0.0, p.1],
    }];
    let tpath = dir.join("tilted.mcap");
    std::fs::write(&tpath, hand_bag(&run, "laser", Mount::default(), &tilted)).unwrap();
    let e = map_bag(
        &tpath,
        &corners,
        &perception,
        &pipeline,
        &BagSettings::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("/tf_static") && e.contains("base_link -> laser") && e.contains("tilted 30.0"),
        "{e}"
    );
}

/// (first scan, phase) of every run of equal phases.
fn runs(phases: &[NavPhase]) -> Vec<(usize, NavPhase)> {
    let mut out: Vec<(usize, NavPhase)> = Vec::new();
    for (k, p) in phases.iter().enumerate() {
        if out.last().is_none_or(|l| l.1 != *p) {
            out.push((k, *p));
        }
    }
    out
}

/// Asserts `found` has the same runs of phases as `truth`, each starting within one scan.
pub(crate) fn assert_same_passes(found: &[NavPhase], truth: &[NavPhase], what: &str) {
    let (f, t) = (runs(found), runs(truth));
    let fp: Vec<NavPhase> = f.iter().map(|x| x.1).collect();
    let tp: Vec<NavPhase> = t.iter().map(|x| x.1).collect();
    assert_eq!(fp, tp, "{what}: phase sequence");
    for (a, b) in f.iter().zip(&t) {
        assert!(
            a.0.abs_diff(b.0) <= 1,
            "{what}: boundary at scan {} instead of {} ({:?})",
            a.0,
            b.0,
            b.1
        );
    }
}

fn pose2(p: &Pose) -> PlanarPose2 {
    PlanarPose2 {
        x_m: p.x_m,
        y_m: p.y_m,
        heading_rad: p.heading_rad,
    }
}

/// A recorded run rebuilt scan by scan: records, odometry and the true phases.
struct Edited {
    records: Vec<LogRecord>,
    odometry: Vec<PlanarPose2>,
}

impl Edited {
    fn push(&mut self, r: &LogRecord, o: PlanarPose2, phase: NavPhase) {
        let mut r = r.clone();
        // Stamps follow the new order at the scanner's 10 Hz.
        r.scan.stamp_s = 0.1 * self.records.len() as f64;
        r.phase = phase;
        self.records.push(r);
        self.odometry.push(o);
    }

    fn truth(&self) -> Vec<NavPhase> {
        self.records.iter().map(|r| r.phase).collect()
    }

    /// Segment from the odometry; map with those phases and with the true ones.
    fn check(&self, grove: &olivar::grove::Grove, what: &str) {
        let spacing = perception_of(grove).row_spacing_m;
        let s = SegmentSettings::new(grove.rows - 1, spacing);
        let found = segment(&self.odometry, &s).unwrap();
        assert_same_passes(&found, &self.truth(), what);
        let relabelled: Vec<LogRecord> = self
            .records
            .iter()
            .zip(&found)
            .map(|(r, p)| LogRecord {
                scan: r.scan.clone(),
                phase: *p,
            })
            .collect();
        let (corners, perception, pipeline) = (corners_of(grove), perception_of(grove), fast());
        let a = map_log(&relabelled, &corners, &perception, &pipeline).unwrap();
        let b = map_log(&self.records, &corners, &perception, &pipeline).unwrap();
        let d = max_diff(&a, &b);
        assert!(d < 1e-3, "{what}: maps differ by {d} m");
    }
}

/// The robot stops for 3 s in corridor 1, backs up 1.5 m and drives on: the recorded scans
/// replayed at their poses (a reversing robot sees what it saw there), the odometry with it.
#[test]
fn a_run_that_pauses_and_reverses_briefly_keeps_its_passes() {
    let (grove, run) = small_run(4, 10, 3);
    let mut e = Edited {
        records: Vec::new(),
        odometry: Vec::new(),
    };
    let first = run
        .records
        .iter()
        .position(|r| matches!(r.phase, NavPhase::Corridor { index: 1, .. }))
        .unwrap();
    let k = first + 80;
    for (j, (r, o)) in run.records.iter().zip(&run.odometry).enumerate() {
        e.push(r, pose2(o), r.phase);
        if j == k {
            for _ in 0..30 {
                e.push(r, pose2(o), r.phase);
            }
            for b in (k - 15..k).rev().chain(k - 14..=k) {
                e.push(&run.records[b], pose2(&run.odometry[b]), r.phase);
            }
        }
    }
    e.check(&grove, "pause and reversal");
}

/// Corridors 0, 3, 2, 1, 4 of a 6-row grove: corridors 1 and 2 are skipped and driven later,
/// each in the direction the simulator drove it, with headland transits between them.
#[test]
fn a_run_that_skips_corridors_and_comes_back_finds_their_indices() {
    let (grove, run) = small_run(6, 8, 4);
    // The simulator's passes: scans of each corridor phase.
    let pass = |c: usize| -> Vec<usize> {
        (0..run.records.len())
            .filter(
                |&j| matches!(run.records[j].phase, NavPhase::Corridor { index, .. } if index == c),
            )
            .collect()
    };
    let template = {
        let mut s = run.records[0].clone();
        let max = s.scan.range_max_m;
        s.scan.ranges_m.iter_mut().for_each(|r| *r = max);
        s
    };
    let mut e = Edited {
        records: Vec::new(),
        odometry: Vec::new(),
    };
    let order = [0, 3, 2, 1, 4];
    for (n, &c) in order.iter().enumerate() {
        let scans = pass(c);
        if n > 0 {
            // A headland transit (a cubic Hermite curve) from the last pose to this pass's
            // first, its scans seeing nothing (an open headland).
            let a = *e.odometry.last().unwrap();
            let b = pose2(&run.odometry[scans[0]]);
            let d = (b.x_m - a.x_m).hypot(b.y_m - a.y_m);
            let k = 1.2 * d.max(6.0);
            let (ta, tb) = (
                [k * a.heading_rad.cos(), k * a.heading_rad.sin()],
                [k * b.heading_rad.cos(), k * b.heading_rad.sin()],
            );
            let steps = (1.6 * d.max(6.0) / 0.1) as usize;
            let phase = NavPhase::Turn {
                from: order[n - 1],
                to: c,
            };
            for i in 1..steps {
                let t = i as f64 / steps as f64;
                let (h00, h10, h01, h11) = (
                    2.0 * t * t * t - 3.0 * t * t + 1.0,
                    t * t * t - 2.0 * t * t + t,
                    -2.0 * t * t * t + 3.0 * t * t,
                    t * t * t - t * t,
                );
                let (d00, d10, d01, d11) = (
                    6.0 * t * t - 6.0 * t,
                    3.0 * t * t - 4.0 * t + 1.0,
                    -6.0 * t * t + 6.0 * t,
                    3.0 * t * t - 2.0 * t,
                );
                let x = h00 * a.x_m + h10 * ta[0] + h01 * b.x_m + h11 * tb[0];
                let y = h00 * a.y_m + h10 * ta[1] + h01 * b.y_m + h11 * tb[1];
                let dx = d00 * a.x_m + d10 * ta[0] + d01 * b.x_m + d11 * tb[0];
                let dy = d00 * a.y_m + d10 * ta[1] + d01 * b.y_m + d11 * tb[1];
                e.push(
                    &template,
                    PlanarPose2 {
                        x_m: x,
                        y_m: y,
                        heading_rad: dy.atan2(dx),
                    },
                    phase,
                );
            }
        }
        for &j in &scans {
            e.push(
                &run.records[j],
                pose2(&run.odometry[j]),
                run.records[j].phase,
            );
        }
    }
    e.check(&grove, "skipped corridors");
}

fn olivar(args: &[&str], paths: &[&Path]) -> std::process::Output {
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_olivar"));
    cmd.args(args);
    for p in paths {
        cmd.arg(p);
    }
    cmd.output().unwrap()
}

fn text(o: &std::process::Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// `olivar simulate --no-phases` writes a log and a bag like a robot's; `olivar map` segments
/// both, from `--odometry` and from `/odom`.
#[test]
fn robot_logs_without_phases_are_mapped_from_the_cli() {
    use olivar::sim::{GrovePreset, generate_grove};
    let dir = Dir::new("cli");
    let mut spec = GrovePreset::PaperRegular.spec();
    spec.rows = 4;
    spec.trees_per_row = 8;
    let grove = generate_grove(&spec, 2).unwrap();
    let grove_path = dir.join("grove.json");
    std::fs::write(&grove_path, serde_json::to_string(&grove).unwrap()).unwrap();
    let c = grove.corners().unwrap();
    let corners = serde_json::json!({
        "crs": "local", "rows": 4, "trees_per_row": 8,
        "first_row_start": c.first_row_start, "first_row_end": c.first_row_end,
        "last_row_start": c.last_row_start, "last_row_end": c.last_row_end,
    });
    let cpath = dir.join("corners.json");
    std::fs::write(&cpath, corners.to_string()).unwrap();
    let (jsonl, mcap) = (dir.join("jsonl"), dir.join("mcap"));
    for (out, format) in [(&jsonl, "jsonl"), (&mcap, "mcap")] {
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_olivar"));
        cmd.args(["simulate", "--no-phases", "--seed", "2", "--format", format])
            .arg("--grove")
            .arg(&grove_path)
            .arg("--out-dir")
            .arg(out);
        let o = cmd.output().unwrap();
        assert!(o.status.success(), "{}", text(&o));
    }
    let log = jsonl.join("scans.jsonl");
    assert!(!std::fs::read_to_string(&log).unwrap().contains("phase"));

    let o = olivar(
        &["map", "--no-files", "--corners"],
        &[&cpath, Path::new("--log"), &log],
    );
    assert!(!o.status.success());
    assert!(text(&o).contains("--odometry FILE"), "{}", text(&o));

    let odom = jsonl.join("odometry.jsonl");
    let o = olivar(
        &["map", "--no-files", "--corners"],
        &[
            &cpath,
            Path::new("--log"),
            &log,
            Path::new("--odometry"),
            &odom,
        ],
    );
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("phases from the segmentation"),
        "{}",
        text(&o)
    );

    let bag = mcap.join("run.mcap");
    let o = olivar(
        &["map", "--no-files", "--lidar-mount", "0.2,0,0", "--corners"],
        &[&cpath, Path::new("--bag"), &bag],
    );
    assert!(o.status.success(), "{}", text(&o));
    let t = text(&o);
    assert!(
        t.contains("phases from the segmentation")
            && t.contains("LiDAR mount from settings: 0.200 m forward, 0.000 m left, yaw 0.00 deg"),
        "{t}"
    );

    let o = olivar(
        &["map", "--no-files", "--lidar-mount", "0.2,0", "--corners"],
        &[&cpath, Path::new("--bag"), &bag],
    );
    assert!(!o.status.success());
    assert!(text(&o).contains("expected X,Y,YAW_DEG"), "{}", text(&o));
    let o = olivar(&["map", "--no-files", "--lidar-mount", "0,0,0"], &[]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("--lidar-mount applies to a recorded run"),
        "{}",
        text(&o)
    );
}
