//! The data file (JSON): parameters and each family's values and variances, validated against
//! a checked model with errors that name the family and the index.

use std::collections::HashMap;

use serde_json::Value;

use super::{Error, ValueList};
use crate::lang::{
    CheckedModel, FamilyValues, Inputs, Kind, MAX_INSTANCES, MAX_TOTAL_INSTANCES, Role,
};

const SECTIONS: &[(&str, Role)] = &[
    ("measured", Role::Measured),
    ("free", Role::Free),
    ("fixed", Role::Fixed),
    ("data", Role::Data),
];

/// Read a data file's JSON text into expansion inputs for `model`.
///
/// `params` from the caller override the file's `"params"`.
pub fn parse_data(
    model: &CheckedModel,
    json: &str,
    params: &HashMap<String, i64>,
) -> Result<Inputs, Error> {
    let root = read_json(model, json, params)?;
    let Value::Object(root) = root else {
        return Err(Error::Json("the data file must hold a JSON object".into()));
    };
    for key in root.keys() {
        if key != "params" && !SECTIONS.iter().any(|s| s.0 == key) {
            return Err(Error::UnknownSection(key.clone()));
        }
    }
    let mut inputs = Inputs {
        params: read_params(model, &root, params)?,
        ..Inputs::default()
    };
    let in_both = |name: &str| {
        Error::Json(format!(
            "free family `{name}` appears in both \"free\" and \"fixed\": give it in one (\"fixed\" holds it at the values given)"
        ))
    };
    for &(section, role) in SECTIONS {
        let Some(sec) = root.get(section) else {
            continue;
        };
        let Value::Object(sec) = sec else {
            return Err(Error::Json(format!("\"{section}\" must be an object")));
        };
        for (name, v) in sec {
            let Some(fam) = model.family(name) else {
                return Err(Error::UnknownFamily {
                    section: section.into(),
                    name: name.clone(),
                });
            };
            // A free family in "fixed" is held at the values given (e.g. a gauge unknown that
            // a data set knows).
            let held = role == Role::Fixed && fam.role == Role::Free;
            if fam.role != role && !held {
                return Err(Error::WrongSection {
                    name: name.clone(),
                    declared: fam.role.keyword().into(),
                    section: section.into(),
                });
            }
            if held && inputs.families.contains_key(name.as_str()) {
                return Err(in_both(name));
            }
            let (lo, count) = family_extent(model, name, &inputs.params)?;
            let rows = if fam.kind == Kind::Point { 2 } else { 1 };
            let indexed = !fam.ranges.is_empty();
            let (values, variances) = match (role, v) {
                (Role::Measured, Value::Object(o)) => {
                    measured_lists(name, o, indexed, lo, count, rows)?
                }
                (Role::Measured, _) => {
                    return Err(Error::Json(format!(
                        "measured family `{name}` must be an object {{\"values\": [...], \"variances\": [...]}}"
                    )));
                }
                (_, v) => (
                    flatten(name, v, indexed, lo, count, rows, ValueList::Values)?,
                    Vec::new(),
                ),
            };
            if held {
                inputs.held.push(name.clone());
            } else if role == Role::Free && inputs.held.contains(name) {
                return Err(in_both(name));
            }
            inputs
                .families
                .insert(name.clone(), FamilyValues { values, variances });
        }
    }
    Ok(inputs)
}

