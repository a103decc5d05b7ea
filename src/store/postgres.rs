//! The PostgreSQL job store (`crashfit serve --database-url postgres://…`): the same jobs, JSON
//! and columns as the SQLite [`Store`](super::Store), in one table `jobs` of a database that
//! several crashfit processes may share.
//!
//! Connections come from a deadpool pool over tokio-postgres (no TLS: a database reached over
//! an untrusted network needs a tunnel or a local proxy). The schema is versioned: each file
//! `migrations/postgres/NNNN_name.sql` is compiled in, and [`PgStore::open`] applies the ones not
//! yet recorded in `schema_migrations`, all in one transaction that first takes
//! `pg_advisory_xact_lock`, so processes starting at once on an empty database wait for each
//! other and the schema is made exactly once.
//!
//! Each process is a *worker* with its own id ([`super::worker_id`]). The rows it queues or runs
//! carry that id in `worker`, count their starts in `attempts`, and hold a lease
//! (`lease_expires_at`) that the worker renews with every progress save and, for every one of its
//! unfinished jobs, from a background task several times per lease. Any process's worker claims
//! the oldest queued job ([`JobStore::claim`], `FOR UPDATE SKIP LOCKED`), woken by `LISTEN
//! crashfit_queued` on a connection of its own (a trigger notifies every insert or re-queue).
//! A running job whose lease has expired is re-queued, up to `max_attempts` starts, by the reaper
//! of any process ([`JobStore::reap_expired`], also run on open); the running jobs of live
//! processes are left alone. Progress and the finish are guarded by worker id and attempt, so a
//! re-queued job's late first worker cannot write it.

use std::sync::Arc;
use std::time::Duration;

use tokio::sync::Notify;

use deadpool_postgres::{Manager, ManagerConfig, Pool, RecyclingMethod, Runtime};
use tokio_postgres::{NoTls, Row};
use tokio_util::sync::CancellationToken;

use super::{
    attempts_exhausted_detail, redact_url, CancelRequest, ChunkRecord, Claim, DatabaseUrl, Finish, JobKind, JobRecord,
    JobStatus, JobStore, JobSummaryRecord, Reaped, Renewal, StoreError,
};

/// The versioned migrations: (version, name, SQL), in order. A version once shipped never changes.
const MIGRATIONS: &[(i32, &str, &str)] = &[
    (1, "jobs", include_str!("../../migrations/postgres/0001_jobs.sql")),
    (2, "claims", include_str!("../../migrations/postgres/0002_claims.sql")),
    (3, "chunks", include_str!("../../migrations/postgres/0003_chunks.sql")),
    (4, "uncertainty_chunks", include_str!("../../migrations/postgres/0004_uncertainty_chunks.sql")),
];

/// The channel a trigger notifies whenever a job becomes queued.
const QUEUED_CHANNEL: &str = "crashfit_queued";

/// How long the listener waits before reconnecting after its connection failed.
const LISTEN_RETRY: Duration = Duration::from_secs(1);

/// The `pg_advisory_xact_lock` key the migrations are applied under (`crft`).
const MIGRATION_LOCK: i64 = 0x6372_6674;

/// A timestamp column as the SQLite store writes it: RFC 3339 UTC with milliseconds.
macro_rules! ts {
    ($col:literal) => {
        concat!("to_char(", $col, " AT TIME ZONE 'UTC', 'YYYY-MM-DD\"T\"HH24:MI:SS.MS\"Z\"')")
    };
}

/// How a [`PgStore`] runs.
#[derive(Clone, Debug)]
pub struct PgOptions {
    /// This process's worker id, written into the rows it queues and runs.
    pub worker: String,
    /// How long a job's lease lasts from its last renewal.
    pub lease: Duration,
    /// How often the background task renews the leases of this worker's unfinished jobs;
    /// `None` renews them only with progress saves.
    pub renew_every: Option<Duration>,
    /// Connections in the pool, at most.
    pub pool_size: usize,
    /// Starts a job gets before an expired lease ends it `failed` instead of re-queueing it.
    pub max_attempts: u32,
}

