//! The embedded job store: one SQLite database (rusqlite, bundled) in the service's data
//! directory, holding every submitted fit — its case, status, last progress snapshot, final report
//! and timestamps.
//!
//! The database runs in WAL mode with `synchronous = NORMAL`: a committed transaction survives the
//! process being killed (`kill -9`); only a power loss can drop the last few. Every status change
//! is a guarded `UPDATE … WHERE status IN (…)`, so a worker that outlives its store's view of the
//! world (a fit already marked `interrupted` by a newer process) cannot overwrite it.
//!
//! Methods are synchronous and short; async callers run them on the blocking pool.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use rusqlite::{params, Connection, OptionalExtension};
use serde::{Deserialize, Serialize};

/// File name of the database inside the data directory.
pub const DATABASE_FILE: &str = "crashfit.sqlite3";

/// Schema version written to `PRAGMA user_version`.
const SCHEMA_VERSION: i64 = 1;

/// The lifecycle of a fit.
///
/// `queued → running → done | cancelled | failed | interrupted`; a queued fit can also go straight
/// to `cancelled` or `interrupted`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum FitStatus {
    /// Accepted, waiting for a worker.
    Queued,
    /// A worker is running the search.
    Running,
    /// Finished by its own limits (converged, time or evaluation limit); the report is final.
    Done,
    /// Cancelled by `DELETE`; the report holds the best result found before the cancel.
    Cancelled,
    /// The fit could not finish (e.g. its best case failed to simulate); `detail` says why.
    Failed,
    /// The server stopped while the fit was queued or running. After a graceful shutdown the
    /// report holds the best result so far; after a crash only the last persisted progress
    /// remains. The submitted case is kept: resubmit it to run the fit again.
    Interrupted,
}

impl FitStatus {
    /// Every status, in lifecycle order.
    pub const ALL: [FitStatus; 6] = [
        FitStatus::Queued,
        FitStatus::Running,
        FitStatus::Done,
        FitStatus::Cancelled,
        FitStatus::Failed,
        FitStatus::Interrupted,
    ];

    /// The stored and serialised name.
    pub fn as_str(self) -> &'static str {
        match self {
            FitStatus::Queued => "queued",
            FitStatus::Running => "running",
            FitStatus::Done => "done",
            FitStatus::Cancelled => "cancelled",
            FitStatus::Failed => "failed",
            FitStatus::Interrupted => "interrupted",
        }
    }

    /// True once nothing will change the fit any more.
    pub fn is_terminal(self) -> bool {
        !matches!(self, FitStatus::Queued | FitStatus::Running)
    }

    fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|st| st.as_str() == s)
    }
}

impl std::fmt::Display for FitStatus {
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
    /// The database was written by a newer crashfit.
    #[error("the database has schema version {found}; this crashfit understands up to {SCHEMA_VERSION}")]
    NewerSchema {
        /// The version found.
        found: i64,
    },
    /// A stored row holds a value this version cannot read.
    #[error("corrupt row {id}: {what}")]
    Corrupt {
        /// The fit id.
        id: String,
        /// What is wrong.
        what: String,
    },
}

/// A stored fit, everything included.
#[derive(Clone, Debug, PartialEq)]
pub struct FitRecord {
    /// Insertion order, strictly increasing; the list cursor.
    pub seq: i64,
    /// Public id.
    pub id: String,
    /// Current status.
    pub status: FitStatus,
    /// The case's `name`, if any.
    pub name: Option<String>,
    /// The case exactly as submitted (JSON text).
    pub case_json: String,
    /// The last persisted progress snapshot (JSON), if the fit ever reported.
    pub progress_json: Option<String>,
    /// The `crashfit.fit/1` report (JSON), once there is one.
    pub report_json: Option<String>,
    /// Why the fit failed or was interrupted.
    pub detail: Option<String>,
    /// Best error of the report, percent.
    pub error_percent: Option<f64>,
    /// RFC 3339 UTC time of submission.
    pub created_at: String,
    /// RFC 3339 UTC time a worker started it.
    pub started_at: Option<String>,
    /// RFC 3339 UTC time it reached a terminal status.
    pub finished_at: Option<String>,
}

