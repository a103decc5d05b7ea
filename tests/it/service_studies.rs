//! The service's study and analysis endpoints: the paper's worked check over HTTP, a study's life
//! against the library and the CLI, bad definitions, cancellation, caps and restarts.

use std::process::Command;
use std::time::Duration;

use axum::http::StatusCode;
use axum::Router;
use crashfit::store::JobKind;
use crashfit::study::{run_study_json, StudyLimits};
use serde_json::{json, Value};

use crate::common::fixture_text;
use crate::service::{
    config, delete, evaluations, get, long_fit, poll_path, post, reopened_store, send, state, Answer, Server,
    SseReader, TempDir, TEST_TIMEOUT,
};

/// A study document around a fixture case.
fn study_doc(case: &str, kind: Value) -> Value {
    let mut v = json!({
        "format": "crashfit.study/1",
        "name": "service test",
        "case": serde_json::from_str::<Value>(&fixture_text(case)).unwrap(),
    });
    for (k, x) in kind.as_object().unwrap() {
        v[k] = x.clone();
    }
    v
}

/// Monte Carlo over the spin check's speed and spin rate: each run is a few milliseconds.
pub(crate) fn monte_carlo(runs: u64) -> Value {
    study_doc(
        "spin_check.json",
        json!({
            "monte_carlo": { "runs": runs, "seed": 5, "draws": [
                { "param": "speed_mps", "vehicle": "car", "distribution": "normal", "mean": 8.94, "sd": 1.0 },
                { "param": "yaw_rate_dps", "vehicle": "car", "distribution": "uniform", "min": 0.0, "max": 500.0 }
            ] },
            "outputs": ["travel_m", "drag_factor", "rotational_energy_share"]
        }),
    )
}

/// A study that runs far longer than any test (100,000 run-outs) until cancelled or capped.
fn long_study() -> Value {
    monte_carlo(100_000)
}

fn body(v: &Value) -> Vec<u8> {
    serde_json::to_vec(v).unwrap()
}

/// Poll `GET /v1/studies/{id}` until `done(resource)` holds.
async fn poll_study(app: &Router, id: &str, what: &str, done: impl Fn(&Value) -> bool) -> Value {
    poll_path(app, &format!("/v1/studies/{id}"), what, done).await
}

fn accepted_id(answer: &Answer) -> String {
    assert_eq!(answer.status, StatusCode::ACCEPTED, "{}", String::from_utf8_lossy(&answer.body));
    let id = answer.json()["id"].as_str().unwrap().to_string();
    assert_eq!(answer.header("location"), Some(format!("/v1/studies/{id}").as_str()));
    id
}

/// The pointers of a 422 problem.
fn pointers(answer: &Answer) -> Vec<String> {
    let p = answer.assert_problem(StatusCode::UNPROCESSABLE_ENTITY);
    p["errors"].as_array().unwrap().iter().map(|e| e["pointer"].as_str().unwrap().to_string()).collect()
}

// ---------------------------------------------------------------------------------------------
// Analysis
// ---------------------------------------------------------------------------------------------

