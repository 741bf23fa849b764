//! Scan logs: a streaming JSON-lines format close to ROS `sensor_msgs/LaserScan`.
//!
//! Line 1 is a header, every further line one record:
//!
//! ```text
//! {"format":"olivar-scan-log","version":1,"beams":181,"source":"olivar simulate"}
//! {"stamp_s":0.0,"angle_min_rad":-1.5707963267948966,"angle_increment_rad":0.017453292519943295,"range_min_m":0.0,"range_max_m":32.767,"ranges_m":[32.767,4.512,...],"phase":{"Corridor":{"index":0,"reversed":false}}}
//! {"stamp_s":0.1,...,"phase":{"Turn":{"from":0,"to":1}}}
//! ```
//!
//! - `beams` fixes the number of ranges of every record.
//! - Ranges are metres; "no echo" is written as `range_max_m` (a value `>= range_max_m`, or
//!   `null`, is read as no echo). NaN, infinities and negative ranges are errors.
//! - `phase` is the robot's own navigation phase (corridor `index` and direction, or a turn
//!   `from` -> `to`). A robot that does not log one leaves it out (on every record): such a
//!   log is read with [`ScanLogReader::next_scan`] or [`read_scans_keeping_complete`] and
//!   segmented from its odometry (`olivar map --log ... --odometry`, see `docs/bags.md`); the
//!   record iterator, which yields [`LogRecord`]s, refuses it.
//! - Blank lines are ignored. Each error names its 1-based line.

use crate::perception::{LaserScan, LogRecord, NavPhase};
use serde::{Deserialize, Serialize};
use std::io::{BufRead, Write};

/// The header's `format` value.
pub const SCAN_LOG_FORMAT: &str = "olivar-scan-log";
/// The format version written and read.
pub const SCAN_LOG_VERSION: u32 = 1;

/// Why a scan log could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Reading or writing failed.
    #[error("scan log I/O error at line {line}: {source}")]
    Io {
        /// 1-based line.
        line: usize,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is empty (no header).
    #[error("scan log is empty: line 1 must be the header")]
    Empty,
    /// The header is malformed or of another format/version.
    #[error("scan log line 1: bad header: {why}")]
    Header {
        /// What is wrong.
        why: String,
    },
    /// A line ends before its JSON does (a cut-off file).
    #[error("scan log line {line} is truncated: {why}")]
    Truncated {
        /// 1-based line.
        line: usize,
        /// Parser message.
        why: String,
    },
    /// A line is not a valid record.
    #[error("scan log line {line} is malformed: {why}")]
    Malformed {
        /// 1-based line.
        line: usize,
        /// Parser message.
        why: String,
    },
    /// A range is NaN, infinite or negative.
    #[error(
        "scan log line {line}: beam {beam} has an invalid range {value} (write no echo as range_max_m)"
    )]
    BadRange {
        /// 1-based line.
        line: usize,
        /// 0-based beam.
        beam: usize,
        /// The offending text or value.
        value: String,
    },
    /// A record has another number of ranges than the header's `beams`.
    #[error("scan log line {line}: {found} ranges, but the header declares {expected} beams")]
    BeamCount {
        /// 1-based line.
        line: usize,
        /// Beams declared by the header.
        expected: usize,
        /// Ranges found.
        found: usize,
    },
    /// A record's scan geometry is unusable.
    #[error("scan log line {line}: {why}")]
    Geometry {
        /// 1-based line.
        line: usize,
        /// What is wrong.
        why: String,
    },
    /// A record has no `phase` where a phase is needed (the record iterator), or some
    /// records have one and others not.
    #[error("scan log line {line} {why}")]
    Phase {
        /// 1-based line.
        line: usize,
        /// What is wrong.
        why: String,
    },
    /// Time stamps go backwards.
    #[error("scan log line {line}: stamp {stamp_s} s is earlier than the previous {previous_s} s")]
    Stamp {
        /// 1-based line.
        line: usize,
        /// This record's stamp.
        stamp_s: f64,
        /// The previous record's stamp.
        previous_s: f64,
    },
}

