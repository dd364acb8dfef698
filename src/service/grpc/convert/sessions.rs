//! `actionpriors.v1.Sessions` messages to and from the model and the learner.

use super::learning;
use super::priors::submission;
use crate::engine::learner::{Decision, Observation};
use crate::engine::prior::{Key, validate_weight};
use crate::service::grpc::proto;
use crate::service::model::{
    CommitPlan, DomainName, DomainSpec, MAX_ID_LEN, MAX_LABEL_LEN, PolicySubmission,
    SessionOpening, ValidationError, check_len,
};

/// An open message; a session without a policy id commits as
/// `session-<session_id>`.
pub fn session_opening(
    open: proto::SessionOpen,
    session_id: &str,
    max_states: usize,
) -> Result<SessionOpening, ValidationError> {
    let domain = DomainName::parse("open.domain", &open.domain)?;
    let config = learning::online_config("open.settings", open.settings, max_states)?;
    let weight = validate_weight(open.weight.unwrap_or(1.0))
        .map_err(|e| ValidationError::from_prior("open.weight", e))?;
    check_len("open.policy_id", &open.policy_id, MAX_ID_LEN)?;
    check_len("open.label", &open.label, MAX_LABEL_LEN)?;
    let commit = open.commit.then(|| CommitPlan {
        policy_id: if open.policy_id.is_empty() {
            format!("session-{session_id}")
        } else {
            open.policy_id
        },
        weight,
        label: open.label,
    });
    Ok(SessionOpening {
        domain,
        config,
        seed: open.seed,
        commit,
    })
}

/// A step, its prior key (the observation, else the state) checked against
/// the domain; the learner checks the rest.
pub fn observation(
    step: proto::SessionStep,
    spec: &DomainSpec,
) -> Result<Observation, ValidationError> {
    let state = Key(step.state.unwrap_or_default().values);
    let observation = step.observation.map(|key| Key(key.values));
    match &observation {
        Some(key) => spec.check_key("step.observation", key)?,
        None => spec.check_key("step.state", &state)?,
    }
    Ok(Observation {
        state,
        observation,
        reward: step.reward,
        terminal: step.terminal,
        allowed: (!step.allowed.is_empty()).then_some(step.allowed),
    })
}

/// The reply to a step: its action, or the episode a terminal step ended.
/// None if the learner gave neither.
pub fn step_response(
    decision: Decision,
    episodes_done: usize,
) -> Option<proto::session_response::Kind> {
    use proto::session_response::Kind;
    Some(match (decision.action, decision.finished_episode) {
        (Some(action), _) => Kind::Action(proto::SessionAction {
            action: u32::try_from(action).ok()?,
            pmf: decision.pmf,
        }),
        (None, Some(episode)) => Kind::Episode(proto::SessionEpisode {
            episode: episodes_done.checked_sub(1)? as u64,
            total_reward: episode.total_reward,
            steps: episode.steps,
        }),
        (None, None) => return None,
    })
}

/// The greedy policy as the SubmitPolicy request that carries it, validated
/// as one: committing a session and submitting its policy are the same
/// policy for idempotency.
pub fn commit_submission(
    domain: DomainName,
    plan: CommitPlan,
    policy: Vec<(Key, Vec<usize>)>,
    spec: &DomainSpec,
) -> Result<PolicySubmission, ValidationError> {
    let entries = policy
        .into_iter()
        .map(|(key, best)| proto::PolicyEntry {
            key: Some(key.into()),
            best_actions: best.into_iter().map(|a| a as u32).collect(),
            q_values: Vec::new(),
        })
        .collect();
    let request = proto::SubmitPolicyRequest {
        domain: domain.to_string(),
        policy_id: plan.policy_id,
        weight: Some(plan.weight),
        label: plan.label,
        entries,
        tie_tolerance: None,
    };
    submission(domain, request, spec)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::learner::EpisodeStats;
    use crate::engine::prior::KeyKind;

    fn plane() -> DomainSpec {
        DomainSpec::new(
            "plane",
            vec!["a".into(), "b".into()],
            KeyKind::Observation,
            vec!["x".into(), "y".into()],
            None,
            "",
            String::new(),
        )
        .unwrap()
    }

    fn step(state: &[i64], observation: Option<&[i64]>) -> proto::SessionStep {
        proto::SessionStep {
            state: Some(proto::Key {
                values: state.to_vec(),
            }),
            observation: observation.map(|values| proto::Key {
                values: values.to_vec(),
            }),
            ..Default::default()
        }
    }

    #[test]
    fn the_prior_key_must_fit_the_domain_whichever_key_it_is() {
        assert!(observation(step(&[1, 2, 3], Some(&[1, 2])), &plane()).is_ok());
        let field = |step| observation(step, &plane()).unwrap_err().field;
        assert_eq!(field(step(&[1, 2], Some(&[1]))), "step.observation");
        assert_eq!(field(step(&[1, 2, 3], None)), "step.state");
    }

    #[test]
    fn an_empty_mask_allows_every_action() {
        let converted = observation(step(&[1, 2], None), &plane()).unwrap();
        assert_eq!(converted.allowed, None);
    }

    #[test]
    fn a_terminal_decision_reports_the_episode_it_ended() {
        let decision = Decision {
            action: None,
            pmf: Vec::new(),
            finished_episode: Some(EpisodeStats {
                total_reward: -3.0,
                steps: 2,
                capped: false,
            }),
        };
        assert_eq!(
            step_response(decision, 5),
            Some(proto::session_response::Kind::Episode(
                proto::SessionEpisode {
                    episode: 4,
                    total_reward: -3.0,
                    steps: 2,
                }
            ))
        );
    }

    #[test]
    fn the_weight_is_checked_at_the_open_and_the_policy_id_defaulted() {
        let open = |weight| proto::SessionOpen {
            domain: "plane".into(),
            commit: true,
            weight,
            ..Default::default()
        };
        let opening = session_opening(open(None), "abc", 10).unwrap();
        assert_eq!(opening.commit.unwrap().policy_id, "session-abc");
        let error = session_opening(open(Some(-1.0)), "abc", 10).unwrap_err();
        assert_eq!(error.field, "open.weight");
    }
}
