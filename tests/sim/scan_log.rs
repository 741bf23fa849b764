#![allow(clippy::unwrap_used, missing_docs)]
//! Scan logs round-trip, and bad lines are reported by line number.

use olivar::io::scan_log::{Error, read_scan_log, write_scan_log};
use olivar::perception::{LaserScan, LogRecord, NavPhase};

fn record(stamp_s: f64, ranges: Vec<f64>, phase: NavPhase) -> LogRecord {
    LogRecord {
        scan: LaserScan {
            stamp_s,
            angle_min_rad: -1.5,
            angle_increment_rad: 1.0,
            range_min_m: 0.0,
            range_max_m: 30.0,
            ranges_m: ranges,
        },
        phase,
    }
}

fn log() -> Vec<LogRecord> {
    vec![
        record(
            0.0,
            vec![1.25, 30.0, 3.5, 4.0],
            NavPhase::Corridor {
                index: 0,
                reversed: false,
            },
        ),
        record(
            0.1,
            vec![2.0, 2.5, 30.0, 30.0],
            NavPhase::Turn { from: 0, to: 1 },
        ),
    ]
}

fn text() -> String {
    String::from_utf8(write_scan_log(Vec::new(), &log(), "test").unwrap()).unwrap()
}

#[test]
fn a_log_round_trips() {
    let (header, records) = read_scan_log(text().as_bytes()).unwrap();
    assert_eq!(header.beams, 4);
    assert_eq!(records, log());
}

#[test]
fn null_ranges_read_as_no_echo() {
    let t = text().replace("[2.0,2.5,30.0,30.0]", "[2.0,2.5,null,30.0]");
    let (_, records) = read_scan_log(t.as_bytes()).unwrap();
    assert_eq!(records[1].scan.ranges_m[2], 30.0);
}

#[test]
fn a_truncated_last_line_names_the_line() {
    let t = text();
    let cut = &t[..t.len() - 20];
    match read_scan_log(cut.as_bytes()) {
        Err(Error::Truncated { line, .. }) => assert_eq!(line, 3),
        other => panic!("{other:?}"),
    }
}

#[test]
fn nan_ranges_name_the_line_and_beam() {
    let t = text().replace("[2.0,2.5,30.0,30.0]", "[2.0,NaN,30.0,30.0]");
    let e = read_scan_log(t.as_bytes()).unwrap_err();
    assert!(
        matches!(
            e,
            Error::BadRange {
                line: 3,
                beam: 1,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("line 3"));
    let t = text().replace("[1.25,30.0,3.5,4.0]", "[1.25,30.0,-3.5,4.0]");
    let e = read_scan_log(t.as_bytes()).unwrap_err();
    assert!(
        matches!(
            e,
            Error::BadRange {
                line: 2,
                beam: 2,
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn wrong_beam_counts_are_errors() {
    let t = text().replace("[2.0,2.5,30.0,30.0]", "[2.0,2.5,30.0]");
    let e = read_scan_log(t.as_bytes()).unwrap_err();
    assert!(
        matches!(
            e,
            Error::BeamCount {
                line: 3,
                expected: 4,
                found: 3
            }
        ),
        "{e}"
    );
}

#[test]
fn malformed_lines_and_headers_are_errors() {
    let t = text().replace("\"phase\":{\"Turn\"", "\"phase\":{\"Spin\"");
    let e = read_scan_log(t.as_bytes()).unwrap_err();
    assert!(matches!(e, Error::Malformed { line: 3, .. }), "{e}");
    let t = text().replace("olivar-scan-log", "other-log");
    assert!(matches!(
        read_scan_log(t.as_bytes()).unwrap_err(),
        Error::Header { .. }
    ));
    assert!(matches!(read_scan_log(&b""[..]).unwrap_err(), Error::Empty));
    let t = text().replace("\"stamp_s\":0.1", "\"stamp_s\":-0.1");
    assert!(matches!(
        read_scan_log(t.as_bytes()).unwrap_err(),
        Error::Stamp { line: 3, .. }
    ));
}