/// The first line of a scan log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScanLogHeader {
    /// Always [`SCAN_LOG_FORMAT`].
    pub format: String,
    /// [`SCAN_LOG_VERSION`].
    pub version: u32,
    /// Ranges per scan.
    pub beams: usize,
    /// Free text: who wrote the log.
    #[serde(default)]
    pub source: String,
}

#[derive(Serialize)]
struct RecordOut<'a> {
    stamp_s: f64,
    angle_min_rad: f64,
    angle_increment_rad: f64,
    range_min_m: f64,
    range_max_m: f64,
    ranges_m: Vec<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    phase: Option<&'a NavPhase>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RecordIn {
    stamp_s: f64,
    angle_min_rad: f64,
    angle_increment_rad: f64,
    range_min_m: f64,
    range_max_m: f64,
    ranges_m: Vec<Option<f64>>,
    #[serde(default)]
    phase: Option<NavPhase>,
}

/// One record of a scan log whose phase may be absent ([`ScanLogReader::next_scan`]).
#[derive(Debug, Clone, PartialEq)]
pub struct ScanRecord {
    /// 1-based line of the record.
    pub line: usize,
    /// The scan.
    pub scan: LaserScan,
    /// The robot's navigation phase, when the log carries one.
    pub phase: Option<NavPhase>,
}

/// Writes a scan log line by line.
pub struct ScanLogWriter<W: Write> {
    out: W,
    beams: usize,
    line: usize,
    phases: bool,
}

impl<W: Write> ScanLogWriter<W> {
    /// Start a log of `beams` ranges per scan; writes the header.
    pub fn new(mut out: W, beams: usize, source: &str) -> Result<Self, Error> {
        let header = ScanLogHeader {
            format: SCAN_LOG_FORMAT.into(),
            version: SCAN_LOG_VERSION,
            beams,
            source: source.into(),
        };
        let text = serde_json::to_string(&header).map_err(|e| Error::Malformed {
            line: 1,
            why: e.to_string(),
        })?;
        writeln!(out, "{text}").map_err(|source| Error::Io { line: 1, source })?;
        Ok(ScanLogWriter {
            out,
            beams,
            line: 1,
            phases: true,
        })
    }

    /// Leave the records' `phase` out (a log like a robot's that does not record olivar's
    /// navigation phases). Default: written.
    pub fn without_phases(mut self) -> Self {
        self.phases = false;
        self
    }

    /// Append one record (no-echo and non-finite ranges are written as `range_max_m`).
    pub fn write(&mut self, record: &LogRecord) -> Result<(), Error> {
        self.line += 1;
        let s = &record.scan;
        if s.ranges_m.len() != self.beams {
            return Err(Error::BeamCount {
                line: self.line,
                expected: self.beams,
                found: s.ranges_m.len(),
            });
        }
        let out = RecordOut {
            stamp_s: s.stamp_s,
            angle_min_rad: s.angle_min_rad,
            angle_increment_rad: s.angle_increment_rad,
            range_min_m: s.range_min_m,
            range_max_m: s.range_max_m,
            ranges_m: s
                .ranges_m
                .iter()
                .map(|&r| {
                    if r.is_finite() {
                        r.min(s.range_max_m)
                    } else {
                        s.range_max_m
                    }
                })
                .collect(),
            phase: self.phases.then_some(&record.phase),
        };
        let text = serde_json::to_string(&out).map_err(|e| Error::Malformed {
            line: self.line,
            why: e.to_string(),
        })?;
        writeln!(self.out, "{text}").map_err(|source| Error::Io {
            line: self.line,
            source,
        })
    }

    /// Flush and return the inner writer.
    pub fn finish(mut self) -> Result<W, Error> {
        self.out.flush().map_err(|source| Error::Io {
            line: self.line,
            source,
        })?;
        Ok(self.out)
    }
}

