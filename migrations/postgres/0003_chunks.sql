-- Sharded studies: a study's runs are cut into chunk tasks, jobs of kind `study_chunk` whose
-- `parent_id` is the study's id, claimed by any worker like every other job.
ALTER TABLE jobs DROP CONSTRAINT jobs_kind_check;
ALTER TABLE jobs ADD CONSTRAINT jobs_kind_check CHECK (kind IN ('fit', 'study', 'uncertainty', 'study_chunk'));
ALTER TABLE jobs ADD COLUMN parent_id TEXT;
CREATE INDEX jobs_parent ON jobs (parent_id, seq) WHERE parent_id IS NOT NULL;
