//! What a run submits to the domain it contributes to: each repeat's greedy
//! policy of a finished task, under an id that depends only on the run, so
//! that nothing counts twice.

use sha2::{Digest, Sha256};

use crate::engine::prior::Key;
use crate::service::model::{DomainName, DomainSpec, PolicySubmission, ValidationError};

pub(super) fn contribution(
    domain: &DomainName,
    spec: &DomainSpec,
    run_id: &str,
    task: usize,
    repeat: usize,
    policy: &[(Key, Vec<usize>)],
) -> Result<PolicySubmission, ValidationError> {
    let mut submission = PolicySubmission::greedy(
        domain.clone(),
        spec,
        format!("run-{run_id}/task-{task}/repeat-{repeat}"),
        format!("run {run_id}"),
        1.0,
        policy.to_vec(),
    )?;
    submission.earlier_fingerprint = Some(earlier_fingerprint(policy));
    Ok(submission)
}

/// The fingerprint builds before the canonical one gave a contribution; the
/// stores they wrote keep it.
fn earlier_fingerprint(policy: &[(Key, Vec<usize>)]) -> [u8; 32] {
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
    hasher.finalize().into()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::prior::KeyKind;
    use crate::service::store::{PriorStore, SledStore};

    /// What the builds before the canonical fingerprint stored for `policy`
    /// (computed by them).
    const STORED: &str = "8e04e90ee96bb0e2019846257b1e37092d297c590b36eae5ba862e8a7909ddca";

    fn hex(bytes: &[u8]) -> String {
        bytes.iter().map(|b| format!("{b:02x}")).collect()
    }

    #[test]
    fn a_retried_contribution_of_a_run_stored_by_an_earlier_build_is_a_duplicate() {
        let store = SledStore::temporary().unwrap();
        let actions = ["n", "s", "e", "w", "procure", "assemble"].map(String::from);
        let spec = DomainSpec::new(
            "factory",
            actions.to_vec(),
            KeyKind::State,
            Vec::new(),
            None,
            "factory.state",
            String::new(),
        )
        .unwrap();
        let (record, _) = store.create_domain(spec.clone()).unwrap();
        let policy = vec![(Key(vec![1, 2]), vec![0, 3]), (Key(vec![-5]), vec![2])];
        assert_eq!(hex(&earlier_fingerprint(&policy)), STORED);
        // The store counts keys of one width only.
        let policy = vec![(Key(vec![1, 2]), vec![0, 3]), (Key(vec![-5, 0]), vec![2])];
        let retried = contribution(&record.spec.name, &spec, "r1", 0, 0, &policy).unwrap();
        assert_ne!(retried.fingerprint, earlier_fingerprint(&policy));

        // As an earlier build submitted it: its fingerprint alone.
        let stored = PolicySubmission {
            fingerprint: retried.earlier_fingerprint.unwrap(),
            earlier_fingerprint: None,
            ..retried.clone()
        };
        assert!(!store.submit_policy(stored).unwrap().duplicate);
        assert!(store.submit_policy(retried).unwrap().duplicate);
    }
}