/// Reads a scan log record by record (an iterator of results).
pub struct ScanLogReader<R: BufRead> {
    input: R,
    header: ScanLogHeader,
    line: usize,
    buf: String,
    last_stamp: Option<f64>,
    /// Whether the first record had a phase (every later one must agree).
    phased: Option<bool>,
}

fn bad_token(text: &str) -> Option<String> {
    ["NaN", "nan", "Infinity", "inf"]
        .iter()
        .find(|t| text.contains(*t))
        .map(|t| t.to_string())
}

/// Beam index of the first occurrence of a bad token in a record's `ranges_m` array.
fn beam_of_token(text: &str, token: &str) -> Option<usize> {
    let start = text.find("\"ranges_m\"")?;
    let rest = &text[start..];
    let open = rest.find('[')?;
    let close = rest.find(']')?;
    let body = &rest[open + 1..close.max(open + 1)];
    body.split(',')
        .position(|v| v.trim().trim_start_matches('-') == token)
}

impl<R: BufRead> ScanLogReader<R> {
    /// Read the header.
    pub fn new(mut input: R) -> Result<Self, Error> {
        let mut buf = String::new();
        let n = input
            .read_line(&mut buf)
            .map_err(|source| Error::Io { line: 1, source })?;
        if n == 0 || buf.trim().is_empty() {
            return Err(Error::Empty);
        }
        let header: ScanLogHeader =
            crate::json::from_str(buf.trim()).map_err(|e| Error::Header { why: e.to_string() })?;
        if header.format != SCAN_LOG_FORMAT {
            return Err(Error::Header {
                why: format!(
                    "format is {:?}, expected {SCAN_LOG_FORMAT:?}",
                    header.format
                ),
            });
        }
        if header.version != SCAN_LOG_VERSION {
            return Err(Error::Header {
                why: format!(
                    "version {} is not supported (this reader reads version {SCAN_LOG_VERSION})",
                    header.version
                ),
            });
        }
        if header.beams == 0 {
            return Err(Error::Header {
                why: "beams must be at least 1".into(),
            });
        }
        Ok(ScanLogReader {
            input,
            header,
            line: 1,
            buf,
            last_stamp: None,
            phased: None,
        })
    }

    /// The header.
    pub fn header(&self) -> &ScanLogHeader {
        &self.header
    }

    fn parse(&mut self, text: &str, complete: bool) -> Result<ScanRecord, Error> {
        let line = self.line;
        let rec: RecordIn = match serde_json::from_str(text) {
            Ok(r) => r,
            Err(e) => {
                if let Some(tok) = bad_token(text) {
                    let beam = beam_of_token(text, &tok);
                    if let Some(beam) = beam {
                        return Err(Error::BadRange {
                            line,
                            beam,
                            value: tok,
                        });
                    }
                }
                return Err(if e.is_eof() || !complete {
                    Error::Truncated {
                        line,
                        why: e.to_string(),
                    }
                } else {
                    Error::Malformed {
                        line,
                        why: e.to_string(),
                    }
                });
            }
        };
        if rec.ranges_m.len() != self.header.beams {
            return Err(Error::BeamCount {
                line,
                expected: self.header.beams,
                found: rec.ranges_m.len(),
            });
        }
        let geometry_ok = rec.stamp_s.is_finite()
            && rec.angle_min_rad.is_finite()
            && rec.angle_increment_rad.is_finite()
            && rec.angle_increment_rad > 0.0
            && rec.range_max_m.is_finite()
            && rec.range_max_m > 0.0
            && rec.range_min_m.is_finite()
            && rec.range_min_m >= 0.0
            && rec.range_min_m < rec.range_max_m;
        if !geometry_ok {
            return Err(Error::Geometry {
                line,
                why: format!(
                    "stamp {} s, angle_min {} rad, increment {} rad, ranges [{}, {}] m: need \
                     finite values, a positive increment and 0 <= range_min < range_max",
                    rec.stamp_s,
                    rec.angle_min_rad,
                    rec.angle_increment_rad,
                    rec.range_min_m,
                    rec.range_max_m
                ),
            });
        }
        if let Some(prev) = self.last_stamp
            && rec.stamp_s < prev
        {
            return Err(Error::Stamp {
                line,
                stamp_s: rec.stamp_s,
                previous_s: prev,
            });
        }
        self.last_stamp = Some(rec.stamp_s);
        let mut ranges = Vec::with_capacity(rec.ranges_m.len());
        for (beam, r) in rec.ranges_m.iter().enumerate() {
            match *r {
                None => ranges.push(rec.range_max_m),
                // At or beyond range_max: no echo, read as range_max (as it is written).
                Some(v) if v.is_finite() && v >= 0.0 => ranges.push(v.min(rec.range_max_m)),
                Some(v) => {
                    return Err(Error::BadRange {
                        line,
                        beam,
                        value: v.to_string(),
                    });
                }
            }
        }
        let has = rec.phase.is_some();
        match self.phased {
            None => self.phased = Some(has),
            Some(first) if first != has => {
                return Err(Error::Phase {
                    line,
                    why: if has {
                        "has a phase, but the log's first record has none (give every record \
                         a phase, or none)"
                            .into()
                    } else {
                        "has no phase, but the log's first record has one (give every record \
                         a phase, or none)"
                            .into()
                    },
                });
            }
            Some(_) => {}
        }
        Ok(ScanRecord {
            line,
            scan: LaserScan {
                stamp_s: rec.stamp_s,
                angle_min_rad: rec.angle_min_rad,
                angle_increment_rad: rec.angle_increment_rad,
                range_min_m: rec.range_min_m,
                range_max_m: rec.range_max_m,
                ranges_m: ranges,
            },
            phase: rec.phase,
        })
    }

