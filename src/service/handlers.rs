//! The HTTP handlers, each annotated for the OpenAPI document.

use std::time::Duration;

use axum::body::Body;
use axum::extract::rejection::QueryRejection;
use axum::extract::{Path, Query, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;

use crate::case::{simulate_case, CaseError, CaseResult, CaseSpec};
use crate::fit::FitProblem;
use crate::store::FitRecord;
use crate::validate::Problems;

use super::body::{parse_case, JsonBody};
use super::error::{ApiError, Problem};
use super::model::{CreateParams, FitList, FitResource, FitSummary, Health, ListParams};
use super::{sse, AppState, Limits};

/// Largest page of `GET /v1/fits`.
pub const MAX_PAGE: usize = 100;
/// Default page of `GET /v1/fits`.
pub const DEFAULT_PAGE: usize = 20;

fn json_response(status: StatusCode, body: Vec<u8>) -> Response {
    (status, [(header::CONTENT_TYPE, HeaderValue::from_static("application/json"))], Body::from(body)).into_response()
}

fn to_json(value: &impl serde::Serialize) -> Result<Vec<u8>, ApiError> {
    serde_json::to_vec(value).map_err(ApiError::internal)
}

/// The server's caps on simulation, as extra problems.
fn simulation_caps(limits: &Limits, spec: &CaseSpec, problems: &mut Problems) {
    let t = spec.simulation.max_time_s;
    if t.is_finite() && t > limits.max_simulation_time_s {
        problems.push(
            "/simulation/max_time_s",
            format!("{t} s exceeds this server's cap of {} s", limits.max_simulation_time_s),
        );
    }
}

/// The server's caps on fits (and on their simulations), as extra problems.
fn fit_caps(limits: &Limits, spec: &CaseSpec, problems: &mut Problems) {
    simulation_caps(limits, spec, problems);
    if let Some(fit) = &spec.fit {
        if fit.time_limit_s.is_finite() && fit.time_limit_s > limits.max_fit_time_s {
            problems.push(
                "/fit/time_limit_s",
                format!("{} s exceeds this server's cap of {} s", fit.time_limit_s, limits.max_fit_time_s),
            );
        }
        if fit.max_evaluations > limits.max_fit_evaluations {
            problems.push(
                "/fit/max_evaluations",
                format!("{} exceeds this server's cap of {}", fit.max_evaluations, limits.max_fit_evaluations),
            );
        }
    }
}

/// A simulation failure of a valid case: the case's inputs cannot be simulated, so it is the
/// client's to fix (422), not a server fault.
fn simulation_error(spec: &CaseSpec, e: CaseError) -> ApiError {
    let mut problems = Problems::default();
    match e {
        CaseError::Invalid(p) => return ApiError::Invalid(p),
        CaseError::Malformed(m) => problems.push("/", m),
        CaseError::Collision(c) => problems.push("/collision", c.to_string()),
        CaseError::Numeric { vehicle, source } => {
            let i = spec.motion.iter().position(|m| m.vehicle == vehicle).unwrap_or(0);
            problems.push(format!("/motion/{i}"), format!("vehicle {vehicle}: {source}"));
        }
    }
    ApiError::Invalid(problems)
}

/// Simulate a case.
///
/// Runs the collision (two-vehicle cases) and every run-out to rest and answers with
/// `crashfit.result/1`. Synchronous; bounded by `simulation.max_time_s` and the server's cap on it.
#[utoipa::path(
    post,
    path = "/v1/simulate",
    tag = "simulate",
    request_body(content = CaseSpec, content_type = "application/json", description = "A `crashfit.case/1` document"),
    responses(
        (status = 200, description = "The simulation result", body = CaseResult),
        (status = 400, description = "Malformed JSON", body = Problem, content_type = "application/problem+json"),
        (status = 401, description = "Missing or wrong bearer token", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Body over the limit", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not JSON", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid values, each with its JSON pointer", body = Problem, content_type = "application/problem+json"),
    ),
    security((), ("bearer" = []))
)]
pub async fn simulate(State(state): State<AppState>, JsonBody(bytes): JsonBody) -> Result<Response, ApiError> {
    let _permit = state.inner.simulate_permits.acquire().await.map_err(|_| ApiError::ShuttingDown)?;
    let limits = state.limits().clone();
    let span = tracing::Span::current();
    let body = tokio::task::spawn_blocking(move || {
        let _entered = span.enter();
        let (case, _) = parse_case(&bytes, |spec, problems| simulation_caps(&limits, spec, problems))?;
        let result = simulate_case(&case).map_err(|e| simulation_error(&case.spec, e))?;
        to_json(&result)
    })
    .await??;
    Ok(json_response(StatusCode::OK, body))
}

async fn load(state: &AppState, id: String) -> Result<FitRecord, ApiError> {
    let store = state.inner.store.clone();
    let lookup = id.clone();
    tokio::task::spawn_blocking(move || store.get(&lookup))
        .await??
        .ok_or_else(|| ApiError::NotFound(format!("no fit with id {id:?}")))
}