impl Default for PgOptions {
    fn default() -> Self {
        Self {
            worker: super::worker_id(),
            lease: Duration::from_secs(30),
            renew_every: Some(Duration::from_secs(10)),
            pool_size: 8,
            max_attempts: DEFAULT_MAX_ATTEMPTS,
        }
    }
}

/// Starts a job gets by default before an expired lease fails it.
pub const DEFAULT_MAX_ATTEMPTS: u32 = 3;

/// The PostgreSQL job store. Dropping it stops its lease renewal and its listener.
#[derive(Debug)]
pub struct PgStore {
    pool: Pool,
    location: String,
    worker: String,
    lease_s: f64,
    renewal: CancellationToken,
    queued: Arc<Notify>,
}

impl Drop for PgStore {
    fn drop(&mut self) {
        self.renewal.cancel();
    }
}

fn pool_error(e: impl std::fmt::Display) -> StoreError {
    StoreError::Pool(e.to_string())
}

impl PgStore {
    /// Connect to `url`, apply the migrations it lacks, start listening for queued jobs, and reap
    /// every running job whose lease has expired (re-queued, or failed after `max_attempts`).
    /// Returns the store and how many jobs were reaped.
    pub async fn open(url: &DatabaseUrl, options: PgOptions) -> Result<(Self, usize), StoreError> {
        let location = redact_url(url.expose());
        let mut config: tokio_postgres::Config = url
            .expose()
            .parse()
            .map_err(|e: tokio_postgres::Error| StoreError::BadUrl { url: location.clone(), why: e.to_string() })?;
        if config.get_connect_timeout().is_none() {
            config.connect_timeout(Duration::from_secs(10));
        }
        if config.get_application_name().is_none() {
            config.application_name("crashfit");
        }
        let listen_config = config.clone();
        let manager = Manager::from_config(config, NoTls, ManagerConfig { recycling_method: RecyclingMethod::Fast });
        let pool = Pool::builder(manager)
            .max_size(options.pool_size.max(1))
            .runtime(Runtime::Tokio1)
            .wait_timeout(Some(Duration::from_secs(10)))
            .create_timeout(Some(Duration::from_secs(10)))
            .build()
            .map_err(pool_error)?;
        migrate(&pool).await?;
        let store = Self {
            pool,
            location,
            worker: options.worker,
            lease_s: options.lease.as_secs_f64(),
            renewal: CancellationToken::new(),
            queued: Arc::new(Notify::new()),
        };
        if let Some(every) = options.renew_every {
            store.spawn_renewal(every);
        }
        tokio::spawn(listen(listen_config, store.queued.clone(), store.renewal.clone()));
        let reaped = store.reap_expired(options.max_attempts).await?;
        Ok((store, reaped.total() as usize))
    }

    /// This process's worker id.
    pub fn worker(&self) -> &str {
        &self.worker
    }

    /// The migration versions recorded in `schema_migrations`, in order.
    pub async fn applied_migrations(&self) -> Result<Vec<i32>, StoreError> {
        let client = self.pool.get().await.map_err(pool_error)?;
        let rows = client.query("SELECT version FROM schema_migrations ORDER BY version", &[]).await?;
        rows.iter().map(|r| Ok(r.try_get(0)?)).collect()
    }

    fn spawn_renewal(&self, every: Duration) {
        let (pool, worker, lease_s, stop) =
            (self.pool.clone(), self.worker.clone(), self.lease_s, self.renewal.clone());
        tokio::spawn(async move {
            loop {
                tokio::select! {
                    _ = stop.cancelled() => break,
                    _ = tokio::time::sleep(every) => {}
                }
                let renewed = async {
                    let client = pool.get().await.map_err(pool_error)?;
                    let n = client
                        .execute(
                            "UPDATE jobs SET lease_expires_at = now() + make_interval(secs => $2)
                             WHERE worker = $1 AND status IN ('queued', 'running')",
                            &[&worker, &lease_s],
                        )
                        .await?;
                    Ok::<u64, StoreError>(n)
                };
                if let Err(e) = renewed.await {
                    tracing::warn!(error = %e, "cannot renew the leases of this worker's jobs");
                }
            }
        });
    }
}

