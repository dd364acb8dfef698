-- The learning runs' queue, shared by every replica
-- (src/service/store/postgres/runs.rs). The record stays the JSON of sled's
-- `R` records; these columns are what replicas claim, lease and cancel by.
ALTER TABLE runs
    ADD COLUMN seq              bigint GENERATED ALWAYS AS IDENTITY,  -- creation order
    ADD COLUMN state            text,                                 -- the record's, lower case
    ADD COLUMN request_id       text,                                 -- NULL when none was given
    ADD COLUMN holder           text,                                 -- replica executing (or that executed) it
    ADD COLUMN lease_until      timestamptz,                          -- by the database's clock
    ADD COLUMN cancel_requested boolean NOT NULL DEFAULT false,
    ADD COLUMN inputs           bytea;                                -- what it was admitted with

-- Runs an earlier release left unfinished have no holder and no inputs:
-- they are recorded running under an expired lease, so that the first
-- replica to look records them interrupted.
UPDATE runs SET
    state = CASE WHEN record->>'state' IN ('Queued', 'Running') THEN 'running'
                 ELSE lower(record->>'state') END,
    lease_until = CASE WHEN record->>'state' IN ('Queued', 'Running') THEN now() END,
    request_id = NULLIF(record->>'request_id', '');

ALTER TABLE runs ALTER COLUMN state SET NOT NULL;
CREATE UNIQUE INDEX runs_request_id ON runs (request_id);
CREATE INDEX runs_state_seq ON runs (state, seq);
