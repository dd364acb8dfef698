//! [`PriorStore`] on PostgreSQL: the schema of `migrations/postgres/`, so
//! that any number of server replicas can share one database.
//!
//! The records are those of the sled store: each policy keeps its
//! contributions (sled's `B` encoding), each key its evidence, folded in seq
//! order exactly as sled folds it, so both backends give the same counts bit
//! for bit.
//!
//! Concurrency: every writer of a domain first locks the domain's row
//! (`SELECT ... FOR UPDATE`), which serialises writers across replicas
//! (within a replica, concurrent submissions share one transaction:
//! `submits.rs`), and reads the policy index only then, in a new statement
//! that sees what the previous holder committed: a retry arriving at two
//! replicas at once counts once (the unique index on the policy id is the
//! backstop). Readers
//! use one statement, or one REPEATABLE READ transaction, so they see one
//! domain version. Durability: every call returns after its transaction has
//! committed.
//!
//! The trait is synchronous: the store owns a small runtime for its pool
//! and hands every call's work to it, parking the calling thread until it
//! is done (never blocking on a runtime), so it may be called from
//! anywhere. `read_counts_async` awaits the same work instead, holding
//! no thread of the caller's.

mod backup;
mod cache;
mod reads;
mod rows;
mod runs;
mod schema;
mod submits;

use reads::{list_policies, read_snapshot, snapshot};
use rows::*;

use std::collections::HashMap;
use std::future::Future;
use std::pin::pin;
use std::sync::{Arc, Mutex, PoisonError, mpsc};
use std::task::{Context, Poll, Wake, Waker};
use std::time::Duration;

use sqlx::postgres::{PgConnectOptions, PgPoolOptions, PgRow};
use sqlx::{PgConnection, PgPool, Row};
use tokio::runtime::Runtime;

pub use schema::SCHEMA_VERSION;

use super::sled_store::codec::{self, PolicyRecord};
use super::sled_store::contributions;
use super::{
    Checked, CountsReader, PriorStore, ReadKeys, Reading, StoreError, StoreStats, check_evidence,
};
use crate::engine::prior::{Key, KeyKind, MAX_KEY_LEN, PriorTable, Pseudocount};
use crate::service::model::{
    DomainName, DomainRecord, DomainSpec, PolicyInfo, PolicySubmission, SubmitOutcome,
};

/// Keys a replica's prior cache holds by default, over all domains.
pub const DEFAULT_PRIOR_CACHE_KEYS: usize = 100_000;

/// Connections each process keeps open at most.
const MAX_CONNECTIONS: u32 = 16;

/// Policies read per query while a retraction recomputes its keys.
const FOLD_PAGE: i64 = 512;

impl From<sqlx::Error> for StoreError {
    fn from(error: sqlx::Error) -> Self {
        let transient = match &error {
            sqlx::Error::PoolTimedOut | sqlx::Error::PoolClosed | sqlx::Error::Io(_) => true,
            sqlx::Error::Database(error) => error.code().is_some_and(|code| transient(&code)),
            _ => false,
        };
        let message = format!("database: {error}");
        match transient {
            true => StoreError::Unavailable(message),
            false => StoreError::Io(message),
        }
    }
}

/// SQLSTATEs that say "not now" rather than "never": connection exceptions
/// (class 08), serialisation failures and deadlocks, a server shutting down
/// or starting, too many connections.
fn transient(sqlstate: &str) -> bool {
    sqlstate.starts_with("08")
        || matches!(
            sqlstate,
            "40001" | "40P01" | "57P01" | "57P02" | "57P03" | "53300"
        )
}

/// Domains whose id and definition a replica keeps at most.
const KNOWN_DOMAINS: usize = 4096;

/// Each domain's id and definition, by name.
type Known = HashMap<DomainName, (i64, Arc<DomainSpec>)>;

/// How the server reads `--database-url`: what [`PgStore::connect`] would
/// connect with, without connecting.
pub fn connect_options(url: &str) -> Result<PgConnectOptions, StoreError> {
    // The URL may hold a password: errors never repeat it.
    url.parse()
        .map_err(|e| StoreError::Io(format!("invalid database URL: {e}")))
}

