//! Jobs — fits, studies and uncertainty runs — accepted into the store's queue and claimed by
//! whichever process has a free worker, with cancellation, live progress for `GET` and SSE, and a
//! store write at every transition.
//!
//! A `POST` holds an *admission* permit of this process (workers + queue capacity in total) from
//! submission to the job's end (or until another process claims it), so "is the queue full" has a
//! deterministic answer; it stores the job as `queued` and keeps its prepared [`Work`]. Each
//! process with workers runs one *claim loop*: while a worker permit is free it claims the oldest
//! queued job from the store ([`JobStore::claim`]), woken at once by a local submit or a finished
//! job, by a PostgreSQL notification, and otherwise every [`CLAIM_POLL`]. A job accepted here runs
//! its prepared work; one accepted by another process is rebuilt from its kind and document
//! through the same parsing and validation as its `POST` ([`Rebuild`]). With SQLite only this
//! process queues and claims, so jobs run in submission order exactly as before.
//!
//! While a job runs, its worker renews its lease every [`CONTROL_EVERY`] and reads the row's
//! `cancel_requested` (a `DELETE` on any instance); progress saves and the finish are guarded by
//! worker id and attempt ([`JobStore::finish_of`]), so a job re-queued after its lease expired is
//! never completed by its first worker too. Every process on a shared store reaps expired leases
//! every [`REAP_EVERY`] (re-queued up to the store's attempt limit, then `failed`).
//!
//! Cancellation is a [`CancellationToken`] per job, a child of the server's shutdown token: the
//! progress adapter answers `Break` once it fires, and the job returns what it has so far. What a
//! job computes is a [`Work`] closure over the service's [`ServiceProgress`] adapter (the core's
//! [`Progress`] for fits and studies, [`ServiceProgress::report_uncertainty`] for an uncertainty
//! run); the kinds differ only in that closure and in the [`JobKind`] stored with them.
//!
//! Each running job has its own rayon pool of `job_threads` threads (by default one per core),
//! built when it starts and dropped when it ends. One pool shared by all jobs let a single job
//! monopolise it: `ThreadPool::install` from a second worker only queues its closure in the
//! pool's injector, and busy pool threads serve their own deques (a fit's polish of thousands of
//! starts) before the injector, so the second job sat `queued`, holding a free worker permit, until
//! the first finished. With a pool per job the operating system shares the cores between the
//! running jobs, and each job's stages poll its cancellation before every evaluation (or study run).
//!
//! Shutdown stops claiming, cancels every running job, waits up to a grace period for them to
//! store what they have, and then records any job still going as `interrupted` (or `cancelled`,
//! when a `DELETE` came first) with its last progress. Jobs accepted here and still queued end
//! `interrupted` with SQLite, and stay queued for the other processes on a shared store. On a
//! shared store a running job stopped by the shutdown is given back to the queue instead
//! ([`JobStore::release`], the start not counted), so another process runs it.
//!
//! A sharded job (a large grid or Monte Carlo study) runs as chunk tasks in the store
//! ([`ServiceProgress::run_chunks`]): the worker holding the job stores them, runs queued ones
//! itself and follows those other workers claimed, so one worker alone still finishes it.

use std::collections::HashMap;
use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::sync::{watch, Notify, OwnedSemaphorePermit, Semaphore};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use crate::fit::Stage;
use crate::fit::{Progress, Snapshot};
use crate::store::{ChunkRecord, Claim, Finish, JobKind, JobStatus, JobStore, Renewal};
use crate::uncertainty::UncertaintySnapshot;

use super::error::{cause_chain, ApiError};

/// How often a running job's progress is written to the store (the rest only go to watchers).
const PERSIST_PROGRESS_EVERY: Duration = Duration::from_secs(1);

/// How often an idle claim loop looks for queued jobs without being woken (a local submit, a
/// finished job or a PostgreSQL notification wake it at once).
pub const CLAIM_POLL: Duration = Duration::from_secs(1);

/// How often a running job's worker renews its lease and reads whether a cancel was requested
/// from another process: a `DELETE` anywhere reaches it within this.
pub const CONTROL_EVERY: Duration = Duration::from_millis(500);

/// How often each process on a shared store reaps expired leases and checks on the jobs it
/// accepted that another process may have claimed.
pub const REAP_EVERY: Duration = Duration::from_secs(1);

/// How often an event stream or a wait follows a job that another process runs, by its row.
pub const EVENTS_POLL: Duration = Duration::from_millis(250);

/// Counter of expired leases this process's reaper handled.
pub const LEASE_EXPIRIES: &str = "crashfit_lease_expiries_total";

/// Gauge of jobs running in this process, of every kind.
pub const RUNNING: &str = "crashfit_jobs_running";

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
    /// This process's claim loop took it (it runs here).
    claimed: AtomicBool,
    /// Another process's worker runs it: this entry no longer follows it, the store does.
    handed_off: AtomicBool,
    /// Counted out of the `…_queued` gauge already.
    left_queue: AtomicBool,
    /// The attempt this process runs (0 until claimed).
    attempt: AtomicU32,
    /// The place in this process's admission (workers + queue) of a job accepted here.
    admission: Mutex<Option<OwnedSemaphorePermit>>,
    state: watch::Sender<LiveState>,
}

impl LiveJob {
    fn new(id: String, kind: JobKind, cancel: CancellationToken, admission: Option<OwnedSemaphorePermit>) -> Self {
        let (state, _) = watch::channel(LiveState { status: JobStatus::Queued, progress: None, seq: 0, detail: None });
        Self {
            id,
            kind,
            cancel,
            user_cancelled: AtomicBool::new(false),
            ended: AtomicBool::new(false),
            claimed: AtomicBool::new(false),
            handed_off: AtomicBool::new(false),
            left_queue: AtomicBool::new(false),
            attempt: AtomicU32::new(0),
            admission: Mutex::new(admission),
            state,
        }
    }

    /// The current state.
    pub fn current(&self) -> LiveState {
        self.state.borrow().clone()
    }

    /// Watch the state.
    pub fn subscribe(&self) -> watch::Receiver<LiveState> {
        self.state.subscribe()
    }

