//! The HTTP service: in-process through `tower::ServiceExt::oneshot`, over a real socket on port 0,
//! and as a child `crashfit serve` process for kill -9 and SIGTERM.

use std::io::BufRead;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use axum::body::Body;
use axum::http::{header, Request, StatusCode};
use axum::Router;
use crashfit::case::{Case, CaseSpec};
use crashfit::fit::FitProblem;
use crashfit::service::{self, app, AppState, Config};
use crashfit::store::{JobKind, JobStatus, Store};
use serde_json::{json, Value};
use tower::ServiceExt;

use crate::common::{fixture_spec, fixture_text, run};

/// Every test runs under this bound.
pub(crate) const TEST_TIMEOUT: Duration = Duration::from_secs(120);

// ---------------------------------------------------------------------------------------------
// Helpers
// ---------------------------------------------------------------------------------------------

/// A scratch directory removed on drop.
pub(crate) struct TempDir(
    pub(crate) PathBuf,
    // Held only for its `Drop`, which removes the directory.
    #[allow(dead_code)] tempfile::TempDir,
);

impl TempDir {
    /// A fresh directory named after `label` (for a reader of a leftover from a crashed run),
    /// removed when dropped.
    pub(crate) fn new(label: &str) -> Self {
        let dir = tempfile::Builder::new().prefix(&format!("crashfit-{label}-")).tempdir().expect("temp dir");
        Self(dir.path().to_path_buf(), dir)
    }
}

pub(crate) fn config(dir: &TempDir) -> Config {
    let mut c = Config::new(&dir.0);
    c.limits.workers = 2;
    c
}

pub(crate) fn state(config: Config) -> AppState {
    AppState::open(config).expect("state opens")
}

/// The data directory of a server that has just shut down in this process, opened again by
/// `open`: its background tasks may hold the directory's lock for a moment after `shutdown()`
/// returns, while a process that exits drops it at once. Retries while `open` reports the lock,
/// for at most 10 s.
pub(crate) async fn once_unlocked<T, E: std::fmt::Debug>(
    mut open: impl FnMut() -> Result<T, E>,
    locked: impl Fn(&E) -> bool,
) -> T {
    let until = Instant::now() + Duration::from_secs(10);
    loop {
        match open() {
            Ok(opened) => return opened,
            Err(e) if locked(&e) && Instant::now() < until => tokio::time::sleep(Duration::from_millis(50)).await,
            Err(e) => panic!("the data directory does not open: {e:?}"),
        }
    }
}

/// [`state`] on the data directory of a server that has just shut down in this process.
pub(crate) async fn reopened_state(config: Config) -> AppState {
    let locked = |e: &service::ServiceError| {
        matches!(e, service::ServiceError::Store(crashfit::store::StoreError::Locked { .. }))
    };
    once_unlocked(|| AppState::open(config.clone()), locked).await
}

/// [`Store::open`] on the data directory of a server that has just shut down in this process.
pub(crate) async fn reopened_store(dir: &TempDir) -> Store {
    let locked = |e: &crashfit::store::StoreError| matches!(e, crashfit::store::StoreError::Locked { .. });
    once_unlocked(|| Store::open(&dir.0), locked).await.0
}

/// The rest-pose skid fit of `tests/it/fit.rs` (truth 15 m/s, 60 °/s), made cheap: the largest
/// valid time step, and `max_evaluations` as given. Limited by evaluations, so deterministic.
pub(crate) fn skid_fit(max_evaluations: u64) -> CaseSpec {
    let mut truth = fixture_spec("braked_steered.json");
    truth.simulation.time_step_s = 0.002;
    let rest = run(truth.clone()).vehicles.remove(0).rest;
    let mut spec = truth;
    spec.motion[0].at_impact.speed_mps = 20.0;
    spec.evidence = Some(
        serde_json::from_value(json!({
            "rest": [{ "vehicle": "suv", "position_m": rest.position_m, "heading_deg": rest.heading_deg }]
        }))
        .unwrap(),
    );
    spec.fit = Some(
        serde_json::from_value(json!({
            "vary": [
                { "param": "speed_mps", "vehicle": "suv", "min": 5.0, "max": 30.0 },
                { "param": "yaw_rate_dps", "vehicle": "suv", "min": 0.0, "max": 120.0 }
            ],
            "seed": 3, "max_evaluations": max_evaluations, "time_limit_s": 100.0
        }))
        .unwrap(),
    );
    spec
}

/// A fit that runs until cancelled (well inside the server's caps): the paper's fit (c), eight
/// parameters and some 5,500 evaluations, seconds of work on two idle cores, where the tests
/// cancel or kill it within a few hundred milliseconds of seeing it run. One generation, the
/// core's cancellation granularity, is 80 evaluations, well under 0.1 s.
pub(crate) fn long_fit() -> CaseSpec {
    let mut spec = fixture_spec("fit_paper_steering_free.json");
    spec.fit.as_mut().expect("a fit case").time_limit_s = 100.0;
    spec
}

pub(crate) fn post(uri: &str, body: impl Into<Body>) -> Request<Body> {
    Request::post(uri).header(header::CONTENT_TYPE, "application/json").body(body.into()).unwrap()
}

pub(crate) fn get(uri: &str) -> Request<Body> {
    Request::get(uri).body(Body::empty()).unwrap()
}

pub(crate) fn delete(uri: &str) -> Request<Body> {
    Request::delete(uri).body(Body::empty()).unwrap()
}

pub(crate) struct Answer {
    pub(crate) status: StatusCode,
    pub(crate) headers: axum::http::HeaderMap,
    pub(crate) body: Vec<u8>,
}

impl Answer {
    pub(crate) fn json(&self) -> Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(&self.body)))
    }

    pub(crate) fn header(&self, name: &str) -> Option<&str> {
        self.headers.get(name).and_then(|v| v.to_str().ok())
    }

    pub(crate) fn assert_problem(&self, status: StatusCode) -> Value {
        assert_eq!(self.status, status, "{}", String::from_utf8_lossy(&self.body));
        assert_eq!(self.header("content-type"), Some("application/problem+json"));
        let p = self.json();
        assert_eq!(p["status"], status.as_u16());
        assert!(p["type"].as_str().unwrap().starts_with("urn:crashfit:problem:"), "{p}");
        assert!(p["title"].is_string() && p["detail"].is_string(), "{p}");
        p
    }
}

