//! The job store behind one trait, [`JobStore`]: by default the embedded SQLite [`Store`], one
//! database (rusqlite, bundled) in the service's data directory; with `--database-url` the
//! PostgreSQL [`PgStore`]. Either holds every submitted job — fits, studies and uncertainty runs,
//! told apart by [`JobKind`] — with its submitted document, status, last progress snapshot,
//! result and timestamps.
//!
//! The database runs in WAL mode with `synchronous = NORMAL`: a committed transaction survives the
//! process being killed (`kill -9`); only a power loss can drop the last few. Every status change
//! is a guarded `UPDATE … WHERE status IN (…)`, so a worker that outlives its store's view of the
//! world (a job already marked `interrupted` by a newer process) cannot overwrite it.
//!
//! Schema history (`PRAGMA user_version`): 1 had one table `fits`; 2 renames it `jobs`, adds the
//! `kind` column (existing rows become fits) and a study's rendered `result_csv` and `result_svg`,
//! so a data directory written by an older crashfit opens unchanged; 3 widens the `kind` check to
//! uncertainty runs (SQLite cannot alter a check, so the table is rebuilt with its rows and `seq`s);
//! 4 adds `worker`, `attempts` and `cancel_requested`, the columns of a job claimed by a worker
//! ([`JobStore::claim`]), as on PostgreSQL; 5 adds `parent_id` and the `study_chunk` kind (the
//! table rebuilt again, rows and `seq`s kept), the chunk tasks of a sharded study; 6 adds the
//! `uncertainty_chunk` kind (rebuilt the same way), the ensemble rounds of an uncertainty run.
//!
//! One server at a time: [`Store::open`] takes an exclusive advisory lock on
//! `<data_dir>/crashfit.lock` (holding the owner's pid) for as long as the store is open, so a
//! second server on the same directory refuses to start, naming the holder, instead of marking
//! the first one's jobs `interrupted`. The operating system releases the lock when the process
//! dies, however it dies. A store file that is empty, not SQLite, or SQLite without crashfit's
//! schema is refused with an error, never reset or written to.
//!
//! Its methods are synchronous and short; through the [`JobStore`] trait, which the service
//! holds as `Arc<dyn JobStore>`, each runs on tokio's blocking pool. The PostgreSQL store
//! ([`postgres::PgStore`], `crashfit serve --database-url`) implements the same trait.

use std::fs::File;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use rusqlite::{params, Connection, OptionalExtension};
use serde::{Deserialize, Serialize};

pub mod postgres;

pub use postgres::{PgOptions, PgStore, DEFAULT_MAX_ATTEMPTS};

/// File name of the database inside the data directory.
pub const DATABASE_FILE: &str = "crashfit.sqlite3";

/// File name of the lock inside the data directory; it holds the pid of the server using it.
pub const LOCK_FILE: &str = "crashfit.lock";

/// `PRAGMA application_id` of a crashfit store (`crft`); stores written before it was set have 0.
const APPLICATION_ID: i64 = 0x6372_6674;

/// The first 16 bytes of every SQLite 3 database file.
const SQLITE_HEADER: &[u8; 16] = b"SQLite format 3\0";

/// Schema version written to `PRAGMA user_version`.
const SCHEMA_VERSION: i64 = 6;

/// What a job computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum JobKind {
    /// A fit of a case to its evidence (`crashfit.fit/1` report).
    Fit,
    /// A sensitivity study (`crashfit.study_result/1`, its CSV table and SVG plot).
    Study,
    /// A posterior over a fit (`crashfit.uncertainty/1`, its sample table as CSV and its SVG plot).
    Uncertainty,
    /// A chunk of a sharded study's runs (a [`crate::study::StudyChunk`] as its result), a task
    /// of the study named by its `parent_id`; never listed or served on its own.
    StudyChunk,
    /// One round of one independent ensemble of an uncertainty run with several (an
    /// [`crate::uncertainty::EnsembleSegment`] as its result), a task of the run named by its
    /// `parent_id` (`{run}.{round}`); never listed or served on its own.
    UncertaintyChunk,
}

impl JobKind {
    /// The stored name, also the singular used in messages.
    pub fn as_str(self) -> &'static str {
        match self {
            JobKind::Fit => "fit",
            JobKind::Study => "study",
            JobKind::Uncertainty => "uncertainty",
            JobKind::StudyChunk => "study_chunk",
            JobKind::UncertaintyChunk => "uncertainty_chunk",
        }
    }
}

impl std::fmt::Display for JobKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The lifecycle of a job (fit or study).
///
/// `queued → running → done | cancelled | failed | interrupted`; a queued job can also go straight
/// to `cancelled` or `interrupted`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum JobStatus {
    /// Accepted, waiting for a worker.
    Queued,
    /// A worker is running it.
    Running,
    /// Finished by its own limits (a fit: converged, time or evaluation limit; a study: every run,
    /// or the server's time cap); the result is final.
    Done,
    /// Cancelled by `DELETE`; the result holds what was found before the cancel (a fit's best so
    /// far, a study's finished runs).
    Cancelled,
    /// The job could not finish (e.g. a fit's best case failed to simulate); `detail` says why.
    Failed,
    /// The server stopped while the job was queued or running. After a graceful shutdown the
    /// result holds what was found so far; after a crash only the last persisted progress
    /// remains. The submitted document is kept: resubmit it to run the job again.
    Interrupted,
}

impl JobStatus {
    /// Every status, in lifecycle order.
    pub const ALL: [JobStatus; 6] = [
        JobStatus::Queued,
        JobStatus::Running,
        JobStatus::Done,
        JobStatus::Cancelled,
        JobStatus::Failed,
        JobStatus::Interrupted,
    ];

    /// The stored and serialised name.
    pub fn as_str(self) -> &'static str {
        match self {
            JobStatus::Queued => "queued",
            JobStatus::Running => "running",
            JobStatus::Done => "done",
            JobStatus::Cancelled => "cancelled",
            JobStatus::Failed => "failed",
            JobStatus::Interrupted => "interrupted",
        }
    }

    /// True once nothing will change the job any more.
    pub fn is_terminal(self) -> bool {
        !matches!(self, JobStatus::Queued | JobStatus::Running)
    }

    fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|st| st.as_str() == s)
    }
}

impl std::fmt::Display for JobStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Why the store failed.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The data directory could not be created.
    #[error("cannot create the data directory {path}")]
    DataDir {
        /// The directory.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// SQLite reported an error.
    #[error("database error")]
    Sqlite(#[from] rusqlite::Error),
    /// Another process holds the data directory's lock.
    #[error(
        "the data directory {dir} is in use by another crashfit server ({}); stop it or choose another --data-dir",
        holder.map_or("pid unknown".to_string(), |pid| format!("pid {pid}"))
    )]
    Locked {
        /// The data directory.
        dir: PathBuf,
        /// The pid written in the lock file by the holder, when readable.
        holder: Option<u32>,
    },
    /// The lock file could not be created or locked.
    #[error("cannot lock {path}")]
    Lock {
        /// The lock file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The store file exists but is not a crashfit store; it is left untouched.
    #[error("{path} is not a crashfit job store ({why}); crashfit leaves it untouched: move it away or choose another --data-dir")]
    NotAStore {
        /// The database file.
        path: PathBuf,
        /// What is wrong with it.
        why: String,
    },
    /// The database was written by a newer crashfit.
    #[error("the database has schema version {found}; this crashfit understands up to {SCHEMA_VERSION}")]
    NewerSchema {
        /// The version found.
        found: i64,
    },
    /// PostgreSQL reported an error.
    #[error("PostgreSQL error")]
    Postgres(#[from] tokio_postgres::Error),
    /// No PostgreSQL connection could be had from the pool.
    #[error("no PostgreSQL connection: {0}")]
    Pool(String),
    /// The database URL cannot be parsed (the message never repeats the password).
    #[error("invalid database URL {url}: {why}")]
    BadUrl {
        /// The URL with its password replaced by `***`.
        url: String,
        /// What is wrong with it.
        why: String,
    },
    /// The PostgreSQL database has a migration this crashfit does not know.
    #[error("the PostgreSQL schema has migration {found}; this crashfit knows up to {known}")]
    NewerPgSchema {
        /// The highest migration recorded in `schema_migrations`.
        found: i32,
        /// The highest this crashfit ships.
        known: i32,
    },
    /// A blocking store call did not complete (its thread panicked or the runtime stopped).
    #[error("the store call did not complete: {0}")]
    Blocking(String),
    /// A stored row holds a value this version cannot read.
    #[error("corrupt row {id}: {what}")]
    Corrupt {
        /// The job id.
        id: String,
        /// What is wrong.
        what: String,
    },
}

/// A stored job, everything included.
#[derive(Clone, Debug, PartialEq)]
pub struct JobRecord {
    /// Insertion order, strictly increasing; the list cursor.
    pub seq: i64,
    /// Public id.
    pub id: String,
    /// What it computes.
    pub kind: JobKind,
    /// Current status.
    pub status: JobStatus,
    /// The submitted document's `name`, if any.
    pub name: Option<String>,
    /// The document exactly as submitted (JSON text): a fit's case, a study's study.
    pub input_json: String,
    /// The last persisted progress snapshot (JSON), if the job ever reported.
    pub progress_json: Option<String>,
    /// The result (JSON), once there is one: a fit's `crashfit.fit/1` report, a study's
    /// `crashfit.study_result/1`.
    pub result_json: Option<String>,
    /// A study's table as CSV, once there is a result.
    pub result_csv: Option<String>,
    /// A study's plot as SVG, once there is a result that can be drawn.
    pub result_svg: Option<String>,
    /// Why the job failed or was interrupted.
    pub detail: Option<String>,
    /// Best evidence error of the result, percent (fits; studies whose case has evidence).
    pub error_percent: Option<f64>,
    /// RFC 3339 UTC time of submission.
    pub created_at: String,
    /// RFC 3339 UTC time a worker started it.
    pub started_at: Option<String>,
    /// RFC 3339 UTC time it reached a terminal status.
    pub finished_at: Option<String>,
    /// The id of the process that claimed it last (the one that runs or ran it); for a queued
    /// job, the process that accepted it, when the store records one.
    pub worker: Option<String>,
    /// How many times a worker has started it (more than 1 after a lease expired and the job was
    /// re-queued).
    pub attempts: u32,
}

/// A job a worker has claimed ([`JobStore::claim`]): it is `running`, owned by this worker for
/// this attempt, and rebuilt from its kind and document.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Claim {
    /// Public id.
    pub id: String,
    /// What it computes.
    pub kind: JobKind,
    /// The document exactly as submitted.
    pub input_json: String,
    /// This start's number (1 for the first); progress and the finish are guarded by it.
    pub attempt: u32,
}

