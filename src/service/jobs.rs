//! Fits as jobs: admission into a bounded queue, a worker pool sized to the cores, cancellation,
//! live progress for `GET` and SSE, and a store write at every transition.
//!
//! Every accepted fit holds an *admission* permit (workers + queue capacity in total) from
//! submission to its end, so "is the queue full" has a deterministic answer; it then waits for
//! one of the *worker* permits (a FIFO semaphore) and runs on the blocking pool with its tracing
//! span. Cancellation is a [`CancellationToken`] per fit, a child of the server's shutdown token:
//! the progress adapter answers `Break` once it fires, and the search returns its best so far.
//!
//! The searches' parallel evaluations run on the service's own rayon pool (one thread per core),
//! not the process-wide one: whatever else uses rayon in the process cannot stall a fit's
//! generation, which is also the granularity of its cancellation.

use std::collections::HashMap;
use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::sync::{watch, OwnedSemaphorePermit, Semaphore};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use tracing::Instrument;

use crate::fit::{FitProblem, Progress, Snapshot, Stopped};
use crate::store::{Finish, FitStatus, Store};

use super::error::{cause_chain, ApiError};

/// How often a running fit's progress is written to the store (the rest only go to watchers).
const PERSIST_PROGRESS_EVERY: Duration = Duration::from_secs(1);

/// What watchers of a live fit see.
#[derive(Clone, Debug, PartialEq)]
pub struct LiveState {
    /// Current status.
    pub status: FitStatus,
    /// Latest progress snapshot.
    pub progress: Option<Snapshot>,
    /// Bumped on every change; the SSE event id.
    pub seq: u64,
    /// Why the fit failed or was interrupted.
    pub detail: Option<String>,
}

/// A fit this process is queueing or running.
#[derive(Debug)]
pub struct LiveFit {
    /// Public id.
    pub id: String,
    cancel: CancellationToken,
    user_cancelled: AtomicBool,
    state: watch::Sender<LiveState>,
}

impl LiveFit {
    /// The current state.
    pub fn current(&self) -> LiveState {
        self.state.borrow().clone()
    }

    /// Watch the state.
    pub fn subscribe(&self) -> watch::Receiver<LiveState> {
        self.state.subscribe()
    }

