//! The web page end to end, in headless Chromium driven over WebDriver: load the flagship scene,
//! see both vehicles and the evidence, see a bad value's error next to its field, change a speed
//! and see the simulated rest pose move, run a small fit and compare the fitted speeds on the
//! page with the API's report, run a short uncertainty run and see its intervals, histograms,
//! speed scatter and rest spread, and check that the page fetched nothing from another origin.
//!
//! The browser test needs Debian's `chromium` and `chromium-driver` (`/usr/bin/chromium`,
//! `/usr/bin/chromedriver`; `CRASHFIT_CHROMEDRIVER` names another driver), so it is `#[ignore]`d:
//! a plain `cargo test` counts it as ignored (and says `SKIPPED` on stderr when the browser is
//! missing). Run it with `cargo test --release --test it web -- --include-ignored`; with
//! `CRASHFIT_REQUIRE_BROWSER=1` (as `.ci/run` sets) a missing browser fails the run instead.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use axum::body::Body;
use axum::http::{header, Request, StatusCode};
use crashfit::service::{self, AppState, Config};
use fantoccini::{Client, ClientBuilder, Locator};
use serde_json::{json, Value};
use tower::ServiceExt;

use crate::common::fixture_text;
use crate::service::TempDir;

/// The whole test runs under this bound; it normally takes 20–40 s.
const TEST_TIMEOUT: Duration = Duration::from_secs(240);
/// Longest wait for one thing on the page (the fit has its own, longer, bound).
const STEP_TIMEOUT: Duration = Duration::from_secs(20);
const FIT_TIMEOUT: Duration = Duration::from_secs(90);
const CHROMIUM: &str = "/usr/bin/chromium";
const CHROMEDRIVER: &str = "/usr/bin/chromedriver";
/// The example case the test drives: two vehicles, evidence of every drawn kind, a 200-evaluation fit.
const FIXTURE: &str = "flagship_scene";

/// A child process killed (and reaped) on drop.
struct ChildGuard(Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A scratch directory removed on drop.
/// Where the test leaves its screenshots: `target/web-e2e/`.
fn output_dir() -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).parent().expect("target dir").join("web-e2e");
    std::fs::create_dir_all(&dir).expect("output dir");
    dir
}

/// A server on 127.0.0.1:0 in this process, with its store in a scratch directory.
struct TestServer {
    base: String,
    stop: tokio::sync::oneshot::Sender<()>,
    task: tokio::task::JoinHandle<Result<(), service::ServiceError>>,
    _data: TempDir,
}

impl TestServer {
    async fn start(label: &str, token: Option<&str>) -> Self {
        let data = TempDir::new(label);
        let mut config = Config::new(&data.0);
        config.limits.workers = 1;
        config.token = token.map(str::to_string);
        let state = AppState::open(config).expect("state opens");
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr: SocketAddr = listener.local_addr().unwrap();
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(service::serve_until(listener, state, async move {
            let _ = stopped.await;
        }));
        Self { base: format!("http://{addr}"), stop, task, _data: data }
    }

    async fn stop(self) {
        let _ = self.stop.send(());
        tokio::time::timeout(Duration::from_secs(6), self.task).await.expect("server stops").unwrap().unwrap();
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).expect("a free port").port()
}