/// The parameters: the file's `"params"`, overridden by the caller's `params`, each at
/// least its declared minimum, and the families they size within
/// [`MAX_TOTAL_INSTANCES`] together.
fn read_params(
    model: &CheckedModel,
    root: &serde_json::Map<String, Value>,
    params: &HashMap<String, i64>,
) -> Result<HashMap<String, i64>, Error> {
    let mut values = HashMap::new();
    if let Some(p) = root.get("params") {
        let Value::Object(p) = p else {
            return Err(Error::Json(
                "\"params\" must be an object of integers".into(),
            ));
        };
        for (k, v) in p {
            if !model.params.iter().any(|d| d.name.name == *k) {
                return Err(Error::UnknownParam(k.clone()));
            }
            let Some(i) = v.as_i64() else {
                return Err(Error::BadParam {
                    name: k.clone(),
                    value: v.to_string(),
                });
            };
            values.insert(k.clone(), i);
        }
    }
    for (k, v) in params {
        if !model.params.iter().any(|d| d.name.name == *k) {
            return Err(unknown_param_given(model, k));
        }
        values.insert(k.clone(), *v);
    }
    // Every value must respect its declared minimum before anything is sized from it.
    for d in &model.params {
        if let Some(&value) = values.get(&d.name.name)
            && value < d.min
        {
            let (line, _) = model.source.line_col(d.name.span.offset);
            return Err(Error::ParamBelowMinimum {
                name: d.name.name.clone(),
                value,
                min: d.min,
                declared: format!("{}:{line}", model.source.name),
            });
        }
    }
    // The families together, before any section is read (a uniform "variance" is spread
    // over every instance).
    let mut total = 0i128;
    for fam in &model.families {
        if let Ok((_, count)) = family_extent(model, &fam.name.name, &values) {
            total += count as i128;
        }
    }
    if total > i128::from(MAX_TOTAL_INSTANCES) {
        return Err(Error::TooManyInstancesInAll {
            total,
            params: param_text(&values),
        });
    }
    Ok(values)
}

/// A measured family's entry `{"values": [...], "variances": [...]}` (or one `"value"`, one
/// `"variance"` for all), every variance finite and positive.
fn measured_lists(
    name: &str,
    o: &serde_json::Map<String, Value>,
    indexed: bool,
    lo: i64,
    count: usize,
    rows: usize,
) -> Result<(Vec<f64>, Vec<f64>), Error> {
    for key in o.keys() {
        if !["values", "value", "variances", "variance"].contains(&key.as_str()) {
            return Err(Error::Json(format!(
                "measured family `{name}`: unknown key \"{key}\" (expected values or value, variances or variance)"
            )));
        }
    }
    let values = match (o.get("values"), o.get("value")) {
        (Some(vals), None) => flatten(name, vals, indexed, lo, count, rows, ValueList::Values)?,
        // One observation for every member (e.g. a zero offset of every tree from its row's
        // line).
        (None, Some(v)) => flatten(name, v, false, lo, 1, rows, ValueList::Value)?.repeat(count),
        _ => {
            return Err(Error::Json(format!(
                "measured family `{name}` needs exactly one of \"values\" (per member) or \"value\" (for all)"
            )));
        }
    };
    let variances = match (o.get("variances"), o.get("variance")) {
        (Some(vs), None) => flatten(name, vs, indexed, lo, count, rows, ValueList::Variances)?,
        (None, Some(v)) => {
            let Some(x) = v.as_f64() else {
                return Err(Error::Json(format!(
                    "measured family `{name}`: \"variance\" must be a number"
                )));
            };
            vec![x; count * rows]
        }
        _ => {
            return Err(Error::Json(format!(
                "measured family `{name}` needs exactly one of \"variances\" (per value) or \"variance\" (for all)"
            )));
        }
    };
    for (k, &var) in variances.iter().enumerate() {
        if !(var.is_finite() && var > 0.0) {
            return Err(Error::BadVariance {
                family: name.to_string(),
                index: index_text(indexed, lo, k, rows),
                value: var,
            });
        }
    }
    Ok((values, variances))
}

