//! The HTTP service (`crashfit serve`): a thin axum shell over the core.
//!
//! [`app`] is the one constructor of the router, used by `crashfit serve` and by the tests
//! (in-process with `tower::ServiceExt::oneshot`, and over a real socket on port 0). Fits,
//! studies and uncertainty runs are jobs ([`jobs`], [`studies`], [`uncertainties`]): persisted in the [`crate::store`], run on a worker
//! pool sized to the cores, followed over server-sent events ([`sse`]) and cancelled through the
//! core's [`Progress`](crate::fit::Progress) adapter. Every error is one [`ApiError`] rendered as RFC 9457
//! `application/problem+json`.
//!
//! Requests pass the cross-site [`guard`] (loopback `Host` names only when no token is set, no
//! foreign-origin writes, JSON bodies only) and are served by the bounded connection loop of
//! [`conn`] (header-read and keep-alive timeouts, a connection cap). The jobs live in a
//! [`JobStore`]: by default the SQLite [`Store`] in the data directory, locked for the life of
//! the store (a second server on it refuses to start); with [`Config::database_url`] the
//! PostgreSQL [`PgStore`]. Nothing else in the service knows which.
//!
//! With SQLite, on startup, fits that were queued or running when the previous process stopped are
//! marked `interrupted` and not re-run: a fit's result depends on its wall-clock limit and the
//! machine's load, so silently re-running it would hand back a different answer than the one asked
//! for at submission time. Its case is kept (`GET /v1/fits/{id}/case`) so the user can resubmit it.
//! On a shared PostgreSQL store, by contrast, any process's worker claims any queued job, and a
//! running job whose process died (its lease expired) is re-queued and run again elsewhere, up to
//! [`Config::max_attempts`] starts: there, losing a machine must not lose its jobs.

pub mod analysis;
pub mod body;
pub mod conn;
pub mod contract;
pub mod error;
pub mod guard;
pub mod handlers;
pub mod jobs;
pub mod limits;
pub mod model;
pub mod sse;
pub mod studies;
pub mod telemetry;
pub mod uncertainties;
pub mod web;