/// Start chromedriver on a free loopback port and wait until it answers.
async fn start_chromedriver(path: &Path, http: &reqwest::Client) -> (ChildGuard, String) {
    let port = free_port();
    let child = Command::new(path)
        .arg(format!("--port={port}"))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {}: {e}", path.display()));
    let guard = ChildGuard(child);
    let url = format!("http://127.0.0.1:{port}");
    let start = Instant::now();
    loop {
        if let Ok(r) = http.get(format!("{url}/status")).send().await {
            if r.status().is_success() {
                break;
            }
        }
        assert!(start.elapsed() < STEP_TIMEOUT, "chromedriver did not answer on {url} within {STEP_TIMEOUT:?}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    (guard, url)
}

async fn start_browser(driver_url: &str, profile: &Path) -> Client {
    let args = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--window-size=1280,800",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([format!("--user-data-dir={}", profile.display())])
    .collect::<Vec<_>>();
    let caps = json!({
        "browserName": "chrome",
        "goog:chromeOptions": { "binary": CHROMIUM, "args": args }
    });
    let caps = caps.as_object().expect("an object").clone();
    let connector = hyper_util::client::legacy::connect::HttpConnector::new();
    ClientBuilder::new(connector).capabilities(caps).connect(driver_url).await.expect("a WebDriver session")
}

/// Positions that agree up to float parsing: serde_json's default parser may land one ulp off the
/// browser's, so the page's case and the test's copy of it can differ in the last bit.
fn assert_close(shown: [f64; 2], expected: [f64; 2], what: &str) {
    let off = (shown[0] - expected[0]).hypot(shown[1] - expected[1]);
    assert!(off < 1e-9, "{what}: the page shows {shown:?}, the API computes {expected:?}");
}

fn truthy(v: &Value) -> bool {
    !matches!(v, Value::Null | Value::Bool(false)) && v != &json!(0) && v != &json!("")
}

/// Run `script` (a function body that returns a value) until its value is truthy.
async fn wait_js(c: &Client, what: &str, script: &str, timeout: Duration) -> Value {
    let start = Instant::now();
    loop {
        let v = c.execute(script, vec![]).await.unwrap_or_else(|e| panic!("script for {what} failed: {e}"));
        if truthy(&v) {
            return v;
        }
        if start.elapsed() > timeout {
            let errors = c
                .execute("return document.getElementById('general-errors').textContent", vec![])
                .await
                .unwrap_or(Value::Null);
            panic!("timed out after {timeout:?} waiting for {what}; last value {v}; the page's errors: {errors}");
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// How many diagram items of each `data-kind` (and vehicle) the page draws.
async fn drawn(c: &Client) -> Value {
    c.execute(
        "const counts = {};
         for (const n of document.querySelectorAll('#scene [data-kind]')) {
           const key = n.dataset.kind + (n.dataset.vehicle ? ':' + n.dataset.vehicle : '');
           counts[key] = (counts[key] || 0) + 1;
         }
         return counts;",
        vec![],
    )
    .await
    .expect("counts")
}

fn count(counts: &Value, key: &str) -> u64 {
    counts[key].as_u64().unwrap_or(0)
}

/// The simulated rest position the diagram shows for `vehicle`, m.
async fn shown_rest(c: &Client, vehicle: &str) -> [f64; 2] {
    // One script, so that a re-render cannot happen between reading x and y.
    let script = format!(
        "const r = document.querySelector('#scene [data-kind=sim-rest][data-vehicle={vehicle}]');
         return r ? [Number(r.dataset.x), Number(r.dataset.y)] : null"
    );
    let v = c.execute(&script, vec![]).await.expect("script runs");
    let xy = v.as_array().unwrap_or_else(|| panic!("no simulated rest pose of {vehicle} drawn"));
    [xy[0].as_f64().unwrap(), xy[1].as_f64().unwrap()]
}

async fn set_number(c: &Client, id: &str, value: &str) {
    let input = c.find(Locator::Id(id)).await.unwrap_or_else(|e| panic!("no field #{id}: {e}"));
    input.clear().await.expect("clear");
    input.send_keys(value).await.expect("type");
}

/// The simulation the page should show, from the API itself.
async fn api_rest(http: &reqwest::Client, base: &str, case: &Value, vehicle: &str) -> [f64; 2] {
    let result: Value = http
        .post(format!("{base}/v1/simulate"))
        .json(case)
        .send()
        .await
        .unwrap()
        .error_for_status()
        .unwrap()
        .json()
        .await
        .unwrap();
    let run = result["vehicles"].as_array().unwrap().iter().find(|v| v["vehicle"] == vehicle).expect("vehicle");
    [run["rest"]["position_m"][0].as_f64().unwrap(), run["rest"]["position_m"][1].as_f64().unwrap()]
}

/// The JSON answer of a request that must succeed.
async fn json_of(request: reqwest::RequestBuilder) -> Value {
    request.send().await.unwrap().error_for_status().unwrap().json().await.unwrap()
}

async fn until_simulated(c: &Client, what: &str) {
    wait_js(c, what, "return document.getElementById('scene').dataset.simulation === 'done' && document.getElementById('sim-status').textContent === 'up to date'", STEP_TIMEOUT).await;
}

// ---------------------------------------------------------------------------------------------
// The routes, in process: these run with or without a browser.
// ---------------------------------------------------------------------------------------------

async fn fetch(app: &axum::Router, uri: &str, token: Option<&str>) -> (StatusCode, String, String) {
    let mut req = Request::get(uri);
    if let Some(t) = token {
        req = req.header(header::AUTHORIZATION, format!("Bearer {t}"));
    }
    let res = app.clone().oneshot(req.body(Body::empty()).unwrap()).await.unwrap();
    let status = res.status();
    let ct = res.headers().get(header::CONTENT_TYPE).and_then(|v| v.to_str().ok()).unwrap_or("").to_string();
    let body = axum::body::to_bytes(res.into_body(), usize::MAX).await.unwrap();
    (status, ct, String::from_utf8(body.to_vec()).unwrap())
}

#[tokio::test]
async fn the_page_and_its_files_are_served_with_their_media_types() {
    let data = TempDir::new("routes");
    let app = service::app(AppState::open(Config::new(&data.0)).expect("state opens"));
    let (status, ct, html) = fetch(&app, "/", None).await;
    assert_eq!((status, ct.as_str()), (StatusCode::OK, "text/html; charset=utf-8"));
    assert!(html.contains(r#"<script type="module" src="/web/app.js">"#), "{html}");
    for (file, media) in [("app.js", "text/javascript"), ("scene.js", "text/javascript"), ("style.css", "text/css")] {
        let (status, ct, body) = fetch(&app, &format!("/web/{file}"), None).await;
        assert_eq!(status, StatusCode::OK, "{file}");
        assert!(ct.starts_with(media), "{file}: {ct}");
        let on_disk = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("web").join(file)).unwrap();
        assert_eq!(body, on_disk, "{file} is served as it is in web/");
    }
    let (status, ct, body) = fetch(&app, "/web/secrets.txt", None).await;
    assert_eq!((status, ct.as_str()), (StatusCode::NOT_FOUND, "application/problem+json"), "{body}");
}

#[tokio::test]
async fn fixtures_are_listed_and_served_as_shipped() {
    let data = TempDir::new("fixtures");
    let app = service::app(AppState::open(Config::new(&data.0)).expect("state opens"));
    let (status, _, body) = fetch(&app, "/v1/fixtures", None).await;
    assert_eq!(status, StatusCode::OK, "{body}");
    let items: Value = serde_json::from_str::<Value>(&body).unwrap()["items"].clone();
    let items = items.as_array().expect("a list");
    assert!(items.len() >= 5, "{body}");
    let scene = items.iter().find(|f| f["name"] == FIXTURE).expect("the flagship scene is offered");
    assert_eq!(
        (&scene["has_evidence"], &scene["has_fit"], &scene["vehicles"]),
        (&json!(true), &json!(true), &json!(2))
    );
    let flagship = items.iter().find(|f| f["name"] == "flagship").expect("the flagship is offered");
    assert_eq!((&flagship["has_evidence"], &flagship["has_fit"]), (&json!(false), &json!(false)));
    for item in items {
        let name = item["name"].as_str().unwrap();
        let (status, ct, text) = fetch(&app, &format!("/v1/fixtures/{name}"), None).await;
        assert_eq!((status, ct.as_str()), (StatusCode::OK, "application/json"), "{name}");
        assert_eq!(text, fixture_text(&format!("{name}.json")), "{name} is the file in fixtures/");
        let case: Value = serde_json::from_str(&text).unwrap();
        assert_eq!(item["title"], case["name"], "{name}");
    }
    let (status, ct, body) = fetch(&app, "/v1/fixtures/..%2Fsecrets", None).await;
    assert_eq!((status, ct.as_str()), (StatusCode::NOT_FOUND, "application/problem+json"), "{body}");
    assert!(body.contains("GET /v1/fixtures lists them"), "{body}");
}

#[tokio::test]
async fn with_a_token_the_page_stays_open_and_the_fixtures_need_it() {
    let data = TempDir::new("token");
    let mut config = Config::new(&data.0);
    config.token = Some("s3cret".into());
    let app = service::app(AppState::open(config).expect("state opens"));
    assert_eq!(fetch(&app, "/", None).await.0, StatusCode::OK);
    assert_eq!(fetch(&app, "/web/app.js", None).await.0, StatusCode::OK);
    assert_eq!(fetch(&app, "/v1/fixtures", None).await.0, StatusCode::UNAUTHORIZED);
    assert_eq!(fetch(&app, &format!("/v1/fixtures/{FIXTURE}"), None).await.0, StatusCode::UNAUTHORIZED);
    assert_eq!(fetch(&app, "/v1/fixtures", Some("s3cret")).await.0, StatusCode::OK);
    assert_eq!(fetch(&app, &format!("/v1/fixtures/{FIXTURE}"), Some("s3cret")).await.0, StatusCode::OK);
}

/// The problems the validation finds in `doc`, as pointers.
fn problem_pointers(doc: &Value) -> Vec<String> {
    let spec = crashfit::case::parse_case(&doc.to_string()).unwrap_or_else(|e| panic!("{e}"));
    match crashfit::case::Case::try_from(spec) {
        Ok(_) => Vec::new(),
        Err(problems) => problems.0.into_iter().map(|p| p.pointer).collect(),
    }
}

#[tokio::test]
async fn the_limits_the_page_reads_are_the_ones_the_validation_applies() {
    let data = TempDir::new("limits");
    let mut config = Config::new(&data.0);
    config.limits.max_fit_evaluations = 5_000;
    config.token = Some("s3cret".into());
    let app = service::app(AppState::open(config).expect("state opens"));
    assert_eq!(fetch(&app, "/v1/limits", None).await.0, StatusCode::UNAUTHORIZED);
    let (status, ct, body) = fetch(&app, "/v1/limits", Some("s3cret")).await;
    assert_eq!((status, ct.as_str()), (StatusCode::OK, "application/json"), "{body}");
    let limits: Value = serde_json::from_str(&body).unwrap();
    // The fit budget: the library's range and default, capped by the server's option.
    assert_eq!(limits["fit"]["max_evaluations"], json!({ "min": 10.0, "max": 5000.0, "default": 60000.0 }));
    assert_eq!(
        limits["fit"]["time_limit_s"],
        json!({ "min": 0.0, "max": 120.0, "min_exclusive": true, "default": 60.0 })
    );

    // Every case range: its ends pass the validation, a step beyond fails at that field.
    let mut base: Value = serde_json::from_str(&fixture_text(&format!("{FIXTURE}.json"))).unwrap();
    base["motion"][0]["after_impact"]["steering_wheel_deg"] = json!([[0.0, 0.0]]);
    let mut brach = base.clone();
    brach["collision"]["model"] = json!("brach");
    let mut fraction = brach.clone();
    fraction["collision"]["impulse_ratio"] = json!({ "fraction_of_critical": 0.5 });
    let case = &limits["case"];
    let checks = [
        ("/motion/0/at_impact/speed_mps", &case["speed_mps"], &base),
        ("/motion/1/at_impact/yaw_rate_dps", &case["yaw_rate_dps"], &base),
        ("/motion/0/at_impact/heading_deg", &case["angle_deg"], &base),
        ("/collision/normal_deg", &case["angle_deg"], &base),
        ("/motion/0/after_impact/steering_wheel_deg/0/1", &case["angle_deg"], &base),
        ("/motion/0/after_impact/steering_wheel_deg/0/0", &case["steering_time_s"], &base),
        ("/collision/restitution", &case["restitution"], &base),
        ("/collision/impulse_ratio", &case["impulse_ratio"]["kudlich_slibar"], &base),
        ("/collision/impulse_ratio", &case["impulse_ratio"]["brach"], &brach),
        ("/collision/impulse_ratio/fraction_of_critical", &case["fraction_of_critical"], &fraction),
        ("/motion/1/after_impact/brake_factors/rear_left", &case["brake_factor"], &base),
    ];
    for (pointer, range, doc) in checks {
        let (min, max) = (range["min"].as_f64().unwrap(), range["max"].as_f64().unwrap());
        assert!(min < max && range.get("min_exclusive").is_none(), "{pointer}: {range}");
        let step = (max - min) * 1e-3;
        for (value, valid) in [(min, true), (max, true), (min - step, false), (max + step, false)] {
            let mut doc = doc.clone();
            *doc.pointer_mut(pointer).unwrap_or_else(|| panic!("{pointer} not in the case")) = json!(value);
            let problems = problem_pointers(&doc);
            assert_eq!(!problems.iter().any(|p| p == pointer), valid, "{pointer} = {value}: {problems:?}");
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The page in a browser
// ---------------------------------------------------------------------------------------------

fn chromedriver() -> Option<PathBuf> {
    let path = std::env::var_os("CRASHFIT_CHROMEDRIVER").map_or_else(|| PathBuf::from(CHROMEDRIVER), PathBuf::from);
    (path.exists() && Path::new(CHROMIUM).exists()).then_some(path)
}

/// `CRASHFIT_REQUIRE_BROWSER=1`: a missing browser is a failure, not a skip (CI).
fn browser_required() -> bool {
    std::env::var("CRASHFIT_REQUIRE_BROWSER").as_deref() == Ok("1")
}

const BROWSER_MISSING: &str =
    "web page test: chromium/chromedriver not found (apt-get install chromium chromium-driver)";

/// Says on stderr, past the test harness's capture, that the browser test cannot run here; with
/// `CRASHFIT_REQUIRE_BROWSER=1` fails instead.
fn report_missing_browser() {
    if browser_required() {
        panic!("{BROWSER_MISSING}, and CRASHFIT_REQUIRE_BROWSER=1 requires it");
    }
    use std::io::Write;
    // Written to the stream itself: `eprintln!` output of a passing test is captured and never shown.
    let _ = writeln!(std::io::stderr(), "SKIPPED: {BROWSER_MISSING}");
}

/// The browser test is ignored by default; when this machine could not run it anyway, say so.
#[test]
fn browser_test_availability() {
    if chromedriver().is_none() {
        report_missing_browser();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs Chromium and chromedriver: run with -- --include-ignored (CRASHFIT_REQUIRE_BROWSER=1: a missing browser fails)"]
async fn the_page_shows_the_scene_resimulates_edits_and_fits() {
    let Some(driver) = chromedriver() else {
        report_missing_browser();
        return;
    };
    tokio::time::timeout(TEST_TIMEOUT, drive(&driver)).await.expect("the browser test finishes in time");
}

async fn drive(driver: &Path) {
    let started = Instant::now();
    let profile = TempDir::new("profile");
    let server = TestServer::start("data", None).await;
    let base = server.base.clone();
    let http = reqwest::Client::new();
    let (_driver, driver_url) = start_chromedriver(driver, &http).await;
    let c = start_browser(&driver_url, &profile.0).await;
    let out = output_dir();

    // Load the page and the flagship scene.
    c.goto(&format!("{base}/")).await.expect("the page loads");
    wait_js(
        &c,
        "the example list",
        &format!("return !!document.querySelector('#fixture-select option[value={FIXTURE}]')"),
        STEP_TIMEOUT,
    )
    .await;
    // The page opens on the first example; let that finish before loading ours.
    wait_js(&c, "the first example", "return document.getElementById('case-name').dataset.loads", STEP_TIMEOUT).await;
    until_simulated(&c, "the first example's simulation").await;
    load_example(&c, FIXTURE).await;

    // Both vehicles simulated, and every evidence item of the case drawn.
    let case: Value = serde_json::from_str(&fixture_text(&format!("{FIXTURE}.json"))).unwrap();
    let counts = drawn(&c).await;
    for v in ["expedition", "e250"] {
        assert!(count(&counts, &format!("sim-outline:{v}")) >= 3, "outlines along {v}'s path: {counts}");
        assert_eq!(count(&counts, &format!("sim-rest:{v}")), 1, "{counts}");
        assert_eq!(count(&counts, &format!("sim-path:{v}")), 1, "{counts}");
        assert_eq!(count(&counts, &format!("sim-impact:{v}")), 1, "{counts}");
    }
    assert!(count(&counts, "sim-mark:e250") >= 1, "simulated tyre marks: {counts}");
    let evidence = &case["evidence"];
    let items = |kind: &str| evidence[kind].as_array().map_or(0, Vec::len) as u64;
    let total = |prefix: &str| {
        counts
            .as_object()
            .unwrap()
            .iter()
            .filter(|(k, _)| k.starts_with(prefix))
            .map(|(_, n)| n.as_u64().unwrap())
            .sum::<u64>()
    };
    assert_eq!(total("evidence-rest"), items("rest"), "{counts}");
    assert_eq!(total("evidence-intermediate"), items("intermediate"), "{counts}");
    assert_eq!(total("evidence-mark"), items("tire_marks"), "{counts}");
    assert_eq!(count(&counts, "evidence-poi"), 1, "{counts}");
    assert_eq!(count(&counts, "scale-bar"), 1, "{counts}");
    assert_eq!(count(&counts, "north-arrow"), 1, "{counts}");
    assert!(
        items("rest") > 0 && items("intermediate") > 0 && items("tire_marks") > 0,
        "the fixture has every kind of evidence"
    );
    // What the page shows is what the API computes for the case.
    let rest_before = shown_rest(&c, "expedition").await;
    assert_close(rest_before, api_rest(&http, &base, &case, "expedition").await, "first simulation");
    c.screenshot().await.map(|png| std::fs::write(out.join("loaded.png"), png)).expect("screenshot").unwrap();

    // A value out of range: the server's 422 is shown next to the field its pointer names.
    set_number(&c, "f-collision-restitution", "5").await;
    let message = wait_js(
        &c,
        "the restitution error",
        "return document.getElementById('f-collision-restitution-error').textContent",
        STEP_TIMEOUT,
    )
    .await;
    assert!(message.as_str().unwrap().contains('5'), "the error names the value: {message}");
    let invalid = c.find(Locator::Id("f-collision-restitution")).await.unwrap().attr("aria-invalid").await.unwrap();
    assert_eq!(invalid.as_deref(), Some("true"));
    set_number(&c, "f-collision-restitution", "0.1").await;
    until_simulated(&c, "the corrected case").await;
    let cleared =
        c.execute("return document.getElementById('f-collision-restitution-error').textContent", vec![]).await.unwrap();
    assert_eq!(cleared, json!(""), "the error goes once the value is valid");

    // A new speed (km/h, the SI display) moves the simulated rest pose, to where the API puts it.
    let mut edited = case.clone();
    edited["motion"][0]["at_impact"]["speed_mps"] = json!(100.0 / 3.6);
    edited["collision"]["restitution"] = json!(0.1);
    let expected = api_rest(&http, &base, &edited, "expedition").await;
    set_number(&c, "f-motion-0-at_impact-speed_mps", "100").await;
    // Typing may simulate intermediate values first; wait for the one of the whole entry.
    let moved = format!(
        "const r = document.querySelector('#scene [data-kind=sim-rest][data-vehicle=expedition]');
         return r && Math.abs(Number(r.dataset.x) - {}) < 1e-6 && Math.abs(Number(r.dataset.y) - {}) < 1e-6
           && document.getElementById('sim-status').textContent === 'up to date'",
        expected[0], expected[1]
    );
    wait_js(&c, "the rest pose to move to the API's answer for 100 km/h", &moved, STEP_TIMEOUT).await;
    let rest_after = shown_rest(&c, "expedition").await;
    assert_close(rest_after, expected, "the page simulated the edited case");
    let travel = (rest_after[0] - rest_before[0]).hypot(rest_after[1] - rest_before[1]);
    assert!(travel > 1.0, "a faster Expedition ends elsewhere: moved {travel} m");

    // Fit: progress is shown while it runs, then the fitted parameters, ranges and residuals.
    c.find(Locator::Id("fit-start")).await.unwrap().click().await.expect("start the fit");
    wait_js(&c, "the fit to finish", "return document.getElementById('fit-status').dataset.status === 'done' && !document.getElementById('fit-result').hidden", FIT_TIMEOUT).await;
    let id = c.find(Locator::Id("fit-id")).await.unwrap().text().await.unwrap();
    let fit = json_of(http.get(format!("{base}/v1/fits/{id}"))).await;
    assert_eq!(fit["status"], "done", "{fit}");
    let report = &fit["report"];
    let evaluations = c.find(Locator::Id("fit-evaluations")).await.unwrap().text().await.unwrap();
    assert!(evaluations.starts_with(&report["evaluations"].to_string()), "{evaluations} vs {}", report["evaluations"]);
    for p in report["params"].as_array().unwrap() {
        let vehicle = p["vehicle"].as_str().unwrap();
        let cell = c
            .find(Locator::Css(&format!(
                "#fit-params tr[data-param=speed_mps][data-vehicle={vehicle}] td[data-field=value]"
            )))
            .await
            .unwrap_or_else(|e| panic!("no fitted speed for {vehicle}: {e}"));
        let value: f64 = cell.attr("data-value").await.unwrap().expect("data-value").parse().unwrap();
        let best = p["value"].as_f64().unwrap();
        assert!((value - best).abs() <= 1e-12 * best.abs(), "{vehicle}: the page shows {value}, the report {best}");
        let text = cell.text().await.unwrap();
        assert!(text.starts_with(&format!("{:.2} km/h", best * 3.6)), "{vehicle}: shown as {text:?}");
    }
    let residual_rows = c.find_all(Locator::Css("#fit-residuals tbody tr")).await.unwrap().len();
    assert_eq!(residual_rows, report["residuals"].as_array().unwrap().len());
    let ranges = c.find_all(Locator::Css("#fit-params td[data-field=range]")).await.unwrap();
    assert_eq!(ranges.len(), report["near_optimal"]["ranges"].as_array().unwrap().len());
    // The scene now shows the fitted case.
    let fitted_rest = &report["result"]["vehicles"][0]["rest"]["position_m"];
    let fitted_rest = [fitted_rest[0].as_f64().unwrap(), fitted_rest[1].as_f64().unwrap()];
    assert_close(shown_rest(&c, "expedition").await, fitted_rest, "the fitted scene");
    c.screenshot().await.map(|png| std::fs::write(out.join("screenshot.png"), png)).expect("screenshot").unwrap();

    // Uncertainty: a short run of the fitted case, its progress, then the interval table, a
    // histogram per parameter, the joint scatter of the two speeds and the rest spread on the
    // scene, each as the API's report has it.
    {
        set_number(&c, "unc-max-evaluations", "1000").await;
        c.find(Locator::Id("unc-start")).await.unwrap().click().await.expect("start the uncertainty run");
        let finished = "return document.getElementById('unc-status').dataset.status === 'done'
                      && !document.getElementById('unc-result').hidden";
        wait_js(&c, "the uncertainty run to finish", finished, FIT_TIMEOUT).await;
        let id = c.find(Locator::Id("unc-id")).await.unwrap().text().await.unwrap();
        let posterior = json_of(http.get(format!("{base}/v1/uncertainties/{id}"))).await;
        let report = &posterior["result"];
        assert_eq!(report["format"], "crashfit.uncertainty/1");
        let params = report["params"].as_array().unwrap();
        let phase = c.find(Locator::Id("unc-phase")).await.unwrap().text().await.unwrap();
        assert_eq!(phase, "done", "the last progress shown");
        let rows = c.find_all(Locator::Css("#unc-params tbody tr")).await.unwrap();
        assert_eq!(rows.len(), params.len(), "one interval row per parameter");
        let met = report["diagnostics"]["met"].as_bool().unwrap();
        for (row, p) in rows.iter().zip(params) {
            let median: f64 = row.attr("data-median").await.unwrap().expect("data-median").parse().unwrap();
            let expected = p["median"].as_f64().unwrap();
            assert!((median - expected).abs() <= 1e-12 * expected.abs().max(1.0), "median {median} vs {expected}");
            let interval = row.find(Locator::Css("td[data-field=interval]")).await.unwrap().text().await.unwrap();
            if met {
                assert!(interval.contains('–') && interval.contains("(90 %)"), "{interval:?}");
            } else {
                assert_eq!(interval, "withheld: not converged", "an unconverged interval is not printed");
            }
        }
        let histograms = c
            .execute(
                "return [...document.querySelectorAll('#unc-histograms svg')].map(h => [
               h.querySelectorAll('[data-kind=bar]').length, h.querySelectorAll('[data-kind=median]').length,
               h.querySelectorAll('[data-kind=interval]').length])",
                vec![],
            )
            .await
            .unwrap();
        let histograms = histograms.as_array().unwrap();
        assert_eq!(histograms.len(), params.len(), "one histogram per parameter");
        for h in histograms {
            let bars = h[0].as_u64().unwrap();
            assert!((1..=30).contains(&bars), "bars: {h}");
            assert_eq!(
                (h[1].as_u64(), h[2].as_u64()),
                (Some(1), Some(u64::from(met))),
                "median and interval marks: {h}"
            );
        }
        let drawn_points =
            c.execute("return document.querySelectorAll('#unc-scatter circle').length", vec![]).await.unwrap();
        let samples = report["samples"]["rows"].as_array().unwrap().len() as u64;
        assert!(samples > 0);
        assert_eq!(drawn_points, json!(samples), "every draw of the two speeds in the scatter");
        let counts = drawn(&c).await;
        let draws = report["rest_draws"].as_array().unwrap();
        assert!(!draws.is_empty(), "the report carries rest poses");
        for v in ["expedition", "e250"] {
            assert_eq!(count(&counts, &format!("rest-spread:{v}")), draws.len() as u64, "{v}'s rest spread: {counts}");
        }
        c.execute("document.getElementById('unc-result').scrollIntoView(); return null", vec![]).await.unwrap();
        c.screenshot().await.map(|png| std::fs::write(out.join("uncertainty.png"), png)).expect("screenshot").unwrap();
        c.execute("window.scrollTo(0, 0); return null", vec![]).await.unwrap();
    }

    // At 1400 × 900 the report has the width of the scene and fit columns, and no word in its
    // tables is broken across lines (a table too wide for its panel scrolls sideways instead).
    c.set_window_size(1400, 900).await.expect("resize");
    let layout = wait_js(
        &c,
        "the 1400 px layout",
        r"if (window.innerWidth < 1300) return null;
          const broken = [];
          for (const cell of document.querySelectorAll('#fit-result th, #fit-result td')) {
            const walker = document.createTreeWalker(cell, NodeFilter.SHOW_TEXT);
            for (let t = walker.nextNode(); t; t = walker.nextNode()) {
              for (const m of t.data.matchAll(/\S+/g)) {
                const r = document.createRange();
                r.setStart(t, m.index);
                r.setEnd(t, m.index + m[0].length);
                const lines = new Set([...r.getClientRects()].map((q) => Math.round(q.top)));
                if (lines.size > 1) broken.push(m[0]);
              }
            }
          }
          return { broken, width: document.getElementById('fit-residuals').getBoundingClientRect().width };",
        STEP_TIMEOUT,
    )
    .await;
    assert_eq!(layout["broken"], json!([]), "words broken across lines in the fit report at 1400 px");
    assert!(layout["width"].as_f64().unwrap() >= 700.0, "the residual table's room at 1400 px: {layout}");
    c.execute("document.getElementById('fit-result').scrollIntoView(); return null", vec![]).await.unwrap();
    c.screenshot().await.map(|png| std::fs::write(out.join("fit-1400.png"), png)).expect("screenshot").unwrap();
    c.execute("window.scrollTo(0, 0); return null", vec![]).await.unwrap();
    c.set_window_size(1280, 800).await.expect("resize");

    // Every input is labelled, and nothing came from another origin.
    let unlabelled = c
        .execute(
            "return [...document.querySelectorAll('input, select, button')]
               .filter(n => !(n.labels && n.labels.length) && !n.getAttribute('aria-label') && !n.textContent.trim())
               .map(n => n.id || n.outerHTML.slice(0, 60))",
            vec![],
        )
        .await
        .unwrap();
    assert_eq!(unlabelled, json!([]), "controls without a label");
    let origins = c
        .execute(
            "return performance.getEntriesByType('navigation').concat(performance.getEntriesByType('resource'))
               .map(e => e.name).filter(n => new URL(n).origin !== location.origin)",
            vec![],
        )
        .await
        .unwrap();
    assert_eq!(origins, json!([]), "requests outside the server's origin");
    let loaded = c.execute("return performance.getEntriesByType('resource').map(e => e.name)", vec![]).await.unwrap();
    assert!(loaded.as_array().unwrap().iter().any(|n| n.as_str().unwrap().ends_with("/web/scene.js")), "{loaded}");

    let overflowing = c
        .execute("return [...document.querySelectorAll('.panel, .scene-panel')].filter(p => p.scrollWidth > p.clientWidth + 1).map(p => p.className)", vec![])
        .await
        .unwrap();
    assert_eq!(overflowing, json!([]), "panels wider than their column at 1280 × 800");

    // US units: the scale bar, the field labels and the fitted values are redrawn in ft and mph.
    c.find(Locator::Css("input[name=units][value=us]")).await.unwrap().click().await.expect("US units");
    let label = wait_js(
        &c,
        "US units",
        "const bar = document.querySelector('#scene [data-kind=scale-bar]');
         return bar && bar.dataset.unit === 'ft' && document.querySelector('label[for=f-motion-0-at_impact-speed_mps]').textContent",
        STEP_TIMEOUT,
    )
    .await;
    assert_eq!(label, json!("Speed (mph)"));
    let best = report["params"][0]["value"].as_f64().unwrap();
    let text = c.find(Locator::Css("#fit-params tbody tr td[data-field=value]")).await.unwrap().text().await.unwrap();
    assert!(text.starts_with(&format!("{:.2} mph", best / 0.44704)), "{text:?}");
    c.find(Locator::Css("input[name=units][value=si]")).await.unwrap().click().await.expect("SI units");

    // A long fit, cancelled while it runs: the best result so far is reported.
    set_number(&c, "f-fit-max_evaluations", "100000").await;
    c.find(Locator::Id("fit-start")).await.unwrap().click().await.expect("start the long fit");
    let running = "return document.getElementById('fit-status').dataset.status === 'running'
                     && document.getElementById('fit-progress').value > 0";
    wait_js(&c, "the long fit to report progress", running, FIT_TIMEOUT).await;
    c.find(Locator::Id("fit-cancel")).await.unwrap().click().await.expect("cancel");
    let cancelled = "return document.getElementById('fit-status').dataset.status === 'cancelled'
                       && !document.getElementById('fit-result').hidden && document.getElementById('fit-summary').textContent";
    let summary = wait_js(&c, "the cancelled fit's report", cancelled, FIT_TIMEOUT).await;
    assert!(summary.as_str().unwrap().contains("stopped: cancelled"), "{summary}");

    // A narrow window: the page reflows to one column without horizontal scrolling.
    c.set_window_size(420, 900).await.expect("resize");
    let overflow = wait_js(
        &c,
        "the narrow layout",
        "return document.documentElement.scrollWidth <= window.innerWidth ? 'fits' : null",
        STEP_TIMEOUT,
    )
    .await;
    assert_eq!(overflow, json!("fits"));
    c.screenshot().await.map(|png| std::fs::write(out.join("narrow.png"), png)).expect("screenshot").unwrap();

    c.set_window_size(1280, 800).await.expect("resize");
    obstacle_scene(&c, &http, &base, &out).await;
    secondary_impact_scene(&c, &http, &base, &out).await;
    server.stop().await;

    // A server with a token: the page asks for it, then sends it on every call, the fit's event
    // stream included (EventSource could not).
    const TOKEN: &str = "web-test-token";
    let guarded = TestServer::start("guarded", Some(TOKEN)).await;
    c.goto(&format!("{}/", guarded.base)).await.expect("the page loads without a token");
    wait_js(
        &c,
        "the request for a token",
        "return document.getElementById('general-errors').textContent.includes('token')",
        STEP_TIMEOUT,
    )
    .await;
    let token = c.find(Locator::Id("token")).await.unwrap();
    token.send_keys(&format!("{TOKEN}{}", fantoccini::key::Key::Enter)).await.expect("type the token");
    wait_js(
        &c,
        "the first example, with the token",
        "return document.getElementById('case-name').dataset.source",
        STEP_TIMEOUT,
    )
    .await;
    until_simulated(&c, "the simulation with the token").await;
    set_number(&c, "f-fit-max_evaluations", "20").await;
    c.find(Locator::Id("fit-start")).await.unwrap().click().await.expect("start the fit");
    let done = "return document.getElementById('fit-status').dataset.status === 'done' && !document.getElementById('fit-result').hidden";
    wait_js(&c, "the fit with the token", done, FIT_TIMEOUT).await;
    let id = c.find(Locator::Id("fit-id")).await.unwrap().text().await.unwrap();
    let fit = json_of(http.get(format!("{}/v1/fits/{id}", guarded.base)).bearer_auth(TOKEN)).await;
    assert_eq!(
        fit["report"]["evaluations"],
        json!(20),
        "the page's budget reached the server: {}",
        fit["report"]["evaluations"]
    );

    c.close().await.expect("close the browser");
    guarded.stop().await;
    eprintln!("web page test: {:.1} s; screenshots in {}", started.elapsed().as_secs_f64(), out.display());
}

/// Load the example case `name` from the page's list and wait until its simulation is shown.
async fn load_example(c: &Client, name: &str) {
    let loads = c.execute("return Number(document.getElementById('case-name').dataset.loads)", vec![]).await.unwrap();
    c.find(Locator::Id("fixture-select")).await.unwrap().select_by_value(name).await.expect("select");
    c.find(Locator::Id("fixture-load")).await.unwrap().click().await.expect("load");
    let loaded = format!(
        "const n = document.getElementById('case-name');
         return n.dataset.source === 'fixture:{name}' && Number(n.dataset.loads) > {loads}"
    );
    wait_js(c, &format!("the example {name} to load"), &loaded, STEP_TIMEOUT).await;
    until_simulated(c, &format!("the simulation of {name}")).await;
}

/// A rear-end whose struck car, locked, stops sooner, so that the striker runs into it again: the
/// page marks each secondary vehicle–vehicle impact with a diamond at the impulse point the API
/// reports, at its time.
async fn secondary_impact_scene(c: &Client, http: &reqwest::Client, base: &str, out: &Path) {
    const SCENE: &str = "secondary_rear_end";
    load_example(c, SCENE).await;

    let case: Value = serde_json::from_str(&fixture_text(&format!("{SCENE}.json"))).unwrap();
    let result = json_of(http.post(format!("{base}/v1/simulate")).json(&case)).await;
    let expected: Vec<&Value> =
        result["impacts"].as_array().unwrap().iter().filter(|i| i["kind"] == "vehicle").collect();
    assert!(!expected.is_empty(), "the striker meets the struck car again: {}", result["impacts"]);
    let counts = drawn(c).await;
    assert_eq!(count(&counts, "vehicle-impact"), expected.len() as u64, "{counts}");
    let shown = c
        .execute(
            "return [...document.querySelectorAll('#scene [data-kind=vehicle-impact]')].map(n => {
               const d = n.querySelector('path');
               const box = d.getBBox();
               return { t: Number(n.dataset.t), d: d.getAttribute('d'),
                        centre: [box.x + box.width / 2, box.y + box.height / 2],
                        fill: getComputedStyle(d).fill, drawn: box.width > 0 && box.height > 0 };
             })",
            vec![],
        )
        .await
        .unwrap();
    for (marker, impact) in shown.as_array().unwrap().iter().zip(&expected) {
        assert!((marker["t"].as_f64().unwrap() - impact["t_s"].as_f64().unwrap()).abs() < 1e-9, "{shown}");
        assert_eq!(marker["drawn"], json!(true), "{shown}");
        // A diamond (four corners, closed) centred on the impulse point.
        assert_eq!(marker["d"].as_str().unwrap().matches('L').count(), 3, "{shown}");
        for k in 0..2 {
            let (c, p) = (marker["centre"][k].as_f64().unwrap(), impact["point_m"][k].as_f64().unwrap());
            assert!((c - p).abs() < 1e-6, "marker centre {c} vs impulse point {p}: {shown}");
        }
        // Orange: more red than green, more green than blue.
        let fill = marker["fill"].as_str().unwrap();
        let rgb: Vec<f64> = fill
            .trim_start_matches("rgb(")
            .trim_end_matches(')')
            .split(',')
            .filter_map(|v| v.trim().parse().ok())
            .collect();
        assert!(rgb.len() == 3 && rgb[0] > rgb[1] && rgb[1] > rgb[2], "fill {fill} is not orange: {shown}");
    }
    c.screenshot().await.map(|png| std::fs::write(out.join("secondary_impact.png"), png)).expect("screenshot").unwrap();
}

/// A run-out among fixed obstacles: the page draws each obstacle and marks each impact at the
/// impulse point the API reports, for the vehicle and obstacle it names.
async fn obstacle_scene(c: &Client, http: &reqwest::Client, base: &str, out: &Path) {
    const SCENE: &str = "barrier_and_pole";
    load_example(c, SCENE).await;

    let case: Value = serde_json::from_str(&fixture_text(&format!("{SCENE}.json"))).unwrap();
    let result = json_of(http.post(format!("{base}/v1/simulate")).json(&case)).await;
    let expected: Vec<&Value> =
        result["impacts"].as_array().unwrap().iter().filter(|i| i["kind"] == "obstacle").collect();
    assert!(expected.len() >= 2, "the scene's car meets the barrier and the pole: {}", result["impacts"]);
    let counts = drawn(c).await;
    assert_eq!(count(&counts, "obstacle"), case["obstacles"].as_array().unwrap().len() as u64, "{counts}");
    assert_eq!(count(&counts, "obstacle-impact:car"), expected.len() as u64, "{counts}");
    let shown = c
        .execute(
            "return [...document.querySelectorAll('#scene [data-kind=obstacle-impact]')]
               .map(n => ({ obstacle: n.dataset.obstacle, t: Number(n.dataset.t) }))",
            vec![],
        )
        .await
        .unwrap();
    for (marker, impact) in shown.as_array().unwrap().iter().zip(&expected) {
        assert_eq!(marker["obstacle"], impact["obstacle"], "{shown}");
        assert!((marker["t"].as_f64().unwrap() - impact["t_s"].as_f64().unwrap()).abs() < 1e-9, "{shown}");
    }
    assert_close(shown_rest(c, "car").await, api_rest(http, base, &case, "car").await, "the obstacle scene");
    c.screenshot().await.map(|png| std::fs::write(out.join("obstacles.png"), png)).expect("screenshot").unwrap();
}
