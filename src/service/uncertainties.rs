//! `/v1/uncertainties`: posteriors over a fit (`crashfit.uncertainty/1`, physics.md §13) as jobs,
//! the same machinery as fits and studies — the one job store, queue and worker pool,
//! cancellation, SSE and restart rules — with the thinned sample table (CSV) and the plot (SVG)
//! rendered once, when the run ends, and stored beside the report.
//!
//! The table is `GET /v1/uncertainties/{id}.csv`, answered by `GET /v1/uncertainties/{id}` when the
//! id ends in `.csv` (as for studies: axum cannot match a parameter and a suffix in one segment).

use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{channel, RecvTimeoutError};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use axum::extract::rejection::QueryRejection;
use axum::extract::{Path, Query, State};
use axum::response::Response;
use axum::Json;

use crate::case::CaseSpec;
use crate::fit::{Progress, Snapshot, Stage};
use crate::store::JobKind;
use crate::uncertainty::{
    advance_ensemble, plot, EnsembleSegment, EnsembleState, Phase, Posterior, SamplingStopped, Shards,
    UncertaintyProblem, UncertaintySnapshot, CHECK_EVERY,
};
use crate::validate::Problems;

use super::body::{parse_case, JsonBody};
use super::error::responses::{BodyProblems, JobProblems, ListProblems, QueueProblems};
use super::error::{ApiError, Problem};
use super::handlers::{
    cancel_and_answer, case_caps, create_job, get_job, job_events, list_page, submitted_document,
    uncertainty_block_caps, Submission,
};
use super::jobs::{
    result_json, ChunkSet, ChunkTask, ChunksEnd, JobFailure, JobOutput, JobProgress, ServiceProgress, Work,
};
use super::model::{CreateParams, JobEvent, ListParams, UncertaintyList, UncertaintyResource};
use super::studies::{artifact, CSV, SVG};
use super::{AppState, Limits};

/// How often a running uncertainty run's cancellation is mirrored into the flag its loops poll.
const CANCEL_POLL: Duration = Duration::from_millis(10);

/// The server's caps on an uncertainty run: those on every case (its simulation, its fit, the
/// first phase, and its `uncertainty` block), and, when the case has no block, on the block's
/// defaults.
fn uncertainty_caps(limits: &Limits, spec: &CaseSpec, problems: &mut Problems) {
    case_caps(limits, spec, "", problems);
    if spec.uncertainty.is_none() {
        uncertainty_block_caps(limits, &Default::default(), "", " (the default)", problems);
    }
}

/// An uncertainty run's work: fit, sample and report within the server's time cap, with the job's
/// cancellation mirrored into the run's flag (polled inside every phase's loops, so a `DELETE`
/// stops the fit, the start and the sampler alike), then render its table and plot. With several
/// ensembles each round's ensembles are chunk tasks any worker may claim ([`ChunkShards`]);
/// `document` is the case as submitted, which every chunk carries.
fn uncertainty_work(
    problem: &UncertaintyProblem,
    document: &str,
    time_cap: Duration,
    progress: &mut ServiceProgress<'_>,
) -> Result<JobOutput, JobFailure> {
    let cancel = AtomicBool::new(false);
    let token = progress.cancellation();
    let parent = progress.job_id().to_string();
    let started = Instant::now();
    let deadline = started.checked_add(time_cap);
    let shared = Mutex::new(progress);
    let last = Mutex::new(None::<UncertaintySnapshot>);
    let report = std::thread::scope(|scope| {
        let (finished, watching) = channel::<()>();
        let flag = &cancel;
        scope.spawn(move || {
            while let Err(RecvTimeoutError::Timeout) = watching.recv_timeout(CANCEL_POLL) {
                if token.is_cancelled() {
                    flag.store(true, Ordering::Relaxed);
                    break;
                }
            }
        });
        let mut forward = |s: &UncertaintySnapshot| {
            *lock(&last) = Some(s.clone());
            lock(&shared).report_uncertainty(s)
        };
        let mut shards = ChunkShards {
            progress: &shared,
            last: &last,
            parent,
            case: document,
            started,
            deadline: deadline.unwrap_or_else(|| started + Duration::from_secs(365 * 86_400)),
        };
        let report = problem.run_sharded(&mut forward, &cancel, deadline, &mut shards);
        drop(finished);
        report
    });
    // The best point failed to simulate: a property of the submitted case, so the user sees it.
    let report = report.map_err(|e| JobFailure::Input(e.to_string()))?;
    let svg =
        plot::render_svg(&report).map_err(|e| tracing::warn!(error = %e, "the uncertainty plot cannot be drawn")).ok();
    Ok(JobOutput {
        stopped_early: report.stopped == SamplingStopped::Cancelled,
        result_json: result_json(&report)?,
        result_csv: Some(report.samples.to_csv()),
        result_svg: svg,
        error_percent: Some(report.best.error_percent),
    })
}

