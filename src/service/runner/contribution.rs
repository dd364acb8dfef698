//! What a run submits to the domain it contributes to.

use sha2::{Digest, Sha256};

use crate::engine::prior::Key;
use crate::service::model::{DomainName, PolicyEntry, PolicySubmission};

/// A repeat's greedy policy of a finished task, as a submission whose id and
/// content depend only on the run, so that nothing counts twice.
pub(super) fn contribution(
    domain: &DomainName,
    run_id: &str,
    task: usize,
    repeat: usize,
    policy: &[(Key, Vec<usize>)],
) -> PolicySubmission {
    let policy_id = format!("run-{run_id}/task-{task}/repeat-{repeat}");
    let mut hasher = Sha256::new();
    hasher.update(b"actionpriors.runs.contribution\0");
    hasher.update((policy.len() as u64).to_le_bytes());
    for (key, actions) in policy {
        hasher.update((key.0.len() as u64).to_le_bytes());
        for v in &key.0 {
            hasher.update(v.to_le_bytes());
        }
        hasher.update((actions.len() as u64).to_le_bytes());
        for &a in actions {
            hasher.update((a as u64).to_le_bytes());
        }
    }
    PolicySubmission {
        domain: domain.clone(),
        label: format!("run {run_id}"),
        policy_id,
        weight: 1.0,
        entries: policy
            .iter()
            .map(|(key, actions)| PolicyEntry {
                key: key.clone(),
                best_actions: actions.clone(),
            })
            .collect(),
        fingerprint: hasher.finalize().into(),
    }
}
