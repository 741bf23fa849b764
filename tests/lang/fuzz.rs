//! Fuzz-style property tests: random byte strings and random token soups never make the
//! front end panic or hang, and every diagnostic's span lies inside the source; random bytes,
//! random JSON and mutated data files never make the data-file parser (and instantiation)
//! panic or hang.
//!
//! Hang guard: every case runs on its own thread and the test fails if that thread has not
//! finished after [`HANG_LIMIT`]. This is not a timing test: a case takes microseconds to a
//! few milliseconds, and the bound is generous (hundreds of times that, also on a loaded
//! 2-core CI machine) so that only a case that never ends (a parser that stops advancing, an
//! unbounded loop or allocation driven by the input) trips it. Without the guard such a case
//! would hang the whole test run instead of failing with its input.
#![allow(clippy::unwrap_used, missing_docs)]

use std::collections::HashMap;
use std::sync::mpsc::{self, RecvTimeoutError};
use std::time::Duration;

use olivar::lang::{self, Formulation, Source};
use olivar::model;
use proptest::prelude::*;
use serde_json::{Value, json};

/// How long one case may run before it counts as a hang.
const HANG_LIMIT: Duration = Duration::from_secs(10);

/// Run `f` on a thread; fail if it panics (re-raised here, so proptest shrinks the input) or
/// has not finished within [`HANG_LIMIT`] (a hang; see the module docs).
fn finishes<F: FnOnce() + Send + 'static>(what: &str, f: F) {
    finishes_within(HANG_LIMIT, what, f);
}

fn finishes_within<F: FnOnce() + Send + 'static>(limit: Duration, what: &str, f: F) {
    let (tx, rx) = mpsc::channel();
    let handle = std::thread::spawn(move || {
        f();
        let _ = tx.send(());
    });
    match rx.recv_timeout(limit) {
        Ok(()) => handle.join().unwrap(),
        Err(RecvTimeoutError::Disconnected) => {
            // The thread ended without sending: it panicked.
            if let Err(p) = handle.join() {
                std::panic::resume_unwind(p);
            }
        }
        // The thread is left running; the test fails with the input.
        Err(RecvTimeoutError::Timeout) => {
            panic!("{what}: not finished after {limit:?} (a hang)")
        }
    }
}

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

/// What a statement of a model file starts with.
const STATEMENT_KEYWORDS: [&str; 8] = [
    "param ",
    "measured ",
    "free ",
    "fixed ",
    "data ",
    "let ",
    "constraint ",
    "fn ",
];

/// The models mutated: production models that together use lets (substituted or lifted),
/// held members, two-index families and user functions.
const MUTATED: [&str; 3] = [
    "models/stage1_corridor_inline.lsq",
    "models/stage2_corridor.lsq",
    "models/grove.lsq",
];

fn front_end(text: &str) {
    let owned = text.to_string();
    finishes("front end", move || front_end_once(&owned));
}

