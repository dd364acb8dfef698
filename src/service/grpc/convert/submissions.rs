//! `actionpriors.v1.Priors` submissions to the model: policies, listed or
//! packed, and trajectories, with their tied-best actions and idempotency
//! fingerprints.

use super::{check_column, check_key, key_column};
use crate::engine::prior::{
    DEFAULT_TIE_TOLERANCE, PriorError, best_actions_from_q, normalise_best_actions, validate_weight,
};
use crate::service::grpc::proto;
use crate::service::model::{
    DomainName, DomainSpec, Fingerprint, MAX_LABEL_LEN, PolicyEntries, PolicySubmission,
    ValidationError, check_len, policy_id,
};
/// A SubmitPolicy request checked against its domain, with the tied-best
/// actions of every entry worked out.
pub fn submission(
    domain: DomainName,
    request: proto::SubmitPolicyRequest,
    spec: &DomainSpec,
) -> Result<PolicySubmission, ValidationError> {
    policy_id("policy_id", &request.policy_id)?;
    check_len("label", &request.label, MAX_LABEL_LEN)?;
    let weight = validate_weight(request.weight.unwrap_or(1.0))
        .map_err(|e| ValidationError::from_prior("weight", e))?;
    let tolerance = request.tie_tolerance.unwrap_or(DEFAULT_TIE_TOLERANCE);
    if !(tolerance.is_finite() && tolerance >= 0.0) {
        return Err(ValidationError::from_prior(
            "tie_tolerance",
            PriorError::InvalidTieTolerance(tolerance),
        ));
    }
    let (entries, fingerprint) = if sends_packed_entries(&request) {
        packed_entries(&request, weight, tolerance, spec)?
    } else {
        if request.entries.is_empty() {
            return Err(ValidationError::new(
                "entries",
                "a policy needs at least one entry",
            ));
        }
        let fingerprint = fingerprint(&request.entries, weight, tolerance);
        let first = request.entries[0]
            .key
            .as_ref()
            .map_or(&[][..], |k| &k.values);
        // While the domain's width is not fixed, the first key sets it here.
        let spec = spec.with_width_of(first);
        let spec = &*spec;
        let key_values = key_values(request.entries.iter().map(|e| e.key.as_ref()));
        let mut entries = PolicyEntries::with_capacity(request.entries.len(), key_values);
        let mut best_actions = Vec::new();
        for (i, entry) in request.entries.into_iter().enumerate() {
            let key;
            (key, best_actions) = policy_entry(i, entry, tolerance, spec, best_actions)?;
            entries.push(&key, &best_actions);
        }
        (entries, fingerprint)
    };
    Ok(PolicySubmission {
        domain,
        policy_id: request.policy_id,
        weight,
        label: request.label,
        entries,
        fingerprint,
        earlier_fingerprint: None,
    })
}

/// How many values the listed keys hold in all (an absent key none), to
/// reserve the entries' key column once.
fn key_values<'a>(keys: impl Iterator<Item = Option<&'a proto::Key>>) -> usize {
    keys.map(|key| key.map_or(0, |k| k.values.len())).sum()
}

