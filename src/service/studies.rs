//! `/v1/studies`: sensitivity studies (`crashfit.study/1`) as jobs, the same machinery as fits —
//! the one job store, queue and worker pool, cancellation, SSE and restart rules — with the
//! result's CSV table and SVG plot rendered once, when the study ends, and stored beside it.
//!
//! A grid or Monte Carlo study of at least `2 × CHUNK_RUNS` runs is sharded: its runs become
//! chunk tasks of [`CHUNK_RUNS`] runs (at most [`MAX_CHUNKS`]) that any worker claims, merged in
//! run order into the table one process gives.
//!
//! The table is `GET /v1/studies/{id}.csv`: axum's router cannot match a parameter followed by a
//! suffix in one segment, so `GET /v1/studies/{id}` answers it when the id ends in `.csv`.

use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use axum::extract::rejection::QueryRejection;
use axum::extract::{Path, Query, State};
use axum::http::StatusCode;
use axum::response::Response;
use axum::Json;

use crate::fit::{Progress, Snapshot};
use crate::store::{JobKind, JobRecord};
use crate::study::{render_svg, Study, StudyChunk, StudyLimits, StudyResult, StudySpec, StudyStopped};
use crate::validate::Problems;

use super::body::{parse_checked, JsonBody};
use super::error::responses::{BodyProblems, JobProblems, ListProblems, QueueProblems};
use super::error::{ApiError, Problem};
use super::handlers::{
    cancel_and_answer, case_caps, create_job, fit_time_cap, get_job, job_events, list_page, load, submitted_document,
    typed_response, Submission,
};
use super::jobs::{
    result_json, ChunkSet, ChunkTask, ChunksEnd, JobFailure, JobOutput, JobProgress, ServiceProgress, Work,
};
use super::model::{CreateParams, JobEvent, ListParams, StudyList, StudyResource};
use super::{AppState, Limits};

/// Media type of `GET /v1/studies/{id}.csv`.
pub const CSV: &str = "text/csv; charset=utf-8";
/// Media type of `GET /v1/studies/{id}/plot.svg`.
pub const SVG: &str = "image/svg+xml";

impl Limits {
    /// The core's limits on a study's size, from the server's caps.
    pub fn study_limits(&self) -> StudyLimits {
        StudyLimits { max_runs: self.max_study_runs, max_refits: self.max_study_refits }
    }
}

/// The server's caps on a study beyond its size: those on its base case (its simulation time and
/// fit block, which an evidence-uncertainty study's refits use unless it sets its own), and the
/// wall-clock limit and budget it sets for each refit.
fn study_caps(limits: &Limits, spec: &StudySpec, problems: &mut Problems) {
    case_caps(limits, &spec.case, "/case", problems);
    let Some(e) = &spec.evidence_uncertainty else { return };
    if let Some(t) = e.time_limit_s {
        fit_time_cap(limits, t, "/evidence_uncertainty/time_limit_s", problems);
    }
    if let Some(n) = e.max_evaluations.filter(|n| *n > limits.max_fit_evaluations) {
        problems.push(
            "/evidence_uncertainty/max_evaluations",
            format!("{n} exceeds this server's cap of {}", limits.max_fit_evaluations),
        );
    }
}

/// Forwards to the service's adapter, and stops the study once `deadline` has passed: at its
/// next report, or before its next run (or refit evaluation) when the study polls.
struct TimeCap<'a> {
    inner: &'a mut dyn Progress,
    deadline: Instant,
    reached: AtomicBool,
}

impl TimeCap<'_> {
    fn past_deadline(&self) -> bool {
        let past = Instant::now() >= self.deadline;
        if past {
            self.reached.store(true, Ordering::Relaxed);
        }
        past
    }
}