use std::future::Future;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::extract::{DefaultBodyLimit, Request};
use axum::http::{header, HeaderName, HeaderValue, Method, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use tokio::sync::Semaphore;
use tokio_util::sync::CancellationToken;
use tower_http::cors::CorsLayer;
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::trace::{DefaultOnResponse, TraceLayer};
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;
use utoipa_scalar::{Scalar, Servable};

use crate::store::{DatabaseUrl, JobStore, PgOptions, PgStore, Store, StoreError};

pub use error::{ApiError, Problem};
pub use telemetry::{init_tracing, LogFormat};

/// Server-side limits; all but `simulate_concurrency`, `cancel_wait` and `retry_after_s` are options
/// of `crashfit serve`. Fits and studies share the workers and the queue.
#[derive(Clone, Debug, PartialEq)]
pub struct Limits {
    /// Jobs (fits and studies) running at once. Default: the number of cores.
    pub workers: usize,
    /// Threads of each running job's own rayon pool. Default: the number of cores.
    pub job_threads: usize,
    /// Jobs waiting beyond the running ones before `POST /v1/fits` or `POST /v1/studies` answers
    /// 503. Default 16.
    pub queue_capacity: usize,
    /// Largest request body, bytes (413 above). Default 1 MiB.
    pub max_body_bytes: usize,
    /// Cap on `fit.time_limit_s`, s (422 above). Default 120.
    pub max_fit_time_s: f64,
    /// Cap on `fit.max_evaluations` (422 above). Default 1,000,000.
    pub max_fit_evaluations: u64,
    /// Cap on `simulation.max_time_s`, s, for simulations and fits (422 above). Default 60.
    pub max_simulation_time_s: f64,
    /// Largest `POST /v1/simulate` answer, bytes: a larger result is a 422 naming
    /// `/simulation/trajectory_interval_s` instead. A fit's or a study's stored result (document,
    /// table and plot together) over it fails the job with a message naming the cap. Default 32 MiB.
    pub max_response_bytes: usize,
    /// Simulations running at once; more requests wait. Default: twice the cores.
    pub simulate_concurrency: usize,
    /// Longest `POST /v1/fits?wait=true` waits before answering 202 instead. Default 30 s.
    pub wait_timeout: Duration,
    /// Longest `DELETE /v1/fits/{id}` waits for a running fit to stop. Default 2 s.
    pub cancel_wait: Duration,
    /// `Retry-After` of a 503 for a full queue, s. Default 10.
    pub retry_after_s: u64,
    /// Cap on the runs of a grid or Monte Carlo study (422 above). Default 100,000.
    pub max_study_runs: u64,
    /// Cap on the refits of an evidence-uncertainty study (422 above). Default 100.
    pub max_study_refits: u64,
    /// Longest a study runs; it then ends `done` with `stopped: time_limit` and the runs finished
    /// by then. Default 600 s.
    pub max_study_time: Duration,
    /// Cap on an uncertainty run's `uncertainty.time_limit_s`, s (422 above). Default 300.
    pub max_uncertainty_time_s: f64,
    /// Cap on an uncertainty run's `uncertainty.max_evaluations` (422 above). Default 2,000,000.
    pub max_uncertainty_evaluations: u64,
    /// Time a new connection (or a kept-alive one, from the first byte of its next request) has
    /// to deliver a complete request head. Default 10 s.
    pub header_read_timeout: Duration,
    /// Time a kept-alive connection may wait for its next request. Default 30 s.
    pub keep_alive_timeout: Duration,
    /// Time a request body has to arrive, once its head has (408 after). Default 30 s.
    pub body_read_timeout: Duration,
    /// Connections open at once; beyond, a new one gets `503` and is closed. Default 512.
    pub max_connections: usize,
}

impl Limits {
    /// The limits of the connection loop.
    pub fn conn_limits(&self) -> conn::ConnLimits {
        conn::ConnLimits {
            header_read_timeout: self.header_read_timeout,
            keep_alive_timeout: self.keep_alive_timeout,
            max_connections: self.max_connections,
        }
    }
}

/// Apply `crashfit serve`'s connection and thread options to `limits`: the job threads (when
/// given), the header-read, keep-alive and body-read timeouts (flag name and seconds, in that
/// order; each must be positive) and the connection cap (at least 1).
pub fn apply_serve_limits(
    limits: &mut Limits,
    job_threads: Option<usize>,
    timeouts: [(&str, f64); 3],
    max_connections: usize,
) -> Result<(), String> {
    if let Some(n) = job_threads {
        if n == 0 {
            return Err("--job-threads must be at least 1".into());
        }
        limits.job_threads = n;
    }
    let mut parsed = [Duration::ZERO; 3];
    for ((flag, secs), out) in timeouts.into_iter().zip(&mut parsed) {
        *out = Duration::try_from_secs_f64(secs)
            .ok()
            .filter(|d| !d.is_zero())
            .ok_or_else(|| format!("{flag} must be a positive number of seconds"))?;
    }
    [limits.header_read_timeout, limits.keep_alive_timeout, limits.body_read_timeout] = parsed;
    if max_connections == 0 {
        return Err("--max-connections must be at least 1".into());
    }
    limits.max_connections = max_connections;
    Ok(())
}

/// The number of cores (1 when unknown).
pub fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            workers: cores(),
            job_threads: cores(),
            queue_capacity: 16,
            max_body_bytes: 1 << 20,
            max_fit_time_s: 120.0,
            max_fit_evaluations: 1_000_000,
            max_simulation_time_s: 60.0,
            max_response_bytes: 32 << 20,
            simulate_concurrency: 2 * cores(),
            wait_timeout: Duration::from_secs(30),
            cancel_wait: handlers::DEFAULT_CANCEL_WAIT,
            retry_after_s: 10,
            max_study_runs: crate::study::DEFAULT_MAX_RUNS,
            max_study_refits: 100,
            max_study_time: Duration::from_secs(600),
            max_uncertainty_time_s: 300.0,
            max_uncertainty_evaluations: 2_000_000,
            header_read_timeout: conn::ConnLimits::default().header_read_timeout,
            keep_alive_timeout: conn::ConnLimits::default().keep_alive_timeout,
            body_read_timeout: Duration::from_secs(30),
            max_connections: conn::ConnLimits::default().max_connections,
        }
    }
}