async fn resource(state: &AppState, id: String) -> Result<FitResource, ApiError> {
    let live = state.inner.jobs.live(&id).map(|l| l.current());
    let record = load(state, id).await?;
    Ok(FitResource::new(record, live.as_ref()))
}

fn fit_response(status: StatusCode, resource: &FitResource) -> Result<Response, ApiError> {
    let mut res = json_response(status, to_json(resource)?);
    if status == StatusCode::ACCEPTED {
        let location = HeaderValue::try_from(resource.links.this.as_str()).map_err(ApiError::internal)?;
        res.headers_mut().insert(header::LOCATION, location);
    }
    Ok(res)
}

/// Start a fit.
///
/// Validates the case (it needs `evidence` and a `fit` block), stores it and queues the fit:
/// `202 Accepted` with `Location: /v1/fits/{id}`. With `?wait=true` the answer waits up to the
/// server's wait limit: `200` with the finished fit and its report, or `202` if it is still
/// running then. `503` with `Retry-After` when every worker is busy and the queue is full.
#[utoipa::path(
    post,
    path = "/v1/fits",
    tag = "fits",
    params(CreateParams),
    request_body(content = CaseSpec, content_type = "application/json", description = "A `crashfit.case/1` document with `evidence` and `fit`"),
    responses(
        (status = 200, description = "`wait=true`: the finished fit", body = FitResource),
        (status = 202, description = "Accepted; follow `Location`", body = FitResource,
            headers(("Location" = String, description = "The fit's URL"))),
        (status = 400, description = "Malformed JSON or query", body = Problem, content_type = "application/problem+json"),
        (status = 401, description = "Missing or wrong bearer token", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Body over the limit", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not JSON", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid values, each with its JSON pointer", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Queue full or shutting down",
            body = Problem, content_type = "application/problem+json",
            headers(("Retry-After" = u64, description = "Seconds to wait before retrying"))),
    ),
    security((), ("bearer" = []))
)]
pub async fn create_fit(
    State(state): State<AppState>,
    query: Result<Query<CreateParams>, QueryRejection>,
    JsonBody(bytes): JsonBody,
) -> Result<Response, ApiError> {
    let Query(params) = query.map_err(|e| ApiError::BadRequest(e.body_text()))?;
    let limits = state.limits().clone();
    let (problem, case_json) = tokio::task::spawn_blocking(move || {
        let (case, text) = parse_case(&bytes, |spec, problems| fit_caps(&limits, spec, problems))?;
        Ok::<_, ApiError>((FitProblem::new(case).map_err(ApiError::Invalid)?, text))
    })
    .await??;
    let name = problem.case.spec.name.clone();
    let live = state.inner.jobs.submit(problem, case_json, name).await?;
    let finished = params.wait && live.wait_terminal(state.limits().wait_timeout).await;
    let resource = resource(&state, live.id.clone()).await?;
    fit_response(if finished { StatusCode::OK } else { StatusCode::ACCEPTED }, &resource)
}

/// List fits, newest first.
#[utoipa::path(
    get,
    path = "/v1/fits",
    tag = "fits",
    params(ListParams),
    responses(
        (status = 200, description = "A page of fits", body = FitList),
        (status = 400, description = "Bad query", body = Problem, content_type = "application/problem+json"),
        (status = 401, description = "Missing or wrong bearer token", body = Problem, content_type = "application/problem+json"),
    ),
    security((), ("bearer" = []))
)]
pub async fn list_fits(
    State(state): State<AppState>,
    query: Result<Query<ListParams>, QueryRejection>,
) -> Result<Json<FitList>, ApiError> {
    let Query(params) = query.map_err(|e| ApiError::BadRequest(e.body_text()))?;
    let limit = params.limit.unwrap_or(DEFAULT_PAGE);
    if !(1..=MAX_PAGE).contains(&limit) {
        return Err(ApiError::BadRequest(format!("limit must lie in [1, {MAX_PAGE}]")));
    }
    let before = match params.cursor.as_deref() {
        None => None,
        Some(c) => Some(
            c.parse::<i64>()
                .ok()
                .filter(|&s| s > 0)
                .ok_or_else(|| ApiError::BadRequest(format!("bad cursor {c:?}")))?,
        ),
    };
    let store = state.inner.store.clone();
    let mut rows = tokio::task::spawn_blocking(move || store.list(limit + 1, before)).await??;
    let next_cursor = if rows.len() > limit {
        rows.truncate(limit);
        rows.last().map(|r| r.seq.to_string())
    } else {
        None
    };
    Ok(Json(FitList { items: rows.into_iter().map(FitSummary::from).collect(), next_cursor }))
}

/// A fit: status, progress and, when it has finished, its report.
#[utoipa::path(
    get,
    path = "/v1/fits/{id}",
    tag = "fits",
    params(("id" = String, Path, description = "Fit id")),
    responses(
        (status = 200, description = "The fit", body = FitResource),
        (status = 401, description = "Missing or wrong bearer token", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown id", body = Problem, content_type = "application/problem+json"),
    ),
    security((), ("bearer" = []))
)]
pub async fn get_fit(State(state): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    fit_response(StatusCode::OK, &resource(&state, id).await?)
}

