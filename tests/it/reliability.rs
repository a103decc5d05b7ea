//! Regression tests for the service's hostile-client findings, one section per finding. Waits
//! are bounded polling deadlines for correctness events, never thresholds on speed.

use std::io::{BufRead, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::ops::ControlFlow;
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use axum::body::Body;
use axum::http::{Request, StatusCode};
use crashfit::case::{Case, CaseSpec};
use crashfit::fit::{FitProblem, Snapshot, Stage, Stopped};
use crashfit::service::{app, AppState, Config, ServiceError};
use crashfit::store::{JobKind, JobStatus, Store, StoreError, DATABASE_FILE};
use crashfit::study::{Study, StudyLimits, StudySpec, StudyStopped};
use serde_json::{json, Value};

use crate::common::{fixture_spec, fixture_text};
use crate::service::{case_body, config, evaluations, send, skid_fit, state, Server, SseReader, TempDir, TEST_TIMEOUT};

// ---------------------------------------------------------------------------------------------
// Helpers
// ---------------------------------------------------------------------------------------------

/// A bounded wait for a correctness event.
const DEADLINE: Duration = Duration::from_secs(10);
/// A bounded wait for a fit to reach a stage (the global stage takes seconds).
const STAGE_DEADLINE: Duration = Duration::from_secs(90);

/// A long-polishing fit: the paper's fit (c) with a budget of 1,000,000 evaluations and 3,000 extra
/// starts, so its polish stage runs for the rest of its time limit (60 s, so that a loaded
/// machine still reaches the polish well inside it). The tests cancel it.
fn polishing_fit() -> CaseSpec {
    let mut spec = fixture_spec("fit_paper_steering_free.json");
    let fit = spec.fit.as_mut().expect("a fit case");
    fit.time_limit_s = 60.0;
    fit.max_evaluations = 1_000_000;
    // Spread deterministically over the box (a low-discrepancy walk per axis).
    fit.starts = (0..3000)
        .map(|i| {
            fit.vary
                .iter()
                .enumerate()
                .map(|(j, v)| {
                    let u = ((i as f64 + 0.5) * (0.618_034 + 0.1 * j as f64)).fract();
                    v.min + u * (v.max - v.min)
                })
                .collect()
        })
        .collect();
    spec
}

fn request(method: &str, uri: &str, headers: &[(&str, &str)], body: impl Into<Body>) -> Request<Body> {
    let mut builder = Request::builder().method(method).uri(uri);
    for (k, v) in headers {
        builder = builder.header(*k, *v);
    }
    builder.body(body.into()).unwrap()
}

fn addr_of(server: &Server) -> SocketAddr {
    server.url("").trim_start_matches("http://").parse().unwrap()
}

async fn submit(client: &reqwest::Client, url: String, spec: &CaseSpec) -> String {
    let res = client.post(url).header("content-type", "application/json").body(case_body(spec)).send().await.unwrap();
    assert_eq!(res.status(), 202);
    res.json::<Value>().await.unwrap()["id"].as_str().unwrap().to_string()
}

async fn get_json(client: &reqwest::Client, url: String) -> Value {
    client.get(url).send().await.unwrap().json().await.unwrap()
}

/// Poll `url` (a job) until `done` holds, within `limit`.
async fn poll_url(
    client: &reqwest::Client,
    url: String,
    limit: Duration,
    what: &str,
    done: impl Fn(&Value) -> bool,
) -> Value {
    let deadline = Instant::now() + limit;
    loop {
        let job = get_json(client, url.clone()).await;
        if done(&job) {
            return job;
        }
        assert!(Instant::now() < deadline, "timed out waiting for {what}: {job}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

fn stage(job_or_event: &Value) -> &str {
    job_or_event["progress"]["stage"].as_str().unwrap_or("")
}

/// Read events until one satisfies `pred`, within `limit`; the events read on the way.
async fn events_until(
    events: &mut SseReader,
    limit: Duration,
    pred: impl Fn(&crate::service::SseEvent) -> bool,
) -> Vec<crate::service::SseEvent> {
    let deadline = tokio::time::Instant::now() + limit;
    let mut seen = Vec::new();
    loop {
        let next = tokio::time::timeout_at(deadline, events.next()).await;
        let e = match next {
            Ok(Some(e)) => e,
            Ok(None) => panic!("the stream ended early after {seen:?}"),
            Err(_) => panic!(
                "timed out; events so far: {:?}",
                seen.iter()
                    .map(|e: &crate::service::SseEvent| (e.event.clone(), stage(&e.data).to_string()))
                    .collect::<Vec<_>>()
            ),
        };
        let hit = pred(&e);
        seen.push(e);
        if hit {
            return seen;
        }
    }
}

/// A child `crashfit serve`, its stderr lines forwarded to a channel; killed on drop.
struct ServeChild {
    child: std::process::Child,
    lines: mpsc::Receiver<String>,
}

impl ServeChild {
    fn spawn(data_dir: &Path, extra: &[&str]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_crashfit"))
            .args(["serve", "--log-format", "json", "--data-dir"])
            .arg(data_dir)
            .args(extra)
            .env("RUST_LOG", "info")
            .env_remove("CRASHFIT_TOKEN")
            .env_remove("CRASHFIT_ALLOWED_HOSTS")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("crashfit serve starts");
        let stderr = child.stderr.take().unwrap();
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stderr).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        Self { child, lines }
    }

    /// The next stderr line satisfying `pred`, within `limit`.
    fn line(&self, limit: Duration, pred: impl Fn(&str) -> bool) -> Option<String> {
        let deadline = Instant::now() + limit;
        while let Some(left) = deadline.checked_duration_since(Instant::now()) {
            match self.lines.recv_timeout(left) {
                Ok(line) if pred(&line) => return Some(line),
                Ok(_) => {}
                Err(_) => return None,
            }
        }
        None
    }

    /// Wait for "listening" and return the address.
    fn addr(&self) -> SocketAddr {
        let line =
            self.line(Duration::from_secs(30), |l| l.contains("\"listening\"")).expect("the server logs its address");
        let v: Value = serde_json::from_str(&line).unwrap();
        v["addr"].as_str().unwrap().parse().unwrap()
    }

    fn wait(&mut self, limit: Duration) -> Option<std::process::ExitStatus> {
        let deadline = Instant::now() + limit;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return Some(status);
            }
            if Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for ServeChild {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn url(addr: SocketAddr, path: &str) -> String {
    format!("http://{addr}{path}")
}

// ---------------------------------------------------------------------------------------------
// 2. Cancellation and progress in every stage of a fit
// ---------------------------------------------------------------------------------------------

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn deleting_a_fit_in_its_polish_stage_cancels_it_and_its_events_keep_flowing() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("polish-cancel");
        let server = Server::start(state(config(&dir))).await;
        let client = reqwest::Client::new();
        let id = submit(&client, server.url("/v1/fits"), &polishing_fit()).await;
        let res = client.get(server.url(&format!("/v1/fits/{id}/events"))).send().await.unwrap();
        let mut events = SseReader::new(res);
        events_until(&mut events, STAGE_DEADLINE, |e| stage(&e.data) == "polish").await;
        // The polish keeps reporting: more progress events arrive while it runs.
        let seen = events_until(&mut events, DEADLINE, |e| e.event == "progress" && stage(&e.data) == "polish").await;
        assert!(seen.iter().all(|e| e.event == "progress"), "{seen:?}");

        let answer = client.delete(server.url(&format!("/v1/fits/{id}"))).send().await.unwrap();
        assert!(answer.status() == 200 || answer.status() == 202, "{}", answer.status());
        let fit = poll_url(&client, server.url(&format!("/v1/fits/{id}")), DEADLINE, "the cancel", |f| {
            f["status"] != "running"
        })
        .await;
        assert_eq!(fit["status"], "cancelled", "{fit}");
        assert_eq!(fit["report"]["stopped"], "cancelled");
        let polish = &fit["report"]["stages"][1];
        assert_eq!(polish["stage"], "polish");
        assert!(polish["evaluations"].as_u64().unwrap() > 0);
        // The evaluation count has stopped growing, and the stream ended with `done`.
        let count = evaluations(&fit);
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert_eq!(evaluations(&get_json(&client, server.url(&format!("/v1/fits/{id}"))).await), count);
        let last = events_until(&mut events, DEADLINE, |e| e.event == "done").await.pop().unwrap();
        assert_eq!(last.data["status"], "cancelled");
        server.stop().await;
    })
    .await
    .unwrap();
}

/// A case and settings whose global stage is short and whose polish would outlast any test: 3,000
/// extra starts, the global stage cut to one generation.
fn polish_problem(time_limit_s: f64) -> (FitProblem, crashfit::fit::SearchSettings) {
    let problem = FitProblem::new(Case::try_from(polishing_fit()).unwrap()).unwrap();
    let mut settings = problem.settings();
    settings.time_limit_s = time_limit_s;
    settings.de.max_evaluations = 2 * settings.de.population as u64;
    (problem, settings)
}

#[test]
fn a_progress_receiver_that_only_reads_snapshots_hears_from_the_polish_and_can_stop_it() {
    // A receiver without `cancel_requested`: it can only stop the fit by answering a snapshot.
    let (problem, settings) = polish_problem(60.0);
    let mut polish_snapshots = 0;
    let mut receiver = |s: &Snapshot| {
        if s.stage == Stage::Polish {
            polish_snapshots += 1;
        }
        // The first polish snapshot comes before the stage; stop at the next one, from inside it.
        if polish_snapshots >= 2 {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    };
    let report = problem.run_with(&settings, &mut receiver).unwrap();
    assert_eq!(report.stopped, Stopped::Cancelled, "stages {:?}", report.stages);
    assert!(polish_snapshots >= 2);
    assert!(report.stages[1].evaluations > 0, "it stopped inside the polish: {:?}", report.stages);
}

#[test]
fn a_time_limit_reached_in_the_polish_is_reported_as_the_time_limit() {
    // The polish budget is shortened by the evaluation limit (3,001 starts share what is left),
    // but it is the clock that stops it. The limit leaves the two-generation global stage room
    // to finish on a loaded machine (it took over 3 s with four builds sharing two cores).
    let (problem, settings) = polish_problem(8.0);
    let report = problem.run_with(&settings, &mut ()).unwrap();
    assert_eq!(report.stopped, Stopped::TimeLimit, "stages {:?}", report.stages);
    assert!(report.stages[1].evaluations > 0, "{:?}", report.stages);
}

/// A receiver that asks to stop from the start and never through a snapshot.
struct AskToStop;

impl crashfit::fit::Progress for AskToStop {
    fn report(&mut self, _: &Snapshot) -> ControlFlow<()> {
        ControlFlow::Continue(())
    }

    fn cancel_requested(&self) -> bool {
        true
    }
}

#[test]
fn a_study_checks_for_a_cancel_before_each_run() {
    let doc = json!({
        "format": "crashfit.study/1",
        "case": serde_json::from_str::<Value>(&fixture_text("spin_check.json")).unwrap(),
        "monte_carlo": { "runs": 2000, "seed": 5, "draws": [
            { "param": "speed_mps", "vehicle": "car", "distribution": "normal", "mean": 8.94, "sd": 1.0 }
        ] },
        "outputs": ["travel_m"]
    });
    let spec: StudySpec = serde_json::from_value(doc).unwrap();
    let study = Study::new(spec, &StudyLimits::default()).unwrap();
    let result = study.run(&mut AskToStop);
    assert_eq!(result.stopped, StudyStopped::Cancelled);
    assert_eq!(result.completed, 0, "no run starts once a cancel is pending");
}

// ---------------------------------------------------------------------------------------------
// 3. One polishing fit does not block the job system; SIGTERM stores every job
// ---------------------------------------------------------------------------------------------

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_fit_runs_and_a_queued_one_cancels_while_the_first_polishes() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("fair");
        let server = Server::start(state(config(&dir))).await; // two workers
        let client = reqwest::Client::new();
        let first = submit(&client, server.url("/v1/fits"), &polishing_fit()).await;
        poll_url(&client, server.url(&format!("/v1/fits/{first}")), STAGE_DEADLINE, "the polish", |f| {
            stage(f) == "polish"
        })
        .await;

        // A second fit gets the free worker and runs to its end while the first polishes.
        let second = submit(&client, server.url("/v1/fits"), &skid_fit(40)).await;
        let done = poll_url(&client, server.url(&format!("/v1/fits/{second}")), 3 * DEADLINE, "the second fit", |f| {
            f["status"] != "queued" && f["status"] != "running"
        })
        .await;
        assert_eq!(done["status"], "done", "{done}");
        let first_now = get_json(&client, server.url(&format!("/v1/fits/{first}"))).await;
        assert_eq!((first_now["status"].as_str(), stage(&first_now)), (Some("running"), "polish"));

        // A fit cancelled straight after its submission ends `cancelled` at once.
        let third = submit(&client, server.url("/v1/fits"), &polishing_fit()).await;
        let answer = client.delete(server.url(&format!("/v1/fits/{third}"))).send().await.unwrap();
        assert!(answer.status() == 200 || answer.status() == 202);
        let third = poll_url(&client, server.url(&format!("/v1/fits/{third}")), DEADLINE, "the cancel", |f| {
            f["status"] != "queued" && f["status"] != "running"
        })
        .await;
        assert_eq!(third["status"], "cancelled", "{third}");

        client.delete(server.url(&format!("/v1/fits/{first}"))).send().await.unwrap();
        server.stop().await;
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_stores_every_job_keeps_a_delete_and_ends_every_stream_with_done() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("sigterm-all");
        let mut child = ServeChild::spawn(&dir.0, &["--addr", "127.0.0.1:0", "--workers", "2"]);
        let addr = child.addr();
        let client = reqwest::Client::new();
        let a = submit(&client, url(addr, "/v1/fits"), &polishing_fit()).await;
        let b = submit(&client, url(addr, "/v1/fits"), &polishing_fit()).await;
        // Two more wait for a worker; the first of them takes b's once b is cancelled.
        let next = submit(&client, url(addr, "/v1/fits"), &polishing_fit()).await;
        let queued = submit(&client, url(addr, "/v1/fits"), &polishing_fit()).await;
        for id in [&a, &b] {
            poll_url(&client, url(addr, &format!("/v1/fits/{id}")), STAGE_DEADLINE, "the polish", |f| {
                stage(f) == "polish"
            })
            .await;
        }
        let res = client.get(url(addr, &format!("/v1/fits/{a}/events"))).send().await.unwrap();
        let mut events = SseReader::new(res);
        assert_eq!(events.next().await.unwrap().event, "snapshot");

        // A DELETE of a polishing fit, then SIGTERM.
        let answer = client.delete(url(addr, &format!("/v1/fits/{b}"))).send().await.unwrap();
        assert!(answer.status() == 200 || answer.status() == 202);
        let ok = Command::new("kill").args(["-TERM", &child.child.id().to_string()]).status().unwrap();
        assert!(ok.success());
        // The stream of the running fit ends with its final state.
        let last = events_until(&mut events, DEADLINE, |e| e.event == "done").await.pop().unwrap();
        assert_eq!(last.data["status"], "interrupted", "{:?}", last.data);
        let status = tokio::task::spawn_blocking(move || child.wait(DEADLINE)).await.unwrap();
        assert!(status.expect("the server exits").success());

        let (store, interrupted_now) = Store::open(&dir.0).unwrap();
        assert_eq!(interrupted_now, 0, "no row was left queued or running");
        let row = |id: &str| store.get(JobKind::Fit, id).unwrap().unwrap();
        let (a, b, next, queued) = (row(&a), row(&b), row(&next), row(&queued));
        assert_eq!(a.status, JobStatus::Interrupted, "{:?}", a.detail);
        let report: Value = serde_json::from_str(a.result_json.as_deref().expect("the best so far is kept")).unwrap();
        assert_eq!(report["stopped"], "cancelled");
        assert_eq!(b.status, JobStatus::Cancelled, "the DELETE is kept: {:?}", b.detail);
        assert!(b.result_json.is_some(), "with its best so far");
        assert_eq!(next.status, JobStatus::Interrupted, "{:?}", next.detail);
        assert_eq!(queued.status, JobStatus::Interrupted);
        assert!(queued.detail.unwrap().contains("before this job started"));
    })
    .await
    .unwrap();
}