/// The paper's spin check as a drag-factor request in its own US units (3000 lb, 1500 lb·ft·s²,
/// 20 mph and 500 °/s, CG 31.0 ft, tyres 46.1 / 45.1 / 40.5 / 40.5 ft at 743.7 / 743.7 / 756.3 /
/// 756.3 lb, µ 0.75): the `drag_factor` member of the fixture the README's walk-through posts.
fn paper_segment() -> Value {
    let doc: Value = serde_json::from_str(&fixture_text("analysis/spin_check_drag_factor.json")).unwrap();
    doc["drag_factor"].clone()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn analysis_endpoints_reproduce_the_papers_worked_check() {
    let dir = TempDir::new("analysis");
    let app = crashfit::service::app(state(config(&dir)));

    let answer = send(&app, post("/v1/analysis/drag-factor", body(&paper_segment()))).await;
    assert_eq!(answer.status, StatusCode::OK, "{}", String::from_utf8_lossy(&answer.body));
    assert_eq!(answer.header("content-type"), Some("application/json"));
    let a = answer.json();
    // Eq. (3): the paper's tyre work is 96,879 ft·lb (0.2 %).
    let work = a["tire_work_ftlb"].as_f64().unwrap();
    assert!((work - 96_879.0).abs() < 0.002 * 96_879.0, "tyre work {work} ft·lb");
    // Eq. (2) from the 31.0 ft of CG travel, ignoring rotation: 26.4 mph.
    let naive = a["naive_start_speed_mph"].as_f64().unwrap();
    assert!((naive - 26.4).abs() < 0.05, "{naive} mph");
    // The same answer as `crashfit analyze` gives for the `drag_factor` member of a document,
    // compared as text (re-parsing may round a float's last bit).
    let document = json!({ "format": "crashfit.analysis/1", "drag_factor": paper_segment() });
    let cli = crashfit::analysis::analyze_json(&document.to_string()).unwrap();
    assert!(answer.body == serde_json::to_vec(&cli.drag_factor.unwrap()).unwrap(), "differs from crashfit analyze");

    let request = json!({ "segments": [ { "distance_ft": 31.0, "friction": 0.75 } ] });
    let answer = send(&app, post("/v1/analysis/segment-speeds", body(&request))).await;
    assert_eq!(answer.status, StatusCode::OK, "{}", String::from_utf8_lossy(&answer.body));
    let mph = answer.json()["start_speed_mph"].as_f64().unwrap();
    assert!((mph - 26.4).abs() < 0.05, "{mph} mph");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn analysis_endpoints_answer_bad_input_with_problems_naming_the_pointer() {
    let dir = TempDir::new("analysis-bad");
    let app = crashfit::service::app(state(config(&dir)));
    // Unknown keys are all named, together with the value problems behind them.
    let mut bad = paper_segment();
    bad["colour"] = json!("red");
    bad["tires"][1]["pressure_psi"] = json!(32);
    bad["cg_distance_ft"] = json!(-3.0);
    let got = pointers(&send(&app, post("/v1/analysis/drag-factor", body(&bad))).await);
    for pointer in ["/colour", "/tires/1/pressure_psi", "/cg_distance_ft"] {
        assert!(got.iter().any(|p| p == pointer), "{pointer} not in {got:?}");
    }
    // Both units of one quantity, and a missing friction.
    let request = json!({ "segments": [ { "distance_ft": 31.0, "distance_m": 9.4 } ] });
    let got = pointers(&send(&app, post("/v1/analysis/segment-speeds", body(&request))).await);
    for pointer in ["/segments/0/distance_ft", "/segments/0/friction"] {
        assert!(got.iter().any(|p| p == pointer), "{pointer} not in {got:?}");
    }
    let wrong_type = json!({ "segments": [ { "distance_ft": "far", "friction": 0.7 } ] });
    let got = pointers(&send(&app, post("/v1/analysis/segment-speeds", body(&wrong_type))).await);
    assert_eq!(got, ["/segments/0/distance_ft"]);
    let malformed = send(&app, post("/v1/analysis/drag-factor", "{\"friction\": 0.7,")).await;
    malformed.assert_problem(StatusCode::BAD_REQUEST);
}

// ---------------------------------------------------------------------------------------------
// Studies
// ---------------------------------------------------------------------------------------------

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_studys_whole_life_over_a_socket_matches_the_library_and_the_cli() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("study-life");
        let server = Server::start(state(config(&dir))).await;
        let client = reqwest::Client::new();
        let doc = monte_carlo(120);
        let res = client.post(server.url("/v1/studies")).json(&doc).send().await.unwrap();
        assert_eq!(res.status(), 202);
        let location = res.headers()["location"].to_str().unwrap().to_string();
        let id = res.json::<Value>().await.unwrap()["id"].as_str().unwrap().to_string();
        assert_eq!(location, format!("/v1/studies/{id}"));

        let mut events = SseReader::new(client.get(server.url(&format!("{location}/events"))).send().await.unwrap());
        let first = events.next().await.expect("a snapshot on connect");
        assert_eq!((first.event.as_str(), first.data["id"].as_str()), ("snapshot", Some(id.as_str())));
        let mut last_id = first.id;
        let done = loop {
            let e = tokio::time::timeout(Duration::from_secs(60), events.next()).await.unwrap().expect("a done event");
            match e.event.as_str() {
                "progress" => {
                    assert!(e.id > last_id, "ids increase: {:?} after {last_id:?}", e.id);
                    last_id = e.id;
                    assert!(e.data["status"] == "running" || e.data["status"] == "queued");
                    assert!(evaluations(&e.data) <= 120);
                }
                "done" => break e,
                other => panic!("unexpected event {other}"),
            }
        };
        assert_eq!(done.data["status"], "done");
        assert_eq!(done.data["progress"]["evaluations"], 120, "every run counted");
        assert!(events.next().await.is_none(), "the stream closes after done");

        let study = get_json(&client, server.url(&location)).await;
        assert_eq!(study["status"], "done");
        assert_eq!(
            (study["result"]["completed"].as_u64(), study["result"]["stopped"].as_str()),
            (Some(120), Some("completed"))
        );

        // The CSV is byte for byte the library's and `crashfit study --csv`'s for the same document.
        let csv_res = client.get(server.url(&format!("{location}.csv"))).send().await.unwrap();
        assert_eq!(csv_res.status(), 200);
        assert!(csv_res.headers()["content-type"].to_str().unwrap().starts_with("text/csv"));
        let csv = csv_res.text().await.unwrap();
        let text = doc.to_string();
        let library = tokio::task::spawn_blocking(move || {
            run_study_json(&text, &StudyLimits::default(), &mut ()).unwrap().to_csv()
        })
        .await
        .unwrap();
        assert!(csv == library, "the service's CSV differs from the library's");
        let file = dir.0.join("study.json");
        std::fs::write(&file, doc.to_string()).unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_crashfit")).arg("study").arg(&file).arg("--csv").output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        assert!(out.stdout == csv.as_bytes(), "the service's CSV differs from the CLI's");
        assert_eq!(csv.lines().count(), 121);

        let plot = client.get(server.url(&format!("{location}/plot.svg"))).send().await.unwrap();
        assert_eq!(plot.status(), 200);
        assert_eq!(plot.headers()["content-type"], "image/svg+xml");
        let svg = plot.text().await.unwrap();
        assert!(svg.contains("<svg") && svg.trim_end().ends_with("</svg>"), "{}", &svg[..svg.len().min(200)]);

        // Listed with studies, not with fits; its document is kept as submitted.
        let list = get_json(&client, server.url("/v1/studies")).await;
        assert_eq!(list["items"][0]["id"], id.as_str());
        assert_eq!(list["items"][0]["links"]["csv"], format!("/v1/studies/{id}.csv"));
        assert!(get_json(&client, server.url("/v1/fits")).await["items"].as_array().unwrap().is_empty());
        assert_eq!(get_json(&client, server.url(&format!("{location}/study"))).await, doc);
        let as_fit = client.get(server.url(&format!("/v1/fits/{id}"))).send().await.unwrap();
        assert_eq!(as_fit.status(), 404, "a study is not a fit");
        server.stop().await;
    })
    .await
    .unwrap();
}

