//! The service's uncertainty runs (`/v1/uncertainties`): a run's life against the library and the
//! CLI, the same bytes for the same seed, bad cases and the server's caps, cancellation, and
//! restarts.

use std::ops::ControlFlow;
use std::process::Command;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use axum::http::StatusCode;
use axum::Router;
use crashfit::case::{Case, CaseSpec};
use crashfit::store::JobKind;
use crashfit::uncertainty::{UncertaintyProblem, UncertaintySnapshot};
use serde_json::{json, Value};

use crate::common::fixture_spec;
use crate::service::{
    case_body, config, delete, evaluations, get, poll_path, post, reopened_store, send, state, Answer, Server,
    SseReader, TempDir, TEST_TIMEOUT,
};
use crate::uncertainty::skid_posterior_case;

/// The straight skid's speed with road friction uncertain: two sampled parameters, a 3,000
/// evaluation budget (limited by evaluations, so deterministic), a fraction of a second of work.
fn small_run() -> CaseSpec {
    let mut spec = skid_posterior_case(0.1, 3000).0;
    spec.name = Some("service uncertainty test".into());
    spec.uncertainty = Some(
        serde_json::from_value(json!({ "seed": 9, "max_evaluations": 3000, "time_limit_s": 100, "walkers": 12,
            "inputs": [{ "param": "friction", "distribution": "truncated_normal", "mean": 0.75, "sd": 0.02,
                         "min": 0.7, "max": 0.8 }] }))
        .unwrap(),
    );
    spec
}

/// A run that goes on until cancelled: the paper's fit (c) with friction ±5 %, eight fitted
/// parameters and a nuisance input (hundreds of evaluations a second), with a 100 s limit.
fn long_run() -> CaseSpec {
    let mut spec = fixture_spec("uncertainty_paper_steering_free.json");
    spec.uncertainty.as_mut().expect("an uncertainty block").time_limit_s = 100.0;
    spec.fit.as_mut().expect("a fit block").time_limit_s = 100.0;
    spec
}

/// The library's report for a case, as the service would run it.
fn library_csv(spec: CaseSpec) -> String {
    let problem = UncertaintyProblem::new(Case::try_from(spec).unwrap()).unwrap();
    let report =
        problem.run(&mut |_: &UncertaintySnapshot| ControlFlow::Continue(()), &AtomicBool::new(false)).unwrap();
    report.samples.to_csv()
}

async fn poll_run(app: &Router, id: &str, what: &str, done: impl Fn(&Value) -> bool) -> Value {
    poll_path(app, &format!("/v1/uncertainties/{id}"), what, done).await
}