/// A stored fit without its (possibly large) case, progress and report.
#[derive(Clone, Debug, PartialEq)]
pub struct FitSummaryRecord {
    /// Insertion order; the list cursor.
    pub seq: i64,
    /// Public id.
    pub id: String,
    /// Current status.
    pub status: FitStatus,
    /// The case's `name`, if any.
    pub name: Option<String>,
    /// Best error of the report, percent.
    pub error_percent: Option<f64>,
    /// RFC 3339 UTC time of submission.
    pub created_at: String,
    /// RFC 3339 UTC time it reached a terminal status.
    pub finished_at: Option<String>,
}

/// The terminal write of a fit.
#[derive(Clone, Copy, Debug)]
pub struct Finish<'a> {
    /// The terminal status.
    pub status: FitStatus,
    /// The report JSON, when the search produced one.
    pub report_json: Option<&'a str>,
    /// The report's best error, percent.
    pub error_percent: Option<f64>,
    /// The last progress snapshot JSON (kept when `None`).
    pub progress_json: Option<&'a str>,
    /// Why it failed or was interrupted.
    pub detail: Option<&'a str>,
}

const NOW: &str = "strftime('%Y-%m-%dT%H:%M:%fZ', 'now')";

/// The job store. Cheap to share behind an `Arc`; one connection, serialised by a mutex (writes
/// are small and rare next to a fit's run time).
#[derive(Debug)]
pub struct Store {
    conn: Mutex<Connection>,
    path: PathBuf,
}

impl Store {
    /// Open (creating if needed) the store in `data_dir` and mark every fit that was queued or
    /// running as `interrupted`: the process that owned it is gone. Returns the store and how many
    /// fits were marked.
    pub fn open(data_dir: &Path) -> Result<(Self, usize), StoreError> {
        std::fs::create_dir_all(data_dir)
            .map_err(|source| StoreError::DataDir { path: data_dir.to_path_buf(), source })?;
        let path = data_dir.join(DATABASE_FILE);
        let conn = Connection::open(&path)?;
        conn.busy_timeout(std::time::Duration::from_secs(5))?;
        // WAL: readers never block the writer; NORMAL: durable against process crashes.
        conn.pragma_update(None, "journal_mode", "WAL")?;
        conn.pragma_update(None, "synchronous", "NORMAL")?;
        migrate(&conn)?;
        let store = Self { conn: Mutex::new(conn), path };
        let interrupted = store.interrupt_unfinished(
            "the server stopped before this fit finished (it is not re-run automatically: resubmit its case)",
        )?;
        Ok((store, interrupted))
    }

    /// The database file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn conn(&self) -> std::sync::MutexGuard<'_, Connection> {
        // A panic while holding the lock leaves SQLite consistent (transactions roll back), so a
        // poisoned mutex is still safe to use.
        self.conn.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Record a new queued fit.
    pub fn insert_queued(&self, id: &str, name: Option<&str>, case_json: &str) -> Result<i64, StoreError> {
        let conn = self.conn();
        conn.execute(
            &format!("INSERT INTO fits (id, status, name, case_json, created_at) VALUES (?1, 'queued', ?2, ?3, {NOW})"),
            params![id, name, case_json],
        )?;
        Ok(conn.last_insert_rowid())
    }

    /// `queued → running`; false when the fit was no longer queued.
    pub fn mark_running(&self, id: &str) -> Result<bool, StoreError> {
        let n = self.conn().execute(
            &format!("UPDATE fits SET status = 'running', started_at = {NOW} WHERE id = ?1 AND status = 'queued'"),
            params![id],
        )?;
        Ok(n == 1)
    }

    /// Persist the latest progress of a running fit; false when it is no longer running.
    pub fn save_progress(&self, id: &str, progress_json: &str) -> Result<bool, StoreError> {
        let n = self.conn().execute(
            "UPDATE fits SET progress_json = ?2 WHERE id = ?1 AND status = 'running'",
            params![id, progress_json],
        )?;
        Ok(n == 1)
    }

