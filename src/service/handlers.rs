//! The HTTP handlers, each annotated for the OpenAPI document.

use std::time::Duration;

use axum::body::Body;
use axum::extract::rejection::QueryRejection;
use axum::extract::{Path, Query, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;

use crate::case::{collision_error_pointer, simulate_case, Case, CaseError, CaseResult, CaseSpec};
use crate::fit::FitProblem;
use crate::store::{JobKind, JobRecord, JobSummaryRecord};
use crate::validate::Problems;

use super::body::{parse_case, JsonBody};
use super::error::responses::{BodyProblems, JobProblems, ListProblems, QueueProblems};
use super::error::{ApiError, Problem};
use super::jobs::{result_json, CancelOutcome, JobFailure, JobOutput, LiveJob, Work};
use super::model::{CreateParams, FitList, FitResource, Health, JobEvent, JobResource, JobState, ListParams};
use super::{sse, AppState, Limits};

/// Largest page of `GET /v1/fits`, `GET /v1/studies` and `GET /v1/uncertainties`.
pub const MAX_PAGE: usize = 100;
/// Default page of `GET /v1/fits`, `GET /v1/studies` and `GET /v1/uncertainties`.
pub const DEFAULT_PAGE: usize = 20;

/// A `200`-style answer with a body of `content_type`.
pub(super) fn typed_response(status: StatusCode, content_type: &'static str, body: Vec<u8>) -> Response {
    (status, [(header::CONTENT_TYPE, HeaderValue::from_static(content_type))], Body::from(body)).into_response()
}

pub(super) fn json_response(status: StatusCode, body: Vec<u8>) -> Response {
    typed_response(status, "application/json", body)
}

pub(super) fn to_json(value: &impl serde::Serialize) -> Result<Vec<u8>, ApiError> {
    serde_json::to_vec(value).map_err(ApiError::internal)
}

/// The server's caps on a case (its simulation and its fit block), as extra problems; `base` is
/// the pointer of the case in the submitted document (empty when the case is the document).
/// Every endpoint that takes a case holds it to them, as the published `CaseSpec` schema says,
/// whether or not it runs the fit.
pub(super) fn case_caps(limits: &Limits, spec: &CaseSpec, base: &str, problems: &mut Problems) {
    let t = spec.simulation.max_time_s;
    if t.is_finite() && t > limits.max_simulation_time_s {
        problems.push(
            format!("{base}/simulation/max_time_s"),
            format!("{t} s exceeds this server's cap of {} s", limits.max_simulation_time_s),
        );
    }
    if let Some(fit) = &spec.fit {
        fit_time_cap(limits, fit.time_limit_s, &format!("{base}/fit/time_limit_s"), problems);
        if fit.max_evaluations > limits.max_fit_evaluations {
            problems.push(
                format!("{base}/fit/max_evaluations"),
                format!("{} exceeds this server's cap of {}", fit.max_evaluations, limits.max_fit_evaluations),
            );
        }
    }
    if let Some(u) = &spec.uncertainty {
        uncertainty_block_caps(limits, u, base, "", problems);
    }
}

/// The server's caps on an `uncertainty` block (its wall-clock limit and evaluation budget);
/// `given` qualifies the values in the message (" (the default)" when the case has no block).
pub(super) fn uncertainty_block_caps(
    limits: &Limits,
    u: &crate::document::UncertaintySpec,
    base: &str,
    given: &str,
    problems: &mut Problems,
) {
    if u.time_limit_s.is_finite() && u.time_limit_s > limits.max_uncertainty_time_s {
        problems.push(
            format!("{base}/uncertainty/time_limit_s"),
            format!("{} s{given} exceeds this server's cap of {} s", u.time_limit_s, limits.max_uncertainty_time_s),
        );
    }
    if u.max_evaluations > limits.max_uncertainty_evaluations {
        problems.push(
            format!("{base}/uncertainty/max_evaluations"),
            format!("{}{given} exceeds this server's cap of {}", u.max_evaluations, limits.max_uncertainty_evaluations),
        );
    }
}

/// The server's cap on a fit's wall-clock limit `time_limit_s` at `pointer`, as a problem.
pub(super) fn fit_time_cap(limits: &Limits, time_limit_s: f64, pointer: &str, problems: &mut Problems) {
    if time_limit_s.is_finite() && time_limit_s > limits.max_fit_time_s {
        problems.push(pointer, format!("{time_limit_s} s exceeds this server's cap of {} s", limits.max_fit_time_s));
    }
}

/// A simulation failure of a valid case: the case's inputs cannot be simulated, so it is the
/// client's to fix (422), not a server fault.
fn simulation_error(case: &Case, e: CaseError) -> ApiError {
    let spec = &case.spec;
    let mut problems = Problems::default();
    match e {
        CaseError::Invalid(p) => return ApiError::Invalid(p),
        CaseError::Malformed(m) => problems.push("/", m),
        CaseError::Collision(c) => problems.push(collision_error_pointer(case, &c), format!("collision: {c}")),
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
        BodyProblems,
    ),
    security((), ("bearer" = []))
)]
pub async fn simulate(State(state): State<AppState>, JsonBody(bytes): JsonBody) -> Result<Response, ApiError> {
    let _permit = state.inner.simulate_permits.acquire().await.map_err(|_| ApiError::ShuttingDown)?;
    let limits = state.limits().clone();
    let span = tracing::Span::current();
    let body = tokio::task::spawn_blocking(move || {
        let _entered = span.enter();
        let (case, _) = parse_case(&bytes, |spec, problems| case_caps(&limits, spec, "", problems))?;
        let result = simulate_case(&case).map_err(|e| simulation_error(&case, e))?;
        let body = to_json(&result)?;
        if body.len() > limits.max_response_bytes {
            let mut problems = Problems::default();
            problems.push(
                "/simulation/trajectory_interval_s",
                format!(
                    "the result is {} bytes, over this server's cap of {} bytes: raise trajectory_interval_s or lower \
                     max_time_s",
                    body.len(),
                    limits.max_response_bytes
                ),
            );
            return Err(ApiError::Invalid(problems));
        }
        Ok(body)
    })
    .await??;
    Ok(json_response(StatusCode::OK, body))
}

