//! epsilon-QSAP: epsilon-greedy Q-learning whose exploratory actions are drawn
//! from an action prior (the paper's Algorithm 1).
//!
//! Pure and deterministic given the seed: the same MDP, prior, configuration
//! and seed give the same curve bit for bit.

mod exploration;
mod guard;
mod online;
mod schedule;

pub use exploration::ExplorationPrior;
pub use guard::{
    Arm, Counts, DEFAULT_ESCAPE, DEFAULT_LAPSE, DEFAULT_PATIENCE, DEFAULT_SHAPING, Decay,
    Exploration, Guard, Plan, Race, WINDOW, trust,
};
pub use online::{CommitRule, Decision, Observation, OnlineConfig, OnlineError, OnlineQsap};
pub use schedule::Schedule;

use std::ops::ControlFlow;

use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

use crate::engine::heap;
use crate::engine::mdp::{DenseMdp, Dynamic, Fixed, StateId, Width};

/// The default step cap of an episode (factory-domain.md).
pub const DEFAULT_STEP_CAP: u64 = 100_000;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LearnerError {
    #[error("{name} schedule {schedule:?} leaves [0, 1]")]
    InvalidSchedule {
        name: &'static str,
        schedule: Schedule,
    },
    #[error("gamma must lie in [0, 1), got {0}")]
    InvalidGamma(f64),
    #[error("the step cap must be at least 1")]
    ZeroStepCap,
    #[error("initial q value must be finite, got {0}")]
    InvalidInitialQ(f64),
    /// A strategy part's parameter out of range, named by its part.
    #[error("{part} must be finite and positive, got {value}")]
    InvalidPart { part: &'static str, value: f64 },
    #[error("trust cannot be combined with shaping: it tells an untried action by its initial Q")]
    ShapedTrust,
    #[error(
        "the prior covers {prior} states and {prior_actions} actions, the MDP {mdp} and {mdp_actions}"
    )]
    PriorShape {
        prior: usize,
        prior_actions: usize,
        mdp: usize,
        mdp_actions: usize,
    },
}

/// How the greedy step picks among actions tied for the highest Q value.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum TieBreak {
    /// Uniformly at random: the paper's argmax.
    #[default]
    Uniform,
    /// In proportion to the prior mean: an extension beyond the paper.
    Prior,
}

/// How an exploratory action is drawn from the prior.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum ExplorationDraw {
    /// a ~ Cat(alpha / sum alpha): the same marginal as the explicit draw, faster.
    #[default]
    Mean,
    /// theta ~ Dir(alpha), then a ~ Cat(theta), at every exploratory step.
    Dirichlet,
}

/// Every hyperparameter of a learning run, named and defaulted in one place.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LearnerConfig {
    pub episodes: usize,
    pub epsilon: Schedule,
    pub learning_rate: Schedule,
    pub gamma: f64,
    pub step_cap: u64,
    /// Q(s, a) before learning. With rewards mostly negative, 0 is optimistic.
    pub initial_q: f64,
    pub tie_break: TieBreak,
    pub draw: ExplorationDraw,
    /// How exploratory steps use the prior; absent from records made before it.
    #[serde(default)]
    pub exploration: Exploration,
}

impl LearnerConfig {
    /// The defaults of the authors' journal version: gamma 0.99, epsilon from
    /// 0.9 and the learning rate from 0.5, both annealed after each episode.
    /// The schedule is ours (the paper gives none): each decays by a constant
    /// factor, epsilon to 1% of its start halfway through the run, the
    /// learning rate to 10% of its start at the end.
    pub fn paper(episodes: usize) -> Self {
        LearnerConfig {
            episodes,
            epsilon: Schedule::exponential_reaching(0.9, 0.01, episodes / 2),
            learning_rate: Schedule::exponential_reaching(0.5, 0.1, episodes),
            gamma: 0.99,
            step_cap: DEFAULT_STEP_CAP,
            initial_q: 0.0,
            tie_break: TieBreak::Uniform,
            draw: ExplorationDraw::Mean,
            exploration: Exploration::Paper,
        }
    }

    pub fn validate(&self) -> Result<(), LearnerError> {
        self.epsilon.validate("epsilon")?;
        self.learning_rate.validate("learning rate")?;
        if !(0.0..1.0).contains(&self.gamma) {
            return Err(LearnerError::InvalidGamma(self.gamma));
        }
        if self.step_cap == 0 {
            return Err(LearnerError::ZeroStepCap);
        }
        if !self.initial_q.is_finite() {
            return Err(LearnerError::InvalidInitialQ(self.initial_q));
        }
        self.exploration.validate()
    }
}

