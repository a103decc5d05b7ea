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

/// Schema problems collected at most before giving up on one document.
pub const MAX_SCHEMA_PROBLEMS: usize = 64;

/// Why a text is not a JSON document crashfit accepts.
#[derive(Debug)]
pub enum JsonError {
    /// Not JSON: a syntax error, trailing characters after the document, nesting too deep.
    /// `line` and `column` are 1-based.
    Syntax {
        /// What is wrong, without the position.
        detail: String,
        /// Line of the error.
        line: usize,
        /// Column of the error.
        column: usize,
    },
    /// Well-formed JSON that no document can be: a key given twice in one object, or a number
    /// that overflows a 64-bit float, named by pointer (with the position in the detail).
    Invalid(Problems),
}

impl JsonError {
    /// The error as problems: a syntax error at `/`, with its position in the detail.
    pub fn into_problems(self) -> Problems {
        match self {
            JsonError::Invalid(p) => p,
            JsonError::Syntax { detail, line, column } => {
                let mut p = Problems::default();
                p.push("/", format!("{detail} at line {line} column {column}"));
                p
            }
        }
    }
}

/// Parse `text` as one JSON value, strictly: a key repeated in an object (which a lenient parser
/// resolves silently, last one winning) and anything but whitespace after the value are errors.
/// The one JSON reader of the CLI, the core and the service.
pub fn parse_value(text: &str) -> Result<Value, JsonError> {
    let failed_at = std::cell::RefCell::new(None);
    let mut de = serde_json::Deserializer::from_str(text);
    let parsed =
        serde::de::DeserializeSeed::deserialize(StrictValue { at: &Path::Root, failed_at: &failed_at }, &mut de)
            .and_then(|v| de.end().map(|()| v));
    parsed.map_err(|e| {
        let message = e.to_string();
        let detail = message.rsplit_once(" at line ").map(|(m, _)| m.to_string()).unwrap_or(message);
        let pointer = failed_at.into_inner();
        let position = format!("line {} column {}", e.line(), e.column().max(1));
        if detail.starts_with("duplicate key") || detail.starts_with("number out of range") {
            let mut problems = Problems::default();
            let detail = if detail.starts_with("number") {
                "must be a finite number (this one overflows a 64-bit float)".to_string()
            } else {
                detail
            };
            problems.push(pointer.unwrap_or_else(|| "/".into()), format!("{detail} ({position})"));
            JsonError::Invalid(problems)
        } else {
            // serde_json counts columns from 1, but says 0 before the first character of a
            // line (an empty body); the answer's columns are 1-based throughout.
            JsonError::Syntax { detail, line: e.line(), column: e.column().max(1) }
        }
    })
}

/// Where a value being parsed sits, for the pointer of an error (built only on failure).
enum Path<'a> {
    Root,
    Key(&'a Path<'a>, &'a str),
    Index(&'a Path<'a>, usize),
}

impl Path<'_> {
    fn pointer(&self) -> String {
        match self {
            Path::Root => String::new(),
            Path::Key(parent, key) => format!("{}/{}", parent.pointer(), escape(key)),
            Path::Index(parent, i) => format!("{}/{i}", parent.pointer()),
        }
    }
}

/// A [`Value`] seed that refuses duplicate keys and records the pointer of the innermost value
/// that failed.
struct StrictValue<'a> {
    at: &'a Path<'a>,
    failed_at: &'a std::cell::RefCell<Option<String>>,
}

impl StrictValue<'_> {
    fn record(&self, at: &Path<'_>) {
        let mut slot = self.failed_at.borrow_mut();
        if slot.is_none() {
            let p = at.pointer();
            *slot = Some(if p.is_empty() { "/".into() } else { p });
        }
    }
}

impl<'de> serde::de::DeserializeSeed<'de> for StrictValue<'_> {
    type Value = Value;

    fn deserialize<D: serde::Deserializer<'de>>(self, deserializer: D) -> Result<Value, D::Error> {
        deserializer.deserialize_any(self)
    }
}