/// Keep a connection of its own listening on [`QUEUED_CHANNEL`] and wake `queued` on every
/// notification (and after every reconnect, in case one was missed), until `stop`.
async fn listen(config: tokio_postgres::Config, queued: Arc<Notify>, stop: CancellationToken) {
    loop {
        match config.connect(NoTls).await {
            Ok((client, mut connection)) => {
                let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<()>();
                let driver = tokio::spawn(async move {
                    while let Some(message) = std::future::poll_fn(|cx| connection.poll_message(cx)).await {
                        match message {
                            Ok(tokio_postgres::AsyncMessage::Notification(_)) => {
                                if tx.send(()).is_err() {
                                    break;
                                }
                            }
                            Ok(_) => {}
                            Err(e) => {
                                tracing::warn!(error = %e, "the job listener's connection failed");
                                break;
                            }
                        }
                    }
                });
                match client.batch_execute(&format!("LISTEN {QUEUED_CHANNEL}")).await {
                    Ok(()) => {
                        queued.notify_one();
                        loop {
                            tokio::select! {
                                _ = stop.cancelled() => {
                                    driver.abort();
                                    return;
                                }
                                m = rx.recv() => match m {
                                    Some(()) => queued.notify_one(),
                                    None => break,
                                },
                            }
                        }
                    }
                    Err(e) => tracing::warn!(error = %e, "cannot LISTEN for queued jobs"),
                }
                driver.abort();
            }
            Err(e) => tracing::warn!(error = %e, "the job listener cannot connect; claim loops fall back to polling"),
        }
        tokio::select! {
            _ = stop.cancelled() => return,
            _ = tokio::time::sleep(LISTEN_RETRY) => {}
        }
    }
}

async fn migrate(pool: &Pool) -> Result<(), StoreError> {
    let mut client = pool.get().await.map_err(pool_error)?;
    let tx = client.transaction().await?;
    // Before anything else, so that a second process starting on an empty database waits here
    // until the first has committed the schema.
    tx.execute("SELECT pg_advisory_xact_lock($1)", &[&MIGRATION_LOCK]).await?;
    tx.batch_execute(
        "CREATE TABLE IF NOT EXISTS schema_migrations (
             version    INTEGER PRIMARY KEY,
             name       TEXT NOT NULL,
             applied_at TIMESTAMPTZ NOT NULL DEFAULT now()
         )",
    )
    .await?;
    let found: Option<i32> = tx.query_one("SELECT MAX(version) FROM schema_migrations", &[]).await?.try_get(0)?;
    let found = found.unwrap_or(0);
    let known = MIGRATIONS.last().map_or(0, |m| m.0);
    if found > known {
        return Err(StoreError::NewerPgSchema { found, known });
    }
    for (version, name, sql) in MIGRATIONS.iter().filter(|m| m.0 > found) {
        tx.batch_execute(sql).await?;
        tx.execute("INSERT INTO schema_migrations (version, name) VALUES ($1, $2)", &[version, name]).await?;
        tracing::info!(version, name, "applied PostgreSQL migration");
    }
    tx.commit().await?;
    Ok(())
}

/// The [`Claim`] of a claiming `UPDATE … RETURNING id, kind, input_json, attempts`.
fn claim_of(r: &Row) -> Result<Claim, StoreError> {
    let id: String = r.try_get(0)?;
    let kind: String = r.try_get(1)?;
    Ok(Claim {
        kind: super::parse_kind(&id, &kind)?,
        input_json: r.try_get(2)?,
        attempt: u32::try_from(r.try_get::<_, i32>(3)?).unwrap_or(0),
        id,
    })
}

