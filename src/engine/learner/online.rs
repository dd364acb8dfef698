//! epsilon-QSAP against environments that the caller steps (a robot, a
//! client's simulator, a vector of simulators): states arrive as keys, and the
//! Q table grows as new ones are seen. N environments of one task share one Q
//! table, one prior and one random stream; each keeps its own episode.

use std::sync::Arc;

use foldhash::{HashMap, HashMapExt, HashSet};
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

use super::{
    Counts, EpisodeStats, Exploration, ExplorationDraw, LearnerError, QTable, Schedule, TieBreak,
};
use crate::engine::mdp::{Dynamic, StateId};
use crate::engine::prior::{Key, PriorError, PriorTable, sample_dirichlet};

mod memory;

/// The largest reward magnitude a step may carry: with any gamma below 1
/// (1 / (1 - gamma) is at most 2^53) no Q value or update comes near
/// overflow, where a finite reward of 1e308 would make Q infinite, then NaN.
pub const MAX_REWARD: f64 = 1e100;

/// The hyperparameters of an online learner.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OnlineConfig {
    pub epsilon: Schedule,
    pub learning_rate: Schedule,
    pub gamma: f64,
    pub initial_q: f64,
    pub tie_break: TieBreak,
    pub draw: ExplorationDraw,
    #[serde(default)]
    pub exploration: Exploration,
    /// The most distinct state keys the Q table may hold.
    pub max_states: usize,
}

impl OnlineConfig {
    pub fn validate(&self) -> Result<(), LearnerError> {
        self.epsilon.validate("epsilon")?;
        self.learning_rate.validate("learning rate")?;
        if !(0.0..1.0).contains(&self.gamma) {
            return Err(LearnerError::InvalidGamma(self.gamma));
        }
        if !self.initial_q.is_finite() {
            return Err(LearnerError::InvalidInitialQ(self.initial_q));
        }
        self.exploration.validate()
    }
}

/// One step reported by the environment.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    /// Indexes the learner's Q table.
    pub state: Key,
    /// Indexes the prior (phi(s) in the paper); the state key when absent.
    pub observation: Option<Key>,
    /// The reward of the previous action (ignored at an episode's first step).
    pub reward: f64,
    /// The previous action ended the episode in this state (Gymnasium's
    /// `terminated`): the state has no future value.
    pub terminal: bool,
    /// Something outside the task (a time limit) cut the episode here
    /// (Gymnasium's `truncated`): the update still bootstraps from the
    /// state's value. `terminal` wins when both are set.
    pub truncated: bool,
    /// The actions allowed here; all when absent.
    pub allowed: Option<Vec<bool>>,
}

/// The learner's answer to one step.
#[derive(Clone, Debug, PartialEq)]
pub struct Decision {
    /// The action to take; None when the step ended the episode.
    pub action: Option<usize>,
    /// The distribution the action was drawn from (empty when the episode
    /// ended, or when the batch did not ask for pmfs).
    pub pmf: Vec<f64>,
    /// The episode that this step ended, if it did.
    pub finished_episode: Option<EpisodeStats>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OnlineError {
    #[error("{field}: {source}")]
    Key {
        field: &'static str,
        source: PriorError,
    },
    #[error("reward must be finite and at most {MAX_REWARD:e} in magnitude, got {0}")]
    Reward(f64),
    #[error("action mask has {got} values but there are {expected} actions")]
    MaskLength { expected: usize, got: usize },
    #[error("action mask allows no action")]
    EmptyMask,
    #[error("the session already holds its limit of {0} state keys")]
    TooManyStates(usize),
    #[error("environment {index} does not exist: the learner steps {count}")]
    NoSuchEnvironment { index: usize, count: usize },
    #[error("environment {0} appears twice in one batch of steps")]
    RepeatedEnvironment(usize),
    #[error("step {index}: {source}")]
    InBatch {
        index: usize,
        source: Box<OnlineError>,
    },
}

/// Which states a learner's greedy policy covers when it is committed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct CommitRule {
    /// Only states an action was chosen in at least this many times (at
    /// least 1: a terminal state has no policy).
    pub min_visits: u64,
    /// Only states whose Q values are not all tied: at a state where
    /// learning has not yet told the actions apart, the greedy policy is
    /// every action, which flattens the prior it is counted into.
    pub decided: bool,
}