    /// True once another process's worker runs this job: follow its stored row instead.
    pub fn handed_off(&self) -> bool {
        self.handed_off.load(Ordering::SeqCst)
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

    fn release_admission(&self) {
        self.admission.lock().unwrap_or_else(|p| p.into_inner()).take();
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
        JobKind::StudyChunk => JobMetrics {
            queued: "crashfit_study_chunks_queued",
            running: "crashfit_study_chunks_running",
            finished_total: "crashfit_study_chunks_finished_total",
            progress_total: "crashfit_study_chunk_runs_total",
        },
        JobKind::UncertaintyChunk => JobMetrics {
            queued: "crashfit_uncertainty_chunks_queued",
            running: "crashfit_uncertainty_chunks_running",
            finished_total: "crashfit_uncertainty_chunks_finished_total",
            progress_total: "crashfit_uncertainty_chunk_evaluations_total",
        },
    }
}

/// Rebuild a job's work from its kind and submitted document, through the same parsing and
/// validation as its `POST`; `Err` is the message a job that no longer validates fails with.
pub type Rebuild = Arc<dyn Fn(JobKind, &str) -> Result<Work, String> + Send + Sync>;

/// How the jobs of this process take part in the store's queue.
#[derive(Clone)]
pub struct JobsOptions {
    /// Jobs running at once in this process; 0 runs none (an API-only instance).
    pub workers: usize,
    /// Jobs accepted here that may wait for a worker beyond `workers`.
    pub queue: usize,
    /// `Retry-After` of a 503 for a full queue, s.
    pub retry_after_s: u64,
    /// Threads of each running job's own pool.
    pub job_threads: usize,
    /// Starts a job gets before an expired lease fails it.
    pub max_attempts: u32,
    /// Builds the work of a job claimed without its prepared work (accepted by another process).
    pub rebuild: Rebuild,
}

impl std::fmt::Debug for JobsOptions {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("JobsOptions")
            .field("workers", &self.workers)
            .field("queue", &self.queue)
            .field("job_threads", &self.job_threads)
            .field("max_attempts", &self.max_attempts)
            .finish_non_exhaustive()
    }
}

/// The prepared work of jobs accepted here and not yet claimed.
#[derive(Default)]
struct Pending(Mutex<HashMap<String, Work>>);

impl std::fmt::Debug for Pending {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Pending(..)")
    }
}

impl Pending {
    fn map(&self) -> std::sync::MutexGuard<'_, HashMap<String, Work>> {
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// What a `DELETE` found ([`Jobs::cancel`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CancelOutcome {
    /// The cancel reached the job; true when it had stopped within the wait.
    Stopping(bool),
    /// It had already ended with this status.
    AlreadyFinished(JobStatus),
    /// No such job.
    Unknown,
}

/// The job manager.
#[derive(Debug)]
pub struct Jobs {
    store: Arc<dyn JobStore>,
    options: JobsOptions,
    admission: Arc<Semaphore>,
    workers: Arc<Semaphore>,
    live: Mutex<HashMap<String, Arc<LiveJob>>>,
    pending: Pending,
    tracker: TaskTracker,
    shutdown: CancellationToken,
    /// Wakes the claim loop: a job was queued here.
    wake: Arc<Notify>,
    started: AtomicBool,
    /// Stops the claim and upkeep loops: cancelled on shutdown and when the manager is dropped
    /// (the loops hold it only weakly, so dropping the service releases its store).
    loops: CancellationToken,
}

impl Drop for Jobs {
    fn drop(&mut self) {
        self.loops.cancel();
    }
}

impl Jobs {
    /// A manager running at most `options.workers` jobs at once with `options.queue` more
    /// accepted here and waiting, each job on its own pool of `job_threads` threads.
    pub fn new(store: Arc<dyn JobStore>, mut options: JobsOptions) -> Self {
        options.job_threads = options.job_threads.max(1);
        options.max_attempts = options.max_attempts.max(1);
        let shutdown = CancellationToken::new();
        Self {
            loops: shutdown.child_token(),
            store,
            admission: Arc::new(Semaphore::new(options.workers + options.queue)),
            workers: Arc::new(Semaphore::new(options.workers)),
            options,
            live: Mutex::new(HashMap::new()),
            pending: Pending::default(),
            tracker: TaskTracker::new(),
            shutdown,
            wake: Arc::new(Notify::new()),
            started: AtomicBool::new(false),
        }
    }

    /// Start the claim loop (when this process has workers) and the upkeep loop (reaping expired
    /// leases, following jobs accepted here that another process claimed). Needs a tokio runtime;
    /// later calls do nothing.
    pub fn start(self: &Arc<Self>) {
        if tokio::runtime::Handle::try_current().is_err() || self.started.swap(true, Ordering::SeqCst) {
            return;
        }
        if self.options.workers > 0 {
            tokio::spawn(claim_loop(
                Arc::downgrade(self),
                self.workers.clone(),
                self.wake.clone(),
                self.store.queued_signal(),
                self.loops.clone(),
            ));
        }
        if self.store.shared() {
            tokio::spawn(upkeep_loop(Arc::downgrade(self), self.loops.clone()));
        }
    }

    /// The token cancelled when the server shuts down.
    pub fn shutdown_token(&self) -> &CancellationToken {
        &self.shutdown
    }

