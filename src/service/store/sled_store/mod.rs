//! [`PriorStore`] on an embedded sled database: one tree, prefixed keys
//! (see `codec` and `migrations/sled/`).
//!
//! On disk, each counted policy keeps its contributions (per key, the
//! actions its entries named) in one record. In memory, each domain keeps
//! its evidence per key, folded from those records in seq order when the
//! store opens and updated by every write, so reads never touch the disk. A
//! retraction recomputes the touched keys exactly from what remains instead
//! of subtracting floats.
//!
//! Concurrency: per domain, a writer mutex serialises read-modify-write, and
//! the state lock lets a reader see one domain version across many keys; a
//! writer computes its changes under the writer mutex alone and holds the
//! state lock exclusively only to install them. A submit flushes after
//! releasing the writer mutex, so that concurrent submits share a flush
//! (group commit, `pending`). Store-wide, every writer holds the write gate
//! shared, so that a backup holding it exclusively sees one point in time
//! across all records. Durability: every change is one sled batch (atomic
//! on recovery), flushed (fsync) before it becomes visible and before the
//! call returns.

mod backup;
pub(in crate::service::store) mod codec;
pub(in crate::service::store) mod contributions;
mod durable;
mod layout;
mod pending;
mod runs;

use std::collections::HashMap;
use std::path::Path;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError, RwLock, RwLockReadGuard};

use durable::DurableDb;
use sled::{Batch, Db};

pub(crate) use backup::current_records;
use codec::{CONTRIBUTIONS, DOMAIN, DOMAIN_DATA_TAGS, POLICY, POLICY_ID, PolicyRecord};
use contributions::{Contributions, ContributionsWriter, Evidence};
pub use durable::config as sled_config;
pub use layout::LAYOUT_VERSION;
use pending::{Change, Pending, Target};

use super::aggregate::{Aggregate, check_weight};
use super::{Checked, CountsReader, PriorStore, ReadKeys, StoreError, StoreStats, check_evidence};
use crate::engine::prior::{Key, PriorTable, Pseudocount};
use crate::service::model::{
    DomainName, DomainRecord, DomainSpec, PolicyInfo, PolicySubmission, SubmitOutcome,
};

impl From<sled::Error> for StoreError {
    fn from(error: sled::Error) -> Self {
        match error {
            sled::Error::Corruption { .. } => StoreError::Corrupt(error.to_string()),
            other => StoreError::Io(other.to_string()),
        }
    }
}

/// What readers of an existing domain see.
struct DomainState {
    record: DomainRecord,
    evidence: Evidence,
}

impl DomainState {
    /// Hands `reader` each key's counts and whether it is observed, in
    /// order; the version.
    fn visit(&self, keys: ReadKeys<'_>, reader: &mut dyn CountsReader) -> u64 {
        let mut counts = vec![0.0; self.record.spec.n_actions()];
        for key in keys.iter() {
            let observed = self.counts_at(key, &mut counts);
            reader.visit(&counts, observed);
        }
        self.record.version
    }

    /// Writes the counts at `key` (its evidence plus the pseudocount) into
    /// `counts`, one per action; whether the key holds evidence.
    fn counts_at(&self, key: &[i64], counts: &mut [f64]) -> bool {
        let alpha0 = self.record.spec.pseudocount;
        match self.evidence.get(key) {
            Some(evidence) => {
                for (count, evidence) in counts.iter_mut().zip(evidence.iter()) {
                    *count = evidence + alpha0;
                }
                true
            }
            None => {
                counts.fill(alpha0);
                false
            }
        }
    }
}

/// One domain name. Entries are never removed from the store's map, so a
/// domain deleted and created again keeps one writer mutex.
#[derive(Default)]
struct Domain {
    /// Held while a writer reads the latest state and applies its batch:
    /// the submissions applied but not yet installed.
    writer: Mutex<Pending>,
    /// `None` while no domain of this name exists.
    state: RwLock<Option<DomainState>>,
}

