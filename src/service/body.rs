//! Request bodies: bytes → JSON → a request document (`CaseSpec`, a study, an analysis request)
//! → its validated form, with the HTTP meaning of each failure. Syntax errors are 400 with line and column; everything about the *values* (unknown
//! keys, wrong types, missing fields, out-of-range numbers) is 422 with one JSON pointer per
//! problem, all of them in one answer.

use axum::body::Bytes;
use axum::extract::{FromRequest, Request};
use axum::http::{header, HeaderMap};
use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::case::{Case, CaseSpec};
use crate::validate::{from_value_collecting, parse_value, JsonError, Problems, MAX_SCHEMA_PROBLEMS};

use super::error::ApiError;
use super::AppState;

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

/// Parse a JSON document as `T` the way the CLI does ([`parse_value`]: a repeated key or trailing
/// characters are errors). Syntax errors are 400; a repeated key, an overflowing number and schema
/// errors are 422, except that unknown keys are dropped and reported together with whatever else
/// is wrong: the answer is then the document and those problems (the caller adds its own checks
/// and fails if any problem remains). Also returns the text as submitted.
pub fn parse_document<T: DeserializeOwned + Serialize>(bytes: &[u8]) -> Result<(T, Problems, String), ApiError> {
    let text = std::str::from_utf8(bytes).map_err(|e| {
        let (line, column) = line_column(bytes, e.valid_up_to());
        ApiError::MalformedJson { detail: "the body is not UTF-8".into(), line, column }
    })?;
    let value = parse_value(text).map_err(|e| match e {
        JsonError::Syntax { detail, line, column } => ApiError::MalformedJson { detail, line, column },
        JsonError::Invalid(problems) => ApiError::Invalid(problems),
    })?;
    let (doc, problems) = from_value_collecting::<T>(value, MAX_SCHEMA_PROBLEMS).map_err(ApiError::Invalid)?;
    Ok((doc, problems, text.to_string()))
}

/// Parse a document and validate it with `check` (which adds its problems to the schema's);
/// 422 with every problem when any is found.
pub fn parse_checked<T: DeserializeOwned + Serialize, V>(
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