/// What a running worker learns when it renews a claimed job ([`JobStore::renew`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Renewal {
    /// Still this worker's attempt; `cancel_requested` once a `DELETE` (from any process) asked
    /// for it to stop.
    Held {
        /// A cancel was requested.
        cancel_requested: bool,
    },
    /// No longer this worker's attempt (its lease expired and the job was re-queued, or it ended).
    Lost,
}

/// The answer of [`JobStore::request_cancel`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CancelRequest {
    /// The job was queued: it is now `cancelled`.
    Cancelled,
    /// The job is running: its worker will see the request and stop.
    Requested,
    /// The job had already ended with this status.
    Finished(JobStatus),
    /// No job of that kind has this id.
    Unknown,
}

/// What [`JobStore::reap_expired`] did with the running jobs whose lease had expired.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Reaped {
    /// Put back in the queue for another attempt.
    pub requeued: u64,
    /// Ended `failed`: they had used every attempt.
    pub failed: u64,
    /// Ended `cancelled`: a cancel had been requested.
    pub cancelled: u64,
}

impl Reaped {
    /// Expired leases handled in all.
    pub fn total(&self) -> u64 {
        self.requeued + self.failed + self.cancelled
    }
}

/// A chunk task of a sharded job as its parent follows it ([`JobStore::chunks_of`]), without its
/// result.
#[derive(Clone, Debug, PartialEq)]
pub struct ChunkRecord {
    /// Public id (`{parent}.{index}`).
    pub id: String,
    /// Current status.
    pub status: JobStatus,
    /// The last persisted progress snapshot (JSON).
    pub progress_json: Option<String>,
    /// Why it failed.
    pub detail: Option<String>,
    /// The process that claimed it last.
    pub worker: Option<String>,
    /// How many times a worker has started it.
    pub attempts: u32,
}

/// Detail of a job that used every attempt: `attempts` starts, each of whose workers stopped
/// renewing its lease.
pub fn attempts_exhausted_detail(attempts: u32) -> String {
    format!(
        "the job's lease expired on each of its {attempts} attempts (the process running it died or stalled); it is not retried again"
    )
}

/// A stored job without its (possibly large) document, progress and result.
#[derive(Clone, Debug, PartialEq)]
pub struct JobSummaryRecord {
    /// Insertion order; the list cursor.
    pub seq: i64,
    /// Public id.
    pub id: String,
    /// Current status.
    pub status: JobStatus,
    /// The submitted document's `name`, if any.
    pub name: Option<String>,
    /// Best evidence error of the result, percent.
    pub error_percent: Option<f64>,
    /// RFC 3339 UTC time of submission.
    pub created_at: String,
    /// RFC 3339 UTC time it reached a terminal status.
    pub finished_at: Option<String>,
}

/// The terminal write of a job.
#[derive(Clone, Copy, Debug)]
pub struct Finish<'a> {
    /// The terminal status.
    pub status: JobStatus,
    /// The result JSON, when the job produced one.
    pub result_json: Option<&'a str>,
    /// A study's table as CSV.
    pub result_csv: Option<&'a str>,
    /// A study's plot as SVG.
    pub result_svg: Option<&'a str>,
    /// The result's best evidence error, percent.
    pub error_percent: Option<f64>,
    /// The last progress snapshot JSON (kept when `None`).
    pub progress_json: Option<&'a str>,
    /// Why it failed or was interrupted.
    pub detail: Option<&'a str>,
}

impl<'a> Finish<'a> {
    /// An end without a result (a job cancelled or interrupted before it started, or failed).
    pub fn without_result(status: JobStatus, detail: Option<&'a str>) -> Self {
        Self {
            status,
            result_json: None,
            result_csv: None,
            result_svg: None,
            error_percent: None,
            progress_json: None,
            detail,
        }
    }
}

/// Detail of a job found unfinished when a store opens: the process that ran it is gone.
pub const INTERRUPTED_ON_OPEN: &str =
    "the server stopped before this job finished (it is not re-run automatically: resubmit its document)";

const NOW: &str = "strftime('%Y-%m-%dT%H:%M:%fZ', 'now')";

/// The SQLite job store. Cheap to clone (clones share one connection, serialised by a mutex:
/// writes are small and rare next to a job's run time); the data directory stays locked until the
/// last clone is dropped.
#[derive(Clone, Debug)]
pub struct Store {
    inner: Arc<SqliteInner>,
}

#[derive(Debug)]
struct SqliteInner {
    conn: Mutex<Connection>,
    path: PathBuf,
    /// This process's worker id, written into the rows it claims.
    worker: String,
    /// The data directory's lock, held while the store is open.
    _lock: File,
}

/// Take the exclusive lock on `<data_dir>/crashfit.lock` and write this process's pid into it.
fn lock_data_dir(data_dir: &Path) -> Result<File, StoreError> {
    let path = data_dir.join(LOCK_FILE);
    let lock_error = |source| StoreError::Lock { path: path.clone(), source };
    // Not truncated on open: until the lock is ours, the pid in it is the holder's.
    let mut file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(lock_error)?;
    match file.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            let mut text = String::new();
            let holder = file.read_to_string(&mut text).ok().and_then(|_| text.trim().parse().ok());
            return Err(StoreError::Locked { dir: data_dir.to_path_buf(), holder });
        }
        Err(std::fs::TryLockError::Error(e)) => return Err(lock_error(e)),
    }
    file.set_len(0)
        .and_then(|()| writeln!(file, "{}", std::process::id()))
        .and_then(|()| file.flush())
        .map_err(lock_error)?;
    Ok(file)
}

/// Refuse a database file that exists but cannot be a crashfit store: empty, or not SQLite.
fn check_file(path: &Path) -> Result<(), StoreError> {
    let not_a_store = |why: &str| StoreError::NotAStore { path: path.to_path_buf(), why: why.into() };
    let mut file = match File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(not_a_store(&format!("cannot read it: {e}"))),
    };
    let mut header = [0u8; 16];
    let mut read = 0;
    while read < header.len() {
        match file.read(&mut header[read..]) {
            Ok(0) => break,
            Ok(n) => read += n,
            Err(e) => return Err(not_a_store(&format!("cannot read it: {e}"))),
        }
    }
    match read {
        0 => Err(not_a_store("the file is empty (0 bytes)")),
        _ if read < header.len() || header != *SQLITE_HEADER => Err(not_a_store("it is not an SQLite database")),
        _ => Ok(()),
    }
}

/// Refuse an SQLite database that another program made: a foreign `application_id`, or tables
/// that do not match its `user_version`.
fn check_schema(conn: &Connection, path: &Path) -> Result<(), StoreError> {
    let not_a_store = |why: String| StoreError::NotAStore { path: path.to_path_buf(), why };
    let app: i64 = conn.pragma_query_value(None, "application_id", |r| r.get(0))?;
    if app != 0 && app != APPLICATION_ID {
        return Err(not_a_store(format!("its application_id is {app:#x}, not crashfit's")));
    }
    let version: i64 = conn.pragma_query_value(None, "user_version", |r| r.get(0))?;
    let mut stmt = conn.prepare("SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%'")?;
    let tables: Vec<String> = stmt.query_map([], |r| r.get(0))?.collect::<Result<_, _>>()?;
    let expected = match version {
        0 if tables.is_empty() => return Ok(()),
        0 => return Err(not_a_store(format!("it holds tables crashfit did not create: {}", tables.join(", ")))),
        1 => "fits",
        _ => "jobs",
    };
    if !tables.iter().any(|t| t == expected) {
        return Err(not_a_store(format!("schema version {version} without its `{expected}` table")));
    }
    Ok(())
}