// ---------------------------------------------------------------------------------------------
// 4. One server per data directory; foreign store files; health
// ---------------------------------------------------------------------------------------------

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_server_on_the_same_data_dir_exits_naming_the_holder() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("two-servers");
        let first = ServeChild::spawn(&dir.0, &["--addr", "127.0.0.1:0"]);
        let addr = first.addr();
        let client = reqwest::Client::new();
        let id = submit(&client, url(addr, "/v1/fits"), &crate::service::long_fit()).await;
        poll_url(&client, url(addr, &format!("/v1/fits/{id}")), STAGE_DEADLINE, "running", |f| {
            f["status"] == "running" && evaluations(f) > 0
        })
        .await;

        let mut second = ServeChild::spawn(&dir.0, &["--addr", "127.0.0.1:0"]);
        let status = tokio::task::spawn_blocking(move || (second.wait(DEADLINE), second)).await.unwrap();
        let (status, second) = status;
        let status = status.expect("the second server exits");
        assert!(!status.success());
        let mut stderr = String::new();
        while let Ok(line) = second.lines.recv_timeout(Duration::from_secs(2)) {
            stderr.push_str(&line);
            stderr.push('\n');
        }
        assert!(stderr.contains(&dir.0.display().to_string()), "{stderr}");
        assert!(stderr.contains(&format!("pid {}", first.child.id())), "{stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
        // The first server's fit runs on untouched.
        let fit = get_json(&client, url(addr, &format!("/v1/fits/{id}"))).await;
        assert_eq!(fit["status"], "running", "{fit}");
        client.delete(url(addr, &format!("/v1/fits/{id}"))).send().await.unwrap();
    })
    .await
    .unwrap();
}