impl Progress for TimeCap<'_> {
    fn report(&mut self, snapshot: &Snapshot) -> ControlFlow<()> {
        let flow = self.inner.report(snapshot);
        if flow.is_continue() && self.past_deadline() {
            return ControlFlow::Break(());
        }
        flow
    }

    fn cancel_requested(&self) -> bool {
        // A user's cancel is checked first, so that it is not mistaken for the time cap.
        self.inner.cancel_requested() || self.past_deadline()
    }
}

/// Lowest evidence error of the finished runs, percent.
fn best_error_percent(result: &StudyResult) -> Option<f64> {
    let column = result.column_index("error_percent")?;
    result.rows.iter().filter_map(|r| r[column]).min_by(f64::total_cmp)
}

/// Runs per chunk task of a sharded study: about a second of work on two cores, next to a few
/// milliseconds of store calls per chunk.
pub const CHUNK_RUNS: usize = 1000;

/// Chunk tasks of one study at most; a study of more than `CHUNK_RUNS × MAX_CHUNKS` runs gets
/// chunks of `ceil(runs / MAX_CHUNKS)`.
pub const MAX_CHUNKS: usize = 64;

/// Whether the service runs `study` as chunk tasks: a grid or Monte Carlo study
/// ([`Study::is_shardable`]) of at least two chunks' worth of runs (`2 × CHUNK_RUNS`).
pub fn is_sharded(study: &Study) -> bool {
    study.is_shardable() && study.run_count() >= 2 * CHUNK_RUNS
}

/// Runs per chunk of a sharded study of `runs` runs.
pub fn runs_per_chunk(runs: usize) -> usize {
    CHUNK_RUNS.max(runs.div_ceil(MAX_CHUNKS))
}

/// The stored document of one chunk task: the study's document as submitted, and the runs.
#[derive(serde::Serialize, serde::Deserialize)]
struct ChunkDocument {
    /// The study's id.
    parent: String,
    /// First run of the chunk.
    start: usize,
    /// One past its last run.
    end: usize,
    /// The `crashfit.study/1` document exactly as submitted.
    study: String,
}

/// A study's work: run it within the server's time cap, then render its table and plot.
fn study_work(study: &Study, time_cap: Duration, progress: &mut dyn Progress) -> Result<JobOutput, JobFailure> {
    let mut capped = TimeCap { inner: progress, deadline: Instant::now() + time_cap, reached: AtomicBool::new(false) };
    let mut result = study.run(&mut capped);
    let user_cancelled = capped.inner.cancel_requested();
    if capped.reached.load(Ordering::Relaxed) && !user_cancelled && result.stopped == StudyStopped::Cancelled {
        result.stopped = StudyStopped::TimeLimit;
    }
    study_output(result)
}

/// A sharded study's work: its runs as chunk tasks any worker may claim, this thread running
/// those no other worker has taken ([`ServiceProgress::run_chunks`]), merged in run order into
/// the result one process gives for the same seed ([`Study::merge_chunks`]).
fn sharded_study_work(
    study: &Study,
    document: &str,
    time_cap: Duration,
    progress: &mut ServiceProgress<'_>,
) -> Result<JobOutput, JobFailure> {
    let started = Instant::now();
    let deadline = started + time_cap;
    let ranges = study.chunk_ranges(runs_per_chunk(study.run_count()));
    let parent = progress.job_id().to_string();
    let tasks = ranges
        .iter()
        .map(|r| {
            let doc = ChunkDocument { parent: parent.clone(), start: r.start, end: r.end, study: document.to_string() };
            Ok(ChunkTask { input_json: result_json(&doc)?, size: r.len() as u64 })
        })
        .collect::<Result<Vec<_>, JobFailure>>()?;
    let mut run_here = |k: usize, p: &mut dyn Progress| {
        let chunk = study.run_chunk(ranges[k].clone(), p);
        Ok((result_json(&chunk)?, chunk.stopped == StudyStopped::Completed))
    };
    let set = ChunkSet {
        kind: JobKind::StudyChunk,
        group: parent,
        tasks: &tasks,
        unit: "runs",
        progress: &|s: &Snapshot| JobProgress::Fit(s.clone()),
    };
    let results = match progress.run_chunks(&set, deadline, &mut run_here)? {
        ChunksEnd::Failed(detail) => return Err(JobFailure::Input(detail)),
        ChunksEnd::Results(results) => results,
    };
    // The finished prefix: every chunk up to the first missing or cut short.
    let mut chunks = Vec::new();
    for json in results {
        let Some(json) = json else { break };
        let chunk: StudyChunk = serde_json::from_str(&json)
            .map_err(|e| JobFailure::Internal(format!("a stored chunk cannot be read: {e}")))?;
        let complete = chunk.stopped == StudyStopped::Completed;
        chunks.push(chunk);
        if !complete {
            break;
        }
    }
    let mut result = study
        .merge_chunks(&chunks, started.elapsed().as_secs_f64())
        .map_err(|e| JobFailure::Internal(format!("the chunks do not merge: {e}")))?;
    // Cut short by the time cap alone (a cancel or a shutdown leaves it `cancelled`).
    if result.stopped == StudyStopped::Cancelled && !progress.cancel_requested() && Instant::now() >= deadline {
        result.stopped = StudyStopped::TimeLimit;
    }
    study_output(result)
}