/// The default lease of a running job on a shared store.
pub const DEFAULT_LEASE: Duration = Duration::from_secs(30);

/// Everything an [`AppState`] needs.
#[derive(Clone, Debug, PartialEq)]
pub struct Config {
    /// Directory of the job store (created if missing); unused with `database_url`.
    pub data_dir: PathBuf,
    /// Keep the jobs in this PostgreSQL database instead of SQLite in `data_dir` (opened by
    /// [`AppState::connect`]). Its `Debug` never shows the password.
    pub database_url: Option<DatabaseUrl>,
    /// Limits.
    pub limits: Limits,
    /// Bearer token every `/v1` route requires; `None` leaves them open.
    pub token: Option<String>,
    /// The one origin CORS allows (e.g. `https://crashfit.example`); `None` disables CORS.
    pub cors_origin: Option<String>,
    /// Host names answered besides the loopback ones (port ignored). Without a token only these
    /// and loopback names are answered; with a token, when any are given, too.
    pub allowed_hosts: Vec<String>,
    /// How long a running job's lease lasts from its last renewal, on a shared (PostgreSQL)
    /// store: a job whose process dies is re-queued this long after its last renewal, at most.
    /// Default 30 s.
    pub lease: Duration,
    /// Starts a job gets on a shared store before an expired lease ends it `failed` instead of
    /// re-queueing it. Default 3.
    pub max_attempts: u32,
}

impl Config {
    /// Defaults with the store in `data_dir`.
    pub fn new(data_dir: impl Into<PathBuf>) -> Self {
        Self {
            data_dir: data_dir.into(),
            database_url: None,
            limits: Limits::default(),
            token: None,
            cors_origin: None,
            allowed_hosts: Vec::new(),
            lease: DEFAULT_LEASE,
            max_attempts: crate::store::DEFAULT_MAX_ATTEMPTS,
        }
    }
}

/// Why the service could not start or run.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The job store could not be opened.
    #[error("cannot open the job store")]
    Store(#[from] StoreError),
    /// A PostgreSQL store needs a runtime to open: use [`AppState::connect`].
    #[error("a PostgreSQL job store is opened with AppState::connect, inside a tokio runtime")]
    NeedsConnect,
    /// `--cors-origin` is not a valid origin header value.
    #[error("invalid CORS origin {0:?}")]
    CorsOrigin(String),
    /// The address could not be bound.
    #[error("cannot listen on {addr}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// The cause.
        source: std::io::Error,
    },
    /// Serving failed.
    #[error("server error")]
    Io(#[from] std::io::Error),
}

/// The shared state of every handler. Cheap to clone.
#[derive(Clone, Debug)]
pub struct AppState {
    inner: Arc<Inner>,
}

#[derive(Debug)]
struct Inner {
    config: Config,
    cors_origin: Option<HeaderValue>,
    store: Arc<dyn JobStore>,
    jobs: Arc<jobs::Jobs>,
    simulate_permits: Semaphore,
    /// The last store health check: when, and its failure if it failed.
    health: Mutex<Option<(Instant, Option<String>)>>,
}

fn log_interrupted(interrupted: usize) {
    if interrupted > 0 {
        tracing::warn!(interrupted, "jobs left unfinished by a stopped process are marked interrupted");
    }
}

/// How long shutdown waits for cancelled jobs to persist their best so far; jobs still running
/// then are recorded as they stand.
pub const FIT_SHUTDOWN_GRACE: Duration = Duration::from_secs(3);

/// How long `/healthz` reuses a store health check (a flood of probes makes no flood of writes).
const HEALTH_CACHE: Duration = Duration::from_secs(1);
/// How long a store health check may take before it counts as failed.
const HEALTH_TIMEOUT: Duration = Duration::from_secs(2);

impl AppState {
    /// Open the SQLite store in `config.data_dir` (marking fits left unfinished by a previous
    /// process `interrupted`) and prepare the worker pool. Needs no runtime; handlers run on
    /// tokio. A config with a `database_url` is refused: [`AppState::connect`] opens that.
    pub fn open(config: Config) -> Result<Self, ServiceError> {
        if config.database_url.is_some() {
            return Err(ServiceError::NeedsConnect);
        }
        let (store, interrupted) = Store::open(&config.data_dir)?;
        log_interrupted(interrupted);
        Self::with_store(config, Arc::new(store))
    }

