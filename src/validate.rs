//! Input problems, each naming the JSON pointer (RFC 6901) of the offending field, and the strict
//! JSON parsing every document goes through ([`parse_json`], [`from_value_collecting`]): a schema
//! error names the pointer of the bad field.

use serde::de::DeserializeOwned;
use serde::Serialize;
use serde_json::Value;

/// One invalid field: where it is and what is wrong with it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct FieldProblem {
    /// JSON pointer of the field in the submitted document, e.g. `/vehicles/0/mass_kg`.
    pub pointer: String,
    /// What is wrong, in words a user can act on.
    pub detail: String,
}

impl std::fmt::Display for FieldProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let pointer = if self.pointer.is_empty() { "/" } else { &self.pointer };
        write!(f, "{pointer}: {}", self.detail)
    }
}

/// The valid range of a number: `[min, max]`, or `(min, max]` when `min_exclusive`. The
/// validation and `GET /v1/limits` (which the web page sets its sliders from) read the same
/// constants of this type.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bounds {
    /// Smallest valid value (itself invalid when `min_exclusive`).
    pub min: f64,
    /// Largest valid value.
    pub max: f64,
    /// True when `min` itself is outside the range.
    pub min_exclusive: bool,
}

impl Bounds {
    /// `[min, max]`.
    pub const fn closed(min: f64, max: f64) -> Self {
        Self { min, max, min_exclusive: false }
    }

    /// `(min, max]`.
    pub const fn above(min: f64, max: f64) -> Self {
        Self { min, max, min_exclusive: true }
    }

    /// `[−limit, limit]`.
    pub const fn symmetric(limit: f64) -> Self {
        Self::closed(-limit, limit)
    }
}

/// Every problem found in one document; an empty list means valid.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(transparent)]
pub struct Problems(pub Vec<FieldProblem>);

impl Problems {
    /// Record a problem at `pointer`.
    pub fn push(&mut self, pointer: impl Into<String>, detail: impl Into<String>) {
        self.0.push(FieldProblem { pointer: pointer.into(), detail: detail.into() });
    }

    /// True when nothing is wrong.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Require a finite number in `[min, max]` (both inclusive).
    pub fn range(&mut self, pointer: &str, value: f64, min: f64, max: f64, unit: &str) {
        if !value.is_finite() {
            self.push(pointer, "must be a finite number");
        } else if value < min || value > max {
            self.push(pointer, format!("{value} {unit} is outside the valid range [{min}, {max}] {unit}"));
        }
    }

    /// Require a finite number strictly above `min` and at most `max`.
    pub fn above(&mut self, pointer: &str, value: f64, min: f64, max: f64, unit: &str) {
        if !value.is_finite() {
            self.push(pointer, "must be a finite number");
        } else if value <= min || value > max {
            self.push(pointer, format!("{value} {unit} is outside the valid range ({min}, {max}] {unit}"));
        }
    }

    /// Require a finite number inside `bounds` ([`Self::range`] or [`Self::above`]).
    pub fn within(&mut self, pointer: &str, value: f64, bounds: Bounds, unit: &str) {
        if bounds.min_exclusive {
            self.above(pointer, value, bounds.min, bounds.max, unit);
        } else {
            self.range(pointer, value, bounds.min, bounds.max, unit);
        }
    }

    /// Require a finite number (any value).
    pub fn finite(&mut self, pointer: &str, value: f64) {
        if !value.is_finite() {
            self.push(pointer, "must be a finite number");
        }
    }

    /// `Ok(())` when empty, the problems otherwise.
    pub fn into_result(self) -> Result<(), Problems> {
        if self.is_empty() {
            Ok(())
        } else {
            Err(self)
        }
    }
}

impl std::fmt::Display for Problems {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for (i, p) in self.0.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{p}")?;
        }
        Ok(())
    }
}

impl std::error::Error for Problems {}

/// Parse `text` as `T`; a syntax or schema error becomes one problem at the pointer of the bad
/// field (an unknown key is appended so that the pointer names it). The CLI's and the core's entry
/// point for every document.
pub fn parse_json<T: DeserializeOwned>(text: &str) -> Result<T, Problems> {
    let de = &mut serde_json::Deserializer::from_str(text);
    serde_path_to_error::deserialize(de).map_err(|e| one_problem(e.path(), e.inner().to_string()))
}