impl CommitRule {
    /// Every state an action was chosen in: what sessions committed first.
    pub const VISITED: CommitRule = CommitRule {
        min_visits: 1,
        decided: false,
    };
}

/// One environment's place in its episode.
#[derive(Clone, Debug)]
struct Environment {
    previous: Option<(StateId, usize)>,
    current: EpisodeStats,
    /// The last batch that stepped it: a repeat within a batch is refused.
    batch: u64,
}

impl Environment {
    fn new() -> Self {
        Environment {
            previous: None,
            current: EpisodeStats {
                total_reward: 0.0,
                steps: 0,
                capped: false,
            },
            batch: 0,
        }
    }
}

/// epsilon-QSAP over keys, exploring with a snapshot of a domain's prior.
pub struct OnlineQsap {
    config: OnlineConfig,
    prior: Arc<PriorTable>,
    rng: Xoshiro256PlusPlus,
    q: QTable,
    states: HashMap<Key, StateId>,
    /// The prior key each state was last seen with, for the committed policy.
    observations: Vec<Key>,
    /// alpha at each state's prior key, `n_actions` per state: the prior is
    /// a snapshot, so one lookup when a state is new or its key changes
    /// serves all its steps.
    alpha: Vec<f64>,
    /// How many times an action was chosen at each state: terminal states
    /// never are, and have no policy to commit.
    visits: Vec<u64>,
    /// Actions chosen since any environment last reached a terminal state.
    lapse: u64,
    environments: Vec<Environment>,
    /// Episodes ended by any environment: the schedules' clock.
    episode: usize,
    /// The schedules at `episode`.
    epsilon: f64,
    learning_rate: f64,
    /// Batches stepped, for [`Environment::batch`].
    batches: u64,
    /// Reused by every batch: each step's state id where it was known
    /// before the batch, and the pmf being built.
    known: Vec<Option<StateId>>,
    theta: Vec<f64>,
    /// What the prior snapshot holds, counted once: it never changes.
    prior_bytes: usize,
    /// What the keys of `states` and `observations` hold.
    key_bytes: usize,
}

impl OnlineQsap {
    /// A learner stepped by one environment.
    pub fn new(
        config: OnlineConfig,
        prior: Arc<PriorTable>,
        seed: u64,
    ) -> Result<Self, LearnerError> {
        Self::vector(config, prior, seed, 1)
    }

    /// A learner stepped by `environments` environments of one task (at
    /// least 1), each with its own episode.
    pub fn vector(
        config: OnlineConfig,
        prior: Arc<PriorTable>,
        seed: u64,
        environments: usize,
    ) -> Result<Self, LearnerError> {
        config.validate()?;
        let n_actions = prior.n_actions();
        Ok(OnlineQsap {
            q: QTable::new(0, n_actions, config.initial_q),
            epsilon: config.epsilon.at(0),
            learning_rate: config.learning_rate.at(0),
            config,
            rng: Xoshiro256PlusPlus::seed_from_u64(seed),
            states: HashMap::new(),
            observations: Vec::new(),
            alpha: Vec::new(),
            visits: Vec::new(),
            lapse: 0,
            environments: vec![Environment::new(); environments.max(1)],
            episode: 0,
            batches: 0,
            known: Vec::new(),
            theta: vec![0.0; n_actions],
            prior_bytes: prior.heap_bytes(),
            key_bytes: 0,
            prior,
        })
    }

    pub fn environment_count(&self) -> usize {
        self.environments.len()
    }

    pub fn n_actions(&self) -> usize {
        self.prior.n_actions()
    }

    pub fn episodes_done(&self) -> usize {
        self.episode
    }

    pub fn state_count(&self) -> usize {
        self.states.len()
    }