/// The stored job of `kind` with this id; 404 for an unknown id (or one of the other kind).
pub(super) async fn load(state: &AppState, kind: JobKind, id: String) -> Result<JobRecord, ApiError> {
    state.inner.store.get(kind, &id).await?.ok_or_else(|| ApiError::NotFound(format!("no {kind} with id {id:?}")))
}

/// The stored row of a job and, when this process runs it, its live state.
pub(super) async fn load_with_live(
    state: &AppState,
    kind: JobKind,
    id: String,
) -> Result<(JobRecord, Option<super::jobs::LiveState>), ApiError> {
    let live = state.inner.jobs.live(kind, &id).map(|l| l.current());
    Ok((load(state, kind, id).await?, live))
}

/// The resource of job `id` of `R`'s kind; 404 for an unknown id (or one of another kind).
pub(super) async fn resource<R: JobResource>(state: &AppState, id: String) -> Result<R, ApiError> {
    let (record, live) = load_with_live(state, R::KIND, id).await?;
    Ok(R::of(record, live.as_ref()))
}

/// A job resource as JSON; a `202` also carries its `Location`.
pub(super) fn job_response<R: JobResource>(status: StatusCode, resource: &R) -> Result<Response, ApiError> {
    let mut res = json_response(status, to_json(resource)?);
    if status == StatusCode::ACCEPTED {
        let location = HeaderValue::try_from(resource.location()).map_err(ApiError::internal)?;
        res.headers_mut().insert(header::LOCATION, location);
    }
    Ok(res)
}

/// `GET` of a job resource of `R`'s kind.
pub(super) async fn get_job<R: JobResource>(state: &AppState, id: String) -> Result<Response, ApiError> {
    job_response(StatusCode::OK, &resource::<R>(state, id).await?)
}

