//! Strict JSON parsing whose schema errors name the JSON pointer of the bad field (shared by
//! `crashfit.analysis/1` and `crashfit.study/1`).

use serde::de::DeserializeOwned;

use crate::validate::Problems;

/// Parse `text` as `T`; a schema error becomes one problem at the pointer of the bad field (an
/// unknown key is appended so that the pointer names it).
pub fn parse_json<T: DeserializeOwned>(text: &str) -> Result<T, Problems> {
    let de = &mut serde_json::Deserializer::from_str(text);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let message = e.inner().to_string();
        let mut problems = Problems::default();
        problems.push(pointer_of(e.path(), &message), message);
        problems
    })
}

/// Parse an already-decoded JSON value as `T` (the service's entry point), naming pointers the same way.
pub fn from_value<T: DeserializeOwned>(value: serde_json::Value) -> Result<T, Problems> {
    serde_path_to_error::deserialize(value).map_err(|e| {
        let message = e.inner().to_string();
        let mut problems = Problems::default();
        problems.push(pointer_of(e.path(), &message), message);
        problems
    })
}

fn pointer_of(path: &serde_path_to_error::Path, message: &str) -> String {
    use serde_path_to_error::Segment;
    let mut out = String::new();
    for seg in path.iter() {
        match seg {
            Segment::Seq { index } => out.push_str(&format!("/{index}")),
            Segment::Map { key } => out.push_str(&format!("/{}", escape(key))),
            Segment::Enum { .. } | Segment::Unknown => {}
        }
    }
    if let Some(rest) = message.strip_prefix("unknown field `") {
        if let Some(key) = rest.split('`').next() {
            let tail = format!("/{}", escape(key));
            if !out.ends_with(&tail) {
                out.push_str(&tail);
            }
        }
    }
    if out.is_empty() {
        out.push('/');
    }
    out
}

/// RFC 6901 escaping of one reference token.
fn escape(key: &str) -> String {
    key.replace('~', "~0").replace('/', "~1")
}

/// Prefix every pointer in `problems` with `base` (e.g. `/drag_factor`).
pub fn prefixed(problems: Problems, base: &str) -> Problems {
    Problems(
        problems
            .0
            .into_iter()
            .map(|mut p| {
                p.pointer = if p.pointer == "/" { base.to_string() } else { format!("{base}{}", p.pointer) };
                p
            })
            .collect(),
    )
}