impl Domain {
    fn read(&self) -> RwLockReadGuard<'_, Option<DomainState>> {
        self.state.read().unwrap_or_else(PoisonError::into_inner)
    }

    fn install(&self, change: impl FnOnce(&mut Option<DomainState>)) {
        change(&mut self.state.write().unwrap_or_else(PoisonError::into_inner));
    }

    /// Makes visible every pending change up to `version`.
    fn install_pending(&self, pending: &mut Pending, version: u64) {
        if pending.holds_up_to(version) {
            self.install(|state| pending.install(version, state));
        }
    }

    /// A copy of the record, or `DomainNotFound`.
    fn record(&self, name: &DomainName) -> Result<DomainRecord, StoreError> {
        self.read()
            .as_ref()
            .map(|state| state.record.clone())
            .ok_or_else(|| not_found(name))
    }
}

pub struct SledStore {
    db: DurableDb,
    domains: RwLock<HashMap<DomainName, Arc<Domain>>>,
    /// Held shared by every writer for its whole call (taken before any
    /// other lock), exclusively by a backup while it gathers the records.
    /// Every new write path must take it, or backups may tear.
    write_gate: RwLock<()>,
    /// The learning runs' queue (`runs.rs`).
    runs: Mutex<runs::Queue>,
}

// Writers change the state only by whole assignments in `install`, so a
// panic elsewhere cannot leave it half-updated: poisoning is ignored.
fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(PoisonError::into_inner)
}

fn not_found(name: &DomainName) -> StoreError {
    StoreError::DomainNotFound(name.to_string())
}

impl SledStore {
    /// Opens (creating if need be) the store in directory `path`, migrating
    /// an older layout forward and folding every domain's evidence.
    pub fn open(path: &Path) -> Result<SledStore, StoreError> {
        Self::from_db(DurableDb::open(path)?)
    }

    /// A store in a fresh temporary directory, removed when dropped.
    pub fn temporary() -> Result<SledStore, StoreError> {
        Self::from_db(DurableDb::temporary()?)
    }

    fn from_db(db: DurableDb) -> Result<SledStore, StoreError> {
        layout::prepare(&db)?;
        let mut domains = HashMap::new();
        for item in db.scan_prefix([DOMAIN]) {
            let record = codec::decode_domain(&item?.1)?;
            let name = record.spec.name.clone();
            let domain = Domain {
                state: RwLock::new(Some(load(&db, record)?)),
                ..Domain::default()
            };
            domains.insert(name, Arc::new(domain));
        }
        Ok(SledStore {
            runs: Mutex::new(runs::Queue::recover(&db)?),
            db,
            domains: RwLock::new(domains),
            write_gate: RwLock::default(),
        })
    }

    /// Lets a writer in unless a backup is gathering the records.
    fn writing(&self) -> RwLockReadGuard<'_, ()> {
        self.write_gate
            .read()
            .unwrap_or_else(PoisonError::into_inner)
    }

    /// The domain of this name, if it was ever known to this process.
    fn domain(&self, name: &DomainName) -> Result<Arc<Domain>, StoreError> {
        let domains = self.domains.read().unwrap_or_else(PoisonError::into_inner);
        domains.get(name).cloned().ok_or_else(|| not_found(name))
    }

    fn policy(&self, name: &DomainName, seq: u64) -> Result<PolicyRecord, StoreError> {
        let bytes = self
            .db
            .get(codec::seq_key(POLICY, name, seq))?
            .ok_or_else(|| codec::corrupt("policy index", format!("seq {seq} has no record")))?;
        PolicyRecord::decode(seq, &bytes)
    }

    /// The policy's seq from the id index, if the id was ever submitted.
    fn policy_seq(&self, name: &DomainName, policy_id: &str) -> Result<Option<u64>, StoreError> {
        let mut key = codec::domain_prefix(POLICY_ID, name);
        key.extend_from_slice(policy_id.as_bytes());
        self.db
            .get(&key)?
            .map(|bytes| codec::decode_u64(&bytes, "policy index"))
            .transpose()
    }

    /// Flushes and installs every pending change, for a writer that reads
    /// the installed state (holding the writer mutex, so none is added).
    fn settle(&self, domain: &Domain, pending: &mut Pending) -> Result<(), StoreError> {
        if pending.is_empty() {
            return Ok(());
        }
        let flushed = self.flush();
        domain.install_pending(pending, u64::MAX);
        flushed
    }

    /// Applies a writer's batch and makes it durable, then lets readers see
    /// it. Once sled has applied the batch the memory must mirror it even if
    /// the flush fails (a retry would find the policy already stored).
    fn commit(
        &self,
        domain: &Domain,
        batch: Batch,
        change: impl FnOnce(&mut Option<DomainState>),
    ) -> Result<(), StoreError> {
        self.db.apply_batch(batch)?;
        let flushed = self.flush();
        domain.install(change);
        flushed
    }
}

