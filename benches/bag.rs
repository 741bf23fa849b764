#![allow(clippy::unwrap_used, missing_docs)]
//! Reading and segmenting a 100 x 100 grove's bag (about 400 000 scans of 181 beams).
//!
//! The bag is written once by olivar's writer from a synthetic serpentine run (straight
//! corridors 6 m apart, 396 m long at 0.1 m per scan, half-circle turns; constant scans): reading and
//! segmenting cost the same whatever the scans show. Peak memory (VmHWM) is printed after
//! the group.

use criterion::{Criterion, criterion_group, criterion_main};
use olivar::io::bag::{
    BagSettings, BagWriter, BagWriterSettings, PlanarPose, ScanStream, read_info,
};
use olivar::perception::{LaserScan, LogRecord, NavPhase, PlanarPose2, SegmentSettings, segment};
use std::f64::consts::PI;

const CORRIDORS: usize = 99;
const SPACING: f64 = 6.0;

fn write_bag(path: &std::path::Path) -> usize {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = BagWriter::new(
        file,
        BagWriterSettings {
            phases: false,
            ..BagWriterSettings::default()
        },
    )
    .unwrap();
    let mut scan = LaserScan {
        stamp_s: 0.0,
        angle_min_rad: -PI / 2.0,
        angle_increment_rad: PI / 180.0,
        range_min_m: 0.0,
        range_max_m: 32.767,
        ranges_m: (0..181).map(|k| 3.0 + (k % 7) as f64 * 0.5).collect(),
    };
    let mut n = 0usize;
    let mut put = |x: f64, y: f64, h: f64| {
        let t = n as f64 * 0.1;
        scan.stamp_s = t;
        let rec = LogRecord {
            scan: scan.clone(),
            phase: NavPhase::Turn { from: 0, to: 0 },
        };
        let p = PlanarPose {
            stamp_s: t,
            x_m: x,
            y_m: y,
            heading_rad: h,
        };
        w.write(&rec, p, p).unwrap();
        n += 1;
    };
    for j in 0..CORRIDORS {
        let y = -(j as f64) * SPACING;
        let fwd = j % 2 == 0;
        for k in 0..3960 {
            let s = 0.1 * k as f64;
            put(
                if fwd { s } else { 396.0 - s },
                y,
                if fwd { 0.0 } else { PI },
            );
        }
        if j + 1 < CORRIDORS {
            let r = SPACING / 2.0;
            let (cx, h0) = if fwd { (396.0, 0.0) } else { (0.0, PI) };
            let cy = y - r;
            let steps = (PI * r / 0.1).round() as usize;
            for k in 0..steps {
                let h: f64 = h0 - PI * k as f64 / steps as f64;
                put(cx - r * h.sin(), cy + r * h.cos(), h);
            }
        }
    }
    w.finish().unwrap();
    n
}

fn peak_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

fn bench(c: &mut Criterion) {
    let path = std::env::temp_dir().join(format!("olivar-bench-{}.mcap", std::process::id()));
    let n = write_bag(&path);
    let size = std::fs::metadata(&path).unwrap().len();
    eprintln!(
        "bag: {n} scans, {:.0} MiB, peak memory after writing {:?} MiB",
        size as f64 / 1048576.0,
        peak_mib()
    );
    let mut g = c.benchmark_group("bag");
    g.sample_size(10);
    g.bench_function("read_and_segment_100x100", |b| {
        b.iter(|| {
            let settings = BagSettings::default();
            let info = read_info(&path, &settings).unwrap();
            let sel = info.select(&settings).unwrap();
            let odom = info.topic(sel.odom.as_deref().unwrap()).unwrap();
            let scans = info.topic(&sel.scan).unwrap();
            let poses: Vec<PlanarPose2> = scans
                .scan_stamps_s
                .iter()
                .map(|&t| {
                    let o = odom.odometry_at(t).unwrap();
                    PlanarPose2 {
                        x_m: o.x_m,
                        y_m: o.y_m,
                        heading_rad: o.heading_rad,
                    }
                })
                .collect();
            let phases = segment(&poses, &SegmentSettings::new(CORRIDORS, SPACING)).unwrap();
            let mut beams = 0usize;
            for s in ScanStream::open(&path, &sel, &settings).unwrap() {
                beams += s.unwrap().scan.ranges_m.len();
            }
            assert_eq!(phases.len(), n);
            assert!(
                matches!(phases[n - 1], NavPhase::Corridor { index, .. } if index == CORRIDORS - 1)
            );
            beams
        })
    });
    g.finish();
    match peak_mib() {
        Some(mib) => eprintln!("peak memory (VmHWM) after reading and segmenting: {mib:.1} MiB"),
        None => eprintln!("peak memory (VmHWM): not available (no /proc/self/status)"),
    }
    std::fs::remove_file(&path).ok();
}

criterion_group!(benches, bench);
criterion_main!(benches);
