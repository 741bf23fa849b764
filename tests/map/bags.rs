#![allow(clippy::unwrap_used, missing_docs)]
//! ROS 2 bags: olivar's writer and reader, a bag laid out by hand (an independent MCAP writer
//! with CDR bytes written from the message definitions), and bad bags.

use olivar::grove::{Grove, Method};
use olivar::io::Corners;
use olivar::io::bag::{
    BagScan, BagSettings, BagWriter, BagWriterSettings, Error, LASER_SCAN, ODOMETRY, PlanarPose,
    ScanStream, read_info,
};
use olivar::perception::{LogRecord, PerceptionSettings};
use olivar::pipeline::{self, MapOutcome, map_bag, map_log};
use olivar::sim::{self, GrovePreset, Pose, SimRun, SimSettings, generate_grove};
use std::path::PathBuf;

fn temp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("olivar-bag-{}-{name}", std::process::id()))
}

fn planar(p: Pose) -> PlanarPose {
    PlanarPose {
        stamp_s: p.stamp_s,
        x_m: p.x_m,
        y_m: p.y_m,
        heading_rad: p.heading_rad,
    }
}

pub fn write_bag(run: &SimRun, path: &std::path::Path, settings: BagWriterSettings) {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = BagWriter::new(file, settings).unwrap();
    for ((r, t), o) in run.records.iter().zip(&run.truth_poses).zip(&run.odometry) {
        w.write(r, planar(*t), planar(*o)).unwrap();
    }
    w.finish().unwrap();
}

pub fn small_run(rows: usize, trees: usize, seed: u64) -> (Grove, SimRun) {
    let mut spec = GrovePreset::PaperRegular.spec();
    spec.rows = rows;
    spec.trees_per_row = trees;
    let grove = generate_grove(&spec, seed).unwrap();
    let run = sim::simulate(&grove, &SimSettings::default(), seed).unwrap();
    (grove, run)
}

pub fn corners_of(grove: &Grove) -> Corners {
    Corners {
        rows: grove.rows,
        trees_per_row: grove.trees_per_row,
        trees: grove.corners().unwrap(),
        frame: None,
    }
}

pub fn perception_of(grove: &Grove) -> PerceptionSettings {
    let (row, tree, radius) = sim::nominal_layout(grove);
    PerceptionSettings::for_layout(row, tree, radius)
}

pub fn fast() -> pipeline::Settings {
    let mut s = pipeline::Settings::default();
    s.adjust.method = Method::Global;
    s.adjust.covariances = false;
    s
}

/// The largest distance between the same tree in two maps, metres.
pub fn max_diff(a: &MapOutcome, b: &MapOutcome) -> f64 {
    let (a, b) = (&a.best().unwrap().map, &b.best().unwrap().map);
    assert_eq!(a.trees.len(), b.trees.len());
    a.trees
        .iter()
        .zip(&b.trees)
        .map(|(s, t)| (s.pos[0] - t.pos[0]).hypot(s.pos[1] - t.pos[1]))
        .fold(0.0, f64::max)
}

/// The record as a bag stores it: every float32 field of LaserScan rounded, no echo at the
/// (rounded) range_max.
fn as_float32(r: &LogRecord) -> LogRecord {
    let mut r = r.clone();
    let s = &mut r.scan;
    let f = |x: f64| f64::from(x as f32);
    let max = s.range_max_m;
    s.ranges_m = s
        .ranges_m
        .iter()
        .map(|&x| {
            if x.is_finite() && x < max {
                f(x)
            } else {
                f(max)
            }
        })
        .collect();
    s.angle_min_rad = f(s.angle_min_rad);
    s.angle_increment_rad = f(s.angle_increment_rad);
    s.range_min_m = f(s.range_min_m);
    s.range_max_m = f(max);
    let ns = (s.stamp_s * 1e9).round() as i64;
    s.stamp_s = (ns / 1_000_000_000) as i32 as f64 + (ns % 1_000_000_000) as u32 as f64 * 1e-9;
    r
}