    /// Open the store the config names — PostgreSQL at `database_url` when set, else SQLite in
    /// `data_dir` — and prepare the worker pool. Makes this process's worker id and logs it.
    pub async fn connect(config: Config) -> Result<Self, ServiceError> {
        let Some(url) = config.database_url.clone() else {
            return Self::open(config);
        };
        let lease = config.lease.max(Duration::from_millis(100));
        let options = PgOptions {
            lease,
            // Several renewals per lease, so that one slow round trip does not lose it.
            renew_every: Some(lease / 3),
            max_attempts: config.max_attempts,
            pool_size: 8.max(2 * config.limits.workers + 4),
            ..PgOptions::default()
        };
        tracing::info!(worker = %options.worker, database = %url, "opening the PostgreSQL job store");
        let (store, reaped) = PgStore::open(&url, options).await?;
        if reaped > 0 {
            tracing::warn!(reaped, "running jobs whose lease had expired were re-queued (or failed)");
        }
        let state = Self::with_store(config, Arc::new(store))?;
        state.inner.jobs.start();
        Ok(state)
    }

    /// Serve the jobs of an already opened `store` (whose recovery has run); `config`'s
    /// `data_dir` and `database_url` are not looked at.
    pub fn with_store(config: Config, store: Arc<dyn JobStore>) -> Result<Self, ServiceError> {
        let cors_origin = match &config.cors_origin {
            None => None,
            Some(o) => Some(HeaderValue::from_str(o).map_err(|_| ServiceError::CorsOrigin(o.clone()))?),
        };
        let l = &config.limits;
        let limits = l.clone();
        let rebuild: jobs::Rebuild =
            Arc::new(move |kind, document: &str| handlers::prepare(kind, document.as_bytes(), &limits));
        let options = jobs::JobsOptions {
            workers: l.workers,
            queue: l.queue_capacity,
            retry_after_s: l.retry_after_s,
            job_threads: l.job_threads,
            max_attempts: config.max_attempts,
            rebuild,
        };
        tracing::info!(worker = %store.worker(), workers = l.workers, store = %store.location(), "job store open");
        let jobs = Arc::new(jobs::Jobs::new(store.clone(), options));
        let simulate_permits = Semaphore::new(l.simulate_concurrency.max(1));
        telemetry::prometheus();
        let health = Mutex::new(None);
        Ok(Self { inner: Arc::new(Inner { config, cors_origin, store, jobs, simulate_permits, health }) })
    }

    /// Check that the store takes a write and reads it back (at most once per second; later
    /// calls within that reuse the answer). `Err` says what failed.
    pub async fn store_health(&self) -> Result<(), String> {
        if let Some((at, failure)) = self.inner.health.lock().unwrap_or_else(|p| p.into_inner()).clone() {
            if at.elapsed() < HEALTH_CACHE {
                return failure.map_or(Ok(()), Err);
            }
        }
        let store = self.inner.store.clone();
        let check = store.check_health();
        let failure = match tokio::time::timeout(HEALTH_TIMEOUT, check).await {
            Ok(Ok(())) => None,
            Ok(Err(e)) => Some(error::cause_chain(&e)),
            Err(_) => Some(format!("the store did not answer within {HEALTH_TIMEOUT:?}")),
        };
        if let Some(f) = &failure {
            tracing::error!(error = %f, "the job store failed its health check");
        }
        *self.inner.health.lock().unwrap_or_else(|p| p.into_inner()) = Some((Instant::now(), failure.clone()));
        failure.map_or(Ok(()), Err)
    }

    /// The limits in force.
    pub fn limits(&self) -> &Limits {
        &self.inner.config.limits
    }

    /// The job store.
    pub fn store(&self) -> &Arc<dyn JobStore> {
        &self.inner.store
    }

    /// Cancelled when shutdown begins.
    pub fn shutdown_token(&self) -> CancellationToken {
        self.inner.jobs.shutdown_token().clone()
    }

    /// Begin shutdown: refuse new fits, cancel queued and running fits (each persists its best so
    /// far, as `interrupted`), end SSE streams, and wait up to [`FIT_SHUTDOWN_GRACE`] for the fits.
    pub async fn shutdown(&self) {
        self.inner.simulate_permits.close();
        self.inner.jobs.shutdown(FIT_SHUTDOWN_GRACE).await;
    }
}

