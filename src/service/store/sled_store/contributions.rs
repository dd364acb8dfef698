//! Contribution records (tag `B`): the hits one policy made at each key,
//! and the fold of a domain's records, in seq order, into its evidence.

use indexmap::IndexSet;

use super::codec::*;
use crate::service::store::StoreError;

/// `B` record encoding: a counted policy's contributions, its weight (f64)
/// once, then per key it counted at: the `key`, the number of hits (u16),
/// and per hit an action (u8) and how many of the policy's entries at the key
/// named it as tied-best (u32), ascending by action.
pub(crate) struct ContributionsWriter {
    buf: Vec<u8>,
}

const HIT_SIZE: usize = 5;

impl ContributionsWriter {
    pub(crate) fn new(weight: f64, entries: usize) -> Self {
        // One-value keys and one hit each: 9 + 2 + 5 bytes.
        let mut buf = Vec::with_capacity(8 + entries * 16);
        buf.extend_from_slice(&weight.to_le_bytes());
        ContributionsWriter { buf }
    }

    /// Appends one key's hits. `key` passed `Key::validate` and `hits` has at
    /// most 256 entries (one per action), so both fit their length fields.
    pub(crate) fn push(&mut self, key: &[i64], hits: &[(u8, u32)]) {
        let stored = push_key(&mut self.buf, key);
        debug_assert!(stored && hits.len() <= usize::from(u16::MAX));
        self.buf
            .extend_from_slice(&(hits.len() as u16).to_le_bytes());
        for &(action, multiplicity) in hits {
            self.buf.push(action);
            self.buf.extend_from_slice(&multiplicity.to_le_bytes());
        }
    }

    pub(crate) fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// A parsed `B` record: the weight, and its keys' hits read on iteration.
pub(crate) struct Contributions<'a> {
    pub weight: f64,
    rest: &'a [u8],
}

impl<'a> Contributions<'a> {
    pub(crate) fn parse(bytes: &'a [u8]) -> Result<Self, StoreError> {
        let (weight, rest) = bytes
            .split_first_chunk::<8>()
            .ok_or_else(|| corrupt("contributions", "truncated"))?;
        Ok(Contributions {
            weight: f64::from_le_bytes(*weight),
            rest,
        })
    }
}

/// Yields each key (still encoded) with its hits; stops after an error.
impl<'a> Iterator for Contributions<'a> {
    type Item = Result<(&'a [u8], Hits<'a>), StoreError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.rest.is_empty() {
            return None;
        }
        let item = split_key(self.rest).and_then(|(key, rest)| {
            let (count, rest) = rest
                .split_first_chunk::<2>()
                .ok_or_else(|| corrupt("contributions", "truncated"))?;
            let size = usize::from(u16::from_le_bytes(*count)) * HIT_SIZE;
            if rest.len() < size {
                return Err(corrupt("contributions", "truncated"));
            }
            let (hits, rest) = rest.split_at(size);
            self.rest = rest;
            Ok((key, Hits(hits)))
        });
        if item.is_err() {
            self.rest = &[];
        }
        Some(item)
    }
}

/// One key's hits in a `B` record, whole 5-byte chunks.
#[derive(Clone, Copy)]
pub(crate) struct Hits<'a>(&'a [u8]);

impl Hits<'_> {
    pub(crate) fn iter(self) -> impl Iterator<Item = (u8, u32)> {
        self.0.chunks_exact(HIT_SIZE).map(|hit| {
            let multiplicity = u32::from_le_bytes(hit[1..].try_into().expect("4 bytes"));
            (hit[0], multiplicity)
        })
    }
}

/// Eq. (5) once per entry: the weight is added `multiplicity` times rather
/// than multiplied, so that evidence folded from contributions in seq order
/// is bit for bit what applying the entries one by one gives
/// (`PriorTable::from_policies`), at submit, at open and at every
/// recomputation after a retraction.
pub(crate) fn add_hits(
    evidence: &mut [f64],
    weight: f64,
    hits: impl IntoIterator<Item = (u8, u32)>,
) -> Result<(), StoreError> {
    for (action, multiplicity) in hits {
        let slot = evidence
            .get_mut(usize::from(action))
            .ok_or_else(|| corrupt("contributions", "action out of range"))?;
        for _ in 0..multiplicity {
            *slot += weight;
        }
    }
    Ok(())
}

/// Evidence per key (counts without the pseudocount): a row of counts per
/// key, in one flat array, found by the key's values (foldhash, as
/// `PriorTable`: the keys are the server's own, SipHash's cost is not
/// needed). Rows are numbered in the order their keys were first counted
/// and keep their number until a key is removed, so that a submit applied
/// under the writer mutex names the rows it updates after its flush and
/// installs them without a second lookup.
pub(crate) struct Evidence {
    n_actions: usize,
    keys: IndexSet<Box<[i64]>, FoldHasher>,
    counts: Vec<f64>,
}

