//! Several crashfit processes on one PostgreSQL job store: `crashfit serve` instances and
//! `crashfit worker`s spawned from the built binary, each on the same fresh database of the
//! server at `CRASHFIT_TEST_DATABASE_URL` (`.ci/postgres start` makes one). Without that variable
//! each test prints why it is skipped and passes; with `CRASHFIT_REQUIRE_POSTGRES=1` it fails.
//!
//! Jobs are claimed by whichever process has a free worker, a killed process's jobs are re-run
//! elsewhere once their lease expires, cancels and event streams work from any instance, and
//! two processes starting on an empty database both come up.

use std::collections::{HashMap, HashSet};
use std::io::BufRead;
use std::net::SocketAddr;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crashfit::store::DatabaseUrl;
use serde_json::Value;

use crate::common::fixture_spec;
use crate::service::{case_body, long_fit, skid_fit};
use crate::service_studies::monte_carlo;
use crate::store::{connect, fresh_database};

/// One spawned `crashfit serve` or `crashfit worker`; killed (SIGKILL) on drop.
struct Proc {
    child: std::process::Child,
    /// The address a `serve` listens on.
    addr: Option<SocketAddr>,
    /// Its worker id, from its log.
    worker: String,
    /// (job id, status) of every "… finished" line it logged.
    finished: Arc<Mutex<Vec<(String, String)>>>,
}

impl Proc {
    /// `crashfit serve` on 127.0.0.1:0 with the store at `url`.
    fn serve(url: &DatabaseUrl, extra: &[&str]) -> Self {
        let mut args = vec!["serve", "--addr", "127.0.0.1:0"];
        args.extend_from_slice(extra);
        Self::spawn(url, &args, "listening")
    }

    /// `crashfit worker` with the store at `url`.
    fn worker(url: &DatabaseUrl, extra: &[&str]) -> Self {
        let mut args = vec!["worker"];
        args.extend_from_slice(extra);
        Self::spawn(url, &args, "worker ready")
    }

    fn spawn(url: &DatabaseUrl, args: &[&str], ready: &'static str) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_crashfit"))
            .args(args)
            .args(["--log-format", "json", "--database-url", url.expose()])
            .env("RUST_LOG", "info")
            .env_remove("CRASHFIT_TOKEN")
            .env_remove("CRASHFIT_DATABASE_URL")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("crashfit starts");
        let (tx, rx) = std::sync::mpsc::channel();
        let stderr = child.stderr.take().unwrap();
        let finished = Arc::new(Mutex::new(Vec::new()));
        let lines = finished.clone();
        // Read the worker id and address from the JSON log, then keep draining it.
        std::thread::spawn(move || {
            let mut tx = Some(tx);
            for line in std::io::BufReader::new(stderr).lines().map_while(Result::ok) {
                let Ok(v) = serde_json::from_str::<Value>(&line) else { continue };
                let message = v["message"].as_str().unwrap_or_default();
                if message == ready {
                    if let Some(tx) = tx.take() {
                        let _ = tx.send((v["worker"].as_str().unwrap_or_default().to_string(), v["addr"].clone()));
                    }
                }
                if message.ends_with(" finished") {
                    if let (Some(id), Some(status)) = (v["job_id"].as_str(), v["status"].as_str()) {
                        lines.lock().unwrap().push((id.to_string(), status.to_string()));
                    }
                }
            }
        });
        let (worker, addr) = rx.recv_timeout(Duration::from_secs(60)).expect("the process logs that it is ready");
        assert!(!worker.is_empty(), "the process logs its worker id");
        Self { child, addr: addr.as_str().map(|a| a.parse().unwrap()), worker, finished }
    }

    fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr.expect("a serve instance"))
    }

    /// SIGTERM: the graceful stop.
    fn terminate(&self) {
        let status = Command::new("kill").arg("-TERM").arg(self.child.id().to_string()).status().unwrap();
        assert!(status.success(), "kill -TERM");
    }

    fn kill9(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Jobs this process logged as finished with status `done`.
    fn done(&self) -> Vec<String> {
        self.finished.lock().unwrap().iter().filter(|(_, s)| s == "done").map(|(id, _)| id.clone()).collect()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill9();
    }
}