/// A finished study's job output: its JSON, table and plot.
fn study_output(result: StudyResult) -> Result<JobOutput, JobFailure> {
    let svg = render_svg(&result).map_err(|e| tracing::warn!(error = %e, "the study's plot cannot be drawn")).ok();
    Ok(JobOutput {
        stopped_early: result.stopped == StudyStopped::Cancelled,
        result_json: result_json(&result)?,
        result_csv: Some(result.to_csv()),
        result_svg: svg,
        error_percent: best_error_percent(&result),
    })
}

/// Start a study.
///
/// Validates the `crashfit.study/1` document (its base case included, every problem named by its
/// JSON pointer in the document), stores it and queues it on the same workers as fits:
/// `202 Accepted` with `Location: /v1/studies/{id}`. The server caps the number of runs (and of
/// refits), the base case's `simulation.max_time_s`, each refit's time limit and budget, and the
/// study's wall time (a study that reaches it ends `done` with `stopped: time_limit` and the runs
/// finished by then). With `?wait=true` the answer waits up to the server's wait limit: `200`
/// with the finished study, or `202` if it is still running. `503` with `Retry-After` when every
/// worker is busy and the queue is full.
#[utoipa::path(
    post,
    path = "/v1/studies",
    tag = "studies",
    params(CreateParams),
    request_body(content = StudySpec, content_type = "application/json", description = "A `crashfit.study/1` document"),
    responses(
        (status = 200, description = "`wait=true`: the finished study", body = StudyResource),
        (status = 202, description = "Accepted; follow `Location`", body = StudyResource,
            headers(("Location" = String, description = "The study's URL"))),
        BodyProblems,
        QueueProblems,
    ),
    security((), ("bearer" = []))
)]
pub async fn create_study(
    State(state): State<AppState>,
    query: Result<Query<CreateParams>, QueryRejection>,
    JsonBody(bytes): JsonBody,
) -> Result<Response, ApiError> {
    create_job::<StudyResource>(&state, query, bytes, prepare_study).await
}

/// Parse and validate a study document against `limits` into its work: `POST /v1/studies`, and a
/// worker rebuilding a study it claimed.
pub(super) fn prepare_study(bytes: &[u8], limits: &Limits) -> Result<Submission, ApiError> {
    let (study, input_json) = parse_checked(bytes, |spec: StudySpec, problems| {
        study_caps(limits, &spec, problems);
        Study::new(spec, &limits.study_limits())
    })?;
    let name = study.spec.name.clone();
    let (time_cap, max_bytes) = (limits.max_study_time, limits.max_response_bytes);
    let document = input_json.clone();
    let work: Work = Box::new(move |progress| {
        let output = if is_sharded(&study) {
            sharded_study_work(&study, &document, time_cap, progress)?
        } else {
            study_work(&study, time_cap, progress)?
        };
        output.within(max_bytes, "ask for fewer runs or outputs")
    });
    Ok(Submission { work, input_json, name })
}