/// The lock of `m`, also when a thread panicked holding it (the data is a snapshot or the
/// progress adapter, whole either way).
fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The document of an uncertainty chunk task: one round of one independent ensemble, with the
/// case it samples (the posterior depends on the case alone).
#[derive(serde::Serialize, serde::Deserialize)]
struct ChunkDocument {
    /// The uncertainty run's id.
    parent: String,
    /// The round.
    round: u64,
    /// The ensemble's index.
    ensemble: usize,
    /// Steps to make.
    steps: usize,
    /// The ensemble's state at the start of the round.
    state: EnsembleState,
    /// The `crashfit.case/1` document exactly as submitted.
    case: String,
}

/// [`Shards`] of a service: every round's ensembles are [`JobKind::UncertaintyChunk`] tasks of
/// the run (ids `{run}.{round}.{ensemble}`), run by whichever workers claim them, this one
/// included ([`ServiceProgress::run_chunks`]).
struct ChunkShards<'p, 'a> {
    progress: &'p Mutex<&'p mut ServiceProgress<'a>>,
    last: &'p Mutex<Option<UncertaintySnapshot>>,
    parent: String,
    case: &'p str,
    started: Instant,
    deadline: Instant,
}

impl Shards for ChunkShards<'_, '_> {
    fn advance(
        &mut self,
        posterior: &Posterior<'_>,
        round: u64,
        states: &[EnsembleState],
        steps: usize,
        _cancel: &AtomicBool,
    ) -> Result<Option<Vec<EnsembleSegment>>, String> {
        let all: usize = states.iter().map(|s| s.positions.len()).sum();
        let tasks = states
            .iter()
            .enumerate()
            .map(|(g, state)| {
                let doc = ChunkDocument {
                    parent: self.parent.clone(),
                    round,
                    ensemble: g,
                    steps,
                    state: state.clone(),
                    case: self.case.to_string(),
                };
                Ok(ChunkTask { input_json: result_json(&doc)?, size: (steps * state.positions.len()) as u64 })
            })
            .collect::<Result<Vec<_>, JobFailure>>()
            .map_err(failure)?;
        let base = lock(self.last).clone();
        let started = self.started;
        let progress_of = |s: &Snapshot| {
            let (evaluations, made, acceptance_rate, max_rhat, smallest_ess) =
                base.as_ref().map_or((0, 0, 0.0, None, None), |b| {
                    (b.evaluations, b.steps, b.acceptance_rate, b.max_rhat, b.smallest_ess)
                });
            JobProgress::Uncertainty(UncertaintySnapshot {
                phase: Phase::Sampling,
                evaluations: evaluations + s.evaluations,
                steps: made + (s.evaluations as usize).checked_div(all).unwrap_or(0),
                acceptance_rate,
                elapsed_s: started.elapsed().as_secs_f64(),
                fit: None,
                max_rhat,
                smallest_ess,
            })
        };
        let set = ChunkSet {
            kind: JobKind::UncertaintyChunk,
            group: format!("{}.{round}", self.parent),
            tasks: &tasks,
            unit: "evaluations",
            progress: &progress_of,
        };
        let mut run_here = |g: usize, p: &mut dyn Progress| {
            let segment = run_segment(posterior, &states[g], steps, p);
            Ok((result_json(&segment)?, segment.steps == steps))
        };
        let end = lock(self.progress).run_chunks(&set, self.deadline, &mut run_here).map_err(failure)?;
        let results = match end {
            ChunksEnd::Failed(detail) => return Err(format!("round {round} of the ensembles: {detail}")),
            ChunksEnd::Results(results) => results,
        };
        let mut segments = Vec::with_capacity(results.len());
        for json in results {
            // A chunk without a result, or cut short: the run was stopped.
            let Some(json) = json else { return Ok(None) };
            let segment: EnsembleSegment =
                serde_json::from_str(&json).map_err(|e| format!("a stored ensemble round cannot be read: {e}"))?;
            if segment.steps != steps {
                return Ok(None);
            }
            segments.push(segment);
        }
        Ok(Some(segments))
    }
}

