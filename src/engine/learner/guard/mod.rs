//! Guarded exploration, beyond the paper: an exploratory step trusts a
//! state's prior less the more often the learner has acted there, or the
//! longer it has gone without reaching a terminal state, unless its Q values
//! confirm the prior, the rest of the mass going to uniform; and, on the
//! fixed factory, a state key no policy has seen is read by the coarser key
//! that pools its cell (`run` compiles that). Before the first success Q
//! values cannot tell a wrong prior from a right one (every step costs
//! alike), so what bounds a trap is the steps it takes. The lapse lowers
//! the weight hyperbolically or, faded, exponentially: a wrong prior that
//! keeps a few percent of its weight still drifts the walk towards its trap.
//! Greedy steps may also break their ties by the prior: with optimistic
//! initial Q values a tried action falls below its untried siblings, so a
//! wrong prior there only orders the first tries. Initial Q values may be
//! shaped by the prior (`shape.rs`), so that greedy steps follow it too,
//! and the lapse backed by a state's evidence, so that a prior many
//! policies agree on fades slower than a sparse one. The prior's draws may
//! be weighed by what the learner's values have learnt since the start
//! (`valued.rs`). The race (`race.rs`) chooses per episode whether the
//! prior's draws or uniform's explore, by what each has cost on the task.

use rand::Rng;
use serde::{Deserialize, Serialize};

mod names;
mod race;
mod shape;
mod trust;
mod valued;

pub use race::{Arm, DEFAULT_ESCAPE, Plan, Race, WINDOW};
pub use shape::DEFAULT_SHAPING;
use trust::flat;
pub use trust::{evidence, trust};
pub use valued::DEFAULT_TEMPERATURE;

use super::{
    ExplorationDraw, ExplorationPrior, LearnerConfig, LearnerError, QTable, TieBreak, greedy,
    row_max,
};
use crate::engine::mdp::StateId;
use crate::engine::prior::sample_dirichlet;

/// Visits to a state after which an unconfirmed prior keeps half its weight
/// there (chosen by measurement, docs/results.md).
pub const DEFAULT_PATIENCE: f64 = 20.0;

/// Steps without reaching a terminal state after which an unconfirmed prior
/// keeps half its weight (chosen by measurement, docs/results.md).
pub const DEFAULT_LAPSE: f64 = 3000.0;

/// Evidence beyond a prior's flat part at which its lapse is twice L
/// (chosen by measurement, docs/results.md).
pub const DEFAULT_BACKING: f64 = 100.0;

/// How an exploratory step uses the prior.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub enum Exploration {
    /// epsilon-QSAP: a ~ theta (the paper's Algorithm 1).
    #[default]
    Paper,
    Guarded(Guard),
}

/// The parts of guarded exploration; each can be switched off for the ablation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Guard {
    /// Visits to a state after which an unconfirmed prior keeps half its
    /// weight there; None never distrusts it.
    pub patience: Option<f64>,
    /// Read a key no policy has seen by the coarser key pooling its states,
    /// where the domain has one (the fixed factory's state key).
    pub pool: bool,
    /// Steps since the learner last reached a terminal state after which an
    /// unconfirmed prior keeps half its weight; None never counts them.
    /// Absent from records made before it.
    #[serde(default)]
    pub lapse: Option<f64>,
    /// How the lapse lowers the weight; absent from records made before it.
    #[serde(default)]
    pub decay: Decay,
    /// Greedy ties drawn in proportion to the prior, whatever the learner's
    /// own tie-break; absent from records made before it.
    #[serde(default)]
    pub ties: bool,
    /// Initial Q values shaped by the prior with this beta
    /// (`q0 + beta ln(alpha / max alpha)`); None leaves them at q0. Absent
    /// from records made before it.
    #[serde(default)]
    pub shape: Option<f64>,
    /// Evidence at which a state's lapse is twice L: at a state whose prior
    /// holds e counts beyond its flat part the lapse is L (1 + e / backing),
    /// so that a prior many policies agree on fades slower than a sparse
    /// one; None keeps L everywhere. Absent from records made before it.
    #[serde(default)]
    pub backing: Option<f64>,
    /// The prior's draws weighed by exp((Q - Q0) / T) at this temperature T
    /// (`valued.rs`), uniform's too; None draws theta as it is. Absent from
    /// records made before it.
    #[serde(default)]
    pub valued: Option<f64>,
    /// Each episode explores with the prior's draws or uniform's as a
    /// bandit on their costs chooses (`race.rs`), a prior episode escaping
    /// to uniform draws past this many times the typical uniform length;
    /// None always explores with the prior. Absent from records made
    /// before it.
    #[serde(default)]
    pub race: Option<f64>,
}

