//! Progress reporting and cancellation of a fit: a trait with a no-op `()` implementation and a
//! channel adapter for services.

use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::SyncSender;
use std::sync::Arc;

use serde::Serialize;

/// Which stage of the search is running.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Differential evolution over the whole box.
    Global,
    /// Nelder–Mead from the best distinct candidates.
    Polish,
    /// Nelder–Mead restarts at the incumbent.
    Restart,
    /// Finished.
    Done,
}

/// A progress report of a running job: a fit's between generations and simplex steps, a study's
/// after every batch of runs.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Snapshot {
    /// The running stage (a study: `global` while running, `done` after its last run).
    pub stage: Stage,
    /// Fit: simulations evaluated so far. Study: runs (or refits) finished so far.
    pub evaluations: u64,
    /// Best error so far, percent (penalties included); for a study the lowest evidence error
    /// of its runs, null when the case has no evidence (or before the first run).
    #[cfg_attr(feature = "openapi", schema(value_type = Option<f64>))]
    pub best_error_percent: f64,
    /// The best parameters so far, in physical units (each in its parameter's unit), in
    /// `fit.vary` order; for a study the parameter values of the run with the lowest error.
    pub best_params: Vec<f64>,
    /// Wall time since the fit started, s.
    pub elapsed_s: f64,
}

/// Receives progress; returning `ControlFlow::Break(())` cancels the fit, which then returns its
/// best result so far with `stopped: cancelled`.
pub trait Progress: Send {
    /// Called with each snapshot.
    fn report(&mut self, snapshot: &Snapshot) -> ControlFlow<()>;

    /// Polled before every evaluation: true stops the fit at once, without waiting for the next
    /// snapshot (a generation can take a second). Default: never.
    fn cancel_requested(&self) -> bool {
        false
    }
}

/// No progress reporting, never cancels.
impl Progress for () {
    fn report(&mut self, _: &Snapshot) -> ControlFlow<()> {
        ControlFlow::Continue(())
    }
}

impl<F: FnMut(&Snapshot) -> ControlFlow<()> + Send> Progress for F {
    fn report(&mut self, snapshot: &Snapshot) -> ControlFlow<()> {
        self(snapshot)
    }
}

/// Forwards snapshots into a bounded channel (dropping them when it is full, so a slow reader
/// never stalls the fit) and cancels when `cancel` is set or the receiver is gone.
#[derive(Debug)]
pub struct ChannelProgress {
    sender: SyncSender<Snapshot>,
    cancel: Arc<AtomicBool>,
}

impl ChannelProgress {
    /// An adapter sending into `sender`; setting `cancel` cancels the fit before its next
    /// evaluation.
    pub fn new(sender: SyncSender<Snapshot>, cancel: Arc<AtomicBool>) -> Self {
        Self { sender, cancel }
    }
}

impl Progress for ChannelProgress {
    fn report(&mut self, snapshot: &Snapshot) -> ControlFlow<()> {
        if self.cancel.load(Ordering::Relaxed) {
            return ControlFlow::Break(());
        }
        match self.sender.try_send(snapshot.clone()) {
            Err(std::sync::mpsc::TrySendError::Disconnected(_)) => ControlFlow::Break(()),
            _ => ControlFlow::Continue(()),
        }
    }

    fn cancel_requested(&self) -> bool {
        self.cancel.load(Ordering::Relaxed)
    }
}
