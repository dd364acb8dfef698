//! Conversions between the generated `actionpriors.v1` types and the model.
//! Everything a client sends is validated here, each error naming the
//! request field at fault. Learning runs have their own module, [`runs`].

pub mod runs;

mod learning;
mod sessions;

pub use sessions::{commit_submission, observation, session_opening, step_response};

use sha2::{Digest, Sha256};

use super::proto;
use crate::engine::prior::{
    DEFAULT_TIE_TOLERANCE, Key, KeyKind, PriorError, PriorTable, best_actions_from_q,
    exploration_pmf, mean, normalise_best_actions, validate_weight,
};
use crate::service::model::{
    DomainName, DomainRecord, DomainSpec, KeyCounts, PolicyEntry, PolicyInfo, PolicySubmission,
    ValidationError,
};

/// A domain definition from CreateDomain; output-only fields are ignored.
pub fn domain_spec(domain: Option<proto::Domain>) -> Result<DomainSpec, ValidationError> {
    let domain = domain.ok_or_else(|| ValidationError::new("domain", "is required"))?;
    let key_kind = match proto::KeyKind::try_from(domain.key_kind) {
        Ok(proto::KeyKind::State) => KeyKind::State,
        Ok(proto::KeyKind::Observation) => KeyKind::Observation,
        Ok(proto::KeyKind::Unspecified) | Err(_) => {
            return Err(ValidationError::new(
                "domain.key_kind",
                "must be KEY_KIND_STATE or KEY_KIND_OBSERVATION",
            ));
        }
    };
    DomainSpec::new(
        &domain.name,
        domain.actions,
        key_kind,
        domain.feature_names,
        domain.pseudocount,
        &domain.key_scheme,
        domain.description,
    )
}

impl From<DomainRecord> for proto::Domain {
    fn from(record: DomainRecord) -> Self {
        let spec = record.spec;
        let key_kind = match spec.key_kind {
            KeyKind::State => proto::KeyKind::State,
            KeyKind::Observation => proto::KeyKind::Observation,
        };
        proto::Domain {
            name: spec.name.to_string(),
            actions: spec.actions,
            key_kind: key_kind.into(),
            feature_names: spec.feature_names,
            pseudocount: Some(spec.pseudocount),
            key_scheme: spec.key_scheme,
            description: spec.description,
            version: record.version,
            policy_count: record.policy_count,
            key_count: record.key_count,
        }
    }
}

/// A key checked against its domain; a missing key is an empty one.
pub fn key(
    field: &str,
    key: Option<proto::Key>,
    spec: &DomainSpec,
) -> Result<Key, ValidationError> {
    let key = Key(key.unwrap_or_default().values);
    spec.check_key(field, &key)?;
    Ok(key)
}

/// GetPriors' keys, each checked against the domain.
pub fn keys(keys: Vec<proto::Key>, spec: &DomainSpec) -> Result<Vec<Key>, ValidationError> {
    keys.into_iter()
        .enumerate()
        .map(|(i, k)| key(&format!("keys[{i}]"), Some(k), spec))
        .collect()
}

/// Explore's distribution at a key whose prior draw is `theta`: checks the
/// request's epsilon and Q values (none given means none).
pub fn exploration(
    theta: &[f64],
    epsilon: f64,
    q_values: &[f64],
) -> Result<Vec<f64>, ValidationError> {
    let q_values = (!q_values.is_empty()).then_some(q_values);
    exploration_pmf(theta, epsilon, q_values).map_err(|e| {
        let field = match e {
            PriorError::InvalidEpsilon(_) => "epsilon",
            _ => "q_values",
        };
        ValidationError::from_prior(field, e)
    })
}

impl From<Key> for proto::Key {
    fn from(key: Key) -> Self {
        proto::Key { values: key.0 }
    }
}