#[test]
fn a_second_state_in_one_process_is_refused_until_the_first_is_gone() {
    let dir = TempDir::new("lock-in-process");
    let first = AppState::open(Config::new(&dir.0)).unwrap();
    match AppState::open(Config::new(&dir.0)) {
        Err(ServiceError::Store(StoreError::Locked { dir: d, holder })) => {
            assert_eq!(d, dir.0);
            assert_eq!(holder, Some(std::process::id()));
        }
        other => panic!("expected a locked data directory, got {other:?}"),
    }
    drop(first);
    AppState::open(Config::new(&dir.0)).expect("the lock goes with the store");
}

#[test]
fn an_empty_or_foreign_store_file_is_refused_and_left_untouched() {
    for label in ["empty", "text", "foreign-sqlite"] {
        let dir = TempDir::new(&format!("foreign-{label}"));
        let file = dir.0.join(DATABASE_FILE);
        match label {
            "empty" => std::fs::write(&file, b"").unwrap(),
            "text" => std::fs::write(&file, b"name,age\nada,36\n").unwrap(),
            _ => {
                let conn = rusqlite::Connection::open(&file).unwrap();
                conn.execute_batch("CREATE TABLE people (name TEXT); INSERT INTO people VALUES ('ada');").unwrap();
            }
        }
        let before = std::fs::read(&file).unwrap();
        match Store::open(&dir.0) {
            Err(e @ StoreError::NotAStore { .. }) => {
                let message = e.to_string();
                assert!(
                    message.contains(&file.display().to_string()) && message.contains("not a crashfit"),
                    "{message}"
                );
            }
            Err(other) => panic!("{label}: expected NotAStore, got {other:?}"),
            Ok(_) => panic!("{label}: a foreign store file was opened"),
        }
        assert!(std::fs::read(&file).unwrap() == before, "{label}: the file was changed");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn healthz_answers_503_while_the_store_cannot_take_a_write() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("health");
        let app = app(state(config(&dir)));
        let ok = send(&app, crate::service::get("/healthz")).await;
        assert_eq!(ok.status, StatusCode::OK);
        assert_eq!((ok.json()["status"].as_str(), ok.json()["store"].as_str()), (Some("ok"), Some("ok")));

        // Another connection holds SQLite's write lock, so the health check's write cannot land.
        let blocker = rusqlite::Connection::open(dir.0.join(DATABASE_FILE)).unwrap();
        blocker.execute_batch("BEGIN IMMEDIATE").unwrap();
        let deadline = Instant::now() + DEADLINE;
        let failing = loop {
            let answer = send(&app, crate::service::get("/healthz")).await;
            if answer.status != StatusCode::OK {
                break answer;
            }
            assert!(Instant::now() < deadline, "healthz never noticed the blocked store");
            tokio::time::sleep(Duration::from_millis(200)).await;
        };
        assert_eq!(failing.status, StatusCode::SERVICE_UNAVAILABLE);
        assert_eq!(failing.json()["status"], "store_unavailable");
        blocker.execute_batch("ROLLBACK").unwrap();
        let deadline = Instant::now() + 3 * DEADLINE;
        while send(&app, crate::service::get("/healthz")).await.status != StatusCode::OK {
            assert!(Instant::now() < deadline, "healthz never recovered");
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    })
    .await
    .unwrap();
}

