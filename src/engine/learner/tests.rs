use std::ops::ControlFlow;

use proptest::prelude::*;

use super::*;

/// A corridor of `n` cells: action 0 moves right (-1), action 1 left (-1),
/// action 2 stays (-5); reaching the last cell ends the episode.
fn corridor(n: u32) -> DenseMdp {
    let mut next = Vec::new();
    let mut reward = Vec::new();
    for s in 0..n {
        next.extend([(s + 1).min(n - 1), s.saturating_sub(1), s]);
        reward.extend([-1.0, -1.0, -5.0]);
    }
    let terminal = (0..n).map(|s| s == n - 1).collect();
    DenseMdp::new(3, 0, next, reward, terminal)
}

fn run(mdp: &DenseMdp, prior: &ExplorationPrior, config: &LearnerConfig, seed: u64) -> Learned {
    learn(mdp, prior, config, seed, |_, _| ControlFlow::Continue(())).unwrap()
}

#[test]
fn the_same_seed_gives_the_same_curve_bit_for_bit() {
    let mdp = corridor(30);
    let prior = ExplorationPrior::uniform(mdp.n_states(), 3);
    let config = LearnerConfig::paper(50);
    let a = run(&mdp, &prior, &config, 11);
    let b = run(&mdp, &prior, &config, 11);
    assert_eq!(a, b);
    assert_ne!(a.episodes, run(&mdp, &prior, &config, 12).episodes);
}

#[test]
fn the_learner_finds_the_shortest_path_of_a_corridor() {
    let mdp = corridor(20);
    let prior = ExplorationPrior::uniform(mdp.n_states(), 3);
    let learned = run(&mdp, &prior, &LearnerConfig::paper(400), 3);
    let last = learned.episodes.last().unwrap();
    assert_eq!(last.steps, 19);
    assert_eq!(last.total_reward, -19.0);
    for s in 0..19 {
        assert_eq!(learned.q.greedy_actions(s), vec![0], "state {s}");
    }
}

#[test]
fn a_prior_that_points_the_way_costs_less_than_uniform_exploration() {
    let mdp = corridor(40);
    let uniform = ExplorationPrior::uniform(mdp.n_states(), 3);
    let informed = ExplorationPrior::from_counts(mdp.n_states(), 3, |_, c| {
        c.copy_from_slice(&[20.0, 1.0, 1.0])
    });
    let config = LearnerConfig {
        epsilon: Schedule::Constant(1.0),
        ..LearnerConfig::paper(20)
    };
    let cost = |prior: &ExplorationPrior| -> f64 {
        (0..10u64)
            .map(|seed| run(&mdp, prior, &config, seed).total_steps() as f64)
            .sum()
    };
    // A pure random walk needs about n^2 steps, the informed one about n / (20/22 - 1/22).
    assert!(cost(&informed) * 5.0 < cost(&uniform));
}

#[test]
fn the_step_cap_ends_an_episode_and_says_so() {
    let mdp = corridor(1000);
    let prior = ExplorationPrior::uniform(mdp.n_states(), 3);
    let config = LearnerConfig {
        step_cap: 10,
        ..LearnerConfig::paper(2)
    };
    let learned = run(&mdp, &prior, &config, 1);
    assert!(learned.episodes.iter().all(|e| e.capped && e.steps == 10));
}

