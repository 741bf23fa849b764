#![allow(clippy::unwrap_used, missing_docs)]
//! The bag reader under hostile bytes: a hand-written bag (see `bags::hand`) cut, overwritten
//! or spliced anywhere. Reading never panics or hangs; a cut file keeps exactly the messages
//! whose records end before the cut (and says where it stopped); every scan that comes out
//! has finite, non-negative ranges; every error is a sentence naming the file.

use std::sync::mpsc;
use std::time::Duration;

use olivar::io::bag::{BagSettings, ScanStream, read_info};
use proptest::prelude::*;

use super::bags::hand;

/// How long one case may run before it counts as a hang (a case takes milliseconds).
const HANG_LIMIT: Duration = Duration::from_secs(20);

/// The records of an MCAP file written without chunks: `(opcode, start, end)` after the
/// 8-byte magic.
fn records(bytes: &[u8]) -> Vec<(u8, usize, usize)> {
    let mut out = Vec::new();
    let mut p = 8;
    while p + 9 <= bytes.len() {
        let len = u64::from_le_bytes(bytes[p + 1..p + 9].try_into().unwrap()) as usize;
        out.push((bytes[p], p, p + 9 + len));
        p += 9 + len;
    }
    out
}

/// Read `bytes` as a bag the way `olivar map --bag` does: its info, then every scan of the
/// selected topic. Returns the message count read (or the error's text).
fn read_bag(name: &str, bytes: Vec<u8>) -> Result<usize, String> {
    let path = std::env::temp_dir().join(format!(
        "olivar-bag-fuzz-{}-{name}.mcap",
        std::process::id()
    ));
    std::fs::write(&path, &bytes).unwrap();
    let (tx, rx) = mpsc::channel();
    let p = path.clone();
    std::thread::spawn(move || {
        let settings = BagSettings::default();
        let got = read_info(&p, &settings)
            .map_err(|e| e.to_string())
            .and_then(|info| {
                if let Ok(sel) = info.select(&settings) {
                    let stream =
                        ScanStream::open(&p, &sel, &settings).map_err(|e| e.to_string())?;
                    for s in stream {
                        match s {
                            Ok(s) => assert!(
                                s.scan.ranges_m.iter().all(|r| r.is_finite() && *r >= 0.0),
                                "{:?}",
                                s.scan.ranges_m
                            ),
                            Err(e) => assert!(!e.to_string().trim().is_empty()),
                        }
                    }
                }
                Ok(info.messages)
            });
        let _ = tx.send(got);
    });
    let got = match rx.recv_timeout(HANG_LIMIT) {
        Ok(got) => got,
        Err(mpsc::RecvTimeoutError::Disconnected) => panic!("the reader panicked on {name}"),
        Err(mpsc::RecvTimeoutError::Timeout) => panic!("{name}: not read after {HANG_LIMIT:?}"),
    };
    std::fs::remove_file(&path).ok();
    if let Err(e) = &got {
        assert!(
            e.contains(&*path.to_string_lossy()),
            "the error names no file: {e}"
        );
    }
    got
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    /// Cut anywhere: exactly the complete messages before the cut are kept.
    #[test]
    fn a_bag_cut_anywhere_keeps_its_complete_messages(cut in 0usize..100_000) {
        let bytes = hand::bag(4).finish();
        let cut = cut % (bytes.len() + 1);
        let complete = records(&bytes)
            .iter()
            .filter(|&&(op, _, end)| op == 0x05 && end <= cut)
            .count();
        match read_bag("cut", bytes[..cut].to_vec()) {
            Ok(messages) => prop_assert_eq!(messages, complete, "cut at {}", cut),
            Err(e) => prop_assert!(complete == 0, "cut at {cut}: {e}"),
        }
    }

    /// Bytes overwritten or spliced in anywhere (lengths, opcodes, CDR bodies): an error or
    /// a bag, never a panic, a hang or a non-finite range.
    #[test]
    fn a_bag_with_hostile_bytes_is_read_or_refused(
        at in 0usize..100_000,
        with in proptest::collection::vec(any::<u8>(), 1..12),
        splice in any::<bool>(),
    ) {
        let mut bytes = hand::bag(4).finish();
        let at = at % bytes.len();
        if splice {
            bytes.splice(at..at, with.iter().copied());
        } else {
            for (k, b) in with.iter().enumerate() {
                if let Some(x) = bytes.get_mut(at + k) {
                    *x = *b;
                }
            }
        }
        let _ = read_bag("bytes", bytes);
    }
}

#[test]
fn a_huge_record_length_is_refused_without_allocating_it() {
    // The second record's length field says 2^62 bytes.
    let mut bytes = hand::bag(2).finish();
    let (_, start, _) = records(&bytes)[1];
    bytes[start + 1..start + 9].copy_from_slice(&(1u64 << 62).to_le_bytes());
    let got = read_bag("huge", bytes);
    match got {
        Ok(messages) => assert_eq!(messages, 0),
        Err(e) => assert!(!e.is_empty()),
    }
}