/// Cancel the queued chunk tasks of `parent` and flag its running ones; returns how many.
async fn cancel_chunks_on(client: &tokio_postgres::Client, parent: &str) -> Result<u64, StoreError> {
    let queued = client
        .execute(
            "UPDATE jobs SET status = 'cancelled', finished_at = now(), lease_expires_at = NULL
             WHERE (parent_id = $1 OR left(parent_id, length($1) + 1) = $1 || '.') AND status = 'queued'",
            &[&parent],
        )
        .await?;
    let running = client
        .execute(
            "UPDATE jobs SET cancel_requested = true
             WHERE (parent_id = $1 OR left(parent_id, length($1) + 1) = $1 || '.') AND status = 'running'",
            &[&parent],
        )
        .await?;
    Ok(queued + running)
}

fn status_of(id: &str, row: &Row, idx: usize) -> Result<JobStatus, StoreError> {
    let s: String = row.try_get(idx)?;
    super::parse_status(id, &s)
}

#[async_trait::async_trait]
impl JobStore for PgStore {
    fn location(&self) -> String {
        self.location.clone()
    }

    async fn check_health(&self) -> Result<(), StoreError> {
        let token = uuid::Uuid::new_v4().to_string();
        let client = self.pool.get().await.map_err(pool_error)?;
        client
            .execute(
                "INSERT INTO store_health (worker, token, checked_at) VALUES ($1, $2, now())
                 ON CONFLICT (worker) DO UPDATE SET token = EXCLUDED.token, checked_at = EXCLUDED.checked_at",
                &[&self.worker, &token],
            )
            .await?;
        let back: String =
            client.query_one("SELECT token FROM store_health WHERE worker = $1", &[&self.worker]).await?.try_get(0)?;
        if back != token {
            return Err(StoreError::Corrupt {
                id: "(health check)".into(),
                what: "read back a different token".into(),
            });
        }
        Ok(())
    }

    async fn insert_queued(
        &self,
        kind: JobKind,
        id: &str,
        name: Option<&str>,
        input_json: &str,
    ) -> Result<i64, StoreError> {
        let client = self.pool.get().await.map_err(pool_error)?;
        let stmt = client
            .prepare_cached(
                "INSERT INTO jobs (kind, id, status, name, input_json, created_at, worker, lease_expires_at)
                 VALUES ($1, $2, 'queued', $3, $4, now(), $5, now() + make_interval(secs => $6))
                 RETURNING seq",
            )
            .await?;
        let row =
            client.query_one(&stmt, &[&kind.as_str(), &id, &name, &input_json, &self.worker, &self.lease_s]).await?;
        Ok(row.try_get(0)?)
    }

    async fn mark_running(&self, id: &str) -> Result<bool, StoreError> {
        let client = self.pool.get().await.map_err(pool_error)?;
        let stmt = client
            .prepare_cached(
                "UPDATE jobs SET status = 'running', started_at = now(), attempts = attempts + 1, worker = $2,
                     lease_expires_at = now() + make_interval(secs => $3)
                 WHERE id = $1 AND status = 'queued'",
            )
            .await?;
        Ok(client.execute(&stmt, &[&id, &self.worker, &self.lease_s]).await? == 1)
    }

    async fn save_progress(&self, id: &str, progress_json: &str) -> Result<bool, StoreError> {
        let client = self.pool.get().await.map_err(pool_error)?;
        let stmt = client
            .prepare_cached(
                "UPDATE jobs SET progress_json = $2, lease_expires_at = now() + make_interval(secs => $4)
                 WHERE id = $1 AND status = 'running' AND worker = $3",
            )
            .await?;
        Ok(client.execute(&stmt, &[&id, &progress_json, &self.worker, &self.lease_s]).await? == 1)
    }