/// Parse the JSON text; a syntax error inside a family's entry is reported with the family and
/// index (and the JSON path, line and column), not by line and column only.
fn read_json(
    model: &CheckedModel,
    json: &str,
    params: &HashMap<String, i64>,
) -> Result<Value, Error> {
    // A byte-order mark is accepted; a repeated key (which `Value` would keep the last of)
    // is refused naming it.
    let json = crate::json::strip_bom(json);
    let mut de = serde_json::Deserializer::from_str(json);
    let err = match serde_path_to_error::deserialize::<_, Value>(&mut de) {
        Ok(v) => match de.end() {
            Ok(()) => {
                crate::json::check_no_duplicates(json).map_err(|e| Error::Json(e.to_string()))?;
                return Ok(v);
            }
            Err(e) => return Err(Error::Json(e.to_string())),
        },
        Err(e) => e,
    };
    let path = err.path().clone();
    let inner = err.into_inner();
    let (line, column) = (inner.line(), inner.column());
    let text = inner.to_string();
    let mut reason = text
        .strip_suffix(&format!(" at line {line} column {column}"))
        .unwrap_or(&text)
        .to_string();
    // The token where parsing stopped (serde_json's column is 1-based and points at it or just
    // past it).
    let rest = json
        .lines()
        .nth(line.saturating_sub(1))
        .and_then(|l| l.get(column.saturating_sub(1)..))
        .unwrap_or("");
    let bare = ["NaN", "Infinity", "-Infinity", "inf", "-inf", "nan"];
    if reason.starts_with("number out of range") {
        reason = "number out of range: not representable as a finite 64-bit float (values must be finite)".into();
    } else if bare
        .iter()
        .any(|b| rest.starts_with(b) || rest.get(1..).is_some_and(|r| r.starts_with(b)))
    {
        reason =
            format!("{reason}: JSON has no NaN or Infinity, and values must be finite numbers");
    }
    use serde_path_to_error::Segment;
    let segs: Vec<&Segment> = path.iter().collect();
    let key = |i: usize| match segs.get(i) {
        Some(Segment::Map { key }) => Some(key.as_str()),
        _ => None,
    };
    let seq = |i: usize| match segs.get(i) {
        Some(Segment::Seq { index }) => Some(*index),
        _ => None,
    };
    let located = (|| {
        let section = key(0)?;
        let role = SECTIONS.iter().find(|s| s.0 == section)?.1;
        let family = key(1)?;
        let fam = model.family(family)?;
        let (what, at) = if role == Role::Measured {
            (key(2)?.to_string(), 3)
        } else {
            ("values".to_string(), 2)
        };
        let rows = if fam.kind == Kind::Point { 2 } else { 1 };
        let (entry, comp) = match fam.ranges.first() {
            Some(_) if what != "variance" => (seq(at), seq(at + 1)),
            _ => (None, seq(at)),
        };
        let comp = match (rows, comp) {
            (2, Some(0)) => ".x",
            (2, Some(1)) => ".y",
            _ => "",
        };
        let index = match (fam.ranges.as_slice(), entry) {
            ([r], Some(k)) => match int_value(&r.lo, &lenient_params(json, params)) {
                Ok(lo) => format!("[{}]{comp}", i128::from(lo) + k as i128),
                Err(_) => format!("[entry {k}]{comp}"),
            },
            _ => comp.to_string(),
        };
        Some((family.to_string(), index, what))
    })();
    match located {
        Some((family, index, what)) => Err(Error::BadNumber {
            family,
            index,
            path: path.to_string(),
            reason: format!("{what}: {reason}"),
            line,
            column,
        }),
        None => Err(Error::Json(format!("{text} (at {path})"))),
    }
}

/// The file's integer params (overridden by `params`) read from a document that does not
/// fully parse: the other sections are skipped unconverted, so a number out of f64 range
/// elsewhere does not stop it (a bare `NaN` does: then only `params` are returned).
fn lenient_params(json: &str, params: &HashMap<String, i64>) -> HashMap<String, i64> {
    // Unknown fields of a derived struct are skipped with `IgnoredAny`, which scans numbers
    // without converting them.
    #[derive(serde::Deserialize)]
    struct Params {
        #[serde(default)]
        params: HashMap<String, Value>,
    }
    let mut out = HashMap::new();
    if let Ok(p) = serde_json::from_str::<Params>(json) {
        for (k, v) in p.params {
            if let Some(i) = v.as_i64() {
                out.insert(k, i);
            }
        }
    }
    out.extend(params.iter().map(|(k, v)| (k.clone(), *v)));
    out
}

