use std::sync::Arc;

use proptest::prelude::*;
use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;

use super::*;
use crate::engine::learner::{Observation, OnlineConfig, OnlineQsap, Qsap, Schedule, TieBreak};
use crate::engine::mdp::{DenseMdp, Dynamic};
use crate::engine::prior::{Key, PriorTable, Pseudocount};

const Q0: f64 = 0.0;
const PATIENCE: f64 = DEFAULT_PATIENCE;

/// What the per-state patience leaves after `visits`.
fn after(visits: f64) -> f64 {
    PATIENCE / (PATIENCE + visits)
}

fn visited(visits: u64) -> Counts {
    Counts {
        visits,
        lapse: 0,
        evidence: 0.0,
    }
}

fn guarded(initial_q: f64) -> (Guard, LearnerConfig) {
    let guard = Guard {
        patience: Some(PATIENCE),
        ..Guard::NONE
    };
    let config = LearnerConfig {
        initial_q,
        exploration: Exploration::Guarded(guard),
        ..LearnerConfig::paper(10)
    };
    (guard, config)
}

#[test]
fn an_unvisited_state_trusts_its_prior_wholly() {
    let theta = [0.9, 0.05, 0.05];
    assert_eq!(trust(&[Q0, Q0, Q0], theta, Q0, after(0.0)), 1.0);
    assert_eq!(trust(&[-5.0, Q0, Q0], theta, Q0, after(0.0)), 1.0);
}

#[test]
fn a_wrong_priors_weight_falls_with_the_visits_its_q_values_do_not_confirm() {
    // The prior favours action 0; the learner's Q of it sinks below action 1's.
    let theta = [0.9, 0.05, 0.05];
    let weights: Vec<f64> = [0.0, 5.0, 20.0, 100.0, 1000.0]
        .iter()
        .map(|&visits| trust(&[-3.0, -1.0, Q0], theta, Q0, after(visits)))
        .collect();
    assert!(weights.windows(2).all(|w| w[1] < w[0]), "{weights:?}");
    assert_eq!(weights[2], 0.5, "half at the patience");
    assert!(weights[4] < 0.02, "{weights:?}");
    // Where Q confirms the prior, it keeps its weight however often visited.
    assert_eq!(trust(&[-1.0, -6.0, -6.0], theta, Q0, after(1000.0)), 1.0);
}

#[test]
fn the_counts_lower_the_weight_hyperbolically_and_multiply() {
    let guard = Guard {
        patience: Some(20.0),
        lapse: Some(1000.0),
        ..Guard::NONE
    };
    // Untried Q values: only the counts move the weight.
    let weight = |guard: &Guard, visits, lapse| {
        guard.weight(
            &[Q0; 2],
            || [0.9, 0.1],
            Q0,
            Counts {
                visits,
                lapse,
                evidence: 0.0,
            },
        )
    };
    let decay = |visits, lapse| weight(&guard, visits, lapse);
    assert_eq!(decay(0, 0), 1.0);
    assert_eq!(decay(20, 0), 0.5);
    assert_eq!(decay(0, 1000), 0.5);
    assert_eq!(decay(60, 3000), 0.25 * 0.25);
    let lapse_only = Guard {
        patience: None,
        ..guard
    };
    assert_eq!(weight(&lapse_only, 1_000_000, 4000), 0.2);
    // A flat prior keeps its weight.
    let counts = Counts {
        visits: 9,
        lapse: 9,
        evidence: 0.0,
    };
    assert_eq!(guard.weight(&[Q0; 2], || [0.5, 0.5], Q0, counts), 1.0);
}

/// The lapse L = 3,000 alone, lowering the weight by `decay`.
fn lapsed(decay: Decay) -> Guard {
    Guard {
        lapse: Some(DEFAULT_LAPSE),
        decay,
        ..Guard::NONE
    }
}

#[test]
fn the_faded_lapse_lowers_the_weight_exponentially() {
    let weight = |decay, theta: [f64; 2], lapse| {
        lapsed(decay).weight(
            &[Q0; 2],
            || theta,
            Q0,
            Counts {
                visits: 0,
                lapse,
                evidence: 0.0,
            },
        )
    };
    let faded = |lapse| weight(Decay::Exponential, [0.9, 0.1], lapse);
    assert_eq!(faded(0), 1.0);
    assert_eq!(faded(3000), (-1.0f64).exp());
    assert_eq!(faded(15_000), (-5.0f64).exp());
    // The hyperbolic lapse still leaves a sixth at 5 L.
    assert_eq!(weight(Decay::Hyperbolic, [0.9, 0.1], 15_000), 1.0 / 6.0);
    // A flat prior keeps its weight.
    assert_eq!(weight(Decay::Exponential, [0.5, 0.5], 15_000), 1.0);
}