    async fn finish(&self, id: &str, finish: &Finish<'_>) -> Result<bool, StoreError> {
        debug_assert!(finish.status.is_terminal());
        let client = self.pool.get().await.map_err(pool_error)?;
        let stmt = client
            .prepare_cached(
                "UPDATE jobs SET status = $2, result_json = $3, result_csv = $4, result_svg = $5,
                     error_percent = $6, progress_json = COALESCE($7, progress_json), detail = $8,
                     finished_at = now(), lease_expires_at = NULL
                 WHERE id = $1 AND status IN ('queued', 'running') AND worker = $9",
            )
            .await?;
        let n = client
            .execute(
                &stmt,
                &[
                    &id,
                    &finish.status.as_str(),
                    &finish.result_json,
                    &finish.result_csv,
                    &finish.result_svg,
                    &finish.error_percent,
                    &finish.progress_json,
                    &finish.detail,
                    &self.worker,
                ],
            )
            .await?;
        Ok(n == 1)
    }

    async fn interrupt_unfinished(&self, detail: &str) -> Result<usize, StoreError> {
        let client = self.pool.get().await.map_err(pool_error)?;
        let n = client
            .execute(
                "UPDATE jobs SET status = 'interrupted', detail = $1, finished_at = now(), lease_expires_at = NULL
                 WHERE status IN ('queued', 'running') AND (lease_expires_at IS NULL OR lease_expires_at < now())",
                &[&detail],
            )
            .await?;
        Ok(n as usize)
    }

    async fn get(&self, kind: JobKind, id: &str) -> Result<Option<JobRecord>, StoreError> {
        let client = self.pool.get().await.map_err(pool_error)?;
        let stmt = client
            .prepare_cached(concat!(
                "SELECT seq, id, status, name, input_json, progress_json, result_json, result_csv, result_svg,
                        detail, error_percent, ",
                ts!("created_at"),
                ", ",
                ts!("started_at"),
                ", ",
                ts!("finished_at"),
                ", worker, attempts FROM jobs WHERE id = $1 AND kind = $2"
            ))
            .await?;
        let Some(r) = client.query_opt(&stmt, &[&id, &kind.as_str()]).await? else {
            return Ok(None);
        };
        let id: String = r.try_get(1)?;
        Ok(Some(JobRecord {
            seq: r.try_get(0)?,
            kind,
            status: status_of(&id, &r, 2)?,
            name: r.try_get(3)?,
            input_json: r.try_get(4)?,
            progress_json: r.try_get(5)?,
            result_json: r.try_get(6)?,
            result_csv: r.try_get(7)?,
            result_svg: r.try_get(8)?,
            detail: r.try_get(9)?,
            error_percent: r.try_get(10)?,
            created_at: r.try_get(11)?,
            started_at: r.try_get(12)?,
            finished_at: r.try_get(13)?,
            worker: r.try_get(14)?,
            attempts: u32::try_from(r.try_get::<_, i32>(15)?).unwrap_or(0),
            id,
        }))
    }

    async fn list(
        &self,
        kind: JobKind,
        limit: usize,
        before: Option<i64>,
    ) -> Result<Vec<JobSummaryRecord>, StoreError> {
        let client = self.pool.get().await.map_err(pool_error)?;
        let stmt = client
            .prepare_cached(concat!(
                "SELECT seq, id, status, name, error_percent, ",
                ts!("created_at"),
                ", ",
                ts!("finished_at"),
                " FROM jobs WHERE kind = $1 AND seq < $2 ORDER BY seq DESC LIMIT $3"
            ))
            .await?;
        let limit = i64::try_from(limit).unwrap_or(i64::MAX);
        let rows = client.query(&stmt, &[&kind.as_str(), &before.unwrap_or(i64::MAX), &limit]).await?;
        rows.iter()
            .map(|r| {
                let id: String = r.try_get(1)?;
                Ok(JobSummaryRecord {
                    seq: r.try_get(0)?,
                    status: status_of(&id, r, 2)?,
                    name: r.try_get(3)?,
                    error_percent: r.try_get(4)?,
                    created_at: r.try_get(5)?,
                    finished_at: r.try_get(6)?,
                    id,
                })
            })
            .collect()
    }