pub(crate) type FoldHasher = foldhash::fast::RandomState;

impl Evidence {
    pub(crate) fn new(n_actions: usize) -> Self {
        Evidence {
            n_actions,
            keys: IndexSet::default(),
            counts: Vec::new(),
        }
    }

    /// How many keys hold evidence.
    pub(crate) fn len(&self) -> usize {
        self.keys.len()
    }

    /// The row of `key`, if it holds evidence.
    pub(crate) fn row_of(&self, key: &[i64]) -> Option<usize> {
        self.keys.get_index_of(key)
    }

    pub(crate) fn row(&self, row: usize) -> &[f64] {
        &self.counts[row * self.n_actions..(row + 1) * self.n_actions]
    }

    pub(crate) fn get(&self, key: &[i64]) -> Option<&[f64]> {
        self.row_of(key).map(|row| self.row(row))
    }

    /// Replaces the counts of row `row`.
    pub(crate) fn set_row(&mut self, row: usize, counts: &[f64]) {
        let n = self.n_actions;
        self.counts[row * n..(row + 1) * n].copy_from_slice(counts);
    }

    /// Replaces the counts of `key`, adding it if it holds none.
    pub(crate) fn set(&mut self, key: Box<[i64]>, counts: &[f64]) {
        match self.keys.insert_full(key) {
            (row, false) => self.set_row(row, counts),
            (_, true) => self.counts.extend_from_slice(counts),
        }
    }

    /// The counts of `key`, a row of zeros added if it holds none.
    pub(crate) fn row_mut(&mut self, key: &[i64]) -> &mut [f64] {
        let row = match self.row_of(key) {
            Some(row) => row,
            None => {
                self.keys.insert(key.into());
                self.counts.resize(self.counts.len() + self.n_actions, 0.0);
                self.keys.len() - 1
            }
        };
        let n = self.n_actions;
        &mut self.counts[row * n..(row + 1) * n]
    }

    /// Removes `key`; the last row takes its place (its key's number changes).
    pub(crate) fn remove(&mut self, key: &[i64]) {
        if let Some((row, _)) = self.keys.swap_remove_full(key) {
            let n = self.n_actions;
            let last = self.counts.len() - n;
            self.counts.copy_within(last.., row * n);
            self.counts.truncate(last);
        }
    }

    pub(crate) fn iter(&self) -> impl Iterator<Item = (&[i64], &[f64])> {
        let rows = self.counts.chunks_exact(self.n_actions);
        self.keys.iter().map(|key| &**key).zip(rows)
    }
}

/// A domain's evidence folded from its `B` records, added in seq order.
pub(crate) struct Fold {
    pub evidence: Evidence,
    values: Vec<i64>,
}

impl Fold {
    pub(crate) fn new(n_actions: usize) -> Self {
        Fold {
            evidence: Evidence::new(n_actions),
            values: Vec::new(),
        }
    }

    pub(crate) fn add(&mut self, contributions: &[u8]) -> Result<(), StoreError> {
        let contributions = Contributions::parse(contributions)?;
        let weight = contributions.weight;
        for entry in contributions {
            let (key, hits) = entry?;
            decode_key_into(key, &mut self.values)?;
            // Decoded into a reused buffer: most keys are already present.
            add_hits(self.evidence.row_mut(&self.values), weight, hits.iter())?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::Evidence;

    #[test]
    fn removing_a_key_moves_the_last_row_into_its_place_and_keeps_every_other_key_its_counts() {
        let mut evidence = Evidence::new(2);
        for key in 0..4 {
            evidence.set(Box::new([key]), &[key as f64, 1.0]);
        }
        evidence.row_mut(&[1])[1] += 2.0;
        evidence.remove(&[1]);
        evidence.remove(&[9]);

        assert_eq!(evidence.len(), 3);
        assert_eq!(evidence.get(&[1]), None);
        for (key, counts) in [(0, [0.0, 1.0]), (2, [2.0, 1.0]), (3, [3.0, 1.0])] {
            assert_eq!(evidence.get(&[key]), Some(&counts[..]));
        }
        assert_eq!(evidence.row_of(&[3]), Some(1));
        let mut listed: Vec<_> = evidence
            .iter()
            .map(|(key, counts)| (key[0], counts[0]))
            .collect();
        listed.sort_by_key(|&(key, _)| key);
        assert_eq!(listed, [(0, 0.0), (2, 2.0), (3, 3.0)]);
    }
}