/// Cancel a fit.
///
/// A queued fit ends at once; a running one stops at its next progress report and keeps its best
/// result so far (`status: cancelled`, report with `stopped: cancelled`). Answers `200` with the
/// final fit once it has stopped (normally well under a second), `202` if it is still stopping,
/// `409` if the fit had already finished.
#[utoipa::path(
    delete,
    path = "/v1/fits/{id}",
    tag = "fits",
    params(("id" = String, Path, description = "Fit id")),
    responses(
        (status = 200, description = "Cancelled; the fit as it ended", body = FitResource),
        (status = 202, description = "Cancel requested; still stopping", body = FitResource),
        (status = 401, description = "Missing or wrong bearer token", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown id", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "Already finished", body = Problem, content_type = "application/problem+json"),
    ),
    security((), ("bearer" = []))
)]
pub async fn cancel_fit(State(state): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    let Some(live) = state.inner.jobs.cancel(&id) else {
        let record = load(&state, id).await?;
        return Err(ApiError::Conflict(if record.status.is_terminal() {
            format!("fit {} has already finished (status {})", record.id, record.status)
        } else {
            format!("fit {} is {} in another server process on this data directory", record.id, record.status)
        }));
    };
    let stopped = live.wait_terminal(state.limits().cancel_wait).await;
    let resource = resource(&state, id).await?;
    fit_response(if stopped { StatusCode::OK } else { StatusCode::ACCEPTED }, &resource)
}

/// Follow a fit's progress (server-sent events).
///
/// Event `snapshot` on connect, `progress` (with an `id`) on every change, then `done` when the
/// fit reaches a terminal status, and the stream ends. Every event's data is a `FitEvent`; fetch
/// the fit for its report. A stream for a finished fit sends `snapshot` and `done` at once.
#[utoipa::path(
    get,
    path = "/v1/fits/{id}/events",
    tag = "fits",
    params(("id" = String, Path, description = "Fit id")),
    responses(
        (status = 200, description = "Event stream; each event's `data` is a FitEvent",
            content_type = "text/event-stream", body = super::model::FitEvent),
        (status = 401, description = "Missing or wrong bearer token", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown id", body = Problem, content_type = "application/problem+json"),
    ),
    security((), ("bearer" = []))
)]
pub async fn fit_events(State(state): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    let live = state.inner.jobs.live(&id);
    let resource = resource(&state, id).await?;
    Ok(sse::events(&resource, live, state.inner.jobs.shutdown_token().clone()).into_response())
}

/// The case of a fit, exactly as submitted.
#[utoipa::path(
    get,
    path = "/v1/fits/{id}/case",
    tag = "fits",
    params(("id" = String, Path, description = "Fit id")),
    responses(
        (status = 200, description = "The submitted `crashfit.case/1` document", body = CaseSpec),
        (status = 401, description = "Missing or wrong bearer token", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown id", body = Problem, content_type = "application/problem+json"),
    ),
    security((), ("bearer" = []))
)]
pub async fn fit_case(State(state): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    Ok(json_response(StatusCode::OK, load(&state, id).await?.case_json.into_bytes()))
}

/// Liveness: `200` while serving, `503` once shutdown has begun. Never needs the token.
#[utoipa::path(
    get,
    path = "/healthz",
    tag = "operations",
    responses(
        (status = 200, description = "Serving", body = Health),
        (status = 503, description = "Shutting down", body = Health),
    )
)]
pub async fn healthz(State(state): State<AppState>) -> Response {
    let stopping = state.inner.jobs.shutdown_token().is_cancelled();
    let health = Health {
        status: if stopping { "shutting_down" } else { "ok" }.into(),
        version: env!("CARGO_PKG_VERSION").into(),
    };
    let status = if stopping { StatusCode::SERVICE_UNAVAILABLE } else { StatusCode::OK };
    (status, Json(health)).into_response()
}

/// Prometheus metrics (text exposition format).
///
/// `crashfit_http_requests_total{method,route,status}`,
/// `crashfit_http_request_duration_seconds{method,route}` (histogram, s), `crashfit_fits_queued`,
/// `crashfit_fits_running`, `crashfit_fits_finished{status}` (stored fits per terminal status),
/// `crashfit_fits_finished_total{status}` (this process), `crashfit_fit_evaluations_total` and
/// `crashfit_fit_evaluations_per_second` (summed over running fits).
#[utoipa::path(
    get,
    path = "/metrics",
    tag = "operations",
    responses((status = 200, description = "Metrics", content_type = "text/plain; version=0.0.4", body = String))
)]
pub async fn metrics(State(state): State<AppState>) -> Result<Response, ApiError> {
    let text = super::telemetry::render(&state).await?;
    Ok(([(header::CONTENT_TYPE, HeaderValue::from_static("text/plain; version=0.0.4; charset=utf-8"))], text)
        .into_response())
}

/// How long `DELETE` waits for a running fit to stop by default.
pub const DEFAULT_CANCEL_WAIT: Duration = Duration::from_secs(2);