#[test]
fn a_simulated_bag_maps_like_its_scan_log() {
    let (grove, run) = small_run(4, 10, 5);
    let path = temp("roundtrip.mcap");
    write_bag(&run, &path, BagWriterSettings::default());
    let info = read_info(&path, &BagSettings::default()).unwrap();
    assert!(info.stopped.is_none());
    let n = run.records.len();
    let scan = info.topic("/scan").unwrap();
    assert_eq!((scan.msg_type.as_str(), scan.count), (LASER_SCAN, n));
    assert_eq!(scan.beams, Some((181, 181)));
    for t in ["/odom", "/ground_truth"] {
        let t = info.topic(t).unwrap();
        assert_eq!((t.msg_type.as_str(), t.count), (ODOMETRY, n));
        assert_eq!(t.odometry.len(), n);
    }
    // Odometry comes back as written (position exactly, heading through the quaternion).
    let odom = &info.topic("/odom").unwrap().odometry;
    for (a, b) in odom.iter().zip(&run.odometry) {
        assert_eq!((a.x_m, a.y_m), (b.x_m, b.y_m));
        let dh = a.heading_rad - b.heading_rad;
        assert!(dh.sin().abs() < 1e-12 && dh.cos() > 0.0);
    }
    let sel = info.select(&BagSettings::default()).unwrap();
    assert_eq!(sel.scan, "/scan");
    assert_eq!(sel.odom.as_deref(), Some("/odom"));
    assert!(sel.odometry_gap.is_none());
    let scans: Vec<BagScan> = ScanStream::open(&path, &sel, &BagSettings::default())
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(scans.len(), n);
    for (s, r) in scans.iter().zip(&run.records) {
        assert_eq!(s.phase, Some(r.phase));
        assert_eq!(s.scan, as_float32(r).scan);
    }

    let (corners, perception, settings) = (corners_of(&grove), perception_of(&grove), fast());
    let from_bag = map_bag(
        &path,
        &corners,
        &perception,
        &settings,
        &BagSettings::default(),
    )
    .unwrap();
    assert_eq!(from_bag.scans, n);
    let rounded: Vec<LogRecord> = run.records.iter().map(as_float32).collect();
    let from_log32 = map_log(&rounded, &corners, &perception, &settings).unwrap();
    let from_log = map_log(&run.records, &corners, &perception, &settings).unwrap();
    // The same scans give the same map; float32 ranges move it by far less than a millimetre.
    assert!(max_diff(&from_bag.outcome, &from_log32) < 1e-9);
    let d = max_diff(&from_bag.outcome, &from_log);
    assert!(d < 1e-3, "{d}");
    std::fs::remove_file(&path).ok();
}

/// An MCAP file written record by record from the specification, with CDR bodies laid out by
/// hand from the message definitions (not by olivar's writer, mcap's writer or cdr-encoding).
pub mod hand {
    const MAGIC: &[u8] = &[0x89, b'M', b'C', b'A', b'P', 0x30, b'\r', b'\n'];

    pub struct Mcap(pub Vec<u8>);

    fn s(out: &mut Vec<u8>, text: &str) {
        out.extend((text.len() as u32).to_le_bytes());
        out.extend(text.as_bytes());
    }

    impl Mcap {
        pub fn new() -> Self {
            let mut m = Mcap(MAGIC.to_vec());
            let mut b = Vec::new();
            s(&mut b, "ros2");
            s(&mut b, "hand-written");
            m.record(0x01, &b);
            m
        }

        fn record(&mut self, op: u8, body: &[u8]) {
            self.0.push(op);
            self.0.extend((body.len() as u64).to_le_bytes());
            self.0.extend(body);
        }

