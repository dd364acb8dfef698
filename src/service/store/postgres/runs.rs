//! [`RunStore`] on PostgreSQL: the runs' queue is the `runs` table
//! (`migrations/postgres/0002_run_queue.sql`), shared by every replica.
//!
//! The record stays the JSON sled keeps; beside it, the columns the queue
//! works on: `state` (the record's, kept equal by every write), `seq`
//! (creation order: the queue is FIFO by it), `request_id` (unique, so that
//! the same StartRun arriving at two replicas at once makes one run),
//! `holder` and `lease_until` (the replica executing the run and until
//! when, by the database's clock so that replicas' clocks do not matter),
//! `cancel_requested` and `inputs` (what the run was admitted with).
//!
//! A claim takes the oldest queued rows with `FOR UPDATE SKIP LOCKED`, so
//! replicas claiming at once take different runs and never wait on each
//! other; a write of a run's record succeeds only while its holder still
//! holds it. No LISTEN/NOTIFY and no advisory locks: replicas poll.

use std::time::Duration;

use sqlx::postgres::PgRow;
use sqlx::{PgPool, Row};

use super::{PgStore, corrupt};
use crate::service::model::{RunRecord, RunState};
use crate::service::store::runs::{decode_inputs, encode_inputs};
use crate::service::store::sled_store::codec;
use crate::service::store::{Claimed, Enqueued, Renewal, RunInputs, RunStore, StoreError};

/// A run's record with its place in the queue (0 unless queued).
const RECORD: &str = "SELECT r.record::text AS record, CASE WHEN r.state = 'queued' THEN \
     (SELECT count(*) FROM runs q WHERE q.state = 'queued' AND q.seq <= r.seq) ELSE 0 END AS place \
     FROM runs r";

fn json(record: &RunRecord) -> Result<String, StoreError> {
    String::from_utf8(codec::encode_run(record)?).map_err(|e| corrupt("run record", e))
}

fn placed(row: &PgRow) -> Result<RunRecord, StoreError> {
    let mut record = codec::decode_run(row.try_get::<String, _>("record")?.as_bytes())?;
    record.queue_position = u32::try_from(row.try_get::<i64, _>("place")?).unwrap_or(u32::MAX);
    Ok(record)
}

/// A lease's length as bound into `now() + $n * interval '1 second'`.
fn seconds(lease: Duration) -> f64 {
    lease.as_secs_f64()
}

/// Ends a run that will not run (any more) in `state`.
fn end(record: &mut RunRecord, state: RunState) {
    record.state = state;
    record.queue_position = 0;
    record.finished_ms = Some(codec::now_ms());
}

/// Writes a record and its state, unconditionally (the caller locked it).
async fn write(conn: &mut sqlx::PgConnection, record: &RunRecord) -> Result<(), StoreError> {
    sqlx::query("UPDATE runs SET record = $2::json, state = $3 WHERE id = $1")
        .bind(&record.id)
        .bind(json(record)?)
        .bind(record.state.as_str())
        .execute(conn)
        .await?;
    Ok(())
}

async fn enqueue(pool: PgPool, record: RunRecord, inputs: Vec<u8>) -> Result<Enqueued, StoreError> {
    let request_id = Some(record.request_id.clone()).filter(|r| !r.is_empty());
    let inserted = sqlx::query(
        "INSERT INTO runs (id, record, state, request_id, inputs) \
         VALUES ($1, $2::json, 'queued', $3, $4) ON CONFLICT (request_id) DO NOTHING",
    )
    .bind(&record.id)
    .bind(json(&record)?)
    .bind(&request_id)
    .bind(inputs)
    .execute(&pool)
    .await?;
    if inserted.rows_affected() == 1 {
        return Ok(Enqueued::New);
    }
    // The conflicting insert has committed: this statement sees it.
    let row = sqlx::query(&format!("{RECORD} WHERE r.request_id = $1"))
        .bind(&request_id)
        .fetch_one(&pool)
        .await?;
    Ok(Enqueued::Existing(Box::new(placed(&row)?)))
}