impl Store {
    /// Open (creating if needed) the store in `data_dir`, migrating an older schema, and mark every
    /// job that was queued or running as `interrupted`: the process that owned it is gone. Returns
    /// the store and how many jobs were marked.
    ///
    /// Fails with [`StoreError::Locked`] while another process has the directory open, and with
    /// [`StoreError::NotAStore`] for a database file that is not a crashfit store.
    pub fn open(data_dir: &Path) -> Result<(Self, usize), StoreError> {
        std::fs::create_dir_all(data_dir)
            .map_err(|source| StoreError::DataDir { path: data_dir.to_path_buf(), source })?;
        let lock = lock_data_dir(data_dir)?;
        let path = data_dir.join(DATABASE_FILE);
        check_file(&path)?;
        let conn = Connection::open(&path)?;
        conn.busy_timeout(std::time::Duration::from_secs(5))?;
        check_schema(&conn, &path)?;
        // WAL: readers never block the writer; NORMAL: durable against process crashes.
        conn.pragma_update(None, "journal_mode", "WAL")?;
        conn.pragma_update(None, "synchronous", "NORMAL")?;
        migrate(&conn)?;
        conn.pragma_update(None, "application_id", APPLICATION_ID)?;
        // Outside the versioned schema, so an older crashfit still opens the directory.
        conn.execute_batch(
            "CREATE TABLE IF NOT EXISTS store_health (
                 id INTEGER PRIMARY KEY CHECK (id = 1), token TEXT NOT NULL, checked_at TEXT NOT NULL)",
        )?;
        let inner = SqliteInner { conn: Mutex::new(conn), path, worker: worker_id(), _lock: lock };
        let store = Self { inner: Arc::new(inner) };
        let interrupted = store.interrupt_unfinished(INTERRUPTED_ON_OPEN)?;
        Ok((store, interrupted))
    }

    /// The database file.
    pub fn path(&self) -> &Path {
        &self.inner.path
    }

    /// This process's worker id.
    pub fn worker(&self) -> &str {
        &self.inner.worker
    }

    /// Claim the oldest queued job in one transaction: `running`, this worker's, one more attempt.
    pub fn claim(&self) -> Result<Option<Claim>, StoreError> {
        self.claim_where("1 = 1", None)
    }

    /// Claim the oldest queued job that also matches `filter` (whose `?1` is `arg`).
    fn claim_where(&self, filter: &str, arg: Option<&str>) -> Result<Option<Claim>, StoreError> {
        let mut conn = self.conn();
        let tx = conn.transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)?;
        let select = format!(
            "SELECT id, kind, input_json, attempts FROM jobs WHERE status = 'queued' AND {filter} ORDER BY seq LIMIT 1"
        );
        let row = |r: &rusqlite::Row<'_>| {
            Ok((r.get::<_, String>(0)?, r.get::<_, String>(1)?, r.get::<_, String>(2)?, r.get::<_, i64>(3)?))
        };
        let next = match arg {
            Some(a) => tx.query_row(&select, params![a], row),
            None => tx.query_row(&select, [], row),
        }
        .optional()?;
        let Some((id, kind, input_json, attempts)) = next else {
            return Ok(None);
        };
        tx.execute(
            &format!(
                "UPDATE jobs SET status = 'running', started_at = {NOW}, attempts = attempts + 1, worker = ?2,
                     cancel_requested = 0
                 WHERE id = ?1"
            ),
            params![id, self.inner.worker],
        )?;
        tx.commit()?;
        let kind = parse_kind(&id, &kind)?;
        Ok(Some(Claim { id, kind, input_json, attempt: u32::try_from(attempts + 1).unwrap_or(u32::MAX) }))
    }

    /// Whether this worker still holds `attempt` of a running job, and whether a cancel was asked.
    pub fn renew(&self, id: &str, attempt: u32) -> Result<Renewal, StoreError> {
        let flag = self
            .conn()
            .query_row(
                "SELECT cancel_requested FROM jobs WHERE id = ?1 AND status = 'running' AND worker = ?2 AND attempts = ?3",
                params![id, self.inner.worker, attempt],
                |r| r.get::<_, bool>(0),
            )
            .optional()?;
        Ok(flag.map_or(Renewal::Lost, |cancel_requested| Renewal::Held { cancel_requested }))
    }

    /// [`Store::save_progress`] for this worker's `attempt` only.
    pub fn save_progress_of(&self, id: &str, attempt: u32, progress_json: &str) -> Result<bool, StoreError> {
        let n = self.conn().execute(
            "UPDATE jobs SET progress_json = ?2 WHERE id = ?1 AND status = 'running' AND worker = ?3 AND attempts = ?4",
            params![id, progress_json, self.inner.worker, attempt],
        )?;
        Ok(n == 1)
    }

    /// The terminal write of this worker's `attempt` of a running job; false when the job is no
    /// longer that attempt (re-queued, or ended by someone else).
    pub fn finish_of(&self, id: &str, attempt: u32, finish: &Finish<'_>) -> Result<bool, StoreError> {
        debug_assert!(finish.status.is_terminal());
        let n = self.conn().execute(
            &format!(
                "UPDATE jobs SET status = ?2, result_json = ?3, result_csv = ?4, result_svg = ?5,
                     error_percent = ?6, progress_json = COALESCE(?7, progress_json), detail = ?8,
                     finished_at = {NOW}
                 WHERE id = ?1 AND status = 'running' AND worker = ?9 AND attempts = ?10"
            ),
            params![
                id,
                finish.status.as_str(),
                finish.result_json,
                finish.result_csv,
                finish.result_svg,
                finish.error_percent,
                finish.progress_json,
                finish.detail,
                self.inner.worker,
                attempt
            ],
        )?;
        Ok(n == 1)
    }

    /// End a job that is still queued with `status` and `detail`; false when it was not queued.
    pub fn end_queued(&self, id: &str, status: JobStatus, detail: Option<&str>) -> Result<bool, StoreError> {
        let n = self.conn().execute(
            &format!(
                "UPDATE jobs SET status = ?2, detail = ?3, finished_at = {NOW} WHERE id = ?1 AND status = 'queued'"
            ),
            params![id, status.as_str(), detail],
        )?;
        Ok(n == 1)
    }

    /// Cancel a queued job at once, or ask a running one's worker to stop.
    pub fn request_cancel(&self, kind: JobKind, id: &str) -> Result<CancelRequest, StoreError> {
        let conn = self.conn();
        let status: Option<String> = conn
            .query_row("SELECT status FROM jobs WHERE id = ?1 AND kind = ?2", params![id, kind.as_str()], |r| r.get(0))
            .optional()?;
        let Some(status) = status else { return Ok(CancelRequest::Unknown) };
        match parse_status(id, &status)? {
            JobStatus::Queued => {
                conn.execute(
                    &format!(
                        "UPDATE jobs SET status = 'cancelled', finished_at = {NOW} WHERE id = ?1 AND status = 'queued'"
                    ),
                    params![id],
                )?;
                cancel_chunks_on(&conn, id)?;
                Ok(CancelRequest::Cancelled)
            }
            JobStatus::Running => {
                conn.execute("UPDATE jobs SET cancel_requested = 1 WHERE id = ?1 AND status = 'running'", params![id])?;
                // A sharded job's chunks stop with it, whichever process runs them.
                cancel_chunks_on(&conn, id)?;
                Ok(CancelRequest::Requested)
            }
            done => Ok(CancelRequest::Finished(done)),
        }
    }

    /// Record the chunk tasks `(id, input_json)` of `parent` as queued `study_chunk` jobs, in one
    /// transaction; ids already stored are left as they are (a parent's later attempt finds its
    /// chunks). Returns how many were new.
    pub fn insert_chunks(&self, kind: JobKind, parent: &str, chunks: &[(String, String)]) -> Result<u64, StoreError> {
        let mut conn = self.conn();
        let tx = conn.transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)?;
        let mut n = 0;
        for (id, input_json) in chunks {
            n += tx.execute(
                &format!(
                    "INSERT OR IGNORE INTO jobs (kind, id, status, input_json, created_at, parent_id)
                     VALUES (?4, ?1, 'queued', ?2, {NOW}, ?3)"
                ),
                params![id, input_json, parent, kind.as_str()],
            )? as u64;
        }
        tx.commit()?;
        Ok(n)
    }

    /// Claim the oldest queued chunk task of `parent`, as [`Store::claim`] claims any job.
    pub fn claim_chunk_of(&self, parent: &str) -> Result<Option<Claim>, StoreError> {
        self.claim_where("parent_id = ?1", Some(parent))
    }

    /// The chunk tasks of `parent`, in `seq` order.
    pub fn chunks_of(&self, parent: &str) -> Result<Vec<ChunkRecord>, StoreError> {
        let conn = self.conn();
        let mut stmt = conn.prepare_cached(
            "SELECT id, status, progress_json, detail, worker, attempts FROM jobs WHERE parent_id = ?1 ORDER BY seq",
        )?;
        let rows = stmt.query_map(params![parent], |r| {
            Ok((
                r.get::<_, String>(1)?,
                ChunkRecord {
                    id: r.get(0)?,
                    status: JobStatus::Queued,
                    progress_json: r.get(2)?,
                    detail: r.get(3)?,
                    worker: r.get(4)?,
                    attempts: u32::try_from(r.get::<_, i64>(5)?).unwrap_or(0),
                },
            ))
        })?;
        rows.map(|row| {
            let (status, mut rec) = row?;
            rec.status = parse_status(&rec.id, &status)?;
            Ok(rec)
        })
        .collect()
    }

    /// The stored result of every chunk task of `parent` that has one: `(id, result_json)`.
    pub fn chunk_results(&self, parent: &str) -> Result<Vec<(String, String)>, StoreError> {
        let conn = self.conn();
        let mut stmt = conn.prepare_cached(
            "SELECT id, result_json FROM jobs WHERE parent_id = ?1 AND result_json IS NOT NULL ORDER BY seq",
        )?;
        let rows = stmt.query_map(params![parent], |r| Ok((r.get(0)?, r.get(1)?)))?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    /// Cancel the queued chunk tasks of `parent` and ask its running ones to stop; returns how
    /// many were reached.
    pub fn cancel_chunks(&self, parent: &str) -> Result<u64, StoreError> {
        let conn = self.conn();
        Ok(cancel_chunks_on(&conn, parent)?)
    }

    /// Give a running job of this worker's `attempt` back to the queue (a graceful stop on a
    /// shared store): `queued`, no worker, the attempt not counted. False when it was not that
    /// attempt.
    pub fn release(&self, id: &str, attempt: u32) -> Result<bool, StoreError> {
        let n = self.conn().execute(
            "UPDATE jobs SET status = 'queued', worker = NULL, started_at = NULL, attempts = attempts - 1,
                 cancel_requested = 0
             WHERE id = ?1 AND status = 'running' AND worker = ?2 AND attempts = ?3",
            params![id, self.inner.worker, attempt],
        )?;
        Ok(n == 1)
    }

    /// Queued jobs of every kind.
    pub fn queue_depth(&self) -> Result<u64, StoreError> {
        let n: i64 = self.conn().query_row("SELECT COUNT(*) FROM jobs WHERE status = 'queued'", [], |r| r.get(0))?;
        Ok(n.max(0) as u64)
    }

    /// A readiness check: write a fresh token into the database and read it back.
    pub fn check_health(&self) -> Result<(), StoreError> {
        let token = uuid::Uuid::new_v4().to_string();
        let conn = self.conn();
        conn.execute(
            &format!("INSERT OR REPLACE INTO store_health (id, token, checked_at) VALUES (1, ?1, {NOW})"),
            params![token],
        )?;
        let back: String = conn.query_row("SELECT token FROM store_health WHERE id = 1", [], |r| r.get(0))?;
        if back != token {
            return Err(StoreError::Corrupt {
                id: "(health check)".into(),
                what: "read back a different token".into(),
            });
        }
        Ok(())
    }

    fn conn(&self) -> std::sync::MutexGuard<'_, Connection> {
        // A panic while holding the lock leaves SQLite consistent (transactions roll back), so a
        // poisoned mutex is still safe to use.
        self.inner.conn.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Record a new queued job of `kind` with its submitted document.
    pub fn insert_queued(
        &self,
        kind: JobKind,
        id: &str,
        name: Option<&str>,
        input_json: &str,
    ) -> Result<i64, StoreError> {
        let conn = self.conn();
        conn.execute(
            &format!(
                "INSERT INTO jobs (kind, id, status, name, input_json, created_at)
                 VALUES (?1, ?2, 'queued', ?3, ?4, {NOW})"
            ),
            params![kind.as_str(), id, name, input_json],
        )?;
        Ok(conn.last_insert_rowid())
    }

    /// `queued → running`; false when the job was no longer queued.
    pub fn mark_running(&self, id: &str) -> Result<bool, StoreError> {
        let n = self.conn().execute(
            &format!(
                "UPDATE jobs SET status = 'running', started_at = {NOW}, attempts = attempts + 1, worker = ?2
                 WHERE id = ?1 AND status = 'queued'"
            ),
            params![id, self.inner.worker],
        )?;
        Ok(n == 1)
    }

    /// Persist the latest progress of a running job; false when it is no longer running.
    pub fn save_progress(&self, id: &str, progress_json: &str) -> Result<bool, StoreError> {
        let n = self.conn().execute(
            "UPDATE jobs SET progress_json = ?2 WHERE id = ?1 AND status = 'running'",
            params![id, progress_json],
        )?;
        Ok(n == 1)
    }

    /// Move a queued or running job to its terminal status; false when it had already left those
    /// (finished, or interrupted by a newer process on the same directory).
    pub fn finish(&self, id: &str, finish: &Finish<'_>) -> Result<bool, StoreError> {
        debug_assert!(finish.status.is_terminal());
        let n = self.conn().execute(
            &format!(
                "UPDATE jobs SET status = ?2, result_json = ?3, result_csv = ?4, result_svg = ?5,
                     error_percent = ?6, progress_json = COALESCE(?7, progress_json), detail = ?8,
                     finished_at = {NOW}
                 WHERE id = ?1 AND status IN ('queued', 'running')"
            ),
            params![
                id,
                finish.status.as_str(),
                finish.result_json,
                finish.result_csv,
                finish.result_svg,
                finish.error_percent,
                finish.progress_json,
                finish.detail
            ],
        )?;
        Ok(n == 1)
    }

    /// Mark every queued or running job `interrupted` with `detail`; returns how many.
    pub fn interrupt_unfinished(&self, detail: &str) -> Result<usize, StoreError> {
        Ok(self.conn().execute(
            &format!(
                "UPDATE jobs SET status = 'interrupted', detail = ?1, finished_at = {NOW}
                 WHERE status IN ('queued', 'running')"
            ),
            params![detail],
        )?)
    }

    /// One job of `kind`, or `None` for an unknown id (or one of the other kind).
    pub fn get(&self, kind: JobKind, id: &str) -> Result<Option<JobRecord>, StoreError> {
        let conn = self.conn();
        let row = conn
            .query_row(
                "SELECT seq, id, status, name, input_json, progress_json, result_json, result_csv, result_svg,
                        detail, error_percent, created_at, started_at, finished_at, worker, attempts
                 FROM jobs WHERE id = ?1 AND kind = ?2",
                params![id, kind.as_str()],
                |r| {
                    Ok((
                        r.get::<_, String>(2)?,
                        JobRecord {
                            seq: r.get(0)?,
                            id: r.get(1)?,
                            kind,
                            status: JobStatus::Queued,
                            name: r.get(3)?,
                            input_json: r.get(4)?,
                            progress_json: r.get(5)?,
                            result_json: r.get(6)?,
                            result_csv: r.get(7)?,
                            result_svg: r.get(8)?,
                            detail: r.get(9)?,
                            error_percent: r.get(10)?,
                            created_at: r.get(11)?,
                            started_at: r.get(12)?,
                            finished_at: r.get(13)?,
                            worker: r.get(14)?,
                            attempts: u32::try_from(r.get::<_, i64>(15)?).unwrap_or(0),
                        },
                    ))
                },
            )
            .optional()?;
        row.map(|(status, mut rec)| {
            rec.status = parse_status(&rec.id, &status)?;
            Ok(rec)
        })
        .transpose()
    }

    /// Up to `limit` jobs of `kind`, newest first, strictly older than the `before` cursor when
    /// given.
    pub fn list(&self, kind: JobKind, limit: usize, before: Option<i64>) -> Result<Vec<JobSummaryRecord>, StoreError> {
        let conn = self.conn();
        let mut stmt = conn.prepare_cached(
            "SELECT seq, id, status, name, error_percent, created_at, finished_at FROM jobs
             WHERE kind = ?1 AND seq < ?2 ORDER BY seq DESC LIMIT ?3",
        )?;
        let rows = stmt.query_map(params![kind.as_str(), before.unwrap_or(i64::MAX), limit as i64], |r| {
            Ok((
                r.get::<_, String>(2)?,
                JobSummaryRecord {
                    seq: r.get(0)?,
                    id: r.get(1)?,
                    status: JobStatus::Queued,
                    name: r.get(3)?,
                    error_percent: r.get(4)?,
                    created_at: r.get(5)?,
                    finished_at: r.get(6)?,
                },
            ))
        })?;
        rows.map(|row| {
            let (status, mut rec) = row?;
            rec.status = parse_status(&rec.id, &status)?;
            Ok(rec)
        })
        .collect()
    }

    /// How many jobs of `kind` are in each status (statuses with none are omitted).
    pub fn count_by_status(&self, kind: JobKind) -> Result<Vec<(JobStatus, u64)>, StoreError> {
        let conn = self.conn();
        let mut stmt = conn.prepare_cached("SELECT status, COUNT(*) FROM jobs WHERE kind = ?1 GROUP BY status")?;
        let rows = stmt.query_map(params![kind.as_str()], |r| Ok((r.get::<_, String>(0)?, r.get::<_, i64>(1)?)))?;
        rows.map(|row| {
            let (status, n) = row?;
            Ok((parse_status("(count)", &status)?, n as u64))
        })
        .collect()
    }
}