        pub fn schema(&mut self, id: u16, name: &str) {
            let mut b = id.to_le_bytes().to_vec();
            s(&mut b, name);
            s(&mut b, "ros2msg");
            s(&mut b, "");
            self.record(0x03, &b);
        }

        pub fn channel(&mut self, id: u16, schema: u16, topic: &str) {
            let mut b = id.to_le_bytes().to_vec();
            b.extend(schema.to_le_bytes());
            s(&mut b, topic);
            s(&mut b, "cdr");
            b.extend(0u32.to_le_bytes()); // empty metadata map
            self.record(0x04, &b);
        }

        pub fn message(&mut self, channel: u16, seq: u32, log_ns: u64, data: &[u8]) {
            let mut b = channel.to_le_bytes().to_vec();
            b.extend(seq.to_le_bytes());
            b.extend(log_ns.to_le_bytes());
            b.extend(log_ns.to_le_bytes());
            b.extend(data);
            self.record(0x05, &b);
        }

        pub fn finish(mut self) -> Vec<u8> {
            self.record(0x0F, &0u32.to_le_bytes()); // data end, no CRC
            let mut f = 0u64.to_le_bytes().to_vec(); // no summary
            f.extend(0u64.to_le_bytes());
            f.extend(0u32.to_le_bytes());
            self.record(0x02, &f);
            self.0.extend(MAGIC);
            self.0
        }
    }

    /// A CDR body; alignment is counted from the end of the encapsulation header.
    pub struct Cdr(Vec<u8>);

    impl Cdr {
        pub fn new() -> Self {
            Cdr(Vec::new())
        }
        fn align(&mut self, n: usize) {
            while !self.0.len().is_multiple_of(n) {
                self.0.push(0);
            }
        }
        pub fn u32(&mut self, v: u32) {
            self.align(4);
            self.0.extend(v.to_le_bytes());
        }
        pub fn i32(&mut self, v: i32) {
            self.align(4);
            self.0.extend(v.to_le_bytes());
        }
        pub fn f32(&mut self, v: f32) {
            self.align(4);
            self.0.extend(v.to_le_bytes());
        }
        pub fn f64(&mut self, v: f64) {
            self.align(8);
            self.0.extend(v.to_le_bytes());
        }
        pub fn string(&mut self, v: &str) {
            self.u32(v.len() as u32 + 1);
            self.0.extend(v.as_bytes());
            self.0.push(0);
        }
        pub fn header(&mut self, sec: i32, nanosec: u32, frame: &str) {
            self.i32(sec);
            self.u32(nanosec);
            self.string(frame);
        }
        pub fn finish(self) -> Vec<u8> {
            let mut out = vec![0, 1, 0, 0]; // CDR_LE
            out.extend(self.0);
            out
        }
    }

    /// sensor_msgs/msg/LaserScan.
    pub fn scan(sec: i32, nanosec: u32, angle_min: f32, inc: f32, ranges: &[f32]) -> Vec<u8> {
        let mut c = Cdr::new();
        c.header(sec, nanosec, "laser");
        c.f32(angle_min);
        c.f32(angle_min + inc * (ranges.len() as f32 - 1.0));
        c.f32(inc);
        c.f32(0.0); // time_increment
        c.f32(0.1); // scan_time
        c.f32(0.05); // range_min
        c.f32(30.0); // range_max
        c.u32(ranges.len() as u32);
        for &r in ranges {
            c.f32(r);
        }
        c.u32(1); // one intensity
        c.f32(7.0);
        c.finish()
    }

    /// nav_msgs/msg/Odometry at (x, y) with heading `yaw`.
    pub fn odom(sec: i32, nanosec: u32, x: f64, y: f64, yaw: f64) -> Vec<u8> {
        let mut c = Cdr::new();
        c.header(sec, nanosec, "odom");
        c.string("base_link");
        for v in [x, y, 0.0, 0.0, 0.0, (0.5 * yaw).sin(), (0.5 * yaw).cos()] {
            c.f64(v);
        }
        for k in 0..36 {
            c.f64(if k % 7 == 0 { 0.01 } else { 0.0 });
        }
        for v in [0.5, 0.0, 0.0, 0.0, 0.0, 0.1] {
            c.f64(v);
        }
        for _ in 0..36 {
            c.f64(0.0);
        }
        c.finish()
    }