fn front_end_once(text: &str) {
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
    fn mutated_models_never_panic(
        model in 0..MUTATED.len(),
        cut in 0usize..4000,
        len in 0usize..40,
        tok in 0..VOCAB.len(),
    ) {
        let base = std::fs::read_to_string(MUTATED[model]).unwrap();
        let mut cut = cut % (base.len() + 1);
        while !base.is_char_boundary(cut) { cut -= 1; }
        let mut end = (cut + len).min(base.len());
        while !base.is_char_boundary(end) { end -= 1; }
        let text = format!("{}{}{}", &base[..cut], VOCAB[tok], &base[end..]);
        front_end(&text);
        // The statements before the one the mutation is in are unchanged and declare before
        // they use, so an error must involve the mutated statement: some diagnostic ends at or
        // after its start (a mutation may change how the start of its statement reads:
        // `fixed p[N], q[N]` with a `:` after it is a family declaration of single indices).
        let stmt = base[..cut]
            .match_indices('\n')
            .map(|(i, _)| i + 1)
            .chain([0])
            .filter(|&i| STATEMENT_KEYWORDS.iter().any(|k| base[i..].starts_with(k)))
            .max()
            .unwrap_or(0);
        if let Err(lang::Error::Diagnostics { diagnostics, .. }) =
            lang::load(&Source::new("fuzz.lsq", text.clone()), None)
        {
            prop_assert!(
                diagnostics.iter().any(|d| d.span().offset + d.span().len >= stmt),
                "every diagnostic lies before the statement at byte {} of the mutation at byte {}: {}",
                stmt,
                cut,
                lang::render_plain(&diagnostics)
            );
        }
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

/// The residual of the only constraint of `text`, at the observations and initial values.
fn only_residual(text: String, json: &str) -> f64 {
    use olivar::engine::{BlockId, VarKind};
    let src = Source::new("long.lsq", text);
    let inst = model::instantiate_files(&src, json, &HashMap::new(), Formulation::Inline)
        .unwrap_or_else(|e| panic!("{e}"));
    let x: Vec<f64> = inst
        .problem
        .variables()
        .iter()
        .map(|v| match v.kind {
            VarKind::Measured { obs, .. } => obs,
            VarKind::Free { init } => init,
            VarKind::Fixed { value } => value,
        })
        .collect();
    assert_eq!(inst.problem.num_blocks(), 1);
    inst.problem.eval_block(BlockId(0), &x).unwrap()[0]
}

#[test]
fn a_flat_sum_of_20001_terms_is_one_level_of_nesting() {
    // 20001 terms, no stack overflow, and the value is right: 1 + 20000 * 1.5.
    let text = format!(
        "measured x : length\nconstraint c: 1 m{} = 0 m\n",
        " + x".repeat(20000)
    );
    let json = r#"{"measured": {"x": {"values": 1.5, "variance": 1.0}}}"#;
    let r = only_residual(text, json);
    assert!((r - 30001.0).abs() < 1e-9, "{r}");
    // Deep nesting is still refused.
    let text = format!(
        "measured a : angle\nconstraint c: a{} = 0 rad\n",
        " + (a".repeat(300) + &")".repeat(300)
    );
    let Err(lang::Error::Diagnostics { diagnostics, .. }) =
        lang::load(&Source::new("deep.lsq", text), None)
    else {
        panic!("expected an error");
    };
    assert!(diagnostics[0].message().contains("nested too deeply"));
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    /// A long `+`/`-` chain (regrouped as a balanced tree past 32 terms) keeps its value: the
    /// residual equals the sum computed term by term.
    #[test]
    fn long_signed_sums_keep_their_value(
        terms in proptest::collection::vec((any::<bool>(), 1u32..9), 1..300),
    ) {
        let mut text = String::from("measured x : length\nconstraint c: 0 m");
        let mut want = 0.0f64;
        for &(plus, k) in &terms {
            text.push_str(&format!(" {} {k} * x", if plus { '+' } else { '-' }));
            want += if plus { 1.0 } else { -1.0 } * f64::from(k) * 0.25;
        }
        text.push_str(" = 0 m\n");
        let json = r#"{"measured": {"x": {"values": 0.25, "variance": 1.0}}}"#;
        let r = only_residual(text, json);
        prop_assert!((r - want).abs() < 1e-9, "{} vs {}", r, want);
    }
}

// ---------------------------------------------------------------------------------------------
// The data-file parser.
// ---------------------------------------------------------------------------------------------

/// Parse a data file for `model` (and instantiate it when it parses): an error or an
/// instance, never a panic or a hang.
fn data_file(model_file: &'static str, json: String) {
    finishes("data file", move || {
        let text = std::fs::read_to_string(model_file).unwrap();
        let checked = lang::load(&Source::new(model_file, text), None).unwrap();
        match model::parse_data(&checked, &json, &HashMap::new()) {
            Ok(inputs) => {
                for f in [Formulation::Lifted, Formulation::Inline] {
                    if let Err(e) = model::instantiate(&checked, &inputs, f) {
                        assert!(!e.to_string().is_empty());
                    }
                }
            }
            Err(e) => assert!(!e.to_string().is_empty()),
        }
    });
}

const KEYS: &[&str] = &[
    "params",
    "measured",
    "free",
    "fixed",
    "data",
    "values",
    "variances",
    "variance",
    "M",
    "N",
    "P",
    "s",
    "x",
    "d",
    "az",
    "start",
    "A",
    "phi",
    "",
    "é",
];

fn key() -> impl Strategy<Value = String> {
    prop_oneof![
        4 => (0..KEYS.len()).prop_map(|i| KEYS[i].to_string()),
        1 => "[a-zA-Z_]{0,6}",
    ]
}

fn number() -> impl Strategy<Value = Value> {
    prop_oneof![
        any::<i64>().prop_map(Value::from),
        (-3i64..12).prop_map(Value::from),
        any::<f64>()
            .prop_filter("finite", |x| x.is_finite())
            .prop_map(Value::from),
        Just(json!(i64::MAX)),
        Just(json!(i64::MIN)),
        Just(json!(1e300)),
        Just(json!(-0.0)),
        Just(json!(1e-4)),
    ]
}

fn json_value() -> impl Strategy<Value = Value> {
    let leaf = prop_oneof![
        4 => number(),
        1 => Just(Value::Null),
        1 => any::<bool>().prop_map(Value::Bool),
        1 => "[ -~]{0,8}".prop_map(Value::String),
    ];
    leaf.prop_recursive(5, 64, 8, |inner| {
        prop_oneof![
            proptest::collection::vec(inner.clone(), 0..10).prop_map(Value::Array),
            proptest::collection::vec((key(), inner), 0..6)
                .prop_map(|kv| Value::Object(kv.into_iter().collect())),
        ]
    })
}

/// Tokens JSON has not, spliced into a serialised document.
const BAD_TOKENS: &[&str] = &[
    "1e999",
    "-1e999",
    "NaN",
    "Infinity",
    "-Infinity",
    "nan",
    "1e",
    "--1",
    "0x10",
    "[",
    "]",
    "{",
    "}",
    ",",
    ":",
    "\"",
    "\\u12",
    "\u{1F333}",
    "",
];

/// Replace the value at `path` (each step picks a key or an element, modulo the count) by
/// `with`; the path stops early at a leaf or an empty container.
fn mutate(v: &mut Value, path: &[usize], with: Value) {
    let Some((&k, rest)) = path.split_first() else {
        *v = with;
        return;
    };
    match v {
        Value::Object(o) if !o.is_empty() => {
            let key = o.keys().nth(k % o.len()).unwrap().clone();
            mutate(o.get_mut(&key).unwrap(), rest, with);
        }
        Value::Array(a) if !a.is_empty() => {
            let n = a.len();
            mutate(&mut a[k % n], rest, with);
        }
        _ => *v = with,
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn data_file_byte_soup_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
        data_file("models/vineyard_trellis.lsq", String::from_utf8_lossy(&bytes).into_owned());
    }

    #[test]
    fn random_json_data_files_never_panic(v in json_value(), sections in proptest::collection::vec((0usize..5, json_value()), 0..4)) {
        // A random value as the whole file, and one as an object of random sections.
        data_file("models/hedgerow_azimuth.lsq", v.to_string());
        let names = ["params", "measured", "free", "fixed", "data"];
        let obj: serde_json::Map<String, Value> =
            sections.into_iter().map(|(k, v)| (names[k].to_string(), v)).collect();
        data_file("models/vineyard_trellis.lsq", Value::Object(obj).to_string());
    }

    #[test]
    fn mutated_data_files_never_panic(
        path in proptest::collection::vec(any::<usize>(), 0..5),
        with in json_value(),
        cut in any::<usize>(),
        tok in 0..BAD_TOKENS.len(),
    ) {
        let base: Value = serde_json::from_str(
            &std::fs::read_to_string("models/examples/vineyard_trellis.json").unwrap(),
        )
        .unwrap();
        let mut v = base.clone();
        mutate(&mut v, &path, with);
        data_file("models/vineyard_trellis.lsq", v.to_string());
        // And a token JSON does not have, spliced in at a random character boundary.
        let text = base.to_string();
        let mut at = cut % (text.len() + 1);
        while !text.is_char_boundary(at) {
            at -= 1;
        }
        data_file(
            "models/vineyard_trellis.lsq",
            format!("{}{}{}", &text[..at], BAD_TOKENS[tok], &text[at..]),
        );
    }
}

#[test]
fn the_hang_guard_fails_a_case_that_does_not_finish() {
    finishes("quick", || {});
    // A panic is re-raised as it is.
    let r = std::panic::catch_unwind(|| finishes("panics", || panic!("boom")));
    assert_eq!(r.unwrap_err().downcast_ref::<&str>().copied(), Some("boom"));
    // A case still running at the limit fails (a short limit here, and a case that sleeps
    // far past it; the sleeping thread is left to end on its own).
    let r = std::panic::catch_unwind(|| {
        finishes_within(Duration::from_millis(50), "sleeper", || {
            std::thread::sleep(Duration::from_secs(3))
        })
    });
    let msg = r.unwrap_err();
    let msg = msg.downcast_ref::<String>().unwrap();
    assert!(
        msg.contains("sleeper: not finished after 50ms (a hang)"),
        "{msg}"
    );
}

#[test]
fn ten_thousand_bad_lines_render_a_capped_report() {
    finishes("10^4 bad lines", || {
        let text = "constraint : = \n".repeat(10_000);
        let src = Source::new("bad.lsq", text);
        let Err(lang::Error::Diagnostics { diagnostics, .. }) = lang::load(&src, None) else {
            panic!("expected errors");
        };
        assert!(diagnostics.len() > lang::MAX_RENDERED);
        let out = lang::render_plain(&diagnostics);
        let rest = diagnostics.len() - lang::MAX_RENDERED;
        assert!(
            out.contains(&format!("... and {rest} more errors not shown")),
            "{}",
            &out[out.len().saturating_sub(300)..]
        );
    });
}

#[test]
fn twenty_thousand_families_are_declared_and_given_data() {
    finishes("2 x 10^4 families", || {
        let n = 20_000;
        let mut text = String::new();
        let mut measured = serde_json::Map::new();
        for i in 0..n {
            text.push_str(&format!("measured x{i} : length\n"));
            measured.insert(format!("x{i}"), json!({"values": 1.0, "variance": 1.0}));
        }
        text.push_str("constraint c: x0 + x19999 = 2 m\n");
        let json = json!({ "measured": measured }).to_string();
        let inst = model::instantiate_files(
            &Source::new("many.lsq", text),
            &json,
            &HashMap::new(),
            Formulation::Inline,
        )
        .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(inst.problem.num_constraints(), 1);
    });
}