pub struct PgStore {
    pool: PgPool,
    cache: Arc<cache::PriorCache>,
    /// Each domain's id and definition when last read, so that a
    /// submission after `get_domain` (as every handler does) is prepared
    /// without reading the domain again (the id is checked under the
    /// domain's lock, and a domain created again is prepared again there),
    /// and a read checks its keys without reading it (the id its statement
    /// returns confirms the definition: `reads.rs`).
    known: Mutex<Known>,
    submits: Arc<submits::SubmitQueues>,
    /// Some until dropped.
    runtime: Option<Runtime>,
}

impl PgStore {
    /// Connects to the database at `url` (`postgres://user:password@host/db`)
    /// and migrates its schema forward, refusing a newer one; with a prior
    /// cache of [`DEFAULT_PRIOR_CACHE_KEYS`].
    pub fn connect(url: &str) -> Result<PgStore, StoreError> {
        PgStore::connect_with_cache(url, DEFAULT_PRIOR_CACHE_KEYS)
    }

    /// [`PgStore::connect`] with a prior cache of `cache_keys` keys (0: none).
    pub fn connect_with_cache(url: &str, cache_keys: usize) -> Result<PgStore, StoreError> {
        let options = connect_options(url)?;
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .thread_name("postgres-store")
            .enable_all()
            .build()
            .map_err(|e| StoreError::Io(format!("cannot start the store's runtime: {e}")))?;
        let connected = on(&runtime, async move {
            let pool = PgPoolOptions::new()
                .max_connections(MAX_CONNECTIONS)
                .acquire_timeout(Duration::from_secs(10))
                .connect_with(options)
                .await?;
            schema::migrate(&pool).await?;
            Ok(pool)
        });
        let pool = match connected {
            Ok(pool) => pool,
            Err(e) => {
                // Dropping a runtime blocks, which panics inside async code
                // (the CLI's restore runs there).
                runtime.shutdown_background();
                return Err(e);
            }
        };
        Ok(PgStore {
            pool,
            cache: Arc::new(cache::PriorCache::new(cache_keys)),
            known: Mutex::default(),
            submits: Arc::default(),
            runtime: Some(runtime),
        })
    }

    /// Reads a domain, remembering its id and definition.
    async fn read_domain(&self, name: &DomainName) -> Result<(i64, DomainRecord), StoreError> {
        let owned = name.clone();
        let fetched = self.spawned(|pool| read_domain(pool, owned)).await;
        self.note(name, &fetched);
        fetched
    }

    /// [`PgStore::read_domain`], waiting for it.
    fn fetch_domain(&self, name: &DomainName) -> Result<(i64, DomainRecord), StoreError> {
        block_on(self.read_domain(name))
    }

    /// The domain's id and definition, read now (and remembered).
    async fn definition(&self, name: &DomainName) -> Result<(i64, Arc<DomainSpec>), StoreError> {
        let (id, record) = self.read_domain(name).await?;
        Ok((id, Arc::new(record.spec)))
    }

    /// Remembers what a read of the domain found.
    fn note(&self, name: &DomainName, fetched: &Result<(i64, DomainRecord), StoreError>) {
        match fetched {
            Ok((id, record)) => {
                let mut known = self.known();
                if known.len() >= KNOWN_DOMAINS && !known.contains_key(name) {
                    known.clear();
                }
                known.insert(name.clone(), (*id, Arc::new(record.spec.clone())));
            }
            Err(StoreError::DomainNotFound(_)) => self.forget(name),
            Err(_) => {}
        }
    }

    /// The domain's id and definition when this replica last read them.
    fn remembered(&self, name: &DomainName) -> Option<(i64, Arc<DomainSpec>)> {
        self.known().get(name).cloned()
    }

    /// Drops what this replica holds of a domain it did not find.
    fn forget(&self, name: &DomainName) {
        self.known().remove(name);
        self.cache.forget(name.as_str());
    }

    fn known(&self) -> std::sync::MutexGuard<'_, Known> {
        self.known.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Runs `work` on the store's runtime, for an async caller to await
    /// (from any runtime, or none).
    async fn spawned<T, F>(&self, work: impl FnOnce(PgPool) -> F) -> Result<T, StoreError>
    where
        T: Send + 'static,
        F: Future<Output = Result<T, StoreError>> + Send + 'static,
    {
        let runtime = self.runtime.as_ref().expect("present until dropped");
        let done = runtime.spawn(work(self.pool.clone()));
        done.await.map_err(|_| abandoned())?
    }