#[test]
fn breaking_from_the_observer_stops_the_run() {
    let mdp = corridor(5);
    let prior = ExplorationPrior::uniform(mdp.n_states(), 3);
    let learned = learn(&mdp, &prior, &LearnerConfig::paper(100), 1, |episode, _| {
        if episode == 9 {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    })
    .unwrap();
    assert_eq!(learned.episodes.len(), 10);
}

#[test]
fn greedy_ties_are_broken_uniformly_or_by_the_prior() {
    let q = QTable::new(1, 3, 0.0);
    let prior = ExplorationPrior::from_counts(1, 3, |_, c| c.copy_from_slice(&[8.0, 1.0, 1.0]));
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
    let draws = 30_000;
    let mut uniform = [0u32; 3];
    let mut by_prior = [0u32; 3];
    for _ in 0..draws {
        let pick = |tie_break, rng: &mut Xoshiro256PlusPlus| {
            select_action(
                Dynamic(3),
                &q,
                &prior,
                0,
                0.0,
                tie_break,
                ExplorationDraw::Mean,
                None,
                rng,
            )
        };
        uniform[pick(TieBreak::Uniform, &mut rng)] += 1;
        by_prior[pick(TieBreak::Prior, &mut rng)] += 1;
    }
    // Binomial standard deviation for n = 30,000: at most 87 counts; allow 5.
    let close = |count: u32, p: f64| (f64::from(count) - p * f64::from(draws)).abs() < 5.0 * 87.0;
    assert!(uniform.iter().all(|&c| close(c, 1.0 / 3.0)), "{uniform:?}");
    assert!(
        close(by_prior[0], 0.8) && close(by_prior[1], 0.1),
        "{by_prior:?}"
    );
}

#[test]
fn the_greedy_step_takes_the_best_action() {
    let mut q = QTable::new(1, 3, 0.0);
    q.update(Dynamic(3), 0, 2, 5.0, None, 0.9, 1.0);
    let prior = ExplorationPrior::uniform(1, 3);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
    for _ in 0..100 {
        assert_eq!(
            select_action(
                Dynamic(3),
                &q,
                &prior,
                0,
                0.0,
                TieBreak::Uniform,
                ExplorationDraw::Mean,
                None,
                &mut rng
            ),
            2
        );
    }
}

#[test]
fn schedules_parse_and_anneal() {
    assert_eq!("0.1".parse::<Schedule>().unwrap(), Schedule::Constant(0.1));
    let exp: Schedule = "exp:0.9,0.5,0.2".parse().unwrap();
    assert_eq!([exp.at(0), exp.at(1), exp.at(3)], [0.9, 0.45, 0.2]);
    let linear: Schedule = "linear:1,0,4".parse().unwrap();
    assert_eq!([linear.at(0), linear.at(2), linear.at(9)], [1.0, 0.5, 0.0]);
    assert!("exp:0.9".parse::<Schedule>().is_err());
    assert!(Schedule::Constant(1.5).validate("epsilon").is_err());
    let reaching = Schedule::exponential_reaching(0.9, 0.01, 100);
    assert!((reaching.at(100) - 0.009).abs() < 1e-12);
}

#[test]
fn invalid_hyperparameters_are_rejected_before_learning() {
    let mdp = corridor(3);
    let prior = ExplorationPrior::uniform(mdp.n_states(), 3);
    let bad = [
        LearnerConfig {
            gamma: 1.0,
            ..LearnerConfig::paper(1)
        },
        LearnerConfig {
            step_cap: 0,
            ..LearnerConfig::paper(1)
        },
        LearnerConfig {
            initial_q: f64::NAN,
            ..LearnerConfig::paper(1)
        },
        LearnerConfig {
            epsilon: Schedule::Constant(-0.1),
            ..LearnerConfig::paper(1)
        },
    ];
    for config in bad {
        assert!(learn(&mdp, &prior, &config, 0, |_, _| ControlFlow::Continue(())).is_err());
    }
    let wrong_shape = ExplorationPrior::uniform(2, 3);
    assert!(matches!(
        learn(&mdp, &wrong_shape, &LearnerConfig::paper(1), 0, |_, _| {
            ControlFlow::Continue(())
        }),
        Err(LearnerError::PriorShape { .. })
    ));
}

/// A random MDP of `n_states` and `n_actions`: successors anywhere, a few
/// distinct rewards, and every tenth state terminal.
fn random_mdp(n_states: u32, n_actions: usize, seed: u64) -> DenseMdp {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let len = n_states as usize * n_actions;
    let next = (0..len).map(|_| rng.random_range(0..n_states)).collect();
    let reward = (0..len)
        .map(|_| [-1.0, -2.5, -100.0, 10.0][rng.random_range(0..4)])
        .collect();
    let terminal = (0..n_states).map(|s| s % 10 == 9).collect();
    DenseMdp::new(n_actions, 0, next, reward, terminal)
}

/// Every episode and the final Q table of `episodes` episodes, each run by
/// `step`.
fn episodes_by(
    mdp: &DenseMdp,
    prior: &ExplorationPrior,
    config: &LearnerConfig,
    mut step: impl FnMut(&mut Qsap) -> EpisodeStats,
) -> (Vec<EpisodeStats>, QTable) {
    let mut learner = Qsap::new(mdp, prior, config, 9).unwrap();
    let episodes = (0..config.episodes).map(|_| step(&mut learner)).collect();
    (episodes, learner.into_q())
}

#[test]
fn a_step_compiled_for_its_width_takes_the_steps_of_the_general_one() {
    for exploration in [Exploration::Paper, Exploration::WARY_BACKED_SHAPED] {
        let config = LearnerConfig {
            exploration,
            step_cap: 500,
            ..LearnerConfig::paper(40)
        };
        let mdp = random_mdp(200, 6, 1);
        let prior = ExplorationPrior::from_counts(200, 6, |s, c| {
            for (a, count) in c.iter_mut().enumerate() {
                *count = 1.0 + f64::from((s + a as u32) % 4);
            }
        });
        let general = episodes_by(&mdp, &prior, &config, |l| l.run_episode_in(Dynamic(6)));
        let fixed = episodes_by(&mdp, &prior, &config, |l| l.run_episode_in(Fixed::<6>));
        assert_eq!(general, fixed, "{exploration:?}");

        let mdp = random_mdp(200, 4, 2);
        let prior = ExplorationPrior::uniform(200, 4);
        let general = episodes_by(&mdp, &prior, &config, |l| l.run_episode_in(Dynamic(4)));
        let fixed = episodes_by(&mdp, &prior, &config, |l| l.run_episode_in(Fixed::<4>));
        assert_eq!(general, fixed, "{exploration:?}");
    }
}

#[test]
fn the_paper_step_reusing_the_updates_maximum_takes_the_steps_of_one_that_finds_it_afresh() {
    // The guarded step with no part draws as the paper's does but finds each
    // row's maximum itself; 10 states make a successor often the state it
    // leaves, whose row the update has just moved.
    let guarded = Exploration::Guarded(Guard::NONE);
    for (n_actions, seed) in [(6, 3), (4, 4), (3, 5)] {
        let mdp = random_mdp(10, n_actions, seed);
        let prior = ExplorationPrior::from_counts(10, n_actions, |s, c| {
            for (a, count) in c.iter_mut().enumerate() {
                *count = 1.0 + f64::from((s + a as u32) % 3);
            }
        });
        let config = |exploration| LearnerConfig {
            exploration,
            step_cap: 300,
            ..LearnerConfig::paper(60)
        };
        let paper = episodes_by(&mdp, &prior, &config(Exploration::Paper), |l| {
            l.run_episode()
        });
        let afresh = episodes_by(&mdp, &prior, &config(guarded), |l| l.run_episode());
        assert_eq!(paper, afresh, "{n_actions} actions");
    }
}

proptest! {
    #[test]
    fn the_mean_draw_takes_the_first_action_whose_cumulative_theta_exceeds_u(
        counts in prop::collection::vec(0.01f64..50.0, 6),
        u in 0.0f64..1.0,
    ) {
        let prior = ExplorationPrior::from_counts(1, 6, |_, c| c.copy_from_slice(&counts));
        let total: f64 = counts.iter().sum();
        let mut cumulative = 0.0;
        let expected = counts
            .iter()
            .position(|c| {
                cumulative += c / total;
                u < cumulative
            })
            .unwrap_or(5);
        prop_assert_eq!(prior.action_at(0, u), expected);
        prop_assert_eq!(prior.action_at_in(Fixed::<6>, 0, u), expected);
    }
}
