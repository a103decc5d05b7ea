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
//! unfinished jobs, from a background task several times per lease. On open, only jobs whose lease
//! has expired are marked `interrupted`: the running jobs of other live processes on the same
//! database are left alone. Claiming queued jobs across processes is not done here: every process
//! runs the jobs it accepted.

use std::time::Duration;

use deadpool_postgres::{Manager, ManagerConfig, Pool, RecyclingMethod, Runtime};
use tokio_postgres::{NoTls, Row};
use tokio_util::sync::CancellationToken;

use super::{
    redact_url, DatabaseUrl, Finish, JobKind, JobRecord, JobStatus, JobStore, JobSummaryRecord, StoreError,
    INTERRUPTED_ON_OPEN,
};

/// The versioned migrations: (version, name, SQL), in order. A version once shipped never changes.
const MIGRATIONS: &[(i32, &str, &str)] = &[(1, "jobs", include_str!("../../migrations/postgres/0001_jobs.sql"))];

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
}

impl Default for PgOptions {
    fn default() -> Self {
        Self {
            worker: super::worker_id(),
            lease: Duration::from_secs(30),
            renew_every: Some(Duration::from_secs(10)),
            pool_size: 8,
        }
    }
}

/// The PostgreSQL job store. Dropping it stops its lease renewal.
#[derive(Debug)]
pub struct PgStore {
    pool: Pool,
    location: String,
    worker: String,
    lease_s: f64,
    renewal: CancellationToken,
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
    /// Connect to `url`, apply the migrations it lacks, and mark `interrupted` every queued or
    /// running job whose lease has expired. Returns the store and how many jobs were marked.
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
        };
        if let Some(every) = options.renew_every {
            store.spawn_renewal(every);
        }
        let interrupted = store.interrupt_unfinished(INTERRUPTED_ON_OPEN).await?;
        Ok((store, interrupted))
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
                " FROM jobs WHERE id = $1 AND kind = $2"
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
}
