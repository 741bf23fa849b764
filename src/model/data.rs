//! The data file (JSON): parameters and each family's values and variances, validated against
//! a checked model with errors that name the family and the index.

use std::collections::HashMap;

use serde_json::Value;

use super::Error;
use crate::lang::{CheckedModel, FamilyValues, Inputs, Kind, Role};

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
    let root: Value = serde_json::from_str(json).map_err(|e| Error::Json(e.to_string()))?;
    let Value::Object(root) = root else {
        return Err(Error::Json("the data file must hold a JSON object".into()));
    };
    for key in root.keys() {
        if key != "params" && !SECTIONS.iter().any(|s| s.0 == key) {
            return Err(Error::UnknownSection(key.clone()));
        }
    }
    let mut inputs = Inputs::default();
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
            inputs.params.insert(k.clone(), i);
        }
    }
    for (k, v) in params {
        inputs.params.insert(k.clone(), *v);
    }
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
            if fam.role != role {
                return Err(Error::WrongSection {
                    name: name.clone(),
                    declared: fam.role.keyword().into(),
                    section: section.into(),
                });
            }
            let (lo, count) = family_extent(model, name, &inputs.params)?;
            let rows = if fam.kind == Kind::Point { 2 } else { 1 };
            let indexed = fam.range.is_some();
            let (values, variances) = match (role, v) {
                (Role::Measured, Value::Object(o)) => {
                    for key in o.keys() {
                        if !["values", "variances", "variance"].contains(&key.as_str()) {
                            return Err(Error::Json(format!(
                                "measured family `{name}`: unknown key \"{key}\" (expected values, variances or variance)"
                            )));
                        }
                    }
                    let vals = o.get("values").ok_or_else(|| {
                        Error::Json(format!("measured family `{name}` has no \"values\""))
                    })?;
                    let values = flatten(name, vals, indexed, lo, count, rows, "values")?;
                    let variances = match (o.get("variances"), o.get("variance")) {
                        (Some(vs), None) => {
                            flatten(name, vs, indexed, lo, count, rows, "variances")?
                        }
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
                                family: name.clone(),
                                index: index_text(indexed, lo, k, rows),
                                value: var,
                            });
                        }
                    }
                    (values, variances)
                }
                (Role::Measured, _) => {
                    return Err(Error::Json(format!(
                        "measured family `{name}` must be an object {{\"values\": [...], \"variances\": [...]}}"
                    )));
                }
                (_, v) => (
                    flatten(name, v, indexed, lo, count, rows, "values")?,
                    Vec::new(),
                ),
            };
            inputs
                .families
                .insert(name.clone(), FamilyValues { values, variances });
        }
    }
    Ok(inputs)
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

/// First index and instance count of a family for the given parameters.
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
    let Some(r) = &fam.range else {
        return Ok((0, 1));
    };
    let lo = int_value(&r.lo, params).ok_or_else(|| Error::MissingParams(name.into()))?;
    let hi = int_value(&r.hi, params).ok_or_else(|| Error::MissingParams(name.into()))?;
    let hi = if r.inclusive { hi } else { hi - 1 };
    Ok((lo, if hi >= lo { (hi - lo + 1) as usize } else { 0 }))
}

fn int_value(e: &crate::lang::Expr, params: &HashMap<String, i64>) -> Option<i64> {
    use crate::lang::{BinOp, ExprKind};
    match &e.kind {
        ExprKind::Num { value, .. } => Some(*value as i64),
        ExprKind::Name(id) => params.get(&id.name).copied(),
        ExprKind::Neg(a) => int_value(a, params)?.checked_neg(),
        ExprKind::Bin(op, a, b) => {
            let (x, y) = (int_value(a, params)?, int_value(b, params)?);
            match op {
                BinOp::Add => x.checked_add(y),
                BinOp::Sub => x.checked_sub(y),
                _ => x.checked_mul(y),
            }
        }
        _ => None,
    }
}

fn number(name: &str, v: &Value, at: &str, what: &str) -> Result<f64, Error> {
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
    what: &str,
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
            if what == "variances" {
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
    what: &str,
) -> Result<Vec<f64>, Error> {
    let mut out = Vec::with_capacity(count * rows);
    if !indexed {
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
            what: what.into(),
            expected: count,
            found: a.len(),
            first: lo,
        });
    }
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
