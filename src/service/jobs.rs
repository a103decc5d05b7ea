//! Jobs — fits, studies and uncertainty runs — with admission into one bounded queue, one worker pool sized to the
//! cores, cancellation, live progress for `GET` and SSE, and a store write at every transition.
//!
//! Every accepted job holds an *admission* permit (workers + queue capacity in total) from
//! submission to its end, so "is the queue full" has a deterministic answer; it then waits for
//! one of the *worker* permits (a FIFO semaphore) and runs on the blocking pool with its tracing
//! span. Cancellation is a [`CancellationToken`] per job, a child of the server's shutdown token:
//! the progress adapter answers `Break` once it fires, and the job returns what it has so far.
//!
//! What a job computes is a [`Work`] closure over the service's [`ServiceProgress`] adapter (the
//! core's [`Progress`] for fits and studies, [`ServiceProgress::report_uncertainty`] for an
//! uncertainty run); the kinds differ only in that closure and in the [`JobKind`] stored with them.
//!
//! Each running job has its own rayon pool of `job_threads` threads (by default one per core),
//! built when it starts and dropped when it ends. One pool shared by all jobs let a single job
//! monopolise it: `ThreadPool::install` from a second worker only queues its closure in the
//! pool's injector, and busy pool threads serve their own deques (a fit's polish of thousands of
//! starts) before the injector, so the second job sat `queued`, holding a free worker permit, until
//! the first finished. With a pool per job the operating system shares the cores between the
//! running jobs, and each job's stages poll its cancellation before every evaluation (or study run).
//!
//! Shutdown cancels every job, waits up to a grace period for them to store what they have, and
//! then records any job still going as `interrupted` (or `cancelled`, when a `DELETE` came first)
//! with its last progress, so that no row stays `queued` or `running` and every event stream gets
//! its `done`.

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
use crate::store::{Finish, JobKind, JobStatus, JobStore};
use crate::uncertainty::UncertaintySnapshot;

use super::error::{cause_chain, ApiError};

/// How often a running job's progress is written to the store (the rest only go to watchers).
const PERSIST_PROGRESS_EVERY: Duration = Duration::from_secs(1);

/// Detail of a running job the server stopped; its result holds what it had found.
const SHUT_DOWN_RUNNING: &str = "the server shut down; the result holds what was found before it stopped";
/// Detail of a queued job the server stopped before it started.
const SHUT_DOWN_QUEUED: &str = "the server shut down before this job started; resubmit its document";
/// Detail of a job that had not stopped by the end of the shutdown grace period.
const SHUT_DOWN_STRAGGLER: &str =
    "the server shut down before this job stopped; only its last progress is kept (resubmit its document)";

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

impl JobOutput {
    /// Bytes of the stored result: the document, the table and the plot.
    pub fn size_bytes(&self) -> usize {
        self.result_json.len()
            + self.result_csv.as_ref().map_or(0, String::len)
            + self.result_svg.as_ref().map_or(0, String::len)
    }

