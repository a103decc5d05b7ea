//! The one HTTP error type: every failure a handler can return, rendered as RFC 9457
//! `application/problem+json`. Internal errors are logged with their cause chain and answered
//! with a generic 500 that reveals nothing.

use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use serde::Serialize;

use crate::validate::{FieldProblem, Problems};

/// Media type of every error body.
pub const PROBLEM_JSON: &str = "application/problem+json";

/// A boxed internal error with its cause chain.
pub type BoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Everything that can go wrong in a request.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// The body is not JSON (400).
    #[error("malformed JSON at line {line}, column {column}: {detail}")]
    MalformedJson {
        /// The parser's message.
        detail: String,
        /// 1-based line of the error.
        line: usize,
        /// 1-based column of the error.
        column: usize,
    },
    /// A query parameter or header is unusable (400).
    #[error("bad request: {0}")]
    BadRequest(String),
    /// Missing or wrong bearer token (401).
    #[error("missing or invalid bearer token")]
    Unauthorized,
    /// A cross-origin write: the `Origin` is neither this server's own nor the CORS origin (403).
    #[error("cross-origin request from {origin:?} refused")]
    CrossOrigin {
        /// The request's method.
        method: String,
        /// The `Origin` header.
        origin: String,
    },
    /// The body did not arrive within the body-read timeout (408).
    #[error("the request body did not arrive within {timeout_s} s")]
    BodyTimeout {
        /// The timeout, s.
        timeout_s: f64,
    },
    /// No such resource (404).
    #[error("{0}")]
    NotFound(String),
    /// The path exists but does not take this method (405, with `Allow` listing the methods it
    /// takes).
    #[error("{method} is not allowed here; allowed: {allow}")]
    MethodNotAllowed {
        /// The request's method.
        method: String,
        /// The methods the path takes, as in the `Allow` header.
        allow: String,
    },
    /// The request conflicts with the resource's state (409).
    #[error("{0}")]
    Conflict(String),
    /// The body exceeds the limit (413).
    #[error("request body over {limit} bytes")]
    PayloadTooLarge {
        /// The limit, bytes.
        limit: usize,
    },
    /// The body is not declared as JSON, or not declared at all (415).
    #[error("unsupported content type {0:?}")]
    UnsupportedMediaType(Option<String>),
    /// The `Host` names a server this one does not answer for: without a token only loopback
    /// names and the allowed hosts (421).
    #[error("this server does not answer for host {0:?}")]
    MisdirectedRequest(String),
    /// Valid JSON whose values are wrong: schema violations (unknown keys, wrong types, missing
    /// fields) and out-of-range or inconsistent values, each with its JSON pointer (422).
    #[error("invalid case:\n{0}")]
    Invalid(Problems),
    /// The fit queue is full (503, with `Retry-After`).
    #[error("the fit queue is full")]
    QueueFull {
        /// Suggested wait, s.
        retry_after_s: u64,
    },
    /// The server is shutting down (503).
    #[error("the server is shutting down")]
    ShuttingDown,
    /// Anything else: logged, never sent (500).
    #[error("internal error")]
    Internal(#[source] BoxError),
}

/// Most problems one 422 lists: a document with thousands of bad entries gets the first ones and
/// their count, not an answer larger than the request.
pub const MAX_LISTED_PROBLEMS: usize = 100;

impl ApiError {
    /// Wrap an internal error.
    pub fn internal(e: impl Into<BoxError>) -> Self {
        ApiError::Internal(e.into())
    }