    /// Runs `work` on the store's runtime and waits for its result.
    fn run<T, F>(&self, work: impl FnOnce(PgPool) -> F) -> Result<T, StoreError>
    where
        T: Send + 'static,
        F: Future<Output = Result<T, StoreError>> + Send + 'static,
    {
        let runtime = self.runtime.as_ref().expect("present until dropped");
        on(runtime, work(self.pool.clone()))
    }
}

impl Drop for PgStore {
    fn drop(&mut self) {
        if let Some(runtime) = self.runtime.take() {
            let pool = self.pool.clone();
            // Closing returns the connections politely; the runtime then
            // stops without blocking, which is allowed in async code too.
            let _ = on(&runtime, async move {
                pool.close().await;
                Ok(())
            });
            runtime.shutdown_background();
        }
    }
}

fn on<T: Send + 'static>(
    runtime: &Runtime,
    work: impl Future<Output = Result<T, StoreError>> + Send + 'static,
) -> Result<T, StoreError> {
    block_on(runtime.spawn(work)).map_err(|_| abandoned())?
}

/// Waits for `future` on the calling thread, which it parks meanwhile
/// (the store's sync calls, whose work runs on the store's runtime).
fn block_on<F: Future>(future: F) -> F::Output {
    struct Unpark(std::thread::Thread);
    impl Wake for Unpark {
        fn wake(self: Arc<Self>) {
            self.0.unpark();
        }
    }
    let waker = Waker::from(Arc::new(Unpark(std::thread::current())));
    let mut context = Context::from_waker(&waker);
    let mut future = pin!(future);
    loop {
        match future.as_mut().poll(&mut context) {
            Poll::Ready(output) => return output,
            // A wake-up may come early (or have come already): poll again.
            Poll::Pending => std::thread::park(),
        }
    }
}

async fn read_domain(pool: PgPool, name: DomainName) -> Result<(i64, DomainRecord), StoreError> {
    let mut conn = pool.acquire().await?;
    fetch_domain(&mut conn, &name, false).await
}

fn abandoned() -> StoreError {
    StoreError::Io("the store's call was abandoned".into())
}

async fn create_domain(pool: PgPool, spec: DomainSpec) -> Result<(DomainRecord, bool), StoreError> {
    let record = DomainRecord {
        spec,
        version: 0,
        policy_count: 0,
        key_count: 0,
    };
    let mut conn = pool.acquire().await?;
    // A concurrent delete may remove the existing domain between the two
    // statements: then the insert is tried again.
    for _ in 0..3 {
        match insert_domain(&mut conn, &record).await {
            Ok(_) => return Ok((record, true)),
            Err(StoreError::DomainConflict(_)) => {}
            Err(other) => return Err(other),
        }
        match fetch_domain(&mut conn, &record.spec.name, false).await {
            Ok((_, existing)) if existing.spec.same_definition(&record.spec) => {
                return Ok((existing, false));
            }
            Ok(_) => return Err(StoreError::DomainConflict(record.spec.name.to_string())),
            Err(StoreError::DomainNotFound(_)) => {}
            Err(other) => return Err(other),
        }
    }
    Err(StoreError::Io(format!(
        "domain {} kept being created and deleted concurrently",
        record.spec.name
    )))
}