    async fn count_by_status(&self, kind: JobKind) -> Result<Vec<(JobStatus, u64)>, StoreError> {
        let client = self.pool.get().await.map_err(pool_error)?;
        let stmt = client.prepare_cached("SELECT status, COUNT(*) FROM jobs WHERE kind = $1 GROUP BY status").await?;
        let rows = client.query(&stmt, &[&kind.as_str()]).await?;
        rows.iter()
            .map(|r| {
                let n: i64 = r.try_get(1)?;
                Ok((status_of("(count)", r, 0)?, n.max(0) as u64))
            })
            .collect()
    }

    fn worker(&self) -> &str {
        &self.worker
    }

    fn shared(&self) -> bool {
        true
    }

    async fn claim(&self) -> Result<Option<Claim>, StoreError> {
        let client = self.pool.get().await.map_err(pool_error)?;
        let stmt = client
            .prepare_cached(
                "UPDATE jobs SET status = 'running', worker = $1, attempts = attempts + 1, started_at = now(),
                     lease_expires_at = now() + make_interval(secs => $2), cancel_requested = false
                 WHERE id = (SELECT id FROM jobs WHERE status = 'queued' ORDER BY seq FOR UPDATE SKIP LOCKED LIMIT 1)
                 RETURNING id, kind, input_json, attempts",
            )
            .await?;
        let row = client.query_opt(&stmt, &[&self.worker, &self.lease_s]).await?;
        row.map(|r| claim_of(&r)).transpose()
    }

    async fn renew(&self, id: &str, attempt: u32) -> Result<Renewal, StoreError> {
        let client = self.pool.get().await.map_err(pool_error)?;
        let stmt = client
            .prepare_cached(
                "UPDATE jobs SET lease_expires_at = now() + make_interval(secs => $4)
                 WHERE id = $1 AND status = 'running' AND worker = $2 AND attempts = $3
                 RETURNING cancel_requested",
            )
            .await?;
        let attempt = i32::try_from(attempt).unwrap_or(i32::MAX);
        let row = client.query_opt(&stmt, &[&id, &self.worker, &attempt, &self.lease_s]).await?;
        Ok(match row {
            Some(r) => Renewal::Held { cancel_requested: r.try_get(0)? },
            None => Renewal::Lost,
        })
    }

    async fn save_progress_of(&self, id: &str, attempt: u32, progress_json: &str) -> Result<bool, StoreError> {
        let client = self.pool.get().await.map_err(pool_error)?;
        let stmt = client
            .prepare_cached(
                "UPDATE jobs SET progress_json = $2, lease_expires_at = now() + make_interval(secs => $4)
                 WHERE id = $1 AND status = 'running' AND worker = $3 AND attempts = $5",
            )
            .await?;
        let attempt = i32::try_from(attempt).unwrap_or(i32::MAX);
        Ok(client.execute(&stmt, &[&id, &progress_json, &self.worker, &self.lease_s, &attempt]).await? == 1)
    }

    async fn finish_of(&self, id: &str, attempt: u32, finish: &Finish<'_>) -> Result<bool, StoreError> {
        debug_assert!(finish.status.is_terminal());
        let client = self.pool.get().await.map_err(pool_error)?;
        let stmt = client
            .prepare_cached(
                "UPDATE jobs SET status = $2, result_json = $3, result_csv = $4, result_svg = $5,
                     error_percent = $6, progress_json = COALESCE($7, progress_json), detail = $8,
                     finished_at = now(), lease_expires_at = NULL
                 WHERE id = $1 AND status = 'running' AND worker = $9 AND attempts = $10",
            )
            .await?;
        let attempt = i32::try_from(attempt).unwrap_or(i32::MAX);
        let n = client
            .execute(
                &stmt,
                &[
                    &id,
                    &finish.status.as_str(),
                    &finish.result_json,
                    &finish.result_csv,
                    &finish.result_svg,
                    &finish.error_percent,
                    &finish.progress_json,
                    &finish.detail,
                    &self.worker,
                    &attempt,
                ],
            )
            .await?;
        Ok(n == 1)
    }