    fn publish(&self, status: FitStatus, progress: Option<Snapshot>, detail: Option<String>) {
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

    /// Wait until the fit reaches a terminal status or `timeout` passes; true if it did.
    pub async fn wait_terminal(&self, timeout: Duration) -> bool {
        let mut rx = self.subscribe();
        let reached = tokio::time::timeout(timeout, rx.wait_for(|s| s.status.is_terminal())).await;
        reached.is_ok_and(|r| r.is_ok())
    }
}

/// The job manager.
#[derive(Debug)]
pub struct Jobs {
    store: Arc<Store>,
    admission: Arc<Semaphore>,
    workers: Arc<Semaphore>,
    live: Mutex<HashMap<String, Arc<LiveFit>>>,
    tracker: TaskTracker,
    shutdown: CancellationToken,
    retry_after_s: u64,
    pool: Option<Arc<rayon::ThreadPool>>,
}

impl Jobs {
    /// A manager running at most `workers` fits at once with `queue` more waiting.
    pub fn new(store: Arc<Store>, workers: usize, queue: usize, retry_after_s: u64) -> Self {
        let workers = workers.max(1);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(super::cores())
            .thread_name(|i| format!("crashfit-fit-{i}"))
            .build()
            .map_err(|e| tracing::warn!(error = %e, "no dedicated fit thread pool; using rayon's global one"))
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

    fn live_map(&self) -> std::sync::MutexGuard<'_, HashMap<String, Arc<LiveFit>>> {
        self.live.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The live fit with this id, if this process is queueing or running it.
    pub fn live(&self, id: &str) -> Option<Arc<LiveFit>> {
        self.live_map().get(id).cloned()
    }

    /// Snapshots of every live fit.
    pub fn live_states(&self) -> Vec<LiveState> {
        self.live_map().values().map(|l| l.current()).collect()
    }

    /// Accept a fit: persist it as queued and schedule it. Fails with 503 when the queue is full
    /// or the server is stopping.
    pub async fn submit(
        self: &Arc<Self>,
        problem: FitProblem,
        case_json: String,
        name: Option<String>,
    ) -> Result<Arc<LiveFit>, ApiError> {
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
        tokio::task::spawn_blocking(move || store.insert_queued(&row_id, name.as_deref(), &case_json)).await??;
        let (state, _) = watch::channel(LiveState { status: FitStatus::Queued, progress: None, seq: 0, detail: None });
        let live = Arc::new(LiveFit {
            id: id.clone(),
            cancel: self.shutdown.child_token(),
            user_cancelled: AtomicBool::new(false),
            state,
        });
        self.live_map().insert(id.clone(), live.clone());
        metrics::gauge!("crashfit_fits_queued").increment(1.0);
        let span = tracing::info_span!(parent: None, "fit", fit_id = %id);
        span.follows_from(tracing::Span::current());
        tracing::info!(parent: &span, "fit queued");
        let jobs = self.clone();
        let job_live = live.clone();
        self.tracker.spawn(jobs.run(job_live, problem, permit, span.clone()).instrument(span));
        Ok(live)
    }

    /// Ask a live, unfinished fit to stop (`DELETE`); `None` when there is none.
    pub fn cancel(&self, id: &str) -> Option<Arc<LiveFit>> {
        let live = self.live(id)?;
        if live.current().status.is_terminal() {
            return None;
        }
        live.user_cancelled.store(true, Ordering::SeqCst);
        live.cancel.cancel();
        Some(live)
    }

    /// Stop: refuse new fits, cancel queued and running ones (each persists its best so far) and
    /// wait up to `grace` for them.
    pub async fn shutdown(&self, grace: Duration) {
        self.shutdown.cancel();
        self.tracker.close();
        if tokio::time::timeout(grace, self.tracker.wait()).await.is_err() {
            tracing::warn!(?grace, "fits still running after the shutdown grace period");
        }
    }

    async fn run(
        self: Arc<Self>,
        live: Arc<LiveFit>,
        problem: FitProblem,
        _admission: OwnedSemaphorePermit,
        span: tracing::Span,
    ) {
        let worker = tokio::select! {
            biased;
            _ = live.cancel.cancelled() => None,
            permit = self.workers.clone().acquire_owned() => permit.ok(),
        };
        metrics::gauge!("crashfit_fits_queued").decrement(1.0);
        let Some(_worker) = worker else {
            let (status, detail) = if live.user_cancelled.load(Ordering::SeqCst) {
                (FitStatus::Cancelled, None)
            } else {
                (FitStatus::Interrupted, Some("the server shut down before this fit started; resubmit its case"))
            };
            let store = self.store.clone();
            let id = live.id.clone();
            let finish = move || {
                store.finish(
                    &id,
                    &Finish { status, report_json: None, error_percent: None, progress_json: None, detail },
                )
            };
            if let Err(e) = tokio::task::spawn_blocking(finish).await.map_err(ApiError::from).and_then(|r| Ok(r?)) {
                tracing::error!(error = %cause_chain(&e), "cannot persist the end of a queued fit");
            }
            self.end(&live, status, detail.map(String::from));
            return;
        };
        metrics::gauge!("crashfit_fits_running").increment(1.0);
        let store = self.store.clone();
        let job = live.clone();
        let pool = self.pool.clone();
        let result = tokio::task::spawn_blocking(move || {
            let run = || span.in_scope(|| execute(&store, &job, &problem));
            match pool {
                Some(pool) => pool.install(run),
                None => run(),
            }
        })
        .await;
        metrics::gauge!("crashfit_fits_running").decrement(1.0);
        let (status, detail) = match result {
            Ok(end) => end,
            Err(e) => {
                // A panicking fit fails alone; its cause goes to the log, not to the client.
                tracing::error!(error = %cause_chain(&e), "fit worker panicked");
                let detail = "internal error while fitting (logged)";
                let store = self.store.clone();
                let id = live.id.clone();
                let fail = move || {
                    store.finish(
                        &id,
                        &Finish {
                            status: FitStatus::Failed,
                            report_json: None,
                            error_percent: None,
                            progress_json: None,
                            detail: Some(detail),
                        },
                    )
                };
                if let Ok(Err(e)) = tokio::task::spawn_blocking(fail).await {
                    tracing::error!(error = %cause_chain(&e), "cannot persist a failed fit");
                }
                (FitStatus::Failed, Some(detail.to_string()))
            }
        };
        self.end(&live, status, detail);
    }

    /// Publish the terminal state (after it is persisted) and forget the fit.
    fn end(&self, live: &LiveFit, status: FitStatus, detail: Option<String>) {
        live.publish(status, None, detail);
        metrics::counter!("crashfit_fits_finished_total", "status" => status.as_str()).increment(1);
        tracing::info!(%status, "fit finished");
        self.live_map().remove(&live.id);
    }
}

/// Run one fit on a blocking thread and persist its end. Returns the terminal status and detail.
fn execute(store: &Store, live: &LiveFit, problem: &FitProblem) -> (FitStatus, Option<String>) {
    match store.mark_running(&live.id) {
        Ok(true) => {}
        Ok(false) => {
            // Another process on the same data directory has already marked it interrupted.
            let detail = "the fit was taken over by another server on the same data directory".to_string();
            return (FitStatus::Interrupted, Some(detail));
        }
        Err(e) => {
            tracing::error!(error = %cause_chain(&e), "cannot mark a fit running");
            return (FitStatus::Failed, Some("internal error while starting (logged)".into()));
        }
    }
    live.publish(FitStatus::Running, None, None);
    tracing::info!("fit running");
    let mut adapter = ServiceProgress { live, store, last_persist: Instant::now(), evaluations: 0 };
    let result = problem.run(&mut adapter);
    let last = live.current().progress;
    let progress_json = last.as_ref().and_then(|s| serde_json::to_string(s).ok());
    let user_cancelled = live.user_cancelled.load(Ordering::SeqCst);
    let (status, report_json, error_percent, detail) = match result {
        Ok(report) => {
            let (status, detail) = match report.stopped {
                Stopped::Cancelled if user_cancelled => (FitStatus::Cancelled, None),
                Stopped::Cancelled => (
                    FitStatus::Interrupted,
                    Some("the server shut down; the report holds the best result found before it stopped".to_string()),
                ),
                _ => (FitStatus::Done, None),
            };
            match serde_json::to_string(&report) {
                Ok(json) => (status, Some(json), Some(report.error_percent), detail),
                Err(e) => {
                    tracing::error!(error = %e, "cannot serialise a fit report");
                    (FitStatus::Failed, None, None, Some("internal error while saving the report (logged)".into()))
                }
            }
        }
        // The best case failed to simulate: a property of the submitted case, so the user sees it.
        Err(e) => (FitStatus::Failed, None, None, Some(e.to_string())),
    };
    let finish = Finish {
        status,
        report_json: report_json.as_deref(),
        error_percent,
        progress_json: progress_json.as_deref(),
        detail: detail.as_deref(),
    };
    match store.finish(&live.id, &finish) {
        Ok(true) => (status, detail),
        Ok(false) => {
            (FitStatus::Interrupted, Some("the fit was taken over by another server on the same data directory".into()))
        }
        Err(e) => {
            tracing::error!(error = %cause_chain(&e), "cannot persist a finished fit");
            (FitStatus::Failed, Some("internal error while saving the report (logged)".into()))
        }
    }
}

/// The service's progress adapter: publishes every snapshot to watchers, persists one a second,
/// counts evaluations for `/metrics`, and answers `Break` once the fit is cancelled.
struct ServiceProgress<'a> {
    live: &'a LiveFit,
    store: &'a Store,
    last_persist: Instant,
    evaluations: u64,
}

impl Progress for ServiceProgress<'_> {
    fn report(&mut self, snapshot: &Snapshot) -> ControlFlow<()> {
        metrics::counter!("crashfit_fit_evaluations_total")
            .increment(snapshot.evaluations.saturating_sub(self.evaluations));
        self.evaluations = snapshot.evaluations;
        self.live.publish(FitStatus::Running, Some(snapshot.clone()), None);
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
}