#[derive(OpenApi)]
#[openapi(
    info(
        title = "crashfit",
        description = "Traffic-collision reconstruction: simulate a case (impulse-momentum collision and \
post-impact run-outs), fit it to scene evidence, run sensitivity studies, or evaluate the paper's \
drag-factor and segment-speed equations. JSON uses SI units with the unit in every key \
(`_m`, `_kg`, `_s`, `_mps`, `_j`) and angles in degrees (`_deg`, `_dps`). Errors are RFC 9457 \
`application/problem+json`.",
        license(name = "MIT OR Apache-2.0")
    ),
    tags(
        (name = "simulate", description = "Synchronous simulation of a case"),
        (name = "fits", description = "Fits as persisted jobs: create, follow, cancel, list"),
        (name = "studies", description = "Sensitivity studies as persisted jobs: create, follow, cancel, list, CSV, plot"),
        (name = "uncertainties", description = "Calibrated posteriors over a fit as persisted jobs: create, follow, cancel, list, CSV, plot"),
        (name = "analysis", description = "The paper's drag-factor and segment-speed equations (synchronous)"),
        (name = "fixtures", description = "Example cases shipped with the server (the web page offers them)"),
        (name = "limits", description = "Valid ranges and defaults of a case's values (the web page's sliders)"),
        (name = "operations", description = "Health and metrics (never need the token)")
    ),
    modifiers(&BearerScheme),
    paths(studies::study_csv, uncertainties::uncertainty_csv),
    components(schemas(Problem, crate::validate::FieldProblem, crate::store::JobStatus))
)]
struct ApiDoc;

struct BearerScheme;

impl utoipa::Modify for BearerScheme {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "bearer",
            SecurityScheme::Http(
                HttpBuilder::new()
                    .scheme(HttpAuthScheme::Bearer)
                    .description(Some("Required on /v1 routes when the server runs with --token / CRASHFIT_TOKEN"))
                    .build(),
            ),
        );
    }
}

/// The documented routes, with the bearer check on `/v1` when `token` is set.
fn routes(token: Option<Arc<str>>) -> (Router<AppState>, utoipa::openapi::OpenApi) {
    let mut v1 = OpenApiRouter::new()
        .routes(routes!(handlers::simulate))
        .routes(routes!(handlers::create_fit, handlers::list_fits))
        .routes(routes!(handlers::get_fit, handlers::cancel_fit))
        .routes(routes!(handlers::fit_events))
        .routes(routes!(handlers::fit_case))
        .routes(routes!(studies::create_study, studies::list_studies))
        .routes(routes!(studies::get_study, studies::cancel_study))
        .routes(routes!(studies::study_events))
        .routes(routes!(studies::study_document))
        .routes(routes!(studies::study_plot))
        .routes(routes!(uncertainties::create_uncertainty, uncertainties::list_uncertainties))
        .routes(routes!(uncertainties::get_uncertainty, uncertainties::cancel_uncertainty))
        .routes(routes!(uncertainties::uncertainty_events))
        .routes(routes!(uncertainties::uncertainty_case))
        .routes(routes!(uncertainties::uncertainty_plot))
        .routes(routes!(analysis::drag_factor))
        .routes(routes!(analysis::segment_speeds))
        .routes(routes!(web::list_fixtures))
        .routes(routes!(web::get_fixture))
        .routes(routes!(limits::get_limits));
    if let Some(token) = token {
        v1 = v1.route_layer(axum::middleware::from_fn(move |req: Request, next: Next| {
            let token = token.clone();
            async move { require_token(&token, req, next).await }
        }));
    }
    let ops = OpenApiRouter::new().routes(routes!(handlers::healthz)).routes(routes!(handlers::metrics));
    OpenApiRouter::with_openapi(ApiDoc::openapi()).merge(v1).merge(ops).split_for_parts()
}

async fn require_token(token: &str, req: Request, next: Next) -> Response {
    let given = req
        .headers()
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer ").or_else(|| v.strip_prefix("bearer ")));
    match given {
        Some(given) if constant_time_eq(given.as_bytes(), token.as_bytes()) => next.run(req).await,
        _ => ApiError::Unauthorized.into_response(),
    }
}