/// `DELETE` of a job of `R`'s kind: cancel it, then answer with the resource, `200` once it has
/// stopped and `202` while it is still stopping.
pub(super) async fn cancel_and_answer<R: JobResource>(state: &AppState, id: String) -> Result<Response, ApiError> {
    let stopped = cancel_job(state, R::KIND, &id).await?;
    let resource = resource::<R>(state, id).await?;
    job_response(if stopped { StatusCode::OK } else { StatusCode::ACCEPTED }, &resource)
}

/// A page of jobs of `kind` for a list query, newest first, and the cursor of the next page.
pub(super) async fn list_page(
    state: &AppState,
    kind: JobKind,
    query: Result<Query<ListParams>, QueryRejection>,
) -> Result<(Vec<JobSummaryRecord>, Option<String>), ApiError> {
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
    let mut rows = state.inner.store.list(kind, limit + 1, before).await?;
    let next_cursor = if rows.len() > limit {
        rows.truncate(limit);
        rows.last().map(|r| r.seq.to_string())
    } else {
        None
    };
    Ok((rows, next_cursor))
}

/// Cancel the live job of `kind` with this id and wait up to the cancel limit for it to stop:
/// true when it did. 404 for an unknown id, 409 for a job that has finished (or that another
/// process on this data directory owns).
pub(super) async fn cancel_job(state: &AppState, kind: JobKind, id: &str) -> Result<bool, ApiError> {
    match state.inner.jobs.cancel(kind, id, state.limits().cancel_wait).await? {
        CancelOutcome::Stopping(stopped) => Ok(stopped),
        CancelOutcome::AlreadyFinished(status) => {
            Err(ApiError::Conflict(format!("{kind} {id} has already finished (status {status})")))
        }
        CancelOutcome::Unknown => Err(ApiError::NotFound(format!("no {kind} with id {id:?}"))),
    }
}

/// The event stream of a job of `kind`, from its stored state or live when this process runs it.
pub(super) async fn job_events(state: &AppState, kind: JobKind, id: String) -> Result<Response, ApiError> {
    let live: Option<std::sync::Arc<LiveJob>> = state.inner.jobs.live(kind, &id);
    let record = load(state, kind, id.clone()).await?;
    let (job, _) = JobState::new(record, live.as_ref().map(|l| l.current()).as_ref());
    let store = state.inner.store.clone();
    let poll: sse::Poll = std::sync::Arc::new(move || {
        let (store, id) = (store.clone(), id.clone());
        Box::pin(async move {
            let record = store.get(kind, &id).await.ok().flatten()?;
            Some(JobEvent::of(&JobState::new(record, None).0))
        })
    });
    Ok(sse::events(JobEvent::of(&job), live, poll, state.inner.jobs.shutdown_token().clone()).into_response())
}

/// A job ready to queue: its work, and the submitted document's text and `name`.
pub(super) struct Submission {
    /// What the job computes.
    pub work: Work,
    /// The document exactly as submitted.
    pub input_json: String,
    /// The document's `name`.
    pub name: Option<String>,
}

/// `POST` of a job of `R`'s kind: `prepare` parses and validates the body against the server's
/// limits (on the blocking pool) into a [`Submission`], which is stored and queued. Answers `202`
/// with `Location`; with `?wait=true`, `200` with the finished job if it ends within the server's
/// wait limit.
pub(super) async fn create_job<R: JobResource>(
    state: &AppState,
    query: Result<Query<CreateParams>, QueryRejection>,
    bytes: axum::body::Bytes,
    prepare: impl FnOnce(&[u8], &Limits) -> Result<Submission, ApiError> + Send + 'static,
) -> Result<Response, ApiError> {
    let Query(params) = query.map_err(|e| ApiError::BadRequest(e.body_text()))?;
    let limits = state.limits().clone();
    let Submission { work, input_json, name } = tokio::task::spawn_blocking(move || prepare(&bytes, &limits)).await??;
    let live: std::sync::Arc<LiveJob> = state.inner.jobs.submit(R::KIND, work, input_json, name).await?;
    let finished = params.wait
        && state.inner.jobs.wait_terminal(R::KIND, &live.id, Some(live.clone()), state.limits().wait_timeout).await;
    let resource = resource::<R>(state, live.id.clone()).await?;
    job_response(if finished { StatusCode::OK } else { StatusCode::ACCEPTED }, &resource)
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
        BodyProblems,
        QueueProblems,
    ),
    security((), ("bearer" = []))
)]
pub async fn create_fit(
    State(state): State<AppState>,
    query: Result<Query<CreateParams>, QueryRejection>,
    JsonBody(bytes): JsonBody,
) -> Result<Response, ApiError> {
    create_job::<FitResource>(&state, query, bytes, prepare_fit).await
}