/// How the lapse L lowers the prior's weight after m steps without a success.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum Decay {
    /// L / (L + m): half at L, a tenth at 9 L.
    #[default]
    Hyperbolic,
    /// exp(-m / L): a third at L, under 1% past 5 L.
    Exponential,
}

impl Decay {
    fn at(self, scale: f64, steps: u64) -> f64 {
        let m = steps as f64;
        match self {
            Decay::Hyperbolic => scale / (scale + m),
            Decay::Exponential => (-m / scale).exp(),
        }
    }
}

/// What the trust of a state's prior is counted from.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Counts {
    /// Actions chosen at the state before this one.
    pub visits: u64,
    /// Actions chosen since the learner last reached a terminal state.
    pub lapse: u64,
    /// The state's prior counts beyond their flat part ([`evidence`]),
    /// where the lapse is backed by them.
    pub evidence: f64,
}

impl Exploration {
    /// Trust alone.
    pub const TRUST: Exploration = Exploration::Guarded(Guard {
        patience: Some(DEFAULT_PATIENCE),
        ..Guard::NONE
    });
    /// Pooling alone.
    pub const POOLED: Exploration = Exploration::Guarded(Guard {
        pool: true,
        ..Guard::NONE
    });
    /// Trust and pooling.
    pub const GUARDED: Exploration = Exploration::Guarded(Guard {
        patience: Some(DEFAULT_PATIENCE),
        pool: true,
        ..Guard::NONE
    });
    /// Trust counted by the steps since the last success, alone.
    pub const LAPSE: Exploration = Exploration::Guarded(Guard {
        lapse: Some(DEFAULT_LAPSE),
        ..Guard::NONE
    });
    /// Pooling and trust counted by the steps since the last success.
    pub const WATCHFUL: Exploration = Exploration::Guarded(Guard {
        pool: true,
        lapse: Some(DEFAULT_LAPSE),
        ..Guard::NONE
    });
    /// The lapse faded exponentially, alone.
    pub const FADE: Exploration = Exploration::Guarded(Guard {
        lapse: Some(DEFAULT_LAPSE),
        decay: Decay::Exponential,
        ..Guard::NONE
    });
    /// Pooling, the lapse faded exponentially and greedy ties by the prior.
    pub const WARY: Exploration = Exploration::Guarded(Guard {
        pool: true,
        lapse: Some(DEFAULT_LAPSE),
        decay: Decay::Exponential,
        ties: true,
        ..Guard::NONE
    });
    /// The paper's exploration with initial Q values shaped by the prior.
    pub const SHAPED: Exploration = Exploration::Guarded(Guard {
        shape: Some(DEFAULT_SHAPING),
        ..Guard::NONE
    });
    /// Wary with initial Q values shaped by the prior.
    pub const WARY_SHAPED: Exploration = Exploration::Guarded(Guard {
        pool: true,
        lapse: Some(DEFAULT_LAPSE),
        decay: Decay::Exponential,
        ties: true,
        shape: Some(DEFAULT_SHAPING),
        ..Guard::NONE
    });
    /// Wary shaped, its lapse backed by each state's evidence.
    pub const WARY_BACKED_SHAPED: Exploration = Exploration::Guarded(Guard {
        pool: true,
        lapse: Some(DEFAULT_LAPSE),
        decay: Decay::Exponential,
        ties: true,
        shape: Some(DEFAULT_SHAPING),
        backing: Some(DEFAULT_BACKING),
        ..Guard::NONE
    });