/// Parse a chunk task's document into its work: the runs of its range of the study, checked as
/// the study's `POST` checks it; the result is the [`StudyChunk`] as JSON.
pub(super) fn prepare_chunk(bytes: &[u8], limits: &Limits) -> Result<Submission, ApiError> {
    let doc: ChunkDocument = serde_json::from_slice(bytes)
        .map_err(|e| ApiError::BadRequest(format!("not a study chunk's document: {e}")))?;
    let (study, _) = parse_checked(doc.study.as_bytes(), |spec: StudySpec, problems| {
        study_caps(limits, &spec, problems);
        Study::new(spec, &limits.study_limits())
    })?;
    if !study.is_shardable() || doc.start >= doc.end || doc.end > study.run_count() {
        return Err(ApiError::BadRequest(format!(
            "runs {}..{} are not a chunk of study {} ({} runs)",
            doc.start,
            doc.end,
            doc.parent,
            study.run_count()
        )));
    }
    let runs = doc.start..doc.end;
    let work: Work = Box::new(move |progress| {
        let chunk = study.run_chunk(runs, progress);
        Ok(JobOutput {
            stopped_early: chunk.stopped != StudyStopped::Completed,
            result_json: result_json(&chunk)?,
            result_csv: None,
            result_svg: None,
            error_percent: None,
        })
    });
    Ok(Submission { work, input_json: String::from_utf8_lossy(bytes).into_owned(), name: None })
}

/// List studies, newest first.
#[utoipa::path(
    get,
    path = "/v1/studies",
    tag = "studies",
    params(ListParams),
    responses(
        (status = 200, description = "A page of studies", body = StudyList),
        ListProblems,
    ),
    security((), ("bearer" = []))
)]
pub async fn list_studies(
    State(state): State<AppState>,
    query: Result<Query<ListParams>, QueryRejection>,
) -> Result<Json<StudyList>, ApiError> {
    let (rows, next_cursor) = list_page(&state, JobKind::Study, query).await?;
    Ok(Json(StudyList { items: rows.into_iter().map(Into::into).collect(), next_cursor }))
}

/// A study: status, progress and, once it has ended, its result.
///
/// `progress.evaluations` counts finished runs; `result` is the `crashfit.study_result/1` document.
/// `GET /v1/studies/{id}.csv` is the result table (see its own entry).
#[utoipa::path(
    get,
    path = "/v1/studies/{id}",
    tag = "studies",
    params(("id" = String, Path, description = "Study id")),
    responses(
        (status = 200, description = "The study", body = StudyResource),
        JobProblems,
    ),
    security((), ("bearer" = []))
)]
pub async fn get_study(State(state): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    if let Some(id) = id.strip_suffix(".csv") {
        return artifact(&state, JobKind::Study, id.to_string(), CSV, "table", |r| r.result_csv).await;
    }
    get_job::<StudyResource>(&state, id).await
}

/// A study's result table as CSV.
///
/// Byte for byte what `crashfit study --csv` prints: one row per run, first the parameters (`param`, `param:vehicle` or `brake_factor:vehicle:wheel`, in the
/// parameter's unit), then each output per vehicle (`output:vehicle`), then `error_percent` when
/// the case has evidence. Units are SI as in the column names (m, m/s, deg, deg/s, s, J). `409`
/// while the study runs; `404` also for a study that ended without a result (failed, or
/// interrupted by a crash).
#[utoipa::path(
    get,
    path = "/v1/studies/{id}.csv",
    tag = "studies",
    params(("id" = String, Path, description = "Study id")),
    responses(
        (status = 200, description = "The table", content_type = "text/csv", body = String),
        JobProblems,
        (status = 409, description = "Not finished yet", body = Problem, content_type = "application/problem+json"),
    ),
    security((), ("bearer" = []))
)]
pub async fn study_csv() {
    // Documentation only: `get_study` answers this path (see the module docs).
}

