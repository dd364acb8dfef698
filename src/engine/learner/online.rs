//! epsilon-QSAP against an environment that the caller steps (a robot, a
//! client's simulator): states arrive one at a time as keys, and the Q table
//! grows as new ones are seen.

use std::collections::HashMap;
use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

use super::{EpisodeStats, ExplorationDraw, LearnerError, QTable, Schedule, TieBreak};
use crate::engine::mdp::StateId;
use crate::engine::prior::{Key, PriorError, PriorTable, mean, sample_dirichlet};

/// The hyperparameters of an online learner.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OnlineConfig {
    pub epsilon: Schedule,
    pub learning_rate: Schedule,
    pub gamma: f64,
    pub initial_q: f64,
    pub tie_break: TieBreak,
    pub draw: ExplorationDraw,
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
        Ok(())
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
    /// The previous action ended the episode in this state.
    pub terminal: bool,
    /// The actions allowed here; all when absent.
    pub allowed: Option<Vec<bool>>,
}

/// The learner's answer to one step.
#[derive(Clone, Debug, PartialEq)]
pub struct Decision {
    /// The action to take; None when the step was terminal.
    pub action: Option<usize>,
    /// The distribution the action was drawn from (empty when terminal).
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
    #[error("reward must be finite, got {0}")]
    Reward(f64),
    #[error("action mask has {got} values but there are {expected} actions")]
    MaskLength { expected: usize, got: usize },
    #[error("action mask allows no action")]
    EmptyMask,
    #[error("the session already holds its limit of {0} state keys")]
    TooManyStates(usize),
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
    /// Whether an action was chosen at each state: terminal states never are,
    /// and have no policy to commit.
    acted: Vec<bool>,
    previous: Option<(StateId, usize)>,
    episode: usize,
    current: EpisodeStats,
}

impl OnlineQsap {
    pub fn new(
        config: OnlineConfig,
        prior: Arc<PriorTable>,
        seed: u64,
    ) -> Result<Self, LearnerError> {
        config.validate()?;
        let n_actions = prior.n_actions();
        Ok(OnlineQsap {
            q: QTable::new(0, n_actions, config.initial_q),
            config,
            prior,
            rng: Xoshiro256PlusPlus::seed_from_u64(seed),
            states: HashMap::new(),
            observations: Vec::new(),
            acted: Vec::new(),
            previous: None,
            episode: 0,
            current: EpisodeStats {
                total_reward: 0.0,
                steps: 0,
                capped: false,
            },
        })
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

    /// Learns from the previous action's outcome, then chooses the next action.
    /// A rejected step changes nothing.
    pub fn step(&mut self, step: Observation) -> Result<Decision, OnlineError> {
        self.check(&step)?;
        let state = self.intern(
            &step.state,
            step.observation.as_ref().unwrap_or(&step.state),
        );
        let learning_rate = self.config.learning_rate.at(self.episode);
        if let Some((previous, action)) = self.previous.take() {
            let future = (!step.terminal).then_some(state);
            self.q.update(
                previous,
                action,
                step.reward,
                future,
                self.config.gamma,
                learning_rate,
            );
            self.current.total_reward += step.reward;
            self.current.steps += 1;
        }
        if step.terminal {
            let finished = std::mem::replace(
                &mut self.current,
                EpisodeStats {
                    total_reward: 0.0,
                    steps: 0,
                    capped: false,
                },
            );
            self.episode += 1;
            return Ok(Decision {
                action: None,
                pmf: Vec::new(),
                finished_episode: Some(finished),
            });
        }
        let pmf = self.pmf(state, step.allowed.as_deref());
        self.acted[state as usize] = true;
        let action = draw(&pmf, &mut self.rng);
        self.previous = Some((state, action));
        Ok(Decision {
            action: Some(action),
            pmf,
            finished_episode: None,
        })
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
        if !step.reward.is_finite() {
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
        if !self.states.contains_key(&step.state) && self.states.len() >= self.config.max_states {
            return Err(OnlineError::TooManyStates(self.config.max_states));
        }
        Ok(())
    }

    fn intern(&mut self, state: &Key, observation: &Key) -> StateId {
        let next = self.states.len() as StateId;
        let id = *self.states.entry(state.clone()).or_insert(next);
        if id == next {
            self.q.grow(self.states.len(), self.config.initial_q);
            self.observations.push(observation.clone());
            self.acted.push(false);
        } else {
            self.observations[id as usize] = observation.clone();
        }
        id
    }

    /// Line 5 of Algorithm 1 as a distribution, over the allowed actions:
    /// (1 - epsilon) on the greedy actions, epsilon times theta.
    fn pmf(&mut self, state: StateId, allowed: Option<&[bool]>) -> Vec<f64> {
        let n = self.n_actions();
        let is_allowed = |a: usize| allowed.is_none_or(|mask| mask[a]);
        let alpha = self.prior.counts(&self.observations[state as usize]);
        let theta = match self.config.draw {
            ExplorationDraw::Mean => mean(&alpha),
            ExplorationDraw::Dirichlet => sample_dirichlet(&alpha, &mut self.rng),
        };
        let theta = restrict(&theta, is_allowed);
        let row = self.q.row(state);
        let max = (0..n)
            .filter(|&a| is_allowed(a))
            .map(|a| row[a])
            .fold(f64::NEG_INFINITY, f64::max);
        let greedy: Vec<usize> = (0..n).filter(|&a| is_allowed(a) && row[a] == max).collect();
        let greedy_weights: Vec<f64> = match self.config.tie_break {
            TieBreak::Uniform => vec![1.0; greedy.len()],
            TieBreak::Prior => greedy.iter().map(|&a| theta[a]).collect(),
        };
        let greedy_total: f64 = greedy_weights.iter().sum();
        let epsilon = self.config.epsilon.at(self.episode);
        let mut pmf: Vec<f64> = theta.iter().map(|t| epsilon * t).collect();
        for (&a, w) in greedy.iter().zip(greedy_weights) {
            pmf[a] += (1.0 - epsilon) * w / greedy_total;
        }
        pmf
    }

    /// The greedy actions at a state seen before.
    pub fn greedy_actions(&self, state: &Key) -> Option<Vec<usize>> {
        self.states.get(state).map(|&id| self.q.greedy_actions(id))
    }

    /// The greedy policy over every state an action was chosen in, keyed as
    /// the prior is (by observation where one was given): what a session
    /// commits.
    pub fn greedy_policy(&self) -> Vec<(Key, Vec<usize>)> {
        let mut ids: Vec<StateId> = self
            .states
            .values()
            .copied()
            .filter(|&id| self.acted[id as usize])
            .collect();
        ids.sort_unstable();
        ids.into_iter()
            .map(|id| {
                (
                    self.observations[id as usize].clone(),
                    self.q.greedy_actions(id),
                )
            })
            .collect()
    }
}

/// theta renormalised over the allowed actions (zero elsewhere); uniform over
/// them if a Dirichlet draw left them no mass.
fn restrict(theta: &[f64], is_allowed: impl Fn(usize) -> bool) -> Vec<f64> {
    let total: f64 = (0..theta.len())
        .filter(|&a| is_allowed(a))
        .map(|a| theta[a])
        .sum();
    let allowed = (0..theta.len()).filter(|&a| is_allowed(a)).count() as f64;
    (0..theta.len())
        .map(|a| match (is_allowed(a), total > 0.0) {
            (false, _) => 0.0,
            (true, true) => theta[a] / total,
            (true, false) => 1.0 / allowed,
        })
        .collect()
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