    /// Pooling, initial Q values shaped by the prior, and its draws weighed
    /// by what the values have learnt at the shaping's temperature: the
    /// exploratory (mean) draw is a softmax of Q / beta, theta itself at
    /// the start.
    pub const BOLTZMANN: Exploration = Exploration::Guarded(Guard::BOLTZMANN);

    /// Whether unseen state keys are read by their pooled key.
    pub fn pools(&self) -> bool {
        matches!(self, Exploration::Guarded(Guard { pool: true, .. }))
    }

    /// How greedy steps break ties: by the prior where the strategy says so,
    /// else as `configured`.
    pub fn tie_break(&self, configured: TieBreak) -> TieBreak {
        match self {
            Exploration::Guarded(guard) => guard.tie_break(configured),
            Exploration::Paper => configured,
        }
    }

    /// Whether the learner must count its visits to each state.
    pub fn counts_visits(&self) -> bool {
        matches!(
            self,
            Exploration::Guarded(Guard {
                patience: Some(_),
                ..
            })
        )
    }

    pub fn validate(&self) -> Result<(), LearnerError> {
        let Exploration::Guarded(Guard {
            patience,
            lapse,
            shape,
            backing,
            valued,
            race,
            ..
        }) = *self
        else {
            return Ok(());
        };
        let parts = [
            ("trust's patience", patience),
            ("the lapse's length", lapse),
            ("backed's evidence", backing),
            ("shaped's beta", shape),
            ("valued's temperature", valued),
            ("race's escape", race),
        ];
        for (part, value) in parts {
            if let Some(value) = value
                && !(value.is_finite() && value > 0.0)
            {
                return Err(LearnerError::InvalidPart { part, value });
            }
        }
        if shape.is_some() && patience.is_some() {
            return Err(LearnerError::ShapedTrust);
        }
        Ok(())
    }

    /// The [`evidence`] of a state's prior counts `alpha` where the strategy
    /// backs its lapse by it, else 0.
    pub fn evidence(&self, alpha: &[f64]) -> f64 {
        match self {
            Exploration::Guarded(guard) => guard.evidence(alpha),
            Exploration::Paper => 0.0,
        }
    }

    /// The race of a learner exploring with `prior`, where the strategy races
    /// and the prior is not flat everywhere: two uniform arms have nothing
    /// to race, and the uniform arm stays the paper's bit for bit.
    pub fn race(&self, prior: &ExplorationPrior) -> Option<Race> {
        let Exploration::Guarded(Guard {
            race: Some(escape), ..
        }) = *self
        else {
            return None;
        };
        let uneven = prior.distinct_counts().any(|alpha| {
            let total: f64 = alpha.iter().sum();
            !flat(alpha.iter().map(|a| a / total))
        });
        uneven.then(|| Race::new(escape, WINDOW))
    }

    /// Whether new Q rows are shaped by the prior.
    pub fn shapes(&self) -> bool {
        self.beta().is_some()
    }

    fn beta(&self) -> Option<f64> {
        match self {
            Exploration::Guarded(guard) => guard.shape,
            Exploration::Paper => None,
        }
    }

    /// The initial Q values of a state whose prior counts are `alpha`,
    /// written into `row` (which holds `initial_q`) where the strategy
    /// shapes them.
    pub fn shape_row(&self, row: &mut [f64], alpha: &[f64], initial_q: f64) {
        if let Some(beta) = self.beta() {
            shape::shape_row(row, alpha, initial_q, beta);
        }
    }

    /// Every row of a new table `q` (which holds `initial_q`) shaped by
    /// its state's prior, where the strategy shapes them.
    pub(super) fn shape_table(&self, q: &mut QTable, prior: &ExplorationPrior, initial_q: f64) {
        if let Some(beta) = self.beta() {
            shape::shape_table(q, prior, initial_q, beta);
        }
    }

