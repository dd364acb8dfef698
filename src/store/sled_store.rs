//! [`PriorStore`] on an embedded sled database: one tree, prefixed keys
//! (see `codec` and `migrations/`).
//!
//! Evidence per key is kept ready to read, and next to it every policy's
//! contribution at that key, so that a retraction recomputes the touched keys
//! exactly from what remains instead of subtracting floats.
//!
//! Concurrency: per domain, a writer mutex serialises read-modify-write, and
//! a view lock lets a reader see one domain version across many keys; the
//! writer holds the view lock exclusively only while its batch is applied.
//! Durability: every change is one sled batch (atomic on recovery), flushed
//! (fsync) before the call returns.

mod codec;
mod layout;

use std::collections::HashMap;
use std::path::Path;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError, RwLock, RwLockReadGuard};
use std::time::{SystemTime, UNIX_EPOCH};

use sled::{Batch, Db, IVec};

use codec::{
    CONTRIBUTION, Contribution, DOMAIN, DOMAIN_DATA_TAGS, EVIDENCE, POLICY, POLICY_ID, POLICY_KEYS,
    PolicyRecord,
};
pub use layout::LAYOUT_VERSION;

use super::{PriorStore, StoreError, StoreStats};
use crate::model::{
    DomainName, DomainRecord, DomainSpec, KeyCounts, PolicyEntry, PolicyInfo, PolicySubmission,
    SubmitOutcome,
};
use crate::prior::{Key, PriorTable, Pseudocount};

impl From<sled::Error> for StoreError {
    fn from(error: sled::Error) -> Self {
        match error {
            sled::Error::Corruption { .. } => StoreError::Corrupt(error.to_string()),
            other => StoreError::Io(other.to_string()),
        }
    }
}

/// The locks of one domain name. Entries are never removed from the map, so
/// a domain deleted and created again keeps one set of locks.
#[derive(Default)]
struct DomainLocks {
    writer: Mutex<()>,
    view: RwLock<()>,
}

pub struct SledStore {
    db: Db,
    locks: Mutex<HashMap<DomainName, Arc<DomainLocks>>>,
}

// The locks guard no data, so a panic elsewhere cannot leave anything
// half-updated behind them: poisoning is ignored.
fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(PoisonError::into_inner)
}

fn read_view(locks: &DomainLocks) -> RwLockReadGuard<'_, ()> {
    locks.view.read().unwrap_or_else(PoisonError::into_inner)
}

impl SledStore {
    /// Opens (creating if need be) the store in directory `path`, migrating
    /// an older layout forward.
    pub fn open(path: &Path) -> Result<SledStore, StoreError> {
        Self::with_config(sled::Config::new().path(path))
    }

    /// A store in a fresh temporary directory, removed when dropped.
    pub fn temporary() -> Result<SledStore, StoreError> {
        Self::with_config(sled::Config::new().temporary(true))
    }

    fn with_config(config: sled::Config) -> Result<SledStore, StoreError> {
        let db = config.open()?;
        layout::prepare(&db)?;
        Ok(SledStore {
            db,
            locks: Mutex::default(),
        })
    }

    fn locks(&self, name: &DomainName) -> Arc<DomainLocks> {
        Arc::clone(lock(&self.locks).entry(name.clone()).or_default())
    }

    fn find_domain(&self, name: &DomainName) -> Result<Option<DomainRecord>, StoreError> {
        self.db
            .get(codec::domain_key(name))?
            .map(|bytes| codec::decode_domain(&bytes))
            .transpose()
    }

    fn domain(&self, name: &DomainName) -> Result<DomainRecord, StoreError> {
        self.find_domain(name)?
            .ok_or_else(|| StoreError::DomainNotFound(name.to_string()))
    }