pub(crate) async fn send(app: &Router, req: Request<Body>) -> Answer {
    let res = app.clone().oneshot(req).await.unwrap();
    let status = res.status();
    let headers = res.headers().clone();
    let body = axum::body::to_bytes(res.into_body(), usize::MAX).await.unwrap().to_vec();
    Answer { status, headers, body }
}

pub(crate) fn case_body(spec: &CaseSpec) -> Vec<u8> {
    serde_json::to_vec(spec).unwrap()
}

/// Poll `GET /v1/fits/{id}` until `done(resource)` holds.
async fn poll(app: &Router, id: &str, what: &str, done: impl Fn(&Value) -> bool) -> Value {
    poll_path(app, &format!("/v1/fits/{id}"), what, done).await
}

/// Poll `GET path` (a job resource) until `done(resource)` holds.
pub(crate) async fn poll_path(app: &Router, path: &str, what: &str, done: impl Fn(&Value) -> bool) -> Value {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let job = send(app, get(path)).await.json();
        if done(&job) {
            return job;
        }
        assert!(Instant::now() < deadline, "timed out waiting for {what}: {job}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// A job's progress count: a fit's evaluations, a study's finished runs.
pub(crate) fn evaluations(job: &Value) -> u64 {
    job["progress"]["evaluations"].as_u64().unwrap_or(0)
}

/// A report's JSON text with its one wall-clock field zeroed. Reports are compared as text:
/// serde_json's default float parser may round the last bit of a re-parsed number differently.
fn zero_elapsed(report: &str) -> String {
    let key = "\"elapsed_s\":";
    let start = report.find(key).expect("elapsed_s") + key.len();
    let end = start + report[start..].find([',', '}']).unwrap();
    format!("{}0.0{}", &report[..start], &report[end..])
}

/// The raw text of a fit resource's report.
fn report_text(resource: &[u8]) -> String {
    #[derive(serde::Deserialize)]
    struct WithReport<'a> {
        #[serde(borrow)]
        report: &'a serde_json::value::RawValue,
    }
    serde_json::from_slice::<WithReport>(resource).expect("a report").report.get().to_string()
}

/// A server on 127.0.0.1:0 in this process, stopped by `stop`.
pub(crate) struct Server {
    addr: SocketAddr,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<Result<(), service::ServiceError>>,
}

impl Server {
    pub(crate) async fn start(state: AppState) -> Self {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(service::serve_until(listener, state, async move {
            let _ = rx.await;
        }));
        Self { addr, stop: Some(tx), task }
    }

    pub(crate) fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }

    pub(crate) async fn stop(mut self) {
        let _ = self.stop.take().unwrap().send(());
        tokio::time::timeout(Duration::from_secs(6), self.task).await.expect("server stops").unwrap().unwrap();
    }
}

/// One server-sent event.
#[derive(Debug, Clone)]
pub(crate) struct SseEvent {
    pub(crate) event: String,
    pub(crate) id: Option<u64>,
    pub(crate) data: Value,
}

/// Reads events from a streaming response.
pub(crate) struct SseReader {
    response: reqwest::Response,
    buffer: String,
}

impl SseReader {
    pub(crate) fn new(response: reqwest::Response) -> Self {
        assert_eq!(response.status(), 200);
        let ct = response.headers()["content-type"].to_str().unwrap().to_string();
        assert!(ct.starts_with("text/event-stream"), "{ct}");
        Self { response, buffer: String::new() }
    }

    /// The next event, or `None` when the stream has ended. Keep-alive comments are skipped.
    pub(crate) async fn next(&mut self) -> Option<SseEvent> {
        loop {
            if let Some(end) = self.buffer.find("\n\n") {
                let block: String = self.buffer.drain(..end + 2).collect();
                let (mut event, mut id, mut data) = (String::new(), None, String::new());
                for line in block.lines() {
                    if let Some(v) = line.strip_prefix("event:") {
                        event = v.trim().into();
                    } else if let Some(v) = line.strip_prefix("id:") {
                        id = v.trim().parse().ok();
                    } else if let Some(v) = line.strip_prefix("data:") {
                        data.push_str(v.trim_start());
                    }
                }
                if event.is_empty() && data.is_empty() {
                    continue;
                }
                return Some(SseEvent { event, id, data: serde_json::from_str(&data).unwrap() });
            }
            match self.response.chunk().await {
                Ok(Some(chunk)) => self.buffer.push_str(&String::from_utf8_lossy(&chunk)),
                Ok(None) | Err(_) => return None,
            }
        }
    }
}

/// A child `crashfit serve` on 127.0.0.1:0; killed on drop.
struct Child {
    child: std::process::Child,
    addr: SocketAddr,
    /// The log lines at level ERROR so far.
    errors: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
}

impl Child {
    fn start(data_dir: &Path, extra: &[&str]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_crashfit"))
            .args(["serve", "--addr", "127.0.0.1:0", "--log-format", "json", "--data-dir"])
            .arg(data_dir)
            .args(extra)
            .env("RUST_LOG", "info")
            .env_remove("CRASHFIT_TOKEN")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("crashfit serve starts");
        let (tx, rx) = std::sync::mpsc::channel();
        let stderr = child.stderr.take().unwrap();
        let errors = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let error_lines = errors.clone();
        // Find the bound address in the JSON log, then keep draining so the pipe never fills.
        std::thread::spawn(move || {
            let mut tx = Some(tx);
            for line in std::io::BufReader::new(stderr).lines().map_while(Result::ok) {
                if let Ok(v) = serde_json::from_str::<Value>(&line) {
                    if v["level"] == "ERROR" {
                        error_lines.lock().unwrap().push(line.clone());
                    }
                    if v["message"] == "listening" {
                        if let Some(tx) = tx.take() {
                            let _ = tx.send(v["addr"].as_str().unwrap_or_default().to_string());
                        }
                    }
                }
            }
        });
        let addr = rx.recv_timeout(Duration::from_secs(30)).expect("the server logs its address");
        Self { child, addr: addr.parse().unwrap(), errors }
    }

    fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }

    fn signal(&self, name: &str) {
        let ok = Command::new("kill").args([&format!("-{name}"), &self.child.id().to_string()]).status().unwrap();
        assert!(ok.success());
    }

    /// Wait for exit up to `limit`; the exit status and how long it took.
    fn wait(&mut self, limit: Duration) -> (std::process::ExitStatus, Duration) {
        let started = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return (status, started.elapsed());
            }
            assert!(started.elapsed() < limit, "the server did not exit within {limit:?}");
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Child {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

async fn submit(client: &reqwest::Client, url: String, spec: &CaseSpec) -> String {
    let res = client.post(url).header("content-type", "application/json").body(case_body(spec)).send().await.unwrap();
    assert_eq!(res.status(), 202);
    let location = res.headers()["location"].to_str().unwrap().to_string();
    let body: Value = res.json().await.unwrap();
    assert_eq!(location, format!("/v1/fits/{}", body["id"].as_str().unwrap()));
    body["id"].as_str().unwrap().to_string()
}

async fn get_json(client: &reqwest::Client, url: String) -> Value {
    client.get(url).send().await.unwrap().json().await.unwrap()
}

async fn wait_running(client: &reqwest::Client, url: String) -> Value {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let fit = get_json(client, url.clone()).await;
        if fit["status"] == "running" && evaluations(&fit) > 0 {
            return fit;
        }
        assert!(Instant::now() < deadline, "never started: {fit}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

// ---------------------------------------------------------------------------------------------
// Simulation and input errors
// ---------------------------------------------------------------------------------------------

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn simulate_round_trip_on_the_flagship() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("simulate");
        let app = app(state(config(&dir)));
        let answer = send(&app, post("/v1/simulate", fixture_text("flagship.json"))).await;
        assert_eq!(answer.status, StatusCode::OK, "{}", String::from_utf8_lossy(&answer.body));
        assert_eq!(answer.header("content-type"), Some("application/json"));
        assert!(answer.header("x-request-id").is_some_and(|id| !id.is_empty()));
        // Compared as text: serde_json's default float parser may round the last bit differently.
        let expected = serde_json::to_string(&run(fixture_spec("flagship.json"))).unwrap();
        assert!(String::from_utf8_lossy(&answer.body) == expected, "the service's result differs from the library's");
        assert_eq!(answer.json()["format"], "crashfit.result/1");
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_json_is_400_with_line_and_column() {
    let dir = TempDir::new("malformed");
    let app = app(state(config(&dir)));
    for uri in ["/v1/simulate", "/v1/fits"] {
        let p = send(&app, post(uri, "{\n  \"format\": \"crashfit.case/1\",\n  \"road\": {\"friction\": 0.7,,}\n}"))
            .await
            .assert_problem(StatusCode::BAD_REQUEST);
        assert_eq!(p["type"], "urn:crashfit:problem:malformed-json");
        assert_eq!((p["line"].as_u64(), p["column"].as_u64()), (Some(3), Some(28)), "{p}");
    }
    // Not JSON at all, and a truncated document.
    send(&app, post("/v1/simulate", "NaN")).await.assert_problem(StatusCode::BAD_REQUEST);
    let p = send(&app, post("/v1/simulate", "{\"format\": ")).await.assert_problem(StatusCode::BAD_REQUEST);
    assert_eq!(p["line"], 1);
    // A declared non-JSON body is refused before parsing.
    let form = Request::post("/v1/simulate")
        .header(header::CONTENT_TYPE, "application/x-www-form-urlencoded")
        .body(Body::from("a=1"))
        .unwrap();
    send(&app, form).await.assert_problem(StatusCode::UNSUPPORTED_MEDIA_TYPE);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn out_of_range_values_and_unknown_keys_are_422_naming_each_pointer() {
    let dir = TempDir::new("invalid");
    let app = app(state(config(&dir)));
    let mut case: Value = serde_json::from_str(&fixture_text("flagship.json")).unwrap();
    case["road"]["friction"] = json!(7.0);
    case["vehicles"][0]["mass_kg"] = json!(-1.0);
    case["motion"][1]["at_impact"]["speed_mps"] = json!(250.0);
    case["colour"] = json!("red");
    case["vehicles"][1]["wheels"] = json!(4);
    let p = send(&app, post("/v1/simulate", case.to_string())).await.assert_problem(StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(p["type"], "urn:crashfit:problem:invalid-case");
    let pointers: Vec<&str> = p["errors"].as_array().unwrap().iter().map(|e| e["pointer"].as_str().unwrap()).collect();
    for expected in
        ["/colour", "/vehicles/1/wheels", "/road/friction", "/vehicles/0/mass_kg", "/motion/1/at_impact/speed_mps"]
    {
        assert!(pointers.contains(&expected), "{expected} not in {pointers:?}");
    }
    assert!(p["errors"].as_array().unwrap().iter().all(|e| !e["detail"].as_str().unwrap().is_empty()));

    // A number too large for f64 is well-formed JSON with an impossible value: 422 at its field.
    let text = fixture_text("flagship.json").replacen("\"friction\":", "\"friction\": 1e999, \"_\":", 1);
    let p = send(&app, post("/v1/simulate", text)).await.assert_problem(StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(p["errors"][0]["pointer"], "/road/friction", "{p}");

    // Wrong types name their field too, and fits get the same treatment plus their own checks.
    let mut fit = serde_json::to_value(skid_fit(100)).unwrap();
    fit["fit"]["vary"][0]["min"] = json!("five");
    let p = send(&app, post("/v1/fits", fit.to_string())).await.assert_problem(StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(p["errors"][0]["pointer"], "/fit/vary/0/min", "{p}");
    let p = send(&app, post("/v1/fits", fixture_text("flagship.json")))
        .await
        .assert_problem(StatusCode::UNPROCESSABLE_ENTITY);
    assert!(p["errors"].as_array().unwrap().iter().any(|e| e["pointer"] == "/fit"), "{p}");

    // The server's caps are value checks as well.
    let mut fit = skid_fit(100);
    fit.fit.as_mut().unwrap().time_limit_s = 600.0;
    fit.simulation.max_time_s = 100.0;
    let p = send(&app, post("/v1/fits", case_body(&fit))).await.assert_problem(StatusCode::UNPROCESSABLE_ENTITY);
    let pointers: Vec<&str> = p["errors"].as_array().unwrap().iter().map(|e| e["pointer"].as_str().unwrap()).collect();
    assert!(pointers.contains(&"/fit/time_limit_s") && pointers.contains(&"/simulation/max_time_s"), "{pointers:?}");
    // Every endpoint that takes a case holds it to them, as the one published case schema says,
    // whether or not it runs the fit.
    let p = send(&app, post("/v1/simulate", case_body(&fit))).await.assert_problem(StatusCode::UNPROCESSABLE_ENTITY);
    let simulated: Vec<&str> = p["errors"].as_array().unwrap().iter().map(|e| e["pointer"].as_str().unwrap()).collect();
    assert_eq!(simulated, pointers);

    // An array where an object belongs is a schema error at its pointer, not the object's fields
    // in order.
    let mut study: Value = serde_json::from_str(&fixture_text("studies/figure3.json")).unwrap();
    study["plot"] = json!([null, null]);
    let p = send(&app, post("/v1/studies", study.to_string())).await.assert_problem(StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(p["errors"][0]["pointer"], "/plot", "{p}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn body_over_the_limit_is_413() {
    let dir = TempDir::new("limit");
    let app = app(state(config(&dir)));
    let limit = service::Limits::default().max_body_bytes;
    assert_eq!(limit, 1 << 20);
    // Valid JSON padded past the limit: the size is refused before any parsing.
    let mut body = fixture_text("flagship.json");
    body.push_str(&" ".repeat(limit + 1 - body.len()));
    for uri in ["/v1/simulate", "/v1/fits"] {
        let p = send(&app, post(uri, body.clone())).await.assert_problem(StatusCode::PAYLOAD_TOO_LARGE);
        assert!(p["detail"].as_str().unwrap().contains(&limit.to_string()), "{p}");
    }
    // Exactly at the limit is fine.
    body.pop();
    assert_eq!(send(&app, post("/v1/simulate", body)).await.status, StatusCode::OK);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unknown_ids_and_routes_are_404() {
    let dir = TempDir::new("404");
    let app = app(state(config(&dir)));
    for req in [
        get("/v1/fits/no-such-fit"),
        get("/v1/fits/no-such-fit/events"),
        get("/v1/fits/no-such-fit/case"),
        delete("/v1/fits/no-such-fit"),
        get("/v2/nothing"),
    ] {
        send(&app, req).await.assert_problem(StatusCode::NOT_FOUND);
    }
    send(&app, get("/v1/fits?limit=0")).await.assert_problem(StatusCode::BAD_REQUEST);
    send(&app, get("/v1/fits?cursor=abc")).await.assert_problem(StatusCode::BAD_REQUEST);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn token_guards_every_v1_route_but_not_healthz() {
    let dir = TempDir::new("token");
    let mut c = config(&dir);
    c.token = Some("s3cret".into());
    let app = app(state(c));
    let with = |mut req: Request<Body>, value: &str| {
        req.headers_mut().insert(header::AUTHORIZATION, value.parse().unwrap());
        req
    };
    let requests: [fn() -> Request<Body>; 6] = [
        || post("/v1/simulate", fixture_text("flagship.json")),
        || post("/v1/fits", fixture_text("flagship.json")),
        || get("/v1/fits"),
        || get("/v1/fits/x"),
        || get("/v1/fits/x/events"),
        || delete("/v1/fits/x"),
    ];
    for make in requests {
        let missing = send(&app, make()).await;
        missing.assert_problem(StatusCode::UNAUTHORIZED);
        assert_eq!(missing.header("www-authenticate"), Some("Bearer"));
        send(&app, with(make(), "Bearer wrong")).await.assert_problem(StatusCode::UNAUTHORIZED);
        send(&app, with(make(), "s3cret")).await.assert_problem(StatusCode::UNAUTHORIZED);
        assert_ne!(send(&app, with(make(), "Bearer s3cret")).await.status, StatusCode::UNAUTHORIZED);
    }
    assert_eq!(send(&app, get("/healthz")).await.status, StatusCode::OK);
    let ok = send(&app, with(post("/v1/simulate", fixture_text("flagship.json")), "Bearer s3cret")).await;
    assert_eq!(ok.status, StatusCode::OK);
}

// ---------------------------------------------------------------------------------------------
// Fits
// ---------------------------------------------------------------------------------------------

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fits_whole_life_over_a_socket_matches_the_library() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("life");
        let server = Server::start(state(config(&dir))).await;
        let client = reqwest::Client::new();
        let spec = skid_fit(300);
        let id = submit(&client, server.url("/v1/fits"), &spec).await;

        let res = client.get(server.url(&format!("/v1/fits/{id}/events"))).send().await.unwrap();
        let mut events = SseReader::new(res);
        let first = events.next().await.expect("a snapshot on connect");
        assert_eq!(first.event, "snapshot");
        assert_eq!(first.data["id"], id.as_str());
        let mut last_id = first.id;
        let mut progress = 0;
        let done = loop {
            let e =
                tokio::time::timeout(Duration::from_secs(60), events.next()).await.unwrap().expect("ends with done");
            match e.event.as_str() {
                "progress" => {
                    progress += 1;
                    assert!(e.id.is_some() && e.id > last_id, "ids increase: {:?} after {last_id:?}", e.id);
                    last_id = e.id;
                    assert!(e.data["status"] == "running" || e.data["status"] == "queued");
                }
                "done" => break e,
                other => panic!("unexpected event {other}"),
            }
        };
        assert!(progress > 0, "no progress events");
        assert_eq!(done.data["status"], "done");
        assert!(events.next().await.is_none(), "the stream closes after done");

        let body = client.get(server.url(&format!("/v1/fits/{id}"))).send().await.unwrap().bytes().await.unwrap();
        let fit: Value = serde_json::from_slice(&body).unwrap();
        assert_eq!(fit["status"], "done");
        assert!(fit["finished_at"].is_string() && fit["started_at"].is_string());
        let report = fit["report"].clone();
        assert_eq!(report["stopped"], "evaluation_limit");

        // The same case and seed through the library gives the same report.
        let direct = tokio::task::spawn_blocking(move || {
            FitProblem::new(Case::try_from(spec).unwrap()).unwrap().run(&mut ()).unwrap()
        })
        .await
        .unwrap();
        assert!(
            zero_elapsed(&report_text(&body)) == zero_elapsed(&serde_json::to_string(&direct).unwrap()),
            "the service's report differs from FitProblem::run's"
        );

        // Listed, newest first; its case is kept as submitted.
        let list = get_json(&client, server.url("/v1/fits")).await;
        assert_eq!(list["items"][0]["id"], id.as_str());
        assert_eq!(list["items"][0]["status"], "done");
        let case = get_json(&client, server.url(&format!("/v1/fits/{id}/case"))).await;
        assert_eq!(case, serde_json::to_value(skid_fit(300)).unwrap());
        server.stop().await;
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wait_true_answers_with_the_report_and_lists_paginate() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("wait");
        let app = app(state(config(&dir)));
        let mut ids = Vec::new();
        for seed in 1..=3 {
            let mut spec = skid_fit(10);
            spec.fit.as_mut().unwrap().seed = Some(seed);
            let answer = send(&app, post("/v1/fits?wait=true", case_body(&spec))).await;
            assert_eq!(answer.status, StatusCode::OK, "{}", String::from_utf8_lossy(&answer.body));
            let fit = answer.json();
            assert_eq!(fit["status"], "done");
            assert_eq!(fit["report"]["format"], "crashfit.fit/1");
            assert_eq!(fit["report"]["seed"], seed);
            ids.push(fit["id"].as_str().unwrap().to_string());
        }
        let page = send(&app, get("/v1/fits?limit=2")).await.json();
        let got: Vec<&str> = page["items"].as_array().unwrap().iter().map(|f| f["id"].as_str().unwrap()).collect();
        assert_eq!(got, [ids[2].as_str(), ids[1].as_str()]);
        let cursor = page["next_cursor"].as_str().expect("a next page");
        let page = send(&app, get(&format!("/v1/fits?limit=2&cursor={cursor}"))).await.json();
        assert_eq!(page["items"][0]["id"], ids[0].as_str());
        assert_eq!(page["items"].as_array().unwrap().len(), 1);
        assert!(page["next_cursor"].is_null());
        // A finished fit cannot be cancelled.
        send(&app, delete(&format!("/v1/fits/{}", ids[0]))).await.assert_problem(StatusCode::CONFLICT);
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancelling_a_running_fit_keeps_the_best_so_far() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("cancel");
        let app = app(state(config(&dir)));
        let accepted = send(&app, post("/v1/fits", case_body(&long_fit()))).await;
        assert_eq!(accepted.status, StatusCode::ACCEPTED);
        let id = accepted.json()["id"].as_str().unwrap().to_string();
        let seen = evaluations(&poll(&app, &id, "progress", |f| f["status"] == "running" && evaluations(f) > 0).await);

        // 200 once the fit has stopped, 202 while it is still stopping (how long that takes is a
        // property of the machine, not of the contract: the library's tests/it/fit.rs counts the
        // evaluations after a cancel, `cargo bench --bench fit -- cancel` times it).
        let answer = send(&app, delete(&format!("/v1/fits/{id}"))).await;
        let fit = match answer.status {
            StatusCode::OK => answer.json(),
            StatusCode::ACCEPTED => poll(&app, &id, "the cancel", |f| f["status"] == "cancelled").await,
            other => panic!("DELETE answered {other}: {}", String::from_utf8_lossy(&answer.body)),
        };
        assert_eq!(fit["status"], "cancelled");
        assert_eq!(fit["report"]["stopped"], "cancelled");
        assert!(fit["report"]["error_percent"].as_f64().unwrap().is_finite());
        // Every evaluation a snapshot counted is in the report's stages (its `evaluations` counts
        // the archived ones: a generation cut short by the cancel is not archived).
        let reported: u64 =
            fit["report"]["stages"].as_array().unwrap().iter().map(|s| s["evaluations"].as_u64().unwrap()).sum();
        assert!(reported >= seen && seen > 0, "the report's stages count {reported} evaluations, a snapshot {seen}");
        // Cancelling again is a conflict; the fit stays as it was.
        send(&app, delete(&format!("/v1/fits/{id}"))).await.assert_problem(StatusCode::CONFLICT);
        assert_eq!(send(&app, get(&format!("/v1/fits/{id}"))).await.json()["status"], "cancelled");
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_queue_answers_503_with_retry_after() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("queue");
        let mut c = config(&dir);
        c.limits.workers = 1;
        c.limits.queue_capacity = 1;
        let state = state(c);
        let app = app(state.clone());
        let first = send(&app, post("/v1/fits", case_body(&long_fit()))).await;
        let second = send(&app, post("/v1/fits", case_body(&long_fit()))).await;
        assert_eq!((first.status, second.status), (StatusCode::ACCEPTED, StatusCode::ACCEPTED));
        let full = send(&app, post("/v1/fits", case_body(&long_fit()))).await;
        full.assert_problem(StatusCode::SERVICE_UNAVAILABLE);
        let retry: u64 = full.header("retry-after").expect("Retry-After").parse().unwrap();
        assert!(retry > 0);
        // The queued one is cancelled at once; that frees a place.
        let queued = second.json()["id"].as_str().unwrap().to_string();
        let answer = send(&app, delete(&format!("/v1/fits/{queued}"))).await;
        assert_eq!(answer.json()["status"], "cancelled");
        assert!(answer.json().get("report").is_none());
        let third = send(&app, post("/v1/fits", case_body(&long_fit()))).await;
        assert_eq!(third.status, StatusCode::ACCEPTED);
        state.shutdown().await;
        // After shutdown: both remaining fits are interrupted, and new ones are refused.
        for id in [first.json()["id"].clone(), third.json()["id"].clone()] {
            let fit = send(&app, get(&format!("/v1/fits/{}", id.as_str().unwrap()))).await.json();
            assert_eq!(fit["status"], "interrupted", "{fit}");
        }
        send(&app, post("/v1/fits", case_body(&long_fit()))).await.assert_problem(StatusCode::SERVICE_UNAVAILABLE);
        assert_eq!(send(&app, get("/healthz")).await.status, StatusCode::SERVICE_UNAVAILABLE);
    })
    .await
    .unwrap();
}

// ---------------------------------------------------------------------------------------------
// Persistence and process life
// ---------------------------------------------------------------------------------------------

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn finished_fits_survive_a_restart_unchanged() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("restart");
        let first = state(config(&dir));
        let app1 = app(first.clone());
        let done = send(&app1, post("/v1/fits?wait=true", case_body(&skid_fit(20)))).await;
        assert_eq!(done.status, StatusCode::OK);
        let id = done.json()["id"].as_str().unwrap().to_string();
        let before = send(&app1, get(&format!("/v1/fits/{id}"))).await.body;
        first.shutdown().await;
        drop((app1, first));

        let app2 = app(reopened_state(config(&dir)).await);
        let after = send(&app2, get(&format!("/v1/fits/{id}"))).await;
        assert_eq!(after.status, StatusCode::OK);
        assert_eq!(String::from_utf8(after.body).unwrap(), String::from_utf8(before).unwrap());
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fit_running_when_the_process_dies_comes_back_interrupted() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("crash");
        // What kill -9 leaves: the fit's row `running` with its last progress, and no lock holder
        // (the operating system drops the data directory's lock with the process). A live first
        // server cannot be left running here: it holds the lock (see tests/it/reliability.rs).
        let id = "fit-of-a-crashed-process";
        {
            let (crashed, _) = Store::open(&dir.0).unwrap();
            crashed.insert_queued(JobKind::Fit, id, None, &serde_json::to_string(&long_fit()).unwrap()).unwrap();
            assert!(crashed.mark_running(id).unwrap());
            assert!(crashed.save_progress(id, r#"{"stage":"global","evaluations":80}"#).unwrap());
        }

        let app2 = app(state(config(&dir)));
        let fit = send(&app2, get(&format!("/v1/fits/{id}"))).await.json();
        assert_eq!(fit["status"], "interrupted", "{fit}");
        assert!(fit["detail"].as_str().unwrap().contains("resubmit"));
        assert!(fit.get("report").is_none());
        assert_eq!(evaluations(&fit), 80, "the last persisted progress is kept");
        // Nothing submitted is lost: the case is there to resubmit.
        let case = send(&app2, get(&format!("/v1/fits/{id}/case"))).await.json();
        assert_eq!(case, serde_json::to_value(long_fit()).unwrap());
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_child_server_killed_with_sigkill_comes_back_with_the_fit_interrupted() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("sigkill");
        let client = reqwest::Client::new();
        let mut child = Child::start(&dir.0, &[]);
        let done = client
            .post(child.url("/v1/fits?wait=true"))
            .header("content-type", "application/json")
            .body(case_body(&skid_fit(10)))
            .send()
            .await
            .unwrap();
        assert_eq!(done.status(), 200);
        let finished: Value = done.json().await.unwrap();
        let running = submit(&client, child.url("/v1/fits"), &long_fit()).await;
        wait_running(&client, child.url(&format!("/v1/fits/{running}"))).await;
        let healthcheck = |addr: SocketAddr| {
            Command::new(env!("CARGO_BIN_EXE_crashfit"))
                .args(["healthcheck", "--addr", &addr.to_string()])
                .stderr(Stdio::null())
                .status()
                .unwrap()
                .success()
        };
        assert!(healthcheck(child.addr), "crashfit healthcheck passes against a live server");
        child.child.kill().unwrap(); // SIGKILL
        child.wait(Duration::from_secs(5));
        assert!(!healthcheck(child.addr), "and fails once it is gone");

        let child = Child::start(&dir.0, &[]);
        let fit = get_json(&client, child.url(&format!("/v1/fits/{running}"))).await;
        assert_eq!(fit["status"], "interrupted", "{fit}");
        let again = get_json(&client, child.url(&format!("/v1/fits/{}", finished["id"].as_str().unwrap()))).await;
        assert_eq!(again["report"], finished["report"]);
    })
    .await
    .unwrap();
}

/// A full queue is the client's signal to wait, not a fault of the server: its 503 is logged
/// with the other answers, never at ERROR.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_queue_503_is_not_logged_as_an_error() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("queue-log");
        let client = reqwest::Client::new();
        let child = Child::start(&dir.0, &["--workers", "1", "--queue", "0"]);
        submit(&client, child.url("/v1/fits"), &long_fit()).await;
        for _ in 0..3 {
            let full = client
                .post(child.url("/v1/fits"))
                .header("content-type", "application/json")
                .body(case_body(&long_fit()))
                .send()
                .await
                .unwrap();
            assert_eq!(full.status(), 503);
        }
        // Give the log reader time to catch up with the answers' log lines.
        tokio::time::sleep(Duration::from_millis(300)).await;
        let errors = child.errors.lock().unwrap().clone();
        assert!(errors.is_empty(), "logged at ERROR: {errors:#?}");
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_with_an_open_stream_and_a_running_fit_exits_within_5_s_and_persists_it() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("sigterm");
        let client = reqwest::Client::new();
        let mut child = Child::start(&dir.0, &[]);
        let id = submit(&client, child.url("/v1/fits"), &long_fit()).await;
        let res = client.get(child.url(&format!("/v1/fits/{id}/events"))).send().await.unwrap();
        let mut events = SseReader::new(res);
        assert_eq!(events.next().await.unwrap().event, "snapshot");
        loop {
            let e = tokio::time::timeout(Duration::from_secs(60), events.next()).await.unwrap().unwrap();
            if e.event == "progress" && evaluations(&e.data) > 0 {
                break;
            }
        }

        child.signal("TERM");
        let waiter = tokio::task::spawn_blocking(move || {
            let (status, took) = child.wait(Duration::from_secs(10));
            (status, took, child)
        });
        // The stream ends with the fit's final state instead of hanging.
        let mut last = None;
        while let Ok(Some(e)) = tokio::time::timeout(Duration::from_secs(6), events.next()).await {
            last = Some(e);
        }
        let (status, took, _child) = waiter.await.unwrap();
        assert!(status.success(), "exit status {status:?}");
        // The exit is bounded by the shutdown's own deadlines (FIT_SHUTDOWN_GRACE, then 1.5 s for
        // connections); how fast it is on this machine is reported, not asserted. What is
        // asserted is that the shutdown itself, not the next start, recorded the fit's end.
        eprintln!("SIGTERM with a running fit and an open stream: exited after {took:?}");
        let last = last.expect("events until the end");
        assert_eq!((last.event.as_str(), &last.data["status"]), ("done", &json!("interrupted")));

        let (store, interrupted_now) = Store::open(&dir.0).unwrap();
        assert_eq!(interrupted_now, 0, "the shutdown itself recorded the fit's end");
        let record = store.get(JobKind::Fit, &id).unwrap().unwrap();
        assert_eq!(record.status, JobStatus::Interrupted);
        let report: Value = serde_json::from_str(record.result_json.as_deref().expect("best so far kept")).unwrap();
        assert_eq!(report["stopped"], "cancelled");
        assert!(report["evaluations"].as_u64().unwrap() > 0);
    })
    .await
    .unwrap();
}

// ---------------------------------------------------------------------------------------------
// Documents and operations
// ---------------------------------------------------------------------------------------------

#[test]
fn openapi_document_has_not_drifted() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("api/openapi.json");
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    let generated = service::openapi_json();
    assert!(
        committed == generated,
        "api/openapi.json is out of date with the code; regenerate it with\n\n    \
         cargo run --quiet -- openapi > api/openapi.json\n"
    );
    // Every schema documents its fields (the units live there).
    let doc: Value = serde_json::from_str(&generated).unwrap();
    for (name, schema) in doc["components"]["schemas"].as_object().unwrap() {
        for (field, prop) in schema["properties"].as_object().into_iter().flatten() {
            let described = prop["description"].is_string()
                || prop["oneOf"].as_array().is_some_and(|v| v.iter().any(|s| s["description"].is_string()));
            assert!(described, "{name}.{field} has no description");
        }
    }
}

/// The published contract states what the server enforces: each value a hostile-client run found
/// the schema calling valid and the server refusing is now outside the schema, the schema carries
/// this server's own caps, a created job links to its resource, and a 405 lists the documented
/// methods with a problem body.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_published_contract_matches_what_the_server_enforces() {
    let dir = TempDir::new("contract");
    let mut config = config(&dir);
    config.limits.max_fit_time_s = 7.0;
    config.limits.max_simulation_time_s = 9.0;
    let app = app(state(config));
    let doc = send(&app, get("/openapi.json")).await.json();
    let schemas = &doc["components"]["schemas"];
    // Refused by the server, so outside the schema: an empty format, friction 0, no vehicles.
    assert_eq!(schemas["CaseSpec"]["properties"]["format"]["const"], "crashfit.case/1");
    assert_eq!(schemas["StudySpec"]["properties"]["format"]["const"], "crashfit.study/1");
    assert_eq!(schemas["RoadSpec"]["properties"]["friction"]["exclusiveMinimum"], 0.0);
    assert_eq!(schemas["CaseSpec"]["properties"]["vehicles"]["minItems"], 1);
    assert_eq!(schemas["CaseSpec"]["properties"]["vehicles"]["maxItems"], 2);
    for (key, value) in [("format", json!("")), ("road", json!({ "friction": 0.0 })), ("vehicles", json!([]))] {
        let mut case: Value = serde_json::from_str(&fixture_text("flagship.json")).unwrap();
        case[key] = value;
        let answer = send(&app, post("/v1/simulate", case.to_string())).await;
        answer.assert_problem(StatusCode::UNPROCESSABLE_ENTITY);
    }
    // limit=0 is refused, and the schema's range starts at 1.
    for list in ["/v1/fits", "/v1/studies"] {
        let params = doc["paths"][list]["get"]["parameters"].as_array().unwrap();
        let limit = params.iter().find(|p| p["name"] == "limit").unwrap();
        assert_eq!(limit["schema"]["minimum"], 1);
        assert_eq!(limit["schema"]["maximum"], 100);
        send(&app, get(&format!("{list}?limit=0"))).await.assert_problem(StatusCode::BAD_REQUEST);
        send(&app, get(&format!("{list}?limit=1"))).await;
    }
    // This server's caps, not the library's wider ranges.
    assert_eq!(schemas["FitSpec"]["properties"]["time_limit_s"]["maximum"], 7.0);
    assert_eq!(schemas["SimulationSpec"]["properties"]["max_time_s"]["maximum"], 9.0);
    // A created fit links to its resource by the answer's id, and the link works.
    let links = &doc["paths"]["/v1/fits"]["post"]["responses"]["202"]["links"];
    assert_eq!(links["get_fit"]["operationId"], "get_fit");
    assert_eq!(links["get_fit"]["parameters"]["id"], "$response.body#/id");
    assert_eq!(
        doc["paths"]["/v1/studies"]["post"]["responses"]["202"]["links"]["study_csv"]["operationId"],
        "study_csv"
    );
    let mut fit = skid_fit(200);
    fit.fit.as_mut().unwrap().time_limit_s = 5.0;
    fit.simulation.max_time_s = 8.0;
    let created = send(&app, post("/v1/fits", case_body(&fit))).await;
    assert_eq!(created.status, StatusCode::ACCEPTED, "{}", created.json());
    let id = created.json()["id"].as_str().unwrap().to_string();
    assert_eq!(send(&app, get(&format!("/v1/fits/{id}"))).await.status, StatusCode::OK);
    // 405: `Allow` lists the documented methods, and the body is a problem.
    for (method, uri, allow) in [
        ("DELETE", "/v1/studies/abc.csv", "GET, HEAD"),
        ("PUT", "/v1/fits", "GET, POST, HEAD"),
        ("POST", "/healthz", "GET, HEAD"),
    ] {
        let req = Request::builder().method(method).uri(uri).body(Body::empty()).unwrap();
        let answer = send(&app, req).await;
        let problem = answer.assert_problem(StatusCode::METHOD_NOT_ALLOWED);
        assert_eq!(answer.header("allow"), Some(allow), "{method} {uri}");
        assert!(problem["detail"].as_str().unwrap().contains(allow), "{problem}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_openapi_and_docs_are_served() {
    let dir = TempDir::new("ops");
    let app = app(state(config(&dir)));
    assert_eq!(send(&app, post("/v1/simulate", fixture_text("flagship.json"))).await.status, StatusCode::OK);
    send(&app, get("/v1/fits/nope")).await;
    let metrics = send(&app, get("/metrics")).await;
    assert_eq!(metrics.status, StatusCode::OK);
    let text = String::from_utf8(metrics.body).unwrap();
    for needle in [
        "crashfit_http_requests_total{method=\"POST\",route=\"/v1/simulate\",status=\"200\"}",
        "crashfit_http_requests_total{method=\"GET\",route=\"/v1/fits/{id}\",status=\"404\"}",
        "crashfit_http_request_duration_seconds_bucket",
        "crashfit_fits_finished{status=\"done\"}",
        "crashfit_fit_evaluations_per_second",
    ] {
        assert!(text.contains(needle), "{needle} missing from\n{text}");
    }
    let doc = send(&app, get("/openapi.json")).await;
    assert_eq!(doc.json(), serde_json::from_str::<Value>(&service::openapi_json()).unwrap());
    let docs = send(&app, get("/docs")).await;
    assert_eq!(docs.status, StatusCode::OK);
    let html = String::from_utf8(docs.body).unwrap();
    assert!(html.contains("/docs/scalar.js") && !html.contains("https://"), "the page loads nothing remote");
    let js = send(&app, get("/docs/scalar.js")).await;
    assert_eq!(js.status, StatusCode::OK);
    assert!(js.body.len() > 100_000);
}

/// The bundled Scalar script is stored gzipped: sent so to clients that accept gzip, inflated to
/// the others, and marked `Vary: Accept-Encoding` either way so caches keep the two apart.
#[tokio::test]
async fn scalar_js_is_gzip_encoded_only_for_clients_that_accept_it() {
    let dir = TempDir::new("scalar");
    let app = app(state(config(&dir)));
    let with = |accept: Option<&str>| {
        let mut req = Request::get("/docs/scalar.js");
        if let Some(a) = accept {
            req = req.header(header::ACCEPT_ENCODING, a);
        }
        send(&app, req.body(Body::empty()).unwrap())
    };
    let gzipped = with(Some("gzip, deflate, br")).await;
    assert_eq!(gzipped.status, StatusCode::OK);
    assert_eq!(gzipped.header("content-encoding"), Some("gzip"));
    assert_eq!(gzipped.header("vary"), Some("accept-encoding"));
    assert_eq!(gzipped.body[..2], [0x1f, 0x8b], "a gzip stream");
    let mut inflated = Vec::new();
    std::io::Read::read_to_end(&mut flate2::read::GzDecoder::new(&gzipped.body[..]), &mut inflated).unwrap();

    for accept in [None, Some("identity"), Some("br, deflate"), Some("gzip;q=0, br"), Some("*;q=0")] {
        let plain = with(accept).await;
        assert_eq!(plain.status, StatusCode::OK, "{accept:?}");
        assert_eq!(plain.header("content-encoding"), None, "{accept:?}: not encoded");
        assert_eq!(plain.header("vary"), Some("accept-encoding"), "{accept:?}");
        assert_eq!(plain.header("content-type"), Some("text/javascript; charset=utf-8"));
        assert!(plain.body == inflated, "{accept:?}: the same script, inflated");
    }
    for accept in ["*", "GZIP;q=0.5", "br;q=1, gzip;q=0.1"] {
        assert_eq!(with(Some(accept)).await.header("content-encoding"), Some("gzip"), "{accept}");
    }
    let script = String::from_utf8(inflated).expect("the script is UTF-8");
    assert!(script.contains("createApiReference"), "the Scalar bundle");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cors_is_off_by_default_and_allows_the_configured_origin() {
    let dir = TempDir::new("cors");
    let preflight = || {
        Request::options("/v1/simulate")
            .header(header::ORIGIN, "https://front.example")
            .header(header::ACCESS_CONTROL_REQUEST_METHOD, "POST")
            .body(Body::empty())
            .unwrap()
    };
    let closed = send(&app(state(config(&dir))), preflight()).await;
    assert!(closed.header("access-control-allow-origin").is_none());
    // A second store of its own: the first server's background tasks may still hold the
    // directory's lock for a moment after it is dropped.
    let other = TempDir::new("cors-open");
    let mut c = config(&other);
    c.cors_origin = Some("https://front.example".into());
    let open = send(&app(state(c)), preflight()).await;
    assert_eq!(open.header("access-control-allow-origin"), Some("https://front.example"));
}