/// Compare without an early exit, so the time taken says nothing about where a guess went wrong.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The OpenAPI document of a server with `limits`: the routes' generated document with the
/// validation's contract written in ([`contract::tighten`]).
fn contract_document(api: &utoipa::openapi::OpenApi, limits: &Limits) -> serde_json::Value {
    let mut doc = serde_json::to_value(api).unwrap_or_default();
    for target in contract::tighten(&mut doc, limits) {
        tracing::warn!(target, "the OpenAPI contract names a field the document does not have");
    }
    doc
}

/// The OpenAPI document of a server with the default limits (`crashfit openapi`).
pub fn openapi() -> serde_json::Value {
    contract_document(&routes(None).1, &Limits::default())
}

/// The OpenAPI document as committed in `api/openapi.json` (pretty JSON, trailing newline).
pub fn openapi_json() -> String {
    let mut text = serde_json::to_string_pretty(&openapi()).expect("the OpenAPI document serialises");
    text.push('\n');
    text
}

/// The Scalar API reference, bundled: `/docs` works without network access.
const SCALAR_JS_GZ: &[u8] = include_bytes!("assets/scalar-standalone.js.gz");

const DOCS_HTML: &str = r#"<!doctype html>
<html>
<head>
  <title>crashfit API</title>
  <meta charset="utf-8"/>
  <meta name="viewport" content="width=device-width, initial-scale=1"/>
</head>
<body>
<div id="app"></div>
<script src="/docs/scalar.js"></script>
<script>
  Scalar.createApiReference('#app', { content: $spec, withDefaultFonts: false, hideClientButton: true })
</script>
</body>
</html>
"#;

/// The Scalar script inflated, for clients that do not accept gzip (done once, on first need).
fn scalar_js_identity() -> Result<&'static [u8], ApiError> {
    static INFLATED: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    if let Some(js) = INFLATED.get() {
        return Ok(js);
    }
    let mut js = Vec::with_capacity(4 * SCALAR_JS_GZ.len());
    std::io::Read::read_to_end(&mut flate2::read::GzDecoder::new(SCALAR_JS_GZ), &mut js).map_err(ApiError::internal)?;
    Ok(INFLATED.get_or_init(|| js))
}

/// True when `Accept-Encoding` allows gzip: listed as `gzip` (or `x-gzip`), or covered by `*`,
/// with a non-zero quality (RFC 9110 §12.5.3).
fn accepts_gzip(headers: &axum::http::HeaderMap) -> bool {
    let mut gzip = None;
    let mut any = None;
    for value in headers.get_all(header::ACCEPT_ENCODING) {
        for item in value.to_str().unwrap_or("").split(',') {
            let mut parts = item.split(';').map(str::trim);
            let coding = parts.next().unwrap_or("");
            let q = parts
                .filter_map(|p| p.strip_prefix("q=").or_else(|| p.strip_prefix("Q=")))
                .find_map(|q| q.parse::<f64>().ok())
                .unwrap_or(1.0);
            if coding.eq_ignore_ascii_case("gzip") || coding.eq_ignore_ascii_case("x-gzip") {
                gzip = Some(q > 0.0);
            } else if coding == "*" {
                any = Some(q > 0.0);
            }
        }
    }
    gzip.or(any).unwrap_or(false)
}

async fn scalar_js(headers: axum::http::HeaderMap) -> Result<Response, ApiError> {
    let common = [
        (header::CONTENT_TYPE, HeaderValue::from_static("text/javascript; charset=utf-8")),
        (header::CACHE_CONTROL, HeaderValue::from_static("public, max-age=86400")),
        (header::VARY, HeaderValue::from_static("accept-encoding")),
    ];
    Ok(if accepts_gzip(&headers) {
        (common, [(header::CONTENT_ENCODING, HeaderValue::from_static("gzip"))], SCALAR_JS_GZ).into_response()
    } else {
        (common, scalar_js_identity()?).into_response()
    })
}