    /// This output if it fits in `max_bytes` (the server's `--max-response-bytes`), else a
    /// failure the user sees: a result too large to store and serve is refused like a too-large
    /// `POST /v1/simulate` answer. `what` names the fields that drive the size.
    pub fn within(self, max_bytes: usize, what: &str) -> Result<Self, JobFailure> {
        let size = self.size_bytes();
        if size <= max_bytes {
            return Ok(self);
        }
        Err(JobFailure::Input(format!(
            "the result is {size} bytes, over this server's --max-response-bytes of {max_bytes}; {what}"
        )))
    }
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
pub type Work = Box<dyn FnOnce(&mut ServiceProgress<'_>) -> Result<JobOutput, JobFailure> + Send>;

/// A job's latest progress: a fit's or a study's snapshot, or an uncertainty run's.
#[derive(Clone, Debug, PartialEq, serde::Serialize, utoipa::ToSchema)]
#[serde(untagged)]
pub enum JobProgress {
    /// A fit's snapshot; a study's, whose `evaluations` counts finished runs.
    Fit(Snapshot),
    /// An uncertainty run's: its phase, evaluations, ensemble steps, acceptance and the latest
    /// convergence check.
    Uncertainty(UncertaintySnapshot),
}

impl JobProgress {
    /// Evaluations (fits, uncertainty runs) or finished runs (studies) so far.
    pub fn evaluations(&self) -> u64 {
        match self {
            JobProgress::Fit(s) => s.evaluations,
            JobProgress::Uncertainty(s) => s.evaluations,
        }
    }

    /// Wall time since the job's work started, s.
    pub fn elapsed_s(&self) -> f64 {
        match self {
            JobProgress::Fit(s) => s.elapsed_s,
            JobProgress::Uncertainty(s) => s.elapsed_s,
        }
    }
}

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
    pub progress: Option<JobProgress>,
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
    /// Set once the terminal state is published; later publications are ignored.
    ended: AtomicBool,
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

    fn publish(&self, status: JobStatus, progress: Option<JobProgress>, detail: Option<String>) {
        if !self.ended.load(Ordering::SeqCst) {
            self.send(status, progress, detail);
        }
    }

    fn send(&self, status: JobStatus, progress: Option<JobProgress>, detail: Option<String>) {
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

    /// The terminal status a job that ends without running to its end takes: `cancelled` after a
    /// `DELETE`, else `interrupted` (the server is shutting down).
    fn stopped_status(&self) -> JobStatus {
        if self.user_cancelled.load(Ordering::SeqCst) {
            JobStatus::Cancelled
        } else {
            JobStatus::Interrupted
        }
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
        JobKind::Uncertainty => JobMetrics {
            queued: "crashfit_uncertainties_queued",
            running: "crashfit_uncertainties_running",
            finished_total: "crashfit_uncertainties_finished_total",
            progress_total: "crashfit_uncertainty_evaluations_total",
        },
    }
}

/// The job manager.
#[derive(Debug)]
pub struct Jobs {
    store: Arc<dyn JobStore>,
    admission: Arc<Semaphore>,
    workers: Arc<Semaphore>,
    live: Mutex<HashMap<String, Arc<LiveJob>>>,
    tracker: TaskTracker,
    shutdown: CancellationToken,
    retry_after_s: u64,
    job_threads: usize,
}

impl Jobs {
    /// A manager running at most `workers` jobs at once with `queue` more waiting, each job on
    /// its own pool of `job_threads` threads.
    pub fn new(store: Arc<dyn JobStore>, workers: usize, queue: usize, retry_after_s: u64, job_threads: usize) -> Self {
        let workers = workers.max(1);
        Self {
            store,
            admission: Arc::new(Semaphore::new(workers + queue)),
            workers: Arc::new(Semaphore::new(workers)),
            live: Mutex::new(HashMap::new()),
            tracker: TaskTracker::new(),
            shutdown: CancellationToken::new(),
            retry_after_s,
            job_threads: job_threads.max(1),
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
        self.store.insert_queued(kind, &id, name.as_deref(), &input_json).await?;
        let (state, _) = watch::channel(LiveState { status: JobStatus::Queued, progress: None, seq: 0, detail: None });
        let live = Arc::new(LiveJob {
            id: id.clone(),
            kind,
            cancel: self.shutdown.child_token(),
            user_cancelled: AtomicBool::new(false),
            ended: AtomicBool::new(false),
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
    /// and wait up to `grace` for them. A job still going after that is recorded as it stands
    /// (`interrupted` with its last progress, or `cancelled` after a `DELETE`) and its watchers
    /// get their final state; its thread may run on briefly but can no longer change its row.
    pub async fn shutdown(&self, grace: Duration) {
        self.shutdown.cancel();
        self.tracker.close();
        if tokio::time::timeout(grace, self.tracker.wait()).await.is_ok() {
            return;
        }
        let stragglers: Vec<Arc<LiveJob>> = self.live_map().values().cloned().collect();
        tracing::warn!(?grace, jobs = stragglers.len(), "jobs still running after the shutdown grace period");
        for live in stragglers {
            let status = live.stopped_status();
            let progress = live.current().progress.and_then(|p| serde_json::to_string(&p).ok());
            self.persist_end(&live.id, status, Some(SHUT_DOWN_STRAGGLER), progress).await;
            // The job may have stored its own end just before: publish whatever the row says.
            let stored = self.store.get(live.kind, &live.id).await.ok().flatten();
            match stored.filter(|r| r.status.is_terminal()) {
                Some(row) => self.end(&live, row.status, row.detail),
                None => self.end(&live, status, Some(SHUT_DOWN_STRAGGLER.into())),
            }
        }
    }

    /// Persist a terminal state without a result from the async side; a failure to is logged.
    async fn persist_end(
        &self,
        id: &str,
        status: JobStatus,
        detail: Option<&'static str>,
        progress_json: Option<String>,
    ) {
        let finish = Finish { progress_json: progress_json.as_deref(), ..Finish::without_result(status, detail) };
        if let Err(e) = self.store.finish(id, &finish).await {
            tracing::error!(error = %cause_chain(&e), %status, "cannot persist the end of a job");
        }
    }

    async fn run(
        self: Arc<Self>,
        live: Arc<LiveJob>,
        work: Work,
        admission: OwnedSemaphorePermit,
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
            let status = live.stopped_status();
            let detail = (status == JobStatus::Interrupted).then_some(SHUT_DOWN_QUEUED);
            self.persist_end(&live.id, status, detail, None).await;
            // Its place in the queue is free before anyone can see it ended: a client that
            // cancels a queued job and submits another at once is not refused.
            drop(admission);
            self.end(&live, status, detail.map(String::from));
            return;
        };
        metrics::gauge!(names.running).increment(1.0);
        let store = StoreOnThread { store: self.store.clone(), runtime: tokio::runtime::Handle::current() };
        let job = live.clone();
        let threads = self.job_threads;
        let result = tokio::task::spawn_blocking(move || {
            let run = || span.in_scope(|| execute(&store, &job, work));
            match job_pool(&job.id, threads) {
                Ok(pool) => pool.install(run),
                Err(e) => {
                    tracing::warn!(parent: &span, error = %e, "no thread pool of its own; running on rayon's global one");
                    run()
                }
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
                self.persist_end(&live.id, JobStatus::Failed, Some(detail), None).await;
                (JobStatus::Failed, Some(detail.to_string()))
            }
        };
        drop(admission);
        self.end(&live, status, detail);
    }

    /// Publish the terminal state (after it is persisted) and forget the job; only the first call
    /// for a job counts.
    fn end(&self, live: &LiveJob, status: JobStatus, detail: Option<String>) {
        if live.ended.swap(true, Ordering::SeqCst) {
            return;
        }
        live.send(status, None, detail);
        metrics::counter!(metrics_of(live.kind).finished_total, "status" => status.as_str()).increment(1);
        tracing::info!(%status, "{} finished", live.kind);
        self.live_map().remove(&live.id);
    }
}

const TAKEN_OVER: &str = "the job's row was already finished (by the shutdown, or by another server process)";

/// The rayon pool of one job, its threads named after the job.
fn job_pool(id: &str, threads: usize) -> Result<rayon::ThreadPool, rayon::ThreadPoolBuildError> {
    let short: String = id.chars().take(8).collect();
    rayon::ThreadPoolBuilder::new().num_threads(threads).thread_name(move |i| format!("job-{short}-{i}")).build()
}

/// The job store as a job's blocking thread (or its rayon pool's) calls it: each call waits on
/// the service's runtime for the store's answer.
struct StoreOnThread {
    store: Arc<dyn JobStore>,
    runtime: tokio::runtime::Handle,
}

impl StoreOnThread {
    fn finish(&self, id: &str, finish: &Finish<'_>) -> Result<bool, crate::store::StoreError> {
        self.runtime.block_on(self.store.finish(id, finish))
    }

    fn mark_running(&self, id: &str) -> Result<bool, crate::store::StoreError> {
        self.runtime.block_on(self.store.mark_running(id))
    }

    fn save_progress(&self, id: &str, progress_json: &str) -> Result<bool, crate::store::StoreError> {
        self.runtime.block_on(self.store.save_progress(id, progress_json))
    }
}

/// Run one job on a blocking thread and persist its end. Returns the terminal status and detail.
fn execute(store: &StoreOnThread, live: &LiveJob, work: Work) -> (JobStatus, Option<String>) {
    let internal = |what: &str, e: &(dyn std::error::Error + 'static)| {
        tracing::error!(error = %cause_chain(e), "internal error while {what}");
        (JobStatus::Failed, Some(format!("internal error while {what} (logged)")))
    };
    // Cancelled between getting a worker and starting: it ends as a queued job would.
    if live.cancel.is_cancelled() {
        let status = live.stopped_status();
        let detail = (status == JobStatus::Interrupted).then_some(SHUT_DOWN_QUEUED);
        return match store.finish(&live.id, &Finish::without_result(status, detail)) {
            Ok(_) => (status, detail.map(String::from)),
            Err(e) => internal("cancelling", &e),
        };
    }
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
                true => (JobStatus::Interrupted, Some(SHUT_DOWN_RUNNING.to_string())),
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
/// counts evaluations (fits, uncertainty runs) or runs (studies) for `/metrics`, and answers
/// `Break` once the job is cancelled.
pub struct ServiceProgress<'a> {
    live: &'a LiveJob,
    store: &'a StoreOnThread,
    last_persist: Instant,
    progress_total: &'static str,
    evaluations: u64,
}

impl ServiceProgress<'_> {
    fn publish(&mut self, progress: JobProgress) -> ControlFlow<()> {
        let evaluations = progress.evaluations();
        metrics::counter!(self.progress_total).increment(evaluations.saturating_sub(self.evaluations));
        self.evaluations = evaluations;
        if self.last_persist.elapsed() >= PERSIST_PROGRESS_EVERY {
            self.last_persist = Instant::now();
            if let Ok(json) = serde_json::to_string(&progress) {
                if let Err(e) = self.store.save_progress(&self.live.id, &json) {
                    tracing::warn!(error = %cause_chain(&e), "cannot persist progress");
                }
            }
        }
        self.live.publish(JobStatus::Running, Some(progress), None);
        if self.live.cancel.is_cancelled() {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    }

    /// An uncertainty run's snapshot, handled as [`Progress::report`] handles a fit's.
    pub fn report_uncertainty(&mut self, snapshot: &UncertaintySnapshot) -> ControlFlow<()> {
        self.publish(JobProgress::Uncertainty(snapshot.clone()))
    }

    /// The job's cancellation (a `DELETE` or the shutdown), for work that polls it from another
    /// thread.
    pub fn cancellation(&self) -> CancellationToken {
        self.live.cancel.clone()
    }
}

impl Progress for ServiceProgress<'_> {
    fn report(&mut self, snapshot: &Snapshot) -> ControlFlow<()> {
        self.publish(JobProgress::Fit(snapshot.clone()))
    }

    /// Polled before every evaluation: a `DELETE` or a shutdown stops the job at once, in
    /// whatever stage it is, without waiting for its next snapshot.
    fn cancel_requested(&self) -> bool {
        self.live.cancel.is_cancelled()
    }
}