    /// Learns from environment 0's previous action, then chooses its next
    /// action. A rejected step changes nothing.
    pub fn step(&mut self, step: Observation) -> Result<Decision, OnlineError> {
        self.check(&step)?;
        let known = self.states.get(&step.state).copied();
        if known.is_none() {
            self.room_for(1)?;
        }
        Ok(self.apply(0, &step, known, true))
    }

    /// One step of each of several environments (distinct indices), applied
    /// in the order given: the same batches in the same order with the same
    /// seed make the same decisions, with or without `pmfs` (each decision's
    /// distribution). A batch with any rejected step changes nothing; the
    /// error names the step.
    pub fn step_batch(
        &mut self,
        steps: &[(usize, Observation)],
        pmfs: bool,
    ) -> Result<Vec<Decision>, OnlineError> {
        self.batches += 1;
        let mut known = std::mem::take(&mut self.known);
        known.clear();
        let checked = self.check_batch(steps, &mut known);
        let decisions = checked.map(|()| {
            steps
                .iter()
                .zip(&known)
                .map(|((environment, step), &id)| self.apply(*environment, step, id, pmfs))
                .collect()
        });
        self.known = known;
        decisions
    }

    /// Checks every step of a batch, and that the Q table has room for its
    /// new states, noting in `known` each step's state id if it had one.
    fn check_batch(
        &mut self,
        steps: &[(usize, Observation)],
        known: &mut Vec<Option<StateId>>,
    ) -> Result<(), OnlineError> {
        let count = self.environments.len();
        // Steps of states new to the table, a repeat counted again: while
        // that fits, the distinct ones need not be told apart.
        let mut unknown = 0;
        let mut new_states: Option<HashSet<&Key>> = None;
        for (index, (environment, step)) in steps.iter().enumerate() {
            let in_batch = |source| OnlineError::InBatch {
                index,
                source: Box::new(source),
            };
            let env = self
                .environments
                .get_mut(*environment)
                .ok_or(OnlineError::NoSuchEnvironment {
                    index: *environment,
                    count,
                })
                .map_err(in_batch)?;
            if std::mem::replace(&mut env.batch, self.batches) == self.batches {
                return Err(in_batch(OnlineError::RepeatedEnvironment(*environment)));
            }
            self.check(step).map_err(in_batch)?;
            let id = self.states.get(&step.state).copied();
            known.push(id);
            if id.is_some() {
                continue;
            }
            unknown += 1;
            if self.states.len() + unknown > self.config.max_states {
                let distinct = new_states.get_or_insert_with(|| {
                    steps[..index]
                        .iter()
                        .zip(known.iter())
                        .filter(|(_, id)| id.is_none())
                        .map(|((_, step), _)| &step.state)
                        .collect()
                });
                distinct.insert(&step.state);
                self.room_for(distinct.len()).map_err(in_batch)?;
            }
        }
        Ok(())
    }

    /// `known`: the state's id, if it had one before its batch.
    fn apply(
        &mut self,
        environment: usize,
        step: &Observation,
        known: Option<StateId>,
        pmfs: bool,
    ) -> Decision {
        let state = self.intern(
            &step.state,
            step.observation.as_ref().unwrap_or(&step.state),
            known,
        );
        let learning_rate = self.learning_rate;
        let width = Dynamic(self.n_actions());
        let ends = step.terminal || step.truncated;
        let env = &mut self.environments[environment];
        if let Some((previous, action)) = env.previous.take() {
            let future = (!step.terminal).then_some(state);
            self.q.update(
                width,
                previous,
                action,
                step.reward,
                future,
                self.config.gamma,
                learning_rate,
            );
            env.current.total_reward += step.reward;
            env.current.steps += 1;
        }
        if step.terminal {
            // A success restores the prior's trust.
            self.lapse = 0;
        }
        if ends {
            let mut finished = std::mem::replace(&mut env.current, Environment::new().current);
            finished.capped = !step.terminal;
            self.episode += 1;
            self.epsilon = self.config.epsilon.at(self.episode);
            self.learning_rate = self.config.learning_rate.at(self.episode);
            return Decision {
                action: None,
                pmf: Vec::new(),
                finished_episode: Some(finished),
            };
        }
        let mut theta = std::mem::take(&mut self.theta);
        self.pmf(state, step.allowed.as_deref(), &mut theta);
        self.visits[state as usize] += 1;
        self.lapse += 1;
        let action = draw(&theta, &mut self.rng);
        self.environments[environment].previous = Some((state, action));
        let pmf = if pmfs { theta.clone() } else { Vec::new() };
        self.theta = theta;
        Decision {
            action: Some(action),
            pmf,
            finished_episode: None,
        }
    }