/// The operations the service needs from a job store, whichever database holds it: the SQLite
/// [`Store`] in the data directory (the default) or the PostgreSQL [`PgStore`]
/// (`--database-url`). The service holds one as `Arc<dyn JobStore>` and never learns which.
///
/// Every status change is guarded by the status it leaves, so a late writer (a job already
/// marked `interrupted` by recovery) cannot overwrite a row; the `bool` answers say whether the
/// row changed.
#[async_trait::async_trait]
pub trait JobStore: Send + Sync + std::fmt::Debug {
    /// Where the jobs are, for the log: the SQLite file's path, or the database URL without its
    /// password.
    fn location(&self) -> String;

    /// A readiness check: write a fresh token and read it back.
    async fn check_health(&self) -> Result<(), StoreError>;

    /// Record a new queued job of `kind` with its submitted document; returns its `seq`.
    async fn insert_queued(
        &self,
        kind: JobKind,
        id: &str,
        name: Option<&str>,
        input_json: &str,
    ) -> Result<i64, StoreError>;

    /// `queued → running`; false when the job was no longer queued.
    async fn mark_running(&self, id: &str) -> Result<bool, StoreError>;

    /// Persist the latest progress of a running job (renewing its lease, where the store has
    /// leases); false when it is no longer running.
    async fn save_progress(&self, id: &str, progress_json: &str) -> Result<bool, StoreError>;

