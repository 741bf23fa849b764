//! Bad data files get errors that name the family and the index.
#![allow(clippy::unwrap_used, missing_docs)]

use std::collections::HashMap;

use olivar::lang::{Formulation, Source};
use olivar::model::{self, Error};

const MODEL: &str = "param N
measured alpha[1..=N] : angle
measured x[0..=N] : point
data target : point
free c : length
constraint sum: alpha[1] + alpha[N] = 90 deg
constraint pos[n in 1..=N]: x[n] - x[n-1] = target * c
";

fn run(json: &str) -> Result<model::Instance, Error> {
    let src = Source::new("test.lsq", MODEL);
    model::instantiate_files(&src, json, &HashMap::new(), Formulation::Lifted)
}

fn good() -> serde_json::Value {
    serde_json::json!({
        "params": {"N": 2},
        "measured": {
            "alpha": {"values": [0.7, 0.8], "variance": 1e-4},
            "x": {"values": [[0, 0], [1, 1], [2, 2]], "variances": [[1e-2, 1e-2], 1e-2, [1e-2, 2e-2]]},
        },
        "data": {"target": [1, 1]},
        "free": {"c": 1.0},
    })
}

#[test]
fn a_good_data_file_instantiates() {
    let inst = run(&good().to_string()).unwrap();
    assert_eq!(inst.problem.num_constraints(), 1 + 2 * 2);
    // 2 alpha + 6 point coordinates + c.
    assert_eq!(inst.problem.num_vars(), 9);
}

#[test]
fn wrong_array_length_names_family_and_range() {
    let mut j = good();
    j["measured"]["alpha"]["values"] = serde_json::json!([0.7]);
    let e = run(&j.to_string()).err().unwrap();
    assert!(
        matches!(&e, Error::WrongLength { family, expected: 2, found: 1, first: 1, .. } if family == "alpha"),
        "{e}"
    );
    assert!(e.to_string().contains("indices 1..=2"), "{e}");
    // Params from the command line change the expected length.
    let src = Source::new("test.lsq", MODEL);
    let p: HashMap<String, i64> = [("N".to_string(), 3)].into();
    let e = model::instantiate_files(&src, &good().to_string(), &p, Formulation::Inline)
        .err()
        .unwrap();
    assert!(matches!(&e, Error::WrongLength { expected: 3, .. }), "{e}");
}

#[test]
fn unknown_family_and_wrong_section_are_named() {
    let mut j = good();
    j["measured"]["beta"] = serde_json::json!({"values": [1], "variance": 1});
    let e = run(&j.to_string()).err().unwrap();
    assert!(
        matches!(&e, Error::UnknownFamily { name, .. } if name == "beta"),
        "{e}"
    );
    let mut j = good();
    j["data"]["alpha"] = serde_json::json!([1, 2]);
    let e = run(&j.to_string()).err().unwrap();
    assert!(
        matches!(&e, Error::WrongSection { name, .. } if name == "alpha"),
        "{e}"
    );
    let mut j = good();
    j["extra"] = serde_json::json!({});
    assert!(matches!(run(&j.to_string()), Err(Error::UnknownSection(s)) if s == "extra"));
    let mut j = good();
    j["params"]["K"] = serde_json::json!(3);
    assert!(matches!(run(&j.to_string()), Err(Error::UnknownParam(s)) if s == "K"));
}