    /// The HTTP status.
    pub fn status(&self) -> StatusCode {
        match self {
            ApiError::MalformedJson { .. } | ApiError::BadRequest(_) => StatusCode::BAD_REQUEST,
            ApiError::Unauthorized => StatusCode::UNAUTHORIZED,
            ApiError::CrossOrigin { .. } => StatusCode::FORBIDDEN,
            ApiError::BodyTimeout { .. } => StatusCode::REQUEST_TIMEOUT,
            ApiError::MisdirectedRequest(_) => StatusCode::MISDIRECTED_REQUEST,
            ApiError::NotFound(_) => StatusCode::NOT_FOUND,
            ApiError::MethodNotAllowed { .. } => StatusCode::METHOD_NOT_ALLOWED,
            ApiError::Conflict(_) => StatusCode::CONFLICT,
            ApiError::PayloadTooLarge { .. } => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::UnsupportedMediaType(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            ApiError::Invalid(_) => StatusCode::UNPROCESSABLE_ENTITY,
            ApiError::QueueFull { .. } | ApiError::ShuttingDown => StatusCode::SERVICE_UNAVAILABLE,
            ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    /// The problem document for this error.
    pub fn problem(&self) -> Problem {
        let status = self.status().as_u16();
        let p = |kind: &str, title: &str, detail: String| Problem {
            kind: format!("urn:crashfit:problem:{kind}"),
            title: title.into(),
            status,
            detail,
            errors: None,
            line: None,
            column: None,
        };
        match self {
            ApiError::MalformedJson { detail, line, column } => Problem {
                line: Some(*line),
                column: Some(*column),
                ..p("malformed-json", "Malformed JSON", format!("line {line}, column {column}: {detail}"))
            },
            ApiError::BadRequest(d) => p("bad-request", "Bad request", d.clone()),
            ApiError::Unauthorized => p(
                "unauthorized",
                "Unauthorized",
                "this server requires `Authorization: Bearer <token>` on /v1 routes".into(),
            ),
            ApiError::NotFound(d) => p("not-found", "Not found", d.clone()),
            e @ ApiError::MethodNotAllowed { .. } => p("method-not-allowed", "Method not allowed", e.to_string()),
            ApiError::Conflict(d) => p("conflict", "Conflict", d.clone()),
            ApiError::PayloadTooLarge { limit } => {
                p("payload-too-large", "Request body too large", format!("the body exceeds the limit of {limit} bytes"))
            }
            ApiError::UnsupportedMediaType(ct) => p(
                "unsupported-media-type",
                "Unsupported media type",
                match ct {
                    Some(ct) => format!("send the body as `Content-Type: application/json`, not {ct:?}"),
                    None => "a request with a body must declare it `Content-Type: application/json`".into(),
                },
            ),
            ApiError::CrossOrigin { method, origin } => p(
                "cross-origin",
                "Cross-origin request refused",
                format!(
                    "{method} from origin {origin:?} refused: only this server's own pages and the configured \
                     --cors-origin may write"
                ),
            ),
            ApiError::BodyTimeout { timeout_s } => p(
                "request-timeout",
                "Request body timeout",
                format!("the request body did not arrive within {timeout_s} s"),
            ),
            ApiError::MisdirectedRequest(host) => p(
                "misdirected-request",
                "Misdirected request",
                format!(
                    "this server does not answer for host {host:?}: without a token it answers only loopback names \
                     (localhost, 127.0.0.0/8, [::1]) and the hosts given with --allowed-host"
                ),
            ),
            ApiError::Invalid(problems) => {
                let total = problems.0.len();
                let listed = total.min(MAX_LISTED_PROBLEMS);
                let detail = if listed < total {
                    format!(
                        "{total} problem(s); the first {listed} are listed, each naming the JSON pointer of its field"
                    )
                } else {
                    format!("{total} problem(s); each names the JSON pointer of its field")
                };
                Problem { errors: Some(problems.0[..listed].to_vec()), ..p("invalid-case", "Invalid case", detail) }
            }
            ApiError::QueueFull { retry_after_s } => p(
                "queue-full",
                "Fit queue full",
                format!("every worker is busy and the queue is full; retry in {retry_after_s} s"),
            ),
            ApiError::ShuttingDown => p("shutting-down", "Shutting down", "the server is shutting down".into()),
            ApiError::Internal(_) => p(
                "internal",
                "Internal server error",
                "the server failed; the error has been logged with this request's x-request-id".into(),
            ),
        }
    }
}

/// An RFC 9457 problem document.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct Problem {
    /// A URI naming the problem type, `urn:crashfit:problem:<name>` (`malformed-json`,
    /// `bad-request`, `unauthorized`, `cross-origin`, `not-found`, `request-timeout`, `conflict`,
    /// `payload-too-large`, `unsupported-media-type`, `misdirected-request`, `invalid-case`,
    /// `queue-full`, `shutting-down`, `internal`).
    #[serde(rename = "type")]
    pub kind: String,
    /// Short, human-readable summary of the type.
    pub title: String,
    /// The HTTP status code.
    pub status: u16,
    /// What went wrong in this occurrence.
    pub detail: String,
    /// 422 only: every invalid field, with its JSON pointer.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub errors: Option<Vec<FieldProblem>>,
    /// 400 malformed JSON only: 1-based line of the syntax error.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub line: Option<usize>,
    /// 400 malformed JSON only: 1-based column of the syntax error.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub column: Option<usize>,
}

/// The error and its sources, joined by `: `.
pub fn cause_chain(e: &(dyn std::error::Error + 'static)) -> String {
    let mut out = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        out.push_str(": ");
        out.push_str(&s.to_string());
        source = s.source();
    }
    out
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if let ApiError::Internal(e) = &self {
            tracing::error!(error = %cause_chain(e.as_ref()), "internal error");
        }
        let status = self.status();
        let body = serde_json::to_vec(&self.problem()).unwrap_or_else(|_| b"{}".to_vec());
        let mut res = (status, [(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON))], body).into_response();
        match &self {
            ApiError::QueueFull { retry_after_s } => {
                res.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from(*retry_after_s));
            }
            ApiError::ShuttingDown => {
                res.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from(5u64));
            }
            ApiError::Unauthorized => {
                res.headers_mut().insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
            }
            ApiError::MethodNotAllowed { allow, .. } => {
                if let Ok(v) = HeaderValue::from_str(allow) {
                    res.headers_mut().insert(header::ALLOW, v);
                }
            }
            _ => {}
        }
        res
    }
}