    /// Move a queued or running job to its terminal status; false when it had already left those.
    async fn finish(&self, id: &str, finish: &Finish<'_>) -> Result<bool, StoreError>;

    /// Mark `interrupted` (with `detail`) every queued or running job whose process is gone: with
    /// SQLite every such job (the data directory's lock proves no other process runs one), with
    /// PostgreSQL those whose lease has expired. Returns how many.
    async fn interrupt_unfinished(&self, detail: &str) -> Result<usize, StoreError>;

    /// One job of `kind`, or `None` for an unknown id (or one of the other kind).
    async fn get(&self, kind: JobKind, id: &str) -> Result<Option<JobRecord>, StoreError>;

    /// Up to `limit` jobs of `kind`, newest first, strictly older than the `before` cursor.
    async fn list(&self, kind: JobKind, limit: usize, before: Option<i64>)
        -> Result<Vec<JobSummaryRecord>, StoreError>;

    /// How many jobs of `kind` are in each status (statuses with none are omitted).
    async fn count_by_status(&self, kind: JobKind) -> Result<Vec<(JobStatus, u64)>, StoreError>;

    /// This process's worker id (written into the rows it claims).
    fn worker(&self) -> &str;

    /// True when several processes share the store (PostgreSQL): a queued job outlives the
    /// process that accepted it, and any process's worker may claim it.
    fn shared(&self) -> bool;

    /// Claim the oldest queued job of any kind, transactionally (two workers never claim the same
    /// job): it becomes `running`, with this worker, one more attempt, `started_at` and a fresh
    /// lease. `None` when nothing is queued.
    async fn claim(&self) -> Result<Option<Claim>, StoreError>;

    /// Renew the lease of this worker's `attempt` of a running job and read whether a cancel was
    /// requested; [`Renewal::Lost`] once the job is no longer that attempt.
    async fn renew(&self, id: &str, attempt: u32) -> Result<Renewal, StoreError>;

    /// Persist the progress of this worker's `attempt` of a running job (renewing its lease);
    /// false when the job is no longer that attempt.
    async fn save_progress_of(&self, id: &str, attempt: u32, progress_json: &str) -> Result<bool, StoreError>;

    /// The terminal write of this worker's `attempt` of a running job: false, and nothing
    /// written, when the job is no longer that attempt (a re-queued job's late first worker).
    async fn finish_of(&self, id: &str, attempt: u32, finish: &Finish<'_>) -> Result<bool, StoreError>;

    /// End a still-queued job with `status` (cancelled, interrupted); false when it was not queued.
    async fn end_queued(&self, id: &str, status: JobStatus, detail: Option<&str>) -> Result<bool, StoreError>;

    /// `DELETE` from any process: a queued job is cancelled at once, a running one is flagged
    /// (`cancel_requested`) for its worker, which sees it at its next renewal.
    async fn request_cancel(&self, kind: JobKind, id: &str) -> Result<CancelRequest, StoreError>;

    /// Handle every running job whose lease has expired: re-queue it while it has had fewer than
    /// `max_attempts` starts, else end it `failed` (or `cancelled`, when a cancel was requested).
    /// A store without leases (SQLite: one process) has none.
    async fn reap_expired(&self, _max_attempts: u32) -> Result<Reaped, StoreError> {
        Ok(Reaped::default())
    }

    /// Queued jobs of every kind.
    async fn queue_depth(&self) -> Result<u64, StoreError>;

    /// Record the chunk tasks `(id, input_json)` of the running job `parent` as queued
    /// [`JobKind::StudyChunk`] jobs whose `parent_id` is `parent`, which any worker may claim
    /// ([`JobStore::claim`]) with the same lease, renewal, reaping and attempt rules as any job.
    /// Ids already stored are kept as they are (a parent's later attempt finds its chunks as
    /// they stand). Returns how many were new.
    async fn insert_chunks(&self, kind: JobKind, parent: &str, chunks: &[(String, String)]) -> Result<u64, StoreError>;

    /// Claim the oldest queued chunk task of `parent` (its coordinator running chunks itself).
    async fn claim_chunk_of(&self, parent: &str) -> Result<Option<Claim>, StoreError>;

    /// The chunk tasks of `parent`, in the order they were stored, without their results.
    async fn chunks_of(&self, parent: &str) -> Result<Vec<ChunkRecord>, StoreError>;

    /// `(id, result_json)` of every chunk task of `parent` that stored a result.
    async fn chunk_results(&self, parent: &str) -> Result<Vec<(String, String)>, StoreError>;

    /// Cancel the queued chunk tasks of `parent` and flag its running ones for their workers
    /// (also done by [`JobStore::request_cancel`] of the parent); returns how many it reached.
    async fn cancel_chunks(&self, parent: &str) -> Result<u64, StoreError>;

    /// Give this worker's `attempt` of a running job back to the queue, for another process's
    /// worker (a graceful stop on a shared store): `queued` again, without worker or lease, and
    /// the attempt not counted. False when the job is no longer that attempt.
    async fn release(&self, id: &str, attempt: u32) -> Result<bool, StoreError>;

    /// Wait until a job may have been queued by another process, or `timeout` passes. Stores
    /// that cannot tell (SQLite: only this process queues) just wait.
    async fn wait_for_queued(&self, timeout: std::time::Duration) {
        match self.queued_signal() {
            Some(signal) => {
                let _ = tokio::time::timeout(timeout, signal.notified()).await;
            }
            None => tokio::time::sleep(timeout).await,
        }
    }

    /// Notified whenever a job may have been queued by another process (PostgreSQL `LISTEN`);
    /// `None` for a store only this process writes.
    fn queued_signal(&self) -> Option<Arc<tokio::sync::Notify>> {
        None
    }
}

/// Cancel the queued chunk tasks of `parent` and flag its running ones; returns how many. The
/// chunks of `parent`'s rounds (`parent_id` `{parent}.{round}`, an uncertainty run's) are its too.
fn cancel_chunks_on(conn: &Connection, parent: &str) -> Result<u64, rusqlite::Error> {
    let queued = conn.execute(
        &format!(
            "UPDATE jobs SET status = 'cancelled', finished_at = {NOW}
             WHERE (parent_id = ?1 OR substr(parent_id, 1, length(?1) + 1) = ?1 || '.') AND status = 'queued'"
        ),
        params![parent],
    )?;
    let running = conn.execute(
        "UPDATE jobs SET cancel_requested = 1
         WHERE (parent_id = ?1 OR substr(parent_id, 1, length(?1) + 1) = ?1 || '.') AND status = 'running'",
        params![parent],
    )?;
    Ok((queued + running) as u64)
}

/// Run a synchronous SQLite call on tokio's blocking pool.
async fn blocking<T: Send + 'static>(
    store: &Store,
    call: impl FnOnce(&Store) -> Result<T, StoreError> + Send + 'static,
) -> Result<T, StoreError> {
    let store = store.clone();
    tokio::task::spawn_blocking(move || call(&store)).await.map_err(|e| StoreError::Blocking(e.to_string()))?
}

#[async_trait::async_trait]
impl JobStore for Store {
    fn location(&self) -> String {
        self.path().display().to_string()
    }