/// Parse and validate a fit's case against `limits` into its work: `POST /v1/fits`, and a worker
/// rebuilding a fit it claimed.
pub(super) fn prepare_fit(bytes: &[u8], limits: &Limits) -> Result<Submission, ApiError> {
    let (case, input_json) = parse_case(bytes, |spec, problems| case_caps(limits, spec, "", problems))?;
    let problem = FitProblem::new(case).map_err(ApiError::Invalid)?;
    let name = problem.case.spec.name.clone();
    let max_bytes = limits.max_response_bytes;
    let work: Work = Box::new(move |progress| {
        fit_work(&problem, progress)?.within(max_bytes, "raise simulation.trajectory_interval_s or shorten max_time_s")
    });
    Ok(Submission { work, input_json, name })
}

/// The work of a job of `kind` from its submitted document, through the same parsing and
/// validation as its `POST` (a worker rebuilding a job it claimed); `Err` says why the document
/// no longer passes (e.g. this process's caps are lower than those of the one that accepted it).
pub fn prepare(kind: JobKind, document: &[u8], limits: &Limits) -> Result<Work, String> {
    let submission = match kind {
        JobKind::Fit => prepare_fit(document, limits),
        JobKind::Study => super::studies::prepare_study(document, limits),
        JobKind::Uncertainty => super::uncertainties::prepare_uncertainty(document, limits),
        JobKind::StudyChunk => super::studies::prepare_chunk(document, limits),
        JobKind::UncertaintyChunk => super::uncertainties::prepare_chunk(document, limits),
    };
    submission.map(|s| s.work).map_err(|e| format!("the submitted document does not pass this worker's checks: {e}"))
}

/// List fits, newest first.
#[utoipa::path(
    get,
    path = "/v1/fits",
    tag = "fits",
    params(ListParams),
    responses(
        (status = 200, description = "A page of fits", body = FitList),
        ListProblems,
    ),
    security((), ("bearer" = []))
)]
pub async fn list_fits(
    State(state): State<AppState>,
    query: Result<Query<ListParams>, QueryRejection>,
) -> Result<Json<FitList>, ApiError> {
    let (rows, next_cursor) = list_page(&state, JobKind::Fit, query).await?;
    Ok(Json(FitList { items: rows.into_iter().map(Into::into).collect(), next_cursor }))
}

/// A fit: status, progress and, when it has finished, its report.
#[utoipa::path(
    get,
    path = "/v1/fits/{id}",
    tag = "fits",
    params(("id" = String, Path, description = "Fit id")),
    responses(
        (status = 200, description = "The fit", body = FitResource),
        JobProblems,
    ),
    security((), ("bearer" = []))
)]
pub async fn get_fit(State(state): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    get_job::<FitResource>(&state, id).await
}

/// Cancel a fit.
///
/// A queued fit ends at once; a running one stops before its next evaluation and keeps its best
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
        JobProblems,
        (status = 409, description = "Already finished", body = Problem, content_type = "application/problem+json"),
    ),
    security((), ("bearer" = []))
)]
pub async fn cancel_fit(State(state): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    cancel_and_answer::<FitResource>(&state, id).await
}

/// Follow a fit's progress (server-sent events).
///
/// Event `snapshot` on connect, `progress` (with an `id`) on every change, then `done` when the
/// fit reaches a terminal status, and the stream ends. Every event's data is a `JobEvent`; fetch
/// the fit for its report. A stream for a finished fit sends `snapshot` and `done` at once.
#[utoipa::path(
    get,
    path = "/v1/fits/{id}/events",
    tag = "fits",
    params(("id" = String, Path, description = "Fit id")),
    responses(
        (status = 200, description = "Event stream; each event's `data` is a JobEvent",
            content_type = "text/event-stream", body = super::model::JobEvent),
        JobProblems,
    ),
    security((), ("bearer" = []))
)]
pub async fn fit_events(State(state): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    job_events(&state, JobKind::Fit, id).await
}

