//! Contribution records (tag `B`): the hits one policy made at each key,
//! and the fold of a domain's records, in seq order, into its evidence.

use super::codec::*;
use crate::engine::prior::Key;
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
    pub(crate) fn push(&mut self, key: &Key, hits: &[(u8, u32)]) {
        let stored = push_key(&mut self.buf, key.values());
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

/// Evidence per key (counts without the pseudocount), keyed by the key's
/// values so that a `&Key` looks up without cloning; foldhash, as
/// `PriorTable`: the keys are the server's own, SipHash's cost is not needed.
pub(crate) type Evidence = std::collections::HashMap<Box<[i64]>, Box<[f64]>, FoldHasher>;
pub(crate) type FoldHasher = foldhash::fast::RandomState;

/// A domain's evidence folded from its `B` records, added in seq order.
pub(crate) struct Fold {
    pub evidence: Evidence,
    n_actions: usize,
    values: Vec<i64>,
}

impl Fold {
    pub(crate) fn new(n_actions: usize) -> Self {
        Fold {
            evidence: Evidence::default(),
            n_actions,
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
            let slot = match self.evidence.get_mut(self.values.as_slice()) {
                Some(slot) => slot,
                None => self
                    .evidence
                    .entry(self.values.as_slice().into())
                    .or_insert_with(|| vec![0.0; self.n_actions].into()),
            };
            add_hits(slot, weight, hits.iter())?;
        }
        Ok(())
    }
}
