//! `actionpriors.v1.Priors` answers from the model: priors, listed or
//! packed, and policies.

use super::{push_f64s, push_i64s, timestamp};
use crate::engine::prior::{Key, PriorTable, Sampler, SamplingError, mean};
use crate::service::grpc::proto;
use crate::service::model::{KeyCounts, PolicyInfo};
use crate::service::store::KeyRows;

impl From<Key> for proto::Key {
    fn from(key: Key) -> Self {
        proto::Key { values: key.0 }
    }
}

impl From<PolicyInfo> for proto::PolicyInfo {
    fn from(info: PolicyInfo) -> Self {
        proto::PolicyInfo {
            policy_id: info.policy_id,
            weight: info.weight,
            label: info.label,
            entry_count: info.entry_count,
            submitted_at: Some(timestamp(info.submitted_at_ms)),
            retracted: info.retracted,
        }
    }
}

/// The prior at a key, without a draw.
impl From<KeyCounts> for proto::Prior {
    fn from(counts: KeyCounts) -> Self {
        proto::Prior {
            probabilities: mean(&counts.counts),
            key: Some(counts.key.into()),
            counts: counts.counts,
            observed: counts.observed,
            sample: Vec::new(),
            evidence: Vec::new(),
        }
    }
}

/// A packed GetPriors answer, filled one key at a time in the order of its
/// keys, with a Dirichlet draw per key when a sampler is given.
pub struct PackedAnswer {
    block: PackedBlock,
    sampler: Option<Sampler>,
    failed: Option<SamplingError>,
}

impl PackedAnswer {
    /// For `keys`, whose bytes (`column`) the answer sends back.
    pub fn new(
        keys: &KeyRows,
        column: Vec<u8>,
        n_actions: usize,
        sampler: Option<Sampler>,
    ) -> Self {
        let mut block = PackedBlock::new(0, n_actions, keys.width(), 0);
        block.0.keys = column;
        block.0.counts.reserve_exact(8 * n_actions * keys.len());
        block.0.observed.reserve_exact(keys.len());
        if sampler.is_some() {
            block.0.samples.reserve_exact(8 * n_actions * keys.len());
        }
        PackedAnswer {
            block,
            sampler,
            failed: None,
        }
    }

    /// The next key's counts.
    pub fn push(&mut self, counts: &[f64], observed: bool) {
        self.block.push_counts(counts, observed);
        if let (Some(sampler), None) = (&mut self.sampler, &self.failed) {
            match sampler.dirichlet(counts) {
                Ok(sample) => push_f64s(&mut self.block.0.samples, &sample),
                Err(error) => self.failed = Some(error),
            }
        }
    }

    /// The block, read at `domain_version`, or the first draw that failed.
    pub fn finish(self, domain_version: u64) -> Result<proto::PackedPriors, SamplingError> {
        match self.failed {
            Some(error) => Err(error),
            None => Ok(proto::PackedPriors {
                domain_version,
                ..self.block.0
            }),
        }
    }
}

/// A [`proto::PackedPriors`] being filled one key at a time.
struct PackedBlock(proto::PackedPriors);

impl PackedBlock {
    fn new(domain_version: u64, n_actions: usize, key_width: usize, keys: usize) -> Self {
        PackedBlock(proto::PackedPriors {
            domain_version,
            n_actions: n_actions as u32,
            key_width: key_width as u32,
            keys: Vec::with_capacity(8 * key_width * keys),
            counts: Vec::with_capacity(8 * n_actions * keys),
            observed: Vec::with_capacity(keys),
            samples: Vec::new(),
            evidence: Vec::new(),
        })
    }

    fn push(&mut self, key: &Key, counts: &[f64], observed: bool) {
        push_i64s(&mut self.0.keys, &key.0);
        self.push_counts(counts, observed);
    }

    fn push_counts(&mut self, counts: &[f64], observed: bool) {
        push_f64s(&mut self.0.counts, counts);
        self.0.observed.push(u8::from(observed));
    }
}

/// Keys per ExportPackedPriors block at most: about 1 MiB of columns for
/// keys of 2 values and 6 actions, well under a client's default 4 MiB.
const EXPORT_BLOCK_KEYS: usize = 8192;

/// Every key holding evidence, in key order, with its evidence as stored:
/// blocks of at most [`EXPORT_BLOCK_KEYS`] keys, a new one wherever the key
/// width changes; one empty block for a domain without evidence.
pub fn exported_packed_priors(domain_version: u64, table: &PriorTable) -> Vec<proto::PackedPriors> {
    let n_actions = table.n_actions();
    let mut blocks: Vec<PackedBlock> = Vec::new();
    for (key, evidence) in sorted_evidence(table) {
        let width = key.0.len() as u32;
        let block = match blocks.last_mut() {
            Some(last)
                if last.0.key_width == width && last.0.observed.len() < EXPORT_BLOCK_KEYS =>
            {
                last
            }
            _ => {
                blocks.push(PackedBlock::new(domain_version, n_actions, key.0.len(), 0));
                blocks.last_mut().expect("just pushed")
            }
        };
        block.push(key, &table.counts(key), true);
        push_f64s(&mut block.0.evidence, evidence);
    }
    if blocks.is_empty() {
        // Still tells the version and the action count.
        blocks.push(PackedBlock::new(domain_version, n_actions, 0, 0));
    }
    blocks.into_iter().map(|block| block.0).collect()
}

/// Every key holding evidence, in key order, with its evidence as stored.
pub fn exported_priors(table: &PriorTable) -> Vec<proto::Prior> {
    sorted_evidence(table)
        .into_iter()
        .map(|(key, evidence)| proto::Prior {
            counts: table.counts(key),
            probabilities: table.probabilities(key),
            key: Some(key.clone().into()),
            observed: true,
            sample: Vec::new(),
            evidence: evidence.to_vec(),
        })
        .collect()
}

fn sorted_evidence(table: &PriorTable) -> Vec<(&Key, &[f64])> {
    let mut evidence: Vec<_> = table.evidence().collect();
    evidence.sort_unstable_by_key(|&(key, _)| key);
    evidence
}
