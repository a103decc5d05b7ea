//! Per-operation latency of the two job stores: SQLite in a scratch data directory, and
//! PostgreSQL on a fresh database of the server at `CRASHFIT_TEST_DATABASE_URL` (skipped
//! without it; `.ci/postgres start` makes one). Each operation runs `CRASHFIT_BENCH_JOBS` times
//! (default 300) through the `JobStore` trait, as the service calls it, and the median and mean
//! wall time per call are printed in milliseconds.
//!
//! The claim path of a worker on a shared store is measured too: `claim` (the oldest queued job,
//! `FOR UPDATE SKIP LOCKED` on PostgreSQL), `save_progress_of` (once a second while a job runs),
//! `renew` (twice a second: the lease and the cancel flag) and `finish_of`.
//!
//! `cargo bench --bench store`.

use std::sync::Arc;
use std::time::{Duration, Instant};

use crashfit::store::{DatabaseUrl, Finish, JobKind, JobStatus, JobStore, PgOptions, PgStore, Renewal, Store};

fn main() {
    let jobs: usize = std::env::var("CRASHFIT_BENCH_JOBS").ok().and_then(|n| n.parse().ok()).unwrap_or(300);
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    runtime.block_on(async {
        let dir = tempfile::tempdir().unwrap();
        let (sqlite, _) = Store::open(dir.path()).unwrap();
        measure("sqlite", Arc::new(sqlite), jobs).await;
        match std::env::var("CRASHFIT_TEST_DATABASE_URL") {
            Ok(server) => {
                let url = fresh_database(&server).await;
                let (pg, _) = PgStore::open(&url, PgOptions::default()).await.unwrap();
                measure("postgres", Arc::new(pg), jobs).await;
            }
            Err(_) => println!("postgres: skipped (set CRASHFIT_TEST_DATABASE_URL, see .ci/postgres)"),
        }
    });
}

async fn fresh_database(server: &str) -> DatabaseUrl {
    let (client, connection) = tokio_postgres::connect(server, tokio_postgres::NoTls).await.unwrap();
    tokio::spawn(connection);
    let name = format!("crashfit_bench_{}", uuid::Uuid::new_v4().simple());
    client.batch_execute(&format!("CREATE DATABASE {name}")).await.unwrap();
    let base = server.split('?').next().unwrap();
    let cut = base.rfind('/').filter(|&i| i > base.find("://").map_or(0, |s| s + 2)).unwrap_or(base.len());
    DatabaseUrl::new(format!("{}/{name}", &base[..cut]))
}

async fn measure(backend: &str, store: Arc<dyn JobStore>, jobs: usize) {
    let ids: Vec<String> = (0..jobs).map(|i| format!("bench-{i}")).collect();
    // A fit's document and a progress snapshot of realistic size (a few kB).
    let input = format!("{{\"name\":\"bench\",\"pad\":\"{}\"}}", "x".repeat(4000));
    let progress = format!("{{\"evaluations\":1000,\"pad\":\"{}\"}}", "y".repeat(1000));
    let result = format!("{{\"report\":\"{}\"}}", "z".repeat(8000));
    let mut times: Vec<(&str, Vec<Duration>)> = Vec::new();

    let mut t = Vec::with_capacity(jobs);
    for id in &ids {
        let start = Instant::now();
        store.insert_queued(JobKind::Fit, id, Some("bench"), &input).await.unwrap();
        t.push(start.elapsed());
    }
    times.push(("insert_queued", t));

    let mut t = Vec::with_capacity(jobs);
    for id in &ids {
        let start = Instant::now();
        assert!(store.mark_running(id).await.unwrap());
        t.push(start.elapsed());
    }
    times.push(("mark_running", t));

    let mut t = Vec::with_capacity(jobs);
    for id in &ids {
        let start = Instant::now();
        assert!(store.save_progress(id, &progress).await.unwrap());
        t.push(start.elapsed());
    }
    times.push(("save_progress", t));

    let finish = Finish {
        status: JobStatus::Done,
        result_json: Some(&result),
        result_csv: None,
        result_svg: None,
        error_percent: Some(1.0),
        progress_json: Some(&progress),
        detail: None,
    };
    let mut t = Vec::with_capacity(jobs);
    for id in &ids {
        let start = Instant::now();
        assert!(store.finish(id, &finish).await.unwrap());
        t.push(start.elapsed());
    }
    times.push(("finish", t));

    let mut t = Vec::with_capacity(jobs);
    for id in &ids {
        let start = Instant::now();
        assert!(store.get(JobKind::Fit, id).await.unwrap().is_some());
        t.push(start.elapsed());
    }
    times.push(("get", t));

    // The claim path a worker takes: claim the oldest queued job, save its progress, finish it.
    let claim_ids: Vec<String> = (0..jobs).map(|i| format!("claim-{i}")).collect();
    for id in &claim_ids {
        store.insert_queued(JobKind::Fit, id, Some("bench"), &input).await.unwrap();
    }
    let mut t = Vec::with_capacity(jobs);
    let mut claims = Vec::with_capacity(jobs);
    for _ in &claim_ids {
        let start = Instant::now();
        claims.push(store.claim().await.unwrap().expect("a queued job"));
        t.push(start.elapsed());
    }
    times.push(("claim", t));
    let mut t = Vec::with_capacity(jobs);
    for c in &claims {
        let start = Instant::now();
        assert!(store.save_progress_of(&c.id, c.attempt, &progress).await.unwrap());
        t.push(start.elapsed());
    }
    times.push(("save_progress_of", t));
    let mut t = Vec::with_capacity(jobs);
    for c in &claims {
        let start = Instant::now();
        assert!(matches!(store.renew(&c.id, c.attempt).await.unwrap(), Renewal::Held { .. }));
        t.push(start.elapsed());
    }
    times.push(("renew", t));
    let mut t = Vec::with_capacity(jobs);
    for c in &claims {
        let start = Instant::now();
        assert!(store.finish_of(&c.id, c.attempt, &finish).await.unwrap());
        t.push(start.elapsed());
    }
    times.push(("finish_of", t));

    for (op, mut t) in times {
        t.sort();
        let ms = |d: Duration| d.as_secs_f64() * 1e3;
        let mean = t.iter().map(|&d| ms(d)).sum::<f64>() / t.len() as f64;
        println!(
            "{backend:>8} {op:<16} median {:7.3} ms  mean {:7.3} ms  p95 {:7.3} ms  ({} calls)",
            ms(t[t.len() / 2]),
            mean,
            ms(t[t.len() * 95 / 100]),
            t.len()
        );
    }
}