async fn claim(
    pool: PgPool,
    holder: String,
    limit: usize,
    lease: f64,
) -> Result<Vec<Claimed>, StoreError> {
    let mut tx = pool.begin().await?;
    let rows = sqlx::query(
        "SELECT id, record::text AS record, inputs FROM runs WHERE state = 'queued' \
         ORDER BY seq LIMIT $1 FOR UPDATE SKIP LOCKED",
    )
    .bind(i64::try_from(limit).unwrap_or(i64::MAX))
    .fetch_all(&mut *tx)
    .await?;
    let mut claimed = Vec::with_capacity(rows.len());
    for row in &rows {
        let mut record = codec::decode_run(row.try_get::<String, _>("record")?.as_bytes())?;
        let inputs: Option<Vec<u8>> = row.try_get("inputs")?;
        let inputs = decode_inputs(&inputs.ok_or_else(|| corrupt("run inputs", "missing"))?)?;
        record.state = RunState::Running;
        record.queue_position = 0;
        record.started_ms = Some(codec::now_ms());
        sqlx::query(
            "UPDATE runs SET record = $2::json, state = 'running', holder = $3, \
             lease_until = now() + $4 * interval '1 second' WHERE id = $1",
        )
        .bind(&record.id)
        .bind(json(&record)?)
        .bind(&holder)
        .bind(lease)
        .execute(&mut *tx)
        .await?;
        claimed.push(Claimed { record, inputs });
    }
    tx.commit().await?;
    Ok(claimed)
}

async fn renew(
    pool: PgPool,
    holder: String,
    ids: Vec<String>,
    lease: f64,
) -> Result<Renewal, StoreError> {
    let rows = sqlx::query(
        "UPDATE runs SET lease_until = now() + $3 * interval '1 second' \
         WHERE holder = $1 AND state = 'running' AND id = ANY($2) RETURNING id, cancel_requested",
    )
    .bind(&holder)
    .bind(&ids)
    .bind(lease)
    .fetch_all(&pool)
    .await?;
    let mut renewal = Renewal::default();
    let mut held = Vec::with_capacity(rows.len());
    for row in &rows {
        let id: String = row.try_get("id")?;
        if row.try_get("cancel_requested")? {
            renewal.cancelled.push(id.clone());
        }
        held.push(id);
    }
    renewal.lost = ids.into_iter().filter(|id| !held.contains(id)).collect();
    Ok(renewal)
}

async fn cancel_run(pool: PgPool, id: String) -> Result<RunRecord, StoreError> {
    let mut tx = pool.begin().await?;
    let row = sqlx::query("SELECT record::text AS record FROM runs WHERE id = $1 FOR UPDATE")
        .bind(&id)
        .fetch_optional(&mut *tx)
        .await?
        .ok_or(StoreError::RunNotFound(id))?;
    let mut record = codec::decode_run(row.try_get::<String, _>("record")?.as_bytes())?;
    match record.state {
        RunState::Queued => {
            end(&mut record, RunState::Cancelled);
            write(&mut tx, &record).await?;
        }
        RunState::Running => {
            sqlx::query("UPDATE runs SET cancel_requested = true WHERE id = $1")
                .bind(&record.id)
                .execute(&mut *tx)
                .await?;
        }
        _ => {}
    }
    tx.commit().await?;
    Ok(record)
}

async fn expire_leases(pool: PgPool) -> Result<Vec<RunRecord>, StoreError> {
    let mut tx = pool.begin().await?;
    let rows = sqlx::query(
        "SELECT record::text AS record FROM runs WHERE state = 'running' AND lease_until < now() \
         FOR UPDATE SKIP LOCKED",
    )
    .fetch_all(&mut *tx)
    .await?;
    let mut expired = Vec::with_capacity(rows.len());
    for row in &rows {
        let mut record = codec::decode_run(row.try_get::<String, _>("record")?.as_bytes())?;
        end(&mut record, RunState::Interrupted);
        write(&mut tx, &record).await?;
        expired.push(record);
    }
    tx.commit().await?;
    Ok(expired)
}

