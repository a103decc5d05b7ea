//! Jobs — fits and studies — with admission into one bounded queue, one worker pool sized to the
//! cores, cancellation, live progress for `GET` and SSE, and a store write at every transition.
//!
//! Every accepted job holds an *admission* permit (workers + queue capacity in total) from
//! submission to its end, so "is the queue full" has a deterministic answer; it then waits for
//! one of the *worker* permits (a FIFO semaphore) and runs on the blocking pool with its tracing
//! span. Cancellation is a [`CancellationToken`] per job, a child of the server's shutdown token:
//! the progress adapter answers `Break` once it fires, and the job returns what it has so far.
//!
//! What a job computes is a [`Work`] closure over the core's [`Progress`] trait; fits and
//! studies differ only in that closure and in the [`JobKind`] stored with them.
//!
//! The jobs' parallel work runs on the service's own rayon pool (one thread per core), not the
//! process-wide one: whatever else uses rayon in the process cannot stall a fit's generation or a
//! study's batch, which are also the granularity of their cancellation.

use std::collections::HashMap;
use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::sync::{watch, OwnedSemaphorePermit, Semaphore};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use tracing::Instrument;

use crate::fit::{Progress, Snapshot};
use crate::store::{Finish, JobKind, JobStatus, Store};

use super::error::{cause_chain, ApiError};

/// How often a running job's progress is written to the store (the rest only go to watchers).
const PERSIST_PROGRESS_EVERY: Duration = Duration::from_secs(1);

/// What a job's work produced.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct JobOutput {
    /// The work stopped early because its progress adapter answered `Break` (a cancel or a
    /// shutdown); the result holds what it had found by then.
    pub stopped_early: bool,
    /// The result document (JSON).
    pub result_json: String,
    /// A study's table as CSV.
    pub result_csv: Option<String>,
    /// A study's plot as SVG.
    pub result_svg: Option<String>,
    /// The result's best evidence error, percent.
    pub error_percent: Option<f64>,
}

/// Why a job's work produced no result.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum JobFailure {
    /// A property of the submitted document (e.g. a fit's best case cannot be simulated): the
    /// message is shown to the user.
    Input(String),
    /// A server fault: the message is logged, the user sees only that it happened.
    Internal(String),
}

/// The computation of a job, run on a blocking thread with the service's progress adapter.
pub type Work = Box<dyn FnOnce(&mut dyn Progress) -> Result<JobOutput, JobFailure> + Send>;

/// Serialise a job's result document; failing to is a server fault.
pub fn result_json(value: &impl serde::Serialize) -> Result<String, JobFailure> {
    serde_json::to_string(value).map_err(|e| JobFailure::Internal(format!("cannot serialise the result: {e}")))
}

/// What watchers of a live job see.
#[derive(Clone, Debug, PartialEq)]
pub struct LiveState {
    /// Current status.
    pub status: JobStatus,
    /// Latest progress snapshot.
    pub progress: Option<Snapshot>,
    /// Bumped on every change; the SSE event id.
    pub seq: u64,
    /// Why the job failed or was interrupted.
    pub detail: Option<String>,
}

/// A job this process is queueing or running.
#[derive(Debug)]
pub struct LiveJob {
    /// Public id.
    pub id: String,
    /// What it computes.
    pub kind: JobKind,
    cancel: CancellationToken,
    user_cancelled: AtomicBool,
    state: watch::Sender<LiveState>,
}

impl LiveJob {
    /// The current state.
    pub fn current(&self) -> LiveState {
        self.state.borrow().clone()
    }

    /// Watch the state.
    pub fn subscribe(&self) -> watch::Receiver<LiveState> {
        self.state.subscribe()
    }

    fn publish(&self, status: JobStatus, progress: Option<Snapshot>, detail: Option<String>) {
        self.state.send_modify(|s| {
            s.status = status;
            if progress.is_some() {
                s.progress = progress;
            }
            if detail.is_some() {
                s.detail = detail;
            }
            s.seq += 1;
        });
    }