impl From<crate::store::StoreError> for ApiError {
    fn from(e: crate::store::StoreError) -> Self {
        ApiError::internal(e)
    }
}

impl From<tokio::task::JoinError> for ApiError {
    fn from(e: tokio::task::JoinError) -> Self {
        ApiError::internal(e)
    }
}

/// The OpenAPI responses of the problems several endpoints share, so each handler lists only
/// its own answers and these sets by name.
pub mod responses {
    use std::collections::BTreeMap;

    use utoipa::openapi::header::HeaderBuilder;
    use utoipa::openapi::response::{Response, ResponseBuilder};
    use utoipa::openapi::{ContentBuilder, Object, Ref, RefOr, Type};
    use utoipa::IntoResponses;

    use super::PROBLEM_JSON;

    fn problem(description: &str) -> ResponseBuilder {
        let content = ContentBuilder::new().schema(Some(Ref::from_schema_name("Problem"))).build();
        ResponseBuilder::new().description(description).content(PROBLEM_JSON, content)
    }

    fn set(entries: &[(&str, &str)]) -> BTreeMap<String, RefOr<Response>> {
        entries.iter().map(|(status, description)| (status.to_string(), problem(description).build().into())).collect()
    }

    const UNAUTHORIZED: (&str, &str) = ("401", "Missing or wrong bearer token");

    /// 400, 401, 413, 415 and 422: what any endpoint taking a JSON body can answer.
    pub struct BodyProblems;

    impl IntoResponses for BodyProblems {
        fn responses() -> BTreeMap<String, RefOr<Response>> {
            set(&[
                ("400", "Malformed JSON or query"),
                UNAUTHORIZED,
                ("413", "Body over the limit"),
                ("415", "Not JSON"),
                ("422", "Invalid values, each with its JSON pointer"),
            ])
        }
    }

    /// 503 with `Retry-After`: a job endpoint whose queue is full or whose server is stopping.
    pub struct QueueProblems;

    impl IntoResponses for QueueProblems {
        fn responses() -> BTreeMap<String, RefOr<Response>> {
            let retry_after = HeaderBuilder::new()
                .schema(Some(
                    Object::builder()
                        .schema_type(Type::Integer)
                        .format(Some(utoipa::openapi::SchemaFormat::KnownFormat(utoipa::openapi::KnownFormat::Int64)))
                        .minimum(Some(0)),
                ))
                .description(Some("Seconds to wait before retrying"))
                .build();
            let response = problem("Queue full or shutting down").header("Retry-After", retry_after).build();
            BTreeMap::from([("503".to_string(), response.into())])
        }
    }

    /// 401 and 404: an endpoint on one job.
    pub struct JobProblems;

    impl IntoResponses for JobProblems {
        fn responses() -> BTreeMap<String, RefOr<Response>> {
            set(&[UNAUTHORIZED, ("404", "Unknown id")])
        }
    }

    /// 400 and 401: a list endpoint.
    pub struct ListProblems;

    impl IntoResponses for ListProblems {
        fn responses() -> BTreeMap<String, RefOr<Response>> {
            set(&[("400", "Bad query"), UNAUTHORIZED])
        }
    }
}