// ---------------------------------------------------------------------------------------------
// 5. Cross-site requests
// ---------------------------------------------------------------------------------------------

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_body_must_be_declared_json() {
    let dir = TempDir::new("no-content-type");
    let app = app(state(config(&dir)));
    let host = [("host", "localhost:8080")];
    for uri in ["/v1/fits", "/v1/simulate", "/v1/studies", "/v1/analysis/drag-factor"] {
        let p = send(&app, request("POST", uri, &host, case_body(&skid_fit(10)))).await;
        let p = p.assert_problem(StatusCode::UNSUPPORTED_MEDIA_TYPE);
        assert_eq!(p["type"], "urn:crashfit:problem:unsupported-media-type");
    }
    // A body on a method that takes none is refused too, by its declared length.
    let res =
        send(&app, request("DELETE", "/v1/fits/x", &[("host", "localhost"), ("content-length", "3")], "a=1")).await;
    res.assert_problem(StatusCode::UNSUPPORTED_MEDIA_TYPE);
    // Declared JSON is accepted.
    let res = send(
        &app,
        request("POST", "/v1/fits", &[host[0], ("content-type", "application/json")], case_body(&skid_fit(10))),
    )
    .await;
    assert_eq!(res.status, StatusCode::ACCEPTED);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_a_token_only_loopback_and_allowed_hosts_are_answered() {
    let dir = TempDir::new("hosts");
    let app = app(state(config(&dir)));
    for host in ["evil.example", "evil.example:8080", "10.1.2.3:8080", "localhost.evil.example"] {
        for uri in ["/v1/fits", "/", "/healthz"] {
            let p = send(&app, request("GET", uri, &[("host", host)], Body::empty())).await;
            let p = p.assert_problem(StatusCode::MISDIRECTED_REQUEST);
            assert_eq!(p["type"], "urn:crashfit:problem:misdirected-request");
        }
        // A cross-site POST as a foreign web page would send it: no content type, a foreign host and origin.
        let post =
            request("POST", "/v1/fits", &[("host", host), ("origin", "http://evil.example")], case_body(&skid_fit(10)));
        assert_eq!(send(&app, post).await.status, StatusCode::MISDIRECTED_REQUEST);
    }
    for host in ["localhost", "localhost:8080", "127.0.0.1:1234", "127.9.9.9", "[::1]:8080"] {
        let res = send(&app, request("GET", "/v1/fits", &[("host", host)], Body::empty())).await;
        assert_eq!(res.status, StatusCode::OK, "{host}");
    }
    drop(app);

    // An allowed host is answered; with a token any host is.
    let mut c = config(&dir);
    c.allowed_hosts = vec!["crashfit.example".into()];
    let app = crashfit::service::app(state(c));
    assert_eq!(
        send(&app, request("GET", "/v1/fits", &[("host", "CrashFit.example:8443")], Body::empty())).await.status,
        StatusCode::OK
    );
    assert_eq!(
        send(&app, request("GET", "/v1/fits", &[("host", "evil.example")], Body::empty())).await.status,
        StatusCode::MISDIRECTED_REQUEST
    );
    drop(app);
    let mut c = config(&dir);
    c.token = Some("s3cret".into());
    let app = crashfit::service::app(state(c));
    let res = send(
        &app,
        request("GET", "/v1/fits", &[("host", "crashfit.internal"), ("authorization", "Bearer s3cret")], Body::empty()),
    )
    .await;
    assert_eq!(res.status, StatusCode::OK);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cross_origin_writes_are_403() {
    let dir = TempDir::new("origin");
    let mut c = config(&dir);
    c.cors_origin = Some("https://front.example".into());
    let app = app(state(c));
    let json_post = |origin: &str| {
        request(
            "POST",
            "/v1/fits",
            &[("host", "localhost:8080"), ("content-type", "application/json"), ("origin", origin)],
            case_body(&skid_fit(10)),
        )
    };
    for origin in ["http://evil.example", "null", "http://localhost:9999", "https://localhost:8080.evil.example"] {
        let p = send(&app, json_post(origin)).await.assert_problem(StatusCode::FORBIDDEN);
        assert_eq!(p["type"], "urn:crashfit:problem:cross-origin");
    }
    let del = request(
        "DELETE",
        "/v1/fits/x",
        &[("host", "localhost:8080"), ("origin", "http://evil.example")],
        Body::empty(),
    );
    send(&app, del).await.assert_problem(StatusCode::FORBIDDEN);
    // The server's own pages and the configured CORS origin may write; reads are not checked.
    for origin in ["http://localhost:8080", "https://front.example"] {
        assert_eq!(send(&app, json_post(origin)).await.status, StatusCode::ACCEPTED, "{origin}");
    }
    let read =
        request("GET", "/v1/fits", &[("host", "localhost:8080"), ("origin", "http://evil.example")], Body::empty());
    assert_eq!(send(&app, read).await.status, StatusCode::OK);
}

#[test]
fn listening_on_a_non_loopback_address_without_a_token_logs_a_warning() {
    let dir = TempDir::new("exposed");
    let child = ServeChild::spawn(&dir.0, &["--addr", "0.0.0.0:0"]);
    let warning = child.line(Duration::from_secs(30), |l| l.contains("without a token"));
    let warning: Value = serde_json::from_str(&warning.expect("a warning is logged")).unwrap();
    assert_eq!(warning["level"], "WARN");
}

// ---------------------------------------------------------------------------------------------
// 6. Connection timeouts and cap
// ---------------------------------------------------------------------------------------------

fn short_timeouts(dir: &TempDir, header: Duration, keep_alive: Duration, max_connections: usize) -> Config {
    let mut c = config(dir);
    c.limits.header_read_timeout = header;
    c.limits.keep_alive_timeout = keep_alive;
    c.limits.max_connections = max_connections;
    c
}

/// Read until the server closes the connection (end of stream or reset) within `limit`; the bytes
/// received. Panics if it is still open then.
fn read_until_closed(stream: &mut TcpStream, limit: Duration) -> Vec<u8> {
    let deadline = Instant::now() + limit;
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    loop {
        let left = deadline.checked_duration_since(Instant::now()).expect("the server kept the connection open");
        stream.set_read_timeout(Some(left.max(Duration::from_millis(1)))).unwrap();
        match stream.read(&mut buf) {
            Ok(0) => return got,
            Ok(n) => got.extend_from_slice(&buf[..n]),
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {
                panic!("the server kept the connection open past {limit:?}; got {:?}", String::from_utf8_lossy(&got))
            }
            Err(_) => return got, // reset: closed
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_connections_are_closed_after_their_timeout() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("idle");
        let server =
            Server::start(state(short_timeouts(&dir, Duration::from_secs(1), Duration::from_secs(1), 64))).await;
        let addr = addr_of(&server);
        tokio::task::spawn_blocking(move || {
            // A connection that never sends a byte.
            let mut silent = TcpStream::connect(addr).unwrap();
            assert!(read_until_closed(&mut silent, DEADLINE).is_empty());
            // A kept-alive connection after its response.
            let mut kept = TcpStream::connect(addr).unwrap();
            kept.write_all(b"GET /healthz HTTP/1.1\r\nHost: localhost\r\n\r\n").unwrap();
            let got = String::from_utf8(read_until_closed(&mut kept, DEADLINE)).unwrap();
            assert!(got.starts_with("HTTP/1.1 200"), "{got}");
            assert_eq!(got.matches("HTTP/1.1").count(), 1, "{got}");
        })
        .await
        .unwrap();
        server.stop().await;
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_connection_trickling_its_request_head_is_closed() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("trickle");
        // A long keep-alive timeout: only the header-read timeout can close this connection.
        let server =
            Server::start(state(short_timeouts(&dir, Duration::from_secs(1), Duration::from_secs(60), 64))).await;
        let addr = addr_of(&server);
        tokio::task::spawn_blocking(move || {
            let mut stream = TcpStream::connect(addr).unwrap();
            let mut reader = stream.try_clone().unwrap();
            let closed = std::thread::spawn(move || read_until_closed(&mut reader, DEADLINE));
            stream.write_all(b"GET /healthz HTTP/1.1\r\nHost: localhost\r\n").unwrap();
            let deadline = Instant::now() + DEADLINE;
            let mut i = 0;
            while !closed.is_finished() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(100));
                // Writes fail once the server has closed; the reader sees it either way.
                let _ = stream.write_all(format!("x-trickle-{i}: y\r\n").as_bytes());
                i += 1;
            }
            let got = closed.join().expect("the server closed the connection");
            assert!(!String::from_utf8_lossy(&got).contains("200 OK"), "the trickled request was answered");
        })
        .await
        .unwrap();
        server.stop().await;
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connections_over_the_cap_get_503_and_a_freed_place_is_reused() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("cap");
        let server =
            Server::start(state(short_timeouts(&dir, Duration::from_secs(60), Duration::from_secs(60), 2))).await;
        let addr = addr_of(&server);
        tokio::task::spawn_blocking(move || {
            let held: Vec<TcpStream> = (0..2).map(|_| TcpStream::connect(addr).unwrap()).collect();
            let mut over = TcpStream::connect(addr).unwrap();
            let got = String::from_utf8(read_until_closed(&mut over, DEADLINE)).unwrap();
            assert!(got.starts_with("HTTP/1.1 503"), "{got}");
            assert!(got.contains("too-many-connections"), "{got}");
            drop(held);
            let deadline = Instant::now() + DEADLINE;
            loop {
                let mut stream = TcpStream::connect(addr).unwrap();
                stream.write_all(b"GET /healthz HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n").unwrap();
                let got = String::from_utf8(read_until_closed(&mut stream, DEADLINE)).unwrap();
                if got.starts_with("HTTP/1.1 200") {
                    break;
                }
                assert!(Instant::now() < deadline, "no place was freed: {got}");
                std::thread::sleep(Duration::from_millis(50));
            }
        })
        .await
        .unwrap();
        server.stop().await;
    })
    .await
    .unwrap();
}