#[test]
fn evidence_is_what_a_rows_counts_hold_beyond_their_smallest() {
    assert_eq!(evidence(&[1.0, 4.0, 2.0]), 4.0);
    // A pseudocount added to every action is no evidence.
    assert_eq!(evidence(&[11.0, 14.0, 12.0]), 4.0);
    assert_eq!(evidence(&[7.0, 7.0]), 0.0);
}

/// What a faded lapse L = 3,000 backed by `backing` leaves after `lapse`
/// steps at a state whose prior holds `evidence`.
fn backed_weight(backing: Option<f64>, lapse: u64, evidence: f64) -> f64 {
    let guard = Guard {
        backing,
        ..lapsed(Decay::Exponential)
    };
    let counts = Counts {
        visits: 0,
        lapse,
        evidence,
    };
    guard.weight(&[Q0; 2], || [0.9, 0.1], Q0, counts)
}

#[test]
fn a_backed_lapse_lasts_longer_where_more_evidence_backs_the_prior() {
    // The lapse is L (1 + e / 100): L at no evidence, 2 L at 100, 4 L at 300.
    let backed = |evidence| backed_weight(Some(100.0), 3000, evidence);
    assert_eq!(backed(0.0), (-1.0f64).exp());
    assert_eq!(backed(100.0), (-0.5f64).exp());
    assert_eq!(backed(300.0), (-0.25f64).exp());
    // Unbacked, evidence changes nothing.
    assert_eq!(backed_weight(None, 3000, 300.0), (-1.0f64).exp());
}

/// A corridor of `length` cells, its end terminal, and a prior at every cell
/// of `counts`: action 0 moves on, action 1 moves back (staying at the start).
fn corridor(length: u32, counts: [f64; 2]) -> (DenseMdp, ExplorationPrior) {
    let n = length as usize + 1;
    let next: Vec<u32> = (0..n as u32)
        .flat_map(|s| [(s + 1).min(length), s.saturating_sub(1)])
        .collect();
    let terminal: Vec<bool> = (0..n).map(|s| s == length as usize).collect();
    let mdp = DenseMdp::new(2, 0, next, vec![-1.0; 2 * n], terminal);
    let prior = ExplorationPrior::from_counts(n, 2, |_, c| c.copy_from_slice(&counts));
    (mdp, prior)
}

/// Steps of the first episode on a corridor of `length` cells whose prior
/// pushes back towards the start, fully exploratory.
fn steps_to_escape(decay: Decay, length: u32, seed: u64) -> u64 {
    let (mdp, prior) = corridor(length, [1.0, 19.0]);
    let config = LearnerConfig {
        epsilon: Schedule::Constant(1.0),
        exploration: Exploration::Guarded(Guard {
            lapse: Some(100.0),
            ..lapsed(decay)
        }),
        ..LearnerConfig::paper(1)
    };
    Qsap::new(&mdp, &prior, &config, seed)
        .unwrap()
        .run_episode()
        .steps
}

#[test]
fn a_faded_lapse_frees_a_trapped_walk_sooner_than_a_hyperbolic_one() {
    // With L = 100 the faded weight is below 1% after 500 steps; the
    // hyperbolic one keeps 1/6 at 500 and 1/21 at 2,000, a drift back
    // that a 20-cell corridor magnifies.
    let runs = 200;
    let stats = |decay| {
        let steps: Vec<f64> = (0..runs)
            .map(|seed| steps_to_escape(decay, 20, seed) as f64)
            .collect();
        let mean = steps.iter().sum::<f64>() / runs as f64;
        let var = steps.iter().map(|s| (s - mean).powi(2)).sum::<f64>() / (runs - 1) as f64;
        (mean, (var / runs as f64).sqrt())
    };
    let (faded, faded_se) = stats(Decay::Exponential);
    let (hyperbolic, hyperbolic_se) = stats(Decay::Hyperbolic);
    // Four standard errors of the difference.
    let margin = 4.0 * (faded_se.powi(2) + hyperbolic_se.powi(2)).sqrt();
    assert!(
        hyperbolic - faded > margin,
        "faded {faded:.0}, hyperbolic {hyperbolic:.0}, margin {margin:.0}"
    );
}

