//! The HTTP/1.1 connection loop: accept, cap, time out, shut down.
//!
//! `axum::serve` has no timeouts, so an idle connection, or one trickling its request head a byte
//! at a time, stayed open for as long as the client liked, and enough of them exhausted the
//! process's file descriptors. This loop serves the same router with hyper directly and bounds
//! every connection:
//!
//! - **Header-read timeout** ([`ConnLimits::header_read_timeout`]): a new connection must deliver a
//!   complete request head within this time of being accepted; on a kept-alive connection, within
//!   this time of the first byte of its next request.
//! - **Keep-alive (idle) timeout** ([`ConnLimits::keep_alive_timeout`]): a connection whose last
//!   response has been sent is closed when no byte of a new request arrives within this time.
//! - **Connection cap** ([`ConnLimits::max_connections`]): beyond it a new connection is answered
//!   `503` with `Connection: close` and closed at once, so health checks still get an answer.
//!
//! While a request is being handled (its body read, its answer computed, its response or event
//! stream written) neither timeout runs; a request body has its own timeout
//! ([`super::Limits::body_read_timeout`]).

use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use axum::body::{Body, Bytes};
use axum::Router;
use hyper::body::Incoming;
use hyper_util::rt::{TokioIo, TokioTimer};
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::Semaphore;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use tower::ServiceExt;

/// The limits of the connection loop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConnLimits {
    /// Time to receive a complete request head. Default 10 s.
    pub header_read_timeout: Duration,
    /// Time a kept-alive connection may wait for its next request. Default 30 s.
    pub keep_alive_timeout: Duration,
    /// Connections open at once. Default 512.
    pub max_connections: usize,
}

impl Default for ConnLimits {
    fn default() -> Self {
        Self {
            header_read_timeout: Duration::from_secs(10),
            keep_alive_timeout: Duration::from_secs(30),
            max_connections: 512,
        }
    }
}

/// No timestamp yet.
const UNSET: u64 = u64::MAX;

/// What one connection is doing, shared by its IO, its requests and its watchdog. Times are
/// milliseconds since the connection was accepted.
#[derive(Debug)]
struct Activity {
    opened: Instant,
    /// Requests whose response has not been completely handed to hyper.
    in_flight: AtomicUsize,
    /// No request has arrived yet.
    fresh: AtomicBool,
    /// When the last response ended.
    idle_since: AtomicU64,
    /// When the first byte of the next request head arrived (after `idle_since`).
    head_started: AtomicU64,
}

impl Activity {
    fn new() -> Self {
        Self {
            opened: Instant::now(),
            in_flight: AtomicUsize::new(0),
            fresh: AtomicBool::new(true),
            idle_since: AtomicU64::new(0),
            head_started: AtomicU64::new(UNSET),
        }
    }

    fn now_ms(&self) -> u64 {
        self.opened.elapsed().as_millis() as u64
    }

    fn bytes_read(&self) {
        if self.in_flight.load(Ordering::SeqCst) == 0 && self.head_started.load(Ordering::SeqCst) == UNSET {
            let _ = self.head_started.compare_exchange(UNSET, self.now_ms(), Ordering::SeqCst, Ordering::SeqCst);
        }
    }

    fn request_started(self: &Arc<Self>) -> InFlight {
        self.in_flight.fetch_add(1, Ordering::SeqCst);
        self.fresh.store(false, Ordering::SeqCst);
        self.head_started.store(UNSET, Ordering::SeqCst);
        InFlight(self.clone())
    }

    /// When the connection is to be closed, in ms since it opened; `None` while a request is in
    /// flight.
    fn deadline_ms(&self, limits: &ConnLimits) -> Option<u64> {
        if self.in_flight.load(Ordering::SeqCst) > 0 {
            return None;
        }
        let header = limits.header_read_timeout.as_millis() as u64;
        if self.fresh.load(Ordering::SeqCst) {
            return Some(header);
        }
        match self.head_started.load(Ordering::SeqCst) {
            UNSET => Some(
                self.idle_since.load(Ordering::SeqCst).saturating_add(limits.keep_alive_timeout.as_millis() as u64),
            ),
            started => Some(started.saturating_add(header)),
        }
    }