fn accepted_id(answer: &Answer) -> String {
    assert_eq!(answer.status, StatusCode::ACCEPTED, "{}", String::from_utf8_lossy(&answer.body));
    let id = answer.json()["id"].as_str().unwrap().to_string();
    assert_eq!(answer.header("location"), Some(format!("/v1/uncertainties/{id}").as_str()));
    id
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_uncertainty_runs_whole_life_over_a_socket_matches_the_library_and_the_cli() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("uncertainty-life");
        let server = Server::start(state(config(&dir))).await;
        let client = reqwest::Client::new();
        let spec = small_run();
        let res = client
            .post(server.url("/v1/uncertainties"))
            .body(case_body(&spec))
            .header("content-type", "application/json")
            .send()
            .await
            .unwrap();
        assert_eq!(res.status(), 202);
        let location = res.headers()["location"].to_str().unwrap().to_string();
        let id = res.json::<Value>().await.unwrap()["id"].as_str().unwrap().to_string();
        assert_eq!(location, format!("/v1/uncertainties/{id}"));

        // Events: a snapshot, progress with the sampler's phase, then done.
        let mut events = SseReader::new(client.get(server.url(&format!("{location}/events"))).send().await.unwrap());
        let first = events.next().await.expect("a snapshot on connect");
        assert_eq!((first.event.as_str(), first.data["id"].as_str()), ("snapshot", Some(id.as_str())));
        let mut phases = Vec::new();
        let done = loop {
            let e = tokio::time::timeout(Duration::from_secs(60), events.next()).await.unwrap().expect("a done event");
            match e.event.as_str() {
                "progress" => {
                    if let Some(phase) = e.data["progress"]["phase"].as_str() {
                        if phases.last().map(String::as_str) != Some(phase) {
                            phases.push(phase.to_string());
                        }
                        assert!(e.data["progress"]["acceptance_rate"].is_number(), "{}", e.data);
                    }
                }
                "done" => break e,
                other => panic!("unexpected event {other}"),
            }
        };
        assert_eq!(done.data["status"], "done");
        assert!(phases.iter().any(|p| p == "sampling"), "phases seen: {phases:?}");
        assert!(events.next().await.is_none(), "the stream closes after done");

        let run: Value = client.get(server.url(&location)).send().await.unwrap().json().await.unwrap();
        assert_eq!(run["status"], "done");
        let report = &run["result"];
        assert_eq!(report["format"], "crashfit.uncertainty/1");
        assert_eq!(report["stopped"], "evaluation_limit");
        let params: Vec<&str> =
            report["params"].as_array().unwrap().iter().map(|p| p["param"].as_str().unwrap()).collect();
        assert_eq!(params, ["speed_mps", "friction"]);
        assert_eq!(run["progress"]["phase"], "done");
        assert!(evaluations(&run) <= 3000);

        // The sample table is byte for byte the library's and `crashfit uncertainty --csv`'s.
        let csv_res = client.get(server.url(&format!("{location}.csv"))).send().await.unwrap();
        assert_eq!(csv_res.status(), 200);
        assert!(csv_res.headers()["content-type"].to_str().unwrap().starts_with("text/csv"));
        let csv = csv_res.text().await.unwrap();
        assert!(csv.starts_with("speed_mps:car,friction,log_posterior\n"), "{}", &csv[..csv.len().min(80)]);
        let library = tokio::task::spawn_blocking({
            let spec = spec.clone();
            move || library_csv(spec)
        })
        .await
        .unwrap();
        assert!(csv == library, "the service's CSV differs from the library's");
        let file = dir.0.join("case.json");
        std::fs::write(&file, case_body(&spec)).unwrap();
        let out =
            Command::new(env!("CARGO_BIN_EXE_crashfit")).arg("uncertainty").arg(&file).arg("--csv").output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        assert!(out.stdout == csv.as_bytes(), "the service's CSV differs from the CLI's");
        assert_eq!(csv.lines().count(), 1 + report["samples"]["rows"].as_array().unwrap().len());

        let plot = client.get(server.url(&format!("{location}/plot.svg"))).send().await.unwrap();
        assert_eq!(plot.status(), 200);
        assert_eq!(plot.headers()["content-type"], "image/svg+xml");
        let svg = plot.text().await.unwrap();
        assert!(svg.contains("<svg") && svg.contains("<rect"), "{}", &svg[..svg.len().min(200)]);

        // Listed with uncertainty runs only; its case is kept as submitted.
        let list: Value = client.get(server.url("/v1/uncertainties")).send().await.unwrap().json().await.unwrap();
        assert_eq!(list["items"][0]["id"], id.as_str());
        assert_eq!(list["items"][0]["links"]["csv"], format!("/v1/uncertainties/{id}.csv"));
        assert_eq!(list["items"][0]["error_percent"], report["best"]["error_percent"]);
        let fits: Value = client.get(server.url("/v1/fits")).send().await.unwrap().json().await.unwrap();
        assert!(fits["items"].as_array().unwrap().is_empty());
        let as_fit = client.get(server.url(&format!("/v1/fits/{id}"))).send().await.unwrap();
        assert_eq!(as_fit.status(), 404);
        let case: Value =
            client.get(server.url(&format!("{location}/case"))).send().await.unwrap().json().await.unwrap();
        assert_eq!(case, serde_json::to_value(&spec).unwrap());
        server.stop().await;
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_same_seed_gives_the_same_report_and_table_bytes_and_lists_paginate() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("uncertainty-same");
        let app = crashfit::service::app(state(config(&dir)));
        let mut runs = Vec::new();
        for _ in 0..2 {
            let answer = send(&app, post("/v1/uncertainties?wait=true", case_body(&small_run()))).await;
            assert_eq!(answer.status, StatusCode::OK, "{}", String::from_utf8_lossy(&answer.body));
            let id = answer.json()["id"].as_str().unwrap().to_string();
            let csv = send(&app, get(&format!("/v1/uncertainties/{id}.csv"))).await;
            assert_eq!(csv.status, StatusCode::OK);
            let mut report = answer.json()["result"].clone();
            for timing in ["elapsed_s", "evaluations_per_second"] {
                report[timing] = json!(0);
            }
            report["best"]["elapsed_s"] = json!(0);
            runs.push((id, csv.body, report));
        }
        assert!(runs[0].1 == runs[1].1, "the sample tables differ");
        assert_eq!(runs[0].2, runs[1].2, "the reports differ beyond their wall times");
        let page = send(&app, get("/v1/uncertainties?limit=1")).await.json();
        assert_eq!(page["items"][0]["id"], runs[1].0.as_str());
        let cursor = page["next_cursor"].as_str().expect("a next page");
        let page = send(&app, get(&format!("/v1/uncertainties?limit=1&cursor={cursor}"))).await.json();
        assert_eq!(page["items"][0]["id"], runs[0].0.as_str());
        send(&app, get("/v1/uncertainties?limit=0")).await.assert_problem(StatusCode::BAD_REQUEST);
        // A finished run cannot be cancelled.
        send(&app, delete(&format!("/v1/uncertainties/{}", runs[0].0))).await.assert_problem(StatusCode::CONFLICT);
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_runs_and_runs_over_the_caps_are_422_naming_each_pointer() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("uncertainty-422");
        let mut c = config(&dir);
        c.limits.max_uncertainty_time_s = 30.0;
        c.limits.max_uncertainty_evaluations = 5000;
        let app = crashfit::service::app(state(c));
        let pointers = |answer: Answer| -> Vec<String> {
            let p = answer.assert_problem(StatusCode::UNPROCESSABLE_ENTITY);
            p["errors"].as_array().unwrap().iter().map(|e| e["pointer"].as_str().unwrap().to_string()).collect()
        };
        // Over the server's caps.
        let mut spec = small_run();
        let u = spec.uncertainty.as_mut().unwrap();
        (u.time_limit_s, u.max_evaluations) = (60.0, 9000);
        let got = pointers(send(&app, post("/v1/uncertainties", case_body(&spec))).await);
        for expected in ["/uncertainty/time_limit_s", "/uncertainty/max_evaluations"] {
            assert!(got.iter().any(|p| p == expected), "{expected} missing from {got:?}");
        }
        // Without an uncertainty block, its defaults (60 s, 200,000 evaluations) meet the caps.
        let mut spec = small_run();
        spec.uncertainty = None;
        let got = pointers(send(&app, post("/v1/uncertainties", case_body(&spec))).await);
        assert!(got.contains(&"/uncertainty/time_limit_s".to_string()), "{got:?}");
        // Independent ensembles: 1 to 16.
        for bad in [0, 17] {
            let mut spec = small_run();
            spec.uncertainty.as_mut().unwrap().ensembles = bad;
            let got = pointers(send(&app, post("/v1/uncertainties", case_body(&spec))).await);
            assert!(got.iter().any(|p| p == "/uncertainty/ensembles"), "{bad} ensembles: {got:?}");
        }
        // Rules across fields: an input also fitted, an odd walker count, no fit block.
        let mut spec = small_run();
        let mut block = serde_json::to_value(spec.uncertainty.as_ref().unwrap()).unwrap();
        block["inputs"][0] = json!({ "param": "friction", "distribution": "uniform", "min": 0.7, "max": 0.8 });
        block["walkers"] = json!(7);
        spec.uncertainty = Some(serde_json::from_value(block).unwrap());
        spec.fit
            .as_mut()
            .unwrap()
            .vary
            .push(serde_json::from_value(json!({ "param": "friction", "min": 0.6, "max": 0.9 })).unwrap());
        let got = pointers(send(&app, post("/v1/uncertainties", case_body(&spec))).await);
        for expected in ["/uncertainty/inputs/0/param", "/uncertainty/walkers"] {
            assert!(got.iter().any(|p| p == expected), "{expected} missing from {got:?}");
        }
        let mut spec = small_run();
        spec.fit = None;
        spec.uncertainty.as_mut().unwrap().time_limit_s = 20.0;
        assert_eq!(pointers(send(&app, post("/v1/uncertainties", case_body(&spec))).await), ["/fit"]);
        // Nothing was queued.
        let list = send(&app, get("/v1/uncertainties")).await.json();
        assert!(list["items"].as_array().unwrap().is_empty(), "{list}");
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancelling_a_running_uncertainty_run_stops_it_with_its_draws_so_far() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("uncertainty-cancel");
        let app = crashfit::service::app(state(config(&dir)));
        let id = accepted_id(&send(&app, post("/v1/uncertainties", case_body(&long_run()))).await);
        poll_run(&app, &id, "progress", |r| r["status"] == "running" && evaluations(r) > 0).await;
        // The run polls its cancel inside every phase (tests/it/uncertainty.rs counts what it
        // evaluates after one); here the service's part: 200 once stopped, 202 while stopping,
        // and the report of a cancelled run.
        let answer = send(&app, delete(&format!("/v1/uncertainties/{id}"))).await;
        let run = match answer.status {
            StatusCode::OK => answer.json(),
            StatusCode::ACCEPTED => poll_run(&app, &id, "the cancel", |r| r["status"] == "cancelled").await,
            other => panic!("DELETE answered {other}: {}", String::from_utf8_lossy(&answer.body)),
        };
        assert_eq!(run["status"], "cancelled", "{run}");
        assert_eq!(run["result"]["stopped"], "cancelled");
        assert_eq!(run["result"]["diagnostics"]["met"], false);
        send(&app, delete(&format!("/v1/uncertainties/{id}"))).await.assert_problem(StatusCode::CONFLICT);
        // Its table is there, as for a finished run.
        assert_eq!(send(&app, get(&format!("/v1/uncertainties/{id}.csv"))).await.status, StatusCode::OK);
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn finished_runs_survive_a_restart_and_a_running_one_comes_back_interrupted() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("uncertainty-restart");
        let first = state(config(&dir));
        let app1 = crashfit::service::app(first.clone());
        let done = send(&app1, post("/v1/uncertainties?wait=true", case_body(&small_run()))).await;
        assert_eq!(done.status, StatusCode::OK);
        let id = done.json()["id"].as_str().unwrap().to_string();
        let before = send(&app1, get(&format!("/v1/uncertainties/{id}"))).await.body;
        let csv_before = send(&app1, get(&format!("/v1/uncertainties/{id}.csv"))).await.body;
        first.shutdown().await;
        drop((app1, first));

        // What kill -9 leaves of a running run: its row `running` with its last progress.
        let crashed_id = "uncertainty-of-a-crashed-process";
        {
            let crashed = reopened_store(&dir).await;
            let case = serde_json::to_string(&long_run()).unwrap();
            crashed.insert_queued(JobKind::Uncertainty, crashed_id, None, &case).unwrap();
            assert!(crashed.mark_running(crashed_id).unwrap());
            let progress = r#"{"phase":"sampling","evaluations":900,"steps":12,"acceptance_rate":0.3,"elapsed_s":4.0}"#;
            assert!(crashed.save_progress(crashed_id, progress).unwrap());
        }

        let app2 = crashfit::service::app(state(config(&dir)));
        let after = send(&app2, get(&format!("/v1/uncertainties/{id}"))).await;
        assert_eq!(after.status, StatusCode::OK);
        assert_eq!(String::from_utf8(after.body).unwrap(), String::from_utf8(before).unwrap());
        assert!(send(&app2, get(&format!("/v1/uncertainties/{id}.csv"))).await.body == csv_before);

        let run = send(&app2, get(&format!("/v1/uncertainties/{crashed_id}"))).await.json();
        assert_eq!(run["status"], "interrupted", "{run}");
        assert!(run["detail"].as_str().unwrap().contains("resubmit"));
        assert!(run.get("result").is_none());
        assert_eq!((run["progress"]["phase"].as_str(), evaluations(&run)), (Some("sampling"), 900));
        send(&app2, get(&format!("/v1/uncertainties/{crashed_id}.csv"))).await.assert_problem(StatusCode::NOT_FOUND);
        let case = send(&app2, get(&format!("/v1/uncertainties/{crashed_id}/case"))).await.json();
        assert_eq!(case, serde_json::to_value(long_run()).unwrap());
    })
    .await
    .unwrap();
}

