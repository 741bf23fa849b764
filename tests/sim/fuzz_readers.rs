#![allow(clippy::unwrap_used, missing_docs)]
//! The grove-file and scan-log readers under mutation: a valid file cut or spliced with junk
//! anywhere. Neither panics; an error that gives a position (a line, and for JSON a column)
//! points at or after the mutation (the text before it is unchanged and valid); whatever is
//! read back prints and reads back to the same value, and the scan-log records before the
//! mutated line are the original ones.

use std::io::Cursor;

use olivar::grove::Grove;
use olivar::io::scan_log::{read_scan_log_keeping_complete, write_scan_log};
use olivar::perception::LogRecord;
use olivar::sim::{GrovePreset, GroveSpec, SimSettings, generate_grove, simulate, validate_grove};
use proptest::prelude::*;

/// Tokens a hostile or broken file is made of.
const JUNK: &[&str] = &[
    "{",
    "}",
    "[",
    "]",
    ",",
    ":",
    "\"",
    "-",
    "1e999",
    "NaN",
    "null",
    "0",
    "-1",
    "1e300",
    "true",
    "\"rows\":",
    "\"missing\":",
    "\"radius_m\":",
    "\u{feff}",
    "\\",
    "\n",
    "18446744073709551615",
    "\"phase\":{\"Corridor\":{\"index\":18446744073709551615,\"reversed\":false}}",
    "\"ranges_m\":[]",
];

fn small() -> Grove {
    generate_grove(
        &GroveSpec {
            rows: 3,
            trees_per_row: 4,
            ..GrovePreset::PaperRegular.spec()
        },
        3,
    )
    .unwrap()
}

/// `text` with the characters `cut..cut + len` replaced by `JUNK[tok]`, and the byte offset
/// of the change.
fn mutate(text: &str, cut: usize, len: usize, tok: usize) -> (String, usize) {
    let chars = text.chars().count().max(1);
    let at = text
        .char_indices()
        .map(|(i, _)| i)
        .nth(cut % chars)
        .unwrap_or(0);
    let end = text[at..]
        .char_indices()
        .map(|(i, _)| at + i)
        .nth(len)
        .unwrap_or(text.len());
    (format!("{}{}{}", &text[..at], JUNK[tok], &text[end..]), at)
}

/// 1-based (line, column) of byte offset `at`, as serde_json counts them (column in bytes).
fn line_col(text: &str, at: usize) -> (usize, usize) {
    let before = &text[..at];
    let line = before.matches('\n').count() + 1;
    let col = at - before.rfind('\n').map_or(0, |i| i + 1) + 1;
    (line, col)
}

/// The first `line L column C` an error message gives.
fn position(msg: &str) -> Option<(usize, usize)> {
    let i = msg.find("line ")?;
    let mut words = msg[i..]
        .split(|c: char| !c.is_ascii_digit())
        .filter(|w| !w.is_empty());
    let line = words.next()?.parse().ok()?;
    let col = msg[i..]
        .find("column ")
        .and_then(|j| msg[i + j + 7..].split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|w| w.parse().ok())
        .unwrap_or(usize::MAX);
    Some((line, col))
}

/// A few records of a simulated run, as a scan log.
fn log() -> (Vec<LogRecord>, String) {
    let run = simulate(&small(), &SimSettings::default(), 2).unwrap();
    let records: Vec<LogRecord> = run.records.into_iter().step_by(40).take(5).collect();
    let text = String::from_utf8(write_scan_log(Vec::new(), &records, "fuzz").unwrap()).unwrap();
    (records, text)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, ..ProptestConfig::default() })]

    /// A grove file (as `olivar simulate --grove` reads it) cut or spliced anywhere.
    #[test]
    fn mutated_grove_files_are_read_or_refused_at_the_mutation(
        cut in 0usize..10_000, len in 0usize..30, tok in 0..JUNK.len(),
    ) {
        let text = serde_json::to_string_pretty(&small()).unwrap();
        let (mutated, at) = mutate(&text, cut, len, tok);
        match olivar::json::from_str::<Grove>(&mutated) {
            Err(e) => {
                let msg = e.to_string();
                prop_assert!(!msg.trim().is_empty());
                if let Some(pos) = position(&msg) {
                    prop_assert!(pos >= line_col(&mutated, at), "{msg} (mutated at {:?})", line_col(&mutated, at));
                }
            }
            Ok(grove) => {
                // Printed and read again, the same grove; the checks name what is wrong.
                let again: Grove = olivar::json::from_str(&serde_json::to_string(&grove).unwrap()).unwrap();
                prop_assert_eq!(&again, &grove);
                if let Err(e) = validate_grove(&grove) {
                    prop_assert!(!e.to_string().trim().is_empty());
                }
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    /// A scan log cut or spliced anywhere.
    #[test]
    fn mutated_scan_logs_are_read_or_refused_at_the_mutation(
        cut in 0usize..100_000, len in 0usize..30, tok in 0..JUNK.len(),
    ) {
        let (records, text) = log();
        let (mutated, at) = mutate(&text, cut, len, tok);
        let (line, _) = line_col(&mutated, at);
        match read_scan_log_keeping_complete(Cursor::new(mutated.clone())) {
            Err(e) => {
                let msg = e.to_string();
                prop_assert!(!msg.trim().is_empty());
                if let Some((l, _)) = position(&msg) {
                    prop_assert!(l >= line, "{msg} (mutated at line {line})");
                }
            }
            Ok((_, got, truncated)) => {
                if let Some(w) = truncated {
                    prop_assert!(position(&w.to_string()).is_some_and(|(l, _)| l >= line), "{w}");
                }
                // Records on lines wholly before the mutated one (line 1 is the header) are
                // the originals.
                let unchanged = line.saturating_sub(2).min(records.len());
                prop_assert!(got.len() >= unchanged);
                prop_assert_eq!(&got[..unchanged], &records[..unchanged]);
                // What was read writes and reads back unchanged.
                if !got.is_empty() {
                    let again = write_scan_log(Vec::new(), &got, "fuzz").unwrap();
                    let (_, back, none) = read_scan_log_keeping_complete(Cursor::new(again)).unwrap();
                    prop_assert!(none.is_none());
                    prop_assert_eq!(back, got);
                }
            }
        }
    }
}
