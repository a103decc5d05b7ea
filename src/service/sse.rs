//! `GET /v1/fits/{id}/events` and `GET /v1/studies/{id}/events`: a `snapshot` event on connect, a
//! `progress` event (with an `id`) on every change, a final `done` event, then the stream ends.
//! Slow readers skip intermediate snapshots (the channel keeps only the latest) instead of
//! stalling the job.
//!
//! A job this process does not run (another process's worker claimed it, from a shared store) is
//! followed through its stored row, read every [`EVENTS_POLL`]: the same
//! events, as often as its worker saves progress (once a second).

use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;

use axum::response::sse::{Event, KeepAlive, Sse};
use futures_util::stream::{self, Stream};
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;

use super::jobs::{LiveJob, LiveState, EVENTS_POLL};
use super::model::JobEvent;

/// How long a stream stays open after shutdown begins, waiting for its job's final state: longer
/// than the jobs' own grace period, after which every job has published one. Should a stream
/// still be waiting then, it ends with a `done` event saying the job was interrupted.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(super::FIT_SHUTDOWN_GRACE.as_secs() + 1);

enum Phase {
    Snapshot,
    Follow,
    Done(JobEvent),
    Closed,
}

/// Reads a job's stored state as the event it would make; `None` when it cannot be read.
pub type Poll =
    Arc<dyn Fn() -> std::pin::Pin<Box<dyn std::future::Future<Output = Option<JobEvent>> + Send>> + Send + Sync>;

struct EventStream {
    id: String,
    poll: Poll,
    /// The last event sent from a polled row, and the id of the next one.
    polled: Option<JobEvent>,
    next_id: u64,
    phase: Phase,
    rx: Option<watch::Receiver<LiveState>>,
    stored: JobEvent,
    shutdown: CancellationToken,
    /// When the stream gives up waiting, once shutdown has begun.
    deadline: Option<tokio::time::Instant>,
    // Keeps the live job (and so its sender) alive for as long as someone is watching.
    _live: Option<Arc<LiveJob>>,
}

fn event(name: &str, data: &JobEvent, id: Option<u64>) -> Event {
    let event = Event::default().event(name).json_data(data).unwrap_or_else(|_| Event::default().event(name));
    match id {
        Some(id) => event.id(id.to_string()),
        None => event,
    }
}

/// The event stream of a job: `live` when this process runs it, else its `stored` state.
pub fn events(
    stored: JobEvent,
    live: Option<Arc<LiveJob>>,
    poll: Poll,
    shutdown: CancellationToken,
) -> Sse<impl Stream<Item = Result<Event, Infallible>>> {
    let state = EventStream {
        id: stored.id.clone(),
        poll,
        polled: None,
        next_id: 1,
        phase: Phase::Snapshot,
        rx: live.as_ref().map(|l| l.subscribe()),
        stored,
        shutdown,
        deadline: None,
        _live: live,
    };
    let stream = stream::unfold(state, |mut st| async move {
        match std::mem::replace(&mut st.phase, Phase::Closed) {
            Phase::Closed => None,
            Phase::Done(data) => Some((Ok(event("done", &data, None)), st)),
            Phase::Snapshot => {
                let (data, seq) = match &mut st.rx {
                    Some(rx) => {
                        let s = rx.borrow_and_update().clone();
                        (JobEvent::live(&st.id, &s), Some(s.seq))
                    }
                    None => (st.stored.clone(), None),
                };
                st.phase = if data.status.is_terminal() { Phase::Done(data.clone()) } else { Phase::Follow };
                if st.rx.is_none() {
                    st.polled = Some(data.clone());
                }
                Some((Ok(event("snapshot", &data, seq)), st))
            }
            Phase::Follow => {
                let shutdown = st.shutdown.clone();
                if shutdown.is_cancelled() && st.deadline.is_none() {
                    st.deadline = Some(tokio::time::Instant::now() + SHUTDOWN_GRACE);
                }
                let deadline = st.deadline;
                if st._live.as_ref().is_some_and(|l| l.handed_off()) {
                    // Another process's worker runs it now: follow its row.
                    st.rx = None;
                    st._live = None;
                }
                if st.rx.is_none() {
                    return follow_row(st).await;
                }
                let rx = st.rx.as_mut()?;
                let grace = async move {
                    match deadline {
                        Some(at) => tokio::time::sleep_until(at).await,
                        None => {
                            shutdown.cancelled().await;
                            tokio::time::sleep(SHUTDOWN_GRACE).await;
                        }
                    }
                };
                tokio::select! {
                    changed = rx.changed() => {
                        changed.ok()?;
                        if st._live.as_ref().is_some_and(|l| l.handed_off()) {
                            st.phase = Phase::Follow;
                            return follow_row(st).await;
                        }
                        let s = rx.borrow_and_update().clone();
                        let data = JobEvent::live(&st.id, &s);
                        if s.status.is_terminal() {
                            Some((Ok(event("done", &data, Some(s.seq))), st))
                        } else {
                            st.phase = Phase::Follow;
                            Some((Ok(event("progress", &data, Some(s.seq))), st))
                        }
                    }
                    _ = grace => {
                        let mut s = rx.borrow().clone();
                        s.status = crate::store::JobStatus::Interrupted;
                        s.detail = Some("the server shut down".into());
                        Some((Ok(event("done", &JobEvent::live(&st.id, &s), Some(s.seq + 1))), st))
                    }
                }
            }
        }
    });
    Sse::new(stream).keep_alive(KeepAlive::default())
}

/// One step of following a job through its stored row: wait until it changes (read every
/// [`EVENTS_POLL`]) and send `progress`, or `done` once it is terminal.
async fn follow_row(mut st: EventStream) -> Option<(Result<Event, Infallible>, EventStream)> {
    loop {
        if st.shutdown.is_cancelled() && st.deadline.is_none() {
            st.deadline = Some(tokio::time::Instant::now() + SHUTDOWN_GRACE);
        }
        if st.deadline.is_some_and(|at| tokio::time::Instant::now() >= at) {
            let mut data = st.polled.clone().unwrap_or_else(|| st.stored.clone());
            data.status = crate::store::JobStatus::Interrupted;
            data.detail = Some("the server shut down".into());
            let id = st.next_id;
            return Some((Ok(event("done", &data, Some(id))), st));
        }
        let shutdown = st.shutdown.clone();
        tokio::select! {
            _ = tokio::time::sleep(EVENTS_POLL) => {}
            _ = shutdown.cancelled(), if st.deadline.is_none() => continue,
        }
        let Some(data) = (st.poll)().await else { continue };
        if st.polled.as_ref().is_some_and(|p| p.same_as(&data)) {
            continue;
        }
        st.polled = Some(data.clone());
        let id = st.next_id;
        st.next_id += 1;
        if data.status.is_terminal() {
            return Some((Ok(event("done", &data, Some(id))), st));
        }
        st.phase = Phase::Follow;
        return Some((Ok(event("progress", &data, Some(id))), st));
    }
}