#[test]
fn a_learner_that_keeps_missing_the_goal_stops_trusting_its_prior() {
    // A chain 0 -> 1 -> 2 -> 3 (terminal): action 0 moves on, action 1
    // stays. The prior all but forbids moving on.
    let next = vec![1, 0, 2, 1, 3, 2, 3, 3];
    let mdp = DenseMdp::new(2, 0, next, vec![-1.0; 8], vec![false, false, false, true]);
    let prior = ExplorationPrior::from_counts(4, 2, |_, c| c.copy_from_slice(&[1e-9, 1.0]));
    let first_episode = |exploration| {
        let config = LearnerConfig {
            epsilon: Schedule::Constant(1.0),
            step_cap: 5_000,
            exploration,
            ..LearnerConfig::paper(1)
        };
        Qsap::new(&mdp, &prior, &config, 7).unwrap().run_episode()
    };
    // The paper's learner follows the prior and stays at the start.
    assert!(first_episode(Exploration::Paper).capped);
    // Counting the lapse, it falls back on uniform and reaches the end.
    let lapsed = first_episode(Exploration::LAPSE);
    assert!(!lapsed.capped, "{lapsed:?}");
}

/// The steps of the first `episodes` episodes on a corridor of 20 cells whose
/// prior pushes back towards the start, fully exploratory.
fn corridor_episodes(exploration: Exploration, flat: bool, seed: u64, episodes: usize) -> Vec<u64> {
    let (mdp, prior) = corridor(20, if flat { [1.0, 1.0] } else { [1.0, 19.0] });
    let config = LearnerConfig {
        epsilon: Schedule::Constant(1.0),
        step_cap: 100_000,
        exploration,
        ..LearnerConfig::paper(episodes)
    };
    let learned = crate::engine::learner::learn(&mdp, &prior, &config, seed, |_, _| {
        std::ops::ControlFlow::Continue(())
    })
    .unwrap();
    learned.episodes.iter().map(|e| e.steps).collect()
}

#[test]
fn a_racing_prior_episode_escapes_to_uniform_past_c_times_the_uniform_length() {
    let race: Exploration = "race:2".parse().unwrap();
    // The paper's learner, following the prior, never reaches the end.
    assert_eq!(
        corridor_episodes(Exploration::Paper, false, 4, 2),
        [100_000; 2]
    );
    for seed in 0..20 {
        // Uniform, then the prior: it draws uniformly from twice the first
        // episode's length on, a walk from wherever it got to.
        let steps = corridor_episodes(race, false, seed, 2);
        assert!(steps[1] >= 2 * steps[0], "{steps:?}");
        assert!(
            steps[1] < 2 * steps[0] + 20 * steps[0].max(400),
            "{steps:?}"
        );
    }
}

#[test]
fn a_race_over_a_flat_prior_is_the_papers_learner_bit_for_bit() {
    let race: Exploration = "race".parse().unwrap();
    for seed in 0..5 {
        assert_eq!(
            corridor_episodes(race, true, seed, 20),
            corridor_episodes(Exploration::Paper, true, seed, 20)
        );
    }
}

#[test]
fn the_same_seed_races_the_same_way() {
    let race: Exploration = "race:1.5".parse().unwrap();
    let run = |seed| corridor_episodes(race, false, seed, 30);
    assert_eq!(run(3), run(3));
    assert_ne!(run(3), run(4));
}

/// A session over two actions with theta (0.75, 0.25) at every key and a
/// constant `epsilon`.
fn session(epsilon: f64, exploration: Exploration) -> OnlineQsap {
    let prior = PriorTable::new(2, &Pseudocount::PerAction(vec![3.0, 1.0])).unwrap();
    let config = OnlineConfig {
        epsilon: Schedule::Constant(epsilon),
        learning_rate: Schedule::Constant(0.5),
        gamma: 0.9,
        initial_q: Q0,
        tie_break: TieBreak::Uniform,
        draw: ExplorationDraw::Mean,
        exploration,
        max_states: 10,
    };
    OnlineQsap::new(config, Arc::new(prior), 3).unwrap()
}

/// A step of a [`session`] at `state` with reward 0.
fn at(state: i64, terminal: bool) -> Observation {
    Observation {
        state: Key::new([state]),
        observation: None,
        reward: 0.0,
        terminal,
        truncated: false,
        allowed: None,
    }
}

/// A [`session`]'s theta (0.75, 0.25) keeping weight `w`, the rest uniform.
fn mixed(w: f64) -> Vec<f64> {
    vec![w * 0.75 + (1.0 - w) / 2.0, w * 0.25 + (1.0 - w) / 2.0]
}

fn assert_mixed(pmf: &[f64], w: f64) {
    let expected = mixed(w);
    assert!(
        pmf.iter()
            .zip(&expected)
            .all(|(p, e)| (p - e).abs() < 1e-12),
        "weight {w}: {pmf:?} against {expected:?}"
    );
}