    async fn check_health(&self) -> Result<(), StoreError> {
        blocking(self, |s| s.check_health()).await
    }

    async fn insert_queued(
        &self,
        kind: JobKind,
        id: &str,
        name: Option<&str>,
        input_json: &str,
    ) -> Result<i64, StoreError> {
        let (id, name, input_json) = (id.to_string(), name.map(String::from), input_json.to_string());
        blocking(self, move |s| s.insert_queued(kind, &id, name.as_deref(), &input_json)).await
    }

    async fn mark_running(&self, id: &str) -> Result<bool, StoreError> {
        let id = id.to_string();
        blocking(self, move |s| s.mark_running(&id)).await
    }

    async fn save_progress(&self, id: &str, progress_json: &str) -> Result<bool, StoreError> {
        let (id, progress_json) = (id.to_string(), progress_json.to_string());
        blocking(self, move |s| s.save_progress(&id, &progress_json)).await
    }

    async fn finish(&self, id: &str, finish: &Finish<'_>) -> Result<bool, StoreError> {
        let id = id.to_string();
        let owned = OwnedFinish::from(finish);
        blocking(self, move |s| s.finish(&id, &owned.as_finish())).await
    }

    async fn interrupt_unfinished(&self, detail: &str) -> Result<usize, StoreError> {
        let detail = detail.to_string();
        blocking(self, move |s| s.interrupt_unfinished(&detail)).await
    }

    async fn get(&self, kind: JobKind, id: &str) -> Result<Option<JobRecord>, StoreError> {
        let id = id.to_string();
        blocking(self, move |s| s.get(kind, &id)).await
    }

    async fn list(
        &self,
        kind: JobKind,
        limit: usize,
        before: Option<i64>,
    ) -> Result<Vec<JobSummaryRecord>, StoreError> {
        blocking(self, move |s| s.list(kind, limit, before)).await
    }

    async fn count_by_status(&self, kind: JobKind) -> Result<Vec<(JobStatus, u64)>, StoreError> {
        blocking(self, move |s| s.count_by_status(kind)).await
    }

    fn worker(&self) -> &str {
        Store::worker(self)
    }

    fn shared(&self) -> bool {
        false
    }

    async fn claim(&self) -> Result<Option<Claim>, StoreError> {
        blocking(self, |s| s.claim()).await
    }

    async fn renew(&self, id: &str, attempt: u32) -> Result<Renewal, StoreError> {
        let id = id.to_string();
        blocking(self, move |s| s.renew(&id, attempt)).await
    }

    async fn save_progress_of(&self, id: &str, attempt: u32, progress_json: &str) -> Result<bool, StoreError> {
        let (id, progress_json) = (id.to_string(), progress_json.to_string());
        blocking(self, move |s| s.save_progress_of(&id, attempt, &progress_json)).await
    }

    async fn finish_of(&self, id: &str, attempt: u32, finish: &Finish<'_>) -> Result<bool, StoreError> {
        let id = id.to_string();
        let owned = OwnedFinish::from(finish);
        blocking(self, move |s| s.finish_of(&id, attempt, &owned.as_finish())).await
    }

    async fn end_queued(&self, id: &str, status: JobStatus, detail: Option<&str>) -> Result<bool, StoreError> {
        let (id, detail) = (id.to_string(), detail.map(String::from));
        blocking(self, move |s| s.end_queued(&id, status, detail.as_deref())).await
    }

    async fn request_cancel(&self, kind: JobKind, id: &str) -> Result<CancelRequest, StoreError> {
        let id = id.to_string();
        blocking(self, move |s| s.request_cancel(kind, &id)).await
    }

    async fn queue_depth(&self) -> Result<u64, StoreError> {
        blocking(self, |s| s.queue_depth()).await
    }

    async fn insert_chunks(&self, kind: JobKind, parent: &str, chunks: &[(String, String)]) -> Result<u64, StoreError> {
        let (parent, chunks) = (parent.to_string(), chunks.to_vec());
        blocking(self, move |s| s.insert_chunks(kind, &parent, &chunks)).await
    }

    async fn claim_chunk_of(&self, parent: &str) -> Result<Option<Claim>, StoreError> {
        let parent = parent.to_string();
        blocking(self, move |s| s.claim_chunk_of(&parent)).await
    }

    async fn chunks_of(&self, parent: &str) -> Result<Vec<ChunkRecord>, StoreError> {
        let parent = parent.to_string();
        blocking(self, move |s| s.chunks_of(&parent)).await
    }

    async fn chunk_results(&self, parent: &str) -> Result<Vec<(String, String)>, StoreError> {
        let parent = parent.to_string();
        blocking(self, move |s| s.chunk_results(&parent)).await
    }

    async fn cancel_chunks(&self, parent: &str) -> Result<u64, StoreError> {
        let parent = parent.to_string();
        blocking(self, move |s| s.cancel_chunks(&parent)).await
    }

    async fn release(&self, id: &str, attempt: u32) -> Result<bool, StoreError> {
        let id = id.to_string();
        blocking(self, move |s| s.release(&id, attempt)).await
    }
}

/// A [`Finish`] that owns its text, to cross onto another thread.
struct OwnedFinish {
    status: JobStatus,
    result_json: Option<String>,
    result_csv: Option<String>,
    result_svg: Option<String>,
    error_percent: Option<f64>,
    progress_json: Option<String>,
    detail: Option<String>,
}

impl From<&Finish<'_>> for OwnedFinish {
    fn from(f: &Finish<'_>) -> Self {
        Self {
            status: f.status,
            result_json: f.result_json.map(String::from),
            result_csv: f.result_csv.map(String::from),
            result_svg: f.result_svg.map(String::from),
            error_percent: f.error_percent,
            progress_json: f.progress_json.map(String::from),
            detail: f.detail.map(String::from),
        }
    }
}

impl OwnedFinish {
    fn as_finish(&self) -> Finish<'_> {
        Finish {
            status: self.status,
            result_json: self.result_json.as_deref(),
            result_csv: self.result_csv.as_deref(),
            result_svg: self.result_svg.as_deref(),
            error_percent: self.error_percent,
            progress_json: self.progress_json.as_deref(),
            detail: self.detail.as_deref(),
        }
    }
}

/// A database URL (`postgres://user:password@host:port/db`) whose `Debug` and `Display` never
/// show its password: both print [`redact_url`]'s form. The URL itself is [`DatabaseUrl::expose`].
#[derive(Clone, PartialEq, Eq)]
pub struct DatabaseUrl(String);

impl DatabaseUrl {
    /// Wrap a URL.
    pub fn new(url: impl Into<String>) -> Self {
        Self(url.into())
    }

    /// The URL with its password, for connecting only.
    pub fn expose(&self) -> &str {
        &self.0
    }
}

impl std::str::FromStr for DatabaseUrl {
    type Err = std::convert::Infallible;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(Self::new(s))
    }
}

impl std::fmt::Debug for DatabaseUrl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "DatabaseUrl({:?})", redact_url(&self.0))
    }
}

impl std::fmt::Display for DatabaseUrl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&redact_url(&self.0))
    }
}

/// `url` with every password replaced by `***`: the one in `scheme://user:password@host`, and
/// any `password=` parameter (in a URL's query or a `key=value` connection string).
pub fn redact_url(url: &str) -> String {
    let mut out = url.to_string();
    if let Some(scheme_end) = out.find("://") {
        let rest = scheme_end + 3;
        let authority_end = out[rest..].find(['/', '?', '#']).map_or(out.len(), |i| rest + i);
        if let Some(at) = out[rest..authority_end].rfind('@') {
            let at = rest + at;
            if let Some(colon) = out[rest..at].find(':') {
                out.replace_range(rest + colon + 1..at, "***");
            }
        }
    }
    let mut result = String::with_capacity(out.len());
    let mut rest = out.as_str();
    while let Some(i) = rest.to_ascii_lowercase().find("password=") {
        let value_start = i + "password=".len();
        result.push_str(&rest[..value_start]);
        result.push_str("***");
        let tail = &rest[value_start..];
        let value_end = tail.find(['&', ' ', '#']).unwrap_or(tail.len());
        rest = &tail[value_end..];
    }
    result.push_str(rest);
    result
}

/// A fresh id for this process as a job store worker: host name, pid and a random suffix
/// (`host-1234-5f0c2a9e`). Rows a process queues or runs carry it in PostgreSQL's `worker` column.
pub fn worker_id() -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "localhost".into());
    let suffix: String = uuid::Uuid::new_v4().simple().to_string().chars().take(8).collect();
    format!("{host}-{}-{suffix}", std::process::id())
}

fn parse_kind(id: &str, s: &str) -> Result<JobKind, StoreError> {
    [JobKind::Fit, JobKind::Study, JobKind::Uncertainty, JobKind::StudyChunk, JobKind::UncertaintyChunk]
        .into_iter()
        .find(|k| k.as_str() == s)
        .ok_or_else(|| StoreError::Corrupt { id: id.into(), what: format!("unknown kind {s:?}") })
}

