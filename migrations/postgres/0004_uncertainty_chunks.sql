-- Sharded uncertainty runs: each round of each independent ensemble is a chunk task, a job of
-- kind `uncertainty_chunk` whose `parent_id` is `{run}.{round}`.
ALTER TABLE jobs DROP CONSTRAINT jobs_kind_check;
ALTER TABLE jobs ADD CONSTRAINT jobs_kind_check
    CHECK (kind IN ('fit', 'study', 'uncertainty', 'study_chunk', 'uncertainty_chunk'));