#[test]
fn the_lapse_lowers_a_sessions_trust_step_by_step_and_a_terminal_state_restores_it() {
    // Rewards 0 leave Q at its initial value, so only the lapse L = 1
    // moves the weight: w = 1 / (1 + steps since the last terminal state).
    let mut learner = session(1.0, "lapse:1".parse().unwrap());
    let mut step = |state: i64, terminal| learner.step(at(state, terminal)).unwrap().pmf;
    for (lapse, state) in [(0.0, 0), (1.0, 1), (2.0, 0)] {
        assert_mixed(&step(state, false), 1.0 / (1.0 + lapse));
    }
    assert!(step(2, true).is_empty());
    assert_eq!(step(0, false), mixed(1.0));
}

#[test]
fn a_sessions_lapse_is_backed_by_its_observations_evidence() {
    // Counts (3, 1) hold evidence 2, so backed:2 makes the lapse L = 1
    // twice as long: w = 2 / (2 + 1) after one step.
    let mut learner = session(1.0, "lapse:1+backed:2".parse().unwrap());
    learner.step(at(0, false)).unwrap();
    assert_mixed(&learner.step(at(1, false)).unwrap().pmf, 2.0 / 3.0);
}

/// The first pmf of a [`session`], all greedy (epsilon 0) and every Q value tied.
fn first_greedy_pmf(exploration: Exploration) -> Vec<f64> {
    let mut learner = session(0.0, exploration);
    learner.step(at(0, false)).unwrap().pmf
}

#[test]
fn a_wary_greedy_step_breaks_its_ties_by_the_prior() {
    assert_eq!(first_greedy_pmf(Exploration::WARY), vec![0.75, 0.25]);
    assert_eq!(first_greedy_pmf(Exploration::FADE), vec![0.5, 0.5]);
    assert_eq!(
        Exploration::WARY.tie_break(TieBreak::Uniform),
        TieBreak::Prior
    );
    assert_eq!(
        Exploration::WATCHFUL.tie_break(TieBreak::Uniform),
        TieBreak::Uniform
    );
    // The fixed-MDP learner: every Q tied, the prior all on action 1.
    let prior = ExplorationPrior::from_counts(1, 3, |_, c| c.copy_from_slice(&[1e-9, 1.0, 1e-9]));
    let config = LearnerConfig {
        epsilon: Schedule::Constant(0.0),
        ..LearnerConfig::paper(1)
    };
    let Exploration::Guarded(wary) = Exploration::WARY else {
        unreachable!("wary is guarded")
    };
    let q = QTable::new(1, 3, Q0);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
    let (mut visits, mut lapse) = (vec![0; 1], 0);
    for _ in 0..100 {
        let action = wary.select_action(
            &q,
            &prior,
            0,
            0.0,
            &config,
            &mut visits,
            &mut lapse,
            false,
            &mut rng,
        );
        assert_eq!(action, 1);
    }
}

#[test]
fn a_shaped_learner_starts_from_q0_plus_beta_times_the_log_of_the_priors_share() {
    // State 0's prior favours action 1 four to one; state 1's is flat.
    let prior = ExplorationPrior::from_counts(2, 2, |state, c| {
        c.copy_from_slice(&[[1.0, 4.0], [2.0, 2.0]][state as usize])
    });
    let mdp = DenseMdp::new(2, 0, vec![1, 1, 1, 1], vec![-1.0; 4], vec![false, true]);
    let initial = |exploration| {
        let config = LearnerConfig {
            initial_q: 0.5,
            exploration,
            ..LearnerConfig::paper(1)
        };
        let learner = Qsap::new(&mdp, &prior, &config, 1).unwrap();
        [learner.q().row(0).to_vec(), learner.q().row(1).to_vec()]
    };
    // beta 2: 0.5 + 2 ln(1/4) = 0.5 - 2.772589 at the unfavoured action.
    let [shaped, flat] = initial("shaped:2".parse().unwrap());
    assert!((shaped[0] - (0.5 - 2.772589)).abs() < 1e-6, "{shaped:?}");
    assert_eq!((shaped[1], flat), (0.5, vec![0.5, 0.5]));
    assert_eq!(initial(Exploration::Paper), [vec![0.5; 2], vec![0.5; 2]]);
}

#[test]
fn a_sessions_new_state_starts_from_q_shaped_by_its_observations_prior() {
    let first_q = |exploration| {
        let mut learner = session(1.0, exploration);
        learner.step(at(0, false)).unwrap();
        learner.q_values(&Key::new([0])).unwrap().to_vec()
    };
    // theta (0.75, 0.25): beta 3 ln(1/3) = -3.295837 at action 1.
    let q = first_q(Exploration::SHAPED);
    assert_eq!(q[0], Q0);
    assert!((q[1] - (Q0 - 3.295837)).abs() < 1e-6, "{q:?}");
    // The paper's session starts every row at q0.
    assert_eq!(first_q(Exploration::Paper), [Q0, Q0]);
}