/// A job failure as the detail a sampling round fails with.
fn failure(e: JobFailure) -> String {
    match e {
        JobFailure::Input(m) => m,
        JobFailure::Internal(m) => {
            tracing::error!(error = %m, "an ensemble round failed");
            "internal error while running the ensembles (logged)".into()
        }
    }
}

/// Advance one ensemble's round with a job's progress adapter: a snapshot before every step
/// (its evaluations: the walkers' proposals so far), stopping once the adapter answers `Break` or
/// asks to cancel.
fn run_segment(
    posterior: &Posterior<'_>,
    state: &EnsembleState,
    steps: usize,
    p: &mut dyn Progress,
) -> EnsembleSegment {
    let walkers = state.positions.len() as u64;
    let started = Instant::now();
    let log_density = |x: &[f64], threshold: f64| posterior.log_density_above(x, threshold);
    let mut before_step = |made: usize| {
        if p.cancel_requested() {
            return ControlFlow::Break(());
        }
        p.report(&Snapshot {
            stage: Stage::Global,
            evaluations: made as u64 * walkers,
            best_error_percent: f64::NAN,
            best_params: Vec::new(),
            elapsed_s: started.elapsed().as_secs_f64(),
        })
    };
    advance_ensemble(&log_density, state, steps, &mut before_step)
}

/// Parse an uncertainty chunk task's document into its work: one round of one ensemble of the
/// run, its case checked as the run's `POST` checks it; the result is the
/// [`EnsembleSegment`] as JSON.
pub(super) fn prepare_chunk(bytes: &[u8], limits: &Limits) -> Result<Submission, ApiError> {
    let doc: ChunkDocument = serde_json::from_slice(bytes)
        .map_err(|e| ApiError::BadRequest(format!("not an uncertainty chunk's document: {e}")))?;
    let (case, _) = parse_case(doc.case.as_bytes(), |spec, problems| uncertainty_caps(limits, spec, problems))?;
    let problem = UncertaintyProblem::new(case).map_err(ApiError::Invalid)?;
    let dim = problem.posterior().dim();
    let walkers = problem.walkers(dim);
    let state = &doc.state;
    let fits = doc.ensemble < problem.spec.ensembles
        && (1..=CHECK_EVERY).contains(&doc.steps)
        && state.positions.len() == walkers
        && state.positions.iter().all(|x| x.len() == dim)
        && state.log_density.len() == walkers
        && state.noise.len() == dim;
    if !fits {
        return Err(ApiError::BadRequest(format!(
            "ensemble {} of round {} is not a chunk of uncertainty run {} ({} ensembles of {walkers} walkers, {dim} \
             coordinates)",
            doc.ensemble, doc.round, doc.parent, problem.spec.ensembles
        )));
    }
    let work: Work = Box::new(move |progress| {
        let posterior = problem.posterior();
        let segment = run_segment(&posterior, &doc.state, doc.steps, progress);
        Ok(JobOutput {
            stopped_early: segment.steps < doc.steps,
            result_json: result_json(&segment)?,
            result_csv: None,
            result_svg: None,
            error_percent: None,
        })
    });
    Ok(Submission { work, input_json: String::from_utf8_lossy(bytes).into_owned(), name: None })
}