    /// The job store.
    pub fn store(&self) -> &Arc<dyn JobStore> {
        &self.store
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

    /// Jobs running in this process.
    pub fn running_here(&self) -> usize {
        self.live_map().values().filter(|l| l.claimed.load(Ordering::SeqCst)).count()
    }

    /// Accept a job: persist it as queued with its submitted document and keep `work` for this
    /// process's claim loop (another process's worker rebuilds it from the document). Fails with
    /// 503 when this process's queue is full or it is stopping.
    pub async fn submit(
        self: &Arc<Self>,
        kind: JobKind,
        work: Work,
        input_json: String,
        name: Option<String>,
    ) -> Result<Arc<LiveJob>, ApiError> {
        self.start();
        if self.shutdown.is_cancelled() {
            return Err(ApiError::ShuttingDown);
        }
        let permit = self
            .admission
            .clone()
            .try_acquire_owned()
            .map_err(|_| ApiError::QueueFull { retry_after_s: self.options.retry_after_s })?;
        let id = uuid::Uuid::new_v4().to_string();
        let live = Arc::new(LiveJob::new(id.clone(), kind, self.shutdown.child_token(), Some(permit)));
        // Known here before the row exists, so that this process's claim finds both.
        self.live_map().insert(id.clone(), live.clone());
        self.pending.map().insert(id.clone(), work);
        metrics::gauge!(metrics_of(kind).queued).increment(1.0);
        if let Err(e) = self.store.insert_queued(kind, &id, name.as_deref(), &input_json).await {
            self.leave_queue(&live);
            self.forget(&live);
            return Err(e.into());
        }
        tracing::info!(kind = %kind, job_id = %id, "{kind} queued");
        self.wake.notify_one();
        Ok(live)
    }

    fn leave_queue(&self, live: &LiveJob) {
        if !live.left_queue.swap(true, Ordering::SeqCst) {
            metrics::gauge!(metrics_of(live.kind).queued).decrement(1.0);
        }
    }

    /// Drop this process's hold on a job: its admission, its prepared work, its live entry.
    fn forget(&self, live: &LiveJob) {
        live.release_admission();
        self.pending.map().remove(&live.id);
        let mut map = self.live_map();
        if map.get(&live.id).is_some_and(|l| std::ptr::eq(l.as_ref(), live)) {
            map.remove(&live.id);
        }
    }

    /// Another process's worker took a job accepted here: its watchers follow the stored row.
    fn hand_off(&self, live: &LiveJob) {
        if live.handed_off.swap(true, Ordering::SeqCst) {
            return;
        }
        self.leave_queue(live);
        self.forget(live);
        // Wake the watchers so they notice.
        live.send(live.current().status, None, None);
    }

    /// `DELETE` of a job of `kind` from this process, whichever process runs it: a queued job is
    /// cancelled at once; a running one here stops before its next evaluation, and one running in
    /// another process when its worker next renews its lease. Waits up to `wait` for it to stop.
    pub async fn cancel(self: &Arc<Self>, kind: JobKind, id: &str, wait: Duration) -> Result<CancelOutcome, ApiError> {
        if let Some(live) = self.live(kind, id).filter(|l| !l.current().status.is_terminal()) {
            live.user_cancelled.store(true, Ordering::SeqCst);
            live.cancel.cancel();
            if !live.claimed.load(Ordering::SeqCst) {
                if let crate::store::CancelRequest::Cancelled = self.store.request_cancel(kind, id).await? {
                    self.leave_queue(&live);
                    // Its place in the queue is free before anyone can see it ended: a client
                    // that cancels a queued job and submits another at once is not refused.
                    live.release_admission();
                    self.end(&live, JobStatus::Cancelled, None);
                    return Ok(CancelOutcome::Stopping(true));
                }
            }
            return Ok(CancelOutcome::Stopping(self.wait_terminal(kind, id, Some(live), wait).await));
        }
        Ok(match self.store.request_cancel(kind, id).await? {
            crate::store::CancelRequest::Cancelled => CancelOutcome::Stopping(true),
            crate::store::CancelRequest::Requested => {
                CancelOutcome::Stopping(self.wait_terminal(kind, id, None, wait).await)
            }
            crate::store::CancelRequest::Finished(status) => CancelOutcome::AlreadyFinished(status),
            crate::store::CancelRequest::Unknown => CancelOutcome::Unknown,
        })
    }

    /// Wait until job `id` reaches a terminal status or `timeout` passes; true if it did. A job
    /// this process runs is followed live; any other through its stored row, every
    /// [`EVENTS_POLL`].
    pub async fn wait_terminal(&self, kind: JobKind, id: &str, live: Option<Arc<LiveJob>>, timeout: Duration) -> bool {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            let now = tokio::time::Instant::now();
            let step = EVENTS_POLL.min(deadline.saturating_duration_since(now));
            match live.as_ref().filter(|l| !l.handed_off()) {
                Some(l) => {
                    let mut rx = l.subscribe();
                    let wait = if self.store.shared() { step } else { deadline.saturating_duration_since(now) };
                    if tokio::time::timeout(wait, rx.wait_for(|s| s.status.is_terminal()))
                        .await
                        .is_ok_and(|r| r.is_ok())
                    {
                        return true;
                    }
                    if !self.store.shared() {
                        return false;
                    }
                }
                None => tokio::time::sleep(step).await,
            }
            if let Ok(Some(row)) = self.store.get(kind, id).await {
                if row.status.is_terminal() {
                    return true;
                }
            }
            if tokio::time::Instant::now() >= deadline {
                return false;
            }
        }
    }

    /// Stop: refuse new jobs, stop claiming, cancel running ones (each persists what it has so
    /// far) and wait up to `grace` for them. Jobs accepted here and still queued end `interrupted`
    /// on SQLite (no other process will run them) and stay queued on a shared store, for another
    /// process's worker. A job still going after `grace` is recorded as it stands (`interrupted`
    /// with its last progress, or `cancelled` after a `DELETE`) and its watchers get their final
    /// state; its thread may run on briefly but can no longer change its row.
    pub async fn shutdown(&self, grace: Duration) {
        self.shutdown.cancel();
        let queued: Vec<Arc<LiveJob>> =
            self.live_map().values().filter(|l| !l.claimed.load(Ordering::SeqCst)).cloned().collect();
        for live in queued {
            if self.store.shared() && !live.user_cancelled.load(Ordering::SeqCst) {
                self.hand_off(&live);
                continue;
            }
            let status = live.stopped_status();
            let detail = (status == JobStatus::Interrupted).then_some(SHUT_DOWN_QUEUED);
            match self.store.end_queued(&live.id, status, detail).await {
                Ok(true) => {
                    self.leave_queue(&live);
                    live.release_admission();
                    self.end(&live, status, detail.map(String::from));
                }
                // Claimed just now: its run ends it.
                Ok(false) => {}
                Err(e) => tracing::error!(error = %cause_chain(&e), "cannot persist the end of a queued job"),
            }
        }
        self.tracker.close();
        if tokio::time::timeout(grace, self.tracker.wait()).await.is_ok() {
            return;
        }
        let stragglers: Vec<Arc<LiveJob>> =
            self.live_map().values().filter(|l| l.claimed.load(Ordering::SeqCst)).cloned().collect();
        tracing::warn!(?grace, jobs = stragglers.len(), "jobs still running after the shutdown grace period");
        for live in stragglers {
            let status = live.stopped_status();
            let progress = live.current().progress.and_then(|p| serde_json::to_string(&p).ok());
            let finish = Finish {
                progress_json: progress.as_deref(),
                ..Finish::without_result(status, Some(SHUT_DOWN_STRAGGLER))
            };
            let attempt = live.attempt.load(Ordering::SeqCst);
            if self.store.shared() && status == JobStatus::Interrupted {
                // Another process's worker runs it again from its document.
                match self.store.release(&live.id, attempt).await {
                    Ok(true) => {
                        self.hand_off(&live);
                        continue;
                    }
                    Ok(false) => {}
                    Err(e) => tracing::error!(error = %cause_chain(&e), "cannot give a job back to the queue"),
                }
            }
            if let Err(e) = self.store.finish_of(&live.id, attempt, &finish).await {
                tracing::error!(error = %cause_chain(&e), %status, "cannot persist the end of a job");
            }
            // The job may have stored its own end just before: publish whatever the row says.
            let stored = self.store.get(live.kind, &live.id).await.ok().flatten();
            match stored.filter(|r| r.status.is_terminal()) {
                Some(row) => self.end(&live, row.status, row.detail),
                None => self.end(&live, status, Some(SHUT_DOWN_STRAGGLER.into())),
            }
        }
    }