#[test]
fn a_uniform_prior_is_never_distrusted() {
    let prior = ExplorationPrior::uniform(1, 6);
    let q = [-3.0, -1.0, -7.5, -0.25, -100.0, -2.0];
    let (guard, _) = guarded(Q0);
    let counts = Counts {
        visits: 1_000_000,
        lapse: 0,
        evidence: 0.0,
    };
    assert_eq!(guard.weight(&q, || prior.thetas(0), Q0, counts), 1.0);
}

#[test]
fn at_full_trust_the_guarded_draw_is_the_papers() {
    let prior =
        ExplorationPrior::from_counts(1, 4, |_, c| c.copy_from_slice(&[5.0, 1.0, 2.0, 1.0]));
    let (guard, config) = guarded(Q0);
    let mut a = Xoshiro256PlusPlus::seed_from_u64(3);
    let mut b = a.clone();
    for _ in 0..1000 {
        let action = guard.explore(&[Q0; 4], &prior, 0, &config, visited(0), false, &mut a);
        assert_eq!(action, prior.sample_from_mean(Dynamic(4), 0, &mut b));
    }
}

#[test]
fn a_distrusted_prior_explores_nearly_uniformly() {
    // Action 0 holds all the prior's mass and the worst tried Q value.
    let prior = ExplorationPrior::from_counts(1, 3, |_, c| c.copy_from_slice(&[1e6, 1e-3, 1e-3]));
    let row = [-10.0, -1.0, Q0];
    let visits = 1_000_000;
    let w = trust(&row, prior.thetas(0), Q0, after(visits as f64));
    assert!(w < 1e-4, "{w}");
    let (guard, config) = guarded(Q0);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
    let mut counts = [0u32; 3];
    let n = 30_000;
    for _ in 0..n {
        counts[guard.explore(&row, &prior, 0, &config, visited(visits), false, &mut rng)] += 1;
    }
    // Binomial(n, 1/3): sd 82, so 5 sd is 410.
    for c in counts {
        assert!(
            (f64::from(c) - f64::from(n) / 3.0).abs() < 410.0,
            "{counts:?}"
        );
    }
}

#[test]
fn the_same_seed_explores_the_same_way() {
    let prior = ExplorationPrior::from_counts(1, 3, |_, c| c.copy_from_slice(&[8.0, 1.0, 1.0]));
    let (guard, config) = guarded(Q0);
    let config = LearnerConfig {
        draw: ExplorationDraw::Dirichlet,
        ..config
    };
    let row = [-4.0, -1.0, Q0];
    let actions = |seed| {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        (0..200)
            .map(|_| guard.explore(&row, &prior, 0, &config, visited(50), false, &mut rng))
            .collect::<Vec<_>>()
    };
    assert_eq!(actions(9), actions(9));
    assert_ne!(actions(9), actions(10));
}

/// A prior over four actions whose shaped initial values are 3 ln(alpha / 4).
fn shaped_prior() -> (ExplorationPrior, [f64; 4]) {
    let alpha = [4.0, 2.0, 1.0, 1.0];
    let prior = ExplorationPrior::from_counts(1, 4, |_, c| c.copy_from_slice(&alpha));
    let q0 = alpha.map(|a| DEFAULT_SHAPING * (a / 4.0f64).ln());
    (prior, q0)
}

/// How often each of four actions is drawn in `n` exploratory steps at
/// `row`, `lapse` steps since the last success.
fn explored(
    exploration: Exploration,
    prior: &ExplorationPrior,
    row: &[f64],
    lapse: u64,
    n: u32,
) -> [u32; 4] {
    let Exploration::Guarded(guard) = exploration else {
        panic!("{exploration} explores as the paper");
    };
    let config = LearnerConfig {
        exploration,
        ..LearnerConfig::paper(10)
    };
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
    let mut counts = [0u32; 4];
    for _ in 0..n {
        let counts_now = Counts {
            lapse,
            ..visited(0)
        };
        counts[guard.explore(row, prior, 0, &config, counts_now, false, &mut rng)] += 1;
    }
    counts
}

/// Each count within 5 standard deviations of Binomial(n, p).
fn assert_drawn_as(counts: [u32; 4], pmf: [f64; 4], n: u32) {
    let n = f64::from(n);
    for (c, p) in counts.iter().zip(pmf) {
        let sd = (n * p * (1.0 - p)).sqrt();
        assert!(
            (f64::from(*c) - n * p).abs() < 5.0 * sd,
            "{counts:?} against {pmf:?}"
        );
    }
}