#[test]
fn non_finite_and_malformed_values_name_the_index() {
    // JSON has no NaN literal, and a huge exponent is out of f64 range: serde_json rejects
    // both tokens while parsing, and the error still names the family and the index (and the
    // JSON path, line and column).
    let text = good()
        .to_string()
        .replace("[[0,0],[1,1],[2,2]]", "[[0,0],[1,1e999],[2,2]]");
    assert!(text.contains("1e999"));
    let e = run(&text).err().unwrap();
    assert!(
        matches!(&e, Error::BadNumber { family, index, path, line: 1, .. }
            if family == "x" && index == "[1].y" && path == "measured.x.values[1][1]"),
        "{e}"
    );
    let msg = e.to_string();
    assert!(
        msg.contains("`x[1].y`") && msg.contains("out of range") && msg.contains("line 1 column"),
        "{msg}"
    );
    // A bare NaN (alpha is indexed from 1: its second value is alpha[2]).
    let text = good().to_string().replace("[0.7,0.8]", "[0.7,NaN]");
    assert!(text.contains("NaN"));
    let e = run(&text).err().unwrap();
    assert!(
        matches!(&e, Error::BadNumber { family, index, .. } if family == "alpha" && index == "[2]"),
        "{e}"
    );
    assert!(e.to_string().contains("`alpha[2]`: values"), "{e}");
    assert!(e.to_string().contains("no NaN"), "{e}");
    // Infinity in a variance, and in an unindexed data point: the whole path is resolved.
    let text = good()
        .to_string()
        .replace("[0.01,0.02]", "[0.01,-Infinity]");
    let e = run(&text).err().unwrap();
    assert!(
        matches!(&e, Error::BadNumber { family, index, .. } if family == "x" && index == "[2].y"),
        "{e}"
    );
    assert!(e.to_string().contains("variances"), "{e}");
    let text = good()
        .to_string()
        .replace("\"target\":[1,1]", "\"target\":[1,1e400]");
    assert!(text.contains("1e400"), "{text}");
    let e = run(&text).err().unwrap();
    assert!(
        matches!(&e, Error::BadNumber { family, index, path, .. } if family == "target" && index == ".y" && path == "data.target[1]"),
        "{e}"
    );
    // A first index that needs a parameter: read from the file's params despite the bad number.
    let src = Source::new(
        "shift.lsq",
        "param K\nmeasured z[K..=K+2] : length\nconstraint c: z[K] = 1 m\n",
    );
    let json =
        r#"{"params": {"K": 5}, "measured": {"z": {"values": [1, 2, 3e999], "variance": 1}}}"#;
    let e = model::instantiate_files(&src, json, &HashMap::new(), Formulation::Lifted)
        .err()
        .unwrap();
    assert!(
        matches!(&e, Error::BadNumber { family, index, .. } if family == "z" && index == "[7]"),
        "{e}"
    );
    let mut j = good();
    j["measured"]["x"]["values"][1] = serde_json::json!([1]);
    let e = run(&j.to_string()).err().unwrap();
    assert!(
        matches!(&e, Error::BadValue { family, index, .. } if family == "x" && index == "[1]"),
        "{e}"
    );
    let mut j = good();
    j["measured"]["alpha"]["values"][1] = serde_json::json!("0.8");
    let e = run(&j.to_string()).err().unwrap();
    assert!(
        matches!(&e, Error::BadValue { family, index, .. } if family == "alpha" && index == "[2]"),
        "{e}"
    );
    assert!(e.to_string().contains("alpha[2]"), "{e}");
}

#[test]
fn negative_or_zero_variances_name_the_index() {
    let mut j = good();
    j["measured"]["x"]["variances"][2] = serde_json::json!([1e-2, -1.0]);
    let e = run(&j.to_string()).err().unwrap();
    assert!(
        matches!(&e, Error::BadVariance { family, index, value } if family == "x" && index == "[2].y" && *value == -1.0),
        "{e}"
    );
    assert!(e.to_string().contains("x[2].y"), "{e}");
    let mut j = good();
    j["measured"]["alpha"]["variance"] = serde_json::json!(0.0);
    let e = run(&j.to_string()).err().unwrap();
    assert!(
        matches!(&e, Error::BadVariance { family, index, .. } if family == "alpha" && index == "[1]"),
        "{e}"
    );
}

#[test]
fn missing_params_and_bad_params_are_reported() {
    let mut j = good();
    j["params"] = serde_json::json!({});
    let e = run(&j.to_string()).err().unwrap();
    assert!(
        matches!(&e, Error::MissingParams { family, param, .. } if family == "alpha" && param == "N"),
        "{e}"
    );
    let mut j = good();
    j["params"]["N"] = serde_json::json!(1.5);
    assert!(matches!(run(&j.to_string()), Err(Error::BadParam { name, .. }) if name == "N"));
    let mut j = good();
    j["params"]["N"] = serde_json::json!(0);
    j["measured"]["alpha"]["values"] = serde_json::json!([]);
    j["measured"]["x"]["values"] = serde_json::json!([[0, 0]]);
    j["measured"]["x"]["variances"] = serde_json::json!([1.0]);
    // Below the declared minimum (`param N` means N >= 1): rejected before any sizing.
    let e = run(&j.to_string()).err().unwrap();
    assert!(
        matches!(&e, Error::ParamBelowMinimum { name, value: 0, min: 1, .. } if name == "N"),
        "{e}"
    );
    assert!(e.to_string().contains("test.lsq:1"), "{e}");
}