/// Every `null` in `value` (at `path`) sits where `schema` (resolved against the components of
/// `doc`) admits null. Returns how many nulls were checked.
fn nulls_admitted(doc: &Value, schema: &Value, value: &Value, path: &str) -> usize {
    let schema = resolve(doc, schema);
    let branches: Vec<&Value> = match schema.get("oneOf").or(schema.get("anyOf")) {
        Some(Value::Array(options)) => options.iter().map(|o| resolve(doc, o)).collect(),
        _ => vec![schema],
    };
    match value {
        Value::Null => {
            let admits = |s: &Value| match &s["type"] {
                Value::String(t) => t == "null",
                Value::Array(types) => types.iter().any(|t| t == "null"),
                _ => false,
            };
            assert!(branches.iter().any(|b| admits(b)), "null at {path}, where the schema says {schema}");
            1
        }
        Value::Object(map) => {
            let Some(branch) = branches.iter().find(|b| b.get("properties").is_some()) else { return 0 };
            map.iter()
                .map(|(key, v)| match branch["properties"].get(key) {
                    Some(s) => nulls_admitted(doc, s, v, &format!("{path}/{key}")),
                    None => panic!("{path}/{key} is not in the schema {branch}"),
                })
                .sum()
        }
        Value::Array(items) => {
            let Some(branch) = branches.iter().find(|b| b.get("items").is_some()) else { return 0 };
            items
                .iter()
                .enumerate()
                .map(|(i, v)| nulls_admitted(doc, &branch["items"], v, &format!("{path}/{i}")))
                .sum()
        }
        _ => 0,
    }
}

