-- The first PostgreSQL schema: the same records as sled layout 4
-- (migrations/sled/0004-run-records.md), as tables.

-- A domain: its definition and the figures the store keeps. `id` is new
-- for every creation, so a domain deleted and created again shares nothing.
CREATE TABLE domains (
    id            bigint GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    name          text NOT NULL UNIQUE,
    actions       text[] NOT NULL,
    key_kind      smallint NOT NULL,  -- 0 state, 1 observation
    feature_names text[] NOT NULL,
    pseudocount   double precision NOT NULL,
    key_scheme    text NOT NULL,
    description   text NOT NULL,
    version       bigint NOT NULL,
    policy_count  bigint NOT NULL,
    key_count     bigint NOT NULL
);

-- Every policy ever submitted; its seq is the domain version it made. The
-- contributions are sled's `B` record (weight, then per key its tied-best
-- actions with multiplicities), NULL once retracted.
CREATE TABLE policies (
    domain_id       bigint NOT NULL REFERENCES domains (id) ON DELETE CASCADE,
    seq             bigint NOT NULL,
    policy_id       text NOT NULL,
    weight          double precision NOT NULL,
    label           text NOT NULL,
    fingerprint     bytea NOT NULL,
    entry_count     bigint NOT NULL,
    submitted_at_ms bigint NOT NULL,
    retracted       boolean NOT NULL,
    contributions   bytea,
    PRIMARY KEY (domain_id, seq),
    UNIQUE (domain_id, policy_id)
);

-- The evidence at each key holding any: counts without the pseudocount, one
-- per action, folded from the policies' contributions in seq order. The key
-- is sled's key encoding (length byte, then each value big-endian with the
-- sign bit flipped).
CREATE TABLE evidence (
    domain_id bigint NOT NULL REFERENCES domains (id) ON DELETE CASCADE,
    key       bytea NOT NULL,
    counts    double precision[] NOT NULL,
    PRIMARY KEY (domain_id, key)
);

-- Learning runs' records, the JSON sled keeps under tag `R`, verbatim.
CREATE TABLE runs (
    id     text PRIMARY KEY,
    record json NOT NULL
);
