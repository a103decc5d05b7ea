-- crashfit's job store on PostgreSQL: the columns of the SQLite store's `jobs` table (schema 3),
-- timestamps as timestamptz, plus what several crashfit processes sharing one database need:
-- `worker` (the id of the process that queued or runs the job), `attempts` (how many times a
-- worker has started it) and `lease_expires_at` (renewed by that worker while the job is
-- unfinished; once it has passed, the job's process is taken to be gone).
CREATE TABLE jobs (
    seq              BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    id               TEXT NOT NULL UNIQUE,
    kind             TEXT NOT NULL CHECK (kind IN ('fit', 'study', 'uncertainty')),
    status           TEXT NOT NULL CHECK (status IN
                         ('queued', 'running', 'done', 'cancelled', 'failed', 'interrupted')),
    name             TEXT,
    input_json       TEXT NOT NULL,
    progress_json    TEXT,
    result_json      TEXT,
    result_csv       TEXT,
    result_svg       TEXT,
    detail           TEXT,
    error_percent    DOUBLE PRECISION,
    created_at       TIMESTAMPTZ NOT NULL DEFAULT now(),
    started_at       TIMESTAMPTZ,
    finished_at      TIMESTAMPTZ,
    worker           TEXT,
    attempts         INTEGER NOT NULL DEFAULT 0,
    lease_expires_at TIMESTAMPTZ
);
CREATE INDEX jobs_kind_seq ON jobs (kind, seq);
-- Recovery and lease renewal look only at unfinished rows.
CREATE INDEX jobs_unfinished ON jobs (status, lease_expires_at) WHERE status IN ('queued', 'running');

-- The readiness check's write, one row per worker so that instances never read each other's.
CREATE TABLE store_health (
    worker     TEXT PRIMARY KEY,
    token      TEXT NOT NULL,
    checked_at TIMESTAMPTZ NOT NULL
);