/// Answer 405 for a documented path that does not document the method (`Allow` lists the
/// documented ones, so `DELETE /v1/studies/{id}.csv` is refused though `/v1/studies/{id}` takes
/// it), and give every other 405 a problem body.
async fn documented_methods_only(methods: &contract::MethodTable, req: Request, next: Next) -> Response {
    let method = req.method().to_string();
    if let Some(allow) = methods.refusal(&method, req.uri().path()) {
        return ApiError::MethodNotAllowed { method, allow }.into_response();
    }
    let res = next.run(req).await;
    if res.status() != StatusCode::METHOD_NOT_ALLOWED || res.headers().contains_key(header::CONTENT_TYPE) {
        return res;
    }
    let allow = res.headers().get(header::ALLOW).and_then(|v| v.to_str().ok()).unwrap_or("").to_string();
    ApiError::MethodNotAllowed { method, allow }.into_response()
}

async fn not_found() -> ApiError {
    ApiError::NotFound("no such route".into())
}

/// The service's router: every route, with request ids, tracing, metrics, the cross-site guard,
/// the body limit and, when configured, CORS and the bearer check.
pub fn app(state: AppState) -> Router {
    state.inner.jobs.start();
    let config = &state.inner.config;
    let guard_config =
        Arc::new(guard::GuardConfig::new(config.token.is_some(), &config.allowed_hosts, config.cors_origin.as_deref()));
    let token = state.inner.config.token.as_deref().map(Arc::from);
    let (router, api) = routes(token);
    let api = contract_document(&api, state.limits());
    let methods = Arc::new(contract::MethodTable::of(&api));
    let api_json: Arc<str> = Arc::from(serde_json::to_string_pretty(&api).unwrap_or_else(|_| "{}".into()));
    let docs: Router<AppState> = Scalar::with_url("/docs", api).custom_html(DOCS_HTML).into();
    let mut router = router
        .route(
            "/openapi.json",
            get(move || {
                let json = api_json.clone();
                async move { ([(header::CONTENT_TYPE, "application/json")], json.to_string()) }
            }),
        )
        .route("/docs/scalar.js", get(scalar_js))
        .merge(docs)
        .merge(web::page_routes())
        .fallback(not_found)
        .layer(axum::middleware::from_fn(move |req: Request, next: Next| {
            let methods = methods.clone();
            async move { documented_methods_only(&methods, req, next).await }
        }))
        .layer(DefaultBodyLimit::max(state.limits().max_body_bytes))
        .layer(axum::middleware::from_fn(telemetry::track));
    if let Some(origin) = &state.inner.cors_origin {
        router = router.layer(
            CorsLayer::new()
                .allow_origin(origin.clone())
                .allow_methods([Method::GET, Method::POST, Method::DELETE])
                .allow_headers([header::AUTHORIZATION, header::CONTENT_TYPE])
                .expose_headers([header::LOCATION, header::RETRY_AFTER, HeaderName::from_static("x-request-id")])
                .max_age(Duration::from_secs(600)),
        );
    }
    router
        .layer(axum::middleware::from_fn_with_state(guard_config, guard::guard))
        .layer(PropagateRequestIdLayer::x_request_id())
        .layer(
            TraceLayer::new_for_http()
                .make_span_with(|req: &Request| {
                    let id = req.headers().get("x-request-id").and_then(|v| v.to_str().ok()).unwrap_or("");
                    tracing::info_span!("request", method = %req.method(), path = %req.uri().path(), request_id = %id)
                })
                .on_response(DefaultOnResponse::new().level(tracing::Level::INFO))
                // Every answer is logged above with its status; a 5xx is no more an error of the
                // server than a full queue (503) is, and a real fault is logged at ERROR with its
                // cause where it happens.
                .on_failure(()),
        )
        .layer(SetRequestIdLayer::x_request_id(MakeRequestUuid))
        .with_state(state)
}