    /// Wait until the job reaches a terminal status or `timeout` passes; true if it did.
    pub async fn wait_terminal(&self, timeout: Duration) -> bool {
        let mut rx = self.subscribe();
        let reached = tokio::time::timeout(timeout, rx.wait_for(|s| s.status.is_terminal())).await;
        reached.is_ok_and(|r| r.is_ok())
    }
}

/// The metric names of one kind of job.
struct JobMetrics {
    queued: &'static str,
    running: &'static str,
    finished_total: &'static str,
    progress_total: &'static str,
}

fn metrics_of(kind: JobKind) -> JobMetrics {
    match kind {
        JobKind::Fit => JobMetrics {
            queued: "crashfit_fits_queued",
            running: "crashfit_fits_running",
            finished_total: "crashfit_fits_finished_total",
            progress_total: "crashfit_fit_evaluations_total",
        },
        JobKind::Study => JobMetrics {
            queued: "crashfit_studies_queued",
            running: "crashfit_studies_running",
            finished_total: "crashfit_studies_finished_total",
            progress_total: "crashfit_study_runs_total",
        },
    }
}

/// The job manager.
#[derive(Debug)]
pub struct Jobs {
    store: Arc<Store>,
    admission: Arc<Semaphore>,
    workers: Arc<Semaphore>,
    live: Mutex<HashMap<String, Arc<LiveJob>>>,
    tracker: TaskTracker,
    shutdown: CancellationToken,
    retry_after_s: u64,
    pool: Option<Arc<rayon::ThreadPool>>,
}

impl Jobs {
    /// A manager running at most `workers` jobs at once with `queue` more waiting.
    pub fn new(store: Arc<Store>, workers: usize, queue: usize, retry_after_s: u64) -> Self {
        let workers = workers.max(1);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(super::cores())
            .thread_name(|i| format!("crashfit-job-{i}"))
            .build()
            .map_err(|e| tracing::warn!(error = %e, "no dedicated job thread pool; using rayon's global one"))
            .ok()
            .map(Arc::new);
        Self {
            store,
            admission: Arc::new(Semaphore::new(workers + queue)),
            workers: Arc::new(Semaphore::new(workers)),
            live: Mutex::new(HashMap::new()),
            tracker: TaskTracker::new(),
            shutdown: CancellationToken::new(),
            retry_after_s,
            pool,
        }
    }

    /// The token cancelled when the server shuts down.
    pub fn shutdown_token(&self) -> &CancellationToken {
        &self.shutdown
    }

    fn live_map(&self) -> std::sync::MutexGuard<'_, HashMap<String, Arc<LiveJob>>> {
        self.live.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The live job of `kind` with this id, if this process is queueing or running it.
    pub fn live(&self, kind: JobKind, id: &str) -> Option<Arc<LiveJob>> {
        self.live_map().get(id).filter(|l| l.kind == kind).cloned()
    }

    /// Snapshots of every live job of `kind`.
    pub fn live_states(&self, kind: JobKind) -> Vec<LiveState> {
        self.live_map().values().filter(|l| l.kind == kind).map(|l| l.current()).collect()
    }

    /// Accept a job: persist it as queued with its submitted document and schedule `work`. Fails
    /// with 503 when the queue is full or the server is stopping.
    pub async fn submit(
        self: &Arc<Self>,
        kind: JobKind,
        work: Work,
        input_json: String,
        name: Option<String>,
    ) -> Result<Arc<LiveJob>, ApiError> {
        if self.shutdown.is_cancelled() {
            return Err(ApiError::ShuttingDown);
        }
        let permit = self
            .admission
            .clone()
            .try_acquire_owned()
            .map_err(|_| ApiError::QueueFull { retry_after_s: self.retry_after_s })?;
        let id = uuid::Uuid::new_v4().to_string();
        let store = self.store.clone();
        let row_id = id.clone();
        tokio::task::spawn_blocking(move || store.insert_queued(kind, &row_id, name.as_deref(), &input_json)).await??;
        let (state, _) = watch::channel(LiveState { status: JobStatus::Queued, progress: None, seq: 0, detail: None });
        let live = Arc::new(LiveJob {
            id: id.clone(),
            kind,
            cancel: self.shutdown.child_token(),
            user_cancelled: AtomicBool::new(false),
            state,
        });
        self.live_map().insert(id.clone(), live.clone());
        metrics::gauge!(metrics_of(kind).queued).increment(1.0);
        let span = tracing::info_span!(parent: None, "job", kind = %kind, job_id = %id);
        span.follows_from(tracing::Span::current());
        tracing::info!(parent: &span, "{kind} queued");
        let jobs = self.clone();
        let job_live = live.clone();
        self.tracker.spawn(jobs.run(job_live, work, permit, span.clone()).instrument(span));
        Ok(live)
    }

