-- Any process's worker claims queued jobs (`FOR UPDATE SKIP LOCKED`, oldest `seq` first), and a
-- `DELETE` from any process reaches the worker running a job through `cancel_requested`, which
-- that worker reads each time it renews the job's lease.
ALTER TABLE jobs ADD COLUMN cancel_requested BOOLEAN NOT NULL DEFAULT false;
CREATE INDEX jobs_queued_seq ON jobs (seq) WHERE status = 'queued';

-- Every job that becomes queued (a new one, or one re-queued after its lease expired) wakes the
-- claim loops of the processes listening on `crashfit_queued`.
CREATE FUNCTION crashfit_notify_queued() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    PERFORM pg_notify('crashfit_queued', NEW.kind);
    RETURN NULL;
END
$$;
CREATE TRIGGER jobs_notify_queued AFTER INSERT OR UPDATE OF status ON jobs
    FOR EACH ROW WHEN (NEW.status = 'queued') EXECUTE FUNCTION crashfit_notify_queued();