async fn retract_policy(
    pool: PgPool,
    name: DomainName,
    policy_id: String,
) -> Result<u64, StoreError> {
    let mut tx = pool.begin().await?;
    let (domain_id, mut record) = fetch_domain(&mut tx, &name, true).await?;
    let policy = find_policy(&mut tx, domain_id, &policy_id)
        .await?
        .ok_or_else(|| StoreError::PolicyNotFound {
            domain: name.to_string(),
            policy_id: policy_id.clone(),
        })?;
    if policy.retracted {
        return Ok(record.version);
    }
    let seq = signed(policy.seq);
    let own: Option<Vec<u8>> =
        sqlx::query_scalar("SELECT contributions FROM policies WHERE domain_id = $1 AND seq = $2")
            .bind(domain_id)
            .bind(seq)
            .fetch_one(&mut *tx)
            .await?;
    let own = own.ok_or_else(|| corrupt("contributions", format!("seq {seq} has none")))?;

    // Per touched key: the fold of what remains, and whether anything does.
    let n_actions = record.spec.n_actions();
    let mut touched = HashMap::new();
    for entry in contributions::Contributions::parse(&own)? {
        touched.insert(entry?.0.to_vec(), (vec![0.0; n_actions], false));
    }
    // In seq order, as submit folds, a page at a time.
    let mut after = 0_i64;
    loop {
        let page = sqlx::query(
            "SELECT seq, contributions FROM policies WHERE domain_id = $1 AND seq > $2 \
             AND seq <> $3 AND contributions IS NOT NULL ORDER BY seq LIMIT $4",
        )
        .bind(domain_id)
        .bind(after)
        .bind(seq)
        .bind(FOLD_PAGE)
        .fetch_all(&mut *tx)
        .await?;
        for row in &page {
            after = row.try_get("seq")?;
            let bytes: Vec<u8> = row.try_get("contributions")?;
            let contributions = contributions::Contributions::parse(&bytes)?;
            let weight = contributions.weight;
            for entry in contributions {
                let (key, hits) = entry?;
                if let Some((counts, remaining)) = touched.get_mut(key) {
                    contributions::add_hits(counts, weight, hits.iter())?;
                    *remaining = true;
                }
            }
        }
        if (page.len() as i64) < FOLD_PAGE {
            break;
        }
    }
    let mut kept = Vec::new();
    let mut counts = Vec::new();
    let mut gone = Vec::new();
    for (key, (evidence, remaining)) in touched {
        if remaining {
            kept.push(key);
            counts.extend_from_slice(&evidence);
        } else {
            gone.push(key);
        }
    }
    record.key_count = record.key_count.saturating_sub(gone.len() as u64);
    sqlx::query("DELETE FROM evidence WHERE domain_id = $1 AND key = ANY($2)")
        .bind(domain_id)
        .bind(&gone)
        .execute(&mut *tx)
        .await?;
    // Every touched key held this policy's evidence: it exists.
    write_evidence(
        &mut tx,
        EvidenceWrite::Update,
        domain_id,
        &kept,
        &counts,
        n_actions,
    )
    .await?;
    sqlx::query(
        "UPDATE policies SET retracted = true, contributions = NULL \
         WHERE domain_id = $1 AND seq = $2",
    )
    .bind(domain_id)
    .bind(seq)
    .execute(&mut *tx)
    .await?;
    record.version += 1;
    record.policy_count = record.policy_count.saturating_sub(1);
    update_domain(&mut tx, domain_id, &record).await?;
    tx.commit().await?;
    Ok(record.version)
}

impl PriorStore for PgStore {
    fn create_domain(&self, spec: DomainSpec) -> Result<(DomainRecord, bool), StoreError> {
        self.run(|pool| create_domain(pool, spec))
    }

    fn get_domain(&self, name: &DomainName) -> Result<DomainRecord, StoreError> {
        Ok(self.fetch_domain(name)?.1)
    }

    fn list_domains(&self) -> Result<Vec<DomainRecord>, StoreError> {
        let mut records = self.run(|pool| async move {
            let sql = format!("SELECT {DOMAIN_COLUMNS} FROM domains");
            let rows = sqlx::query(&sql).fetch_all(&pool).await?;
            rows.iter()
                .map(|row| Ok(domain_row(row)?.1))
                .collect::<Result<Vec<_>, StoreError>>()
        })?;
        // By bytes, as sled lists them, whatever the database's collation.
        records.sort_unstable_by(|a, b| a.spec.name.cmp(&b.spec.name));
        Ok(records)
    }

    fn delete_domain(&self, domain: &DomainName) -> Result<(), StoreError> {
        let name = domain.clone();
        self.run(|pool| async move {
            let deleted = sqlx::query("DELETE FROM domains WHERE name = $1")
                .bind(name.as_str())
                .execute(&pool)
                .await?;
            if deleted.rows_affected() == 0 {
                return Err(not_found(&name));
            }
            Ok(())
        })?;
        self.forget(domain);
        Ok(())
    }