    /// Mixes theta (a pmf over the actions) in place with uniform by the
    /// trust left to the prior at a state with Q values `q` and prior counts
    /// `alpha`, each part first weighed by what `q` has learnt where the
    /// strategy says so (theta since its shaped start, uniform since q0);
    /// the paper leaves it as it is.
    pub fn mix(&self, theta: &mut [f64], q: &[f64], alpha: &[f64], initial_q: f64, counts: Counts) {
        let Exploration::Guarded(guard) = *self else {
            return;
        };
        let w = guard.weight(q, || theta.iter().copied(), initial_q, counts);
        let Some(t) = guard.valued else {
            let share = (1.0 - w) / theta.len() as f64;
            for p in theta.iter_mut() {
                *p = w * *p + share;
            }
            return;
        };
        valued::reweigh(theta, guard.learnt(q, alpha, initial_q), t);
        let mut uniform = vec![1.0 / theta.len() as f64; theta.len()];
        valued::reweigh(&mut uniform, |a| q[a] - initial_q, t);
        for (p, u) in theta.iter_mut().zip(uniform) {
            *p = w * *p + (1.0 - w) * u;
        }
    }
}

impl Guard {
    /// No part at all: the base every strategy names the parts it adds to.
    pub const NONE: Guard = Guard {
        patience: None,
        pool: false,
        lapse: None,
        decay: Decay::Hyperbolic,
        ties: false,
        shape: None,
        backing: None,
        valued: None,
        race: None,
    };

    /// The parts of [`Exploration::BOLTZMANN`].
    pub const BOLTZMANN: Guard = Guard {
        pool: true,
        shape: Some(DEFAULT_SHAPING),
        valued: Some(DEFAULT_TEMPERATURE),
        ..Guard::NONE
    };

    /// Whether any count lowers the prior's weight.
    fn distrusts(&self) -> bool {
        self.patience.is_some() || self.lapse.is_some()
    }

    /// The [`evidence`] of prior counts `alpha` where this guard backs its
    /// lapse by it, else 0 (not worth counting).
    fn evidence(&self, alpha: &[f64]) -> f64 {
        self.backing.map_or(0.0, |_| evidence(alpha))
    }

    /// How greedy steps break ties: by the prior where this guard says so,
    /// else as `configured`.
    fn tie_break(&self, configured: TieBreak) -> TieBreak {
        match self.ties {
            true => TieBreak::Prior,
            false => configured,
        }
    }

    /// The weight the prior keeps at a state: its [`trust`] there, the
    /// patience P leaving an unconfirmed prior `P / (P + visits)`, times
    /// what the lapse L leaves after `lapse` steps ([`Decay`]); 1 for a guard
    /// that counts neither. The lapse is not local: Q values
    /// that favour the prior's actions over walls at every state do not
    /// show that it leads to the goal, so they cannot override it.
    pub fn weight<T: IntoIterator<Item = f64>>(
        &self,
        q: &[f64],
        theta: impl Fn() -> T,
        initial_q: f64,
        counts: Counts,
    ) -> f64 {
        if !self.distrusts() || flat(theta()) {
            return 1.0;
        }
        let local = match self.patience {
            Some(p) => trust(
                q,
                theta(),
                initial_q,
                Decay::Hyperbolic.at(p, counts.visits),
            ),
            None => 1.0,
        };
        let backed = |l: f64| match self.backing {
            Some(b) => l * (1.0 + counts.evidence / b),
            None => l,
        };
        local
            * self
                .lapse
                .map_or(1.0, |l| self.decay.at(backed(l), counts.lapse))
    }