impl<'de> serde::de::Visitor<'de> for StrictValue<'_> {
    type Value = Value;

    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("any JSON value")
    }

    fn visit_bool<E>(self, v: bool) -> Result<Value, E> {
        Ok(Value::Bool(v))
    }

    fn visit_i64<E>(self, v: i64) -> Result<Value, E> {
        Ok(Value::from(v))
    }

    fn visit_u64<E>(self, v: u64) -> Result<Value, E> {
        Ok(Value::from(v))
    }

    fn visit_f64<E>(self, v: f64) -> Result<Value, E> {
        Ok(serde_json::Number::from_f64(v).map_or(Value::Null, Value::Number))
    }

    fn visit_str<E>(self, v: &str) -> Result<Value, E> {
        Ok(Value::String(v.to_owned()))
    }

    fn visit_string<E>(self, v: String) -> Result<Value, E> {
        Ok(Value::String(v))
    }

    fn visit_unit<E>(self) -> Result<Value, E> {
        Ok(Value::Null)
    }

    fn visit_none<E>(self) -> Result<Value, E> {
        Ok(Value::Null)
    }

    fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<Value, A::Error> {
        let mut items = Vec::new();
        loop {
            let at = Path::Index(self.at, items.len());
            match seq.next_element_seed(StrictValue { at: &at, failed_at: self.failed_at }) {
                Ok(Some(v)) => items.push(v),
                Ok(None) => return Ok(Value::Array(items)),
                Err(e) => {
                    self.record(&at);
                    return Err(e);
                }
            }
        }
    }

    fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<Value, A::Error> {
        let mut object = serde_json::Map::new();
        while let Some(key) = map.next_key::<String>()? {
            let at = Path::Key(self.at, &key);
            if object.contains_key(&key) {
                self.record(&at);
                return Err(serde::de::Error::custom(format_args!("duplicate key `{key}`")));
            }
            match map.next_value_seed(StrictValue { at: &at, failed_at: self.failed_at }) {
                Ok(v) => {
                    object.insert(key, v);
                }
                Err(e) => {
                    self.record(&at);
                    return Err(e);
                }
            }
        }
        Ok(Value::Object(object))
    }
}

/// Parse `text` as `T` with [`parse_value`] and [`from_value_collecting`]: the document and its
/// unknown-key problems, or every problem found. The CLI's and the core's entry point for every
/// document; the service reads bodies the same way.
pub fn parse_collecting<T: DeserializeOwned + Serialize>(text: &str) -> Result<(T, Problems), Problems> {
    let value = parse_value(text).map_err(JsonError::into_problems)?;
    from_value_collecting(value, MAX_SCHEMA_PROBLEMS)
}

/// Parse `text` as `T`; any problem (syntax, a duplicate key, trailing characters, schema) fails
/// with every problem found, each at the pointer of its field.
pub fn parse_json<T: DeserializeOwned + Serialize>(text: &str) -> Result<T, Problems> {
    let (doc, problems) = parse_collecting(text)?;
    problems.into_result()?;
    Ok(doc)
}