/// What one episode did.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeStats {
    /// The undiscounted sum of rewards.
    pub total_reward: f64,
    pub steps: u64,
    /// The step cap ended the episode before a terminal state.
    pub capped: bool,
}

/// Q(s, a) in one flat array, a row per state.
#[derive(Clone, Debug, PartialEq)]
pub struct QTable {
    n_actions: usize,
    values: Vec<f64>,
}

impl QTable {
    pub fn new(n_states: usize, n_actions: usize, initial: f64) -> Self {
        QTable {
            n_actions,
            values: vec![initial; n_states * n_actions],
        }
    }

    #[inline]
    pub fn row(&self, state: StateId) -> &[f64] {
        self.row_in(Dynamic(self.n_actions), state)
    }

    /// [`Self::row`] with the table's width given as `width`.
    #[inline(always)]
    fn row_in<W: Width>(&self, width: W, state: StateId) -> &[f64] {
        debug_assert_eq!(width.get(), self.n_actions);
        let start = state as usize * width.get();
        &self.values[start..start + width.get()]
    }

    fn row_mut(&mut self, state: StateId) -> &mut [f64] {
        let start = state as usize * self.n_actions;
        &mut self.values[start..start + self.n_actions]
    }

    #[inline]
    fn max(&self, state: StateId) -> f64 {
        row_max(self.row(state))
    }

    /// Line 7 of Algorithm 1: Q(s,a) += lr [r + gamma max Q(s',.) - Q(s,a)];
    /// `width` is the action count, [`Dynamic`] unless the caller's step is
    /// compiled for one. Returns max Q(s',.) (0 at a terminal state), which
    /// the next greedy step at s' need not find again unless s' is s.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub fn update<W: Width>(
        &mut self,
        width: W,
        state: StateId,
        action: usize,
        reward: f64,
        next: Option<StateId>,
        gamma: f64,
        learning_rate: f64,
    ) -> f64 {
        debug_assert_eq!(width.get(), self.n_actions);
        let future = next.map_or(0.0, |s| row_max(self.row_in(width, s)));
        let q = &mut self.values[state as usize * width.get() + action];
        *q += learning_rate * (reward + gamma * future - *q);
        future
    }

    /// Grows the table to hold `n_states` rows (for environments discovered
    /// step by step).
    pub fn grow(&mut self, n_states: usize, initial: f64) {
        let len = n_states * self.n_actions;
        if len > self.values.len() {
            self.values.resize(len, initial);
        }
    }

    /// What the values hold on the heap once `count` more rows are grown
    /// one by one (0: now).
    pub fn heap_bytes_after(&self, count: usize) -> usize {
        heap::vec_bytes_after(&self.values, self.n_actions, count)
    }

    pub fn n_states(&self) -> usize {
        self.values.len() / self.n_actions
    }

    /// The greedy actions at `state`: every action with the highest Q value.
    pub fn greedy_actions(&self, state: StateId) -> Vec<usize> {
        let row = self.row(state);
        let max = self.max(state);
        (0..row.len()).filter(|&a| row[a] == max).collect()
    }
}

/// Line 5 of Algorithm 1: with probability 1 - epsilon the greedy action,
/// otherwise an action drawn from the prior; `width` is the action count,
/// [`Dynamic`] unless the caller's step is compiled for one. `known_max` is
/// the state's largest Q value where the caller has it already.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub fn select_action<W: Width, R: Rng>(
    width: W,
    q: &QTable,
    prior: &ExplorationPrior,
    state: StateId,
    epsilon: f64,
    tie_break: TieBreak,
    draw: ExplorationDraw,
    known_max: Option<f64>,
    rng: &mut R,
) -> usize {
    if rng.random::<f64>() < epsilon {
        return match draw {
            ExplorationDraw::Mean => prior.sample_from_mean(width, state, rng),
            ExplorationDraw::Dirichlet => prior.sample_through_dirichlet(state, rng),
        };
    }
    let row = q.row_in(width, state);
    let max = known_max.unwrap_or_else(|| row_max(row));
    greedy(row, max, prior, state, tie_break, rng)
}