/// One listed entry's key and tied-best actions, these written into
/// `buffer` where the entry lists them (so that a policy reuses one).
fn policy_entry(
    index: usize,
    entry: proto::PolicyEntry,
    tolerance: f64,
    spec: &DomainSpec,
    mut buffer: Vec<usize>,
) -> Result<(Vec<i64>, Vec<usize>), ValidationError> {
    let key = entry.key.unwrap_or_default().values;
    check_key(&key, spec, || format!("entries[{index}].key"))?;
    let n_actions = spec.n_actions();
    let best_actions = match (entry.best_actions.is_empty(), entry.q_values.is_empty()) {
        (false, true) => {
            buffer.clear();
            buffer.extend(entry.best_actions.iter().map(|&a| a as usize));
            normalise_best_actions(buffer, n_actions).map_err(|e| {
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
    Ok((key, best_actions))
}

/// How many entries a SubmitPolicy request holds, before they are decoded
/// (for the limit on entries per policy).
pub fn entry_count(request: &proto::SubmitPolicyRequest) -> usize {
    match request.key_width {
        0 => request.entries.len(),
        width => request.packed_keys.len() / (8 * width as usize),
    }
}

/// Whether the request sends its entries as packed columns.
fn sends_packed_entries(request: &proto::SubmitPolicyRequest) -> bool {
    request.key_width != 0
        || !request.packed_keys.is_empty()
        || !request.packed_best_actions.is_empty()
}

/// The entries of the packed columns, with the fingerprint of the same
/// entries sent one message each, their best actions ascending.
fn packed_entries(
    request: &proto::SubmitPolicyRequest,
    weight: f64,
    tolerance: f64,
    spec: &DomainSpec,
) -> Result<(PolicyEntries, [u8; 32]), ValidationError> {
    let keys = key_column(
        ("entries", request.entries.len()),
        request.key_width,
        &request.packed_keys,
    )?;
    if keys.is_empty() {
        return Err(ValidationError::new(
            "packed_keys",
            "a policy needs at least one entry",
        ));
    }
    let n = keys.len();
    let n_actions = spec.n_actions();
    let flags = &request.packed_best_actions;
    check_column::<1>("packed_best_actions", flags, n_actions, Some(n))?;
    let mut fingerprint = Fingerprint::new(weight, tolerance, n);
    let (mut sent, mut best_actions) = (Vec::new(), Vec::new());
    let mut entries = PolicyEntries::with_capacity(n, n * keys.width());
    for (i, (key, flags)) in keys.iter().zip(flags.chunks_exact(n_actions)).enumerate() {
        check_key(key, spec, || format!("packed_keys[{i}]"))?;
        let field = || format!("packed_best_actions[{i}]");
        sent.clear();
        for (action, &flag) in flags.iter().enumerate() {
            match flag {
                0 => {}
                1 => sent.push(action as u32),
                other => {
                    return Err(ValidationError::new(
                        field(),
                        format!("marks action {action} with {other}, expected 0 or 1"),
                    ));
                }
            }
        }
        if sent.is_empty() {
            return Err(ValidationError::from_prior(
                field(),
                PriorError::NoBestAction,
            ));
        }
        fingerprint.entry(key, &sent, &[]);
        best_actions.clear();
        best_actions.extend(sent.iter().map(|&a| a as usize));
        entries.push(key, &best_actions);
    }
    Ok((entries, fingerprint.finish()))
}

/// The request's [`Fingerprint`]: its entries as sent.
fn fingerprint(entries: &[proto::PolicyEntry], weight: f64, tolerance: f64) -> [u8; 32] {
    let mut fingerprint = Fingerprint::new(weight, tolerance, entries.len());
    for entry in entries {
        let key = entry.key.as_ref().map_or(&[][..], |k| &k.values);
        fingerprint.entry(key, &entry.best_actions, &entry.q_values);
    }
    fingerprint.finish()
}

/// A SubmitTrajectory request checked against its domain, as the policy
/// it is kept as: one entry (key, [action]) per step, each counting the
/// weight or, spread, its share.
pub fn trajectory(
    domain: DomainName,
    request: proto::SubmitTrajectoryRequest,
    spec: &DomainSpec,
) -> Result<PolicySubmission, ValidationError> {
    policy_id("trajectory_id", &request.trajectory_id)?;
    check_len("label", &request.label, MAX_LABEL_LEN)?;
    let weight = validate_weight(request.weight.unwrap_or(1.0))
        .map_err(|e| ValidationError::from_prior("weight", e))?;
    if request.steps.is_empty() {
        return Err(ValidationError::new(
            "steps",
            "a trajectory needs at least one step",
        ));
    }
    use proto::TrajectoryNormalisation::{PerOccurrence, Spread, Unspecified};
    // Unspecified is per occurrence, and fingerprinted as such.
    let (normalisation, step_weight) =
        match proto::TrajectoryNormalisation::try_from(request.normalisation) {
            Ok(Unspecified | PerOccurrence) => (PerOccurrence, weight),
            Ok(Spread) => {
                let share = validate_weight(weight / request.steps.len() as f64).map_err(|e| {
                    ValidationError::new("weight", format!("spread over the steps: {e}"))
                })?;
                (Spread, share)
            }
            Err(_) => {
                return Err(ValidationError::new(
                    "normalisation",
                    format!("{} is not a TrajectoryNormalisation", request.normalisation),
                ));
            }
        };
    let mut fingerprint =
        Fingerprint::trajectory(weight, normalisation as i32, request.steps.len());
    let first = request.steps[0].key.as_ref().map_or(&[][..], |k| &k.values);
    let spec = spec.with_width_of(first);
    let spec = &*spec;
    let n_actions = spec.n_actions();
    let key_values = key_values(request.steps.iter().map(|s| s.key.as_ref()));
    let mut entries = PolicyEntries::with_capacity(request.steps.len(), key_values);
    for (i, step) in request.steps.into_iter().enumerate() {
        let key = step.key.unwrap_or_default().values;
        fingerprint.step(&key, step.action);
        check_key(&key, spec, || format!("steps[{i}].key"))?;
        let best_actions = normalise_best_actions(vec![step.action as usize], n_actions)
            .map_err(|e| ValidationError::from_prior(format!("steps[{i}].action"), e))?;
        entries.push(&key, &best_actions);
    }
    Ok(PolicySubmission {
        domain,
        policy_id: request.trajectory_id,
        weight: step_weight,
        label: request.label,
        entries,
        fingerprint: fingerprint.finish(),
        earlier_fingerprint: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::prior::KeyKind;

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

    fn first_best(policy: Result<PolicySubmission, ValidationError>) -> Vec<usize> {
        policy.unwrap().entries.iter().next().unwrap().1.to_vec()
    }

    #[test]
    fn q_values_give_every_action_within_the_tolerance_of_the_max() {
        let mut req = request(vec![entry(vec![], vec![1.0, 1.0 - 1e-10, 0.5])]);
        assert_eq!(first_best(submit(req.clone())), [0, 1]);
        req.tie_tolerance = Some(0.6);
        assert_eq!(first_best(submit(req)), [0, 1, 2]);
    }

    #[test]
    fn best_actions_are_sorted_and_deduplicated() {
        let policy = submit(request(vec![entry(vec![2, 0, 2], vec![])])).unwrap();
        assert_eq!(policy.entries.iter().next().unwrap().1, [0, 2]);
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

    #[test]
    fn a_greedy_policy_is_the_submission_of_its_best_actions_so_stored_commits_still_match() {
        let name = DomainName::parse("domain", "grid").unwrap();
        let policy = vec![(crate::engine::prior::Key(vec![1, 2]), vec![0, 2])];
        let greedy =
            PolicySubmission::greedy(name, &spec(), "p1".into(), String::new(), 1.0, policy)
                .unwrap();
        let submitted = submit(request(vec![entry(vec![0, 2], vec![])])).unwrap();
        assert_eq!(greedy.fingerprint, submitted.fingerprint);
        assert_eq!(greedy.entries, submitted.entries);
    }

    fn trajectory_request(
        steps: &[(i64, u32)],
        normalisation: proto::TrajectoryNormalisation,
    ) -> proto::SubmitTrajectoryRequest {
        proto::SubmitTrajectoryRequest {
            domain: "grid".into(),
            trajectory_id: "p1".into(),
            weight: Some(3.0),
            steps: steps
                .iter()
                .map(|&(k, action)| proto::TrajectoryStep {
                    key: Some(proto::Key { values: vec![k, 2] }),
                    action,
                })
                .collect(),
            normalisation: normalisation as i32,
            ..Default::default()
        }
    }

    fn demonstrated(
        request: proto::SubmitTrajectoryRequest,
    ) -> Result<PolicySubmission, ValidationError> {
        trajectory(
            DomainName::parse("domain", "grid").unwrap(),
            request,
            &spec(),
        )
    }

    #[test]
    fn a_trajectory_is_never_the_policy_of_the_same_entries_and_its_normalisation_counts() {
        use proto::TrajectoryNormalisation::{PerOccurrence, Spread, Unspecified};
        let steps = [(1, 0), (1, 0)];
        let per_step = demonstrated(trajectory_request(&steps, Unspecified)).unwrap();
        let mut policy = request(vec![entry(vec![0], vec![]), entry(vec![0], vec![])]);
        policy.weight = Some(3.0);
        let policy = submit(policy).unwrap();
        assert_eq!(per_step.entries, policy.entries);
        assert_ne!(per_step.fingerprint, policy.fingerprint);

        let explicit = demonstrated(trajectory_request(&steps, PerOccurrence)).unwrap();
        let spread = demonstrated(trajectory_request(&steps, Spread)).unwrap();
        assert_eq!(
            (per_step.weight, explicit.weight, spread.weight),
            (3.0, 3.0, 1.5)
        );
        assert_eq!(per_step.fingerprint, explicit.fingerprint);
        assert_ne!(explicit.fingerprint, spread.fingerprint);
    }

    #[test]
    fn a_trajectory_refusal_names_the_step_at_fault() {
        use proto::TrajectoryNormalisation::Unspecified;
        let error = demonstrated(trajectory_request(&[(1, 0), (2, 3)], Unspecified)).unwrap_err();
        assert_eq!(error.field, "steps[1].action");
        let mut unknown = trajectory_request(&[(1, 0)], Unspecified);
        unknown.normalisation = 7;
        assert_eq!(demonstrated(unknown).unwrap_err().field, "normalisation");
        let mut tiny =
            trajectory_request(&[(1, 0), (1, 1)], proto::TrajectoryNormalisation::Spread);
        tiny.weight = Some(f64::from_bits(1));
        assert_eq!(demonstrated(tiny).unwrap_err().field, "weight");
    }
}
