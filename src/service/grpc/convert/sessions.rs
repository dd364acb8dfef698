//! `actionpriors.v1.Sessions` messages to and from the model and the learner.

use super::{check_column, le_bytes, learning, push_f64s};
use crate::engine::learner::{CommitRule, Decision, EpisodeStats, Observation};
use crate::engine::prior::{Key, validate_weight};
use crate::service::grpc::proto;
use crate::service::model::{
    CommitPlan, DomainName, DomainSpec, MAX_ID_LEN, MAX_LABEL_LEN, PolicySubmission,
    SessionOpening, ValidationError, check_len,
};

/// The most environments one session steps: a vector environment's N is
/// rarely above a few hundred, and each holds only its place in an episode.
pub const MAX_ENVIRONMENTS: u32 = 4096;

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
    if open.environments > MAX_ENVIRONMENTS {
        return Err(ValidationError::new(
            "open.environments",
            format!("at most {MAX_ENVIRONMENTS}, got {}", open.environments),
        ));
    }
    let rule = open.commit_rule.unwrap_or_default();
    Ok(SessionOpening {
        domain,
        config,
        seed: open.seed,
        commit,
        environments: open.environments.max(1) as usize,
        commit_rule: CommitRule {
            min_visits: u64::from(rule.min_visits.max(1)),
            decided: rule.decided,
        },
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
        Some(key) => spec.check_key("step.observation", key.values())?,
        None => spec.check_key("step.state", state.values())?,
    }
    Ok(Observation {
        state,
        observation,
        reward: step.reward,
        terminal: step.terminal,
        truncated: step.truncated,
        allowed: (!step.allowed.is_empty()).then_some(step.allowed),
    })
}

/// A vector step's columns as one observation per step, each with its
/// environment; the learner checks environments, rewards and masks. The
/// columns are read in place once checked: one key (two with observations)
/// is all that is built per step.
pub fn batch(
    steps: proto::SessionSteps,
    spec: &DomainSpec,
    environments: usize,
) -> Result<Vec<(usize, Observation)>, ValidationError> {
    let n = check_column::<8>("steps.rewards", &steps.rewards, 1, None)?;
    // Refused before any step is built: each environment steps at most once.
    if n > environments {
        return Err(ValidationError::new(
            "steps.rewards",
            format!("holds {n} steps, more than the session's {environments} environments"),
        ));
    }
    let (state_width, observation_width) =
        (steps.state_width as usize, steps.observation_width as usize);
    check_column::<8>("steps.states", &steps.states, state_width, Some(n))?;
    check_column::<8>(
        "steps.observations",
        &steps.observations,
        observation_width,
        Some(n),
    )?;
    let flags = |field, bytes: &[u8], per_step| -> Result<(), ValidationError> {
        // An empty flag column is all false.
        if !bytes.is_empty() {
            check_column::<1>(field, bytes, per_step, Some(n))?;
        }
        Ok(())
    };
    flags("steps.terminated", &steps.terminated, 1)?;
    flags("steps.truncated", &steps.truncated, 1)?;
    let n_actions = spec.actions.len();
    flags("steps.allowed", &steps.allowed, n_actions)?;
    if !steps.environments.is_empty() && steps.environments.len() != n {
        return Err(ValidationError::new(
            "steps.environments",
            format!("holds {} values for {n} steps", steps.environments.len()),
        ));
    }
    let int = |bytes: &[u8]| {
        Key(bytes
            .chunks_exact(8)
            .map(|b| i64::from_le_bytes(le_bytes(b)))
            .collect())
    };
    let flag = |flags: &[u8], i: usize| flags.get(i).is_some_and(|&b| b != 0);
    (0..n)
        .map(|i| {
            let state = int(row(&steps.states, 8 * state_width, i));
            let observation = (observation_width > 0)
                .then(|| int(row(&steps.observations, 8 * observation_width, i)));
            // The field's name with its index is formatted on a refusal
            // only: per step it cost about a tenth of the server's time.
            match &observation {
                Some(key) => spec.check_key("steps.observations", key.values()),
                None => spec.check_key("steps.states", state.values()),
            }
            .map_err(|mut error| {
                error.field = format!("{}[{i}]", error.field);
                error
            })?;
            Ok((
                steps.environments.get(i).map_or(i, |&e| e as usize),
                Observation {
                    state,
                    observation,
                    reward: f64::from_le_bytes(le_bytes(row(&steps.rewards, 8, i))),
                    terminal: flag(&steps.terminated, i),
                    truncated: flag(&steps.truncated, i),
                    allowed: (!steps.allowed.is_empty()).then(|| {
                        row(&steps.allowed, n_actions, i)
                            .iter()
                            .map(|&b| b != 0)
                            .collect()
                    }),
                },
            ))
        })
        .collect()
}