/// A fresh database, or `None` (after saying so) without a test server.
async fn database() -> Option<DatabaseUrl> {
    fresh_database().await
}

async fn submit_fit(client: &reqwest::Client, to: &Proc, spec: &crashfit::case::CaseSpec) -> String {
    submit_case(client, to, "/v1/fits", spec).await
}

/// `POST {path}` of a case to `to`: the accepted job's id.
async fn submit_case(client: &reqwest::Client, to: &Proc, path: &str, spec: &crashfit::case::CaseSpec) -> String {
    let res = client
        .post(to.url(path))
        .header("content-type", "application/json")
        .body(case_body(spec))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 202);
    let body: Value = res.json().await.unwrap();
    body["id"].as_str().unwrap().to_string()
}

async fn get_json(client: &reqwest::Client, url: String) -> Value {
    client.get(url).send().await.unwrap().json().await.unwrap()
}

/// Poll `GET {path}` on `via` until `done` holds or `limit` passes.
async fn wait_for(
    client: &reqwest::Client,
    via: &Proc,
    path: &str,
    limit: Duration,
    done: impl Fn(&Value) -> bool,
) -> Value {
    let deadline = Instant::now() + limit;
    loop {
        let job = get_json(client, via.url(path)).await;
        if done(&job) {
            return job;
        }
        assert!(Instant::now() < deadline, "{path} not there within {limit:?}: {job}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

fn is_terminal(job: &Value) -> bool {
    matches!(job["status"].as_str(), Some("done" | "failed" | "cancelled" | "interrupted"))
}

const LIMIT: Duration = Duration::from_secs(180);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_thirty_fits_submitted_to_one_instance_are_run_by_all_three_processes() {
    let Some(url) = database().await else { return };
    tokio::time::timeout(LIMIT, async {
        let one = ["--workers", "1", "--job-threads", "1"];
        let a = Proc::serve(&url, &[&one[..], &["--queue", "64"]].concat());
        let b = Proc::serve(&url, &one);
        let c = Proc::worker(&url, &one);
        let ids_of = HashMap::from([(a.worker.clone(), "a"), (b.worker.clone(), "b"), (c.worker.clone(), "c")]);
        assert_eq!(ids_of.len(), 3, "three distinct worker ids");
        for p in [&a, &b] {
            let health = get_json(&reqwest::Client::new(), p.url("/healthz")).await;
            assert_eq!((health["store"].as_str(), health["worker"].as_str()), (Some("ok"), Some(p.worker.as_str())));
        }
        let client = reqwest::Client::new();
        let spec = skid_fit(150);
        let mut ids = Vec::new();
        for _ in 0..30 {
            ids.push(submit_fit(&client, &a, &spec).await);
        }
        let mut ran_by: HashMap<&str, usize> = HashMap::new();
        for id in &ids {
            // Read through the other API instance: every instance serves every job.
            let fit = wait_for(&client, &b, &format!("/v1/fits/{id}"), LIMIT, is_terminal).await;
            assert_eq!(fit["status"], "done", "{fit}");
            assert_eq!(fit["attempts"], 1, "{fit}");
            let worker = fit["worker"].as_str().expect("a finished fit names its worker");
            *ran_by.entry(ids_of.get(worker).copied().expect("one of the three processes ran it")).or_default() += 1;
        }
        assert_eq!(ran_by.len(), 3, "every process ran some of the fits: {ran_by:?}");
        // Each fit was finished once, by the process its row names.
        let mut finished: Vec<String> = [&a, &b, &c].iter().flat_map(|p| p.done()).collect();
        finished.sort();
        let mut expected = ids.clone();
        expected.sort();
        assert_eq!(finished, expected, "every fit finished exactly once across the processes");
        let metrics = client.get(a.url("/metrics")).send().await.unwrap().text().await.unwrap();
        for name in ["crashfit_queue_depth 0", "crashfit_jobs_running", "crashfit_lease_expiries_total"] {
            assert!(metrics.contains(name), "{name} in /metrics");
        }
    })
    .await
    .expect("within the test timeout");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_a_fit_on_a_killed_instance_is_finished_by_another_and_nothing_completes_twice() {
    let Some(url) = database().await else { return };
    tokio::time::timeout(LIMIT, async {
        let lease_s = 2.0;
        let args = ["--workers", "1", "--job-threads", "1", "--lease-s", "2", "--queue", "16"];
        let mut a = Proc::serve(&url, &args);
        let client = reqwest::Client::new();
        // Some 3 s of work: stopped by its own time limit, so it ends `done` wherever it runs.
        let mut spec = long_fit();
        spec.fit.as_mut().unwrap().time_limit_s = 3.0;
        let victim = submit_fit(&client, &a, &spec).await;
        let running = wait_for(&client, &a, &format!("/v1/fits/{victim}"), LIMIT, |j| j["status"] == "running").await;
        assert_eq!(running["worker"].as_str(), Some(a.worker.as_str()), "{running}");
        // More jobs wait in the queue behind it.
        let mut others = Vec::new();
        for _ in 0..4 {
            others.push(submit_fit(&client, &a, &skid_fit(60)).await);
        }
        let b = Proc::serve(&url, &args);
        let c = Proc::worker(&url, &["--workers", "1", "--job-threads", "1", "--lease-s", "2"]);
        a.kill9();
        let killed_at = Instant::now();
        let limit = Duration::from_secs_f64(lease_s + 10.0);
        let fit = wait_for(&client, &b, &format!("/v1/fits/{victim}"), LIMIT, is_terminal).await;
        let took = killed_at.elapsed();
        assert_eq!(fit["status"], "done", "{fit}");
        assert!(took <= limit + Duration::from_secs(100), "sanity: {took:?}");
        assert_eq!(fit["attempts"], 2, "one start on the killed instance, one after: {fit}");
        let finisher = fit["worker"].as_str().unwrap();
        assert!(finisher == b.worker || finisher == c.worker, "finished by a live process: {fit}");
        eprintln!("the killed instance's fit was done {took:?} after the kill (lease {lease_s} s; limit {limit:?})");
        let mut all = vec![victim.clone()];
        all.extend(others);
        for id in &all {
            let job = wait_for(&client, &b, &format!("/v1/fits/{id}"), LIMIT, is_terminal).await;
            assert!(matches!(job["status"].as_str(), Some("done" | "failed" | "cancelled")), "{job}");
        }
        let done: Vec<String> = [&b, &c].iter().flat_map(|p| p.done()).chain(a.done()).collect();
        let unique: HashSet<&String> = done.iter().collect();
        assert_eq!(unique.len(), done.len(), "no job ran to completion twice: {done:?}");
        let client_db = connect(url.expose()).await;
        let stuck: i64 = client_db
            .query_one("SELECT COUNT(*) FROM jobs WHERE status IN ('queued', 'running')", &[])
            .await
            .unwrap()
            .get(0);
        assert_eq!(stuck, 0, "no job is left queued or running");
        assert!(took <= limit, "finished {took:?} after the kill, over lease + 10 s");
    })
    .await
    .expect("within the test timeout");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_a_cancel_and_an_event_stream_reach_a_fit_running_in_another_process() {
    let Some(url) = database().await else { return };
    tokio::time::timeout(LIMIT, async {
        let api = Proc::serve(&url, &["--workers", "0"]);
        let worker = Proc::worker(&url, &["--workers", "1", "--job-threads", "1"]);
        let client = reqwest::Client::new();
        // A short fit followed from the API-only instance to its end.
        let short = submit_fit(&client, &api, &skid_fit(150)).await;
        let events = client.get(api.url(&format!("/v1/fits/{short}/events"))).send().await.unwrap();
        assert_eq!(events.status(), 200);
        let text =
            tokio::time::timeout(Duration::from_secs(60), events.text()).await.expect("the stream ends").unwrap();
        assert!(text.contains("event: snapshot"), "{text}");
        assert!(text.contains("event: done"), "{text}");
        let done = get_json(&client, api.url(&format!("/v1/fits/{short}"))).await;
        assert_eq!((done["status"].as_str(), done["worker"].as_str()), (Some("done"), Some(worker.worker.as_str())));
        let last = text.lines().rev().find(|l| l.starts_with("data:")).unwrap();
        let last: Value = serde_json::from_str(last.trim_start_matches("data:").trim()).unwrap();
        assert_eq!(last["status"], "done", "the stream's last event is the end");

        // A long one cancelled through the API instance while the worker runs it.
        let long = submit_fit(&client, &api, &long_fit()).await;
        wait_for(&client, &api, &format!("/v1/fits/{long}"), LIMIT, |j| j["status"] == "running").await;
        let asked = Instant::now();
        let res = client.delete(api.url(&format!("/v1/fits/{long}"))).send().await.unwrap();
        assert!(res.status() == 200 || res.status() == 202, "{}", res.status());
        let fit = wait_for(&client, &api, &format!("/v1/fits/{long}"), Duration::from_secs(30), is_terminal).await;
        assert_eq!(fit["status"], "cancelled", "{fit}");
        assert!(fit["report"].is_object(), "a cancelled fit keeps its best so far: {fit}");
        eprintln!("a cancel from the API instance stopped the worker's fit in {:?}", asked.elapsed());
        // A queued fit cancelled from the API instance ends at once.
        let blocker = submit_fit(&client, &api, &long_fit()).await;
        let queued = submit_fit(&client, &api, &skid_fit(60)).await;
        let res = client.delete(api.url(&format!("/v1/fits/{queued}"))).send().await.unwrap();
        assert_eq!(res.status(), 200);
        let fit: Value = res.json().await.unwrap();
        assert_eq!(fit["status"], "cancelled", "{fit}");
        let res = client.delete(api.url(&format!("/v1/fits/{blocker}"))).send().await.unwrap();
        assert!(res.status().is_success());
    })
    .await
    .expect("within the test timeout");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_two_instances_starting_on_an_empty_database_at_once_both_come_up() {
    let Some(url) = database().await else { return };
    tokio::time::timeout(LIMIT, async {
        let (u1, u2) = (url.clone(), url.clone());
        let first = std::thread::spawn(move || Proc::serve(&u1, &["--workers", "1"]));
        let second = std::thread::spawn(move || Proc::serve(&u2, &["--workers", "1"]));
        let (a, b) = (first.join().expect("the first comes up"), second.join().expect("the second comes up"));
        let client = reqwest::Client::new();
        for p in [&a, &b] {
            let res = client.get(p.url("/healthz")).send().await.unwrap();
            assert_eq!(res.status(), 200);
        }
        let db = connect(url.expose()).await;
        let versions: Vec<i32> = db
            .query("SELECT version FROM schema_migrations ORDER BY version", &[])
            .await
            .unwrap()
            .iter()
            .map(|r| r.get(0))
            .collect();
        assert_eq!(versions, [1, 2, 3, 4], "each migration applied once");
        let id = submit_fit(&client, &b, &skid_fit(40)).await;
        let fit = wait_for(&client, &a, &format!("/v1/fits/{id}"), LIMIT, is_terminal).await;
        assert_eq!(fit["status"], "done", "{fit}");
    })
    .await
    .expect("within the test timeout");
}

async fn submit_study(client: &reqwest::Client, to: &Proc, doc: &Value) -> String {
    let res = client.post(to.url("/v1/studies")).json(doc).send().await.unwrap();
    assert_eq!(res.status(), 202);
    let body: Value = res.json().await.unwrap();
    body["id"].as_str().unwrap().to_string()
}

/// Two `serve` instances and a `worker` on `url`, each with one worker of one thread.
fn three_single_thread_processes(url: &DatabaseUrl) -> (Proc, Proc, Proc) {
    let one = ["--workers", "1", "--job-threads", "1"];
    (Proc::serve(url, &one), Proc::serve(url, &one), Proc::worker(url, &one))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_a_ten_thousand_run_study_is_sharded_across_processes_and_a_cancel_reaches_every_chunk() {
    let Some(url) = database().await else { return };
    tokio::time::timeout(Duration::from_secs(400), async {
        let (a, b, c) = three_single_thread_processes(&url);
        let names = HashMap::from([(a.worker.clone(), "a"), (b.worker.clone(), "b"), (c.worker.clone(), "c")]);
        let client = reqwest::Client::new();
        let doc = monte_carlo(10_000);
        let started = Instant::now();
        let id = submit_study(&client, &a, &doc).await;
        // Followed through the other API instance: the progress aggregates over the chunks.
        let mut seen = Vec::new();
        let study = loop {
            let s = get_json(&client, b.url(&format!("/v1/studies/{id}"))).await;
            if is_terminal(&s) {
                break s;
            }
            if let Some(n) = s["progress"]["evaluations"].as_u64() {
                seen.push(n);
            }
            assert!(started.elapsed() < Duration::from_secs(300), "the study did not end: {s}");
            tokio::time::sleep(Duration::from_millis(200)).await;
        };
        let took = started.elapsed();
        assert_eq!(study["status"], "done", "{study}");
        assert_eq!(study["progress"]["evaluations"], 10_000, "{study}");
        assert!(seen.windows(2).all(|w| w[0] <= w[1]), "progress never goes back: {seen:?}");
        assert!(seen.iter().any(|&n| n > 0 && n < 10_000), "progress between start and end: {seen:?}");
        let db = connect(url.expose()).await;
        let rows = db
            .query("SELECT worker, status, attempts FROM jobs WHERE parent_id = $1 ORDER BY seq", &[&id])
            .await
            .unwrap();
        assert_eq!(rows.len(), 10, "10,000 runs in chunks of 1,000");
        let mut by: HashMap<&str, usize> = HashMap::new();
        for r in &rows {
            let (worker, status, attempts): (String, String, i32) = (r.get(0), r.get(1), r.get(2));
            assert_eq!((status.as_str(), attempts), ("done", 1));
            *by.entry(names.get(&worker).copied().expect("one of the three processes")).or_default() += 1;
        }
        assert!(by.len() >= 2, "the chunks ran in more than one process: {by:?}");
        eprintln!("10,000-run study on three single-thread processes: {took:?}, chunks by process {by:?}");
        let csv = client.get(b.url(&format!("/v1/studies/{id}.csv"))).send().await.unwrap();
        assert_eq!(csv.status(), 200);
        let csv = csv.bytes().await.unwrap();
        let dir = crate::service::TempDir::new("cluster-study");
        let file = dir.0.join("study.json");
        std::fs::write(&file, doc.to_string()).unwrap();
        let cli_started = Instant::now();
        let out = Command::new(env!("CARGO_BIN_EXE_crashfit")).arg("study").arg(&file).arg("--csv").output().unwrap();
        eprintln!("crashfit study --csv of the same document: {:?}", cli_started.elapsed());
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        assert!(out.stdout == csv.as_ref(), "the sharded study's CSV differs from `crashfit study --csv`");

        // A long sharded study cancelled through the other instance: every chunk ends.
        let long = submit_study(&client, &a, &monte_carlo(100_000)).await;
        wait_for(&client, &b, &format!("/v1/studies/{long}"), LIMIT, |s| {
            s["status"] == "running" && s["progress"]["evaluations"].as_u64().unwrap_or(0) > 0
        })
        .await;
        let res = client.delete(b.url(&format!("/v1/studies/{long}"))).send().await.unwrap();
        assert!(res.status() == 200 || res.status() == 202, "{}", res.status());
        let study = wait_for(&client, &b, &format!("/v1/studies/{long}"), Duration::from_secs(60), is_terminal).await;
        assert_eq!(study["status"], "cancelled", "{study}");
        let completed = study["result"]["completed"].as_u64().unwrap();
        assert!(completed < 100_000, "{completed}");
        let csv = client.get(b.url(&format!("/v1/studies/{long}.csv"))).send().await.unwrap().text().await.unwrap();
        assert_eq!(csv.lines().count() as u64, completed + 1, "the table holds the finished prefix");
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            let open: i64 = db
                .query_one(
                    "SELECT COUNT(*) FROM jobs WHERE parent_id = $1 AND status IN ('queued', 'running')",
                    &[&long],
                )
                .await
                .unwrap()
                .get(0);
            if open == 0 {
                break;
            }
            assert!(Instant::now() < deadline, "{open} chunks still queued or running after the cancel");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let cancelled: i64 = db
            .query_one("SELECT COUNT(*) FROM jobs WHERE parent_id = $1 AND status = 'cancelled'", &[&long])
            .await
            .unwrap()
            .get(0);
        assert!(cancelled > 0, "the cancel reached the chunks");
    })
    .await
    .expect("within the test timeout");
}

/// `(worker, status, attempts)` of every ensemble round of uncertainty run `id`, in `seq` order.
async fn round_chunks(db: &tokio_postgres::Client, id: &str) -> Vec<(String, String, i32)> {
    db.query(
        "SELECT worker, status, attempts FROM jobs WHERE kind = 'uncertainty_chunk' AND parent_id LIKE $1 || '.%'
         ORDER BY seq",
        &[&id],
    )
    .await
    .unwrap()
    .iter()
    .map(|r| (r.get::<_, Option<String>>(0).unwrap_or_default(), r.get(1), r.get(2)))
    .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_an_uncertainty_run_of_three_ensembles_is_sharded_across_processes_and_a_cancel_reaches_its_chunks() {
    let Some(url) = database().await else { return };
    tokio::time::timeout(Duration::from_secs(400), async {
        let (a, b, c) = three_single_thread_processes(&url);
        let names = HashMap::from([(a.worker.clone(), "a"), (b.worker.clone(), "b"), (c.worker.clone(), "c")]);
        let client = reqwest::Client::new();
        let spec = crate::uncertainty::ensembles_case(3);
        let started = Instant::now();
        let id = submit_case(&client, &a, "/v1/uncertainties", &spec).await;
        // Followed through the other API instance.
        let run = wait_for(&client, &b, &format!("/v1/uncertainties/{id}"), LIMIT, is_terminal).await;
        let took = started.elapsed();
        assert_eq!(run["status"], "done", "{run}");
        let report = run["result"].clone();
        assert_eq!(report["walkers"], 36);
        let db = connect(url.expose()).await;
        let rows = round_chunks(&db, &id).await;
        let rounds = report["steps"].as_u64().unwrap().div_ceil(50) as usize;
        assert_eq!(rows.len(), 3 * rounds, "three ensembles a round: {rows:?}");
        let mut by: HashMap<&str, usize> = HashMap::new();
        for (worker, status, attempts) in &rows {
            assert_eq!((status.as_str(), *attempts), ("done", 1));
            *by.entry(names.get(worker).copied().expect("one of the three processes")).or_default() += 1;
        }
        assert!(by.len() >= 2, "the chunks ran in more than one process: {by:?}");
        eprintln!(
            "three-ensemble uncertainty run on three single-thread processes: {took:?}, chunks by process {by:?}"
        );
        let dir = crate::service::TempDir::new("cluster-uncertainty");
        let cli = crate::service_uncertainty::cli_report(&dir.0, &spec);
        assert!(
            crate::service_uncertainty::without_wall_times(report)
                == crate::service_uncertainty::without_wall_times(cli),
            "the sharded run's report differs from `crashfit uncertainty`'s"
        );

        // A long run of two ensembles (the paper's fit (c)) cancelled through the other instance
        // while it samples: every chunk of every round ends, and the run ends cancelled.
        let mut long = fixture_spec("uncertainty_paper_steering_free.json");
        let u = long.uncertainty.as_mut().expect("an uncertainty block");
        (u.time_limit_s, u.ensembles) = (250.0, 2);
        long.fit.as_mut().expect("a fit block").time_limit_s = 100.0;
        let long_id = submit_case(&client, &a, "/v1/uncertainties", &long).await;
        let deadline = Instant::now() + LIMIT;
        while round_chunks(&db, &long_id).await.iter().all(|(_, status, _)| status != "running") {
            assert!(Instant::now() < deadline, "no round of the long run started");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let res = client.delete(b.url(&format!("/v1/uncertainties/{long_id}"))).send().await.unwrap();
        assert!(res.status() == 200 || res.status() == 202, "{}", res.status());
        let run =
            wait_for(&client, &b, &format!("/v1/uncertainties/{long_id}"), Duration::from_secs(60), is_terminal).await;
        assert_eq!(run["status"], "cancelled", "{run}");
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            let rows = round_chunks(&db, &long_id).await;
            let open = rows.iter().filter(|(_, s, _)| s == "queued" || s == "running").count();
            if open == 0 {
                assert!(rows.iter().any(|(_, s, _)| s == "cancelled"), "the cancel reached the chunks: {rows:?}");
                break;
            }
            assert!(Instant::now() < deadline, "{open} chunks still queued or running after the cancel");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    })
    .await
    .expect("within the test timeout");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_a_worker_stopped_by_sigterm_gives_its_fit_back_and_another_process_finishes_it() {
    let Some(url) = database().await else { return };
    tokio::time::timeout(LIMIT, async {
        let api = Proc::serve(&url, &["--workers", "0"]);
        let mut first = Proc::worker(&url, &["--workers", "1", "--job-threads", "1"]);
        let client = reqwest::Client::new();
        let mut spec = long_fit();
        spec.fit.as_mut().unwrap().time_limit_s = 3.0;
        let id = submit_fit(&client, &api, &spec).await;
        let running = wait_for(&client, &api, &format!("/v1/fits/{id}"), LIMIT, |j| j["status"] == "running").await;
        assert_eq!(running["worker"].as_str(), Some(first.worker.as_str()), "{running}");
        let second = Proc::worker(&url, &["--workers", "1", "--job-threads", "1"]);
        first.terminate();
        let exit = first.child.wait().unwrap();
        assert!(exit.success(), "the stopped worker exits cleanly: {exit}");
        let fit = wait_for(&client, &api, &format!("/v1/fits/{id}"), LIMIT, is_terminal).await;
        assert_eq!(fit["status"], "done", "{fit}");
        assert_eq!(fit["worker"].as_str(), Some(second.worker.as_str()), "{fit}");
        assert_eq!(fit["attempts"], 1, "a start given back by a graceful stop is not counted: {fit}");
        assert!(first.done().is_empty(), "the stopped worker finished nothing");
    })
    .await
    .expect("within the test timeout");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_a_chunk_that_exhausts_its_attempts_fails_its_study_with_a_detail_naming_it() {
    let Some(url) = database().await else { return };
    tokio::time::timeout(LIMIT, async {
        let once = ["--workers", "1", "--job-threads", "1", "--lease-s", "2", "--max-attempts", "1"];
        let api = Proc::serve(&url, &["--workers", "0", "--lease-s", "2", "--max-attempts", "1"]);
        let mut w1 = Proc::worker(&url, &once);
        let mut w2 = Proc::worker(&url, &once);
        let client = reqwest::Client::new();
        let id = submit_study(&client, &api, &monte_carlo(10_000)).await;
        let running = wait_for(&client, &api, &format!("/v1/studies/{id}"), LIMIT, |s| s["status"] == "running").await;
        let holder = running["worker"].as_str().unwrap().to_string();
        // Kill -9 the process that does not hold the study while it runs one of its chunks.
        let other = if holder == w1.worker { &mut w2 } else { &mut w1 };
        let db = connect(url.expose()).await;
        let deadline = Instant::now() + Duration::from_secs(60);
        let chunk: String = loop {
            let row = db
                .query_opt(
                    "SELECT id FROM jobs WHERE parent_id = $1 AND status = 'running' AND worker = $2",
                    &[&id, &other.worker],
                )
                .await
                .unwrap();
            if let Some(r) = row {
                break r.get(0);
            }
            assert!(Instant::now() < deadline, "the other worker never ran a chunk");
            tokio::time::sleep(Duration::from_millis(20)).await;
        };
        other.kill9();
        let study = wait_for(&client, &api, &format!("/v1/studies/{id}"), LIMIT, is_terminal).await;
        assert_eq!(study["status"], "failed", "{study}");
        let detail = study["detail"].as_str().unwrap();
        let k: usize = chunk.rsplit('.').next().unwrap().parse().unwrap();
        assert!(
            detail.starts_with(&format!("chunk {} of 10 (1000 runs) failed after 1 attempt(s)", k + 1)),
            "{detail}"
        );
        assert!(detail.contains("lease expired"), "{detail}");
        // The study's other chunks are cancelled with it.
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            let open: i64 = db
                .query_one("SELECT COUNT(*) FROM jobs WHERE status IN ('queued', 'running')", &[])
                .await
                .unwrap()
                .get(0);
            if open == 0 {
                break;
            }
            assert!(Instant::now() < deadline, "{open} jobs still queued or running");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    })
    .await
    .expect("within the test timeout");
}