// ---------------------------------------------------------------------------------------------
// 10. The CLI on a closed pipe
// ---------------------------------------------------------------------------------------------

#[test]
fn the_cli_exits_quietly_when_its_reader_closes_the_pipe() {
    let flagship = crate::common::fixture_path("flagship.json");
    let cases: [(Vec<&str>, usize); 3] = [
        // Read 80 bytes of a large output (over a pipe's buffer), then close: `| head -c 80`.
        (vec!["openapi"], 80),
        // Close before the command writes anything.
        (vec!["simulate", flagship.to_str().unwrap()], 0),
        (vec!["check", flagship.to_str().unwrap()], 0),
    ];
    for (args, take) in cases {
        let mut child = Command::new(env!("CARGO_BIN_EXE_crashfit"))
            .args(&args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut stdout = child.stdout.take().unwrap();
        let mut head = vec![0u8; take];
        stdout.read_exact(&mut head).unwrap();
        drop(stdout);
        let out = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!stderr.contains("panicked") && !stderr.contains("Broken pipe"), "{args:?}: {stderr}");
        assert_eq!(out.status.code(), Some(0), "{args:?}: {stderr}");
    }
}

// ---------------------------------------------------------------------------------------------
// Shared by the parsing and validation sections below
// ---------------------------------------------------------------------------------------------