#[test]
fn a_boltzmann_draw_is_theta_until_something_is_learnt() {
    let (prior, q0) = shaped_prior();
    let n = 40_000;
    let counts = explored(Exploration::BOLTZMANN, &prior, &q0, 0, n);
    assert_drawn_as(counts, [0.5, 0.25, 0.125, 0.125], n);
}

#[test]
fn a_boltzmann_draw_is_a_softmax_of_q_over_beta() {
    // Action 0's value fell by 6 since the start, so its weight falls by
    // exp(-6 / 3): the draw is exp(Q / 3) normalised, whatever theta was.
    let (prior, q0) = shaped_prior();
    let mut row = q0;
    row[0] -= 6.0;
    let softmax = row.map(|q| (q / DEFAULT_SHAPING).exp());
    let total: f64 = softmax.iter().sum();
    let n = 40_000;
    let counts = explored(Exploration::BOLTZMANN, &prior, &row, 0, n);
    assert_drawn_as(counts, softmax.map(|w| w / total), n);
}

#[test]
fn as_its_trust_fades_a_valued_draw_becomes_the_uniform_arms() {
    // Fade L = 1 after 50 steps leaves the prior e^-50: the draw is the
    // uniform arm's, exp((Q - q0) / T). At T = 1, below beta = 3, the
    // shaped start Q0 = 3 ln(alpha / 4) is then drawn as alpha^3, where
    // the prior's part at full trust draws theta (with T = beta both
    // would be exp(Q / beta)).
    let (prior, q0) = shaped_prior();
    let cubed = [64.0, 8.0, 1.0, 1.0].map(|w| w / 74.0);
    let n = 40_000;
    let faded = "pooled+shaped+valued:1+fade:1".parse().unwrap();
    assert_drawn_as(explored(faded, &prior, &q0, 50, n), cubed, n);
    assert_drawn_as(
        explored(faded, &prior, &q0, 0, n),
        [0.5, 0.25, 0.125, 0.125],
        n,
    );
}

#[test]
fn a_sessions_valued_pmf_is_the_distribution_the_dense_learner_draws_from() {
    // Trust between none and full (fade L = 1 after one step: w = 1/e),
    // T = 1 below beta, so that the prior's part and the uniform part
    // differ, and a row that learnt something.
    let (prior, q0) = shaped_prior();
    let row = [q0[0] - 2.0, q0[1] + 1.0, q0[2], q0[3] - 0.5];
    let exploration: Exploration = "pooled+shaped+valued:1+fade:1".parse().unwrap();
    let mut pmf: Vec<f64> = prior.thetas(0).collect();
    let counts = Counts {
        lapse: 1,
        ..visited(0)
    };
    exploration.mix(&mut pmf, &row, prior.counts(0), Q0, counts);
    let n = 40_000;
    let drawn = explored(exploration, &prior, &row, 1, n);
    assert_drawn_as(drawn, [pmf[0], pmf[1], pmf[2], pmf[3]], n);
}

#[test]
fn the_values_weigh_a_uniform_priors_draws_too() {
    let prior = ExplorationPrior::uniform(1, 4);
    let row = [Q0, -3.0, Q0, -6.0];
    let weights = [1.0, (-1.0f64).exp(), 1.0, (-2.0f64).exp()];
    let total: f64 = weights.iter().sum();
    let n = 40_000;
    let counts = explored("valued".parse().unwrap(), &prior, &row, 0, n);
    assert_drawn_as(counts, weights.map(|w| w / total), n);
}

#[test]
fn a_sessions_pmf_is_weighed_by_what_its_values_learnt() {
    // The session's prior is theta (0.75, 0.25); a step of reward -1 at
    // state 0 lowers Q(0, a) by the learning rate 0.5.
    let mut learner = session(1.0, "valued:1".parse().unwrap());
    let first = learner.step(at(0, false)).unwrap();
    assert_eq!(first.pmf, vec![0.75, 0.25]);
    let taken = first.action.unwrap();
    learner
        .step(Observation {
            reward: -1.0,
            ..at(0, false)
        })
        .unwrap();
    let pmf = learner.step(at(0, false)).unwrap().pmf;
    let learnt = learner.q_values(&Key::new([0])).unwrap().to_vec();
    let weights: Vec<f64> = [0.75, 0.25]
        .iter()
        .zip(&learnt)
        .map(|(p, q)| p * (q - Q0).exp())
        .collect();
    let total: f64 = weights.iter().sum();
    assert!(learnt[taken] < Q0, "{learnt:?}");
    for (p, w) in pmf.iter().zip(&weights) {
        assert!((p - w / total).abs() < 1e-12, "{pmf:?} against {weights:?}");
    }
}