    fn policy(&self, name: &DomainName, seq: u64) -> Result<PolicyRecord, StoreError> {
        let mut key = codec::domain_prefix(POLICY, name);
        key.extend_from_slice(&codec::seq_bytes(seq));
        let bytes = self
            .db
            .get(&key)?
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

    /// Publishes a writer's batch: readers of the domain wait while it is
    /// applied, so they never see part of it. Durable once this returns.
    fn commit(&self, locks: &DomainLocks, batch: Batch) -> Result<(), StoreError> {
        {
            let _view = locks.view.write().unwrap_or_else(PoisonError::into_inner);
            self.db.apply_batch(batch)?;
        }
        self.flush()
    }

    fn put_policy(batch: &mut Batch, name: &DomainName, policy: &PolicyRecord) {
        let mut key = codec::domain_prefix(POLICY, name);
        key.extend_from_slice(&codec::seq_bytes(policy.seq));
        batch.insert(key, policy.encode());
    }
}

/// A policy's entries grouped by key: for each distinct key (in first-seen
/// order), its tied-best actions with how many entries named each.
struct Aggregate<'a> {
    keys: Vec<&'a Key>,
    /// (key index, action), sorted: runs give the multiplicities.
    hits: Vec<(u32, u8)>,
}

impl<'a> Aggregate<'a> {
    /// Groups the entries, refusing what would break the store's invariants
    /// (the rest of validation happened before the store).
    fn new(entries: &'a [PolicyEntry], n_actions: usize) -> Result<Self, StoreError> {
        let mut index: HashMap<&Key, u32> = HashMap::with_capacity(entries.len());
        let mut keys = Vec::with_capacity(entries.len());
        let mut hits = Vec::with_capacity(entries.len());
        for (i, entry) in entries.iter().enumerate() {
            entry.key.validate().map_err(|e| invalid(i, e))?;
            let k = *index.entry(&entry.key).or_insert_with(|| {
                keys.push(&entry.key);
                keys.len() as u32 - 1
            });
            for &action in &entry.best_actions {
                if action >= n_actions {
                    return Err(invalid(
                        i,
                        format!("action {action} is out of range for {n_actions} actions"),
                    ));
                }
                // n_actions <= 256, checked when the domain record was read.
                hits.push((k, action as u8));
            }
        }
        hits.sort_unstable();
        Ok(Aggregate { keys, hits })
    }

    /// Each touched key with its (action, multiplicity) runs.
    fn per_key(&self) -> impl Iterator<Item = (&'a Key, impl Iterator<Item = (u8, u32)>)> {
        self.hits.chunk_by(|a, b| a.0 == b.0).map(|run| {
            let key = self.keys[run[0].0 as usize];
            let actions = run
                .chunk_by(|a, b| a.1 == b.1)
                .map(|same| (same[0].1, same.len() as u32));
            (key, actions)
        })
    }
}

fn invalid(entry: usize, problem: impl std::fmt::Display) -> StoreError {
    StoreError::InvalidSubmission(format!("entries[{entry}]: {problem}"))
}

fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

