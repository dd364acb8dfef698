//! Group commit: submissions applied to sled but not yet flushed, kept
//! beside the state readers see. A writer applies its batch under the
//! domain's writer mutex, reading the latest evidence through these pending
//! changes, then flushes without the mutex: writers whose batches are
//! applied meanwhile share that flush (sled makes durable everything applied
//! before a flush). After its flush a writer installs, in order, every
//! change up to its own: a later flush covers the earlier batches too.

use std::collections::{HashMap, VecDeque};

use super::DomainState;
use super::contributions::{Evidence, FoldHasher};
use crate::service::model::DomainRecord;

/// The changes applied and not yet visible, oldest first.
#[derive(Default)]
pub(super) struct Pending {
    changes: VecDeque<Change>,
}

/// One submission's effect: the domain's record after it and the new
/// evidence of every key it touched (one row of `counts` per key).
pub(super) struct Change {
    pub record: DomainRecord,
    pub keys: Vec<Box<[i64]>>,
    pub counts: Vec<f64>,
}

impl Pending {
    pub fn is_empty(&self) -> bool {
        self.changes.is_empty()
    }

    /// The record after the latest pending change, if any.
    pub fn record(&self) -> Option<&DomainRecord> {
        self.changes.back().map(|change| &change.record)
    }

    pub fn push(&mut self, change: Change) {
        self.changes.push_back(change);
    }

    /// The latest evidence of every key a pending change touched.
    pub fn evidence(&self) -> HashMap<&[i64], &[f64], FoldHasher> {
        let mut latest = HashMap::default();
        for change in &self.changes {
            let n_actions = change.record.spec.n_actions();
            let rows = change.counts.chunks_exact(n_actions);
            latest.extend(change.keys.iter().map(|key| &**key).zip(rows));
        }
        latest
    }

    /// Moves every change up to domain version `version` into `state`, in
    /// order.
    pub fn install(&mut self, version: u64, state: &mut Option<DomainState>) {
        while self
            .changes
            .front()
            .is_some_and(|change| change.record.version <= version)
        {
            let Change {
                record,
                keys,
                counts,
            } = self.changes.pop_front().expect("checked");
            let state = state.as_mut().expect("a pending change keeps its domain");
            install(&mut state.evidence, keys, &counts, record.spec.n_actions());
            state.record = record;
        }
    }

    /// Whether a change up to `version` waits to be installed.
    pub fn holds_up_to(&self, version: u64) -> bool {
        self.changes
            .front()
            .is_some_and(|change| change.record.version <= version)
    }
}

fn install(evidence: &mut Evidence, keys: Vec<Box<[i64]>>, counts: &[f64], n_actions: usize) {
    for (key, counts) in keys.into_iter().zip(counts.chunks_exact(n_actions)) {
        match evidence.get_mut(&key) {
            Some(slot) => slot.copy_from_slice(counts),
            None => {
                evidence.insert(key, counts.into());
            }
        }
    }
}