/// Row i of a checked column of `width` bytes per row.
fn row(bytes: &[u8], width: usize, i: usize) -> &[u8] {
    &bytes[i * width..][..width]
}

/// The answer to a vector step: its decisions in step order. `episodes_done`
/// counts the episodes ended after them, theirs included.
pub fn actions_response(
    decisions: Vec<Decision>,
    environments: impl Iterator<Item = usize>,
    episodes_done: usize,
    n_actions: usize,
    with_pmfs: bool,
) -> proto::SessionActions {
    let ended = decisions
        .iter()
        .filter(|d| d.finished_episode.is_some())
        .count();
    let mut first_episode = episodes_done - ended;
    let mut reply = proto::SessionActions {
        actions: Vec::with_capacity(4 * decisions.len()),
        pmfs: Vec::with_capacity(if with_pmfs {
            8 * decisions.len() * n_actions
        } else {
            0
        }),
        episodes: Vec::with_capacity(ended),
    };
    for (decision, environment) in decisions.into_iter().zip(environments) {
        let action = decision.action.map_or(-1, |a| a as i32);
        reply.actions.extend_from_slice(&action.to_le_bytes());
        if with_pmfs {
            match decision.action {
                Some(_) => push_f64s(&mut reply.pmfs, &decision.pmf),
                // An ended episode's row: zeros, whose bytes are zero.
                None => reply.pmfs.resize(reply.pmfs.len() + 8 * n_actions, 0),
            }
        }
        if let Some(stats) = decision.finished_episode {
            reply
                .episodes
                .push(episode(first_episode, environment, stats));
            first_episode += 1;
        }
    }
    reply
}

fn episode(number: usize, environment: usize, stats: EpisodeStats) -> proto::SessionEpisode {
    proto::SessionEpisode {
        episode: number as u64,
        total_reward: stats.total_reward,
        steps: stats.steps,
        environment: environment as u32,
        truncated: stats.capped,
    }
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
        (None, Some(stats)) => Kind::Episode(episode(episodes_done.checked_sub(1)?, 0, stats)),
        (None, None) => return None,
    })
}

/// A greedy policy as the entries of a SubmitPolicy request.
pub fn policy_entries(policy: Vec<(Key, Vec<usize>)>) -> Vec<proto::PolicyEntry> {
    policy
        .into_iter()
        .map(|(key, best)| proto::PolicyEntry {
            key: Some(key.into()),
            best_actions: best.into_iter().map(|a| a as u32).collect(),
            q_values: Vec::new(),
        })
        .collect()
}

/// The greedy policy a session commits ([`PolicySubmission::greedy`]): the
/// same policy as the SubmitPolicy request of its best actions.
pub fn commit_submission(
    domain: DomainName,
    plan: CommitPlan,
    policy: Vec<(Key, Vec<usize>)>,
    spec: &DomainSpec,
) -> Result<PolicySubmission, ValidationError> {
    PolicySubmission::greedy(
        domain,
        spec,
        plan.policy_id,
        plan.label,
        plan.weight,
        policy,
    )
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
                    environment: 0,
                    truncated: false,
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