    /// Nothing has happened on the connection yet: no request, no byte of one.
    fn untouched(&self) -> bool {
        self.fresh.load(Ordering::SeqCst)
            && self.in_flight.load(Ordering::SeqCst) == 0
            && self.head_started.load(Ordering::SeqCst) == UNSET
    }

    fn expired(&self, limits: &ConnLimits) -> bool {
        self.deadline_ms(limits).is_some_and(|d| self.now_ms() >= d)
    }
}

/// One request in flight; dropped with its response body (or with the request, if it is
/// abandoned).
#[derive(Debug)]
struct InFlight(Arc<Activity>);

impl Drop for InFlight {
    fn drop(&mut self) {
        let a = &self.0;
        a.idle_since.store(a.now_ms(), Ordering::SeqCst);
        a.head_started.store(UNSET, Ordering::SeqCst);
        a.in_flight.fetch_sub(1, Ordering::SeqCst);
    }
}

/// A response body that ends its request's in-flight period when hyper is done with it.
struct Tracked {
    inner: Body,
    _in_flight: InFlight,
}

impl http_body::Body for Tracked {
    type Data = Bytes;
    type Error = axum::Error;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<http_body::Frame<Bytes>, axum::Error>>> {
        Pin::new(&mut self.inner).poll_frame(cx)
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> http_body::SizeHint {
        self.inner.size_hint()
    }
}

/// The socket, noting when bytes of a new request head arrive.
struct Watched {
    stream: TcpStream,
    activity: Arc<Activity>,
}

impl AsyncRead for Watched {
    fn poll_read(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &mut ReadBuf<'_>) -> Poll<std::io::Result<()>> {
        let before = buf.filled().len();
        let poll = Pin::new(&mut self.stream).poll_read(cx, buf);
        if matches!(poll, Poll::Ready(Ok(()))) && buf.filled().len() > before {
            self.activity.bytes_read();
        }
        poll
    }
}

impl AsyncWrite for Watched {
    fn poll_write(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &[u8]) -> Poll<std::io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write(cx, buf)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.stream).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.stream).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[std::io::IoSlice<'_>],
    ) -> Poll<std::io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.stream.is_write_vectored()
    }
}

/// The answer to a connection over the cap.
fn over_capacity() -> Vec<u8> {
    let body = r#"{"type":"urn:crashfit:problem:too-many-connections","title":"Too many connections","status":503,"detail":"the server's connection limit is reached; retry shortly"}"#;
    format!(
        "HTTP/1.1 503 Service Unavailable\r\ncontent-type: application/problem+json\r\nretry-after: 1\r\n\
         connection: close\r\ncontent-length: {}\r\n\r\n{body}",
        body.len()
    )
    .into_bytes()
}

/// Accept connections on `listener` and serve `router` on each until `shutdown` fires; then stop
/// accepting, let each connection finish its current request and close, and resolve once every
/// connection has closed (the caller bounds that wait).
pub async fn serve(
    listener: TcpListener,
    router: Router,
    limits: ConnLimits,
    shutdown: CancellationToken,
) -> std::io::Result<()> {
    {
        let permits = Arc::new(Semaphore::new(limits.max_connections.max(1)));
        let connections = TaskTracker::new();
        loop {
            let accepted = tokio::select! {
                accepted = listener.accept() => accepted,
                _ = shutdown.cancelled() => break,
            };
            let (stream, peer) = match accepted {
                Ok(pair) => pair,
                Err(e) => {
                    // Out of file descriptors and the like: back off instead of spinning.
                    tracing::warn!(error = %e, "accept failed");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                    continue;
                }
            };
            let Ok(permit) = permits.clone().try_acquire_owned() else {
                tracing::warn!(%peer, max = limits.max_connections, "connection refused: too many connections");
                connections.spawn(refuse(stream));
                continue;
            };
            let _ = stream.set_nodelay(true);
            let router = router.clone();
            let shutdown = shutdown.clone();
            connections.spawn(async move {
                serve_connection(stream, router, limits, shutdown).await;
                drop(permit);
            });
        }
        drop(listener);
        connections.close();
        connections.wait().await;
        Ok(())
    }
}