/// Start an uncertainty run.
///
/// Validates the case (it needs `evidence`, a `fit` block and, optionally, an `uncertainty` block:
/// without one, its defaults and no uncertain inputs), stores it and queues the run on the same
/// workers as fits and studies: `202 Accepted` with `Location: /v1/uncertainties/{id}`. The server
/// caps the fit's limits and the run's `uncertainty.time_limit_s` and `uncertainty.max_evaluations`
/// (422 naming the field above a cap). With `?wait=true` the answer waits up to the server's wait
/// limit: `200` with the finished run, or `202` if it is still running. `503` with `Retry-After`
/// when every worker is busy and the queue is full.
#[utoipa::path(
    post,
    path = "/v1/uncertainties",
    tag = "uncertainties",
    params(CreateParams),
    request_body(content = CaseSpec, content_type = "application/json",
        description = "A `crashfit.case/1` document with `evidence`, `fit` and optionally `uncertainty`"),
    responses(
        (status = 200, description = "`wait=true`: the finished run", body = UncertaintyResource),
        (status = 202, description = "Accepted; follow `Location`", body = UncertaintyResource,
            headers(("Location" = String, description = "The run's URL"))),
        BodyProblems,
        QueueProblems,
    ),
    security((), ("bearer" = []))
)]
pub async fn create_uncertainty(
    State(state): State<AppState>,
    query: Result<Query<CreateParams>, QueryRejection>,
    JsonBody(bytes): JsonBody,
) -> Result<Response, ApiError> {
    create_job::<UncertaintyResource>(&state, query, bytes, prepare_uncertainty).await
}

/// Parse and validate an uncertainty run's case against `limits` into its work:
/// `POST /v1/uncertainties`, and a worker rebuilding a run it claimed.
pub(super) fn prepare_uncertainty(bytes: &[u8], limits: &Limits) -> Result<Submission, ApiError> {
    let (case, input_json) = parse_case(bytes, |spec, problems| uncertainty_caps(limits, spec, problems))?;
    let problem = UncertaintyProblem::new(case).map_err(ApiError::Invalid)?;
    let name = problem.fit.case.spec.name.clone();
    let time_cap = Duration::try_from_secs_f64(limits.max_uncertainty_time_s).unwrap_or(Duration::MAX);
    let max_bytes = limits.max_response_bytes;
    let document = input_json.clone();
    let work: Work = Box::new(move |progress| {
        uncertainty_work(&problem, &document, time_cap, progress)?
            .within(max_bytes, "raise simulation.trajectory_interval_s or lower uncertainty.max_evaluations")
    });
    Ok(Submission { work, input_json, name })
}

/// List uncertainty runs, newest first.
#[utoipa::path(
    get,
    path = "/v1/uncertainties",
    tag = "uncertainties",
    params(ListParams),
    responses(
        (status = 200, description = "A page of uncertainty runs", body = UncertaintyList),
        ListProblems,
    ),
    security((), ("bearer" = []))
)]
pub async fn list_uncertainties(
    State(state): State<AppState>,
    query: Result<Query<ListParams>, QueryRejection>,
) -> Result<Json<UncertaintyList>, ApiError> {
    let (rows, next_cursor) = list_page(&state, JobKind::Uncertainty, query).await?;
    Ok(Json(UncertaintyList { items: rows.into_iter().map(Into::into).collect(), next_cursor }))
}

/// An uncertainty run: status, progress and, once it has ended, its report.
///
/// `progress` is an `UncertaintySnapshot`: the phase (`fit`, then `sampling`), evaluations,
/// ensemble steps, acceptance rate and, from the first convergence check, the largest split R̂
/// and smallest ESS. `result` is the `crashfit.uncertainty/1` report.
/// `GET /v1/uncertainties/{id}.csv` is the sample table (see its own entry).
#[utoipa::path(
    get,
    path = "/v1/uncertainties/{id}",
    tag = "uncertainties",
    params(("id" = String, Path, description = "Uncertainty run id")),
    responses(
        (status = 200, description = "The uncertainty run", body = UncertaintyResource),
        JobProblems,
    ),
    security((), ("bearer" = []))
)]
pub async fn get_uncertainty(State(state): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    if let Some(id) = id.strip_suffix(".csv") {
        return artifact(&state, JobKind::Uncertainty, id.to_string(), CSV, "table", |r| r.result_csv).await;
    }
    get_job::<UncertaintyResource>(&state, id).await
}

