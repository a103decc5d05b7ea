//! Request bodies: bytes → JSON → a request document (`CaseSpec`, a study, an analysis request)
//! → its validated form, with the HTTP meaning of each failure. Syntax errors are 400 with line and column; everything about the *values* (unknown
//! keys, wrong types, missing fields, out-of-range numbers) is 422 with one JSON pointer per
//! problem, all of them in one answer.

use axum::body::Bytes;
use axum::extract::{FromRequest, Request};
use axum::http::{header, HeaderMap};
use serde::de::DeserializeOwned;
use serde_json::Value;

use crate::case::{Case, CaseSpec};
use crate::validate::{from_value_collecting, pointer_of, Problems};

use super::error::ApiError;
use super::AppState;

/// Schema problems collected at most before giving up on one document.
const MAX_SCHEMA_PROBLEMS: usize = 64;

/// The raw body of a JSON request, within the configured size limit
/// ([`axum::extract::DefaultBodyLimit`]) and body-read timeout.
#[derive(Debug)]
pub struct JsonBody(pub Bytes);

/// 415 unless the headers declare a JSON body (`application/json` or `application/…+json`).
/// Browsers send only `text/plain`, form and multipart bodies cross-site without asking first
/// (a CORS preflight), so a JSON-only API cannot be written to by a foreign page's form.
pub fn require_json(headers: &HeaderMap) -> Result<(), ApiError> {
    let Some(ct) = headers.get(header::CONTENT_TYPE) else {
        return Err(ApiError::UnsupportedMediaType(None));
    };
    let ct = ct.to_str().unwrap_or("").to_ascii_lowercase();
    let essence = ct.split(';').next().unwrap_or("").trim();
    if essence == "application/json" || (essence.starts_with("application/") && essence.ends_with("+json")) {
        Ok(())
    } else {
        Err(ApiError::UnsupportedMediaType(Some(essence.to_string())))
    }
}

impl FromRequest<AppState> for JsonBody {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &AppState) -> Result<Self, ApiError> {
        require_json(req.headers())?;
        let limit = state.limits().max_body_bytes;
        let timeout = state.limits().body_read_timeout;
        let read = Bytes::from_request(req, state);
        let bytes = tokio::time::timeout(timeout, read)
            .await
            .map_err(|_| ApiError::BodyTimeout { timeout_s: timeout.as_secs_f64() })?;
        bytes.map(JsonBody).map_err(|rejection| {
            if rejection.status() == axum::http::StatusCode::PAYLOAD_TOO_LARGE {
                ApiError::PayloadTooLarge { limit }
            } else {
                ApiError::BadRequest(rejection.body_text())
            }
        })
    }
}

/// Parse a JSON document as `T`. Syntax errors are 400; schema errors are 422, except that unknown
/// keys are dropped and reported together with whatever else is wrong: the answer is then the
/// document and those problems (the caller adds its own checks and fails if any problem remains).
/// Also returns the text as submitted.
pub fn parse_document<T: DeserializeOwned>(bytes: &[u8]) -> Result<(T, Problems, String), ApiError> {
    let text = std::str::from_utf8(bytes).map_err(|e| {
        let (line, column) = line_column(bytes, e.valid_up_to());
        ApiError::MalformedJson { detail: "the body is not UTF-8".into(), line, column }
    })?;
    let value: Value = serde_json::from_str(text).map_err(|e| syntax_error::<T>(text, e))?;
    let (doc, problems) = from_value_collecting::<T>(value, MAX_SCHEMA_PROBLEMS).map_err(ApiError::Invalid)?;
    Ok((doc, problems, text.to_string()))
}

/// Parse a document and validate it with `check` (which adds its problems to the schema's);
/// 422 with every problem when any is found.
pub fn parse_checked<T: DeserializeOwned, V>(
    bytes: &[u8],
    check: impl FnOnce(T, &mut Problems) -> Result<V, Problems>,
) -> Result<(V, String), ApiError> {
    let (doc, mut problems, text) = parse_document::<T>(bytes)?;
    match check(doc, &mut problems) {
        Ok(valid) if problems.is_empty() => Ok((valid, text)),
        Ok(_) => Err(ApiError::Invalid(problems)),
        Err(more) => {
            problems.0.extend(more.0);
            Err(ApiError::Invalid(problems))
        }
    }
}

/// Parse and validate a case; `caps` adds the server's own limits to the core's checks.
pub fn parse_case(bytes: &[u8], caps: impl FnOnce(&CaseSpec, &mut Problems)) -> Result<(Case, String), ApiError> {
    parse_checked(bytes, |spec: CaseSpec, problems| {
        caps(&spec, problems);
        Case::try_from(spec)
    })
}

/// A `serde_json` syntax error as 400 — except a number too large for f64 (`1e999`): that is
/// well-formed JSON with an impossible value, so it is a 422 naming the field when we can find it.
fn syntax_error<T: DeserializeOwned>(text: &str, e: serde_json::Error) -> ApiError {
    if e.to_string().starts_with("number out of range") {
        let de = &mut serde_json::Deserializer::from_str(text);
        if let Err(typed) = serde_path_to_error::deserialize::<_, T>(de) {
            if typed.inner().to_string().starts_with("number out of range") {
                let (pointer, _) = pointer_of(typed.path(), "");
                let mut problems = Problems::default();
                problems.push(pointer, "must be a finite number (this one overflows a 64-bit float)");
                return ApiError::Invalid(problems);
            }
        }
    }
    let message = e.to_string();
    // serde_json appends " at line L column C"; the problem carries those as fields.
    let detail = message.rsplit_once(" at line ").map(|(m, _)| m.to_string()).unwrap_or(message);
    ApiError::MalformedJson { detail, line: e.line(), column: e.column() }
}

fn line_column(bytes: &[u8], offset: usize) -> (usize, usize) {
    let before = &bytes[..offset.min(bytes.len())];
    let line = 1 + before.iter().filter(|&&b| b == b'\n').count();
    let column = 1 + before.iter().rev().take_while(|&&b| b != b'\n').count();
    (line, column)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_column_counts_from_one() {
        assert_eq!(line_column(b"ab\ncd", 4), (2, 2));
        assert_eq!(line_column(b"", 0), (1, 1));
    }
}