    /// The next record, its phase optional (`None` at the end of the log).
    pub fn next_scan(&mut self) -> Option<Result<ScanRecord, Error>> {
        loop {
            self.buf.clear();
            self.line += 1;
            let n = match self.input.read_line(&mut self.buf) {
                Ok(n) => n,
                Err(source) => {
                    return Some(Err(Error::Io {
                        line: self.line,
                        source,
                    }));
                }
            };
            if n == 0 {
                return None;
            }
            let complete = self.buf.ends_with('\n');
            let text = std::mem::take(&mut self.buf);
            let trimmed = text.trim();
            if trimmed.is_empty() {
                continue;
            }
            let out = self.parse(trimmed, complete);
            self.buf = text;
            return Some(out);
        }
    }
}

impl<R: BufRead> Iterator for ScanLogReader<R> {
    type Item = Result<LogRecord, Error>;

    fn next(&mut self) -> Option<Self::Item> {
        Some(self.next_scan()?.and_then(|r| {
            match r.phase {
                Some(phase) => Ok(LogRecord {
                    scan: r.scan,
                    phase,
                }),
                None => Err(Error::Phase {
                    line: r.line,
                    why: "has no phase: a log without navigation phases is segmented from the \
                      robot's odometry (olivar map --log LOG --odometry ODOMETRY.jsonl)"
                        .into(),
                }),
            }
        }))
    }
}

/// Read a whole scan log (stops at the first error).
pub fn read_scan_log<R: BufRead>(input: R) -> Result<(ScanLogHeader, Vec<LogRecord>), Error> {
    let reader = ScanLogReader::new(input)?;
    let header = reader.header().clone();
    let records = reader.collect::<Result<Vec<_>, _>>()?;
    Ok((header, records))
}

/// Read a whole scan log, keeping the complete records before a truncated **final** line (a
/// recording cut off mid-write): the truncation comes back as a warning beside the records. A
/// truncated or malformed line with more lines after it is an error, as in [`read_scan_log`].
pub fn read_scan_log_keeping_complete<R: BufRead>(
    input: R,
) -> Result<(ScanLogHeader, Vec<LogRecord>, Option<Error>), Error> {
    let mut reader = ScanLogReader::new(input)?;
    let header = reader.header().clone();
    let mut records = Vec::new();
    while let Some(r) = reader.next() {
        match r {
            Ok(rec) => records.push(rec),
            Err(e @ Error::Truncated { .. }) => {
                // Only blank lines may follow a cut-off final record.
                return match reader.next() {
                    None => Ok((header, records, Some(e))),
                    Some(_) => Err(e),
                };
            }
            Err(e) => return Err(e),
        }
    }
    Ok((header, records, None))
}