    /// Move a queued or running fit to its terminal status; false when it had already left those
    /// (finished, or interrupted by a newer process on the same directory).
    pub fn finish(&self, id: &str, finish: &Finish<'_>) -> Result<bool, StoreError> {
        debug_assert!(finish.status.is_terminal());
        let n = self.conn().execute(
            &format!(
                "UPDATE fits SET status = ?2, report_json = ?3, error_percent = ?4,
                     progress_json = COALESCE(?5, progress_json), detail = ?6, finished_at = {NOW}
                 WHERE id = ?1 AND status IN ('queued', 'running')"
            ),
            params![
                id,
                finish.status.as_str(),
                finish.report_json,
                finish.error_percent,
                finish.progress_json,
                finish.detail
            ],
        )?;
        Ok(n == 1)
    }

    /// Mark every queued or running fit `interrupted` with `detail`; returns how many.
    pub fn interrupt_unfinished(&self, detail: &str) -> Result<usize, StoreError> {
        Ok(self.conn().execute(
            &format!(
                "UPDATE fits SET status = 'interrupted', detail = ?1, finished_at = {NOW}
                 WHERE status IN ('queued', 'running')"
            ),
            params![detail],
        )?)
    }

    /// One fit, or `None` for an unknown id.
    pub fn get(&self, id: &str) -> Result<Option<FitRecord>, StoreError> {
        let conn = self.conn();
        let row = conn
            .query_row(
                "SELECT seq, id, status, name, case_json, progress_json, report_json, detail, error_percent,
                        created_at, started_at, finished_at
                 FROM fits WHERE id = ?1",
                params![id],
                |r| {
                    Ok((
                        r.get::<_, String>(2)?,
                        FitRecord {
                            seq: r.get(0)?,
                            id: r.get(1)?,
                            status: FitStatus::Queued,
                            name: r.get(3)?,
                            case_json: r.get(4)?,
                            progress_json: r.get(5)?,
                            report_json: r.get(6)?,
                            detail: r.get(7)?,
                            error_percent: r.get(8)?,
                            created_at: r.get(9)?,
                            started_at: r.get(10)?,
                            finished_at: r.get(11)?,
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

    /// Up to `limit` fits, newest first, strictly older than the `before` cursor when given.
    pub fn list(&self, limit: usize, before: Option<i64>) -> Result<Vec<FitSummaryRecord>, StoreError> {
        let conn = self.conn();
        let mut stmt = conn.prepare_cached(
            "SELECT seq, id, status, name, error_percent, created_at, finished_at FROM fits
             WHERE seq < ?1 ORDER BY seq DESC LIMIT ?2",
        )?;
        let rows = stmt.query_map(params![before.unwrap_or(i64::MAX), limit as i64], |r| {
            Ok((
                r.get::<_, String>(2)?,
                FitSummaryRecord {
                    seq: r.get(0)?,
                    id: r.get(1)?,
                    status: FitStatus::Queued,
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

    /// How many fits are in each status (statuses with none are omitted).
    pub fn count_by_status(&self) -> Result<Vec<(FitStatus, u64)>, StoreError> {
        let conn = self.conn();
        let mut stmt = conn.prepare_cached("SELECT status, COUNT(*) FROM fits GROUP BY status")?;
        let rows = stmt.query_map([], |r| Ok((r.get::<_, String>(0)?, r.get::<_, i64>(1)?)))?;
        rows.map(|row| {
            let (status, n) = row?;
            Ok((parse_status("(count)", &status)?, n as u64))
        })
        .collect()
    }
}

fn parse_status(id: &str, s: &str) -> Result<FitStatus, StoreError> {
    FitStatus::parse(s).ok_or_else(|| StoreError::Corrupt { id: id.into(), what: format!("unknown status {s:?}") })
}

fn migrate(conn: &Connection) -> Result<(), StoreError> {
    let version: i64 = conn.pragma_query_value(None, "user_version", |r| r.get(0))?;
    if version > SCHEMA_VERSION {
        return Err(StoreError::NewerSchema { found: version });
    }
    if version < 1 {
        conn.execute_batch(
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
        )?;
    }
    Ok(())
}
