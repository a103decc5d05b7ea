//! The job store suite: one set of tests run against the SQLite store (in a scratch data
//! directory) and against the PostgreSQL store (each test on a fresh database of the server at
//! `CRASHFIT_TEST_DATABASE_URL`, so they run in parallel; `.ci/postgres start` makes one).
//! Without that variable the PostgreSQL variants print why they are skipped and pass; with
//! `CRASHFIT_REQUIRE_POSTGRES=1` they fail instead.

use std::io::Write;
use std::sync::Arc;

use axum::http::StatusCode;
use crashfit::service::{app, AppState, Config};
use crashfit::store::{
    redact_url, CancelRequest, DatabaseUrl, Finish, JobKind, JobStatus, JobStore, PgOptions, PgStore, Renewal, Store,
    StoreError, INTERRUPTED_ON_OPEN,
};
use tokio_postgres::NoTls;

use crate::service::{case_body, get, post, send, skid_fit, TempDir, TEST_TIMEOUT};

// ---------------------------------------------------------------------------------------------
// Backends
// ---------------------------------------------------------------------------------------------

/// Where a test's store lives; [`Backend::open`] opens (or reopens) it.
enum Backend {
    Sqlite(TempDir),
    Postgres(DatabaseUrl),
}

impl Backend {
    fn sqlite() -> Self {
        Backend::Sqlite(TempDir::new("store"))
    }

    /// A fresh, empty database on the test server, or `None` (after saying so) without one.
    async fn postgres() -> Option<Self> {
        fresh_database().await.map(Backend::Postgres)
    }

    /// Open the store, running its startup recovery; returns it and how many jobs recovery marked.
    async fn open(&self) -> (Arc<dyn JobStore>, usize) {
        match self {
            Backend::Sqlite(dir) => {
                let (store, n) = Store::open(&dir.0).expect("the SQLite store opens");
                (Arc::new(store), n)
            }
            Backend::Postgres(url) => {
                let (store, n) = PgStore::open(url, PgOptions::default()).await.expect("the PostgreSQL store opens");
                (Arc::new(store), n)
            }
        }
    }

    fn is_postgres(&self) -> bool {
        matches!(self, Backend::Postgres(_))
    }
}

/// The server's URL from `CRASHFIT_TEST_DATABASE_URL`, or `None` after printing why the test is
/// skipped; panics instead when `CRASHFIT_REQUIRE_POSTGRES=1`.
fn server_url() -> Option<String> {
    match std::env::var("CRASHFIT_TEST_DATABASE_URL") {
        Ok(url) if !url.is_empty() => Some(url),
        _ => {
            let required = std::env::var("CRASHFIT_REQUIRE_POSTGRES").is_ok_and(|v| v == "1");
            assert!(
                !required,
                "CRASHFIT_REQUIRE_POSTGRES=1 but CRASHFIT_TEST_DATABASE_URL is not set (see .ci/postgres)"
            );
            // Straight to stderr, past the test harness's capture, so a plain `cargo test` shows it.
            let _ = writeln!(
                std::io::stderr(),
                "skipped: no PostgreSQL (set CRASHFIT_TEST_DATABASE_URL, see .ci/postgres)"
            );
            None
        }
    }
}

/// `url` naming database `db` instead of its own.
fn with_database(url: &str, db: &str) -> String {
    let (main, query) = url.split_once('?').map_or((url, None), |(m, q)| (m, Some(q)));
    let authority_start = main.find("://").map_or(0, |i| i + 3);
    let path_start = main[authority_start..].find('/').map_or(main.len(), |i| authority_start + i);
    let mut out = format!("{}/{db}", &main[..path_start]);
    if let Some(q) = query {
        out.push('?');
        out.push_str(q);
    }
    out
}

pub(crate) async fn connect(url: &str) -> tokio_postgres::Client {
    let (client, connection) = tokio_postgres::connect(url, NoTls).await.expect("connect to the test PostgreSQL");
    tokio::spawn(connection);
    client
}

/// A new, empty database on the test server.
pub(crate) async fn fresh_database() -> Option<DatabaseUrl> {
    let server = server_url()?;
    let name = format!("crashfit_test_{}", uuid::Uuid::new_v4().simple());
    connect(&server).await.batch_execute(&format!("CREATE DATABASE {name}")).await.expect("create a test database");
    Some(DatabaseUrl::new(with_database(&server, &name)))
}

/// One async test per backend, `sqlite` and `postgres`, in a module named after the test.
macro_rules! on_both_stores {
    ($($name:ident),* $(,)?) => {$(
        mod $name {
            #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
            async fn sqlite() {
                tokio::time::timeout(crate::service::TEST_TIMEOUT, super::$name(super::Backend::sqlite()))
                    .await
                    .expect("within the test timeout");
            }

            #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
            async fn postgres() {
                let Some(backend) = super::Backend::postgres().await else { return };
                tokio::time::timeout(crate::service::TEST_TIMEOUT, super::$name(backend))
                    .await
                    .expect("within the test timeout");
            }
        }
    )*};
}