/// Folds a domain's `B` records in seq order into its evidence, checking the
/// record's figures against the result.
fn load(db: &Db, record: DomainRecord) -> Result<DomainState, StoreError> {
    let mut fold = contributions::Fold::new(record.spec.n_actions());
    let mut policies = 0;
    for item in db.scan_prefix(codec::domain_prefix(CONTRIBUTIONS, &record.spec.name)) {
        fold.add(&item?.1)?;
        policies += 1;
    }
    let evidence = fold.evidence;
    if (policies, evidence.len() as u64) != (record.policy_count, record.key_count) {
        return Err(codec::corrupt(
            "domain record",
            format!(
                "{} counts {} policies and {} keys, its contributions {policies} and {}",
                record.spec.name,
                record.policy_count,
                record.key_count,
                evidence.len()
            ),
        ));
    }
    Ok(DomainState { record, evidence })
}

impl PriorStore for SledStore {
    fn create_domain(&self, spec: DomainSpec) -> Result<(DomainRecord, bool), StoreError> {
        let _writing = self.writing();
        let domain = Arc::clone(
            self.domains
                .write()
                .unwrap_or_else(PoisonError::into_inner)
                .entry(spec.name.clone())
                .or_default(),
        );
        let mut pending = lock(&domain.writer);
        self.settle(&domain, &mut pending)?;
        if let Some(existing) = domain.read().as_ref().map(|state| &state.record) {
            return if existing.spec.same_definition(&spec) {
                Ok((existing.clone(), false))
            } else {
                Err(StoreError::DomainConflict(spec.name.to_string()))
            };
        }
        let record = DomainRecord {
            spec,
            version: 0,
            policy_count: 0,
            key_count: 0,
        };
        let mut batch = Batch::default();
        batch.insert(
            codec::domain_key(&record.spec.name),
            codec::encode_domain(&record),
        );
        let state = DomainState {
            evidence: Evidence::new(record.spec.n_actions()),
            record: record.clone(),
        };
        self.commit(&domain, batch, |slot| *slot = Some(state))?;
        Ok((record, true))
    }

    fn get_domain(&self, name: &DomainName) -> Result<DomainRecord, StoreError> {
        self.domain(name)?.record(name)
    }

    fn list_domains(&self) -> Result<Vec<DomainRecord>, StoreError> {
        let domains = self.domains.read().unwrap_or_else(PoisonError::into_inner);
        let mut records: Vec<_> = domains
            .values()
            .filter_map(|domain| domain.read().as_ref().map(|state| state.record.clone()))
            .collect();
        records.sort_unstable_by(|a, b| a.spec.name.cmp(&b.spec.name));
        Ok(records)
    }

    fn delete_domain(&self, name: &DomainName) -> Result<(), StoreError> {
        let _writing = self.writing();
        let domain = self.domain(name)?;
        let mut pending = lock(&domain.writer);
        self.settle(&domain, &mut pending)?;
        domain.record(name)?;
        let mut batch = Batch::default();
        batch.remove(codec::domain_key(name));
        for tag in DOMAIN_DATA_TAGS {
            for key in self.db.scan_prefix(codec::domain_prefix(tag, name)).keys() {
                batch.remove(key?);
            }
        }
        self.commit(&domain, batch, |slot| *slot = None)
    }