/// Answer 503 (within a second, whatever the client does) and close.
async fn refuse(stream: TcpStream) {
    let answer = over_capacity();
    let _ = tokio::time::timeout(Duration::from_secs(1), async {
        let mut written = 0;
        while written < answer.len() {
            if stream.writable().await.is_err() {
                return;
            }
            match stream.try_write(&answer[written..]) {
                Ok(n) => written += n,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                Err(_) => return,
            }
        }
    })
    .await;
}

async fn serve_connection(stream: TcpStream, router: Router, limits: ConnLimits, shutdown: CancellationToken) {
    let activity = Arc::new(Activity::new());
    let io = TokioIo::new(Watched { stream, activity: activity.clone() });
    let requests = activity.clone();
    let service = hyper::service::service_fn(move |req: hyper::Request<Incoming>| {
        let in_flight = requests.request_started();
        let router = router.clone();
        async move {
            let response = router.oneshot(req.map(Body::new)).await?;
            Ok::<_, std::convert::Infallible>(response.map(|inner| Tracked { inner, _in_flight: in_flight }))
        }
    });
    let mut builder = hyper::server::conn::http1::Builder::new();
    // hyper's own header timer starts whenever it waits for a request head, kept-alive waits
    // included: a backstop behind the watchdog below, which tells the two apart.
    builder
        .timer(TokioTimer::new())
        .header_read_timeout(limits.header_read_timeout + limits.keep_alive_timeout)
        .keep_alive(true);
    let conn = builder.serve_connection(io, service);
    tokio::pin!(conn);
    let check_every = (limits.header_read_timeout.min(limits.keep_alive_timeout) / 10)
        .clamp(Duration::from_millis(10), Duration::from_millis(500));
    let mut tick = tokio::time::interval(check_every);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut stopping = false;
    loop {
        tokio::select! {
            result = conn.as_mut() => {
                if let Err(e) = result {
                    tracing::debug!(error = %e, "connection ended with an error");
                }
                return;
            }
            _ = shutdown.cancelled(), if !stopping => {
                stopping = true;
                if activity.untouched() {
                    return;
                }
                // hyper finishes (and flushes) the response in flight, then closes; a connection
                // waiting between requests closes at once.
                conn.as_mut().graceful_shutdown();
            }
            _ = tick.tick() => {
                // Expiry needs no request in flight and its last response long sent, so nothing
                // is cut short by dropping the connection here.
                if activity.expired(&limits) || (stopping && activity.untouched()) {
                    tracing::debug!("closing an idle or stalled connection");
                    return;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_503_is_a_problem_document_of_its_stated_length() {
        let text = String::from_utf8(over_capacity()).unwrap();
        let (head, body) = text.split_once("\r\n\r\n").unwrap();
        assert!(head.starts_with("HTTP/1.1 503 ") && head.contains(&format!("content-length: {}", body.len())));
        serde_json::from_str::<serde_json::Value>(body).unwrap();
    }

    #[test]
    fn deadlines_follow_the_connection_phase() {
        let limits = ConnLimits {
            header_read_timeout: Duration::from_secs(2),
            keep_alive_timeout: Duration::from_secs(5),
            max_connections: 1,
        };
        let a = Arc::new(Activity::new());
        assert_eq!(a.deadline_ms(&limits), Some(2000), "a new connection has the header timeout");
        let req = a.request_started();
        assert_eq!(a.deadline_ms(&limits), None, "no timeout while a request is in flight");
        drop(req);
        let idle = a.idle_since.load(Ordering::SeqCst);
        assert_eq!(a.deadline_ms(&limits), Some(idle + 5000), "then the keep-alive timeout");
        a.bytes_read();
        let started = a.head_started.load(Ordering::SeqCst);
        assert_eq!(a.deadline_ms(&limits), Some(started + 2000), "and the header timeout once a head begins");
    }
}