fn index_text(indexed: bool, lo: i64, flat: usize, rows: usize) -> String {
    let comp = if rows == 2 {
        if flat.is_multiple_of(2) { ".x" } else { ".y" }
    } else {
        ""
    };
    if indexed {
        format!("[{}]{comp}", lo + (flat / rows) as i64)
    } else {
        comp.to_string()
    }
}

/// The error for a parameter given to a model that does not declare it, with the closest
/// declared name as a hint.
pub fn unknown_param_given(model: &CheckedModel, name: &str) -> Error {
    let suggestion =
        crate::lang::closest_name(name, model.params.iter().map(|p| p.name.name.as_str()))
            .map(str::to_string);
    Error::UnknownParamGiven {
        name: name.into(),
        file: model.source.name.clone(),
        suggestion,
    }
}

fn param_text(params: &HashMap<String, i64>) -> String {
    let mut v: Vec<_> = params.iter().collect();
    v.sort();
    let t: Vec<String> = v.iter().map(|(k, v)| format!("{k} = {v}")).collect();
    if t.is_empty() {
        "no parameters".into()
    } else {
        t.join(", ")
    }
}

/// First index and instance count of a family for the given parameters, with checked
/// arithmetic and at most [`MAX_INSTANCES`] instances (so that nothing huge is allocated).
fn family_extent(
    model: &CheckedModel,
    name: &str,
    params: &HashMap<String, i64>,
) -> Result<(i64, usize), Error> {
    let Some(fam) = model.family(name) else {
        return Err(Error::UnknownFamily {
            section: "?".into(),
            name: name.into(),
        });
    };
    if fam.ranges.is_empty() {
        return Ok((0, 1));
    }
    // Several dimensions: values are listed row-major, so only the total count matters.
    let mut first = 0;
    let mut total: i128 = 1;
    for (d, r) in fam.ranges.iter().enumerate() {
        let (lo, count) = range_extent(model, name, r, params)?;
        if d == 0 {
            first = lo;
        }
        total *= count as i128;
    }
    if total > i128::from(MAX_INSTANCES) {
        let r = &fam.ranges[0];
        return Err(Error::TooManyInstances {
            family: name.into(),
            range: model
                .source
                .text
                .get(
                    r.span.offset..{
                        let s = r.span.join(fam.ranges[fam.ranges.len() - 1].span);
                        s.offset + s.len
                    },
                )
                .unwrap_or("?")
                .to_string(),
            lo: 0,
            hi: (total - 1).min(i128::from(i64::MAX)) as i64,
            params: param_text(params),
        });
    }
    Ok((first, total as usize))
}

/// First index and count of one dimension's range.
fn range_extent(
    model: &CheckedModel,
    name: &str,
    r: &crate::lang::Range,
    params: &HashMap<String, i64>,
) -> Result<(i64, usize), Error> {
    let range = model
        .source
        .text
        .get(r.span.offset..r.span.offset + r.span.len)
        .unwrap_or("?")
        .to_string();
    let bound = |e: &crate::lang::Expr| {
        int_value(e, params).map_err(|err| match err {
            IntError::Missing(param) => Error::MissingParams {
                family: name.into(),
                range: range.clone(),
                param,
            },
            IntError::Overflow => Error::RangeOverflow {
                family: name.into(),
                range: range.clone(),
                params: param_text(params),
            },
        })
    };
    let lo = bound(&r.lo)?;
    let hi = bound(&r.hi)?;
    // An exclusive range ending at i64::MIN is empty.
    let last = if r.inclusive {
        Some(hi)
    } else {
        hi.checked_sub(1)
    };
    let count = match last {
        Some(h) if h >= lo => i128::from(h) - i128::from(lo) + 1,
        _ => 0,
    };
    if count > i128::from(MAX_INSTANCES) {
        return Err(Error::TooManyInstances {
            family: name.into(),
            range,
            lo,
            hi: last.unwrap_or(hi),
            params: param_text(params),
        });
    }
    Ok((lo, count as usize))
}