/// An uncertainty run's thinned sample table as CSV.
///
/// Byte for byte what `crashfit uncertainty --csv` prints for the same case: a header of
/// `param[:vehicle[:wheel]]` per sampled parameter (the `fit.vary` entries, then the uncertain
/// inputs, each in its parameter's unit) and `log_posterior`, then one row per kept draw. `409`
/// while the run goes on; `404` also for a run that ended without a result (failed, or
/// interrupted by a crash).
#[utoipa::path(
    get,
    path = "/v1/uncertainties/{id}.csv",
    tag = "uncertainties",
    params(("id" = String, Path, description = "Uncertainty run id")),
    responses(
        (status = 200, description = "The sample table", content_type = "text/csv", body = String),
        JobProblems,
        (status = 409, description = "Not finished yet", body = Problem, content_type = "application/problem+json"),
    ),
    security((), ("bearer" = []))
)]
pub async fn uncertainty_csv() {
    // Documentation only: `get_uncertainty` answers this path (see the module docs).
}

/// An uncertainty run's plot as SVG.
///
/// The same drawing as `crashfit uncertainty --plot` makes: a histogram per sampled parameter with
/// its median and credible interval marked, and the joint scatter of the two impact speeds.
/// `409` while the run goes on; `404` also for a run that ended without a plot.
#[utoipa::path(
    get,
    path = "/v1/uncertainties/{id}/plot.svg",
    tag = "uncertainties",
    params(("id" = String, Path, description = "Uncertainty run id")),
    responses(
        (status = 200, description = "The plot", content_type = "image/svg+xml", body = String),
        JobProblems,
        (status = 409, description = "Not finished yet", body = Problem, content_type = "application/problem+json"),
    ),
    security((), ("bearer" = []))
)]
pub async fn uncertainty_plot(State(state): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    artifact(&state, JobKind::Uncertainty, id, SVG, "plot", |r| r.result_svg).await
}

/// Cancel an uncertainty run.
///
/// A queued run ends at once; a running one stops within an evaluation or an ensemble step, in
/// whatever phase it is (the fit, the start's scan and Laplace step, or sampling), and reports the
/// draws made before (`status: cancelled`, report with `stopped: cancelled`). Answers `200` with
/// the final run once it has stopped, `202` if it is still stopping, `409` if it had already
/// finished.
#[utoipa::path(
    delete,
    path = "/v1/uncertainties/{id}",
    tag = "uncertainties",
    params(("id" = String, Path, description = "Uncertainty run id")),
    responses(
        (status = 200, description = "Cancelled; the run as it ended", body = UncertaintyResource),
        (status = 202, description = "Cancel requested; still stopping", body = UncertaintyResource),
        JobProblems,
        (status = 409, description = "Already finished", body = Problem, content_type = "application/problem+json"),
    ),
    security((), ("bearer" = []))
)]
pub async fn cancel_uncertainty(State(state): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    cancel_and_answer::<UncertaintyResource>(&state, id).await
}

/// Follow an uncertainty run's progress (server-sent events).
///
/// Event `snapshot` on connect, `progress` (with an `id`) after every fit generation and ensemble
/// step, then `done` when the run reaches a terminal status, and the stream ends. Every event's
/// data is a `JobEvent` whose `progress` is an `UncertaintySnapshot`; fetch the run for its report.
#[utoipa::path(
    get,
    path = "/v1/uncertainties/{id}/events",
    tag = "uncertainties",
    params(("id" = String, Path, description = "Uncertainty run id")),
    responses(
        (status = 200, description = "Event stream; each event's `data` is a JobEvent",
            content_type = "text/event-stream", body = JobEvent),
        JobProblems,
    ),
    security((), ("bearer" = []))
)]
pub async fn uncertainty_events(State(state): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    job_events(&state, JobKind::Uncertainty, id).await
}

/// The case of an uncertainty run, exactly as submitted.
#[utoipa::path(
    get,
    path = "/v1/uncertainties/{id}/case",
    tag = "uncertainties",
    params(("id" = String, Path, description = "Uncertainty run id")),
    responses(
        (status = 200, description = "The submitted `crashfit.case/1` document", body = CaseSpec),
        JobProblems,
    ),
    security((), ("bearer" = []))
)]
pub async fn uncertainty_case(State(state): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    submitted_document(&state, JobKind::Uncertainty, id).await
}