impl PriorStore for SledStore {
    fn create_domain(&self, spec: DomainSpec) -> Result<(DomainRecord, bool), StoreError> {
        let locks = self.locks(&spec.name);
        let _writer = lock(&locks.writer);
        if let Some(existing) = self.find_domain(&spec.name)? {
            return if existing.spec.same_definition(&spec) {
                Ok((existing, false))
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
        self.db.insert(
            codec::domain_key(&record.spec.name),
            codec::encode_domain(&record),
        )?;
        self.flush()?;
        Ok((record, true))
    }

    fn get_domain(&self, name: &DomainName) -> Result<DomainRecord, StoreError> {
        self.domain(name)
    }

    fn list_domains(&self) -> Result<Vec<DomainRecord>, StoreError> {
        self.db
            .scan_prefix([DOMAIN])
            .map(|item| codec::decode_domain(&item?.1))
            .collect()
    }

    fn delete_domain(&self, name: &DomainName) -> Result<(), StoreError> {
        let locks = self.locks(name);
        let _writer = lock(&locks.writer);
        self.domain(name)?;
        let mut batch = Batch::default();
        batch.remove(codec::domain_key(name));
        for tag in DOMAIN_DATA_TAGS {
            for key in self.db.scan_prefix(codec::domain_prefix(tag, name)).keys() {
                batch.remove(key?);
            }
        }
        self.commit(&locks, batch)
    }

    fn submit_policy(&self, policy: PolicySubmission) -> Result<SubmitOutcome, StoreError> {
        let name = &policy.domain;
        let locks = self.locks(name);
        let _writer = lock(&locks.writer);
        let mut domain = self.domain(name)?;

        if let Some(seq) = self.policy_seq(name, &policy.policy_id)? {
            let stored = self.policy(name, seq)?;
            return if stored.retracted {
                Err(StoreError::PolicyRetracted {
                    domain: name.to_string(),
                    policy_id: policy.policy_id,
                })
            } else if stored.fingerprint != policy.fingerprint {
                Err(StoreError::PolicyConflict {
                    domain: name.to_string(),
                    policy_id: policy.policy_id,
                })
            } else {
                // The first submission may still be flushing on its thread.
                self.flush()?;
                Ok(SubmitOutcome {
                    duplicate: true,
                    ..stored.first_outcome()
                })
            };
        }

        if !(policy.weight.is_finite() && policy.weight > 0.0) {
            return Err(StoreError::InvalidSubmission(format!(
                "weight must be finite and positive, got {}",
                policy.weight
            )));
        }
        let n_actions = domain.spec.n_actions();
        let aggregate = Aggregate::new(&policy.entries, n_actions)?;
        let seq = domain.version + 1;

        let mut batch = Batch::default();
        let mut evidence = vec![0.0; n_actions];
        let mut touched_keys = Vec::new();
        let evidence_prefix = codec::domain_prefix(EVIDENCE, name);
        let contribution_prefix = codec::domain_prefix(CONTRIBUTION, name);
        for (key, hits) in aggregate.per_key() {
            let start = touched_keys.len();
            codec::push_key(&mut touched_keys, key);
            let key_bytes = &touched_keys[start..];

            let mut evidence_key = evidence_prefix.clone();
            evidence_key.extend_from_slice(key_bytes);
            match self.db.get(&evidence_key)? {
                Some(bytes) => codec::decode_evidence_into(&bytes, &mut evidence)?,
                None => {
                    evidence.fill(0.0);
                    domain.key_count += 1;
                }
            }

            let mut contribution = Vec::with_capacity(8 + 5 * n_actions.min(4));
            Contribution::encode(&mut contribution, policy.weight, hits);
            Contribution::parse(&contribution)?.add_to(&mut evidence)?;

            let mut contribution_key = contribution_prefix.clone();
            contribution_key.extend_from_slice(key_bytes);
            contribution_key.extend_from_slice(&codec::seq_bytes(seq));
            batch.insert(evidence_key, codec::encode_evidence(&evidence));
            batch.insert(contribution_key, contribution);
        }

        let mut keys_key = codec::domain_prefix(POLICY_KEYS, name);
        keys_key.extend_from_slice(&codec::seq_bytes(seq));
        batch.insert(keys_key, touched_keys);
        let mut id_key = codec::domain_prefix(POLICY_ID, name);
        id_key.extend_from_slice(policy.policy_id.as_bytes());
        batch.insert(id_key, &seq.to_le_bytes());
        let record = PolicyRecord {
            seq,
            policy_id: policy.policy_id,
            weight: policy.weight,
            label: policy.label,
            fingerprint: policy.fingerprint,
            entry_count: policy.entries.len() as u64,
            submitted_at_ms: now_ms(),
            retracted: false,
        };
        Self::put_policy(&mut batch, name, &record);
        domain.version = seq;
        domain.policy_count += 1;
        batch.insert(codec::domain_key(name), codec::encode_domain(&domain));

        self.commit(&locks, batch)?;
        Ok(record.first_outcome())
    }

    fn retract_policy(&self, name: &DomainName, policy_id: &str) -> Result<u64, StoreError> {
        let locks = self.locks(name);
        let _writer = lock(&locks.writer);
        let mut domain = self.domain(name)?;
        let seq = self
            .policy_seq(name, policy_id)?
            .ok_or_else(|| StoreError::PolicyNotFound {
                domain: name.to_string(),
                policy_id: policy_id.to_owned(),
            })?;
        let mut policy = self.policy(name, seq)?;
        if policy.retracted {
            self.flush()?;
            return Ok(domain.version);
        }

        let mut keys_key = codec::domain_prefix(POLICY_KEYS, name);
        keys_key.extend_from_slice(&codec::seq_bytes(seq));
        let touched: IVec = self
            .db
            .get(&keys_key)?
            .ok_or_else(|| codec::corrupt("policy keys", format!("seq {seq} has none")))?;

        let mut batch = Batch::default();
        batch.remove(keys_key);
        let mut evidence = vec![0.0; domain.spec.n_actions()];
        let evidence_prefix = codec::domain_prefix(EVIDENCE, name);
        let contribution_prefix = codec::domain_prefix(CONTRIBUTION, name);
        let mut rest: &[u8] = &touched;
        while !rest.is_empty() {
            let (_, tail) = codec::split_key(rest)?;
            let key_bytes = &rest[..rest.len() - tail.len()];
            rest = tail;

            // Fold the remaining contributions in seq order, as submit did.
            let mut prefix = contribution_prefix.clone();
            prefix.extend_from_slice(key_bytes);
            evidence.fill(0.0);
            let mut remaining = false;
            for item in self.db.scan_prefix(&prefix) {
                let (key, value) = item?;
                if key.len() != prefix.len() + 8 {
                    return Err(codec::corrupt("contribution key", "bad length"));
                }
                if codec::seq_suffix(&key)? == seq {
                    batch.remove(key);
                } else {
                    Contribution::parse(&value)?.add_to(&mut evidence)?;
                    remaining = true;
                }
            }

            let mut evidence_key = evidence_prefix.clone();
            evidence_key.extend_from_slice(key_bytes);
            if remaining {
                batch.insert(evidence_key, codec::encode_evidence(&evidence));
            } else {
                batch.remove(evidence_key);
                domain.key_count = domain.key_count.saturating_sub(1);
            }
        }

        policy.retracted = true;
        Self::put_policy(&mut batch, name, &policy);
        domain.version += 1;
        domain.policy_count = domain.policy_count.saturating_sub(1);
        batch.insert(codec::domain_key(name), codec::encode_domain(&domain));
        self.commit(&locks, batch)?;
        Ok(domain.version)
    }

    fn list_policies(&self, name: &DomainName) -> Result<Vec<PolicyInfo>, StoreError> {
        let locks = self.locks(name);
        let _view = read_view(&locks);
        self.domain(name)?;
        self.db
            .scan_prefix(codec::domain_prefix(POLICY, name))
            .map(|item| {
                let (key, value) = item?;
                Ok(PolicyRecord::decode(codec::seq_suffix(&key)?, &value)?.info())
            })
            .collect()
    }

    fn get_counts(
        &self,
        name: &DomainName,
        keys: &[Key],
    ) -> Result<(u64, Vec<KeyCounts>), StoreError> {
        let locks = self.locks(name);
        let _view = read_view(&locks);
        let domain = self.domain(name)?;
        let alpha0 = domain.spec.pseudocount;
        let n_actions = domain.spec.n_actions();
        let mut evidence_key = codec::domain_prefix(EVIDENCE, name);
        let prefix_len = evidence_key.len();
        let counts = keys
            .iter()
            .map(|key| {
                evidence_key.truncate(prefix_len);
                let stored = if codec::push_key(&mut evidence_key, key) {
                    self.db.get(&evidence_key)?
                } else {
                    None
                };
                let mut counts = vec![0.0; n_actions];
                if let Some(bytes) = &stored {
                    codec::decode_evidence_into(bytes, &mut counts)?;
                }
                for count in &mut counts {
                    *count += alpha0;
                }
                Ok(KeyCounts {
                    key: key.clone(),
                    counts,
                    observed: stored.is_some(),
                })
            })
            .collect::<Result<_, StoreError>>()?;
        Ok((domain.version, counts))
    }

    fn snapshot(&self, name: &DomainName) -> Result<(DomainRecord, PriorTable), StoreError> {
        let locks = self.locks(name);
        let _view = read_view(&locks);
        let domain = self.domain(name)?;
        let n_actions = domain.spec.n_actions();
        let prefix = codec::domain_prefix(EVIDENCE, name);
        let evidence = self
            .db
            .scan_prefix(&prefix)
            .map(|item| {
                let (key, value) = item?;
                let mut evidence = vec![0.0; n_actions];
                codec::decode_evidence_into(&value, &mut evidence)?;
                Ok((codec::whole_key(&key[prefix.len()..])?, evidence))
            })
            .collect::<Result<Vec<_>, StoreError>>()?;
        let table = PriorTable::from_evidence(
            n_actions,
            &Pseudocount::Uniform(domain.spec.pseudocount),
            evidence,
            domain.policy_count,
        )
        .map_err(|e| codec::corrupt("domain record", e))?;
        Ok((domain, table))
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