    async fn end_queued(&self, id: &str, status: JobStatus, detail: Option<&str>) -> Result<bool, StoreError> {
        let client = self.pool.get().await.map_err(pool_error)?;
        let n = client
            .execute(
                "UPDATE jobs SET status = $2, detail = $3, finished_at = now(), lease_expires_at = NULL
                 WHERE id = $1 AND status = 'queued'",
                &[&id, &status.as_str(), &detail],
            )
            .await?;
        Ok(n == 1)
    }

    async fn request_cancel(&self, kind: JobKind, id: &str) -> Result<CancelRequest, StoreError> {
        let client = self.pool.get().await.map_err(pool_error)?;
        let cancelled = client
            .execute(
                "UPDATE jobs SET status = 'cancelled', finished_at = now(), lease_expires_at = NULL
                 WHERE id = $1 AND kind = $2 AND status = 'queued'",
                &[&id, &kind.as_str()],
            )
            .await?;
        if cancelled == 1 {
            cancel_chunks_on(&client, id).await?;
            return Ok(CancelRequest::Cancelled);
        }
        let flagged = client
            .execute(
                "UPDATE jobs SET cancel_requested = true WHERE id = $1 AND kind = $2 AND status = 'running'",
                &[&id, &kind.as_str()],
            )
            .await?;
        if flagged == 1 {
            // A sharded job's chunks stop with it, whichever process runs them.
            cancel_chunks_on(&client, id).await?;
            return Ok(CancelRequest::Requested);
        }
        let row =
            client.query_opt("SELECT status FROM jobs WHERE id = $1 AND kind = $2", &[&id, &kind.as_str()]).await?;
        match row {
            None => Ok(CancelRequest::Unknown),
            // Queued or running again by now (a race with a claim or a re-queue): ask again later.
            Some(r) => match status_of(id, &r, 0)? {
                s if s.is_terminal() => Ok(CancelRequest::Finished(s)),
                _ => Ok(CancelRequest::Requested),
            },
        }
    }