/// A SubmitPolicy request checked against its domain, with the tied-best
/// actions of every entry worked out.
pub fn submission(
    domain: DomainName,
    request: proto::SubmitPolicyRequest,
    spec: &DomainSpec,
) -> Result<PolicySubmission, ValidationError> {
    if request.policy_id.is_empty() {
        return Err(ValidationError::new("policy_id", "must not be empty"));
    }
    let weight = validate_weight(request.weight.unwrap_or(1.0))
        .map_err(|e| ValidationError::from_prior("weight", e))?;
    let tolerance = request.tie_tolerance.unwrap_or(DEFAULT_TIE_TOLERANCE);
    if !(tolerance.is_finite() && tolerance >= 0.0) {
        return Err(ValidationError::from_prior(
            "tie_tolerance",
            PriorError::InvalidTieTolerance(tolerance),
        ));
    }
    if request.entries.is_empty() {
        return Err(ValidationError::new(
            "entries",
            "a policy needs at least one entry",
        ));
    }
    let fingerprint = fingerprint(&request.entries, weight, tolerance);
    let entries = request
        .entries
        .into_iter()
        .enumerate()
        .map(|(i, entry)| policy_entry(i, entry, tolerance, spec))
        .collect::<Result<_, _>>()?;
    Ok(PolicySubmission {
        domain,
        policy_id: request.policy_id,
        weight,
        label: request.label,
        entries,
        fingerprint,
    })
}

fn policy_entry(
    index: usize,
    entry: proto::PolicyEntry,
    tolerance: f64,
    spec: &DomainSpec,
) -> Result<PolicyEntry, ValidationError> {
    let key = key(&format!("entries[{index}].key"), entry.key, spec)?;
    let n_actions = spec.n_actions();
    let best_actions = match (entry.best_actions.is_empty(), entry.q_values.is_empty()) {
        (false, true) => {
            let best: Vec<usize> = entry.best_actions.iter().map(|&a| a as usize).collect();
            normalise_best_actions(&best, n_actions).map_err(|e| {
                ValidationError::from_prior(format!("entries[{index}].best_actions"), e)
            })?
        }
        (true, false) => {
            let field = || format!("entries[{index}].q_values");
            if entry.q_values.len() != n_actions {
                return Err(ValidationError::from_prior(
                    field(),
                    PriorError::QValueCount {
                        expected: n_actions,
                        got: entry.q_values.len(),
                    },
                ));
            }
            best_actions_from_q(&entry.q_values, tolerance)
                .map_err(|e| ValidationError::from_prior(field(), e))?
        }
        (false, false) => {
            return Err(ValidationError::new(
                format!("entries[{index}]"),
                "give either best_actions or q_values, not both",
            ));
        }
        (true, true) => {
            return Err(ValidationError::new(
                format!("entries[{index}]"),
                "give best_actions or q_values",
            ));
        }
    };
    Ok(PolicyEntry { key, best_actions })
}