enum IntError {
    /// The expression reads a parameter without a value.
    Missing(String),
    /// The arithmetic overflows i64.
    Overflow,
}

fn int_value(e: &crate::lang::Expr, params: &HashMap<String, i64>) -> Result<i64, IntError> {
    use crate::lang::{BinOp, ExprKind};
    match &e.kind {
        ExprKind::Num { value, .. } => {
            if value.abs() > 1e15 {
                return Err(IntError::Overflow);
            }
            Ok(*value as i64)
        }
        ExprKind::Name(id) => params
            .get(&id.name)
            .copied()
            .ok_or_else(|| IntError::Missing(id.name.clone())),
        ExprKind::Neg(a) => int_value(a, params)?
            .checked_neg()
            .ok_or(IntError::Overflow),
        ExprKind::Bin(op, a, b) => {
            let (x, y) = (int_value(a, params)?, int_value(b, params)?);
            match op {
                BinOp::Add => x.checked_add(y),
                BinOp::Sub => x.checked_sub(y),
                _ => x.checked_mul(y),
            }
            .ok_or(IntError::Overflow)
        }
        // The checker admits only the forms above in a range.
        _ => Err(IntError::Overflow),
    }
}

fn number(name: &str, v: &Value, at: &str, what: ValueList) -> Result<f64, Error> {
    let Some(x) = v.as_f64() else {
        return Err(Error::BadValue {
            family: name.into(),
            index: at.into(),
            reason: format!("{what} must be a number, found {v}"),
        });
    };
    if !x.is_finite() {
        return Err(Error::BadValue {
            family: name.into(),
            index: at.into(),
            reason: format!("{what} is not finite"),
        });
    }
    Ok(x)
}

fn one(
    name: &str,
    v: &Value,
    at: &str,
    rows: usize,
    what: ValueList,
    out: &mut Vec<f64>,
) -> Result<(), Error> {
    if rows == 1 {
        out.push(number(name, v, at, what)?);
        return Ok(());
    }
    match v {
        Value::Array(a) if a.len() == 2 => {
            out.push(number(name, &a[0], &format!("{at}.x"), what)?);
            out.push(number(name, &a[1], &format!("{at}.y"), what)?);
            Ok(())
        }
        Value::Number(x) => {
            // One variance for both components of a point.
            let x = number(name, &Value::Number(x.clone()), at, what)?;
            if what == ValueList::Variances {
                out.extend([x, x]);
                Ok(())
            } else {
                Err(Error::BadValue {
                    family: name.into(),
                    index: at.into(),
                    reason: "a point must be written [x, y]".into(),
                })
            }
        }
        _ => Err(Error::BadValue {
            family: name.into(),
            index: at.into(),
            reason: format!("a point must be written [x, y], found {v}"),
        }),
    }
}

fn flatten(
    name: &str,
    v: &Value,
    indexed: bool,
    lo: i64,
    count: usize,
    rows: usize,
    what: ValueList,
) -> Result<Vec<f64>, Error> {
    if !indexed {
        let mut out = Vec::with_capacity(rows);
        one(name, v, "", rows, what, &mut out)?;
        return Ok(out);
    }
    let Value::Array(a) = v else {
        return Err(Error::BadValue {
            family: name.into(),
            index: String::new(),
            reason: format!("{what} of an indexed family must be an array"),
        });
    };
    if a.len() != count {
        return Err(Error::WrongLength {
            family: name.into(),
            what,
            expected: count,
            found: a.len(),
            first: lo,
        });
    }
    // Sized only now that the array is known to hold `count` entries.
    let mut out = Vec::with_capacity(count * rows);
    for (k, x) in a.iter().enumerate() {
        one(
            name,
            x,
            &format!("[{}]", lo + k as i64),
            rows,
            what,
            &mut out,
        )?;
    }
    Ok(out)
}