    fn submit_policy(&self, policy: PolicySubmission) -> Result<SubmitOutcome, StoreError> {
        let known = self.remembered(&policy.domain);
        // Grouped and encoded here, on the caller's thread, outside the
        // domain's lock. A domain known here may have been created again
        // since, with actions that allow what the old ones refused: only
        // its current actions may refuse.
        let encoded = known.map(|(id, spec)| (id, submits::encode(&policy, &spec)));
        let (domain_id, contributions) = match encoded {
            Some((id, Ok(contributions))) => (id, contributions),
            _ => {
                let (id, record) = self.fetch_domain(&policy.domain)?;
                (id, submits::encode(&policy, &record.spec)?)
            }
        };
        let prepared = submits::Prepared::encoded(policy, domain_id, contributions);
        let (reply, outcome) = mpsc::sync_channel(1);
        let domain = prepared.domain().clone();
        if self.submits.push(prepared, reply) {
            let runtime = self.runtime.as_ref().expect("present until dropped");
            let (pool, cache) = (self.pool.clone(), self.cache.clone());
            runtime.spawn(submits::lead(pool, cache, self.submits.clone(), domain));
        }
        outcome.recv().map_err(|_| abandoned())?
    }

    fn retract_policy(&self, domain: &DomainName, policy_id: &str) -> Result<u64, StoreError> {
        let (domain, policy_id) = (domain.clone(), policy_id.to_owned());
        self.run(|pool| retract_policy(pool, domain, policy_id))
    }

    fn list_policies(&self, domain: &DomainName) -> Result<Vec<PolicyInfo>, StoreError> {
        let domain = domain.clone();
        self.run(|pool| list_policies(pool, domain))
    }

    fn read_counts(
        &self,
        domain: &DomainName,
        keys: ReadKeys<'_>,
        reader: &mut dyn CountsReader,
    ) -> Checked<u64> {
        block_on(self.read_into(domain, keys, reader))
    }

    /// Awaits the statement without holding a thread of the caller's.
    fn read_counts_async<'a>(
        &'a self,
        domain: &'a DomainName,
        keys: ReadKeys<'a>,
        reader: &'a mut (dyn CountsReader + Send),
    ) -> Reading<'a> {
        Box::pin(self.read_into(domain, keys, reader))
    }

    fn snapshot(&self, domain: &DomainName) -> Result<(DomainRecord, PriorTable), StoreError> {
        let domain = domain.clone();
        self.run(|pool| snapshot(pool, domain))
    }

    fn stats(&self) -> Result<StoreStats, StoreError> {
        let (prior_cache_hits, prior_cache_misses) = self.cache.counts();
        self.run(|pool| async move {
            let row = sqlx::query(
                "SELECT count(*) AS domains, coalesce(sum(key_count), 0)::bigint AS keys, \
                 coalesce(sum(policy_count), 0)::bigint AS policies, \
                 pg_database_size(current_database()) AS bytes FROM domains",
            )
            .fetch_one(&pool)
            .await?;
            Ok(StoreStats {
                domains: unsigned(&row, "domains")?,
                keys: unsigned(&row, "keys")?,
                policies: unsigned(&row, "policies")?,
                bytes_on_disk: unsigned(&row, "bytes")?,
                prior_cache_hits,
                prior_cache_misses,
            })
        })
    }

    /// Every call commits before it returns: nothing is left to flush.
    fn flush(&self) -> Result<(), StoreError> {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_busy_or_unreachable_database_is_unavailable_and_other_failures_are_not() {
        let refused = std::io::Error::from(std::io::ErrorKind::ConnectionRefused);
        for error in [sqlx::Error::PoolTimedOut, sqlx::Error::Io(refused)] {
            assert!(matches!(error.into(), StoreError::Unavailable(_)));
        }
        assert!(matches!(sqlx::Error::RowNotFound.into(), StoreError::Io(_)));
        for sqlstate in ["08006", "40001", "40P01", "57P01", "53300"] {
            assert!(transient(sqlstate), "{sqlstate}");
        }
        // A unique violation or a missing table is no better on retry.
        for sqlstate in ["23505", "42P01"] {
            assert!(!transient(sqlstate), "{sqlstate}");
        }
    }
}