    /// Ask a live, unfinished job of `kind` to stop (`DELETE`); `None` when there is none.
    pub fn cancel(&self, kind: JobKind, id: &str) -> Option<Arc<LiveJob>> {
        let live = self.live(kind, id)?;
        if live.current().status.is_terminal() {
            return None;
        }
        live.user_cancelled.store(true, Ordering::SeqCst);
        live.cancel.cancel();
        Some(live)
    }

    /// Stop: refuse new jobs, cancel queued and running ones (each persists what it has so far)
    /// and wait up to `grace` for them.
    pub async fn shutdown(&self, grace: Duration) {
        self.shutdown.cancel();
        self.tracker.close();
        if tokio::time::timeout(grace, self.tracker.wait()).await.is_err() {
            tracing::warn!(?grace, "jobs still running after the shutdown grace period");
        }
    }

    /// Persist a terminal state from the async side; a failure to is logged.
    async fn persist_end(&self, id: &str, status: JobStatus, detail: Option<&'static str>) {
        let store = self.store.clone();
        let id = id.to_string();
        let finish = move || store.finish(&id, &Finish::without_result(status, detail));
        if let Err(e) = tokio::task::spawn_blocking(finish).await.map_err(ApiError::from).and_then(|r| Ok(r?)) {
            tracing::error!(error = %cause_chain(&e), %status, "cannot persist the end of a job");
        }
    }

    async fn run(
        self: Arc<Self>,
        live: Arc<LiveJob>,
        work: Work,
        _admission: OwnedSemaphorePermit,
        span: tracing::Span,
    ) {
        let names = metrics_of(live.kind);
        let worker = tokio::select! {
            biased;
            _ = live.cancel.cancelled() => None,
            permit = self.workers.clone().acquire_owned() => permit.ok(),
        };
        metrics::gauge!(names.queued).decrement(1.0);
        let Some(_worker) = worker else {
            let (status, detail) = if live.user_cancelled.load(Ordering::SeqCst) {
                (JobStatus::Cancelled, None)
            } else {
                (JobStatus::Interrupted, Some("the server shut down before this job started; resubmit its document"))
            };
            self.persist_end(&live.id, status, detail).await;
            self.end(&live, status, detail.map(String::from));
            return;
        };
        metrics::gauge!(names.running).increment(1.0);
        let store = self.store.clone();
        let job = live.clone();
        let pool = self.pool.clone();
        let result = tokio::task::spawn_blocking(move || {
            let run = || span.in_scope(|| execute(&store, &job, work));
            match pool {
                Some(pool) => pool.install(run),
                None => run(),
            }
        })
        .await;
        metrics::gauge!(names.running).decrement(1.0);
        let (status, detail) = match result {
            Ok(end) => end,
            Err(e) => {
                // A panicking job fails alone; its cause goes to the log, not to the client.
                tracing::error!(error = %cause_chain(&e), "job worker panicked");
                let detail = "internal error while running (logged)";
                self.persist_end(&live.id, JobStatus::Failed, Some(detail)).await;
                (JobStatus::Failed, Some(detail.to_string()))
            }
        };
        self.end(&live, status, detail);
    }

    /// Publish the terminal state (after it is persisted) and forget the job.
    fn end(&self, live: &LiveJob, status: JobStatus, detail: Option<String>) {
        live.publish(status, None, detail);
        metrics::counter!(metrics_of(live.kind).finished_total, "status" => status.as_str()).increment(1);
        tracing::info!(%status, "{} finished", live.kind);
        self.live_map().remove(&live.id);
    }
}