/// Inserts restored records in order (creation order, as sled keeps them),
/// their queue columns derived from them: an unfinished run was left by a
/// server that no longer holds it, so it is recorded running under an
/// expired lease, and the first replica to look ends it interrupted.
pub(super) async fn restore_runs(
    conn: &mut sqlx::PgConnection,
    runs: Vec<(RunRecord, String)>,
) -> Result<(), StoreError> {
    let mut columns = (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (record, json) in runs {
        let stale = !record.state.is_final();
        columns.0.push(record.id);
        columns.1.push(json);
        columns.2.push(if stale {
            "running"
        } else {
            record.state.as_str()
        });
        columns
            .3
            .push(Some(record.request_id).filter(|r| !r.is_empty()));
        columns.4.push(stale);
    }
    sqlx::query(
        "INSERT INTO runs (id, record, state, request_id, lease_until) \
         SELECT id, record::json, state, request_id, CASE WHEN stale THEN now() END \
         FROM unnest($1::text[], $2::text[], $3::text[], $4::text[], $5::bool[]) \
         AS r(id, record, state, request_id, stale)",
    )
    .bind(columns.0)
    .bind(columns.1)
    .bind(columns.2)
    .bind(columns.3)
    .bind(columns.4)
    .execute(conn)
    .await?;
    Ok(())
}

impl RunStore for PgStore {
    fn enqueue(&self, record: &RunRecord, inputs: &RunInputs) -> Result<Enqueued, StoreError> {
        let (record, inputs) = (record.clone(), encode_inputs(inputs));
        self.run(|pool| enqueue(pool, record, inputs))
    }

    fn claim(
        &self,
        holder: &str,
        limit: usize,
        lease: Duration,
    ) -> Result<Vec<Claimed>, StoreError> {
        if limit == 0 {
            return Ok(Vec::new());
        }
        let holder = holder.to_owned();
        self.run(|pool| claim(pool, holder, limit, seconds(lease)))
    }

    fn renew(&self, holder: &str, ids: &[String], lease: Duration) -> Result<Renewal, StoreError> {
        if ids.is_empty() {
            return Ok(Renewal::default());
        }
        let (holder, ids) = (holder.to_owned(), ids.to_vec());
        self.run(|pool| renew(pool, holder, ids, seconds(lease)))
    }

    fn update_run(&self, holder: &str, record: &RunRecord) -> Result<bool, StoreError> {
        let (holder, id, state, json) = (
            holder.to_owned(),
            record.id.clone(),
            record.state.as_str(),
            json(record)?,
        );
        self.run(|pool| async move {
            let updated = sqlx::query(
                "UPDATE runs SET record = $3::json, state = $4 \
                 WHERE id = $1 AND holder = $2 AND state = 'running'",
            )
            .bind(id)
            .bind(holder)
            .bind(json)
            .bind(state)
            .execute(&pool)
            .await?;
            Ok(updated.rows_affected() == 1)
        })
    }

    fn cancel_run(&self, id: &str) -> Result<RunRecord, StoreError> {
        let id = id.to_owned();
        self.run(|pool| cancel_run(pool, id))
    }

    fn expire_leases(&self) -> Result<Vec<RunRecord>, StoreError> {
        self.run(expire_leases)
    }

    /// Queued runs stay for the other replicas (or the next to start).
    fn abandon_queued(&self) -> Result<Vec<RunRecord>, StoreError> {
        Ok(Vec::new())
    }

    fn get_run(&self, id: &str) -> Result<RunRecord, StoreError> {
        let id = id.to_owned();
        self.run(|pool| async move {
            let row = sqlx::query(&format!("{RECORD} WHERE r.id = $1"))
                .bind(&id)
                .fetch_optional(&pool)
                .await?
                .ok_or(StoreError::RunNotFound(id))?;
            placed(&row)
        })
    }

    fn list_runs(&self) -> Result<Vec<RunRecord>, StoreError> {
        self.run(|pool| async move {
            let rows = sqlx::query(
                "SELECT record::text AS record, CASE WHEN state = 'queued' THEN \
                 row_number() OVER (PARTITION BY state ORDER BY seq) ELSE 0 END AS place \
                 FROM runs ORDER BY seq",
            )
            .fetch_all(&pool)
            .await?;
            rows.iter().map(placed).collect()
        })
    }

    fn queued(&self) -> Result<usize, StoreError> {
        self.run(|pool| async move {
            let count: i64 = sqlx::query_scalar("SELECT count(*) FROM runs WHERE state = 'queued'")
                .fetch_one(&pool)
                .await?;
            Ok(usize::try_from(count).unwrap_or(0))
        })
    }
}