fn one_problem(path: &serde_path_to_error::Path, message: String) -> Problems {
    let mut problems = Problems::default();
    problems.push(pointer_of(path, &message).0, message);
    problems
}

/// Deserialize an already-decoded JSON document as `T` (the service's entry point), naming
/// pointers as [`parse_json`] does. Unknown keys are dropped and reported together with whatever
/// else is wrong, so that one answer names them all: `Ok` holds the document and the unknown-key
/// problems (empty when there were none); any other schema error, or more than `max_problems`
/// problems, ends the walk with `Err` of every problem found.
pub fn from_value_collecting<T: DeserializeOwned>(
    mut value: Value,
    max_problems: usize,
) -> Result<(T, Problems), Problems> {
    let mut problems = Problems::default();
    loop {
        match serde_path_to_error::deserialize::<_, T>(&value) {
            Ok(doc) => return Ok((doc, problems)),
            Err(e) => {
                let (pointer, unknown_key) = pointer_of(e.path(), &e.inner().to_string());
                problems.push(pointer.clone(), e.inner().to_string());
                // An unknown key can be dropped and the rest checked, so one answer names them all
                // (and the value problems behind them); any other schema error ends the walk.
                let removed = unknown_key.is_some_and(|key| remove_key(&mut value, &pointer, &key));
                if !removed || problems.0.len() >= max_problems {
                    return Err(problems);
                }
            }
        }
    }
}

/// JSON pointer (RFC 6901) of a serde path, and the unknown key the message names, if any. The
/// pointer names the unknown key itself (appended when the path stops at its object).
pub fn pointer_of(path: &serde_path_to_error::Path, message: &str) -> (String, Option<String>) {
    use serde_path_to_error::Segment;
    let mut out = String::new();
    for seg in path.iter() {
        match seg {
            Segment::Seq { index } => out.push_str(&format!("/{index}")),
            Segment::Map { key } => {
                out.push('/');
                out.push_str(&escape(key));
            }
            Segment::Enum { .. } | Segment::Unknown => {}
        }
    }
    let unknown = message.strip_prefix("unknown field `").and_then(|rest| rest.split('`').next()).map(String::from);
    if let Some(key) = &unknown {
        let tail = format!("/{}", escape(key));
        if !out.ends_with(&tail) {
            out.push_str(&tail);
        }
    }
    if out.is_empty() {
        out.push('/');
    }
    (out, unknown)
}

/// RFC 6901 escaping of one reference token.
fn escape(key: &str) -> String {
    key.replace('~', "~0").replace('/', "~1")
}

/// Remove `key` from the object at `pointer` (which names the key) or at its parent.
fn remove_key(value: &mut Value, pointer: &str, key: &str) -> bool {
    let parent = pointer.rsplit_once('/').map(|(p, _)| p).unwrap_or("");
    for at in [parent, pointer] {
        if let Some(obj) = value.pointer_mut(at).and_then(Value::as_object_mut) {
            if obj.remove(key).is_some() {
                return true;
            }
        }
    }
    false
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::document::CaseSpec;

    #[test]
    fn pointer_names_unknown_key_once() {
        let v: Value = serde_json::json!({"format": "crashfit.case/1", "bogus": 1});
        let e = serde_path_to_error::deserialize::<_, CaseSpec>(&v).unwrap_err();
        let (pointer, key) = pointer_of(e.path(), &e.inner().to_string());
        assert_eq!(pointer, "/bogus");
        assert_eq!(key.as_deref(), Some("bogus"));
    }

    #[test]
    fn pointer_escapes_an_unknown_key_once() {
        let v: Value = serde_json::json!({"format": "crashfit.case/1", "a/b~c": 1});
        let e = serde_path_to_error::deserialize::<_, CaseSpec>(&v).unwrap_err();
        assert_eq!(pointer_of(e.path(), &e.inner().to_string()).0, "/a~1b~0c");
    }
}