const TAKEN_OVER: &str = "the job was taken over by another server on the same data directory";

/// Run one job on a blocking thread and persist its end. Returns the terminal status and detail.
fn execute(store: &Store, live: &LiveJob, work: Work) -> (JobStatus, Option<String>) {
    let internal = |what: &str, e: &(dyn std::error::Error + 'static)| {
        tracing::error!(error = %cause_chain(e), "internal error while {what}");
        (JobStatus::Failed, Some(format!("internal error while {what} (logged)")))
    };
    match store.mark_running(&live.id) {
        Ok(true) => {}
        // Another process on the same data directory has already marked it interrupted.
        Ok(false) => return (JobStatus::Interrupted, Some(TAKEN_OVER.into())),
        Err(e) => return internal("starting", &e),
    }
    live.publish(JobStatus::Running, None, None);
    tracing::info!("{} running", live.kind);
    let mut adapter = ServiceProgress {
        live,
        store,
        last_persist: Instant::now(),
        progress_total: metrics_of(live.kind).progress_total,
        evaluations: 0,
    };
    let outcome = work(&mut adapter);
    let last = live.current().progress;
    let progress_json = last.as_ref().and_then(|s| serde_json::to_string(s).ok());
    let user_cancelled = live.user_cancelled.load(Ordering::SeqCst);
    let (status, output, detail) = match outcome {
        Ok(output) => {
            let (status, detail) = match output.stopped_early {
                true if user_cancelled => (JobStatus::Cancelled, None),
                true => (
                    JobStatus::Interrupted,
                    Some("the server shut down; the result holds what was found before it stopped".to_string()),
                ),
                false => (JobStatus::Done, None),
            };
            (status, Some(output), detail)
        }
        // A property of the submitted document, so the user sees it.
        Err(JobFailure::Input(message)) => (JobStatus::Failed, None, Some(message)),
        Err(JobFailure::Internal(message)) => {
            tracing::error!(error = %message, "job failed");
            (JobStatus::Failed, None, Some("internal error while saving the result (logged)".into()))
        }
    };
    let finish = Finish {
        status,
        result_json: output.as_ref().map(|o| o.result_json.as_str()),
        result_csv: output.as_ref().and_then(|o| o.result_csv.as_deref()),
        result_svg: output.as_ref().and_then(|o| o.result_svg.as_deref()),
        error_percent: output.as_ref().and_then(|o| o.error_percent),
        progress_json: progress_json.as_deref(),
        detail: detail.as_deref(),
    };
    match store.finish(&live.id, &finish) {
        Ok(true) => (status, detail),
        Ok(false) => (JobStatus::Interrupted, Some(TAKEN_OVER.into())),
        Err(e) => internal("saving the result", &e),
    }
}

/// The service's progress adapter: publishes every snapshot to watchers, persists one a second,
/// counts evaluations (fits) or runs (studies) for `/metrics`, and answers `Break` once the job is
/// cancelled.
struct ServiceProgress<'a> {
    live: &'a LiveJob,
    store: &'a Store,
    last_persist: Instant,
    progress_total: &'static str,
    evaluations: u64,
}

impl Progress for ServiceProgress<'_> {
    fn report(&mut self, snapshot: &Snapshot) -> ControlFlow<()> {
        metrics::counter!(self.progress_total).increment(snapshot.evaluations.saturating_sub(self.evaluations));
        self.evaluations = snapshot.evaluations;
        self.live.publish(JobStatus::Running, Some(snapshot.clone()), None);
        if self.last_persist.elapsed() >= PERSIST_PROGRESS_EVERY {
            self.last_persist = Instant::now();
            if let Ok(json) = serde_json::to_string(snapshot) {
                if let Err(e) = self.store.save_progress(&self.live.id, &json) {
                    tracing::warn!(error = %cause_chain(&e), "cannot persist progress");
                }
            }
        }
        if self.live.cancel.is_cancelled() {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    }

    /// Polled before every evaluation: a `DELETE` or a shutdown stops the job at once, in
    /// whatever stage it is, without waiting for its next snapshot.
    fn cancel_requested(&self) -> bool {
        self.live.cancel.is_cancelled()
    }
}