#[test]
fn names_parse_and_print_back() {
    for name in [
        "paper",
        "trust",
        "pooled",
        "guarded",
        "trust:5",
        "guarded:40",
        "lapse",
        "watchful",
        "lapse:300",
        "watchful:250",
        "pooled+trust+lapse",
        "trust:5+lapse:50",
        "fade",
        "wary",
        "fade:500",
        "wary:1000",
        "trust+fade",
        "pooled+trust+fade:20",
        "pooled+fade",
        "ties",
        "lapse+ties",
        "shaped",
        "shaped:0.5",
        "wary+shaped",
        "watchful:500+shaped:10",
        "pooled+shaped",
        "wary:2000+shaped",
        "pooled+fade+shaped",
        "wary+backed+shaped",
        "wary+backed:30",
        "wary:10000+backed:30+shaped",
        "lapse+backed",
        "pooled+fade+backed:5",
        "valued",
        "valued:0.5",
        "boltzmann",
        "pooled+fade+shaped+valued",
        "wary+backed+shaped+valued:2",
        "race",
        "race:1.5",
        "pooled+race",
        "pooled+shaped+race:3",
        "wary+backed+shaped+race",
        "pooled+shaped+valued+race",
    ] {
        let exploration: Exploration = name.parse().unwrap();
        assert_eq!(exploration.to_string(), name);
    }
    assert_eq!("pooled+lapse".parse(), Ok(Exploration::WATCHFUL));
    assert_eq!("pooled+fade+ties".parse(), Ok(Exploration::WARY));
    assert_eq!("fade".parse(), Ok(Exploration::FADE));
    assert_eq!("shaped".parse(), Ok(Exploration::SHAPED));
    assert_eq!(
        "ties+shaped+pooled+fade".parse(),
        Ok(Exploration::WARY_SHAPED)
    );
    assert_eq!(
        "pooled+fade:3000+ties+backed:100+shaped".parse(),
        Ok(Exploration::WARY_BACKED_SHAPED)
    );
    assert_eq!("pooled+shaped+valued".parse(), Ok(Exploration::BOLTZMANN));
    assert!("valued:0".parse::<Exploration>().is_err());
    assert!("boltzmann:2".parse::<Exploration>().is_err());
    assert!("backed".parse::<Exploration>().is_err());
    assert!("shaped+backed".parse::<Exploration>().is_err());
    assert!("wary+backed:0".parse::<Exploration>().is_err());
    assert!("shaped:0".parse::<Exploration>().is_err());
    assert!("shaped:inf".parse::<Exploration>().is_err());
    assert!("guarded+shaped".parse::<Exploration>().is_err());
    assert!("wary:0".parse::<Exploration>().is_err());
    assert_eq!("pooled+trust".parse(), Ok(Exploration::GUARDED));
    assert!("guarded:0".parse::<Exploration>().is_err());
    assert!("lapse:-1".parse::<Exploration>().is_err());
    assert!("paper+lapse".parse::<Exploration>().is_err());
    assert!("pooled:2".parse::<Exploration>().is_err());
    assert!("careful".parse::<Exploration>().is_err());
    assert_eq!(
        "race+pooled".parse::<Exploration>().map(|e| e.to_string()),
        Ok("pooled+race".to_string())
    );
}

#[test]
fn a_setting_two_parts_give_differently_is_refused_by_name() {
    assert_each_refused_naming(&[
        ("shaped:2+boltzmann", "shaping beta"),
        ("boltzmann+valued:1", "temperature"),
        ("lapse:5+fade", "lapse"),
        ("wary+lapse", "lapse"),
        ("trust:5+guarded", "patience"),
        ("lapse+backed:2+backed:3", "backing"),
        ("race:2+race:3", "escape"),
    ]);
    // The same setting twice is no conflict.
    assert_eq!(
        "boltzmann+shaped+pooled".parse(),
        Ok(Exploration::BOLTZMANN)
    );
    assert_eq!("wary+fade".parse(), Ok(Exploration::WARY));
    assert_eq!(
        "boltzmann+fade"
            .parse::<Exploration>()
            .map(|e| e.to_string()),
        Ok("pooled+fade+shaped+valued".to_string())
    );
}

#[test]
fn a_part_out_of_range_is_named_in_its_error() {
    assert_each_refused_naming(&[
        ("wary+backed:0", "backed's evidence"),
        ("shaped:inf", "shaped's beta"),
        ("lapse:-1", "the lapse's length"),
        ("guarded:0", "trust's patience"),
        ("valued:nan", "valued's temperature"),
        ("race:0", "race's escape"),
    ]);
}

/// Each strategy name is refused, its error mentioning what is given.
fn assert_each_refused_naming(cases: &[(&str, &str)]) {
    for (strategy, mention) in cases {
        let error = strategy.parse::<Exploration>().unwrap_err();
        assert!(error.contains(mention), "{strategy}: {error}");
    }
}