    /// A bag with `n` scans on channel 1 (`/scan`) and odometry on channel 2 (`/odom`).
    pub fn bag(n: usize) -> Mcap {
        let mut m = Mcap::new();
        m.schema(1, "sensor_msgs/msg/LaserScan");
        m.schema(2, "nav_msgs/msg/Odometry");
        m.channel(1, 1, "/scan");
        m.channel(2, 2, "/odom");
        for k in 0..n {
            let ns = 100_000_000 * k as u64;
            let (sec, nano) = ((ns / 1_000_000_000) as i32, (ns % 1_000_000_000) as u32);
            m.message(
                2,
                k as u32,
                5_000_000_000 + ns,
                &odom(sec, nano, 0.1 * k as f64, 2.0, 0.3),
            );
            let r = [1.0, f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 2.5];
            m.message(
                1,
                k as u32,
                5_000_000_000 + ns,
                &scan(sec, nano, -1.0, 0.5, &r),
            );
        }
        m
    }
}

fn write(name: &str, bytes: &[u8]) -> PathBuf {
    let p = temp(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

#[test]
fn a_hand_written_bag_is_read_field_by_field() {
    let path = write("hand.mcap", &hand::bag(12).finish());
    let info = read_info(&path, &BagSettings::default()).unwrap();
    assert!(info.stopped.is_none());
    assert_eq!(info.messages, 24);
    let scan = info.topic("/scan").unwrap();
    assert_eq!((scan.msg_type.as_str(), scan.count), (LASER_SCAN, 12));
    assert_eq!(scan.beams, Some((5, 5)));
    let (a, b) = scan.stamps_s.unwrap();
    assert!((a - 0.0).abs() < 1e-12 && (b - 1.1).abs() < 1e-9);
    assert!((scan.first_log_s - 5.0).abs() < 1e-9);
    let odom = &info.topic("/odom").unwrap().odometry;
    assert_eq!(odom.len(), 12);
    assert!((odom[3].x_m - 0.3).abs() < 1e-12 && odom[3].y_m == 2.0);
    assert!((odom[3].heading_rad - 0.3).abs() < 1e-12);
    assert!((odom[3].stamp_s - 0.3).abs() < 1e-9);
    let sel = info.select(&BagSettings::default()).unwrap();
    assert_eq!(
        (sel.scan.as_str(), sel.odom.as_deref()),
        ("/scan", Some("/odom"))
    );
    assert!(sel.phase.is_none());
    let scans: Vec<BagScan> = ScanStream::open(&path, &sel, &BagSettings::default())
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(scans.len(), 12);
    let s = &scans[7].scan;
    assert_eq!(scans[7].index, 7);
    assert!((s.stamp_s - 0.7).abs() < 1e-9);
    assert_eq!((s.angle_min_rad, s.angle_increment_rad), (-1.0, 0.5));
    assert_eq!((s.range_min_m, s.range_max_m), (f64::from(0.05f32), 30.0));
    // NaN, +inf and -inf (REP 117) are no echo: range_max.
    assert_eq!(s.ranges_m, vec![1.0, 30.0, 30.0, 30.0, 2.5]);
    assert!(scans.iter().all(|s| s.phase.is_none()));
    std::fs::remove_file(&path).ok();
}

#[test]
fn a_file_that_is_not_mcap_is_refused() {
    let path = write("not.mcap", b"{\"format\":\"olivar-scan-log\"}\n");
    let e = read_info(&path, &BagSettings::default()).unwrap_err();
    assert!(matches!(e, Error::NotMcap { .. }), "{e}");
    assert!(e.to_string().contains("not a readable MCAP file"), "{e}");
    std::fs::remove_file(&path).ok();
}

#[test]
fn a_truncated_bag_keeps_the_complete_messages_and_says_where_it_stopped() {
    let full = hand::bag(10).finish();
    // Cut in the middle of the 16th message (the 8th scan).
    let mut cut = hand::bag(10).0;
    let mut offsets = Vec::new();
    let mut p = 8;
    while p < cut.len() {
        if cut[p] == 0x05 {
            offsets.push(p);
        }
        let len = u64::from_le_bytes(cut[p + 1..p + 9].try_into().unwrap()) as usize;
        p += 9 + len;
    }
    cut.truncate(offsets[15] + 20);
    assert!(cut.len() < full.len());
    let path = write("cut.mcap", &cut);
    let info = read_info(&path, &BagSettings::default()).unwrap();
    let stop = info.stopped.as_ref().unwrap();
    assert_eq!(stop.after_messages, 15);
    let text = stop.to_string();
    assert!(
        text.contains("after 15 messages")
            && text.contains("the last is /odom message 7")
            && text.contains("5.700 s"),
        "{text}"
    );
    assert_eq!(info.topic("/scan").unwrap().count, 7);
    let sel = info.select(&BagSettings::default()).unwrap();
    let n = ScanStream::open(&path, &sel, &BagSettings::default())
        .unwrap()
        .collect::<Result<Vec<_>, _>>()
        .unwrap()
        .len();
    assert_eq!(n, 7);
    std::fs::remove_file(&path).ok();
}

#[test]
fn a_corrupted_chunk_is_detected_by_its_crc() {
    let (_, run) = small_run(3, 5, 1);
    let path = temp("corrupt.mcap");
    let short = SimRun {
        records: run.records[..300].to_vec(),
        ..run
    };
    // Small chunks: the damage falls in one of many.
    let settings = BagWriterSettings {
        chunk_bytes: 32 << 10,
        ..BagWriterSettings::default()
    };
    write_bag(&short, &path, settings);
    let whole = read_info(&path, &BagSettings::default()).unwrap();
    assert!(whole.stopped.is_none());
    assert_eq!(whole.messages, 4 * 300);
    let mut bytes = std::fs::read(&path).unwrap();
    // The chunk records (opcode 0x06) of the data section, then a byte flipped in the middle
    // of the middle one (inside its compressed records).
    let mut chunks = Vec::new();
    let mut p = 8;
    while p + 9 <= bytes.len() && bytes[p] != 0x0F {
        let len = u64::from_le_bytes(bytes[p + 1..p + 9].try_into().unwrap()) as usize;
        if bytes[p] == 0x06 {
            chunks.push((p, len));
        }
        p += 9 + len;
    }
    assert!(chunks.len() > 4, "{} chunks", chunks.len());
    let (start, len) = chunks[chunks.len() / 2];
    bytes[start + 9 + len / 2] ^= 0x5a;
    std::fs::write(&path, &bytes).unwrap();
    let info = read_info(&path, &BagSettings::default()).unwrap();
    let stop = info
        .stopped
        .as_ref()
        .expect("a corrupted chunk is reported");
    // The chunks before the damage are kept, whole.
    assert!(
        stop.after_messages > 100 && stop.after_messages < 4 * 300,
        "{stop}"
    );
    let text = stop.to_string();
    assert!(
        text.contains(&format!("after {} messages", stop.after_messages))
            && text.contains("the last is /")
            && text.contains("log time"),
        "{text}"
    );
    // The map's scans are those read before the damage.
    let sel = info.select(&BagSettings::default()).unwrap();
    let n = ScanStream::open(&path, &sel, &BagSettings::default())
        .unwrap()
        .filter_map(Result::ok)
        .count();
    assert_eq!(n, info.topic("/scan").unwrap().count);
    std::fs::remove_file(&path).ok();
}

#[test]
fn bags_without_or_with_two_scan_topics_are_named() {
    let mut m = hand::Mcap::new();
    m.schema(2, "nav_msgs/msg/Odometry");
    m.channel(2, 2, "/odom");
    m.message(2, 0, 1, &hand::odom(0, 0, 0.0, 0.0, 0.0));
    let path = write("noscan.mcap", &m.finish());
    let info = read_info(&path, &BagSettings::default()).unwrap();
    let e = info
        .select(&BagSettings::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("no scan topic") && e.contains("/odom [nav_msgs/msg/Odometry]"),
        "{e}"
    );

    let mut m = hand::bag(3);
    m.channel(3, 1, "/scan_rear");
    m.message(3, 0, 6_000_000_000, &hand::scan(1, 0, -1.0, 0.5, &[1.0; 5]));
    let path = write("twoscans.mcap", &m.finish());
    let info = read_info(&path, &BagSettings::default()).unwrap();
    let e = info
        .select(&BagSettings::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("2 sensor_msgs/msg/LaserScan topics")
            && e.contains("/scan_rear")
            && e.contains("--scan-topic"),
        "{e}"
    );
    let chosen = BagSettings {
        scan_topic: Some("/scan_rear".into()),
        ..BagSettings::default()
    };
    assert_eq!(info.select(&chosen).unwrap().scan, "/scan_rear");
    let wrong = BagSettings {
        scan_topic: Some("/odom".into()),
        ..BagSettings::default()
    };
    let e = info.select(&wrong).unwrap_err().to_string();
    assert!(e.contains("/odom has type"), "{e}");
    std::fs::remove_file(&path).ok();
}

#[test]
fn a_changing_beam_count_and_backward_stamps_name_topic_index_and_time() {
    let mut m = hand::bag(4);
    m.message(
        1,
        4,
        6_000_000_000,
        &hand::scan(2, 500_000_000, -1.0, 0.5, &[1.0; 6]),
    );
    let path = write("beams.mcap", &m.finish());
    let info = read_info(&path, &BagSettings::default()).unwrap();
    let e = info
        .select(&BagSettings::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("/scan message 4") && e.contains("2.500 s") && e.contains("6 beams"),
        "{e}"
    );

    let mut m = hand::bag(4);
    m.message(
        1,
        4,
        6_000_000_000,
        &hand::scan(0, 100_000_000, -1.0, 0.5, &[1.0; 5]),
    );
    let path2 = write("backwards.mcap", &m.finish());
    let info = read_info(&path2, &BagSettings::default()).unwrap();
    let e = info
        .select(&BagSettings::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("/scan message 4") && e.contains("backwards") && e.contains("0.100"),
        "{e}"
    );

    let mut m = hand::bag(2);
    m.message(
        1,
        2,
        6_000_000_000,
        &hand::scan(0, 900_000_000, -1.0, 0.5, &[1.0, -2.0, 1.0, 1.0, 1.0]),
    );
    let path3 = write("negative.mcap", &m.finish());
    let info = read_info(&path3, &BagSettings::default()).unwrap();
    let e = info
        .select(&BagSettings::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("/scan message 2") && e.contains("beam 1 has a negative range"),
        "{e}"
    );
    for p in [path, path2, path3] {
        std::fs::remove_file(&p).ok();
    }
}

#[test]
fn odometry_out_of_time_with_the_scans_is_reported() {
    let mut m = hand::Mcap::new();
    m.schema(1, "sensor_msgs/msg/LaserScan");
    m.schema(2, "nav_msgs/msg/Odometry");
    m.channel(1, 1, "/scan");
    m.channel(2, 2, "/odom");
    for k in 0..5u32 {
        // Odometry stamped on another clock, 1000 s ahead.
        m.message(
            2,
            k,
            u64::from(k) * 100,
            &hand::odom(1000 + k as i32, 0, 0.0, 0.0, 0.0),
        );
        m.message(
            1,
            k,
            u64::from(k) * 100,
            &hand::scan(k as i32, 0, -1.0, 0.5, &[1.0; 5]),
        );
    }
    let path = write("odomtime.mcap", &m.finish());
    let info = read_info(&path, &BagSettings::default()).unwrap();
    let sel = info.select(&BagSettings::default()).unwrap();
    let e = sel.odometry_gap.unwrap().to_string();
    assert!(
        e.contains("/odom covers 1000.000..1004.000 s") && e.contains("0.000..4.000"),
        "{e}"
    );
    std::fs::remove_file(&path).ok();
}

mod segmentation {
    use super::*;
    use crate::robot_logs::assert_same_passes;
    use olivar::perception::{NavPhase, PlanarPose2, SegmentSettings, segment};
    use olivar::pipeline::PhaseSource;

    fn pose(p: &Pose) -> PlanarPose2 {
        PlanarPose2 {
            x_m: p.x_m,
            y_m: p.y_m,
            heading_rad: p.heading_rad,
        }
    }

    /// Every preset, three seeds: the same passes as the simulator's phases (boundaries
    /// within one scan), and the same map within 1 mm.
    #[test]
    fn segmentation_finds_the_simulators_passes_on_every_preset() {
        for preset in GrovePreset::ALL {
            for seed in [1, 2, 3] {
                let mut spec = preset.spec();
                spec.rows = 4;
                spec.trees_per_row = 8;
                let grove = generate_grove(&spec, seed).unwrap();
                let run = sim::simulate(&grove, &SimSettings::default(), seed).unwrap();
                let poses: Vec<PlanarPose2> = run.odometry.iter().map(pose).collect();
                let spacing = perception_of(&grove).row_spacing_m;
                let found = segment(&poses, &SegmentSettings::new(3, spacing)).unwrap();
                let truth: Vec<NavPhase> = run.records.iter().map(|r| r.phase).collect();
                let what = format!("{} seed {seed}", preset.name());
                assert_same_passes(&found, &truth, &what);
                let relabelled: Vec<LogRecord> = run
                    .records
                    .iter()
                    .zip(&found)
                    .map(|(r, p)| LogRecord {
                        scan: r.scan.clone(),
                        phase: *p,
                    })
                    .collect();
                let (corners, perception, pipeline) =
                    (corners_of(&grove), perception_of(&grove), fast());
                let a = map_log(&relabelled, &corners, &perception, &pipeline).unwrap();
                let b = map_log(&run.records, &corners, &perception, &pipeline).unwrap();
                let d = max_diff(&a, &b);
                assert!(d < 1e-3, "{what}: the maps differ by {d} m");
            }
        }
    }

    #[test]
    fn pauses_and_brief_reversals_stay_in_their_pass() {
        let (grove, run) = small_run(4, 10, 3);
        let mut poses: Vec<PlanarPose2> = run.odometry.iter().map(pose).collect();
        let mut truth: Vec<NavPhase> = run.records.iter().map(|r| r.phase).collect();
        // Find the middle of pass 1.
        let first = truth
            .iter()
            .position(|p| matches!(p, NavPhase::Corridor { index: 1, .. }))
            .unwrap();
        let k = first + 60;
        // A 3 s pause, then 1 m back and forward again along the same line.
        let mut extra: Vec<PlanarPose2> = vec![poses[k]; 30];
        extra.extend((0..10).rev().map(|j| poses[k - j]));
        extra.extend((0..10).map(|j| poses[k - 9 + j]));
        let n = extra.len();
        poses.splice(k..k, extra);
        truth.splice(k..k, std::iter::repeat_n(truth[k], n));
        let spacing = perception_of(&grove).row_spacing_m;
        let found = segment(&poses, &SegmentSettings::new(3, spacing)).unwrap();
        assert_same_passes(&found, &truth, "pause and reversal");
    }

    /// Corridors 0, 2, 1, 3 of a 5-row grove 6 m apart: a skipped corridor driven later.
    #[test]
    fn a_skipped_corridor_driven_later_gets_its_index() {
        let mut poses = Vec::new();
        let mut truth = Vec::new();
        use std::f64::consts::PI;
        let straight = |poses: &mut Vec<PlanarPose2>, y: f64, fwd: bool| {
            for k in 0..300 {
                let s = 0.1 * k as f64;
                let x = if fwd { s } else { 30.0 - s };
                poses.push(PlanarPose2 {
                    x_m: x,
                    y_m: y,
                    heading_rad: if fwd { 0.0 } else { PI },
                });
            }
        };
        let corridor = |index, reversed| NavPhase::Corridor { index, reversed };
        // Turns: right-hand semicircles (clockwise) between passes.
        let turn = |poses: &mut Vec<PlanarPose2>,
                    truth: &mut Vec<NavPhase>,
                    centre: [f64; 2],
                    r: f64,
                    h0: f64,
                    ph: NavPhase| {
            let steps = (PI * r / 0.1).round() as usize;
            for k in 0..steps {
                let h = h0 - PI * k as f64 / steps as f64;
                // On a clockwise circle the centre is to the right of the heading.
                poses.push(PlanarPose2 {
                    x_m: centre[0] - r * h.sin(),
                    y_m: centre[1] + r * h.cos(),
                    heading_rad: h,
                });
                truth.push(ph);
            }
        };
        straight(&mut poses, 0.0, true);
        truth.extend(std::iter::repeat_n(corridor(0, false), 300));
        turn(
            &mut poses,
            &mut truth,
            [30.0, -6.0],
            6.0,
            0.0,
            NavPhase::Turn { from: 0, to: 2 },
        );
        straight(&mut poses, -12.0, false);
        truth.extend(std::iter::repeat_n(corridor(2, true), 300));
        turn(
            &mut poses,
            &mut truth,
            [0.0, -9.0],
            3.0,
            PI,
            NavPhase::Turn { from: 2, to: 1 },
        );
        straight(&mut poses, -6.0, true);
        truth.extend(std::iter::repeat_n(corridor(1, false), 300));
        turn(
            &mut poses,
            &mut truth,
            [30.0, -12.0],
            6.0,
            0.0,
            NavPhase::Turn { from: 1, to: 3 },
        );
        straight(&mut poses, -18.0, false);
        truth.extend(std::iter::repeat_n(corridor(3, true), 300));
        assert_eq!(poses.len(), truth.len());
        let found = segment(&poses, &SegmentSettings::new(4, 6.0)).unwrap();
        assert_same_passes(&found, &truth, "skipped corridor");
        // With only 3 corridors, the last pass is outside the grove.
        let e = segment(&poses, &SegmentSettings::new(3, 6.0))
            .unwrap_err()
            .to_string();
        assert!(e.contains("corridor +3") && e.contains("pass 3"), "{e}");
    }

    #[test]
    fn a_bag_without_phases_maps_like_the_simulators_phases() {
        let (grove, run) = small_run(4, 10, 5);
        let path = temp("nophase.mcap");
        let settings = BagWriterSettings {
            phases: false,
            ..BagWriterSettings::default()
        };
        write_bag(&run, &path, settings);
        let (corners, perception, pipeline) = (corners_of(&grove), perception_of(&grove), fast());
        let m = map_bag(
            &path,
            &corners,
            &perception,
            &pipeline,
            &BagSettings::default(),
        )
        .unwrap();
        assert_eq!(m.phases, PhaseSource::Segmentation);
        let from_log = map_log(&run.records, &corners, &perception, &pipeline).unwrap();
        let d = max_diff(&m.outcome, &from_log);
        assert!(d < 1e-3, "{d}");
        std::fs::remove_file(&path).ok();
    }
}