    /// Line 5 of Algorithm 1 with the exploratory draw guarded, or uniform
    /// where `uniform` (the race's uniform arm, or its escape); `visits`
    /// counts the actions chosen at each state, `lapse` those since the last
    /// terminal state (the caller resets it there).
    #[inline]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn select_action<R: Rng>(
        &self,
        q: &QTable,
        prior: &ExplorationPrior,
        state: StateId,
        epsilon: f64,
        config: &LearnerConfig,
        visits: &mut [u32],
        lapse: &mut u64,
        uniform: bool,
        rng: &mut R,
    ) -> usize {
        let row = q.row(state);
        let seen = visits.get_mut(state as usize).map_or(0, |v| {
            *v = v.saturating_add(1);
            *v - 1
        });
        let since_success = *lapse;
        *lapse += 1;
        if rng.random::<f64>() < epsilon {
            // Only the exploratory draw weighs the prior by its counts.
            let counts = Counts {
                visits: u64::from(seen),
                lapse: since_success,
                evidence: self.evidence(prior.counts(state)),
            };
            return self.explore(row, prior, state, config, counts, uniform, rng);
        }
        let max = row_max(row);
        greedy(
            row,
            max,
            prior,
            state,
            self.tie_break(config.tie_break),
            rng,
        )
    }

    /// a ~ w theta + (1 - w) uniform, each part weighed by what the values
    /// have learnt where this guard says so; w = 0 where `uniform`. The
    /// mean draw spends one number, as the paper's does, so that at full
    /// trust it takes the same action.
    #[inline]
    #[allow(clippy::too_many_arguments)]
    fn explore<R: Rng>(
        &self,
        row: &[f64],
        prior: &ExplorationPrior,
        state: StateId,
        config: &LearnerConfig,
        counts: Counts,
        uniform: bool,
        rng: &mut R,
    ) -> usize {
        let w = match uniform {
            true => 0.0,
            false => self.weight(row, || prior.thetas(state), config.initial_q, counts),
        };
        match config.draw {
            ExplorationDraw::Mean => {
                let u: f64 = rng.random();
                if u < w {
                    self.prior_action(row, prior, state, config, u / w)
                } else {
                    self.uniform_action(row, config, (u - w) / (1.0 - w))
                }
            }
            ExplorationDraw::Dirichlet => {
                if !(w >= 1.0 || rng.random::<f64>() < w) {
                    self.uniform_action(row, config, rng.random())
                } else if let Some(t) = self.valued {
                    let alpha = prior.counts(state);
                    let theta = sample_dirichlet(alpha, rng);
                    let u = rng.random();
                    self.weighed(theta.iter().copied(), row, alpha, config, t, u)
                        .or_else(|| valued::action_at(&theta, u))
                        .unwrap_or(prior.n_actions() - 1)
                } else {
                    prior.sample_through_dirichlet(state, rng)
                }
            }
        }
    }

    /// The action of the prior's mean draw at `u` in [0, 1), weighed by
    /// what the values learnt since their shaped start where this guard
    /// says so.
    #[inline]
    fn prior_action(
        &self,
        row: &[f64],
        prior: &ExplorationPrior,
        state: StateId,
        config: &LearnerConfig,
        u: f64,
    ) -> usize {
        let Some(t) = self.valued else {
            return prior.action_at(state, u);
        };
        self.weighed(prior.thetas(state), row, prior.counts(state), config, t, u)
            .unwrap_or_else(|| prior.action_at(state, u))
    }

    /// The action holding `u` in [0, 1) of `theta` weighed at temperature
    /// `t` by what `row` learnt since its start, shaped by the counts
    /// `alpha` where this guard shapes.
    fn weighed(
        &self,
        theta: impl IntoIterator<Item = f64>,
        row: &[f64],
        alpha: &[f64],
        config: &LearnerConfig,
        t: f64,
        u: f64,
    ) -> Option<usize> {
        let learnt = self.learnt(row, alpha, config.initial_q);
        valued::action_at(&valued::weights(theta, learnt, t), u)
    }

    /// What the values `q` of a state with prior counts `alpha` learnt
    /// since their start, action by action: Q - Q0, Q0 shaped where this
    /// guard shapes.
    fn learnt<'a>(
        &self,
        q: &'a [f64],
        alpha: &'a [f64],
        initial_q: f64,
    ) -> impl Fn(usize) -> f64 + 'a {
        let q0 = shape::initial_value(alpha, initial_q, self.shape);
        move |a| q[a] - q0(a)
    }

    /// The action of the uniform draw at `u` in [0, 1), weighed where this
    /// guard says so by what the values learnt since q0, as a flat prior's
    /// draw is: as trust fades the draw becomes the uniform arm's.
    #[inline]
    fn uniform_action(&self, row: &[f64], config: &LearnerConfig, u: f64) -> usize {
        let n = row.len();
        let plain = ((u * n as f64) as usize).min(n - 1);
        let Some(t) = self.valued else {
            return plain;
        };
        let learnt = |a: usize| row[a] - config.initial_q;
        let weights = valued::weights(std::iter::repeat_n(1.0, n), learnt, t);
        valued::action_at(&weights, u).unwrap_or(plain)
    }
}

#[cfg(test)]
mod tests;
