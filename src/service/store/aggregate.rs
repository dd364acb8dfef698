//! A policy's entries grouped by key, as every backend counts them.

use std::collections::HashMap;

use super::StoreError;
use crate::engine::prior::{validate_key, validate_weight};
use crate::service::model::PolicyEntries;

/// A policy's entries grouped by key: for each distinct key (in first-seen
/// order), its tied-best actions with how many entries named each.
pub(crate) struct Aggregate<'a> {
    pub(crate) keys: Vec<&'a [i64]>,
    /// How many values each key holds (None for no entry).
    pub(crate) key_width: Option<usize>,
    /// (key index, action), sorted: runs give the multiplicities.
    hits: Vec<(u32, u8)>,
}

impl<'a> Aggregate<'a> {
    /// Groups the entries, refusing what would break the store's invariants
    /// (the rest of validation happened before the store): among them keys
    /// of another width than `key_width`, the domain's, or while it has none
    /// the first entry's.
    pub(crate) fn new(
        entries: &'a PolicyEntries,
        n_actions: usize,
        key_width: Option<usize>,
    ) -> Result<Self, StoreError> {
        let mut index: HashMap<&[i64], u32, foldhash::fast::RandomState> =
            HashMap::with_capacity_and_hasher(entries.len(), Default::default());
        let mut keys = Vec::with_capacity(entries.len());
        let mut hits = Vec::with_capacity(entries.len());
        let mut width = key_width;
        for (i, (key, best_actions)) in entries.iter().enumerate() {
            validate_key(key).map_err(|e| invalid(i, e))?;
            match *width.get_or_insert(key.len()) {
                w if w == key.len() => {}
                w => {
                    return Err(invalid(
                        i,
                        format!(
                            "key has {} values but the domain's keys have {w}",
                            key.len()
                        ),
                    ));
                }
            }
            let k = *index.entry(key).or_insert_with(|| {
                keys.push(key);
                keys.len() as u32 - 1
            });
            for &action in best_actions {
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
        Ok(Aggregate {
            keys,
            key_width: width.filter(|_| !entries.is_empty()),
            hits,
        })
    }

    /// Each touched key with its (action, multiplicity) runs, written into
    /// `buf` (reused across keys).
    pub(crate) fn for_each_key(
        &self,
        buf: &mut Vec<(u8, u32)>,
        mut visit: impl FnMut(&'a [i64], &[(u8, u32)]) -> Result<(), StoreError>,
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

/// Refuses a weight eq. (5) cannot count with.
pub(crate) fn check_weight(weight: f64) -> Result<(), StoreError> {
    validate_weight(weight)
        .map(drop)
        .map_err(|e| StoreError::InvalidSubmission(format!("weight: {e}")))
}

fn invalid(entry: usize, problem: impl std::fmt::Display) -> StoreError {
    StoreError::InvalidSubmission(format!("entries[{entry}]: {problem}"))
}
