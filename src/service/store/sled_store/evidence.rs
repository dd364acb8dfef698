//! A domain's evidence in memory: folded from its contribution records when
//! the store opens, and a submission's entries grouped by key before they
//! are added to it.

use std::collections::HashMap;

use sled::Db;

use super::codec::{self, CONTRIBUTIONS, Contributions};
use crate::engine::prior::Key;
use crate::service::model::{DomainRecord, PolicyEntry};
use crate::service::store::StoreError;

/// Evidence per key (counts without the pseudocount), keyed by the key's
/// values so that a `&Key` looks up without cloning.
pub(super) type Evidence = HashMap<Box<[i64]>, Box<[f64]>>;

/// What readers of an existing domain see.
pub(super) struct DomainState {
    pub(super) record: DomainRecord,
    pub(super) evidence: Evidence,
}

/// Folds a domain's `B` records in seq order into its evidence, checking the
/// record's figures against the result.
pub(super) fn load(db: &Db, record: DomainRecord) -> Result<DomainState, StoreError> {
    let n_actions = record.spec.n_actions();
    let mut evidence = Evidence::new();
    let mut policies = 0;
    let mut values = Vec::new();
    for item in db.scan_prefix(codec::domain_prefix(CONTRIBUTIONS, &record.spec.name)) {
        let bytes = item?.1;
        let contributions = Contributions::parse(&bytes)?;
        let weight = contributions.weight;
        for entry in contributions {
            let (key, hits) = entry?;
            codec::decode_key_into(key, &mut values)?;
            // Decoded into a reused buffer: most keys are already present.
            let slot = match evidence.get_mut(values.as_slice()) {
                Some(slot) => slot,
                None => evidence
                    .entry(values.as_slice().into())
                    .or_insert_with(|| vec![0.0; n_actions].into()),
            };
            codec::add_hits(slot, weight, hits.iter())?;
        }
        policies += 1;
    }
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

/// A policy's entries grouped by key: for each distinct key (in first-seen
/// order), its tied-best actions with how many entries named each.
pub(super) struct Aggregate<'a> {
    pub(super) keys: Vec<&'a Key>,
    /// (key index, action), sorted: runs give the multiplicities.
    hits: Vec<(u32, u8)>,
}

impl<'a> Aggregate<'a> {
    /// Groups the entries, refusing what would break the store's invariants
    /// (the rest of validation happened before the store).
    pub(super) fn new(entries: &'a [PolicyEntry], n_actions: usize) -> Result<Self, StoreError> {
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

    /// Each touched key with its (action, multiplicity) runs, written into
    /// `buf` (reused across keys).
    pub(super) fn for_each_key(
        &self,
        buf: &mut Vec<(u8, u32)>,
        mut visit: impl FnMut(&'a Key, &[(u8, u32)]) -> Result<(), StoreError>,
    ) -> Result<(), StoreError> {
        for run in self.hits.chunk_by(|a, b| a.0 == b.0) {
            buf.clear();
            buf.extend(
                run.chunk_by(|a, b| a.1 == b.1)
                    .map(|same| (same[0].1, same.len() as u32)),
            );
            visit(self.keys[run[0].0 as usize], buf)?;
        }
        Ok(())
    }
}

fn invalid(entry: usize, problem: impl std::fmt::Display) -> StoreError {
    StoreError::InvalidSubmission(format!("entries[{entry}]: {problem}"))
}
