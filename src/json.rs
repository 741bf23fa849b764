//! Strict JSON reading shared by every JSON reader (grove, measurement set, corners, model
//! data, scan-log header): a UTF-8 byte-order mark is accepted, a key repeated in one object
//! is refused naming the key, an unknown key is refused naming the nearest valid one (the
//! target types use `deny_unknown_fields`), and every error carries the JSON path, line and
//! column.

use serde::de::{self, DeserializeOwned, Deserializer, MapAccess, SeqAccess, Visitor};
use std::collections::HashSet;
use std::fmt;

/// A JSON document that could not be read strictly.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{}{message}", if path.is_empty() { String::new() } else { format!("{path}: ") })]
pub struct Error {
    /// JSON path of the offending value (`corridors[2].cells[4].gamma`; empty for the
    /// document itself).
    pub path: String,
    /// What is wrong, with line and column, and a hint where one helps.
    pub message: String,
}

/// The text without a leading UTF-8 byte-order mark (which some editors write).
pub fn strip_bom(text: &str) -> &str {
    text.strip_prefix('\u{feff}').unwrap_or(text)
}

/// Parse `text` as a `T` strictly (see the module docs).
pub fn from_str<T: DeserializeOwned>(text: &str) -> Result<T, Error> {
    let text = strip_bom(text);
    check_no_duplicates(text)?;
    let mut de = serde_json::Deserializer::from_str(text);
    let value: T = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let path = e.path().to_string();
        let message = explain(&e.into_inner().to_string());
        Error {
            path: if path == "." { String::new() } else { path },
            message,
        }
    })?;
    de.end().map_err(|e| Error {
        path: String::new(),
        message: e.to_string(),
    })?;
    Ok(value)
}

/// Refuse a key repeated within one object anywhere in the document (serde_json keeps the
/// last silently when reading into maps or [`serde_json::Value`]).
pub fn check_no_duplicates(text: &str) -> Result<(), Error> {
    let text = strip_bom(text);
    let mut de = serde_json::Deserializer::from_str(text);
    serde_path_to_error::deserialize::<_, NoDuplicates>(&mut de)
        .map(|_| ())
        .map_err(|e| {
            let path = e.path().to_string();
            Error {
                path: if path == "." { String::new() } else { path },
                message: e.into_inner().to_string(),
            }
        })
}

/// Add a "did you mean" to serde's unknown-field and unknown-variant messages
/// (`unknown field `fictitous`, expected one of `rows`, ..., `fictitious``).
fn explain(message: &str) -> String {
    for kind in ["unknown field `", "unknown variant `"] {
        let Some(start) = message.find(kind) else {
            continue;
        };
        let rest = &message[start + kind.len()..];
        let Some(end) = rest.find('`') else {
            continue;
        };
        let name = &rest[..end];
        let Some(exp) = rest.find("expected") else {
            continue;
        };
        // The valid names are the backquoted words after "expected".
        let valid: Vec<&str> = rest[exp..].split('`').skip(1).step_by(2).collect();
        if let Some(near) = crate::lang::closest_name(name, valid.iter().copied()) {
            return format!("{message} (did you mean `{near}`?)");
        }
    }
    message.to_string()
}

/// Deserializes any JSON value, failing on a repeated key.
struct NoDuplicates;

impl<'de> de::Deserialize<'de> for NoDuplicates {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(NoDuplicatesVisitor)
    }
}

struct NoDuplicatesVisitor;

impl<'de> Visitor<'de> for NoDuplicatesVisitor {
    type Value = NoDuplicates;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("any JSON value")
    }

    fn visit_bool<E: de::Error>(self, _: bool) -> Result<NoDuplicates, E> {
        Ok(NoDuplicates)
    }
    fn visit_i64<E: de::Error>(self, _: i64) -> Result<NoDuplicates, E> {
        Ok(NoDuplicates)
    }
    fn visit_u64<E: de::Error>(self, _: u64) -> Result<NoDuplicates, E> {
        Ok(NoDuplicates)
    }
    fn visit_f64<E: de::Error>(self, _: f64) -> Result<NoDuplicates, E> {
        Ok(NoDuplicates)
    }
    fn visit_str<E: de::Error>(self, _: &str) -> Result<NoDuplicates, E> {
        Ok(NoDuplicates)
    }
    fn visit_unit<E: de::Error>(self) -> Result<NoDuplicates, E> {
        Ok(NoDuplicates)
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<NoDuplicates, A::Error> {
        while seq.next_element::<NoDuplicates>()?.is_some() {}
        Ok(NoDuplicates)
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<NoDuplicates, A::Error> {
        let mut seen: HashSet<String> = HashSet::new();
        while let Some(key) = map.next_key::<String>()? {
            if seen.contains(&key) {
                return Err(de::Error::custom(format!(
                    "duplicate key `{key}` (each key may appear once in an object)"
                )));
            }
            map.next_value::<NoDuplicates>()?;
            seen.insert(key);
        }
        Ok(NoDuplicates)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct S {
        rows: usize,
        #[serde(default)]
        fictitious: Vec<usize>,
    }

    #[test]
    fn bom_is_accepted() {
        let s: S = from_str("\u{feff}{\"rows\": 2}").unwrap();
        assert_eq!(s.rows, 2);
    }

    #[test]
    fn duplicate_keys_are_named() {
        let e = from_str::<S>("{\"rows\": 2, \"rows\": 3}").unwrap_err();
        assert!(
            e.message.contains("duplicate") && e.message.contains("`rows`"),
            "{e}"
        );
        let e = check_no_duplicates("{\"a\": [{\"b\": 1, \"c\": 2, \"b\": 3}]}").unwrap_err();
        assert!(e.message.contains("`b`"), "{e}");
        assert!(e.path.starts_with("a[0]"), "{e}");
    }

    #[test]
    fn unknown_keys_suggest_the_nearest() {
        let e = from_str::<S>("{\"rows\": 2, \"fictitous\": []}").unwrap_err();
        assert!(e.message.contains("did you mean `fictitious`"), "{e}");
        let e = from_str::<S>("{\"rows\": 2, \"zzzzzzzz\": []}").unwrap_err();
        assert!(e.message.contains("unknown field `zzzzzzzz`"), "{e}");
        assert!(!e.message.contains("did you mean"), "{e}");
    }

    #[test]
    fn trailing_text_is_refused() {
        assert!(from_str::<S>("{\"rows\": 2} x").is_err());
    }
}