#[test]
fn a_constant_constraint_that_fails_is_named() {
    let src = Source::new(
        "c.lsq",
        "measured a : angle\ndata t : length\nconstraint k: t = 2 m\nconstraint u: a = 0 rad\n",
    );
    let json = r#"{"measured": {"a": {"values": 0.1, "variance": 1}}, "data": {"t": 3}}"#;
    let e = model::instantiate_files(&src, json, &HashMap::new(), Formulation::Lifted)
        .err()
        .unwrap();
    assert!(
        matches!(&e, Error::ConstantConstraint { name, residual } if name == "k" && *residual == 1.0),
        "{e}"
    );
}

fn trellis(params: &str) -> Result<model::Instance, Error> {
    let src = Source::new(
        "models/vineyard_trellis.lsq",
        std::fs::read_to_string("models/vineyard_trellis.lsq").unwrap(),
    );
    let json = format!(
        r#"{{"params":{{"M":{params}}},"measured":{{"P":{{"values":[[0,0]],"variance":1e-4}}}}}}"#
    );
    model::instantiate_files(&src, &json, &HashMap::new(), Formulation::Lifted)
}

#[test]
fn huge_params_are_errors_not_overflows_or_huge_allocations() {
    // i64::MAX used to overflow `hi - lo + 1` (a panic in debug builds).
    let e = trellis("9223372036854775807").err().unwrap();
    assert!(
        matches!(&e, Error::TooManyInstances { family, lo: 0, hi: i64::MAX, .. } if family == "P"),
        "{e}"
    );
    let text = e.to_string();
    assert!(
        text.contains("`P[0..=M]`") && text.contains("M = 9223372036854775807"),
        "{text}"
    );
    assert!(text.contains("at most 10000000"), "{text}");
    // 10^12 used to abort allocating 16 TB before the array's length was compared.
    let e = trellis("1000000000000").err().unwrap();
    assert!(
        matches!(
            &e,
            Error::TooManyInstances {
                lo: 0,
                hi: 1_000_000_000_000,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("1000000000001 instances"), "{e}");
    // Just above the limit; and just below it, the short array is a length error (nothing
    // sized from M before the comparison).
    let e = trellis("10000000").err().unwrap();
    assert!(matches!(&e, Error::TooManyInstances { .. }), "{e}");
    let e = trellis("9999999").err().unwrap();
    assert!(
        matches!(&e, Error::WrongLength { family, expected: 10_000_000, found: 1, .. } if family == "P"),
        "{e}"
    );
}

/// Twenty families, each just under the per-family cap: every one is allowed alone, together
/// they are 200 million instances.
fn twenty_big_families() -> String {
    let mut text = String::from("param N >= 1\n");
    for k in 0..20 {
        text.push_str(&format!("measured a{k}[1..=N] : length\n"));
    }
    text.push_str("constraint c[n in 1..=N]: a0[n] = a1[n]\n");
    text
}

#[test]
fn many_families_under_the_per_family_cap_are_refused_in_all() {
    let src = Source::new("big.lsq", twenty_big_families());
    let checked = olivar::lang::load(&src, None).unwrap();
    let n = olivar::lang::MAX_INSTANCES - 1;
    let params = HashMap::from([("N".to_string(), n)]);
    // Checking (`olivar check --param N=...`) expands with placeholders: refused up front,
    // naming the total (20 families and one constraint case, each N instances) and the bound.
    let start = std::time::Instant::now();
    let e = model::summary(&checked, &params).err().unwrap();
    let Error::Lang(olivar::lang::Error::Diagnostics { diagnostics, .. }) = &e else {
        panic!("{e}");
    };
    assert_eq!(diagnostics.len(), 1);
    let text = format!(
        "{} {}",
        diagnostics[0].message(),
        diagnostics[0].help_text().unwrap_or_default()
    );
    let total = 21 * n;
    assert!(
        text.contains(&format!("{total} instances in all")) && text.contains("N = 9999999"),
        "{text}"
    );
    assert!(
        text.contains("50000000 a model may have")
            && text.contains("10000000 instances per family"),
        "{text}"
    );
    // A data file: refused before any section is read (a uniform variance would otherwise be
    // spread over every instance).
    let json = format!(
        r#"{{"params": {{"N": {n}}}, "measured": {{"a0": {{"values": [1], "variance": 1}}}}}}"#
    );
    let e = model::parse_data(&checked, &json, &HashMap::new())
        .err()
        .unwrap();
    assert!(
        matches!(&e, Error::TooManyInstancesInAll { total, .. } if *total == 20 * i128::from(n)),
        "{e}"
    );
    assert!(e.to_string().contains("at most 50000000"), "{e}");
    // Nothing was allocated from N: both refusals are immediate.
    assert!(start.elapsed() < std::time::Duration::from_secs(5));
    // Below the total the same model expands.
    let params = HashMap::from([("N".to_string(), 3)]);
    let s = model::summary(&checked, &params).unwrap();
    assert_eq!(s.inline.2, 60);
}

#[test]
fn params_below_their_minimum_are_named_with_the_declaration() {
    for v in ["-9223372036854775808", "0", "-3"] {
        let e = trellis(v).err().unwrap();
        assert!(
            matches!(&e, Error::ParamBelowMinimum { name, min: 1, .. } if name == "M"),
            "{e}"
        );
        let text = e.to_string();
        assert!(
            text.contains(&format!("`M` = {v}"))
                && text.contains("models/vineyard_trellis.lsq:9")
                && text.contains("param M >= 1"),
            "{text}"
        );
    }
    // A --param override is checked the same way.
    let src = Source::new("test.lsq", MODEL);
    let p: HashMap<String, i64> = [("N".to_string(), -1)].into();
    let e = model::instantiate_files(&src, &good().to_string(), &p, Formulation::Lifted)
        .err()
        .unwrap();
    assert!(
        matches!(&e, Error::ParamBelowMinimum { name, value: -1, .. } if name == "N"),
        "{e}"
    );
}

#[test]
fn range_overflow_and_missing_params_name_the_family_and_the_parameter() {
    let src = Source::new(
        "big.lsq",
        "param N\nmeasured x[0..=2*N] : length\nconstraint c: x[0] = 1 m\n",
    );
    let json = r#"{"params": {"N": 9223372036854775807}, "measured": {"x": {"values": [1], "variance": 1}}}"#;
    let e = model::instantiate_files(&src, json, &HashMap::new(), Formulation::Lifted)
        .err()
        .unwrap();
    assert!(
        matches!(&e, Error::RangeOverflow { family, range, .. } if family == "x" && range == "0..=2*N"),
        "{e}"
    );
    assert!(e.to_string().contains("N = 9223372036854775807"), "{e}");
    let json = r#"{"measured": {"x": {"values": [1], "variance": 1}}}"#;
    let e = model::instantiate_files(&src, json, &HashMap::new(), Formulation::Lifted)
        .err()
        .unwrap();
    assert!(
        matches!(&e, Error::MissingParams { family, param, .. } if family == "x" && param == "N"),
        "{e}"
    );
    assert!(e.to_string().contains("--param N="), "{e}");
}

#[test]
fn an_unknown_override_is_named_with_a_hint() {
    let src = Source::new("test.lsq", MODEL);
    for (given, hint) in [("X", None), ("n", Some("N"))] {
        let p: HashMap<String, i64> = [(given.to_string(), 3)].into();
        let e = model::instantiate_files(&src, &good().to_string(), &p, Formulation::Lifted)
            .err()
            .unwrap();
        assert!(
            matches!(&e, Error::UnknownParamGiven { name, suggestion, .. } if name == given && suggestion.as_deref() == hint),
            "{e}"
        );
        assert!(
            e.to_string().contains(&format!("no parameter `{given}`")),
            "{e}"
        );
    }
}

#[test]
fn a_constant_constraint_that_is_nan_is_named_not_dropped() {
    // `/tmp/audit/nanc.lsq`: sqrt(-1) is NaN, and NaN used to pass as "satisfied".
    let src = Source::new(
        "nanc.lsq",
        "measured a : angle\ndata t : length\nconstraint k: sqrt(t) = 1 m\nconstraint u: a = 0 rad\n",
    );
    let json = r#"{"measured":{"a":{"values":0.1,"variance":1}},"data":{"t":-1}}"#;
    for f in [Formulation::Lifted, Formulation::Inline] {
        let e = model::instantiate_files(&src, json, &HashMap::new(), f)
            .err()
            .unwrap();
        assert!(
            matches!(&e, Error::NonFiniteConstraint { name, residual } if name == "k" && residual.is_nan()),
            "{e}"
        );
        assert!(
            e.to_string().contains("`k`") && e.to_string().contains("NaN"),
            "{e}"
        );
    }
    // An indexed instance is named with its index, also for infinities (1 / 0).
    let src = Source::new(
        "inf.lsq",
        "param N\nmeasured a : angle\ndata t[1..=N] : length\nconstraint k[n in 1..=N]: 1 m / t[n] = 1 m\nconstraint u: a = 0 rad\n",
    );
    let json =
        r#"{"params":{"N":3},"measured":{"a":{"values":0.1,"variance":1}},"data":{"t":[1,0,1]}}"#;
    let e = model::instantiate_files(&src, json, &HashMap::new(), Formulation::Lifted)
        .err()
        .unwrap();
    assert!(
        matches!(&e, Error::NonFiniteConstraint { name, residual } if name == "k[2]" && residual.is_infinite()),
        "{e}"
    );
    // With t = 1 everywhere, k holds and is dropped as a constant.
    let json =
        r#"{"params":{"N":3},"measured":{"a":{"values":0.1,"variance":1}},"data":{"t":[1,1,1]}}"#;
    let inst = model::instantiate_files(&src, json, &HashMap::new(), Formulation::Lifted).unwrap();
    assert_eq!(inst.problem.num_constraints(), 1);
}

#[test]
fn a_byte_order_mark_is_accepted_and_duplicate_keys_are_named() {
    let text = format!("\u{feff}{}", good());
    assert!(run(&text).is_ok(), "{:?}", run(&text).err());
    // `alpha` given twice: serde_json would keep the second silently.
    let text = good().to_string().replacen(
        "\"alpha\":",
        "\"alpha\":{\"values\":[0.1,0.2],\"variance\":1.0},\"alpha\":",
        1,
    );
    let Err(e) = run(&text) else {
        panic!("a repeated family was accepted")
    };
    let e = e.to_string();
    assert!(e.contains("duplicate key `alpha`"), "{e}");
}

#[test]
fn one_value_for_every_member_is_the_same_as_listing_it() {
    let solved = |j: &serde_json::Value| {
        let inst = run(&j.to_string()).unwrap();
        let r = model::solve(&inst, &Default::default()).unwrap();
        serde_json::to_string(&r).unwrap()
    };
    let mut listed = good();
    listed["measured"]["alpha"]["values"] = serde_json::json!([0.7, 0.7]);
    listed["measured"]["x"]["values"] = serde_json::json!([[1, 2], [1, 2], [1, 2]]);
    let mut one = good();
    one["measured"]["alpha"] = serde_json::json!({"value": 0.7, "variance": 1e-4});
    let var = one["measured"]["x"]["variances"].clone();
    one["measured"]["x"] = serde_json::json!({"value": [1, 2], "variances": var});
    assert_eq!(solved(&one), solved(&listed));
    // Both, or neither, is an error naming the family; a point's value is a point.
    let mut both = good();
    both["measured"]["alpha"]["value"] = serde_json::json!(0.7);
    let e = run(&both.to_string()).err().unwrap().to_string();
    assert!(
        e.contains("`alpha`") && e.contains("exactly one of \"values\""),
        "{e}"
    );
    let mut scalar = good();
    scalar["measured"]["x"] = serde_json::json!({"value": 1.0, "variance": 1e-2});
    let e = run(&scalar.to_string()).err().unwrap().to_string();
    assert!(
        e.contains("`x`") && e.contains("a point must be written [x, y]"),
        "{e}"
    );
}
