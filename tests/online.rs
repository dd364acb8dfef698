//! The online learner driven step by step, as a client drives a session.

use std::sync::Arc;

use action_priors::engine::domain::{FactoryTask, KeyScheme, Layout, Task};
use action_priors::engine::learner::{
    ExplorationDraw, Observation, OnlineConfig, OnlineError, OnlineQsap, Schedule, TieBreak,
};
use action_priors::engine::mdp::StateId;
use action_priors::engine::prior::{Key, PriorTable, Pseudocount};
use action_priors::engine::solver::value_iteration;

fn config() -> OnlineConfig {
    OnlineConfig {
        epsilon: Schedule::Exponential {
            start: 0.9,
            decay: 0.995,
            floor: 0.1,
        },
        learning_rate: Schedule::Constant(0.5),
        gamma: 0.99,
        initial_q: 0.0,
        tie_break: TieBreak::Uniform,
        draw: ExplorationDraw::Mean,
        max_states: 100_000,
    }
}

fn uniform_prior(n_actions: usize) -> Arc<PriorTable> {
    Arc::new(PriorTable::new(n_actions, &Pseudocount::Uniform(1.0)).unwrap())
}

fn step(state: Key, reward: f64, terminal: bool) -> Observation {
    Observation {
        state,
        observation: None,
        reward,
        terminal,
        allowed: None,
    }
}

/// The return of following the first greedy action from the start.
fn greedy_return(learner: &OnlineQsap, task: &FactoryTask) -> f64 {
    let mdp = task.mdp();
    let mut state: StateId = mdp.start();
    let mut total = 0.0;
    for _ in 0..1_000 {
        let Some(actions) = learner.greedy_actions(&task.key(state, KeyScheme::State)) else {
            return f64::NEG_INFINITY;
        };
        let (next, reward) = mdp.step(state, actions[0]);
        total += reward;
        if mdp.is_terminal(next) {
            return total;
        }
        state = next;
    }
    f64::NEG_INFINITY
}

#[test]
fn a_client_stepped_learner_reaches_the_optimal_return_of_a_single_component_task() {
    let task = FactoryTask::new(Layout::fixed(), Task::new(&[2]).unwrap());
    let optimal = value_iteration(task.mdp(), 0.99).optimal_return();
    let mdp = task.mdp();
    let mut learner = OnlineQsap::new(config(), uniform_prior(6), 17).unwrap();
    for episode in 0..20_000 {
        let mut state = mdp.start();
        let mut reward = 0.0;
        loop {
            let decision = learner
                .step(Observation {
                    observation: Some(task.key(state, KeyScheme::Phi3)),
                    ..step(task.key(state, KeyScheme::State), reward, false)
                })
                .unwrap();
            let (next, r) = mdp.step(state, decision.action.unwrap());
            (state, reward) = (next, r);
            if mdp.is_terminal(state) {
                let end = learner
                    .step(step(task.key(state, KeyScheme::State), reward, true))
                    .unwrap();
                assert!(end.action.is_none() && end.finished_episode.is_some());
                break;
            }
        }
        if episode % 25 == 24 && greedy_return(&learner, &task) == optimal {
            return;
        }
    }
    panic!(
        "greedy return {} never reached the optimal {optimal}",
        greedy_return(&learner, &task)
    );
}

#[test]
fn the_pmf_puts_one_minus_epsilon_on_the_greedy_actions_and_epsilon_on_theta() {
    let mut prior = PriorTable::new(3, &Pseudocount::Uniform(1.0)).unwrap();
    prior.update(&Key::new(vec![9]), &[2], 2.0).unwrap();
    let config = OnlineConfig {
        epsilon: Schedule::Constant(0.4),
        ..config()
    };
    let mut learner = OnlineQsap::new(config, Arc::new(prior), 1).unwrap();
    let first = learner
        .step(Observation {
            observation: Some(Key::new(vec![9])),
            ..step(Key::new(vec![0]), 0.0, false)
        })
        .unwrap();
    // Q is all zero: every action is greedy; theta = (1, 1, 3) / 5.
    let expected = [
        0.6 / 3.0 + 0.4 * 0.2,
        0.6 / 3.0 + 0.4 * 0.2,
        0.6 / 3.0 + 0.4 * 0.6,
    ];
    for (p, e) in first.pmf.iter().zip(expected) {
        assert!((p - e).abs() < 1e-12, "{:?}", first.pmf);
    }
}

#[test]
fn a_mask_removes_actions_from_the_pmf() {
    let mut learner = OnlineQsap::new(config(), uniform_prior(4), 3).unwrap();
    for _ in 0..50 {
        let decision = learner
            .step(Observation {
                allowed: Some(vec![false, true, false, true]),
                ..step(Key::new(vec![1]), -1.0, false)
            })
            .unwrap();
        assert_eq!(decision.pmf[0], 0.0);
        assert_eq!(decision.pmf[2], 0.0);
        assert!((decision.pmf.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(matches!(decision.action, Some(1 | 3)));
    }
}

#[test]
fn bad_steps_are_rejected_and_change_nothing() {
    let config = OnlineConfig {
        max_states: 1,
        ..config()
    };
    let mut learner = OnlineQsap::new(config, uniform_prior(3), 3).unwrap();
    learner.step(step(Key::new(vec![0]), 0.0, false)).unwrap();
    let bad = [
        (step(Key::new(vec![]), 0.0, false), "empty key"),
        (step(Key::new(vec![0]), f64::NAN, false), "nan reward"),
        (
            Observation {
                allowed: Some(vec![true]),
                ..step(Key::new(vec![0]), 0.0, false)
            },
            "mask",
        ),
        (
            Observation {
                allowed: Some(vec![false; 3]),
                ..step(Key::new(vec![0]), 0.0, false)
            },
            "empty mask",
        ),
        (step(Key::new(vec![1]), 0.0, false), "over the state limit"),
    ];
    for (observation, case) in bad {
        assert!(learner.step(observation).is_err(), "{case}");
    }
    assert_eq!(learner.state_count(), 1);
    assert!(matches!(
        learner.step(step(Key::new(vec![5]), 0.0, false)),
        Err(OnlineError::TooManyStates(1))
    ));
}

#[test]
fn the_committed_policy_is_keyed_by_observation() {
    let mut learner = OnlineQsap::new(config(), uniform_prior(2), 3).unwrap();
    let observed = |state: i64| Observation {
        observation: Some(Key::new(vec![100])),
        ..step(Key::new(vec![state]), -1.0, false)
    };
    learner.step(observed(0)).unwrap();
    learner.step(observed(1)).unwrap();
    let policy = learner.greedy_policy();
    assert_eq!(policy.len(), 2);
    assert!(
        policy
            .iter()
            .all(|(key, best)| *key == Key::new(vec![100]) && !best.is_empty())
    );
}

#[test]
fn terminal_states_are_left_out_of_the_committed_policy() {
    let mut learner = OnlineQsap::new(config(), uniform_prior(2), 3).unwrap();
    learner.step(step(Key::new(vec![0]), 0.0, false)).unwrap();
    learner.step(step(Key::new(vec![1]), 1.0, true)).unwrap();
    let policy = learner.greedy_policy();
    assert_eq!(policy.len(), 1);
    assert_eq!(policy[0].0, Key::new(vec![0]));
}
