//! `/v1/analysis/*`: the paper's equations, answered synchronously by the same code as
//! `crashfit analyze`. Each body is one request of a `crashfit.analysis/1` document (its
//! `drag_factor` or `segment_speeds` member) and each answer the matching member of
//! `crashfit.analysis_result/1`; problems name JSON pointers into the body.

use axum::http::StatusCode;
use axum::response::Response;
use serde::de::DeserializeOwned;

use crate::analysis::{DragFactorRequest, DragFactorResponse, SegmentSpeedsRequest, SegmentSpeedsResponse};
use crate::validate::Problems;

use super::body::{parse_checked, JsonBody};
use super::error::responses::BodyProblems;
use super::error::ApiError;
use super::handlers::{json_response, to_json};

/// Parse a request, answer it with `answer` (the core's validation and equations), as JSON.
fn respond<T: DeserializeOwned + serde::Serialize, R: serde::Serialize>(
    bytes: &[u8],
    answer: impl FnOnce(&T) -> Result<R, Problems>,
) -> Result<Response, ApiError> {
    let (response, _) = parse_checked(bytes, |req: T, _| answer(&req))?;
    Ok(json_response(StatusCode::OK, to_json(&response)?))
}

/// Drag factor of one segment: Eq. (3) energy balance, Eq. (5) and its two terms.
///
/// Per-tyre distances and loads, the vehicle's mass and yaw inertia, the CG distance, friction
/// (µ, or the road µ0 with Eq. (1) inputs), and the speeds and yaw rates at both ends; without a
/// start speed it is solved from Eq. (3). SI keys, or explicit US keys (`_ft`, `_mph`, `_lb`,
/// `_lbfts2`) where given — exactly one of the two per quantity. The answer carries SI values and
/// US copies.
#[utoipa::path(
    post,
    path = "/v1/analysis/drag-factor",
    tag = "analysis",
    request_body(content = DragFactorRequest, content_type = "application/json",
        description = "The `drag_factor` member of a `crashfit.analysis/1` document"),
    responses(
        (status = 200, description = "The answer (the `drag_factor` member of `crashfit.analysis_result/1`)", body = DragFactorResponse),
        BodyProblems,
    ),
    security((), ("bearer" = []))
)]
pub async fn drag_factor(JsonBody(bytes): JsonBody) -> Result<Response, ApiError> {
    respond(&bytes, crate::analysis::drag_factor)
}

/// Speeds at the start of each segment: Eq. (2) chained backwards from the end speed (and the
/// Eq. (3) chain where every segment has tyre data and yaw rates).
#[utoipa::path(
    post,
    path = "/v1/analysis/segment-speeds",
    tag = "analysis",
    request_body(content = SegmentSpeedsRequest, content_type = "application/json",
        description = "The `segment_speeds` member of a `crashfit.analysis/1` document"),
    responses(
        (status = 200, description = "The answer (the `segment_speeds` member of `crashfit.analysis_result/1`)", body = SegmentSpeedsResponse),
        BodyProblems,
    ),
    security((), ("bearer" = []))
)]
pub async fn segment_speeds(JsonBody(bytes): JsonBody) -> Result<Response, ApiError> {
    respond(&bytes, crate::analysis::segment_speeds)
}