    /// Run a job this process claimed, then publish its end.
    async fn run(self: Arc<Self>, claim: Claim, _worker: OwnedSemaphorePermit) {
        let local = self.live_map().get(&claim.id).cloned().filter(|l| !l.handed_off());
        let live = match local {
            Some(l) => l,
            None => {
                let l = Arc::new(LiveJob::new(claim.id.clone(), claim.kind, self.shutdown.child_token(), None));
                // It counts in no queue of this process.
                l.left_queue.store(true, Ordering::SeqCst);
                self.live_map().insert(claim.id.clone(), l.clone());
                l
            }
        };
        live.attempt.store(claim.attempt, Ordering::SeqCst);
        live.claimed.store(true, Ordering::SeqCst);
        self.leave_queue(&live);
        let work = self.pending.map().remove(&claim.id);
        let kind = claim.kind;
        let span = tracing::info_span!(parent: None, "job", kind = %kind, job_id = %claim.id, attempt = claim.attempt);
        tracing::info!(parent: &span, worker = %self.store.worker(), "{kind} claimed");
        let names = metrics_of(kind);
        metrics::gauge!(names.running).increment(1.0);
        metrics::gauge!(RUNNING).increment(1.0);
        let stop_control = CancellationToken::new();
        tokio::spawn(control(self.store.clone(), live.clone(), claim.attempt, stop_control.clone()));
        let store = StoreOnThread {
            store: self.store.clone(),
            runtime: tokio::runtime::Handle::current(),
            attempt: claim.attempt,
        };
        let job = live.clone();
        let threads = self.options.job_threads;
        let rebuild = self.options.rebuild.clone();
        let input_json = claim.input_json;
        let thread_span = span.clone();
        let result = tokio::task::spawn_blocking(move || {
            let span = thread_span;
            let work = match work {
                Some(w) => Ok(w),
                None => span.in_scope(|| rebuild(kind, &input_json)),
            };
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
        stop_control.cancel();
        metrics::gauge!(names.running).decrement(1.0);
        metrics::gauge!(RUNNING).decrement(1.0);
        let _entered = span.enter();
        let (status, detail) = match result {
            Ok(Ended::Stored(status, detail)) => (status, detail),
            Ok(Ended::Released) => {
                tracing::info!("{kind} given back to the queue for another process");
                drop(_entered);
                self.hand_off(&live);
                return;
            }
            Ok(Ended::Lost) => {
                // Re-queued after its lease expired, or ended by another process: the row says.
                match self.store.get(kind, &live.id).await.ok().flatten() {
                    Some(row) if row.status.is_terminal() => (row.status, row.detail),
                    _ => {
                        tracing::warn!("the job's lease was lost; another attempt runs it");
                        drop(_entered);
                        self.hand_off(&live);
                        return;
                    }
                }
            }
            Err(e) => {
                // A panicking job fails alone; its cause goes to the log, not to the client.
                tracing::error!(error = %cause_chain(&e), "job worker panicked");
                let detail = "internal error while running (logged)";
                let finish = Finish::without_result(JobStatus::Failed, Some(detail));
                if let Err(e) = self.store.finish_of(&live.id, claim.attempt, &finish).await {
                    tracing::error!(error = %cause_chain(&e), "cannot persist the end of a job");
                }
                (JobStatus::Failed, Some(detail.to_string()))
            }
        };
        live.release_admission();
        self.end(&live, status, detail);
    }

    /// Publish the terminal state (after it is persisted) and forget the job; only the first call
    /// for a job counts.
    fn end(&self, live: &LiveJob, status: JobStatus, detail: Option<String>) {
        if live.ended.swap(true, Ordering::SeqCst) {
            return;
        }
        self.forget(live);
        live.send(status, None, detail);
        if live.claimed.load(Ordering::SeqCst) || !self.store.shared() {
            metrics::counter!(metrics_of(live.kind).finished_total, "status" => status.as_str()).increment(1);
            tracing::info!(kind = %live.kind, job_id = %live.id, %status, "{} finished", live.kind);
        } else {
            // Accepted here, run (or cancelled) by another process, which logged and counted it.
            tracing::debug!(kind = %live.kind, job_id = %live.id, %status, "{} ended elsewhere", live.kind);
        }
    }
}

/// Claim queued jobs while this process has a free worker: at once after a local submit or a
/// finished job, on a store notification (PostgreSQL `LISTEN`), and on a shared store every
/// [`CLAIM_POLL`] (with SQLite only this process queues, so its submits are the only wake-up).
/// Holds the manager only while claiming, so dropping the service releases its store.
async fn claim_loop(
    jobs: std::sync::Weak<Jobs>,
    workers: Arc<Semaphore>,
    wake: Arc<Notify>,
    signal: Option<Arc<Notify>>,
    stop: CancellationToken,
) {
    loop {
        let permit = tokio::select! {
            biased;
            _ = stop.cancelled() => return,
            permit = workers.clone().acquire_owned() => match permit {
                Ok(p) => p,
                Err(_) => return,
            },
        };
        let (failed, shared) = {
            let Some(jobs) = jobs.upgrade() else { return };
            if jobs.shutdown.is_cancelled() {
                return;
            }
            let shared = jobs.store.shared();
            match jobs.store.claim().await {
                Ok(Some(claim)) => {
                    let runner = jobs.clone();
                    jobs.tracker.spawn(runner.run(claim, permit));
                    continue;
                }
                Ok(None) => (false, shared),
                Err(e) => {
                    tracing::warn!(error = %cause_chain(&e), "cannot claim a queued job");
                    (true, shared)
                }
            }
        };
        drop(permit);
        let poll = async {
            if failed || (shared && signal.is_none()) {
                tokio::time::sleep(CLAIM_POLL).await;
            } else if let Some(n) = &signal {
                let _ = tokio::time::timeout(CLAIM_POLL, n.notified()).await;
            } else {
                std::future::pending::<()>().await;
            }
        };
        tokio::select! {
            _ = stop.cancelled() => return,
            _ = wake.notified(), if !failed => {}
            _ = poll => {}
        }
    }
}

/// Every [`REAP_EVERY`] on a shared store: re-queue (or fail) running jobs whose lease expired,
/// counting them, and follow jobs accepted here that another process claimed.
async fn upkeep_loop(jobs: std::sync::Weak<Jobs>, stop: CancellationToken) {
    loop {
        tokio::select! {
            _ = stop.cancelled() => return,
            _ = tokio::time::sleep(REAP_EVERY) => {}
        }
        let Some(jobs) = jobs.upgrade() else { return };
        match jobs.store.reap_expired(jobs.options.max_attempts).await {
            Ok(reaped) => {
                if reaped.total() > 0 {
                    metrics::counter!(LEASE_EXPIRIES).increment(reaped.total());
                }
                if reaped.requeued > 0 {
                    jobs.wake.notify_one();
                }
            }
            Err(e) => tracing::warn!(error = %cause_chain(&e), "cannot reap expired leases"),
        }
        let waiting: Vec<Arc<LiveJob>> = jobs
            .live_map()
            .values()
            .filter(|l| !l.claimed.load(Ordering::SeqCst) && !l.ended.load(Ordering::SeqCst))
            .cloned()
            .collect();
        for live in waiting {
            let Ok(Some(row)) = jobs.store.get(live.kind, &live.id).await else { continue };
            if row.status.is_terminal() {
                jobs.leave_queue(&live);
                live.release_admission();
                jobs.end(&live, row.status, row.detail);
            } else if row.status == JobStatus::Running && row.worker.as_deref() != Some(jobs.store.worker()) {
                jobs.hand_off(&live);
            }
        }
    }
}

/// Renew the lease of a running job every [`CONTROL_EVERY`] and act on what the store says: a
/// cancel requested from any process cancels the job; a lost attempt (re-queued after its lease
/// expired) stops it, its result unwritten.
async fn control(store: Arc<dyn JobStore>, live: Arc<LiveJob>, attempt: u32, stop: CancellationToken) {
    loop {
        tokio::select! {
            _ = stop.cancelled() => return,
            _ = tokio::time::sleep(CONTROL_EVERY) => {}
        }
        match store.renew(&live.id, attempt).await {
            Ok(Renewal::Held { cancel_requested: true }) => {
                live.user_cancelled.store(true, Ordering::SeqCst);
                live.cancel.cancel();
            }
            Ok(Renewal::Held { cancel_requested: false }) => {}
            Ok(Renewal::Lost) => {
                live.cancel.cancel();
                return;
            }
            Err(e) => tracing::warn!(error = %cause_chain(&e), job_id = %live.id, "cannot renew a job's lease"),
        }
    }
}

/// The rayon pool of one job, its threads named after the job.
fn job_pool(id: &str, threads: usize) -> Result<rayon::ThreadPool, rayon::ThreadPoolBuildError> {
    let short: String = id.chars().take(8).collect();
    rayon::ThreadPoolBuilder::new().num_threads(threads).thread_name(move |i| format!("job-{short}-{i}")).build()
}

/// The job store as a job's blocking thread (or its rayon pool's) calls it, for this process's
/// attempt of the job: each call waits on the service's runtime for the store's answer.
struct StoreOnThread {
    store: Arc<dyn JobStore>,
    runtime: tokio::runtime::Handle,
    attempt: u32,
}

impl StoreOnThread {
    fn finish(&self, id: &str, finish: &Finish<'_>) -> Result<bool, crate::store::StoreError> {
        self.runtime.block_on(self.store.finish_of(id, self.attempt, finish))
    }

    fn save_progress(&self, id: &str, progress_json: &str) -> Result<bool, crate::store::StoreError> {
        self.runtime.block_on(self.store.save_progress_of(id, self.attempt, progress_json))
    }

    fn release(&self, id: &str) -> Result<bool, crate::store::StoreError> {
        self.runtime.block_on(self.store.release(id, self.attempt))
    }

    /// The same store for another attempt (a chunk task this job's thread claimed).
    fn for_attempt(&self, attempt: u32) -> Self {
        Self { store: self.store.clone(), runtime: self.runtime.clone(), attempt }
    }

    fn block<T>(&self, call: impl std::future::Future<Output = T>) -> T {
        self.runtime.block_on(call)
    }
}

/// How a job's run ended.
enum Ended {
    /// Its end is stored: the terminal status and detail.
    Stored(JobStatus, Option<String>),
    /// Its row is no longer this attempt's: nothing was written.
    Lost,
    /// Stopped by this process's shutdown on a shared store: given back to the queue for
    /// another process's worker ([`JobStore::release`]).
    Released,
}

/// How a release of a job back to the queue ended.
fn released(ok: Result<bool, crate::store::StoreError>) -> Ended {
    match ok {
        Ok(true) => Ended::Released,
        Ok(false) => Ended::Lost,
        Err(e) => {
            tracing::error!(error = %cause_chain(&e), "cannot give a job back to the queue");
            Ended::Lost
        }
    }
}

/// Run one claimed job on a blocking thread and persist its end.
fn execute(store: &StoreOnThread, live: &LiveJob, work: Result<Work, String>) -> Ended {
    let internal = |what: &str, e: &(dyn std::error::Error + 'static)| {
        tracing::error!(error = %cause_chain(e), "internal error while {what}");
        Ended::Stored(JobStatus::Failed, Some(format!("internal error while {what} (logged)")))
    };
    let stored =
        |ok: Result<bool, crate::store::StoreError>, status: JobStatus, detail: Option<String>, what: &str| match ok {
            Ok(true) => Ended::Stored(status, detail),
            Ok(false) => Ended::Lost,
            Err(e) => internal(what, &e),
        };
    // Cancelled between being claimed and starting: it ends as a queued job would.
    if live.cancel.is_cancelled() {
        let status = live.stopped_status();
        if status == JobStatus::Interrupted && store.store.shared() {
            return released(store.release(&live.id));
        }
        let detail = (status == JobStatus::Interrupted).then_some(SHUT_DOWN_QUEUED);
        let ok = store.finish(&live.id, &Finish::without_result(status, detail));
        return stored(ok, status, detail.map(String::from), "cancelling");
    }
    let work = match work {
        Ok(w) => w,
        Err(message) => {
            let ok = store.finish(&live.id, &Finish::without_result(JobStatus::Failed, Some(&message)));
            return stored(ok, JobStatus::Failed, Some(message), "failing");
        }
    };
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
        // Stopped by this process's shutdown: on a shared store another process runs it again.
        Ok(output) if output.stopped_early && !user_cancelled && store.store.shared() => {
            return released(store.release(&live.id));
        }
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
    let ok = store.finish(&live.id, &finish);
    stored(ok, status, detail, "saving the result")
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
    /// [`ServiceProgress::publish`], persisting the snapshot whenever it was last persisted.
    fn publish_now(&mut self, progress: JobProgress) -> ControlFlow<()> {
        self.last_persist = Instant::now().checked_sub(PERSIST_PROGRESS_EVERY).unwrap_or_else(Instant::now);
        self.publish(progress)
    }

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

/// How often the coordinator of a sharded job looks at its chunk tasks while other workers run
/// them.
pub const CHUNKS_POLL: Duration = Duration::from_millis(250);

/// How long the coordinator of a sharded job that was cancelled (or reached its time limit)
/// waits for its running chunks to store what they have.
pub const CHUNKS_STOP_WAIT: Duration = Duration::from_secs(10);

/// One chunk task of a sharded job: its stored document (what a worker rebuilds its work from)
/// and how many units of progress (a study's runs) it holds.
#[derive(Clone, Debug)]
pub struct ChunkTask {
    /// The chunk's document (JSON).
    pub input_json: String,
    /// Its runs.
    pub size: u64,
}

/// A set of chunk tasks of a job, stored and followed together ([`ServiceProgress::run_chunks`]):
/// a sharded study's runs, or one round of an uncertainty run's ensembles.
pub struct ChunkSet<'t> {
    /// The tasks' kind.
    pub kind: JobKind,
    /// The tasks' `parent_id`, and the prefix of their ids (`{group}.{index}`): the job's id, or
    /// `{job}.{round}` for each of a job's rounds.
    pub group: String,
    /// The tasks, in index order.
    pub tasks: &'t [ChunkTask],
    /// What a unit of a task's size is, for messages (`runs`, `evaluations`).
    pub unit: &'static str,
    /// The job's progress from the chunks' combined snapshot (the units finished over every
    /// chunk, the lowest error among them).
    pub progress: &'t (dyn Fn(&Snapshot) -> JobProgress + Sync),
}

/// How the chunk tasks of a sharded job ended ([`ServiceProgress::run_chunks`]).
#[derive(Clone, Debug, PartialEq)]
pub enum ChunksEnd {
    /// Every chunk ended `done`, or the job stopped (a cancel, its time limit, the shutdown): the
    /// stored result of each chunk that has one, by chunk index.
    Results(Vec<Option<String>>),
    /// A chunk failed (its work failed, or its lease expired on every attempt): the detail the
    /// parent fails with.
    Failed(String),
}

/// Runs chunk `index` of a sharded job on the coordinator's own thread with the progress
/// adapter given: its result (JSON) and whether it finished every one of its runs.
pub type RunChunk<'a> = dyn FnMut(usize, &mut dyn Progress) -> Result<(String, bool), JobFailure> + 'a;

/// What the store said of a chunk task this thread runs: a cancel was asked, or the attempt is
/// no longer this worker's.
#[derive(Debug, Default)]
struct ChunkControl {
    cancel: AtomicBool,
    lost: AtomicBool,
}

/// [`control`] for a chunk task run by its coordinator's thread.
async fn chunk_control(
    store: Arc<dyn JobStore>,
    id: String,
    attempt: u32,
    flags: Arc<ChunkControl>,
    stop: CancellationToken,
) {
    loop {
        tokio::select! {
            _ = stop.cancelled() => return,
            _ = tokio::time::sleep(CONTROL_EVERY) => {}
        }
        match store.renew(&id, attempt).await {
            Ok(Renewal::Held { cancel_requested }) => {
                if cancel_requested {
                    flags.cancel.store(true, Ordering::SeqCst);
                }
            }
            Ok(Renewal::Lost) => {
                flags.lost.store(true, Ordering::SeqCst);
                return;
            }
            Err(e) => tracing::warn!(error = %cause_chain(&e), job_id = %id, "cannot renew a chunk's lease"),
        }
    }
}

/// The runs a chunk has finished by its stored progress (all of them once it is `done`).
fn chunk_runs(chunk: &ChunkRecord, size: u64) -> u64 {
    if chunk.status == JobStatus::Done {
        return size;
    }
    let evaluations = chunk
        .progress_json
        .as_deref()
        .and_then(|p| serde_json::from_str::<serde_json::Value>(p).ok())
        .and_then(|v| v["evaluations"].as_u64());
    evaluations.unwrap_or(0).min(size)
}

/// The lowest `best_error_percent` (with its `best_params`) of a snapshot in JSON.
fn chunk_best(progress_json: Option<&str>) -> Option<(f64, Vec<f64>)> {
    let v: serde_json::Value = serde_json::from_str(progress_json?).ok()?;
    let best = v["best_error_percent"].as_f64()?;
    let params = v["best_params"].as_array()?.iter().filter_map(serde_json::Value::as_f64).collect();
    Some((best, params))
}

/// What the coordinator knows of its chunks between two looks at the store.
struct ChunkBoard {
    ids: Vec<String>,
    sizes: Vec<u64>,
    rows: Vec<ChunkRecord>,
    started: Instant,
}

impl ChunkBoard {
    /// The parent's snapshot: runs finished over every chunk (`here`: the one this thread runs,
    /// with its own latest snapshot), and the lowest error among them.
    fn snapshot(&self, here: Option<(usize, &Snapshot)>) -> Snapshot {
        let mut runs = 0;
        let mut best: Option<(f64, Vec<f64>)> = None;
        let mut consider = |candidate: Option<(f64, Vec<f64>)>| {
            if let Some(c) = candidate.filter(|c| c.0.is_finite()) {
                if best.as_ref().is_none_or(|b| c.0 < b.0) {
                    best = Some(c);
                }
            }
        };
        for (k, id) in self.ids.iter().enumerate() {
            if let Some((here_k, snap)) = here.filter(|(h, _)| *h == k) {
                runs += snap.evaluations.min(self.sizes[here_k]);
                consider(Some((snap.best_error_percent, snap.best_params.clone())));
                continue;
            }
            if let Some(row) = self.rows.iter().find(|r| &r.id == id) {
                runs += chunk_runs(row, self.sizes[k]);
                consider(chunk_best(row.progress_json.as_deref()));
            }
        }
        let total: u64 = self.sizes.iter().sum();
        let (best_error_percent, best_params) = best.unwrap_or((f64::NAN, Vec::new()));
        Snapshot {
            stage: if runs >= total { Stage::Done } else { Stage::Global },
            evaluations: runs,
            best_error_percent,
            best_params,
            elapsed_s: self.started.elapsed().as_secs_f64(),
        }
    }
}

/// The progress adapter of a chunk the coordinator runs on its own thread: every snapshot
/// becomes the parent's (over all chunks), and it stops on the parent's cancel, the chunk's own
/// cancel or lost lease, and the parent's time limit.
struct InlineChunk<'p, 'a> {
    parent: &'p mut ServiceProgress<'a>,
    board: &'p ChunkBoard,
    progress_of: &'p (dyn Fn(&Snapshot) -> JobProgress + Sync),
    index: usize,
    flags: &'p ChunkControl,
    deadline: Instant,
}

impl InlineChunk<'_, '_> {
    fn stop(&self) -> bool {
        self.parent.live.cancel.is_cancelled()
            || self.flags.cancel.load(Ordering::SeqCst)
            || self.flags.lost.load(Ordering::SeqCst)
            || Instant::now() >= self.deadline
    }
}

impl Progress for InlineChunk<'_, '_> {
    fn report(&mut self, snapshot: &Snapshot) -> ControlFlow<()> {
        let total = self.board.snapshot(Some((self.index, snapshot)));
        let flow = self.parent.publish((self.progress_of)(&total));
        if flow.is_break() || self.stop() {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    }

    fn cancel_requested(&self) -> bool {
        self.stop()
    }
}

impl ServiceProgress<'_> {
    /// Run this job as chunk tasks any worker may claim (a sharded study, a round of an
    /// uncertainty run): store the set's tasks as jobs of its kind under its group (kept as they
    /// are when a later attempt of this job finds them), then, until every chunk has ended, claim
    /// queued ones and run them here
    /// with `run_here`, and otherwise follow those other workers run, every [`CHUNKS_POLL`].
    /// Progress is this job's over all chunks. So a process with one worker finishes a sharded
    /// job alone, and with more workers (here or in other processes) the chunks run side by side.
    ///
    /// A cancel of this job, or `deadline`, cancels every chunk not yet finished (the running
    /// ones keep what they have) and waits up to [`CHUNKS_STOP_WAIT`] for them; a shutdown
    /// leaves the chunks to the other processes on a shared store. A chunk that fails ends the
    /// job with [`ChunksEnd::Failed`].
    pub fn run_chunks(
        &mut self,
        set: &ChunkSet<'_>,
        deadline: Instant,
        run_here: &mut RunChunk<'_>,
    ) -> Result<ChunksEnd, JobFailure> {
        let internal =
            |what: &str, e: crate::store::StoreError| JobFailure::Internal(format!("{what}: {}", cause_chain(&e)));
        let tasks = set.tasks;
        let parent = set.group.clone();
        let ids: Vec<String> = (0..tasks.len()).map(|k| format!("{parent}.{k}")).collect();
        let rows: Vec<(String, String)> =
            ids.iter().zip(tasks).map(|(id, t)| (id.clone(), t.input_json.clone())).collect();
        let store = self.store;
        let jobs = store.store.clone();
        store
            .block(jobs.insert_chunks(set.kind, &parent, &rows))
            .map_err(|e| internal("cannot store the chunks", e))?;
        let mut board = ChunkBoard {
            ids,
            sizes: tasks.iter().map(|t| t.size).collect(),
            rows: Vec::new(),
            started: Instant::now(),
        };
        let index_of = |id: &str| board_index(&parent, id, tasks.len());
        loop {
            if self.live.cancel.is_cancelled() || Instant::now() >= deadline {
                break;
            }
            match store.block(jobs.claim_chunk_of(&parent)) {
                Ok(Some(claim)) => {
                    match index_of(&claim.id) {
                        Some(k) => self.run_chunk_here(&claim, k, (&board, set.progress), deadline, run_here),
                        None => tracing::error!(chunk = %claim.id, "a chunk of this job that it did not make"),
                    }
                    // What the others finished meanwhile, for the next chunk's progress.
                    if let Ok(rows) = store.block(jobs.chunks_of(&parent)) {
                        board.rows = rows;
                    }
                    continue;
                }
                Ok(None) => {}
                Err(e) => tracing::warn!(error = %cause_chain(&e), "cannot claim a chunk"),
            }
            match store.block(jobs.chunks_of(&parent)) {
                Ok(rows) => board.rows = rows,
                Err(e) => {
                    tracing::warn!(error = %cause_chain(&e), "cannot read the chunks");
                    std::thread::sleep(CHUNKS_POLL);
                    continue;
                }
            }
            if let Some((k, failed)) = board
                .rows
                .iter()
                .filter_map(|r| Some((index_of(&r.id)?, r)))
                .find(|(_, r)| r.status == JobStatus::Failed)
            {
                let detail = failed.detail.as_deref().unwrap_or("no detail");
                // The job cannot be completed: the other chunks' work would be lost anyway.
                if let Err(e) = store.block(jobs.cancel_chunks(&parent)) {
                    tracing::warn!(error = %cause_chain(&e), "cannot cancel the chunks");
                }
                return Ok(ChunksEnd::Failed(format!(
                    "chunk {} of {} ({} {}) failed after {} attempt(s): {detail}",
                    k + 1,
                    tasks.len(),
                    tasks[k].size,
                    set.unit,
                    failed.attempts
                )));
            }
            if board.rows.len() == tasks.len() && board.rows.iter().all(|r| r.status == JobStatus::Done) {
                break;
            }
            if let Some(ended) = board.rows.iter().find(|r| r.status.is_terminal() && r.status != JobStatus::Done) {
                // Cancelled with this job (a `DELETE` reaches the chunks and this job's worker at
                // once): the cancel is this job's. Anything else cannot be completed.
                match store.block(jobs.renew(&self.live.id, store.attempt)) {
                    Ok(Renewal::Held { cancel_requested: true }) => {
                        self.live.user_cancelled.store(true, Ordering::SeqCst);
                        self.live.cancel.cancel();
                        break;
                    }
                    Ok(Renewal::Lost) => {
                        self.live.cancel.cancel();
                        break;
                    }
                    _ if self.live.cancel.is_cancelled() => break,
                    _ => {
                        return Ok(ChunksEnd::Failed(format!(
                            "chunk {} ended {} without this job being cancelled",
                            ended.id, ended.status
                        )))
                    }
                }
            }
            let snapshot = board.snapshot(None);
            let _ = self.publish((set.progress)(&snapshot));
            std::thread::sleep(CHUNKS_POLL);
        }
        if let Ok(rows) = store.block(jobs.chunks_of(&parent)) {
            board.rows = rows;
        }
        let every_done = board.rows.len() == tasks.len() && board.rows.iter().all(|r| r.status == JobStatus::Done);
        if every_done {
            // The last word of the job's progress: every run of every chunk.
            let _ = self.publish_now((set.progress)(&board.snapshot(None)));
        }
        let stopping_for_good = self.live.user_cancelled.load(Ordering::SeqCst)
            || (Instant::now() >= deadline && !self.live.cancel.is_cancelled());
        if !every_done && (stopping_for_good || !jobs.shared()) {
            if let Err(e) = store.block(jobs.cancel_chunks(&parent)) {
                tracing::warn!(error = %cause_chain(&e), "cannot cancel the chunks");
            }
            let until = Instant::now() + CHUNKS_STOP_WAIT;
            while Instant::now() < until {
                match store.block(jobs.chunks_of(&parent)) {
                    Ok(rows) if rows.iter().all(|r| r.status.is_terminal()) => break,
                    _ => std::thread::sleep(CHUNKS_POLL),
                }
            }
        }
        let stored = store.block(jobs.chunk_results(&parent)).map_err(|e| internal("cannot read the chunks", e))?;
        let mut results = vec![None; tasks.len()];
        for (id, json) in stored {
            if let Some(k) = index_of(&id) {
                results[k] = Some(json);
            }
        }
        Ok(ChunksEnd::Results(results))
    }

    /// Run the chunk task this thread claimed and store its end under the chunk's attempt.
    fn run_chunk_here(
        &mut self,
        claim: &Claim,
        index: usize,
        (board, progress_of): (&ChunkBoard, &(dyn Fn(&Snapshot) -> JobProgress + Sync)),
        deadline: Instant,
        run_here: &mut RunChunk<'_>,
    ) {
        let store = self.store;
        let flags = Arc::new(ChunkControl::default());
        let stop_control = CancellationToken::new();
        store.runtime.spawn(chunk_control(
            store.store.clone(),
            claim.id.clone(),
            claim.attempt,
            flags.clone(),
            stop_control.clone(),
        ));
        tracing::info!(chunk = %claim.id, attempt = claim.attempt, "chunk running here");
        let outcome = {
            let mut adapter = InlineChunk { parent: self, board, progress_of, index, flags: &flags, deadline };
            run_here(index, &mut adapter)
        };
        stop_control.cancel();
        let chunk_store = store.for_attempt(claim.attempt);
        let cancelled = self.live.user_cancelled.load(Ordering::SeqCst)
            || flags.cancel.load(Ordering::SeqCst)
            || Instant::now() >= deadline;
        let (status, json, detail) = match outcome {
            Ok((json, true)) => (JobStatus::Done, Some(json), None),
            Ok(_) if flags.lost.load(Ordering::SeqCst) => return,
            Ok((json, false)) if cancelled => (JobStatus::Cancelled, Some(json), None),
            Ok(_) if store.store.shared() => {
                let _ = released(chunk_store.release(&claim.id));
                return;
            }
            Ok((json, false)) => (JobStatus::Interrupted, Some(json), Some(SHUT_DOWN_RUNNING.to_string())),
            Err(JobFailure::Input(message)) => (JobStatus::Failed, None, Some(message)),
            Err(JobFailure::Internal(message)) => {
                tracing::error!(error = %message, chunk = %claim.id, "chunk failed");
                (JobStatus::Failed, None, Some("internal error while running the chunk (logged)".into()))
            }
        };
        let finish = Finish { result_json: json.as_deref(), ..Finish::without_result(status, detail.as_deref()) };
        match chunk_store.finish(&claim.id, &finish) {
            Ok(_) => tracing::info!(chunk = %claim.id, %status, "chunk finished here"),
            Err(e) => tracing::error!(error = %cause_chain(&e), chunk = %claim.id, "cannot persist the end of a chunk"),
        }
    }

    /// The id of the job this adapter reports for.
    pub fn job_id(&self) -> &str {
        &self.live.id
    }
}

/// The index of chunk `id` of `parent` (`{parent}.{index}`), if it is one of its `n`.
fn board_index(parent: &str, id: &str, n: usize) -> Option<usize> {
    let k: usize = id.strip_prefix(parent)?.strip_prefix('.')?.parse().ok()?;
    (k < n).then_some(k)
}