    fn submit_policy(&self, policy: PolicySubmission) -> Result<SubmitOutcome, StoreError> {
        let _writing = self.writing();
        let name = &policy.domain;
        let domain = self.domain(name)?;
        let mut pending = lock(&domain.writer);
        let mut record = match pending.record() {
            Some(latest) => latest.clone(),
            None => domain.record(name)?,
        };

        if let Some(seq) = self.policy_seq(name, &policy.policy_id)? {
            let stored = self.policy(name, seq)?;
            // The first submission's flush may have failed, or be under way.
            self.settle(&domain, &mut pending)?;
            return stored.resubmitted(policy);
        }
        check_weight(policy.weight)?;
        let n_actions = record.spec.n_actions();
        let aggregate = Aggregate::new(&policy.entries, n_actions, record.spec.key_width)?;
        // The first policy counted into a domain without evidence fixes its
        // width (one that held keys of several widths before widths were
        // fixed stays unfixed); the record below keeps it.
        if record.key_count == 0 {
            record.spec.key_width = record.spec.key_width.or(aggregate.key_width);
        }
        let seq = record.version + 1;

        // The new evidence at every touched key, computed aside (one row of
        // `updated` per key of `touched`): readers keep seeing the previous
        // version until it is durable.
        let mut contributions = ContributionsWriter::new(policy.weight, aggregate.keys.len());
        let mut targets = Vec::with_capacity(aggregate.keys.len());
        let mut updated = Vec::with_capacity(aggregate.keys.len() * n_actions);
        {
            let state = domain.read();
            let installed = &state.as_ref().ok_or_else(|| not_found(name))?.evidence;
            let applied = pending.applied(installed);
            aggregate.for_each_key(&mut Vec::new(), |key, hits| {
                contributions.push(key, hits);
                let start = updated.len();
                let row = installed.row_of(key);
                let latest = applied.get(row, key);
                match latest.or_else(|| row.map(|row| installed.row(row))) {
                    Some(counts) => updated.extend_from_slice(counts),
                    None => {
                        record.key_count += 1;
                        updated.resize(start + n_actions, 0.0);
                    }
                }
                let counts = &mut updated[start..];
                contributions::add_hits(counts, policy.weight, hits.iter().copied())?;
                check_evidence(key, counts)?;
                targets.push(match row {
                    Some(row) => Target::Row(row),
                    None => Target::New(key.into()),
                });
                Ok(())
            })?;
        }

        let mut batch = Batch::default();
        batch.insert(
            codec::seq_key(CONTRIBUTIONS, name, seq),
            contributions.finish(),
        );
        let mut id_key = codec::domain_prefix(POLICY_ID, name);
        id_key.extend_from_slice(policy.policy_id.as_bytes());
        batch.insert(id_key, &seq.to_le_bytes());
        let stored = PolicyRecord::submitted(seq, &policy);
        batch.insert(codec::seq_key(POLICY, name, seq), stored.encode());
        record.version = seq;
        record.policy_count += 1;
        batch.insert(codec::domain_key(name), codec::encode_domain(&record));

        self.db.apply_batch(batch)?;
        pending.push(Change {
            record,
            targets,
            counts: updated,
        });
        drop(pending);
        // Without the mutex: writers applying meanwhile share this flush.
        let flushed = self.flush();
        // Once applied the memory must mirror sled even if the flush failed
        // (a retry would find the policy stored).
        domain.install_pending(&mut lock(&domain.writer), seq);
        flushed?;
        Ok(stored.first_outcome())
    }