fn pmf_and_q() -> impl Strategy<Value = (Vec<f64>, Vec<f64>)> {
    (2usize..8).prop_flat_map(|n| {
        (
            prop::collection::vec(1e-3..1e3f64, n),
            prop::collection::vec(prop_oneof![Just(Q0), -1e3..1e3f64], n),
        )
    })
}

proptest! {
    #[test]
    fn the_mixed_distribution_stays_on_the_simplex(
        (counts, q) in pmf_and_q(),
        visits in 0u64..1_000_000,
        patience in 1e-3..1e3f64,
        valued in any::<bool>(),
    ) {
        let total: f64 = counts.iter().sum();
        let mut theta: Vec<f64> = counts.iter().map(|c| c / total).collect();
        let guard = Guard {
            patience: Some(patience),
            lapse: Some(patience),
            valued: valued.then_some(patience),
            ..Guard::NONE
        };
        Exploration::Guarded(guard).mix(&mut theta, &q, &counts, Q0, Counts {
            visits,
            lapse: visits / 2,
            evidence: 0.0,
        });
        prop_assert!(theta.iter().all(|&p| (0.0..=1.0).contains(&p)));
        prop_assert!((theta.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn at_full_trust_a_valued_pmf_moves_each_odds_by_what_the_values_learnt(
        (counts, q) in (2usize..8).prop_flat_map(|n| {
            (
                prop::collection::vec(1e-3..1e3f64, n),
                prop::collection::vec(-20.0..20.0f64, n),
            )
        }),
        t in 0.5..10.0f64,
    ) {
        let total: f64 = counts.iter().sum();
        let theta: Vec<f64> = counts.iter().map(|c| c / total).collect();
        let mut pmf = theta.clone();
        let guard = Guard {
            valued: Some(t),
            ..Guard::NONE
        };
        Exploration::Guarded(guard).mix(&mut pmf, &q, &counts, Q0, visited(0));
        for a in 1..pmf.len() {
            let odds = (pmf[a] / pmf[0]).ln();
            let expected = (theta[a] / theta[0]).ln() + (q[a] - q[0]) / t;
            prop_assert!((odds - expected).abs() < 1e-9, "{odds} against {expected}");
        }
    }

    #[test]
    fn backing_never_lowers_the_priors_weight_nor_does_more_evidence(
        lapse in 0u64..1_000_000,
        evidence in 0.0..1e4f64,
        more in 0.0..1e4f64,
        backing in 1e-3..1e3f64,
    ) {
        let w = backed_weight(Some(backing), lapse, evidence);
        prop_assert!((0.0..=1.0).contains(&w));
        prop_assert!(backed_weight(None, lapse, evidence) <= w);
        prop_assert!(w <= backed_weight(Some(backing), lapse, evidence + more));
    }

    #[test]
    fn trust_lies_in_the_unit_interval_and_never_rises_with_visits(
        (counts, q) in pmf_and_q(),
        visits in 0.0..1e6f64,
        more in 0.0..1e6f64,
    ) {
        let w = trust(&q, counts.iter().copied(), Q0, after(visits));
        let later = trust(&q, counts.iter().copied(), Q0, after(visits + more));
        prop_assert!((0.0..=1.0).contains(&w));
        prop_assert!(later <= w);
    }

    #[test]
    fn lowering_the_q_of_the_priors_favourite_never_raises_trust(
        (counts, q) in pmf_and_q(),
        drop in 0.0..100.0f64,
        visits in 0.0..1e4f64,
    ) {
        let favourite = (0..counts.len())
            .max_by(|&a, &b| counts[a].total_cmp(&counts[b]))
            .unwrap();
        let mut before = q.clone();
        if before[favourite] == Q0 {
            before[favourite] = -1.0;
        }
        let others: Vec<f64> = (0..q.len())
            .filter(|&a| a != favourite && q[a] != Q0)
            .map(|a| q[a])
            .collect();
        let floor = others.iter().copied().fold(f64::INFINITY, f64::min);
        let ceiling = others.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        // Within the other tried actions' range, so that their spread
        // stays the scale: past it the spread moves too.
        prop_assume!(floor.is_finite() && (floor..=ceiling).contains(&before[favourite]));
        let mut lowered = before.clone();
        lowered[favourite] = (before[favourite] - drop).max(floor);
        prop_assume!(lowered[favourite] != Q0);
        let w = |q: &[f64]| trust(q, counts.iter().copied(), Q0, after(visits));
        prop_assert!(w(&lowered) <= w(&before) + 1e-9);
    }
}
