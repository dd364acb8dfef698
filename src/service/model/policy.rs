//! The one canonical fingerprint of a submission, and the one way a greedy
//! policy (tied-best actions per key, from a learner's Q table) becomes a
//! submission: the runner's contributions and the sessions' commits.

use sha2::{Digest, Sha256};

use super::{DomainName, DomainSpec, PolicyEntries, PolicySubmission, ValidationError};
use crate::engine::prior::{DEFAULT_TIE_TOLERANCE, Key, normalise_best_actions, validate_weight};

/// SHA-256 over a canonical encoding of what a SubmitPolicy request counts:
/// the weight and the tie tolerance after defaulting, then every entry as
/// sent (Q values by their bits); or of what a SubmitTrajectory request
/// counts, under its own prefix so that no trajectory is taken for a policy:
/// the weight after defaulting, the normalisation, then every step. Each
/// sequence is length-prefixed so that no two requests share an encoding.
pub struct Fingerprint {
    hasher: Sha256,
    /// The encoding not yet hashed: one update per few kilobytes rather
    /// than per value (the digest is the same).
    pending: Vec<u8>,
}

/// Bytes gathered before they are hashed.
const FINGERPRINT_CHUNK: usize = 4096;

impl Fingerprint {
    pub fn new(weight: f64, tolerance: f64, entries: usize) -> Self {
        let mut fingerprint = Fingerprint::with_prefix(b"actionpriors.v1.SubmitPolicy\0");
        fingerprint.put(&weight.to_bits().to_le_bytes());
        fingerprint.put(&tolerance.to_bits().to_le_bytes());
        fingerprint.put(&(entries as u64).to_le_bytes());
        fingerprint
    }

    /// A trajectory's, `normalisation` its code in the request.
    pub fn trajectory(weight: f64, normalisation: i32, steps: usize) -> Self {
        let mut fingerprint = Fingerprint::with_prefix(b"actionpriors.v1.SubmitTrajectory\0");
        fingerprint.put(&weight.to_bits().to_le_bytes());
        fingerprint.put(&normalisation.to_le_bytes());
        fingerprint.put(&(steps as u64).to_le_bytes());
        fingerprint
    }

    fn with_prefix(prefix: &[u8]) -> Self {
        let mut fingerprint = Fingerprint {
            hasher: Sha256::new(),
            pending: Vec::with_capacity(2 * FINGERPRINT_CHUNK),
        };
        fingerprint.put(prefix);
        fingerprint
    }

    /// One step of a trajectory.
    pub fn step(&mut self, key: &[i64], action: u32) {
        self.entry(key, &[action], &[]);
    }

    pub fn entry(&mut self, key: &[i64], best_actions: &[u32], q_values: &[f64]) {
        self.put(&(key.len() as u64).to_le_bytes());
        for v in key {
            self.put(&v.to_le_bytes());
        }
        self.put(&(best_actions.len() as u64).to_le_bytes());
        for a in best_actions {
            self.put(&a.to_le_bytes());
        }
        self.put(&(q_values.len() as u64).to_le_bytes());
        for q in q_values {
            self.put(&q.to_bits().to_le_bytes());
        }
        if self.pending.len() >= FINGERPRINT_CHUNK {
            self.hasher.update(&self.pending);
            self.pending.clear();
        }
    }

    fn put(&mut self, bytes: &[u8]) {
        self.pending.extend_from_slice(bytes);
    }

    pub fn finish(mut self) -> [u8; 32] {
        self.hasher.update(&self.pending);
        self.hasher.finalize().into()
    }
}

impl PolicySubmission {
    /// A greedy policy as the SubmitPolicy request of its best actions (at
    /// the default tie tolerance) would be: checked against the domain the
    /// same way, fingerprinted the same way, so that submitting the same
    /// policy again either way is a duplicate.
    pub fn greedy(
        domain: DomainName,
        spec: &DomainSpec,
        policy_id: String,
        label: String,
        weight: f64,
        policy: Vec<(Key, Vec<usize>)>,
    ) -> Result<Self, ValidationError> {
        if policy_id.is_empty() {
            return Err(ValidationError::new("policy_id", "must not be empty"));
        }
        let weight =
            validate_weight(weight).map_err(|e| ValidationError::from_prior("weight", e))?;
        if policy.is_empty() {
            return Err(ValidationError::new(
                "entries",
                "a policy needs at least one entry",
            ));
        }
        let mut fingerprint = Fingerprint::new(weight, DEFAULT_TIE_TOLERANCE, policy.len());
        let key_values = policy.iter().map(|(key, _)| key.0.len()).sum();
        let mut entries = PolicyEntries::with_capacity(policy.len(), key_values);
        for (i, (key, best)) in policy.into_iter().enumerate() {
            let sent: Vec<u32> = best.iter().map(|&a| a as u32).collect();
            fingerprint.entry(&key.0, &sent, &[]);
            spec.check_key(&format!("entries[{i}].key"), key.values())?;
            let best_actions = normalise_best_actions(best, spec.n_actions()).map_err(|e| {
                ValidationError::from_prior(format!("entries[{i}].best_actions"), e)
            })?;
            entries.push(key.values(), &best_actions);
        }
        Ok(PolicySubmission {
            domain,
            policy_id,
            weight,
            label,
            entries,
            fingerprint: fingerprint.finish(),
            earlier_fingerprint: None,
        })
    }

    /// Whether a stored policy of the same id, fingerprinted `stored`, is
    /// this one.
    pub fn matches(&self, stored: &[u8; 32]) -> bool {
        *stored == self.fingerprint || Some(*stored) == self.earlier_fingerprint
    }
}