    fn retract_policy(&self, name: &DomainName, policy_id: &str) -> Result<u64, StoreError> {
        let _writing = self.writing();
        let domain = self.domain(name)?;
        let mut pending = lock(&domain.writer);
        self.settle(&domain, &mut pending)?;
        let mut record = domain.record(name)?;
        let seq = self
            .policy_seq(name, policy_id)?
            .ok_or_else(|| StoreError::PolicyNotFound {
                domain: name.to_string(),
                policy_id: policy_id.to_owned(),
            })?;
        let mut policy = self.policy(name, seq)?;
        if policy.retracted {
            self.flush()?;
            return Ok(record.version);
        }

        let own_key = codec::seq_key(CONTRIBUTIONS, name, seq);
        let own = self
            .db
            .get(&own_key)?
            .ok_or_else(|| codec::corrupt("contributions", format!("seq {seq} has none")))?;
        // Per touched key (encoded): the fold of what remains, and whether
        // anything remains.
        let n_actions = record.spec.n_actions();
        let mut touched = HashMap::new();
        for entry in Contributions::parse(&own)? {
            touched.insert(entry?.0, (vec![0.0; n_actions].into_boxed_slice(), false));
        }
        // In seq order, as submit and open fold.
        for item in self
            .db
            .scan_prefix(codec::domain_prefix(CONTRIBUTIONS, name))
        {
            let (key, bytes) = item?;
            if key == own_key {
                continue;
            }
            let contributions = Contributions::parse(&bytes)?;
            let weight = contributions.weight;
            for entry in contributions {
                let (key, hits) = entry?;
                if let Some((counts, remaining)) = touched.get_mut(key) {
                    contributions::add_hits(counts, weight, hits.iter())?;
                    *remaining = true;
                }
            }
        }
        let updates = touched
            .into_iter()
            .map(|(key, (counts, remaining))| {
                let key = codec::whole_key(key)?.0.into_boxed_slice();
                if !remaining {
                    record.key_count = record.key_count.saturating_sub(1);
                }
                Ok((key, remaining.then_some(counts)))
            })
            .collect::<Result<Vec<_>, StoreError>>()?;

        let mut batch = Batch::default();
        batch.remove(own_key);
        policy.retracted = true;
        batch.insert(codec::seq_key(POLICY, name, seq), policy.encode());
        record.version += 1;
        record.policy_count = record.policy_count.saturating_sub(1);
        batch.insert(codec::domain_key(name), codec::encode_domain(&record));
        let version = record.version;
        self.commit(&domain, batch, |slot| {
            let state = slot.as_mut().expect("the writer mutex keeps the domain");
            for (key, counts) in updates {
                match counts {
                    Some(counts) => state.evidence.set(key, &counts),
                    None => state.evidence.remove(&key),
                }
            }
            state.record = record;
        })?;
        Ok(version)
    }

    fn list_policies(&self, name: &DomainName) -> Result<Vec<PolicyInfo>, StoreError> {
        let domain = self.domain(name)?;
        let state = domain.read();
        let version = state
            .as_ref()
            .ok_or_else(|| not_found(name))?
            .record
            .version;
        let mut policies = Vec::new();
        for item in self.db.scan_prefix(codec::domain_prefix(POLICY, name)) {
            let (key, value) = item?;
            let seq = codec::seq_suffix(&key)?;
            // A submission applied but not yet visible (it is being flushed).
            if seq > version {
                break;
            }
            policies.push(PolicyRecord::decode(seq, &value)?.info());
        }
        Ok(policies)
    }

    /// Under the domain's state lock, which a writer holds just to install
    /// what it has flushed: a read never waits on I/O.
    fn read_counts(
        &self,
        name: &DomainName,
        keys: ReadKeys<'_>,
        reader: &mut dyn CountsReader,
    ) -> Checked<u64> {
        let domain = self.domain(name)?;
        let state = domain.read();
        let state = state.as_ref().ok_or_else(|| not_found(name))?;
        if let Err(refused) = reader.check(&state.record.spec) {
            return Ok(Err(refused));
        }
        Ok(Ok(state.visit(keys, reader)))
    }

    fn snapshot(&self, name: &DomainName) -> Result<(DomainRecord, PriorTable), StoreError> {
        let domain = self.domain(name)?;
        let state = domain.read();
        let state = state.as_ref().ok_or_else(|| not_found(name))?;
        let record = &state.record;
        let evidence = state
            .evidence
            .iter()
            .map(|(key, evidence)| (Key(key.to_vec()), evidence.to_vec()));
        let table = PriorTable::from_evidence(
            record.spec.n_actions(),
            &Pseudocount::Uniform(record.spec.pseudocount),
            evidence,
            record.policy_count,
        )
        .map_err(|e| codec::corrupt("domain record", e))?;
        Ok((record.clone(), table))
    }

    fn stats(&self) -> Result<StoreStats, StoreError> {
        let mut stats = StoreStats {
            bytes_on_disk: self.db.size_on_disk()?,
            ..StoreStats::default()
        };
        for domain in self.list_domains()? {
            stats.domains += 1;
            stats.keys += domain.key_count;
            stats.policies += domain.policy_count;
        }
        Ok(stats)
    }

    fn flush(&self) -> Result<(), StoreError> {
        self.db.flush()?;
        Ok(())
    }
}