/// `schema`, or the component its `$ref` names.
fn resolve<'a>(doc: &'a Value, schema: &'a Value) -> &'a Value {
    match schema.get("$ref").and_then(Value::as_str) {
        Some(reference) => {
            let target = doc.pointer(reference.trim_start_matches('#')).unwrap_or_else(|| panic!("{reference}"));
            resolve(doc, target)
        }
        None => schema,
    }
}

/// A run cancelled before its walkers took a step has diagnostics that cannot be computed and
/// draws whose density was never evaluated: the report says `null` there, and the published
/// `UncertaintyReport` schema admits it at each such place.
#[test]
fn a_report_cancelled_before_sampling_has_nulls_only_where_its_schema_admits_them() {
    let problem = UncertaintyProblem::new(Case::try_from(small_run()).unwrap()).unwrap();
    let report = problem.run(&mut |_: &UncertaintySnapshot| ControlFlow::Continue(()), &AtomicBool::new(true)).unwrap();
    assert_eq!(report.steps, 0);
    let json = serde_json::to_value(&report).unwrap();
    assert!(json["diagnostics"]["max_rhat"].is_null(), "{}", json["diagnostics"]);
    let doc = crashfit::service::openapi();
    let schema = json!({ "$ref": "#/components/schemas/UncertaintyReport" });
    let nulls = nulls_admitted(&doc, &schema, &json, "");
    // At least the largest R̂ and every parameter's own.
    assert!(nulls > report.params.len(), "{nulls} nulls checked");
}