    fn check(&self, step: &Observation) -> Result<(), OnlineError> {
        step.state.validate().map_err(|source| OnlineError::Key {
            field: "state",
            source,
        })?;
        if let Some(observation) = &step.observation {
            observation.validate().map_err(|source| OnlineError::Key {
                field: "observation",
                source,
            })?;
        }
        if !(step.reward.is_finite() && step.reward.abs() <= MAX_REWARD) {
            return Err(OnlineError::Reward(step.reward));
        }
        if let Some(allowed) = &step.allowed {
            if allowed.len() != self.n_actions() {
                return Err(OnlineError::MaskLength {
                    expected: self.n_actions(),
                    got: allowed.len(),
                });
            }
            if !allowed.contains(&true) {
                return Err(OnlineError::EmptyMask);
            }
        }
        Ok(())
    }

    /// Whether the Q table may grow by `new` states.
    fn room_for(&self, new: usize) -> Result<(), OnlineError> {
        if self.states.len() + new > self.config.max_states {
            return Err(OnlineError::TooManyStates(self.config.max_states));
        }
        Ok(())
    }

    /// The state's id, `known` if it had one before its batch (else looked
    /// up: an earlier step of the batch may have added it).
    fn intern(&mut self, state: &Key, observation: &Key, known: Option<StateId>) -> StateId {
        let n = self.n_actions();
        if let Some(id) = known.or_else(|| self.states.get(state).copied()) {
            // Clones only when the observation of a known state changed. The
            // row keeps the shaping of its first observation; a valued
            // strategy measures what it learnt from the new one's shaped start.
            if &self.observations[id as usize] != observation {
                self.key_bytes += observation.copy_heap_bytes();
                let old =
                    std::mem::replace(&mut self.observations[id as usize], observation.clone());
                self.key_bytes -= old.heap_bytes();
                let alpha = &mut self.alpha[id as usize * n..][..n];
                self.prior.counts_into(observation, alpha);
            }
            return id;
        }
        let id = self.states.len() as StateId;
        self.key_bytes += state.copy_heap_bytes() + observation.copy_heap_bytes();
        self.states.insert(state.clone(), id);
        self.q.grow(self.states.len(), self.config.initial_q);
        self.observations.push(observation.clone());
        self.alpha.resize(self.alpha.len() + n, 0.0);
        let alpha = &mut self.alpha[id as usize * n..];
        self.prior.counts_into(observation, alpha);
        if self.config.exploration.shapes() {
            self.config
                .exploration
                .shape_row(self.q.row_mut(id), alpha, self.config.initial_q);
        }
        self.visits.push(0);
        id
    }

