//! Logs and metrics: the tracing subscriber, the process-wide Prometheus recorder, the request
//! metrics middleware and the `/metrics` rendering.

use std::sync::OnceLock;
use std::time::Instant;

use axum::extract::{MatchedPath, Request};
use axum::middleware::Next;
use axum::response::Response;
use metrics_exporter_prometheus::{Matcher, PrometheusBuilder, PrometheusHandle};

use crate::store::{JobKind, JobStatus};

use super::error::ApiError;
use super::AppState;

/// Log output format.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum LogFormat {
    /// Human-readable lines.
    #[default]
    Human,
    /// One JSON object per line.
    Json,
}

/// Install the global tracing subscriber (stderr; filter from `RUST_LOG`, default `info`).
/// Does nothing if one is already installed.
pub fn init_tracing(format: LogFormat) {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let builder = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_ansi(ansi);
    let _ = match format {
        LogFormat::Human => builder.try_init(),
        LogFormat::Json => builder.json().flatten_event(true).try_init(),
    };
}

/// Request-latency histogram buckets, s.
const LATENCY_BUCKETS_S: [f64; 14] =
    [0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0];

/// The Prometheus recorder's handle. `metrics` has one global recorder per process, so every
/// [`AppState`] in a process (tests make several) shares it.
pub fn prometheus() -> Option<&'static PrometheusHandle> {
    static HANDLE: OnceLock<Option<PrometheusHandle>> = OnceLock::new();
    HANDLE
        .get_or_init(|| {
            let recorder = PrometheusBuilder::new()
                .set_buckets_for_metric(
                    Matcher::Full("crashfit_http_request_duration_seconds".into()),
                    &LATENCY_BUCKETS_S,
                )
                .ok()?
                .build_recorder();
            let handle = recorder.handle();
            metrics::set_global_recorder(recorder).ok()?;
            describe();
            Some(handle)
        })
        .as_ref()
}

fn describe() {
    use metrics::{describe_counter, describe_gauge, describe_histogram, Unit};
    describe_counter!("crashfit_http_requests_total", "HTTP requests by method, route and status");
    describe_histogram!("crashfit_http_request_duration_seconds", Unit::Seconds, "Time to the response head");
    describe_gauge!("crashfit_fits_queued", "Fits waiting for a worker in this process");
    describe_gauge!("crashfit_fits_running", "Fits running in this process");
    describe_gauge!("crashfit_fits_finished", "Stored fits per terminal status");
    describe_counter!("crashfit_fits_finished_total", "Fits this process finished, by status");
    describe_counter!("crashfit_fit_evaluations_total", "Simulations evaluated by fits");
    describe_gauge!("crashfit_fit_evaluations_per_second", "Evaluation rate summed over running fits");
    describe_gauge!("crashfit_studies_queued", "Studies waiting for a worker in this process");
    describe_gauge!("crashfit_studies_running", "Studies running in this process");
    describe_gauge!("crashfit_studies_finished", "Stored studies per terminal status");
    describe_counter!("crashfit_studies_finished_total", "Studies this process finished, by status");
    describe_counter!("crashfit_study_runs_total", "Runs (or refits) finished by studies");
    describe_gauge!("crashfit_queue_depth", "Queued jobs of every kind in the store (all processes)");
    describe_gauge!(super::jobs::RUNNING, "Jobs of every kind running in this process");
    describe_counter!(super::jobs::LEASE_EXPIRIES, "Running jobs whose lease expired, reaped by this process");
}

/// Middleware: count every request and time it to its response head, labelled by the route
/// template (not the path, which would make one series per fit id).
pub async fn track(req: Request, next: Next) -> Response {
    let started = Instant::now();
    let method = req.method().as_str().to_owned();
    let route =
        req.extensions().get::<MatchedPath>().map(|p| p.as_str().to_owned()).unwrap_or_else(|| "unmatched".into());
    let res = next.run(req).await;
    let status = res.status().as_u16().to_string();
    metrics::counter!("crashfit_http_requests_total", "method" => method.clone(), "route" => route.clone(), "status" => status)
        .increment(1);
    metrics::histogram!("crashfit_http_request_duration_seconds", "method" => method, "route" => route)
        .record(started.elapsed().as_secs_f64());
    res
}

/// The `/metrics` text, with the gauges read at scrape time brought up to date.
pub async fn render(state: &AppState) -> Result<String, ApiError> {
    let Some(handle) = prometheus() else {
        return Ok("# another metrics recorder is installed in this process\n".into());
    };
    let finished = [
        (JobKind::Fit, "crashfit_fits_finished"),
        (JobKind::Study, "crashfit_studies_finished"),
        (JobKind::Uncertainty, "crashfit_uncertainties_finished"),
    ];
    for (kind, gauge) in finished {
        let counts = state.inner.store.count_by_status(kind).await?;
        for status in JobStatus::ALL.into_iter().filter(|s| s.is_terminal()) {
            let n = counts.iter().find(|(s, _)| *s == status).map_or(0, |(_, n)| *n);
            metrics::gauge!(gauge, "status" => status.as_str()).set(n as f64);
        }
    }
    let rate: f64 = state
        .inner
        .jobs
        .live_states(JobKind::Fit)
        .iter()
        .filter_map(|s| s.progress.as_ref())
        .filter(|p| p.elapsed_s() > 0.0)
        .map(|p| p.evaluations() as f64 / p.elapsed_s())
        .fold(0.0, |a, b| a + b); // not `sum`, which gives −0 for no fits
    metrics::gauge!("crashfit_fit_evaluations_per_second").set(rate);
    let depth = state.inner.store.queue_depth().await?;
    metrics::gauge!("crashfit_queue_depth").set(depth as f64);
    metrics::gauge!(super::jobs::RUNNING).set(state.inner.jobs.running_here() as f64);
    // Present from the first scrape, before any lease has expired.
    metrics::counter!(super::jobs::LEASE_EXPIRIES).increment(0);
    handle.run_upkeep();
    Ok(handle.render())
}