/// Serve `state` on `listener` until `signal` resolves, then shut down gracefully: stop
/// accepting, cancel jobs (each stores its best so far; one still running after
/// [`FIT_SHUTDOWN_GRACE`] is recorded as it stands), end SSE streams with `done`, and return
/// within about 5 s whatever the clients do.
pub async fn serve_until(
    listener: tokio::net::TcpListener,
    state: AppState,
    signal: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServiceError> {
    let limits = state.limits().conn_limits();
    let server = conn::serve(listener, app(state.clone()), limits, state.shutdown_token());
    let server = tokio::spawn(server);
    signal.await;
    tracing::info!("shutting down");
    state.shutdown().await;
    // Fits have persisted; SSE streams close once they have sent `done`. Connections that still
    // linger after this are dropped.
    match tokio::time::timeout(Duration::from_millis(1500), server).await {
        Ok(Ok(result)) => result?,
        Ok(Err(e)) => tracing::error!(error = %e, "server task failed"),
        Err(_) => tracing::warn!("connections still open after the grace period; closing them"),
    }
    tracing::info!("stopped");
    Ok(())
}

/// SIGTERM or SIGINT (Ctrl-C).
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
}

/// `crashfit serve`: open the store, listen on `addr` and serve until SIGTERM or SIGINT. Builds
/// its own multi-threaded runtime.
pub fn run(addr: SocketAddr, config: Config) -> Result<(), ServiceError> {
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    let result = runtime.block_on(async move {
        let state = AppState::connect(config).await?;
        let listener =
            tokio::net::TcpListener::bind(addr).await.map_err(|source| ServiceError::Bind { addr, source })?;
        let local = listener.local_addr()?;
        tracing::info!(
            addr = %local,
            store = %state.store().location(),
            worker = %state.store().worker(),
            workers = state.limits().workers,
            "listening"
        );
        if state.inner.config.token.is_none() && !guard::is_loopback_addr(local.ip()) {
            tracing::warn!(
                addr = %local,
                "listening on a non-loopback address without a token: anyone who can reach it may submit and \
                 cancel jobs; set --token (CRASHFIT_TOKEN). Until then only Host headers naming a loopback \
                 address or an --allowed-host are answered"
            );
        }
        let upkeep = state.shutdown_token();
        tokio::spawn(async move {
            // Histograms and counters are aggregated lazily; keep them bounded between scrapes.
            let mut tick = tokio::time::interval(Duration::from_secs(5));
            loop {
                tokio::select! {
                    _ = tick.tick() => if let Some(h) = telemetry::prometheus() { h.run_upkeep() },
                    _ = upkeep.cancelled() => break,
                }
            }
        });
        serve_until(listener, state, shutdown_signal()).await
    });
    // Blocking threads of fits that ignored the grace period must not hold the exit.
    runtime.shutdown_timeout(Duration::from_millis(200));
    result
}

/// `crashfit worker`: open the (shared) store and run its queued jobs on `config.limits.workers`
/// workers, with no HTTP listener, until SIGTERM or SIGINT; then stop claiming, let running jobs
/// store what they have, and exit.
pub fn run_worker(config: Config) -> Result<(), ServiceError> {
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    let result = runtime.block_on(async move {
        let state = AppState::connect(config).await?;
        tracing::info!(
            worker = %state.store().worker(),
            workers = state.limits().workers,
            store = %state.store().location(),
            "worker ready"
        );
        shutdown_signal().await;
        tracing::info!("shutting down");
        state.shutdown().await;
        tracing::info!("stopped");
        Ok(())
    });
    runtime.shutdown_timeout(Duration::from_millis(200));
    result
}

/// `crashfit healthcheck`: `GET /healthz` on `addr` over plain HTTP/1.1; Ok when it answers 200.
/// For container health checks, where no HTTP client is installed.
pub fn healthcheck(addr: SocketAddr, timeout: Duration) -> Result<(), String> {
    use std::io::{Read, Write};
    let mut stream =
        std::net::TcpStream::connect_timeout(&addr, timeout).map_err(|e| format!("connect {addr}: {e}"))?;
    stream.set_read_timeout(Some(timeout)).map_err(|e| e.to_string())?;
    stream.set_write_timeout(Some(timeout)).map_err(|e| e.to_string())?;
    write!(stream, "GET /healthz HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").map_err(|e| e.to_string())?;
    let mut head = [0u8; 64];
    let n = stream.read(&mut head).map_err(|e| format!("read: {e}"))?;
    let line = String::from_utf8_lossy(&head[..n]);
    let status = line.split_whitespace().nth(1).unwrap_or("");
    if status == "200" {
        Ok(())
    } else {
        Err(format!("/healthz answered {:?}", line.lines().next().unwrap_or("")))
    }
}