on_both_stores!(
    insert_get_list_and_count,
    progress_is_saved_only_while_running,
    a_finished_job_cannot_be_finished_twice,
    cancels_as_the_service_makes_them,
    jobs_survive_a_restart,
    opening_twice_leaves_the_schema_alone,
    the_health_check_writes_and_reads_back,
    chunk_tasks_are_claimed_guarded_released_and_cancelled_with_their_parent,
);

// ---------------------------------------------------------------------------------------------
// The generic suite
// ---------------------------------------------------------------------------------------------

fn done_with(result: &str) -> Finish<'_> {
    Finish {
        status: JobStatus::Done,
        result_json: Some(result),
        result_csv: Some("a,b\n1,2\n"),
        result_svg: Some("<svg/>"),
        error_percent: Some(1.25),
        progress_json: None,
        detail: None,
    }
}

async fn chunk_tasks_are_claimed_guarded_released_and_cancelled_with_their_parent(backend: Backend) {
    let (store, _) = backend.open().await;
    store.insert_queued(JobKind::Study, "p", Some("sharded"), "{}").await.unwrap();
    let parent = store.claim().await.unwrap().expect("the study is claimed");
    assert_eq!(parent.id, "p");
    let chunks: Vec<(String, String)> = (0..3).map(|k| (format!("p.{k}"), format!("{{\"k\":{k}}}"))).collect();
    assert_eq!(store.insert_chunks(JobKind::StudyChunk, "p", &chunks).await.unwrap(), 3);
    assert_eq!(
        store.insert_chunks(JobKind::StudyChunk, "p", &chunks).await.unwrap(),
        0,
        "a later attempt of the parent keeps them"
    );
    // Chunks are jobs of their own kind: not studies, not listed with them.
    assert!(store.get(JobKind::Study, "p.0").await.unwrap().is_none());
    assert_eq!(store.list(JobKind::Study, 10, None).await.unwrap().len(), 1);
    assert_eq!(store.queue_depth().await.unwrap(), 3);
    // The parent's worker claims them oldest first; any worker's claim takes them too.
    assert_eq!(store.claim_chunk_of("other").await.unwrap(), None);
    let c0 = store.claim_chunk_of("p").await.unwrap().expect("a queued chunk");
    assert_eq!(
        (c0.id.as_str(), c0.kind, c0.attempt, c0.input_json.as_str()),
        ("p.0", JobKind::StudyChunk, 1, r#"{"k":0}"#)
    );
    let c1 = store.claim().await.unwrap().expect("a chunk is claimed like any job");
    assert_eq!((c1.id.as_str(), c1.kind), ("p.1", JobKind::StudyChunk));
    // Progress and the finish are guarded by the attempt, as for every job.
    assert!(store.save_progress_of("p.0", 1, r#"{"evaluations":5}"#).await.unwrap());
    let done = Finish { result_json: Some(r#"{"rows":[]}"#), ..Finish::without_result(JobStatus::Done, None) };
    assert!(!store.finish_of("p.0", 2, &done).await.unwrap(), "a stale attempt cannot finish a chunk");
    assert!(store.finish_of("p.0", 1, &done).await.unwrap());
    let rows = store.chunks_of("p").await.unwrap();
    let ids: Vec<&str> = rows.iter().map(|r| r.id.as_str()).collect();
    assert_eq!(ids, ["p.0", "p.1", "p.2"], "in the order they were stored");
    let statuses: Vec<JobStatus> = rows.iter().map(|r| r.status).collect();
    assert_eq!(statuses, [JobStatus::Done, JobStatus::Running, JobStatus::Queued]);
    assert_eq!(rows[0].progress_json.as_deref(), Some(r#"{"evaluations":5}"#));
    assert_eq!((rows[1].worker.as_deref(), rows[1].attempts), (Some(store.worker()), 1));
    assert_eq!(store.chunk_results("p").await.unwrap(), [("p.0".to_string(), r#"{"rows":[]}"#.to_string())]);
    // A graceful stop gives a running chunk back to the queue, its attempt not counted.
    assert!(store.release("p.1", 1).await.unwrap());
    assert!(!store.release("p.1", 1).await.unwrap(), "released once");
    let p1 = store.chunks_of("p").await.unwrap().remove(1);
    assert_eq!((p1.status, p1.worker, p1.attempts), (JobStatus::Queued, None, 0));
    let again = store.claim_chunk_of("p").await.unwrap().expect("the released chunk is queued again");
    assert_eq!((again.id.as_str(), again.attempt), ("p.1", 1));
    // A DELETE of the parent reaches every chunk: queued ones end, running ones are asked to stop.
    assert_eq!(store.request_cancel(JobKind::Study, "p").await.unwrap(), CancelRequest::Requested);
    assert_eq!(store.renew("p.1", 1).await.unwrap(), Renewal::Held { cancel_requested: true });
    let statuses: Vec<JobStatus> = store.chunks_of("p").await.unwrap().iter().map(|r| r.status).collect();
    assert_eq!(statuses, [JobStatus::Done, JobStatus::Running, JobStatus::Cancelled]);
    assert_eq!(store.cancel_chunks("p").await.unwrap(), 1, "only the running chunk is left to reach");
    assert_eq!(store.queue_depth().await.unwrap(), 0);
}

async fn insert_get_list_and_count(backend: Backend) {
    let (store, recovered) = backend.open().await;
    assert_eq!(recovered, 0, "a new store has nothing to recover");
    let mut seqs = Vec::new();
    for i in 0..5 {
        let name = format!("fit {i}");
        seqs.push(
            store.insert_queued(JobKind::Fit, &format!("f{i}"), Some(&name), &format!("{{\"i\":{i}}}")).await.unwrap(),
        );
    }
    let study_seq = store.insert_queued(JobKind::Study, "s0", None, "{}").await.unwrap();
    assert!(seqs.windows(2).all(|w| w[0] < w[1]) && seqs[4] < study_seq, "seq increases: {seqs:?} {study_seq}");

    let fit = store.get(JobKind::Fit, "f3").await.unwrap().expect("f3 is stored");
    assert_eq!((fit.id.as_str(), fit.kind, fit.status), ("f3", JobKind::Fit, JobStatus::Queued));
    assert_eq!((fit.name.as_deref(), fit.input_json.as_str()), (Some("fit 3"), r#"{"i":3}"#));
    assert_eq!((fit.progress_json, fit.result_json, fit.started_at, fit.finished_at), (None, None, None, None));
    assert!(fit.created_at.ends_with('Z') && fit.created_at.contains('T'), "RFC 3339 UTC: {}", fit.created_at);
    assert!(store.get(JobKind::Study, "f3").await.unwrap().is_none(), "a fit is not a study");
    assert!(store.get(JobKind::Fit, "nope").await.unwrap().is_none());

    // Newest first, two a page, the cursor excluding itself.
    let page1 = store.list(JobKind::Fit, 2, None).await.unwrap();
    assert_eq!(page1.iter().map(|r| r.id.as_str()).collect::<Vec<_>>(), ["f4", "f3"]);
    let page2 = store.list(JobKind::Fit, 2, Some(page1[1].seq)).await.unwrap();
    assert_eq!(page2.iter().map(|r| r.id.as_str()).collect::<Vec<_>>(), ["f2", "f1"]);
    let page3 = store.list(JobKind::Fit, 2, Some(page2[1].seq)).await.unwrap();
    assert_eq!(page3.iter().map(|r| r.id.as_str()).collect::<Vec<_>>(), ["f0"]);
    assert_eq!(store.list(JobKind::Study, 10, None).await.unwrap().len(), 1);
    assert_eq!(store.list(JobKind::Uncertainty, 10, None).await.unwrap().len(), 0);

    assert!(store.mark_running("f0").await.unwrap());
    assert!(store.finish("f0", &done_with("{}")).await.unwrap());
    assert!(store.finish("f1", &Finish::without_result(JobStatus::Failed, Some("bad"))).await.unwrap());
    let mut counts = store.count_by_status(JobKind::Fit).await.unwrap();
    counts.sort_by_key(|(s, _)| s.as_str());
    assert_eq!(counts, [(JobStatus::Done, 1), (JobStatus::Failed, 1), (JobStatus::Queued, 3)]);
    assert_eq!(store.count_by_status(JobKind::Study).await.unwrap(), [(JobStatus::Queued, 1)]);
    let listed = store.list(JobKind::Fit, 10, None).await.unwrap();
    let f0 = listed.iter().find(|r| r.id == "f0").unwrap();
    assert_eq!((f0.status, f0.error_percent, f0.finished_at.is_some()), (JobStatus::Done, Some(1.25), true));
}

async fn progress_is_saved_only_while_running(backend: Backend) {
    let (store, _) = backend.open().await;
    store.insert_queued(JobKind::Fit, "p", None, "{}").await.unwrap();
    assert!(!store.save_progress("p", r#"{"n":0}"#).await.unwrap(), "a queued job has no progress");
    assert!(store.mark_running("p").await.unwrap());
    assert!(!store.mark_running("p").await.unwrap(), "a running job does not start again");
    let running = store.get(JobKind::Fit, "p").await.unwrap().unwrap();
    assert_eq!(running.status, JobStatus::Running);
    assert!(running.started_at.is_some());
    assert!(store.save_progress("p", r#"{"n":1}"#).await.unwrap());
    assert!(store.save_progress("p", r#"{"n":2}"#).await.unwrap());
    assert_eq!(store.get(JobKind::Fit, "p").await.unwrap().unwrap().progress_json.as_deref(), Some(r#"{"n":2}"#));
    // A finish without progress keeps the saved one.
    assert!(store.finish("p", &done_with(r#"{"r":1}"#)).await.unwrap());
    assert!(!store.save_progress("p", r#"{"n":3}"#).await.unwrap(), "a finished job takes no progress");
    let done = store.get(JobKind::Fit, "p").await.unwrap().unwrap();
    assert_eq!(done.progress_json.as_deref(), Some(r#"{"n":2}"#));
    assert_eq!(done.result_json.as_deref(), Some(r#"{"r":1}"#));
    assert_eq!((done.result_csv.as_deref(), done.result_svg.as_deref()), (Some("a,b\n1,2\n"), Some("<svg/>")));
    assert!(store.save_progress("unknown", "{}").await.is_ok_and(|saved| !saved));
}

async fn a_finished_job_cannot_be_finished_twice(backend: Backend) {
    let (store, _) = backend.open().await;
    store.insert_queued(JobKind::Uncertainty, "u", Some("u"), "{}").await.unwrap();
    assert!(store.mark_running("u").await.unwrap());
    assert!(store.finish("u", &done_with(r#"{"first":true}"#)).await.unwrap());
    let second = Finish { progress_json: Some("{}"), ..Finish::without_result(JobStatus::Failed, Some("late")) };
    assert!(!store.finish("u", &second).await.unwrap(), "the second finish is refused");
    let row = store.get(JobKind::Uncertainty, "u").await.unwrap().unwrap();
    assert_eq!(
        (row.status, row.result_json.as_deref(), row.detail),
        (JobStatus::Done, Some(r#"{"first":true}"#), None)
    );
    assert!(!store.mark_running("u").await.unwrap(), "a finished job does not start again");
    assert!(!store.finish("unknown", &done_with("{}")).await.unwrap());
}

async fn cancels_as_the_service_makes_them(backend: Backend) {
    let (store, _) = backend.open().await;
    // A queued job cancelled before a worker took it: cancelled without a result, and a worker
    // that reaches it afterwards cannot start it.
    store.insert_queued(JobKind::Fit, "q", None, "{}").await.unwrap();
    assert!(store.finish("q", &Finish::without_result(JobStatus::Cancelled, None)).await.unwrap());
    assert!(!store.mark_running("q").await.unwrap());
    let q = store.get(JobKind::Fit, "q").await.unwrap().unwrap();
    assert_eq!((q.status, q.started_at, q.result_json), (JobStatus::Cancelled, None, None));
    assert!(q.finished_at.is_some());
    // A running job cancelled: its best so far and last progress are kept.
    store.insert_queued(JobKind::Study, "r", None, "{}").await.unwrap();
    assert!(store.mark_running("r").await.unwrap());
    assert!(store.save_progress("r", r#"{"runs":4}"#).await.unwrap());
    let cancel =
        Finish { status: JobStatus::Cancelled, progress_json: Some(r#"{"runs":5}"#), ..done_with(r#"{"runs":[1]}"#) };
    assert!(store.finish("r", &cancel).await.unwrap());
    let r = store.get(JobKind::Study, "r").await.unwrap().unwrap();
    assert_eq!((r.status, r.result_json.as_deref()), (JobStatus::Cancelled, Some(r#"{"runs":[1]}"#)));
    assert_eq!(r.progress_json.as_deref(), Some(r#"{"runs":5}"#));
    // The shutdown's end of a job it stopped is one more guarded finish: refused once cancelled.
    let interrupted = Finish::without_result(JobStatus::Interrupted, Some("the server shut down"));
    assert!(!store.finish("r", &interrupted).await.unwrap());
}

async fn jobs_survive_a_restart(backend: Backend) {
    let (store, _) = backend.open().await;
    store.insert_queued(JobKind::Fit, "kept", Some("kept"), r#"{"case":1}"#).await.unwrap();
    assert!(store.mark_running("kept").await.unwrap());
    assert!(store.finish("kept", &done_with(r#"{"report":1}"#)).await.unwrap());
    store.insert_queued(JobKind::Fit, "left", None, r#"{"case":2}"#).await.unwrap();
    assert!(store.mark_running("left").await.unwrap());
    let before = store.get(JobKind::Fit, "kept").await.unwrap().unwrap();
    drop(store);

    let (store, recovered) = backend.open().await;
    assert_eq!(store.get(JobKind::Fit, "kept").await.unwrap().unwrap(), before, "a finished job is unchanged");
    let left = store.get(JobKind::Fit, "left").await.unwrap().unwrap();
    assert_eq!(left.input_json, r#"{"case":2}"#, "the document of an unfinished job is kept");
    if backend.is_postgres() {
        // Its lease has not expired: for all this process knows, another one still runs it.
        assert_eq!((recovered, left.status), (0, JobStatus::Running));
    } else {
        // The data directory's lock proves its process is gone.
        assert_eq!(
            (recovered, left.status, left.detail.as_deref()),
            (1, JobStatus::Interrupted, Some(INTERRUPTED_ON_OPEN))
        );
    }
    let seq = store.insert_queued(JobKind::Fit, "after", None, "{}").await.unwrap();
    assert!(seq > before.seq, "sequence numbers continue after a restart");
}

async fn opening_twice_leaves_the_schema_alone(backend: Backend) {
    let (store, _) = backend.open().await;
    store.insert_queued(JobKind::Fit, "a", None, "{}").await.unwrap();
    drop(store);
    let (store, _) = backend.open().await;
    assert_eq!(store.list(JobKind::Fit, 10, None).await.unwrap().len(), 1);
    drop(store);
    if let Backend::Postgres(url) = &backend {
        let (store, _) = PgStore::open(url, PgOptions::default()).await.unwrap();
        assert_eq!(store.applied_migrations().await.unwrap(), [1, 2, 3, 4], "each migration is applied once");
    }
}

async fn the_health_check_writes_and_reads_back(backend: Backend) {
    let (store, _) = backend.open().await;
    for _ in 0..3 {
        store.check_health().await.expect("healthy");
    }
    assert!(!store.location().is_empty());
}

// ---------------------------------------------------------------------------------------------
// PostgreSQL only: concurrent migrations and leases
// ---------------------------------------------------------------------------------------------

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_two_stores_opening_one_empty_database_at_once_both_succeed_with_one_schema() {
    let Some(url) = fresh_database().await else { return };
    tokio::time::timeout(TEST_TIMEOUT, async {
        let (a, b) = tokio::join!(
            tokio::spawn({
                let url = url.clone();
                async move { PgStore::open(&url, PgOptions::default()).await }
            }),
            tokio::spawn({
                let url = url.clone();
                async move { PgStore::open(&url, PgOptions::default()).await }
            }),
        );
        let (a, _) = a.unwrap().expect("the first opener succeeds");
        let (b, _) = b.unwrap().expect("the second opener succeeds");
        assert_eq!(a.applied_migrations().await.unwrap(), [1, 2, 3, 4]);
        assert_ne!(a.worker(), b.worker(), "each store is its own worker");
        a.insert_queued(JobKind::Fit, "from-a", None, "{}").await.unwrap();
        assert!(b.get(JobKind::Fit, "from-a").await.unwrap().is_some(), "one schema, one table");
        let client = connect(url.expose()).await;
        let tables: i64 = client
            .query_one("SELECT COUNT(*) FROM pg_tables WHERE schemaname = 'public' AND tablename = 'jobs'", &[])
            .await
            .unwrap()
            .get(0);
        assert_eq!(tables, 1);
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_recovery_requeues_only_running_jobs_whose_lease_expired() {
    let Some(url) = fresh_database().await else { return };
    tokio::time::timeout(TEST_TIMEOUT, async {
        let options = PgOptions { worker: "test-worker-a".into(), renew_every: None, ..PgOptions::default() };
        let (a, _) = PgStore::open(&url, options).await.unwrap();
        for id in ["expired", "live", "queued-expired"] {
            a.insert_queued(JobKind::Fit, id, None, "{}").await.unwrap();
        }
        assert!(a.mark_running("expired").await.unwrap());
        assert!(a.mark_running("live").await.unwrap());
        let client = connect(url.expose()).await;
        let row = client.query_one("SELECT worker, attempts FROM jobs WHERE id = 'live'", &[]).await.unwrap();
        assert_eq!((row.get::<_, String>(0), row.get::<_, i32>(1)), ("test-worker-a".to_string(), 1));
        // As if worker a had died a minute ago with these two.
        client
            .execute(
                "UPDATE jobs SET lease_expires_at = now() - interval '1 minute' WHERE id IN ('expired', 'queued-expired')",
                &[],
            )
            .await
            .unwrap();

        let (b, recovered) = PgStore::open(&url, PgOptions::default()).await.unwrap();
        assert_eq!(recovered, 1, "the running job whose lease expired is reaped");
        let expired = b.get(JobKind::Fit, "expired").await.unwrap().unwrap();
        assert_eq!((expired.status, expired.attempts, expired.worker), (JobStatus::Queued, 1, None), "re-queued");
        let queued = b.get(JobKind::Fit, "queued-expired").await.unwrap().unwrap();
        assert_eq!(queued.status, JobStatus::Queued, "a queued job is anyone's to claim; its lease does not matter");
        assert_eq!(b.get(JobKind::Fit, "live").await.unwrap().unwrap().status, JobStatus::Running, "a live lease is left alone");

        // Worker a goes on with its live job; it can no longer write the re-queued one.
        assert!(a.save_progress("live", r#"{"n":1}"#).await.unwrap());
        assert!(!a.save_progress("expired", r#"{"n":1}"#).await.unwrap());
        assert!(!a.finish("expired", &done_with("{}")).await.unwrap());
        assert!(!a.finish_of("expired", 1, &done_with("{}")).await.unwrap());
        assert!(a.finish("live", &done_with("{}")).await.unwrap());
        // Another worker cannot finish a's running job either.
        a.insert_queued(JobKind::Fit, "mine", None, "{}").await.unwrap();
        assert!(a.mark_running("mine").await.unwrap());
        assert!(!b.finish("mine", &done_with("{}")).await.unwrap(), "only the job's worker finishes it");
        let lease: Option<bool> = client
            .query_one("SELECT lease_expires_at IS NULL FROM jobs WHERE id = 'live'", &[])
            .await
            .unwrap()
            .get(0);
        assert_eq!(lease, Some(true), "a finished job holds no lease");
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_claims_are_exclusive_and_oldest_first_under_concurrent_workers() {
    let Some(url) = fresh_database().await else { return };
    tokio::time::timeout(TEST_TIMEOUT, async {
        let mut stores = Vec::new();
        for i in 0..4 {
            let options = PgOptions { worker: format!("w{i}"), ..PgOptions::default() };
            stores.push(Arc::new(PgStore::open(&url, options).await.unwrap().0));
        }
        for i in 0..40 {
            stores[0].insert_queued(JobKind::Fit, &format!("j{i:02}"), None, "{}").await.unwrap();
        }
        let mut tasks = Vec::new();
        for store in &stores {
            let store = store.clone();
            tasks.push(tokio::spawn(async move {
                let mut mine = Vec::new();
                while let Some(claim) = store.claim().await.unwrap() {
                    assert_eq!(claim.attempt, 1);
                    mine.push(claim.id);
                }
                mine
            }));
        }
        let mut claimed = Vec::new();
        for t in tasks {
            let mine = t.await.unwrap();
            assert!(mine.windows(2).all(|w| w[0] < w[1]), "each worker takes the oldest first: {mine:?}");
            claimed.extend(mine);
        }
        claimed.sort();
        let expected: Vec<String> = (0..40).map(|i| format!("j{i:02}")).collect();
        assert_eq!(claimed, expected, "every job claimed exactly once");
        assert_eq!(stores[1].queue_depth().await.unwrap(), 0);
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_an_expired_claim_is_requeued_then_failed_after_the_last_attempt_and_a_stale_worker_cannot_write() {
    let Some(url) = fresh_database().await else { return };
    tokio::time::timeout(TEST_TIMEOUT, async {
        let quiet =
            |w: &str| PgOptions { worker: w.into(), renew_every: None, max_attempts: 2, ..PgOptions::default() };
        let (a, _) = PgStore::open(&url, quiet("a")).await.unwrap();
        let (b, _) = PgStore::open(&url, quiet("b")).await.unwrap();
        let db = connect(url.expose()).await;
        let expire = || async {
            db.execute("UPDATE jobs SET lease_expires_at = now() - interval '1 second' WHERE status = 'running'", &[])
                .await
                .unwrap();
        };
        a.insert_queued(JobKind::Study, "s", None, r#"{"doc":1}"#).await.unwrap();
        let first = a.claim().await.unwrap().unwrap();
        assert_eq!((first.id.as_str(), first.kind, first.attempt), ("s", JobKind::Study, 1));
        assert_eq!(first.input_json, r#"{"doc":1}"#);
        assert!(b.claim().await.unwrap().is_none(), "a running job is not claimed again");
        assert_eq!(a.renew("s", 1).await.unwrap(), crashfit::store::Renewal::Held { cancel_requested: false });
        expire().await;
        let reaped = b.reap_expired(2).await.unwrap();
        assert_eq!((reaped.requeued, reaped.failed), (1, 0));
        assert_eq!(a.renew("s", 1).await.unwrap(), crashfit::store::Renewal::Lost, "a sees it lost the job");
        let second = b.claim().await.unwrap().unwrap();
        assert_eq!(second.attempt, 2);
        // The first worker comes back late: nothing it writes lands.
        assert!(!a.save_progress_of("s", 1, "{}").await.unwrap());
        assert!(!a.finish_of("s", 1, &done_with(r#"{"late":true}"#)).await.unwrap());
        assert!(!b.finish_of("s", 1, &done_with("{}")).await.unwrap(), "nor a stale attempt of the right worker");
        expire().await;
        let reaped = a.reap_expired(2).await.unwrap();
        assert_eq!((reaped.requeued, reaped.failed), (0, 1), "the last attempt's expiry fails the job");
        let row = b.get(JobKind::Study, "s").await.unwrap().unwrap();
        assert_eq!((row.status, row.attempts), (JobStatus::Failed, 2));
        assert_eq!(row.detail.as_deref(), Some(crashfit::store::attempts_exhausted_detail(2).as_str()));
        assert!(!b.finish_of("s", 2, &done_with("{}")).await.unwrap(), "a failed job is not finished again");
        assert_eq!(row.result_json, None);

        // A cancel asked from any process: a queued job ends at once, a running one is flagged.
        a.insert_queued(JobKind::Fit, "q", None, "{}").await.unwrap();
        assert_eq!(b.request_cancel(JobKind::Fit, "q").await.unwrap(), crashfit::store::CancelRequest::Cancelled);
        a.insert_queued(JobKind::Fit, "r", None, "{}").await.unwrap();
        let r = a.claim().await.unwrap().unwrap();
        assert_eq!(b.request_cancel(JobKind::Fit, "r").await.unwrap(), crashfit::store::CancelRequest::Requested);
        assert_eq!(a.renew("r", r.attempt).await.unwrap(), crashfit::store::Renewal::Held { cancel_requested: true });
        let cancelled = Finish { status: JobStatus::Cancelled, ..done_with("{}") };
        assert!(a.finish_of("r", r.attempt, &cancelled).await.unwrap());
        assert_eq!(
            b.request_cancel(JobKind::Fit, "r").await.unwrap(),
            crashfit::store::CancelRequest::Finished(JobStatus::Cancelled)
        );
        assert_eq!(b.request_cancel(JobKind::Study, "r").await.unwrap(), crashfit::store::CancelRequest::Unknown);
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_a_queued_job_wakes_a_listening_store_at_once() {
    let Some(url) = fresh_database().await else { return };
    tokio::time::timeout(TEST_TIMEOUT, async {
        let (a, _) = PgStore::open(&url, PgOptions::default()).await.unwrap();
        let (b, _) = PgStore::open(&url, PgOptions::default()).await.unwrap();
        // Let b's listener connect (it wakes once on connecting), then drain that wake.
        b.wait_for_queued(std::time::Duration::from_secs(5)).await;
        let waiter = tokio::spawn(async move {
            let started = std::time::Instant::now();
            b.wait_for_queued(std::time::Duration::from_secs(30)).await;
            started.elapsed()
        });
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
        a.insert_queued(JobKind::Fit, "n", None, "{}").await.unwrap();
        let waited = waiter.await.unwrap();
        assert!(waited < std::time::Duration::from_secs(30), "woken by the notification, not the timeout");
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_progress_saves_renew_the_lease() {
    let Some(url) = fresh_database().await else { return };
    let options = PgOptions { renew_every: None, ..PgOptions::default() };
    let (a, _) = PgStore::open(&url, options).await.unwrap();
    a.insert_queued(JobKind::Fit, "j", None, "{}").await.unwrap();
    assert!(a.mark_running("j").await.unwrap());
    let client = connect(url.expose()).await;
    client.execute("UPDATE jobs SET lease_expires_at = now() - interval '1 minute'", &[]).await.unwrap();
    assert!(a.save_progress("j", "{}").await.unwrap());
    let (_b, recovered) = PgStore::open(&url, PgOptions::default()).await.unwrap();
    assert_eq!(recovered, 0, "the progress save renewed the lease");
    assert_eq!(a.get(JobKind::Fit, "j").await.unwrap().unwrap().status, JobStatus::Running);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_the_background_task_renews_leases_of_silent_jobs() {
    let Some(url) = fresh_database().await else { return };
    let options = PgOptions { renew_every: Some(std::time::Duration::from_millis(20)), ..PgOptions::default() };
    let (a, _) = PgStore::open(&url, options).await.unwrap();
    a.insert_queued(JobKind::Fit, "quiet", None, "{}").await.unwrap();
    let client = connect(url.expose()).await;
    client.execute("UPDATE jobs SET lease_expires_at = now() - interval '1 minute'", &[]).await.unwrap();
    let deadline = std::time::Instant::now() + TEST_TIMEOUT;
    loop {
        let live: bool =
            client.query_one("SELECT lease_expires_at > now() FROM jobs WHERE id = 'quiet'", &[]).await.unwrap().get(0);
        if live {
            break;
        }
        assert!(std::time::Instant::now() < deadline, "the lease was never renewed");
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_a_database_of_a_newer_crashfit_is_refused() {
    let Some(url) = fresh_database().await else { return };
    drop(PgStore::open(&url, PgOptions::default()).await.unwrap());
    connect(url.expose())
        .await
        .execute("INSERT INTO schema_migrations (version, name) VALUES (9999, 'future')", &[])
        .await
        .unwrap();
    match PgStore::open(&url, PgOptions::default()).await {
        Err(StoreError::NewerPgSchema { found: 9999, known: 4 }) => {}
        other => panic!("expected NewerPgSchema, got {:?}", other.map(|_| ())),
    }
}

// ---------------------------------------------------------------------------------------------
// The service on PostgreSQL
// ---------------------------------------------------------------------------------------------

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_the_service_runs_a_fit_to_done_and_a_new_instance_serves_it() {
    let Some(url) = fresh_database().await else { return };
    tokio::time::timeout(TEST_TIMEOUT, async {
        let scratch = TempDir::new("pg-service");
        let mut config = Config::new(&scratch.0);
        config.limits.workers = 2;
        config.database_url = Some(url.clone());
        let first = AppState::connect(config.clone()).await.expect("the service opens on PostgreSQL");
        let app1 = app(first.clone());
        let done = send(&app1, post("/v1/fits?wait=true", case_body(&skid_fit(20)))).await;
        assert_eq!(done.status, StatusCode::OK, "{}", String::from_utf8_lossy(&done.body));
        assert_eq!(done.json()["status"], "done");
        let id = done.json()["id"].as_str().unwrap().to_string();
        let before = send(&app1, get(&format!("/v1/fits/{id}"))).await.body;
        let health = send(&app1, get("/healthz")).await;
        assert_eq!((health.status, health.json()["store"].as_str()), (StatusCode::OK, Some("ok")));
        first.shutdown().await;
        drop((app1, first));

        let second = AppState::connect(config).await.unwrap();
        let app2 = app(second.clone());
        let after = send(&app2, get(&format!("/v1/fits/{id}"))).await;
        assert_eq!(after.status, StatusCode::OK);
        assert_eq!(String::from_utf8(after.body).unwrap(), String::from_utf8(before).unwrap());
        let listed = send(&app2, get("/v1/fits")).await.json();
        assert_eq!(listed["items"][0]["id"], id.as_str(), "{listed}");
        assert!(std::fs::read_dir(&scratch.0).unwrap().next().is_none(), "nothing is written to the data directory");
        second.shutdown().await;
    })
    .await
    .unwrap();
}

// ---------------------------------------------------------------------------------------------
// The database URL never shows its password
// ---------------------------------------------------------------------------------------------

#[test]
fn database_urls_are_redacted_in_debug_display_and_the_config() {
    let url = DatabaseUrl::new("postgres://crashfit:s3cr%40t@db.example:5432/jobs?sslmode=disable&password=other");
    for shown in [format!("{url:?}"), url.to_string()] {
        assert!(!shown.contains("s3cr") && !shown.contains("other"), "{shown}");
        assert!(shown.contains("crashfit:***@db.example:5432/jobs"), "{shown}");
    }
    let mut config = Config::new("/tmp/unused");
    config.database_url = Some(url.clone());
    let debug = format!("{config:?}");
    assert!(!debug.contains("s3cr") && debug.contains("***"), "{debug}");
    assert_eq!(url.expose(), "postgres://crashfit:s3cr%40t@db.example:5432/jobs?sslmode=disable&password=other");

    assert_eq!(redact_url("postgres://u@h/db"), "postgres://u@h/db", "no password, nothing to hide");
    assert_eq!(redact_url("postgresql://u:p@h/db"), "postgresql://u:***@h/db");
    assert_eq!(redact_url("host=h user=u password=p dbname=d"), "host=h user=u password=*** dbname=d");
    assert_eq!(redact_url("postgres://h/db?user=u&PASSWORD=p"), "postgres://h/db?user=u&PASSWORD=***");
}

#[tokio::test]
async fn a_bad_database_url_is_refused_without_its_password() {
    let url = DatabaseUrl::new("postgres://u:hunter2@h:notaport/db");
    let err = PgStore::open(&url, PgOptions::default()).await.expect_err("refused");
    let text = format!("{err} {err:?}");
    assert!(!text.contains("hunter2"), "{text}");
}

#[test]
fn serve_help_names_the_database_url_and_hides_its_value() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_crashfit"))
        .args(["serve", "--help"])
        .env("CRASHFIT_DATABASE_URL", "postgres://u:hunter2@h/db")
        .output()
        .unwrap();
    let help = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success());
    assert!(help.contains("--database-url") && help.contains("CRASHFIT_DATABASE_URL"), "{help}");
    assert!(!help.contains("hunter2"), "{help}");
}