/// Deserialize an already-decoded JSON document as `T` (the service's entry point), naming
/// pointers as [`parse_json`] does. Unknown keys are dropped and reported together with whatever
/// else is wrong, so that one answer names them all: `Ok` holds the document and the unknown-key
/// problems (empty when there were none); any other schema error, or more than `max_problems`
/// problems, ends the walk with `Err` of every problem found.
pub fn from_value_collecting<T: DeserializeOwned + Serialize>(
    mut value: Value,
    max_problems: usize,
) -> Result<(T, Problems), Problems> {
    let mut problems = Problems::default();
    loop {
        match serde_path_to_error::deserialize::<_, T>(&value) {
            Ok(doc) => {
                let before = problems.0.len();
                // serde's derived `Deserialize` takes a struct from an array of its fields in
                // order; the documents are objects, so an array where an object belongs is an
                // error. The document as read, written back, shows where it took one.
                let written = serde_json::to_value(&doc).map_err(|e| {
                    let mut p = Problems::default();
                    p.push("/", format!("the document cannot be represented: {e}"));
                    p
                })?;
                arrays_read_as_objects(&value, &written, &mut String::new(), &mut problems, max_problems);
                return if problems.0.len() > before { Err(problems) } else { Ok((doc, problems)) };
            }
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

/// Push a problem for every place where `submitted` has an array and `written` (the document as
/// parsed, serialised again) has an object, walking only where both agree in shape. Stops at
/// `max_problems`.
fn arrays_read_as_objects(
    submitted: &Value,
    written: &Value,
    pointer: &mut String,
    problems: &mut Problems,
    max_problems: usize,
) {
    if problems.0.len() >= max_problems {
        return;
    }
    match (submitted, written) {
        (Value::Array(_), Value::Object(_)) => {
            let at = if pointer.is_empty() { "/" } else { pointer.as_str() };
            problems.push(at, "invalid type: array, expected an object");
        }
        (Value::Array(items), Value::Array(written_items)) => {
            for (i, (item, written_item)) in items.iter().zip(written_items).enumerate() {
                let len = pointer.len();
                pointer.push_str(&format!("/{i}"));
                arrays_read_as_objects(item, written_item, pointer, problems, max_problems);
                pointer.truncate(len);
            }
        }
        (Value::Object(fields), Value::Object(written_fields)) => {
            for (key, field) in fields {
                if let Some(written_field) = written_fields.get(key) {
                    let len = pointer.len();
                    pointer.push('/');
                    pointer.push_str(&escape(key));
                    arrays_read_as_objects(field, written_field, pointer, problems, max_problems);
                    pointer.truncate(len);
                }
            }
        }
        _ => {}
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
    fn a_repeated_key_is_named_by_pointer_and_position() {
        let text = "{\"a\": [1, {\"b/c\": 1,\n \"b/c\": 2}]}";
        let Err(JsonError::Invalid(p)) = parse_value(text) else { panic!("accepted") };
        assert_eq!(p.0[0].pointer, "/a/1/b~1c");
        assert!(p.0[0].detail.contains("duplicate key `b/c` (line 2"), "{}", p.0[0].detail);
        // The same key in sibling objects is fine.
        assert!(parse_value("[{\"a\": 1}, {\"a\": 2}]").is_ok());
    }

    #[test]
    fn trailing_characters_are_a_syntax_error_and_an_overflow_names_its_field() {
        let Err(JsonError::Syntax { detail, line, column }) = parse_value("{}\n x") else { panic!("accepted") };
        assert_eq!((detail.as_str(), line, column), ("trailing characters", 2, 2));
        let Err(JsonError::Invalid(p)) = parse_value("{\"a\": {\"b\": [0, 1e999]}}") else { panic!("accepted") };
        assert_eq!(p.0[0].pointer, "/a/b/1");
    }

    /// Every shipped document parses with no shape problem, and an array given for an object
    /// (which serde's derived structs would take as their fields in order) is refused at its
    /// pointer, together with the other arrays-for-objects of the same document.
    #[test]
    fn an_array_where_an_object_belongs_is_refused_at_its_pointer() {
        let case = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/flagship.json")).unwrap();
        let study =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/studies/figure3.json")).unwrap();
        assert!(parse_json::<CaseSpec>(&case).is_ok());
        assert!(parse_json::<crate::study::StudySpec>(&study).is_ok());

        let mut case: Value = serde_json::from_str(&case).unwrap();
        case["simulation"] = serde_json::json!([]);
        let road = case["road"].as_object().unwrap().values().cloned().collect::<Vec<_>>();
        case["road"] = Value::Array(road);
        let problems = parse_json::<CaseSpec>(&case.to_string()).unwrap_err();
        let pointers: Vec<&str> = problems.0.iter().map(|p| p.pointer.as_str()).collect();
        assert_eq!(pointers, ["/road", "/simulation"], "{problems}");
        assert!(problems.0[0].detail.contains("expected an object"), "{problems}");

        let mut study: Value = serde_json::from_str(&study).unwrap();
        study["plot"] = serde_json::json!([null, null]);
        let problems = parse_json::<crate::study::StudySpec>(&study.to_string()).unwrap_err();
        assert_eq!(problems.0.iter().map(|p| p.pointer.as_str()).collect::<Vec<_>>(), ["/plot"], "{problems}");
    }

    #[test]
    fn pointer_escapes_an_unknown_key_once() {
        let v: Value = serde_json::json!({"format": "crashfit.case/1", "a/b~c": 1});
        let e = serde_path_to_error::deserialize::<_, CaseSpec>(&v).unwrap_err();
        assert_eq!(pointer_of(e.path(), &e.inner().to_string()).0, "/a~1b~0c");
    }
}
