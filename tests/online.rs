//! The online learner driven step by step, as a client drives a session.

use std::sync::Arc;

use action_priors::engine::domain::{FactoryTask, KeyScheme, Layout, Task};
use action_priors::engine::learner::{
    CommitRule, Decision, Exploration, ExplorationDraw, Observation, OnlineConfig, OnlineError,
    OnlineQsap, Schedule, TieBreak,
};
use action_priors::engine::mdp::StateId;
use action_priors::engine::prior::{Key, PriorTable, Pseudocount};
use action_priors::engine::solver::value_iteration;

#[path = "support/online_config.rs"]
mod online_config;
use online_config::config;

fn uniform_prior(n_actions: usize) -> Arc<PriorTable> {
    Arc::new(PriorTable::new(n_actions, &Pseudocount::Uniform(1.0)).unwrap())
}

fn step(state: Key, reward: f64, terminal: bool) -> Observation {
    Observation {
        state,
        observation: None,
        reward,
        terminal,
        truncated: false,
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
fn greedy_ties_by_a_dirichlet_draw_that_leaves_them_no_mass_still_take_the_greedy_share() {
    // alpha = 1e-3 per action: most draws put all their mass on one action,
    // so the greedy actions (the untried, as each step costs) often get none.
    let prior = PriorTable::new(4, &Pseudocount::Uniform(1e-3)).unwrap();
    let config = OnlineConfig {
        epsilon: Schedule::Constant(0.1),
        tie_break: TieBreak::Prior,
        draw: ExplorationDraw::Dirichlet,
        ..config()
    };
    let mut learner = OnlineQsap::new(config, Arc::new(prior), 4).unwrap();
    for i in 0..300 {
        let state = Key::new(vec![i % 3]);
        let pmf = learner.step(step(state.clone(), -1.0, false)).unwrap().pmf;
        assert!(pmf.iter().all(|p| p.is_finite() && *p >= 0.0), "{pmf:?}");
        assert!(
            (pmf.iter().sum::<f64>() - 1.0).abs() < 1e-12,
            "{pmf:?} {:?} {:?}",
            learner.q_values(&state),
            learner.greedy_actions(&state)
        );
        // The step updated the state before this one, so these are the
        // values the pmf was built from.
        let greedy = learner.greedy_actions(&state).unwrap();
        let greedy_share: f64 = greedy.iter().map(|&a| pmf[a]).sum();
        assert!(greedy_share >= 0.9 - 1e-12, "{pmf:?}, greedy {greedy:?}");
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
            step(Key::new(vec![0]), 1.7e308, false),
            "a reward that would overflow Q",
        ),
        (
            step(Key::new(vec![0]), -1e101, false),
            "a reward past the bound",
        ),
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
    assert!(learner.step(step(Key::new(vec![0]), -1e100, false)).is_ok());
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
    let policy = learner.greedy_policy(CommitRule::VISITED);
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
    let policy = learner.greedy_policy(CommitRule::VISITED);
    assert_eq!(policy.len(), 1);
    assert_eq!(policy[0].0, Key::new(vec![0]));
}

fn truncated(state: Key, reward: f64) -> Observation {
    Observation {
        truncated: true,
        ..step(state, reward, false)
    }
}

/// A learner with Q at 1 everywhere, learning rate 1 and gamma 0.5: one
/// update sets Q(s, a) to the reward plus half the next state's value.
fn exact_learner() -> OnlineQsap {
    let config = OnlineConfig {
        learning_rate: Schedule::Constant(1.0),
        gamma: 0.5,
        initial_q: 1.0,
        ..config()
    };
    OnlineQsap::new(config, uniform_prior(2), 3).unwrap()
}

#[test]
fn a_truncated_step_bootstraps_from_the_state_it_cut_and_a_terminal_one_does_not() {
    for (last, expected, truncated) in [
        (truncated(Key::new(vec![1]), 2.0), 2.5, true),
        (step(Key::new(vec![1]), 2.0, true), 2.0, false),
    ] {
        let mut learner = exact_learner();
        let first = learner.step(step(Key::new(vec![0]), 0.0, false)).unwrap();
        let end = learner.step(last).unwrap();
        let action = first.action.unwrap();
        assert_eq!(
            learner.q_values(&Key::new(vec![0])).unwrap()[action],
            expected
        );
        let episode = end.finished_episode.unwrap();
        assert_eq!((episode.steps, episode.total_reward), (1, 2.0));
        assert_eq!(episode.capped, truncated);
        assert_eq!(end.action, None);
    }
}

#[test]
fn terminal_wins_over_truncated_when_both_are_set() {
    let mut learner = exact_learner();
    let first = learner.step(step(Key::new(vec![0]), 0.0, false)).unwrap();
    let end = learner
        .step(Observation {
            terminal: true,
            ..truncated(Key::new(vec![1]), 2.0)
        })
        .unwrap();
    assert_eq!(
        learner.q_values(&Key::new(vec![0])).unwrap()[first.action.unwrap()],
        2.0
    );
    assert!(!end.finished_episode.unwrap().capped);
}

/// Two environments on a chain 0 -> 1 -> 2 (terminal), stepped together.
fn chain_batch(position: [i64; 2]) -> Vec<(usize, Observation)> {
    position
        .iter()
        .enumerate()
        .map(|(environment, &p)| (environment, step(Key::new(vec![p]), -1.0, p == 2)))
        .collect()
}

#[test]
fn each_environment_of_a_vector_learner_keeps_its_own_episode() {
    let mut learner = OnlineQsap::vector(config(), uniform_prior(2), 5, 2).unwrap();
    // Environment 1 starts one step behind environment 0.
    learner
        .step_batch(&[(0, step(Key::new(vec![0]), 0.0, false))], true)
        .unwrap();
    for position in [[1, 0], [2, 1]] {
        let decisions = learner.step_batch(&chain_batch(position), true).unwrap();
        assert_eq!(decisions.len(), 2);
    }
    let decisions = learner.step_batch(&chain_batch([0, 2]), true).unwrap();
    let ended: Vec<_> = decisions.iter().map(|d| d.finished_episode).collect();
    assert!(ended[0].is_none() && decisions[0].action.is_some());
    let episode = ended[1].expect("environment 1 reached the end");
    assert_eq!((episode.steps, episode.total_reward), (2, -2.0));
    assert_eq!(learner.episodes_done(), 2);
    assert_eq!(learner.environment_count(), 2);
}

#[test]
fn the_same_batches_with_the_same_seed_make_the_same_decisions() {
    let run = |seed| {
        let mut learner = OnlineQsap::vector(config(), uniform_prior(3), seed, 2).unwrap();
        (0..200)
            .flat_map(|i| {
                learner
                    .step_batch(&chain_batch([i % 3, (i + 1) % 3]), true)
                    .unwrap()
            })
            .collect::<Vec<Decision>>()
    };
    assert_eq!(run(9), run(9));
    assert_ne!(run(9), run(10));
}

#[test]
fn one_environment_stepped_in_batches_of_one_is_the_single_environment_learner() {
    let observations: Vec<Observation> = (0..300)
        .map(|i| step(Key::new(vec![i % 4]), -1.0, i % 4 == 3))
        .collect();
    let mut single = OnlineQsap::new(config(), uniform_prior(3), 4).unwrap();
    let mut batched = OnlineQsap::vector(config(), uniform_prior(3), 4, 1).unwrap();
    for observation in observations {
        let alone = single.step(observation.clone()).unwrap();
        assert_eq!(
            batched.step_batch(&[(0, observation)], true).unwrap(),
            [alone]
        );
    }
}

#[test]
fn the_heap_foreseen_before_a_batch_is_what_it_grows_to_when_every_step_is_a_new_state() {
    let mut learner = OnlineQsap::vector(config(), uniform_prior(6), 3, 64).unwrap();
    let at = |environment: usize, x: i64, observed: bool| {
        let observation = observed.then(|| Key::new(vec![x % 5, 1, 2]));
        let state = Key::new(vec![x, x % 3]);
        (
            environment,
            Observation {
                observation,
                ..step(state, -1.0, false)
            },
        )
    };
    let mut fresh = 0;
    // Batches of 1 to 64 new states, across many doublings of the tables.
    for size in (1..=64).cycle().take(300) {
        let batch: Vec<_> = (0..size)
            .map(|e| at(e, fresh + e as i64, e % 2 == 0))
            .collect();
        fresh += size as i64;
        let foreseen = learner.heap_bytes_after(batch.iter().map(|(_, step)| step));
        learner.step_batch(&batch, false).unwrap();
        assert_eq!(learner.heap_bytes(), foreseen, "after {fresh} states");
    }
    // Known states: nothing grows, and the foresight stays an upper bound.
    let known: Vec<_> = (0..64).map(|e| at(e, e as i64, false)).collect();
    let foreseen = learner.heap_bytes_after(known.iter().map(|(_, step)| step));
    learner.step_batch(&known, false).unwrap();
    assert!(learner.heap_bytes() <= foreseen);
}

#[test]
fn a_batch_with_a_bad_step_is_rejected_whole_naming_the_step() {
    let config = OnlineConfig {
        max_states: 2,
        ..config()
    };
    let mut learner = OnlineQsap::vector(config, uniform_prior(2), 3, 2).unwrap();
    let good = (0, step(Key::new(vec![0]), 0.0, false));
    let cases = [
        (
            vec![good.clone(), (1, step(Key::new(vec![1]), f64::NAN, false))],
            1,
        ),
        (
            vec![good.clone(), (0, step(Key::new(vec![1]), 0.0, false))],
            1,
        ),
        (vec![(2, step(Key::new(vec![1]), 0.0, false))], 0),
        (
            vec![good.clone(), (1, step(Key::new(vec![0]), 0.0, false))],
            usize::MAX,
        ),
    ];
    for (batch, bad) in cases {
        match learner.step_batch(&batch, true) {
            Err(OnlineError::InBatch { index, .. }) => assert_eq!(index, bad),
            Ok(_) => assert_eq!(bad, usize::MAX, "only the last batch is good"),
            Err(other) => panic!("{other:?}"),
        }
    }
    // The good batch added state 0 only; two new states would pass the limit.
    assert_eq!(learner.state_count(), 1);
    let two_new = [
        (0, step(Key::new(vec![1]), 0.0, false)),
        (1, step(Key::new(vec![2]), 0.0, false)),
    ];
    assert!(matches!(
        learner.step_batch(&two_new, true),
        Err(OnlineError::InBatch { index: 1, source }) if *source == OnlineError::TooManyStates(2)
    ));
    assert_eq!(learner.state_count(), 1);
}

#[test]
fn the_commit_rule_leaves_out_rarely_visited_and_undecided_states() {
    let mut learner = exact_learner();
    // State 0 is acted in three times, each leading to the terminal state 9
    // with reward 0: every action tried drops below the untried ones' 1.
    for _ in 0..3 {
        learner.step(step(Key::new(vec![0]), 0.0, false)).unwrap();
        learner.step(step(Key::new(vec![9]), 0.0, true)).unwrap();
    }
    // State 1 is acted in once and its episode never ends: its Q values are
    // still tied.
    learner.step(step(Key::new(vec![1]), 0.0, false)).unwrap();
    let keys = |rule| -> Vec<Key> {
        learner
            .greedy_policy(rule)
            .into_iter()
            .map(|(key, _)| key)
            .collect()
    };
    let (zero, one) = (Key::new(vec![0]), Key::new(vec![1]));
    assert_eq!(keys(CommitRule::VISITED), [zero.clone(), one.clone()]);
    let decided = CommitRule {
        decided: true,
        ..CommitRule::VISITED
    };
    let tied = learner.q_values(&zero).unwrap().iter().all(|&q| q == 0.0);
    assert_eq!(
        keys(decided),
        if tied { vec![] } else { vec![zero.clone()] }
    );
    let visited_twice = CommitRule {
        min_visits: 2,
        ..CommitRule::VISITED
    };
    assert_eq!(keys(visited_twice), [zero]);
}

/// Steps one state whose prior favours action 0, where action 0 costs 10 and
/// the others 1, exploring always; the pmf of the last step.
fn last_pmf_where_the_prior_is_wrong(exploration: Exploration) -> Vec<f64> {
    let mut table = PriorTable::new(3, &Pseudocount::Uniform(1.0)).unwrap();
    table.update(&Key::new(vec![0]), &[0], 50.0).unwrap();
    let config = OnlineConfig {
        epsilon: Schedule::Constant(1.0),
        exploration,
        ..config()
    };
    let mut learner = OnlineQsap::new(config, Arc::new(table), 4).unwrap();
    let mut reward = 0.0;
    let mut pmf = Vec::new();
    for _ in 0..200 {
        let decision = learner
            .step(step(Key::new(vec![0]), reward, false))
            .unwrap();
        reward = if decision.action == Some(0) {
            -10.0
        } else {
            -1.0
        };
        pmf = decision.pmf;
    }
    pmf
}

#[test]
fn a_guarded_session_stops_trusting_a_prior_its_q_values_contradict() {
    let paper = last_pmf_where_the_prior_is_wrong(Exploration::Paper);
    let guarded = last_pmf_where_the_prior_is_wrong(Exploration::GUARDED);
    assert!((paper[0] - 51.0 / 53.0).abs() < 1e-12, "{paper:?}");
    // After 199 unconfirmed visits the prior keeps 20 / 219 of its weight.
    let trust = 20.0 / 219.0;
    let expected = [51.0, 1.0, 1.0].map(|c| trust * c / 53.0 + (1.0 - trust) / 3.0);
    for (p, e) in guarded.iter().zip(expected) {
        assert!((p - e).abs() < 1e-12, "{guarded:?} against {expected:?}");
    }
}

/// A fixed walk of 8 environments over 60 state keys whose prior keys (by
/// observation for even environments, pooled by ten and drifting so that a
/// known state's observation changes) have evidence, with masks, rewards,
/// terminated and truncated steps; every decision and the final Q values,
/// folded into a 64-bit FNV-1a digest of their bits; the same actions from
/// a twin learner asked for no pmfs.
fn walk_digest(draw: ExplorationDraw, exploration: Exploration) -> (Vec<Option<usize>>, u64) {
    let policy: Vec<(Key, Vec<usize>)> = (0..10)
        .map(|o| (Key::new(vec![o]), vec![o as usize % 4]))
        .collect();
    let prior =
        PriorTable::from_policies(4, &Pseudocount::Uniform(1.0), [(3.0, &policy[..])]).unwrap();
    let config = OnlineConfig {
        draw,
        exploration,
        tie_break: TieBreak::Prior,
        ..config()
    };
    let prior = Arc::new(prior);
    let mut learner = OnlineQsap::vector(config.clone(), prior.clone(), 11, 8).unwrap();
    // Asked for no pmfs, the same seed draws the same actions.
    let mut unasked = OnlineQsap::vector(config, prior, 11, 8).unwrap();
    let mut digest = 0xcbf2_9ce4_8422_2325_u64;
    let mut fold = |bits: u64| digest = (digest ^ bits).wrapping_mul(0x0100_0000_01b3);
    let mut first_actions = Vec::new();
    let mut x = 7_u64;
    for clock in 0..400_i64 {
        let steps: Vec<(usize, Observation)> = (0..8)
            .map(|e| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                let s = (x % 60) as i64;
                let observation = (e % 2 == 0).then(|| Key::new(vec![(s + clock / 100) % 10]));
                let allowed = (x % 5 == 0).then(|| vec![true, false, true, false]);
                let step = Observation {
                    state: Key::new(vec![s, s / 3]),
                    observation,
                    reward: -((x % 7) as f64) / 2.0,
                    terminal: x % 13 == 0,
                    truncated: x % 17 == 0,
                    allowed,
                };
                // Environments in a different order each message.
                ((e + clock as usize) % 8, step)
            })
            .collect();
        let decisions = learner.step_batch(&steps, true).unwrap();
        let without_pmfs = unasked.step_batch(&steps, false).unwrap();
        for (decision, unasked) in decisions.into_iter().zip(without_pmfs) {
            assert_eq!(
                (decision.action, decision.finished_episode),
                (unasked.action, unasked.finished_episode)
            );
            assert!(unasked.pmf.is_empty());
            if clock == 0 {
                first_actions.push(decision.action);
            }
            fold(decision.action.map_or(u64::MAX, |a| a as u64));
            decision.pmf.iter().for_each(|p| fold(p.to_bits()));
            if let Some(episode) = decision.finished_episode {
                fold(episode.total_reward.to_bits());
                fold(episode.steps);
                fold(u64::from(episode.capped));
            }
        }
    }
    for s in 0..60 {
        if let Some(q) = learner.q_values(&Key::new(vec![s, s / 3])) {
            q.iter().for_each(|v| fold(v.to_bits()));
        }
    }
    (first_actions, digest)
}

#[test]
fn a_fixed_walk_makes_the_same_actions_pmfs_and_q_values_bit_for_bit_as_it_always_did() {
    let pinned = [
        (ExplorationDraw::Mean, Exploration::Paper),
        (ExplorationDraw::Dirichlet, Exploration::Paper),
        (ExplorationDraw::Mean, Exploration::GUARDED),
    ]
    .map(|(draw, exploration)| walk_digest(draw, exploration));
    // A negative entry: the step ended its environment's episode.
    let first = |actions: [i8; 8]| actions.map(|a| usize::try_from(a).ok()).to_vec();
    assert_eq!(
        pinned,
        [
            (first([3, 3, 3, 2, 0, 2, -1, 0]), 0xf17e_c8db_02d6_f783),
            (first([3, 3, 0, 1, 0, 2, -1, 2]), 0xec9c_77fd_85df_9b8a),
            (first([3, 3, 3, 2, 0, 2, -1, 0]), 0x42f1_cab9_c061_6629),
        ]
    );
}