/// Read a whole scan log whose records may carry no phase, keeping the complete records
/// before a truncated final line as [`read_scan_log_keeping_complete`] does.
pub fn read_scans_keeping_complete<R: BufRead>(
    input: R,
) -> Result<(ScanLogHeader, Vec<ScanRecord>, Option<Error>), Error> {
    let mut reader = ScanLogReader::new(input)?;
    let header = reader.header().clone();
    let mut records = Vec::new();
    while let Some(r) = reader.next_scan() {
        match r {
            Ok(rec) => records.push(rec),
            Err(e @ Error::Truncated { .. }) => {
                return match reader.next_scan() {
                    None => Ok((header, records, Some(e))),
                    Some(_) => Err(e),
                };
            }
            Err(e) => return Err(e),
        }
    }
    Ok((header, records, None))
}

/// Write a whole scan log; `beams` is taken from the first record (0 when empty).
pub fn write_scan_log<W: Write>(out: W, records: &[LogRecord], source: &str) -> Result<W, Error> {
    let beams = records.first().map_or(0, |r| r.scan.ranges_m.len());
    let mut w = ScanLogWriter::new(out, beams, source)?;
    for r in records {
        w.write(r)?;
    }
    w.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn log(lines: &[&str]) -> String {
        let rec = r#"{"stamp_s":0.0,"angle_min_rad":-1.0,"angle_increment_rad":1.0,"range_min_m":0.0,"range_max_m":30.0,"ranges_m":[1.0,2.0,3.0],"phase":{"Corridor":{"index":0,"reversed":false}}}"#;
        let mut out =
            String::from(r#"{"format":"olivar-scan-log","version":1,"beams":3,"source":"test"}"#);
        out.push('\n');
        for l in lines {
            out.push_str(if *l == "rec" { rec } else { l });
            out.push('\n');
        }
        out
    }

    #[test]
    fn ranges_beyond_range_max_read_as_no_echo() {
        let rec = r#"{"stamp_s":0.0,"angle_min_rad":-1.0,"angle_increment_rad":1.0,"range_min_m":0.0,"range_max_m":30.0,"ranges_m":[1.0,1e21,null],"phase":{"Corridor":{"index":0,"reversed":false}}}"#;
        let (_, records) = read_scan_log(std::io::Cursor::new(log(&[rec]))).unwrap();
        assert_eq!(records[0].scan.ranges_m, vec![1.0, 30.0, 30.0]);
    }

    #[test]
    fn a_truncated_final_line_keeps_the_records_before_it() {
        let mut text = log(&["rec", "rec"]);
        text.push_str(r#"{"stamp_s":0.2,"angle_min_rad":-1.0,"ang"#);
        let (_, records, warning) =
            read_scan_log_keeping_complete(std::io::Cursor::new(text.clone())).unwrap();
        assert_eq!(records.len(), 2);
        let w = warning.unwrap().to_string();
        assert!(w.contains("line 4 is truncated"), "{w}");
        // The strict reader refuses it.
        assert!(read_scan_log(std::io::Cursor::new(text)).is_err());
        // A complete log has no warning.
        let (_, records, warning) =
            read_scan_log_keeping_complete(std::io::Cursor::new(log(&["rec"]))).unwrap();
        assert_eq!((records.len(), warning.is_none()), (1, true));
    }

    #[test]
    fn a_corrupted_line_in_the_middle_stays_an_error() {
        let text = log(&["rec", r#"{"stamp_s":0.1,"angle_min"#, "rec"]);
        let e = read_scan_log_keeping_complete(std::io::Cursor::new(text)).unwrap_err();
        assert!(e.to_string().contains("line 3"), "{e}");
    }
}
