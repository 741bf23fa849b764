//! Fuzz-style property tests: random byte strings and random token soups never make the
//! front end panic or hang, and every diagnostic's span lies inside the source.
#![allow(clippy::unwrap_used, missing_docs)]

use olivar::lang::{self, Source};
use proptest::prelude::*;

const VOCAB: &[&str] = &[
    "param",
    "measured",
    "free",
    "fixed",
    "data",
    "let",
    "constraint",
    "in",
    "N",
    "M",
    "n",
    "k",
    "alpha",
    "p",
    "q",
    "x",
    ":",
    "=",
    "(",
    ")",
    "[",
    "]",
    ",",
    "+",
    "-",
    "*",
    "/",
    ".",
    "..",
    "..=",
    ">=",
    ";",
    "0",
    "1",
    "2",
    "3.5",
    "1e3",
    "deg",
    "rad",
    "m",
    "cm",
    "angle",
    "length",
    "point",
    "scalar",
    "sin",
    "cos",
    "atan2",
    "dir",
    "rot",
    "dot",
    "cross",
    "norm",
    "hypot",
    "wrap",
    "sqrt",
    "pi",
    ".x",
    ".y",
    "#",
    "\n",
    "é",
    "\u{1F333}",
];

fn front_end(text: &str) {
    let src = Source::new("fuzz.lsq", text.to_string());
    if let Err(lang::Error::Diagnostics { diagnostics, .. }) = lang::load(&src, None) {
        assert!(!diagnostics.is_empty());
        for d in &diagnostics {
            let s = d.span();
            assert!(
                s.offset + s.len <= text.len(),
                "span {s:?} outside {} bytes",
                text.len()
            );
            assert!(text.is_char_boundary(s.offset) && text.is_char_boundary(s.offset + s.len));
            // Every diagnostic says what to write instead.
            assert!(
                d.help_text().is_some_and(|h| !h.is_empty()),
                "no help: {}",
                d.message()
            );
        }
        let rendered = lang::render_plain(&diagnostics);
        assert!(!rendered.is_empty());
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
        front_end(&String::from_utf8_lossy(&bytes));
    }

    #[test]
    fn token_soups_never_panic(toks in proptest::collection::vec(0..VOCAB.len(), 0..60)) {
        let text: Vec<&str> = toks.iter().map(|&i| VOCAB[i]).collect();
        front_end(&text.join(" "));
    }

    #[test]
    fn mutated_models_never_panic(cut in 0usize..2000, len in 0usize..40, tok in 0..VOCAB.len()) {
        let base = std::fs::read_to_string("models/horizontal_corridor.lsq").unwrap();
        let mut cut = cut.min(base.len());
        while !base.is_char_boundary(cut) { cut -= 1; }
        let mut end = (cut + len).min(base.len());
        while !base.is_char_boundary(end) { end -= 1; }
        let text = format!("{}{}{}", &base[..cut], VOCAB[tok], &base[end..]);
        front_end(&text);
    }
}

#[test]
fn deep_nesting_is_an_error_not_a_stack_overflow() {
    let text = format!(
        "measured a : angle\nconstraint c: {}a{} = 0 rad\n",
        "(".repeat(5000),
        ")".repeat(5000)
    );
    let src = Source::new("deep.lsq", text);
    let Err(lang::Error::Diagnostics { diagnostics, .. }) = lang::load(&src, None) else {
        panic!("expected an error");
    };
    assert!(diagnostics[0].message().contains("nested too deeply"));
    let minus = format!(
        "measured a : angle\nconstraint c: {}a = 0 rad\n",
        "-".repeat(5000)
    );
    let src = Source::new("deep.lsq", minus);
    assert!(lang::load(&src, None).is_err());
}

#[test]
fn very_long_sums_are_an_error_not_a_stack_overflow() {
    let text = format!(
        "measured a : angle\nconstraint c: a{} = 0 rad\n",
        " + a".repeat(20000)
    );
    let src = Source::new("long.lsq", text);
    let Err(lang::Error::Diagnostics { diagnostics, .. }) = lang::load(&src, None) else {
        panic!("expected an error");
    };
    assert!(diagnostics[0].message().contains("nested too deeply"));
    // A sum of 100 terms is fine.
    let text = format!(
        "measured a : angle\nconstraint c: a{} = 0 rad\n",
        " + a".repeat(99)
    );
    assert!(lang::load(&Source::new("ok.lsq", text), None).is_ok());
}