fn parse_status(id: &str, s: &str) -> Result<JobStatus, StoreError> {
    JobStatus::parse(s).ok_or_else(|| StoreError::Corrupt { id: id.into(), what: format!("unknown status {s:?}") })
}

/// Schema migrations: entry i takes `user_version` i to i + 1. Each runs in its own transaction.
const MIGRATIONS: [&str; SCHEMA_VERSION as usize] = [
    "BEGIN;
     CREATE TABLE IF NOT EXISTS fits (
         seq           INTEGER PRIMARY KEY AUTOINCREMENT,
         id            TEXT NOT NULL UNIQUE,
         status        TEXT NOT NULL CHECK (status IN
                           ('queued', 'running', 'done', 'cancelled', 'failed', 'interrupted')),
         name          TEXT,
         case_json     TEXT NOT NULL,
         progress_json TEXT,
         report_json   TEXT,
         detail        TEXT,
         error_percent REAL,
         created_at    TEXT NOT NULL,
         started_at    TEXT,
         finished_at   TEXT
     );
     CREATE INDEX IF NOT EXISTS fits_status ON fits (status);
     PRAGMA user_version = 1;
     COMMIT;",
    // Studies join fits in one table, so they share the queue, the list cursor and the restart
    // rules; rows written before this version are fits.
    "BEGIN;
     ALTER TABLE fits RENAME TO jobs;
     ALTER TABLE jobs RENAME COLUMN case_json TO input_json;
     ALTER TABLE jobs RENAME COLUMN report_json TO result_json;
     ALTER TABLE jobs ADD COLUMN kind TEXT NOT NULL DEFAULT 'fit' CHECK (kind IN ('fit', 'study'));
     ALTER TABLE jobs ADD COLUMN result_csv TEXT;
     ALTER TABLE jobs ADD COLUMN result_svg TEXT;
     CREATE INDEX IF NOT EXISTS jobs_kind_seq ON jobs (kind, seq);
     PRAGMA user_version = 2;
     COMMIT;",
    // Uncertainty runs join the table: the `kind` check is widened by rebuilding it, every row
    // and sequence number kept.
    "BEGIN;
     CREATE TABLE jobs_v3 (
         seq           INTEGER PRIMARY KEY AUTOINCREMENT,
         id            TEXT NOT NULL UNIQUE,
         status        TEXT NOT NULL CHECK (status IN
                           ('queued', 'running', 'done', 'cancelled', 'failed', 'interrupted')),
         name          TEXT,
         input_json    TEXT NOT NULL,
         progress_json TEXT,
         result_json   TEXT,
         detail        TEXT,
         error_percent REAL,
         created_at    TEXT NOT NULL,
         started_at    TEXT,
         finished_at   TEXT,
         kind          TEXT NOT NULL DEFAULT 'fit' CHECK (kind IN ('fit', 'study', 'uncertainty')),
         result_csv    TEXT,
         result_svg    TEXT
     );
     INSERT INTO jobs_v3 (seq, id, status, name, input_json, progress_json, result_json, detail, error_percent,
                          created_at, started_at, finished_at, kind, result_csv, result_svg)
         SELECT seq, id, status, name, input_json, progress_json, result_json, detail, error_percent,
                created_at, started_at, finished_at, kind, result_csv, result_svg FROM jobs;
     DROP TABLE jobs;
     ALTER TABLE jobs_v3 RENAME TO jobs;
     CREATE INDEX IF NOT EXISTS jobs_status ON jobs (status);
     CREATE INDEX IF NOT EXISTS jobs_kind_seq ON jobs (kind, seq);
     PRAGMA user_version = 3;
     COMMIT;",
    // Jobs are claimed by workers: who ran it, how many starts, and a cancel asked of its worker.
    "BEGIN;
     ALTER TABLE jobs ADD COLUMN worker TEXT;
     ALTER TABLE jobs ADD COLUMN attempts INTEGER NOT NULL DEFAULT 0;
     ALTER TABLE jobs ADD COLUMN cancel_requested INTEGER NOT NULL DEFAULT 0;
     UPDATE jobs SET attempts = 1 WHERE started_at IS NOT NULL;
     PRAGMA user_version = 4;
     COMMIT;",
    // Sharded studies: chunk tasks are jobs of kind `study_chunk` under their study's id. The
    // `kind` check is widened by rebuilding the table, every row and sequence number kept.
    "BEGIN;
     CREATE TABLE jobs_v5 (
         seq              INTEGER PRIMARY KEY AUTOINCREMENT,
         id               TEXT NOT NULL UNIQUE,
         status           TEXT NOT NULL CHECK (status IN
                              ('queued', 'running', 'done', 'cancelled', 'failed', 'interrupted')),
         name             TEXT,
         input_json       TEXT NOT NULL,
         progress_json    TEXT,
         result_json      TEXT,
         detail           TEXT,
         error_percent    REAL,
         created_at       TEXT NOT NULL,
         started_at       TEXT,
         finished_at      TEXT,
         kind             TEXT NOT NULL DEFAULT 'fit'
                              CHECK (kind IN ('fit', 'study', 'uncertainty', 'study_chunk')),
         result_csv       TEXT,
         result_svg       TEXT,
         worker           TEXT,
         attempts         INTEGER NOT NULL DEFAULT 0,
         cancel_requested INTEGER NOT NULL DEFAULT 0,
         parent_id        TEXT
     );
     INSERT INTO jobs_v5 (seq, id, status, name, input_json, progress_json, result_json, detail, error_percent,
                          created_at, started_at, finished_at, kind, result_csv, result_svg, worker, attempts,
                          cancel_requested)
         SELECT seq, id, status, name, input_json, progress_json, result_json, detail, error_percent,
                created_at, started_at, finished_at, kind, result_csv, result_svg, worker, attempts,
                cancel_requested FROM jobs;
     DROP TABLE jobs;
     ALTER TABLE jobs_v5 RENAME TO jobs;
     CREATE INDEX IF NOT EXISTS jobs_status ON jobs (status);
     CREATE INDEX IF NOT EXISTS jobs_kind_seq ON jobs (kind, seq);
     CREATE INDEX IF NOT EXISTS jobs_parent ON jobs (parent_id) WHERE parent_id IS NOT NULL;
     PRAGMA user_version = 5;
     COMMIT;",
    // Sharded uncertainty runs: each round of each ensemble is a job of kind `uncertainty_chunk`.
    // The `kind` check is widened by rebuilding the table, every row and sequence number kept.
    "BEGIN;
     CREATE TABLE jobs_v6 (
         seq              INTEGER PRIMARY KEY AUTOINCREMENT,
         id               TEXT NOT NULL UNIQUE,
         status           TEXT NOT NULL CHECK (status IN
                              ('queued', 'running', 'done', 'cancelled', 'failed', 'interrupted')),
         name             TEXT,
         input_json       TEXT NOT NULL,
         progress_json    TEXT,
         result_json      TEXT,
         detail           TEXT,
         error_percent    REAL,
         created_at       TEXT NOT NULL,
         started_at       TEXT,
         finished_at      TEXT,
         kind             TEXT NOT NULL DEFAULT 'fit'
                              CHECK (kind IN ('fit', 'study', 'uncertainty', 'study_chunk',
                                           'uncertainty_chunk')),
         result_csv       TEXT,
         result_svg       TEXT,
         worker           TEXT,
         attempts         INTEGER NOT NULL DEFAULT 0,
         cancel_requested INTEGER NOT NULL DEFAULT 0,
         parent_id        TEXT
     );
     INSERT INTO jobs_v6 (seq, id, status, name, input_json, progress_json, result_json, detail, error_percent,
                          created_at, started_at, finished_at, kind, result_csv, result_svg, worker, attempts,
                          cancel_requested, parent_id)
         SELECT seq, id, status, name, input_json, progress_json, result_json, detail, error_percent,
                created_at, started_at, finished_at, kind, result_csv, result_svg, worker, attempts,
                cancel_requested, parent_id FROM jobs;
     DROP TABLE jobs;
     ALTER TABLE jobs_v6 RENAME TO jobs;
     CREATE INDEX IF NOT EXISTS jobs_status ON jobs (status);
     CREATE INDEX IF NOT EXISTS jobs_kind_seq ON jobs (kind, seq);
     CREATE INDEX IF NOT EXISTS jobs_parent ON jobs (parent_id) WHERE parent_id IS NOT NULL;
     PRAGMA user_version = 6;
     COMMIT;",
];