    /// Line 5 of Algorithm 1 as a distribution, over the allowed actions:
    /// (1 - epsilon) on the greedy actions, epsilon times theta. Built in
    /// `theta` (one per action) from the state's prior counts, with no
    /// vector per step (but the Dirichlet draw's, and the weights of a
    /// `valued` strategy); the same arithmetic in the same order as the
    /// mean, `restrict` and the split.
    fn pmf(&mut self, state: StateId, allowed: Option<&[bool]>, theta: &mut [f64]) {
        let is_allowed = |a: usize| allowed.is_none_or(|mask| mask[a]);
        let n = theta.len();
        let alpha = &self.alpha[state as usize * n..][..n];
        let evidence = self.config.exploration.evidence(alpha);
        match self.config.draw {
            ExplorationDraw::Mean => {
                let total: f64 = alpha.iter().sum();
                for (t, a) in theta.iter_mut().zip(alpha) {
                    *t = a / total;
                }
            }
            ExplorationDraw::Dirichlet => {
                theta.copy_from_slice(&sample_dirichlet(alpha, &mut self.rng));
            }
        }
        let row = self.q.row(state);
        let counts = Counts {
            visits: self.visits[state as usize],
            lapse: self.lapse,
            evidence,
        };
        self.config
            .exploration
            .mix(theta, row, alpha, self.config.initial_q, counts);
        restrict(theta, is_allowed);
        let max = (0..row.len())
            .filter(|&a| is_allowed(a))
            .map(|a| row[a])
            .fold(f64::NEG_INFINITY, f64::max);
        let is_greedy = |a: usize| is_allowed(a) && row[a] == max;
        let tie_break = self.config.exploration.tie_break(self.config.tie_break);
        let greedy = || (0..row.len()).filter(|&a| is_greedy(a));
        let prior_mass: f64 = match tie_break {
            TieBreak::Prior => greedy().map(|a| theta[a]).sum(),
            TieBreak::Uniform => 0.0,
        };
        // A Dirichlet draw may leave the greedy actions no mass, or too little
        // to divide by (below the normal range): then they share alike.
        let by_prior = prior_mass >= f64::MIN_POSITIVE;
        let weight = |a: usize, theta: &[f64]| if by_prior { theta[a] } else { 1.0 };
        let greedy_total = match by_prior {
            true => prior_mass,
            false => greedy().count() as f64,
        };
        let epsilon = self.epsilon;
        for a in 0..theta.len() {
            let w = weight(a, theta);
            theta[a] *= epsilon;
            if is_greedy(a) {
                theta[a] += (1.0 - epsilon) * w / greedy_total;
            }
        }
    }

    /// Q(s, .) at a state seen before.
    pub fn q_values(&self, state: &Key) -> Option<&[f64]> {
        self.states.get(state).map(|&id| self.q.row(id))
    }

    /// The greedy actions at a state seen before.
    pub fn greedy_actions(&self, state: &Key) -> Option<Vec<usize>> {
        self.states.get(state).map(|&id| self.q.greedy_actions(id))
    }

    /// The greedy policy over the states `rule` admits, in the order they
    /// were first seen, keyed as the prior is (by observation where one was
    /// given): what a session commits.
    pub fn greedy_policy(&self, rule: CommitRule) -> Vec<(Key, Vec<usize>)> {
        let n = self.n_actions();
        (0..self.visits.len() as StateId)
            .filter(|&id| self.visits[id as usize] >= rule.min_visits.max(1))
            .map(|id| (id, self.q.greedy_actions(id)))
            .filter(|(_, greedy)| !rule.decided || greedy.len() < n)
            .map(|(id, greedy)| (self.observations[id as usize].clone(), greedy))
            .collect()
    }
}

/// theta renormalised in place over the allowed actions (zero elsewhere);
/// uniform over them if a Dirichlet draw left them no mass.
fn restrict(theta: &mut [f64], is_allowed: impl Fn(usize) -> bool) {
    let total: f64 = (0..theta.len())
        .filter(|&a| is_allowed(a))
        .map(|a| theta[a])
        .sum();
    let allowed = (0..theta.len()).filter(|&a| is_allowed(a)).count() as f64;
    for (a, t) in theta.iter_mut().enumerate() {
        *t = match (is_allowed(a), total > 0.0) {
            (false, _) => 0.0,
            (true, true) => *t / total,
            (true, false) => 1.0 / allowed,
        };
    }
}

fn draw<R: Rng>(pmf: &[f64], rng: &mut R) -> usize {
    let u: f64 = rng.random();
    let mut cumulative = 0.0;
    let last_possible = pmf.iter().rposition(|&p| p > 0.0).unwrap_or(0);
    for (a, &p) in pmf.iter().enumerate() {
        cumulative += p;
        if u < cumulative && p > 0.0 {
            return a;
        }
    }
    last_possible
}
