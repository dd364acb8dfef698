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
/// evidence of every key it touched (one row of `counts` per target).
pub(super) struct Change {
    pub record: DomainRecord,
    pub targets: Vec<Target>,
    pub counts: Vec<f64>,
}

/// Where a touched key's new evidence goes. Rows keep their numbers while
/// changes are pending: only a retraction removes keys, and it installs
/// every pending change first.
pub(super) enum Target {
    /// A row of the installed evidence.
    Row(usize),
    /// A key the installed evidence did not hold when the change was applied.
    New(Box<[i64]>),
}

/// The latest evidence of the keys pending changes touched, found as the
/// installed evidence finds them: by row, or by key for keys it lacks.
#[derive(Default)]
pub(super) struct Applied<'a> {
    rows: HashMap<usize, &'a [f64], FoldHasher>,
    new: HashMap<&'a [i64], &'a [f64], FoldHasher>,
}

impl Applied<'_> {
    /// The latest pending evidence of `key`, at `row` of the installed evidence if it has one.
    pub fn get(&self, row: Option<usize>, key: &[i64]) -> Option<&[f64]> {
        match row {
            Some(row) => self.rows.get(&row).copied(),
            None => self.new.get(key).copied(),
        }
    }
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

    /// The latest evidence of every key a pending change touched, found
    /// through `installed`: a key new to an earlier change may have been
    /// installed since.
    pub fn applied<'a>(&'a self, installed: &Evidence) -> Applied<'a> {
        let mut latest = Applied::default();
        for change in &self.changes {
            let rows = change.counts.chunks_exact(change.record.spec.n_actions());
            for (target, counts) in change.targets.iter().zip(rows) {
                match target {
                    Target::Row(row) => latest.rows.insert(*row, counts),
                    Target::New(key) => match installed.row_of(key) {
                        Some(row) => latest.rows.insert(row, counts),
                        None => latest.new.insert(key, counts),
                    },
                };
            }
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
                targets,
                counts,
            } = self.changes.pop_front().expect("checked");
            let state = state.as_mut().expect("a pending change keeps its domain");
            install(
                &mut state.evidence,
                targets,
                &counts,
                record.spec.n_actions(),
            );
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

fn install(evidence: &mut Evidence, targets: Vec<Target>, counts: &[f64], n_actions: usize) {
    for (target, counts) in targets.into_iter().zip(counts.chunks_exact(n_actions)) {
        match target {
            Target::Row(row) => evidence.set_row(row, counts),
            // An earlier pending change may have added the key meanwhile.
            Target::New(key) => evidence.set(key, counts),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::prior::KeyKind;
    use crate::service::model::{DomainName, DomainSpec};

    fn record(version: u64) -> DomainRecord {
        DomainRecord {
            spec: DomainSpec {
                name: DomainName::parse("domain", "d").unwrap(),
                actions: vec!["left".into(), "right".into()],
                key_kind: KeyKind::State,
                feature_names: Vec::new(),
                pseudocount: 1.0,
                key_scheme: "custom".into(),
                description: String::new(),
                key_width: None,
            },
            version,
            policy_count: version,
            key_count: 1,
        }
    }

    fn new_key(version: u64, counts: [f64; 2]) -> Change {
        Change {
            record: record(version),
            targets: vec![Target::New(Box::new([7]))],
            counts: counts.to_vec(),
        }
    }

    #[test]
    fn a_key_new_to_two_pending_changes_reads_the_later_once_the_earlier_is_installed() {
        let mut state = Some(DomainState {
            record: record(0),
            evidence: Evidence::new(2),
        });
        let mut pending = Pending::default();
        pending.push(new_key(1, [1.0, 0.0]));
        pending.push(new_key(2, [2.0, 0.0]));

        let installed = &state.as_ref().unwrap().evidence;
        assert_eq!(
            pending.applied(installed).get(None, &[7]),
            Some(&[2.0, 0.0][..])
        );

        pending.install(1, &mut state);
        let installed = &state.as_ref().unwrap().evidence;
        let row = installed.row_of(&[7]);
        assert_eq!(installed.get(&[7]), Some(&[1.0, 0.0][..]));
        assert_eq!(
            pending.applied(installed).get(row, &[7]),
            Some(&[2.0, 0.0][..])
        );

        pending.install(2, &mut state);
        assert_eq!(state.unwrap().evidence.get(&[7]), Some(&[2.0, 0.0][..]));
    }
}