/// The case of a fit, exactly as submitted.
#[utoipa::path(
    get,
    path = "/v1/fits/{id}/case",
    tag = "fits",
    params(("id" = String, Path, description = "Fit id")),
    responses(
        (status = 200, description = "The submitted `crashfit.case/1` document", body = CaseSpec),
        JobProblems,
    ),
    security((), ("bearer" = []))
)]
pub async fn fit_case(State(state): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    submitted_document(&state, JobKind::Fit, id).await
}

/// The document a job of `kind` was submitted with, exactly as sent.
pub(super) async fn submitted_document(state: &AppState, kind: JobKind, id: String) -> Result<Response, ApiError> {
    Ok(json_response(StatusCode::OK, load(state, kind, id).await?.input_json.into_bytes()))
}

/// Liveness and readiness.
///
/// `200` while serving with a working job store; `503` once shutdown has begun, or while the store
/// fails its check (a write read back, at most once a second). Never needs the token.
#[utoipa::path(
    get,
    path = "/healthz",
    tag = "operations",
    responses(
        (status = 200, description = "Serving", body = Health),
        (status = 503, description = "Shutting down, or the job store is failing", body = Health),
    )
)]
pub async fn healthz(State(state): State<AppState>) -> Response {
    let stopping = state.inner.jobs.shutdown_token().is_cancelled();
    let store = state.store_health().await;
    let status = match (&store, stopping) {
        (_, true) => "shutting_down",
        (Err(_), false) => "store_unavailable",
        (Ok(()), false) => "ok",
    };
    let health = Health {
        status: status.into(),
        version: env!("CARGO_PKG_VERSION").into(),
        // The cause is logged; an open endpoint does not show it.
        store: if store.is_ok() { "ok" } else { "failing" }.into(),
        worker: state.inner.store.worker().to_string(),
    };
    let code = if status == "ok" { StatusCode::OK } else { StatusCode::SERVICE_UNAVAILABLE };
    (code, Json(health)).into_response()
}

/// Prometheus metrics (text exposition format).
///
/// `crashfit_http_requests_total{method,route,status}`,
/// `crashfit_http_request_duration_seconds{method,route}` (histogram, s), `crashfit_fits_queued`,
/// `crashfit_fits_running`, `crashfit_fits_finished{status}` (stored fits per terminal status),
/// `crashfit_fits_finished_total{status}` (this process), `crashfit_fit_evaluations_total` and
/// `crashfit_fit_evaluations_per_second` (summed over running fits); for studies
/// `crashfit_studies_queued`, `crashfit_studies_running`, `crashfit_studies_finished{status}`,
/// `crashfit_studies_finished_total{status}` and `crashfit_study_runs_total`; for uncertainty runs
/// `crashfit_uncertainties_queued`, `crashfit_uncertainties_running`,
/// `crashfit_uncertainties_finished{status}`, `crashfit_uncertainties_finished_total{status}` and
/// `crashfit_uncertainty_evaluations_total`; for the shared queue `crashfit_queue_depth` (queued
/// jobs in the store, from every process), `crashfit_jobs_running` (jobs running in this process)
/// and `crashfit_lease_expiries_total` (expired leases this process's reaper handled).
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

/// A fit's work: run the search; its report is the result.
fn fit_work(problem: &FitProblem, progress: &mut dyn crate::fit::Progress) -> Result<JobOutput, JobFailure> {
    // The best case failed to simulate: a property of the submitted case, so the user sees it.
    let report = problem.run(progress).map_err(|e| JobFailure::Input(e.to_string()))?;
    Ok(JobOutput {
        stopped_early: report.stopped == crate::fit::Stopped::Cancelled,
        result_json: result_json(&report)?,
        error_percent: Some(report.error_percent),
        ..JobOutput::default()
    })
}

/// How long `DELETE` waits for a running job to stop by default.
pub const DEFAULT_CANCEL_WAIT: Duration = Duration::from_secs(2);