/// The largest of `row`, finite values assumed (no NaN handling on the step path).
#[inline]
fn row_max(row: &[f64]) -> f64 {
    row.iter()
        .copied()
        .fold(f64::NEG_INFINITY, |m, v| if v > m { v } else { m })
}

/// The action with the highest Q value, `max` (the row's [`row_max`]);
/// ties broken as `tie_break` says. Always inlined, so that a row of a width
/// known when compiled unrolls.
#[inline(always)]
fn greedy<R: Rng>(
    row: &[f64],
    max: f64,
    prior: &ExplorationPrior,
    state: StateId,
    tie_break: TieBreak,
    rng: &mut R,
) -> usize {
    // Counted without branches: the ties, and the sum of their indices,
    // which is the greedy action when there is one.
    let (ties, first) = row
        .iter()
        .enumerate()
        .map(|(a, &v)| (usize::from(v == max), a))
        .fold((0, 0), |(ties, sum), (hit, a)| (ties + hit, sum + hit * a));
    let tied = || (0..row.len()).filter(move |&a| row[a] == max);
    if ties == 1 {
        return first;
    }
    match tie_break {
        TieBreak::Uniform => {
            let pick = rng.random_range(0..ties as u32);
            tied().nth(pick as usize).unwrap_or(0)
        }
        TieBreak::Prior => {
            let mass: f64 = tied().map(|a| prior.theta(state, a)).sum();
            let mut u = rng.random::<f64>() * mass;
            for a in tied() {
                u -= prior.theta(state, a);
                if u < 0.0 {
                    return a;
                }
            }
            tied().next().unwrap_or(0)
        }
    }
}

/// The result of a learning run.
#[derive(Clone, Debug, PartialEq)]
pub struct Learned {
    pub episodes: Vec<EpisodeStats>,
    pub q: QTable,
}

impl Learned {
    pub fn total_steps(&self) -> u64 {
        self.episodes.iter().map(|e| e.steps).sum()
    }
}

/// epsilon-QSAP on one MDP, an episode at a time: what [`learn`] loops over,
/// and what a caller advancing several repeats in lockstep drives itself.
pub struct Qsap<'a> {
    mdp: &'a DenseMdp,
    prior: &'a ExplorationPrior,
    config: &'a LearnerConfig,
    rng: Xoshiro256PlusPlus,
    q: QTable,
    episode: usize,
    /// Actions chosen at each state, where guarded exploration needs them.
    visits: Vec<u32>,
    /// Actions chosen since the last terminal state, where guarded exploration needs them.
    lapse: u64,
    /// The race between the prior's draws and uniform's, where the strategy
    /// races them.
    race: Option<Race>,
}

impl<'a> Qsap<'a> {
    pub fn new(
        mdp: &'a DenseMdp,
        prior: &'a ExplorationPrior,
        config: &'a LearnerConfig,
        seed: u64,
    ) -> Result<Self, LearnerError> {
        config.validate()?;
        if prior.n_states() != mdp.n_states() || prior.n_actions() != mdp.n_actions() {
            return Err(LearnerError::PriorShape {
                prior: prior.n_states(),
                prior_actions: prior.n_actions(),
                mdp: mdp.n_states(),
                mdp_actions: mdp.n_actions(),
            });
        }
        let mut q = QTable::new(mdp.n_states(), mdp.n_actions(), config.initial_q);
        config
            .exploration
            .shape_table(&mut q, prior, config.initial_q);
        Ok(Qsap {
            mdp,
            prior,
            config,
            rng: Xoshiro256PlusPlus::seed_from_u64(seed),
            q,
            episode: 0,
            visits: vec![0; config.exploration.counts_visits() as usize * mdp.n_states()],
            lapse: 0,
            race: config.exploration.race(prior),
        })
    }

    /// Episodes run so far.
    pub fn episodes_done(&self) -> usize {
        self.episode
    }

    pub fn q(&self) -> &QTable {
        &self.q
    }

    /// One episode of Algorithm 1 (lines 3-9), with this episode's epsilon
    /// and learning rate.
    pub fn run_episode(&mut self) -> EpisodeStats {
        // The factory's six actions and a grid world's four get a step
        // compiled for their width.
        match self.mdp.n_actions() {
            6 => self.run_episode_in(Fixed::<6>),
            4 => self.run_episode_in(Fixed::<4>),
            n => self.run_episode_in(Dynamic(n)),
        }
    }