/// A report (JSON) without its wall-clock fields.
pub(crate) fn without_wall_times(mut report: Value) -> Value {
    for timing in ["elapsed_s", "evaluations_per_second"] {
        report[timing] = json!(0);
    }
    report["best"]["elapsed_s"] = json!(0);
    report
}

/// `crashfit uncertainty` of `spec`: its report (JSON).
pub(crate) fn cli_report(dir: &std::path::Path, spec: &CaseSpec) -> Value {
    let file = dir.join("ensembles-case.json");
    std::fs::write(&file, case_body(spec)).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_crashfit")).arg("uncertainty").arg(&file).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_run_of_three_ensembles_on_one_single_worker_sqlite_server_gives_the_clis_report() {
    tokio::time::timeout(TEST_TIMEOUT, async {
        let dir = TempDir::new("uncertainty-ensembles");
        let mut c = config(&dir);
        c.limits.workers = 1;
        let st = state(c);
        let app = crashfit::service::app(st.clone());
        let spec = crate::uncertainty::ensembles_case(3);
        let id = accepted_id(&send(&app, post("/v1/uncertainties", case_body(&spec))).await);
        let run = poll_run(&app, &id, "the end", |r| r["status"] != "queued" && r["status"] != "running").await;
        assert_eq!(run["status"], "done", "{run}");
        let report = &run["result"];
        assert_eq!(report["walkers"], 36);
        assert_eq!(report["stopped"], "evaluation_limit");
        assert_eq!(run["progress"]["evaluations"], report["evaluations"]);
        let cli = tokio::task::spawn_blocking({
            let (dir, spec) = (dir.0.clone(), spec.clone());
            move || cli_report(&dir, &spec)
        })
        .await
        .unwrap();
        assert!(
            without_wall_times(report.clone()) == without_wall_times(cli),
            "the service's report differs from the CLI's"
        );
        // Every round's three ensembles were chunk tasks in the store, done once by this process.
        let steps = report["steps"].as_u64().unwrap();
        let rounds = steps.div_ceil(50);
        assert!(rounds >= 2, "{steps} steps");
        for round in 0..rounds {
            let chunks = st.store().chunks_of(&format!("{id}.{round}")).await.unwrap();
            assert_eq!(chunks.len(), 3, "round {round}");
            for chunk in &chunks {
                assert_eq!((chunk.status, chunk.attempts), (crashfit::store::JobStatus::Done, 1), "{chunk:?}");
                assert_eq!(chunk.worker.as_deref(), Some(st.store().worker()));
            }
        }
        assert!(st.store().chunks_of(&format!("{id}.{rounds}")).await.unwrap().is_empty());
        // The chunks are no uncertainty runs of their own.
        let list = send(&app, get("/v1/uncertainties")).await.json();
        assert_eq!(list["items"].as_array().unwrap().len(), 1, "{list}");
    })
    .await
    .unwrap();
}