/// A study's plot as SVG.
///
/// The same drawing as `crashfit study --plot` makes. `409` while the study runs; `404` also for a study that ended without a plot (no result, or nothing to draw).
#[utoipa::path(
    get,
    path = "/v1/studies/{id}/plot.svg",
    tag = "studies",
    params(("id" = String, Path, description = "Study id")),
    responses(
        (status = 200, description = "The plot", content_type = "image/svg+xml", body = String),
        JobProblems,
        (status = 409, description = "Not finished yet", body = Problem, content_type = "application/problem+json"),
    ),
    security((), ("bearer" = []))
)]
pub async fn study_plot(State(state): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    artifact(&state, JobKind::Study, id, SVG, "plot", |r| r.result_svg).await
}

/// A rendered part of a job's result (a study's or an uncertainty run's table or plot): 409
/// while it runs, 404 when it ended without one.
pub(super) async fn artifact(
    state: &AppState,
    kind: JobKind,
    id: String,
    content_type: &'static str,
    what: &str,
    pick: impl FnOnce(JobRecord) -> Option<String>,
) -> Result<Response, ApiError> {
    let record = load(state, kind, id).await?;
    if !record.status.is_terminal() {
        return Err(ApiError::Conflict(format!(
            "{kind} {} is {}; its {what} is there once it ends",
            record.id, record.status
        )));
    }
    let (id, status) = (record.id.clone(), record.status);
    match pick(record) {
        Some(body) => Ok(typed_response(StatusCode::OK, content_type, body.into_bytes())),
        None => Err(ApiError::NotFound(format!("{kind} {id} ended ({status}) without a {what}"))),
    }
}

/// Cancel a study.
///
/// A queued study ends at once; a running one stops after its current batch of runs (about a
/// quarter of a second of work) and keeps the runs finished before (`status: cancelled`, result
/// with `stopped: cancelled`). Answers `200` with the final study once it has stopped, `202` if
/// it is still stopping, `409` if it had already finished.
#[utoipa::path(
    delete,
    path = "/v1/studies/{id}",
    tag = "studies",
    params(("id" = String, Path, description = "Study id")),
    responses(
        (status = 200, description = "Cancelled; the study as it ended", body = StudyResource),
        (status = 202, description = "Cancel requested; still stopping", body = StudyResource),
        JobProblems,
        (status = 409, description = "Already finished", body = Problem, content_type = "application/problem+json"),
    ),
    security((), ("bearer" = []))
)]
pub async fn cancel_study(State(state): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    cancel_and_answer::<StudyResource>(&state, id).await
}

/// Follow a study's progress (server-sent events).
///
/// Event `snapshot` on connect, `progress` (with an `id`) after every batch of runs, then `done`
/// when the study reaches a terminal status, and the stream ends. Every event's data is a
/// `JobEvent` whose `progress.evaluations` counts finished runs; fetch the study for its result.
#[utoipa::path(
    get,
    path = "/v1/studies/{id}/events",
    tag = "studies",
    params(("id" = String, Path, description = "Study id")),
    responses(
        (status = 200, description = "Event stream; each event's `data` is a JobEvent",
            content_type = "text/event-stream", body = JobEvent),
        JobProblems,
    ),
    security((), ("bearer" = []))
)]
pub async fn study_events(State(state): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    job_events(&state, JobKind::Study, id).await
}

/// The study document, exactly as submitted.
#[utoipa::path(
    get,
    path = "/v1/studies/{id}/study",
    tag = "studies",
    params(("id" = String, Path, description = "Study id")),
    responses(
        (status = 200, description = "The submitted `crashfit.study/1` document", body = StudySpec),
        JobProblems,
    ),
    security((), ("bearer" = []))
)]
pub async fn study_document(State(state): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    submitted_document(&state, JobKind::Study, id).await
}