    fn run_episode_in<W: Width>(&mut self, width: W) -> EpisodeStats {
        let Qsap {
            mdp,
            prior,
            config,
            rng,
            q,
            episode,
            visits,
            lapse,
            race,
        } = self;
        let epsilon = config.epsilon.at(*episode);
        let learning_rate = config.learning_rate.at(*episode);
        *episode += 1;
        // One loop per strategy, so that the paper's keeps its step as tight
        // as before guarded exploration existed.
        match &config.exploration {
            Exploration::Paper => {
                let (tie_break, draw) = (config.tie_break, config.draw);
                episode_steps(
                    mdp,
                    width,
                    q,
                    rng,
                    config,
                    learning_rate,
                    |q, state, known_max, rng| {
                        select_action(
                            width, q, prior, state, epsilon, tie_break, draw, known_max, rng,
                        )
                    },
                )
            }
            Exploration::Guarded(guard) => {
                // The race draws its arm before the episode's first step.
                let plan = race.as_ref().map(|race| race.plan(rng));
                let uniform_from = plan.map_or(u64::MAX, |plan| plan.uniform_from);
                let mut step = 0;
                let choose = |q: &QTable, state, _, rng: &mut Xoshiro256PlusPlus| {
                    let uniform = step >= uniform_from;
                    step += 1;
                    guard.select_action(
                        q, prior, state, epsilon, config, visits, lapse, uniform, rng,
                    )
                };
                let stats = episode_steps(mdp, width, q, rng, config, learning_rate, choose);
                if let (Some(race), Some(plan)) = (race, plan) {
                    race.record(plan.arm, &stats);
                }
                // A success restores the prior's trust.
                if !stats.capped {
                    *lapse = 0;
                }
                stats
            }
        }
    }

    pub fn into_q(self) -> QTable {
        self.q
    }
}

/// One episode from the start state, choosing each action with `choose`.
#[inline(always)]
fn episode_steps<W: Width>(
    mdp: &DenseMdp,
    width: W,
    q: &mut QTable,
    rng: &mut Xoshiro256PlusPlus,
    config: &LearnerConfig,
    learning_rate: f64,
    mut choose: impl FnMut(&QTable, StateId, Option<f64>, &mut Xoshiro256PlusPlus) -> usize,
) -> EpisodeStats {
    let mut state = mdp.start();
    let mut stats = EpisodeStats {
        total_reward: 0.0,
        steps: 0,
        capped: false,
    };
    // A copy of the generator the step owns stays in registers; the
    // caller's would be stored back at every draw.
    let mut local_rng = rng.clone();
    let mut known_max = None;
    loop {
        if stats.steps == config.step_cap {
            stats.capped = true;
            break;
        }
        let action = choose(q, state, known_max, &mut local_rng);
        let t = mdp.transition_in(width, state, action);
        // Reading the successor's row of transitions starts its loads now,
        // beside that of its Q values, rather than after the next action
        // is chosen: the step's cache misses overlap.
        mdp.touch_row(width, t.next);
        let future = (!t.terminal).then_some(t.next);
        let future_max = q.update(
            width,
            state,
            action,
            t.reward,
            future,
            config.gamma,
            learning_rate,
        );
        // The update may have moved the successor's row only if it is this one.
        known_max = (t.next != state).then_some(future_max);
        stats.total_reward += t.reward;
        stats.steps += 1;
        state = t.next;
        if t.terminal {
            break;
        }
    }
    *rng = local_rng;
    stats
}

/// Runs epsilon-QSAP for `config.episodes` episodes, or until `after_episode`
/// breaks (to cancel, or to stream progress).
pub fn learn(
    mdp: &DenseMdp,
    prior: &ExplorationPrior,
    config: &LearnerConfig,
    seed: u64,
    mut after_episode: impl FnMut(usize, &EpisodeStats) -> ControlFlow<()>,
) -> Result<Learned, LearnerError> {
    let mut learner = Qsap::new(mdp, prior, config, seed)?;
    let mut episodes = Vec::with_capacity(config.episodes);
    for episode in 0..config.episodes {
        let stats = learner.run_episode();
        episodes.push(stats);
        if after_episode(episode, &stats).is_break() {
            break;
        }
    }
    Ok(Learned {
        episodes,
        q: learner.into_q(),
    })
}

#[cfg(test)]
mod tests;