/// `crashfit ARGS` with `stdin`: exit code, stdout, stderr.
fn crashfit_cli(args: &[&str], stdin: &str) -> (i32, String, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_crashfit"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(stdin.as_bytes()).unwrap();
    let out = child.wait_with_output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

/// POST `body` to `path` of an in-process router with a JSON content type.
async fn post_json(path: &str, body: impl Into<Body>) -> crate::service::Answer {
    let dir = TempDir::new("hostile");
    let app = app(state(config(&dir)));
    send(&app, request("POST", path, &[("content-type", "application/json"), ("host", "localhost")], body)).await
}

/// The pointers of a 422's problems.
fn pointers(answer: &crate::service::Answer) -> Vec<String> {
    assert_eq!(answer.status, StatusCode::UNPROCESSABLE_ENTITY, "{}", String::from_utf8_lossy(&answer.body));
    answer.json()["errors"].as_array().unwrap().iter().map(|p| p["pointer"].as_str().unwrap().to_string()).collect()
}

/// The pointers `crashfit check` prints (one `pointer: detail` line per problem).
fn check_pointers(stdout: &str) -> Vec<String> {
    stdout.lines().filter_map(|l| l.split_once(": ").map(|(p, _)| p.to_string())).collect()
}

// ---------------------------------------------------------------------------------------------
// 1. Cost is bounded before work starts
// ---------------------------------------------------------------------------------------------

/// A 1.6 kB request that once allocated gigabytes: the flagship with friction 1e-9 (nothing ever stops) simulated for
/// 60 s at a 10 µs step, sampled every 10 µs: 12 million steps and samples.
fn gigabyte_case() -> Value {
    let mut case: Value = serde_json::from_str(&fixture_text("flagship.json")).unwrap();
    case["road"]["friction"] = json!(1e-9);
    case["simulation"] = json!({"max_time_s": 60, "time_step_s": 1e-5, "trajectory_interval_s": 1e-5});
    case
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_small_request_that_would_allocate_gigabytes_is_a_422_naming_its_step_and_interval() {
    let body = serde_json::to_vec(&gigabyte_case()).unwrap();
    assert!(body.len() < 4096, "{} bytes", body.len());
    let answer = post_json("/v1/simulate", body).await;
    let p = pointers(&answer);
    assert!(p.contains(&"/simulation/time_step_s".to_string()), "{p:?}");
    assert!(p.contains(&"/simulation/trajectory_interval_s".to_string()), "{p:?}");
    // The CLI refuses it the same way, before simulating.
    let (code, stdout, _) = crashfit_cli(&["check", "-"], &gigabyte_case().to_string());
    assert_eq!(code, 1, "{stdout}");
    assert!(check_pointers(&stdout).contains(&"/simulation/time_step_s".to_string()), "{stdout}");
    let (code, _, stderr) = crashfit_cli(&["simulate", "-"], &gigabyte_case().to_string());
    assert_eq!(code, 1);
    assert!(stderr.contains("/simulation/time_step_s"), "{stderr}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_long_run_at_the_default_step_names_max_time_and_the_adaptive_integrator_is_budgeted_too() {
    // 2 vehicles × 60 s at the default 1 ms step: 120,002 steps, within the budget; at 0.1 ms
    // 1.2 million, over it, and the default step would fit: the step is named.
    let mut case: Value = serde_json::from_str(&fixture_text("flagship.json")).unwrap();
    case["simulation"] = json!({"max_time_s": 60, "time_step_s": 1e-4, "trajectory_interval_s": 0.01});
    assert_eq!(pointers(&post_json("/v1/simulate", case.to_string()).await), ["/simulation/time_step_s"]);
    // The adaptive integrator is budgeted at its smallest step (0.1 ms): 2 × 60 s is over it, and
    // no step setting helps, so max_time_s is named.
    case["simulation"] = json!({"max_time_s": 60, "integrator": "adaptive"});
    assert_eq!(pointers(&post_json("/v1/simulate", case.to_string()).await), ["/simulation/max_time_s"]);
    // 2 × 60 s sampled every 0.5 ms is 240,002 samples: the interval is named.
    case["simulation"] = json!({"max_time_s": 60, "time_step_s": 5e-4, "trajectory_interval_s": 5e-4});
    assert_eq!(pointers(&post_json("/v1/simulate", case.to_string()).await), ["/simulation/trajectory_interval_s"]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fits_and_studies_are_held_to_the_same_budget_and_the_limits_document_serves_it() {
    let mut fit: Value = serde_json::from_str(&fixture_text("fit_paper_steering_free.json")).unwrap();
    fit["simulation"] = json!({"time_step_s": 1e-5});
    assert!(pointers(&post_json("/v1/fits", fit.to_string()).await).contains(&"/simulation/time_step_s".to_string()));
    let mut study: Value = serde_json::from_str(&fixture_text("studies/figure3.json")).unwrap();
    study["case"]["simulation"] = json!({"max_time_s": 60, "time_step_s": 1e-5});
    assert!(pointers(&post_json("/v1/studies", study.to_string()).await)
        .contains(&"/case/simulation/time_step_s".to_string()));
    let dir = TempDir::new("limits");
    let app = app(state(config(&dir)));
    let limits = send(&app, request("GET", "/v1/limits", &[("host", "localhost")], Body::empty())).await.json();
    assert_eq!(limits["simulation"]["max_simulated_steps"], json!(crashfit::case::MAX_SIMULATED_STEPS));
    assert_eq!(limits["simulation"]["max_trajectory_samples"], json!(crashfit::case::MAX_TRAJECTORY_SAMPLES));
    assert_eq!(limits["simulation"]["max_response_bytes"], json!(32 << 20));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_result_over_the_response_cap_is_a_422_naming_the_trajectory_interval() {
    let dir = TempDir::new("response-cap");
    let mut config = config(&dir);
    config.limits.max_response_bytes = 10_000;
    let app = app(state(config));
    let answer = send(
        &app,
        request(
            "POST",
            "/v1/simulate",
            &[("content-type", "application/json"), ("host", "localhost")],
            fixture_text("flagship.json"),
        ),
    )
    .await;
    assert_eq!(pointers(&answer), ["/simulation/trajectory_interval_s"]);
}

/// A fit's or a study's stored result is held to the same cap: over it, the job fails with a
/// message naming the flag, instead of storing and serving an unbounded document.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_result_over_the_response_cap_fails_naming_the_cap() {
    let dir = TempDir::new("job-response-cap");
    let mut config = config(&dir);
    config.limits.max_response_bytes = 2_000;
    let app = app(state(config));
    let headers = [("content-type", "application/json"), ("host", "localhost")];
    let study =
        send(&app, request("POST", "/v1/studies?wait=true", &headers, fixture_text("studies/figure3.json"))).await;
    assert_eq!(study.status, StatusCode::OK);
    let study = study.json();
    assert_eq!(study["status"], "failed", "{study}");
    assert!(study["detail"].as_str().unwrap().contains("--max-response-bytes of 2000"), "{study}");
    let fit = send(&app, request("POST", "/v1/fits?wait=true", &headers, case_body(&skid_fit(200)))).await.json();
    assert_eq!(fit["status"], "failed", "{fit}");
    assert!(fit["detail"].as_str().unwrap().contains("--max-response-bytes"), "{fit}");
}

// ---------------------------------------------------------------------------------------------
// 7. One parser: duplicate keys and trailing characters
// ---------------------------------------------------------------------------------------------

fn duplicate_friction() -> String {
    let text = fixture_text("flagship.json");
    assert!(text.contains("\"friction\": 0.75"));
    text.replacen("\"friction\": 0.75", "\"friction\": 0.75, \"friction\": 1.5", 1)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_duplicate_key_is_an_error_naming_it_in_the_cli_and_the_server() {
    let answer = post_json("/v1/simulate", duplicate_friction()).await;
    assert_eq!(pointers(&answer), ["/road/friction"]);
    let detail = answer.json()["errors"][0]["detail"].as_str().unwrap().to_string();
    assert!(detail.contains("duplicate key `friction`") && detail.contains("line 5"), "{detail}");
    for command in ["check", "simulate"] {
        let (code, stdout, stderr) = crashfit_cli(&[command, "-"], &duplicate_friction());
        assert_eq!(code, 1, "{command}: {stdout}{stderr}");
        assert!(
            format!("{stdout}{stderr}").contains("/road/friction: duplicate key `friction`"),
            "{command}: {stdout}{stderr}"
        );
    }
    // Nested in an array, in a study and in an analysis request.
    let study =
        fixture_text("studies/figure3.json").replacen("\"mass_kg\": 1361.0", "\"mass_kg\": 1361.0, \"mass_kg\": 1", 1);
    assert_eq!(pointers(&post_json("/v1/studies", study.clone()).await), ["/case/vehicles/0/mass_kg"]);
    let (code, _, stderr) = crashfit_cli(&["study", "-"], &study);
    assert_eq!(code, 1);
    assert!(stderr.contains("/case/vehicles/0/mass_kg: duplicate key"), "{stderr}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn trailing_characters_are_an_error_with_their_position_in_the_cli_and_the_server() {
    let text = format!("{}}} trailing", fixture_text("flagship.json").trim_end());
    let lines = text.lines().count();
    let answer = post_json("/v1/simulate", text.clone()).await;
    assert_eq!(answer.status, StatusCode::BAD_REQUEST);
    let problem = answer.json();
    assert_eq!(problem["line"], json!(lines));
    assert!(problem["detail"].as_str().unwrap().contains("trailing characters"), "{problem}");
    for command in ["check", "simulate", "fit"] {
        let (code, stdout, stderr) = crashfit_cli(&[command, "-"], &text);
        assert_eq!(code, 1, "{command}: {stdout}{stderr}");
        assert!(
            format!("{stdout}{stderr}").contains(&format!("trailing characters at line {lines}")),
            "{command}: {stdout}{stderr}"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// 8. `check` runs every validation `simulate` runs, the collision geometry included
// ---------------------------------------------------------------------------------------------

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_impulse_point_far_outside_both_vehicles_is_refused_by_check_and_simulate_naming_it() {
    for point in [json!([500, 500]), json!([1e6, -1e6])] {
        let mut case: Value = serde_json::from_str(&fixture_text("flagship.json")).unwrap();
        case["collision"]["point_m"] = point.clone();
        let answer = post_json("/v1/simulate", case.to_string()).await;
        assert_eq!(pointers(&answer), ["/collision/point_m"], "{point}");
        let (code, stdout, _) = crashfit_cli(&["check", "-"], &case.to_string());
        assert_eq!(code, 1, "{point}: {stdout}");
        assert_eq!(check_pointers(&stdout), ["/collision/point_m"], "{point}: {stdout}");
        let (code, _, stderr) = crashfit_cli(&["simulate", "-"], &case.to_string());
        assert_eq!(code, 1, "{point}: {stderr}");
        assert!(stderr.contains("/collision/point_m"), "{point}: {stderr}");
    }
}

#[test]
fn every_shipped_case_passes_check() {
    for name in crate::common::case_fixture_names() {
        let (code, stdout, stderr) = crashfit_cli(&["check", "-"], &fixture_text(&name));
        assert_eq!(code, 0, "{name}: {stdout}{stderr}");
    }
}

#[test]
fn a_collision_failure_names_the_most_specific_field() {
    use crashfit::case::collision_error_pointer;
    use crashfit::collision::{CollisionError, Invariant};
    let case = Case::try_from(fixture_spec("flagship.json")).unwrap();
    let invalid = |vehicle, field| CollisionError::InvalidInput { vehicle, field, reason: "test" };
    assert_eq!(collision_error_pointer(&case, &invalid(Some(1), "mass_kg")), "/vehicles/1/mass_kg");
    assert_eq!(collision_error_pointer(&case, &invalid(None, "restitution")), "/collision/restitution");
    let energy_gain = CollisionError::Invalid(Invariant::EnergyGain.into());
    assert_eq!(collision_error_pointer(&case, &energy_gain), "/collision/impulse_ratio");
    let restitution = CollisionError::Invalid(Invariant::NormalRestitution.into());
    assert_eq!(collision_error_pointer(&case, &restitution), "/collision/restitution");
}

// ---------------------------------------------------------------------------------------------
// 9. `crashfit check` reports every problem, as the server does
// ---------------------------------------------------------------------------------------------

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn check_lists_an_unknown_key_and_a_negative_mass_together_as_the_server_does() {
    let mut case: Value = serde_json::from_str(&fixture_text("flagship.json")).unwrap();
    case["bogus"] = json!(1);
    case["vehicles"][0]["mass_kg"] = json!(-1);
    case["vehicles"][1]["colour"] = json!("red");
    let server = pointers(&post_json("/v1/simulate", case.to_string()).await);
    let (code, stdout, stderr) = crashfit_cli(&["check", "-"], &case.to_string());
    assert_eq!(code, 1, "{stdout}{stderr}");
    let cli = check_pointers(&stdout);
    for expected in ["/bogus", "/vehicles/0/mass_kg", "/vehicles/1/colour"] {
        assert!(cli.contains(&expected.to_string()), "{expected} not in {cli:?}");
    }
    let (mut cli_sorted, mut server_sorted) = (cli.clone(), server.clone());
    cli_sorted.sort();
    server_sorted.sort();
    assert_eq!(cli_sorted, server_sorted);
    assert!(stderr.contains(&format!("{} problem(s) found", cli.len())), "{stderr}");
}

// ---------------------------------------------------------------------------------------------
// 12. Smaller items: the size of a 422, and 1-based columns
// ---------------------------------------------------------------------------------------------

/// A document with thousands of bad entries gets a 422 listing the first 100 problems and
/// counting all of them, not an answer larger than the request (it was 3 MB for 25,000 bad poses).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_422_lists_at_most_100_problems_and_counts_them_all() {
    let dir = TempDir::new("problem-cap");
    let app = app(state(config(&dir)));
    let mut case: Value = serde_json::from_str(&fixture_text("flagship.json")).unwrap();
    case["evidence"] = json!({ "rest": vec![json!({ "vehicle": "nobody", "position_m": [0.0, 0.0] }); 5000] });
    let headers = [("content-type", "application/json"), ("host", "localhost")];
    let answer = send(&app, request("POST", "/v1/simulate", &headers, case.to_string())).await;
    assert_eq!(answer.status, StatusCode::UNPROCESSABLE_ENTITY);
    assert!(answer.body.len() < 20_000, "{} bytes", answer.body.len());
    let problem = answer.json();
    assert_eq!(problem["errors"].as_array().unwrap().len(), crashfit::service::error::MAX_LISTED_PROBLEMS);
    assert!(problem["detail"].as_str().unwrap().starts_with("5000 problem(s); the first 100"), "{problem}");
    assert_eq!(problem["errors"][0]["pointer"], "/evidence/rest/0/vehicle");
}

/// An empty body is malformed at line 1, column 1: columns are 1-based, as documented.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_empty_body_is_malformed_at_line_1_column_1() {
    let dir = TempDir::new("empty-body");
    let app = app(state(config(&dir)));
    let headers = [("content-type", "application/json"), ("host", "localhost")];
    let answer = send(&app, request("POST", "/v1/simulate", &headers, "")).await;
    assert_eq!(answer.status, StatusCode::BAD_REQUEST);
    let problem = answer.json();
    assert_eq!((problem["line"].clone(), problem["column"].clone()), (json!(1), json!(1)), "{problem}");
}