    async fn reap_expired(&self, max_attempts: u32) -> Result<Reaped, StoreError> {
        let client = self.pool.get().await.map_err(pool_error)?;
        let max = i32::try_from(max_attempts.max(1)).unwrap_or(i32::MAX);
        let rows = client
            .query(
                "WITH expired AS (
                     SELECT id FROM jobs WHERE status = 'running' AND lease_expires_at < now()
                     FOR UPDATE SKIP LOCKED
                 )
                 UPDATE jobs j SET
                     status = CASE WHEN j.cancel_requested THEN 'cancelled'
                                   WHEN j.attempts >= $1 THEN 'failed' ELSE 'queued' END,
                     detail = CASE WHEN NOT j.cancel_requested AND j.attempts >= $1 THEN $2 ELSE j.detail END,
                     finished_at = CASE WHEN j.cancel_requested OR j.attempts >= $1 THEN now() ELSE NULL END,
                     started_at = CASE WHEN j.cancel_requested OR j.attempts >= $1 THEN j.started_at ELSE NULL END,
                     worker = CASE WHEN j.cancel_requested OR j.attempts >= $1 THEN j.worker ELSE NULL END,
                     lease_expires_at = NULL
                 FROM expired WHERE j.id = expired.id
                 RETURNING j.status",
                &[&max, &attempts_exhausted_detail(max_attempts.max(1))],
            )
            .await?;
        let mut reaped = Reaped::default();
        for r in &rows {
            match status_of("(reap)", r, 0)? {
                JobStatus::Queued => reaped.requeued += 1,
                JobStatus::Cancelled => reaped.cancelled += 1,
                _ => reaped.failed += 1,
            }
        }
        if reaped.total() > 0 {
            tracing::warn!(
                requeued = reaped.requeued,
                failed = reaped.failed,
                cancelled = reaped.cancelled,
                "running jobs whose lease expired were reaped"
            );
        }
        Ok(reaped)
    }

    async fn queue_depth(&self) -> Result<u64, StoreError> {
        let client = self.pool.get().await.map_err(pool_error)?;
        let n: i64 = client.query_one("SELECT COUNT(*) FROM jobs WHERE status = 'queued'", &[]).await?.try_get(0)?;
        Ok(n.max(0) as u64)
    }

    fn queued_signal(&self) -> Option<Arc<Notify>> {
        Some(self.queued.clone())
    }

    async fn insert_chunks(&self, kind: JobKind, parent: &str, chunks: &[(String, String)]) -> Result<u64, StoreError> {
        let mut client = self.pool.get().await.map_err(pool_error)?;
        let tx = client.transaction().await?;
        let stmt = tx
            .prepare_cached(
                "INSERT INTO jobs (kind, id, status, input_json, created_at, parent_id)
                 VALUES ($4, $1, 'queued', $2, now(), $3)
                 ON CONFLICT (id) DO NOTHING",
            )
            .await?;
        let mut n = 0;
        for (id, input_json) in chunks {
            n += tx.execute(&stmt, &[id, input_json, &parent, &kind.as_str()]).await?;
        }
        tx.commit().await?;
        Ok(n)
    }

    async fn claim_chunk_of(&self, parent: &str) -> Result<Option<Claim>, StoreError> {
        let client = self.pool.get().await.map_err(pool_error)?;
        let stmt = client
            .prepare_cached(
                "UPDATE jobs SET status = 'running', worker = $1, attempts = attempts + 1, started_at = now(),
                     lease_expires_at = now() + make_interval(secs => $2), cancel_requested = false
                 WHERE id = (SELECT id FROM jobs WHERE status = 'queued' AND parent_id = $3
                             ORDER BY seq FOR UPDATE SKIP LOCKED LIMIT 1)
                 RETURNING id, kind, input_json, attempts",
            )
            .await?;
        let row = client.query_opt(&stmt, &[&self.worker, &self.lease_s, &parent]).await?;
        row.map(|r| claim_of(&r)).transpose()
    }

    async fn chunks_of(&self, parent: &str) -> Result<Vec<ChunkRecord>, StoreError> {
        let client = self.pool.get().await.map_err(pool_error)?;
        let stmt = client
            .prepare_cached(
                "SELECT id, status, progress_json, detail, worker, attempts FROM jobs
                 WHERE parent_id = $1 ORDER BY seq",
            )
            .await?;
        let rows = client.query(&stmt, &[&parent]).await?;
        rows.iter()
            .map(|r| {
                let id: String = r.try_get(0)?;
                Ok(ChunkRecord {
                    status: status_of(&id, r, 1)?,
                    progress_json: r.try_get(2)?,
                    detail: r.try_get(3)?,
                    worker: r.try_get(4)?,
                    attempts: u32::try_from(r.try_get::<_, i32>(5)?).unwrap_or(0),
                    id,
                })
            })
            .collect()
    }

    async fn chunk_results(&self, parent: &str) -> Result<Vec<(String, String)>, StoreError> {
        let client = self.pool.get().await.map_err(pool_error)?;
        let rows = client
            .query(
                "SELECT id, result_json FROM jobs WHERE parent_id = $1 AND result_json IS NOT NULL ORDER BY seq",
                &[&parent],
            )
            .await?;
        rows.iter().map(|r| Ok((r.try_get(0)?, r.try_get(1)?))).collect()
    }

    async fn cancel_chunks(&self, parent: &str) -> Result<u64, StoreError> {
        let client = self.pool.get().await.map_err(pool_error)?;
        cancel_chunks_on(&client, parent).await
    }

    async fn release(&self, id: &str, attempt: u32) -> Result<bool, StoreError> {
        let client = self.pool.get().await.map_err(pool_error)?;
        let attempt = i32::try_from(attempt).unwrap_or(i32::MAX);
        let n = client
            .execute(
                "UPDATE jobs SET status = 'queued', worker = NULL, started_at = NULL, attempts = attempts - 1,
                     lease_expires_at = NULL, cancel_requested = false
                 WHERE id = $1 AND status = 'running' AND worker = $2 AND attempts = $3",
                &[&id, &self.worker, &attempt],
            )
            .await?;
        Ok(n == 1)
    }
}