async fn get_json(client: &reqwest::Client, url: String) -> Value {
    client.get(url).send().await.unwrap().json().await.unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_study_definitions_are_422_naming_the_pointer() {
    let dir = TempDir::new("study-bad");
    let mut c = config(&dir);
    c.limits.max_study_runs = 50;
    let app = crashfit::service::app(state(c));
    let grid = |axes: Value| study_doc("spin_check.json", json!({ "grid": axes }));
    let mut too_long = grid(json!([{ "param": "friction", "values": [0.5] }]));
    too_long["case"]["simulation"]["max_time_s"] = json!(100.0);
    let mut unknown_keys = grid(json!([{ "param": "friction", "values": [0.5, 9.0] }]));
    unknown_keys["colour"] = json!("red");
    unknown_keys["case"]["colour"] = json!("blue");
    let cases = [
        (grid(json!([{ "param": "tyre_pressure", "values": [2.0] }])), vec!["/grid/0/param"]),
        (grid(json!([])), vec!["/grid"]),
        (
            study_doc(
                "spin_check.json",
                json!({ "monte_carlo": { "runs": 10, "draws": [
                    { "param": "friction", "distribution": "normal", "mean": 0.75, "sd": -0.1 }] } }),
            ),
            vec!["/monte_carlo/draws/0/sd"],
        ),
        (
            study_doc(
                "spin_check.json",
                json!({ "monte_carlo": { "runs": 51, "draws": [
                    { "param": "friction", "distribution": "uniform", "min": 0.5, "max": 0.9 }] } }),
            ),
            vec!["/monte_carlo/runs"],
        ),
        (
            grid(json!([
                { "param": "friction", "values": [0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2] },
                { "param": "speed_mps", "vehicle": "car", "values": [5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0] }
            ])),
            vec!["/grid"],
        ),
        (too_long, vec!["/case/simulation/max_time_s"]),
        (unknown_keys, vec!["/colour", "/case/colour"]),
    ];
    for (doc, expected) in cases {
        let answer = send(&app, post("/v1/studies", body(&doc))).await;
        let got = pointers(&answer);
        for pointer in expected {
            assert!(got.iter().any(|p| p == pointer), "{pointer} not in {got:?}");
        }
    }
    send(&app, post("/v1/studies", "{\"format\":")).await.assert_problem(StatusCode::BAD_REQUEST);
    // Nothing invalid was stored.
    assert!(send(&app, get("/v1/studies")).await.json()["items"].as_array().unwrap().is_empty());
    for path in ["/v1/studies/nope", "/v1/studies/nope.csv", "/v1/studies/nope/plot.svg", "/v1/studies/nope/events"] {
        send(&app, get(path)).await.assert_problem(StatusCode::NOT_FOUND);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancelling_a_running_study_keeps_the_finished_runs() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("study-cancel");
        let app = crashfit::service::app(state(config(&dir)));
        let id = accepted_id(&send(&app, post("/v1/studies", body(&long_study()))).await);
        poll_study(&app, &id, "progress", |s| s["status"] == "running" && evaluations(s) > 0).await;
        // Its table and plot come once it ends.
        send(&app, get(&format!("/v1/studies/{id}.csv"))).await.assert_problem(StatusCode::CONFLICT);

        // 200 once the study has stopped, 202 while it is still stopping.
        let answer = send(&app, delete(&format!("/v1/studies/{id}"))).await;
        let study = match answer.status {
            StatusCode::OK => answer.json(),
            StatusCode::ACCEPTED => poll_study(&app, &id, "the cancel", |s| s["status"] == "cancelled").await,
            other => panic!("DELETE answered {other}: {}", String::from_utf8_lossy(&answer.body)),
        };
        assert_eq!(study["status"], "cancelled");
        let result = &study["result"];
        assert_eq!(result["stopped"], "cancelled");
        let completed = result["completed"].as_u64().unwrap();
        assert!(completed > 0 && completed < 100_000, "{completed} runs");
        let csv = send(&app, get(&format!("/v1/studies/{id}.csv"))).await;
        assert_eq!(csv.status, StatusCode::OK);
        assert_eq!(String::from_utf8(csv.body).unwrap().lines().count() as u64, completed + 1);
        send(&app, delete(&format!("/v1/studies/{id}"))).await.assert_problem(StatusCode::CONFLICT);
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sharded_study_on_one_single_worker_sqlite_server_gives_the_clis_bytes() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("study-sharded");
        let mut c = config(&dir);
        c.limits.workers = 1;
        let st = state(c);
        let app = crashfit::service::app(st.clone());
        // 2,500 runs: three chunk tasks (1,000, 1,000 and 500 runs), all run by the one worker
        // that holds the study.
        let doc = monte_carlo(2_500);
        let id = accepted_id(&send(&app, post("/v1/studies", body(&doc))).await);
        let study = poll_study(&app, &id, "the end", |s| s["status"] != "queued" && s["status"] != "running").await;
        assert_eq!(study["status"], "done", "{study}");
        assert_eq!(study["progress"]["evaluations"], 2_500, "progress counts the runs of every chunk");
        assert_eq!(study["result"]["completed"], 2_500);
        let csv = send(&app, get(&format!("/v1/studies/{id}.csv"))).await;
        assert_eq!(csv.status, StatusCode::OK);
        let file = dir.0.join("study.json");
        std::fs::write(&file, doc.to_string()).unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_crashfit")).arg("study").arg(&file).arg("--csv").output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        assert!(out.stdout == csv.body, "the sharded study's CSV differs from the CLI's");
        // The chunks are jobs of the study in the store, each done once by this process.
        let chunks = st.store().chunks_of(&id).await.unwrap();
        assert_eq!(chunks.len(), 3);
        for chunk in &chunks {
            assert_eq!((chunk.status, chunk.attempts), (crashfit::store::JobStatus::Done, 1), "{chunk:?}");
            assert_eq!(chunk.worker.as_deref(), Some(st.store().worker()));
        }
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_study_at_the_servers_time_cap_ends_done_with_its_finished_runs() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("study-cap");
        let mut c = config(&dir);
        c.limits.max_study_time = Duration::from_millis(300);
        let app = crashfit::service::app(state(c));
        let id = accepted_id(&send(&app, post("/v1/studies", body(&long_study()))).await);
        let study =
            poll_study(&app, &id, "the time cap", |s| s["status"] != "queued" && s["status"] != "running").await;
        assert_eq!(study["status"], "done", "{study}");
        assert_eq!(study["result"]["stopped"], "time_limit");
        let completed = study["result"]["completed"].as_u64().unwrap();
        assert!(completed > 0 && completed < 100_000, "{completed} runs");
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn studies_and_fits_share_one_bounded_queue() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("study-queue");
        let mut c = config(&dir);
        c.limits.workers = 1;
        c.limits.queue_capacity = 0;
        let app = crashfit::service::app(state(c));
        let id = accepted_id(&send(&app, post("/v1/studies", body(&long_study()))).await);
        let fit = send(&app, post("/v1/fits", serde_json::to_vec(&long_fit()).unwrap())).await;
        fit.assert_problem(StatusCode::SERVICE_UNAVAILABLE);
        assert!(fit.header("retry-after").is_some());
        let study = send(&app, post("/v1/studies", body(&long_study()))).await;
        study.assert_problem(StatusCode::SERVICE_UNAVAILABLE);
        assert!(study.header("retry-after").is_some());
        assert_eq!(send(&app, delete(&format!("/v1/studies/{id}"))).await.status, StatusCode::OK);
        let after = send(&app, post("/v1/studies?wait=true", body(&monte_carlo(8)))).await;
        assert_eq!(after.status, StatusCode::OK, "a place is free again");
        assert_eq!(after.json()["status"], "done");
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn studies_survive_a_restart_and_a_running_one_comes_back_interrupted() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("study-restart");
        let first = state(config(&dir));
        let app1 = crashfit::service::app(first.clone());
        let done = send(&app1, post("/v1/studies?wait=true", body(&monte_carlo(16)))).await;
        assert_eq!(done.status, StatusCode::OK, "{}", String::from_utf8_lossy(&done.body));
        let finished = done.json()["id"].as_str().unwrap().to_string();
        let paths = [format!("/v1/studies/{finished}"), format!("/v1/studies/{finished}.csv")];
        let mut before = Vec::new();
        for path in &paths {
            let answer = send(&app1, get(path)).await;
            assert_eq!(answer.status, StatusCode::OK, "{path}");
            before.push(answer.body);
        }
        first.shutdown().await;
        drop((app1, first));
        // A second study was running when a later process died with kill -9: its row stays
        // `running` and the operating system drops the data directory's lock. (A live first
        // server cannot be left running here: it holds the lock, see tests/it/reliability.rs.)
        let running = "study-of-a-crashed-process";
        {
            let crashed = reopened_store(&dir).await;
            crashed.insert_queued(JobKind::Study, running, None, &long_study().to_string()).unwrap();
            assert!(crashed.mark_running(running).unwrap());
        }

        let app2 = crashfit::service::app(state(config(&dir)));
        for (path, old) in paths.iter().zip(&before) {
            let now = send(&app2, get(path)).await;
            assert_eq!(now.status, StatusCode::OK);
            assert!(&now.body == old, "{path} changed across the restart");
        }
        let study = send(&app2, get(&format!("/v1/studies/{running}"))).await.json();
        assert_eq!(study["status"], "interrupted", "{study}");
        assert!(study["detail"].as_str().unwrap().contains("resubmit"));
        assert_eq!(send(&app2, get(&format!("/v1/studies/{running}/study"))).await.json(), long_study());
    })
    .await
    .unwrap();
}