fn migrate(conn: &Connection) -> Result<(), StoreError> {
    let version: i64 = conn.pragma_query_value(None, "user_version", |r| r.get(0))?;
    if version > SCHEMA_VERSION {
        return Err(StoreError::NewerSchema { found: version });
    }
    for step in &MIGRATIONS[version as usize..] {
        conn.execute_batch(step)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An empty data dir of this process for the migration test `tag`.
    fn empty_data_dir(tag: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("crashfit-store-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn a_version_1_data_dir_opens_with_its_fits_intact() {
        let dir = empty_data_dir("v1");
        {
            // What crashfit wrote before studies were jobs: schema 1, one finished fit.
            let conn = Connection::open(dir.join(DATABASE_FILE)).unwrap();
            conn.execute_batch(MIGRATIONS[0]).unwrap();
            conn.execute(
                "INSERT INTO fits (id, status, name, case_json, report_json, error_percent, created_at, finished_at)
                 VALUES ('old', 'done', 'n', '{\"c\":1}', '{\"r\":2}', 1.5, 't0', 't1')",
                [],
            )
            .unwrap();
        }
        let (store, interrupted) = Store::open(&dir).unwrap();
        assert_eq!(interrupted, 0);
        let fit = store.get(JobKind::Fit, "old").unwrap().expect("the old fit is kept");
        assert_eq!((fit.status, fit.input_json.as_str()), (JobStatus::Done, r#"{"c":1}"#));
        assert_eq!(fit.result_json.as_deref(), Some(r#"{"r":2}"#));
        assert_eq!(fit.error_percent, Some(1.5));
        assert!(store.get(JobKind::Study, "old").unwrap().is_none(), "a fit is not a study");
        assert_eq!(store.list(JobKind::Fit, 10, None).unwrap().len(), 1);
        drop(store);
        // Opening again leaves the migrated schema alone.
        let (store, _) = Store::open(&dir).unwrap();
        assert!(store.get(JobKind::Fit, "old").unwrap().is_some());
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_version_2_data_dir_keeps_its_jobs_and_sequence_and_takes_uncertainty_runs() {
        let dir = empty_data_dir("v2");
        {
            // What crashfit wrote before uncertainty runs were jobs: schema 2, a fit and a study.
            let conn = Connection::open(dir.join(DATABASE_FILE)).unwrap();
            conn.execute_batch(MIGRATIONS[0]).unwrap();
            conn.execute_batch(MIGRATIONS[1]).unwrap();
            conn.execute(
                "INSERT INTO jobs (kind, id, status, input_json, result_csv, created_at)
                 VALUES ('fit', 'f', 'done', '{}', NULL, 't0'), ('study', 's', 'done', '{}', 'a,b', 't1')",
                [],
            )
            .unwrap();
            let refused = conn.execute(
                "INSERT INTO jobs (kind, id, status, input_json, created_at) VALUES ('uncertainty', 'u', 'queued', '{}', 't')",
                [],
            );
            assert!(refused.is_err(), "schema 2 refuses the new kind");
        }
        let (store, _) = Store::open(&dir).unwrap();
        assert_eq!(store.get(JobKind::Study, "s").unwrap().unwrap().result_csv.as_deref(), Some("a,b"));
        assert!(store.get(JobKind::Fit, "f").unwrap().is_some());
        let seq = store.insert_queued(JobKind::Uncertainty, "u", None, "{}").unwrap();
        assert_eq!(seq, 3, "sequence numbers continue after the kept rows");
        assert!(store.get(JobKind::Fit, "u").unwrap().is_none(), "an uncertainty run is not a fit");
        assert_eq!(store.list(JobKind::Uncertainty, 10, None).unwrap().len(), 1);
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_version_5_data_dir_keeps_its_chunks_and_takes_uncertainty_rounds() {
        let dir = empty_data_dir("v5");
        {
            // What crashfit wrote before uncertainty runs were sharded: schema 5, a study's chunk.
            let conn = Connection::open(dir.join(DATABASE_FILE)).unwrap();
            for step in &MIGRATIONS[..5] {
                conn.execute_batch(step).unwrap();
            }
            conn.execute(
                "INSERT INTO jobs (kind, id, status, input_json, created_at, parent_id)
                 VALUES ('study_chunk', 's.0', 'done', '{}', 't0', 's')",
                [],
            )
            .unwrap();
        }
        let (store, _) = Store::open(&dir).unwrap();
        assert_eq!(store.chunks_of("s").unwrap().len(), 1, "the study's chunk keeps its parent");
        store.insert_queued(JobKind::Uncertainty, "u", None, "{}").unwrap();
        let rounds = [("u.0.0".to_string(), "{}".to_string()), ("u.0.1".to_string(), "{}".to_string())];
        assert_eq!(store.insert_chunks(JobKind::UncertaintyChunk, "u.0", &rounds).unwrap(), 2);
        assert_eq!(store.insert_chunks(JobKind::UncertaintyChunk, "u.1", &rounds[..1]).unwrap(), 0, "ids are unique");
        assert_eq!(store.chunks_of("u.0").unwrap().len(), 2);
        // A cancel of the run reaches the chunks of its rounds, and no one else's.
        store.insert_queued(JobKind::Uncertainty, "u2", None, "{}").unwrap();
        store.insert_chunks(JobKind::UncertaintyChunk, "u2.0", &[("u2.0.0".into(), "{}".into())]).unwrap();
        assert_eq!(store.request_cancel(JobKind::Uncertainty, "u").unwrap(), CancelRequest::Cancelled);
        assert!(store.chunks_of("u.0").unwrap().iter().all(|c| c.status == JobStatus::Cancelled));
        assert_eq!(store.chunks_of("u2.0").unwrap()[0].status, JobStatus::Queued);
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_version_4_data_dir_keeps_its_jobs_and_takes_chunk_tasks() {
        let dir = empty_data_dir("v4");
        {
            // What crashfit wrote before studies were sharded: schema 4, a running study.
            let conn = Connection::open(dir.join(DATABASE_FILE)).unwrap();
            for step in &MIGRATIONS[..4] {
                conn.execute_batch(step).unwrap();
            }
            conn.execute(
                "INSERT INTO jobs (kind, id, status, input_json, created_at, worker, attempts)
                 VALUES ('study', 's', 'done', '{}', 't0', 'w', 2)",
                [],
            )
            .unwrap();
        }
        let (store, _) = Store::open(&dir).unwrap();
        let s = store.get(JobKind::Study, "s").unwrap().unwrap();
        assert_eq!((s.seq, s.status, s.worker.as_deref(), s.attempts), (1, JobStatus::Done, Some("w"), 2));
        assert_eq!(store.insert_chunks(JobKind::StudyChunk, "s", &[("s.0".into(), "{}".into())]).unwrap(), 1);
        assert_eq!(store.chunks_of("s").unwrap().len(), 1);
        assert!(store.chunks_of("other").unwrap().is_empty());
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_version_3_data_dir_gains_the_claim_columns_and_its_jobs_are_claimed_in_order() {
        let dir = empty_data_dir("v3");
        {
            // What crashfit wrote before workers claimed jobs: schema 3, a finished fit.
            let conn = Connection::open(dir.join(DATABASE_FILE)).unwrap();
            for step in &MIGRATIONS[..3] {
                conn.execute_batch(step).unwrap();
            }
            conn.execute(
                "INSERT INTO jobs (kind, id, status, input_json, created_at, started_at, finished_at)
                 VALUES ('fit', 'old', 'done', '{}', 't0', 't1', 't2')",
                [],
            )
            .unwrap();
        }
        let (store, _) = Store::open(&dir).unwrap();
        let old = store.get(JobKind::Fit, "old").unwrap().unwrap();
        assert_eq!((old.worker, old.attempts), (None, 1), "a job that started once has one attempt");
        store.insert_queued(JobKind::Study, "a", None, "{\"a\":1}").unwrap();
        store.insert_queued(JobKind::Fit, "b", None, "{}").unwrap();
        let first = store.claim().unwrap().expect("a queued job is claimed");
        assert_eq!((first.id.as_str(), first.kind, first.attempt), ("a", JobKind::Study, 1));
        assert_eq!(first.input_json, "{\"a\":1}");
        assert_eq!(store.claim().unwrap().map(|c| c.id), Some("b".to_string()), "oldest first");
        assert_eq!(store.claim().unwrap(), None, "nothing left to claim");
        let a = store.get(JobKind::Study, "a").unwrap().unwrap();
        assert_eq!((a.status, a.worker.as_deref(), a.attempts), (JobStatus::Running, Some(store.worker()), 1));
        // A stale attempt cannot write; the current one can, once.
        let done = Finish::without_result(JobStatus::Done, None);
        assert!(!store.finish_of("a", 2, &done).unwrap());
        assert_eq!(store.renew("a", 1).unwrap(), Renewal::Held { cancel_requested: false });
        assert_eq!(store.request_cancel(JobKind::Study, "a").unwrap(), CancelRequest::Requested);
        assert_eq!(store.renew("a", 1).unwrap(), Renewal::Held { cancel_requested: true });
        assert!(store.finish_of("a", 1, &done).unwrap());
        assert!(!store.finish_of("a", 1, &done).unwrap(), "finished once");
        assert_eq!(store.renew("a", 1).unwrap(), Renewal::Lost);
        assert_eq!(store.request_cancel(JobKind::Study, "a").unwrap(), CancelRequest::Finished(JobStatus::Done));
        assert_eq!(store.request_cancel(JobKind::Fit, "a").unwrap(), CancelRequest::Unknown);
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