/// SHA-256 over a canonical encoding of what a submission counts: every entry
/// as sent (Q values by their bits), the weight and the tie tolerance after
/// defaulting. Each sequence is length-prefixed so that no two requests share
/// an encoding.
fn fingerprint(entries: &[proto::PolicyEntry], weight: f64, tolerance: f64) -> [u8; 32] {
    let mut hasher = Sha256::new();
    hasher.update(b"actionpriors.v1.SubmitPolicy\0");
    hasher.update(weight.to_bits().to_le_bytes());
    hasher.update(tolerance.to_bits().to_le_bytes());
    hasher.update((entries.len() as u64).to_le_bytes());
    for entry in entries {
        let values = entry.key.as_ref().map_or(&[][..], |k| &k.values);
        hasher.update((values.len() as u64).to_le_bytes());
        for v in values {
            hasher.update(v.to_le_bytes());
        }
        hasher.update((entry.best_actions.len() as u64).to_le_bytes());
        for a in &entry.best_actions {
            hasher.update(a.to_le_bytes());
        }
        hasher.update((entry.q_values.len() as u64).to_le_bytes());
        for q in &entry.q_values {
            hasher.update(q.to_bits().to_le_bytes());
        }
    }
    hasher.finalize().into()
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

/// Milliseconds since the Unix epoch as a Timestamp.
fn timestamp(ms: u64) -> prost_types::Timestamp {
    let millis = i64::try_from(ms).unwrap_or(i64::MAX);
    prost_types::Timestamp {
        seconds: millis / 1000,
        nanos: (millis % 1000) as i32 * 1_000_000,
    }
}

/// A Timestamp as milliseconds since the Unix epoch (0 before it).
fn timestamp_ms(timestamp: prost_types::Timestamp) -> u64 {
    let millis = i128::from(timestamp.seconds) * 1000 + i128::from(timestamp.nanos / 1_000_000);
    u64::try_from(millis.max(0)).unwrap_or(u64::MAX)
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

/// Every key holding evidence, in key order, with its evidence as stored.
pub fn exported_priors(table: &PriorTable) -> Vec<proto::Prior> {
    let mut evidence: Vec<_> = table.evidence().collect();
    evidence.sort_unstable_by_key(|&(key, _)| key);
    evidence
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

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> DomainSpec {
        DomainSpec::new(
            "grid",
            vec!["n".into(), "s".into(), "e".into()],
            KeyKind::State,
            vec![],
            None,
            "",
            String::new(),
        )
        .unwrap()
    }

    fn entry(best_actions: Vec<u32>, q_values: Vec<f64>) -> proto::PolicyEntry {
        proto::PolicyEntry {
            key: Some(proto::Key { values: vec![1, 2] }),
            best_actions,
            q_values,
        }
    }

    fn request(entries: Vec<proto::PolicyEntry>) -> proto::SubmitPolicyRequest {
        proto::SubmitPolicyRequest {
            domain: "grid".into(),
            policy_id: "p1".into(),
            entries,
            ..Default::default()
        }
    }

    fn submit(request: proto::SubmitPolicyRequest) -> Result<PolicySubmission, ValidationError> {
        submission(
            DomainName::parse("domain", "grid").unwrap(),
            request,
            &spec(),
        )
    }

    #[test]
    fn q_values_give_every_action_within_the_tolerance_of_the_max() {
        let mut req = request(vec![entry(vec![], vec![1.0, 1.0 - 1e-10, 0.5])]);
        assert_eq!(submit(req.clone()).unwrap().entries[0].best_actions, [0, 1]);
        req.tie_tolerance = Some(0.6);
        assert_eq!(submit(req).unwrap().entries[0].best_actions, [0, 1, 2]);
    }

    #[test]
    fn best_actions_are_sorted_and_deduplicated() {
        let policy = submit(request(vec![entry(vec![2, 0, 2], vec![])])).unwrap();
        assert_eq!(policy.entries[0].best_actions, [0, 2]);
        assert_eq!(policy.weight, 1.0);
    }

    #[test]
    fn an_entry_with_both_forms_or_neither_is_rejected() {
        for bad in [entry(vec![0], vec![1.0, 0.0, 0.0]), entry(vec![], vec![])] {
            let error = submit(request(vec![bad])).unwrap_err();
            assert_eq!(error.field, "entries[0]");
        }
    }

    #[test]
    fn a_fingerprint_tells_apart_weight_tolerance_and_q_value_bits() {
        let base = request(vec![entry(vec![], vec![1.0, 0.0, 0.0])]);
        let print = |r: &proto::SubmitPolicyRequest| submit(r.clone()).unwrap().fingerprint;
        let mut weighted = base.clone();
        weighted.weight = Some(2.0);
        let mut tolerant = base.clone();
        tolerant.tie_tolerance = Some(0.1);
        let mut negative_zero = base.clone();
        negative_zero.entries[0].q_values[1] = -0.0;
        let mut labelled = base.clone();
        labelled.label = "another label".into();
        let mut explicit_defaults = base.clone();
        explicit_defaults.weight = Some(1.0);
        explicit_defaults.tie_tolerance = Some(DEFAULT_TIE_TOLERANCE);

        assert_ne!(print(&base), print(&weighted));
        assert_ne!(print(&base), print(&tolerant));
        assert_ne!(print(&base), print(&negative_zero));
        assert_eq!(print(&base), print(&labelled));
        assert_eq!(print(&base), print(&explicit_defaults));
    }
}
