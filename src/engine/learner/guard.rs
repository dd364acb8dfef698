//! Guarded exploration, beyond the paper: an exploratory step trusts a
//! state's prior less the more often the learner has acted there without
//! its Q values confirming the prior, the rest of the mass going to uniform;
//! and, on the fixed factory, a state key no policy has seen is read by the
//! coarser key that pools its cell (`run` compiles that). Before the first
//! success Q values cannot tell a wrong prior from a right one (every step
//! costs alike), so what bounds a trap is the visits it takes.

use std::fmt;
use std::str::FromStr;

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::{ExplorationDraw, ExplorationPrior, LearnerConfig, LearnerError, QTable, greedy};
use crate::engine::mdp::StateId;

/// Visits to a state after which an unconfirmed prior keeps half its weight
/// there (chosen by measurement, docs/results.md).
pub const DEFAULT_PATIENCE: f64 = 20.0;

/// Agreement below this is rounding in theta, not evidence.
const ROUNDING: f64 = 1e-9;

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
}

impl Exploration {
    /// Trust alone.
    pub const TRUST: Exploration = Exploration::Guarded(Guard {
        patience: Some(DEFAULT_PATIENCE),
        pool: false,
    });
    /// Pooling alone.
    pub const POOLED: Exploration = Exploration::Guarded(Guard {
        patience: None,
        pool: true,
    });
    /// Both: the strategy docs/results.md recommends.
    pub const GUARDED: Exploration = Exploration::Guarded(Guard {
        patience: Some(DEFAULT_PATIENCE),
        pool: true,
    });

    /// Whether unseen state keys are read by their pooled key.
    pub fn pools(&self) -> bool {
        matches!(self, Exploration::Guarded(Guard { pool: true, .. }))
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
        match *self {
            Exploration::Guarded(Guard {
                patience: Some(patience),
                ..
            }) if !(patience.is_finite() && patience > 0.0) => {
                Err(LearnerError::InvalidPatience(patience))
            }
            _ => Ok(()),
        }
    }

    /// Mixes theta (a pmf over the actions) in place with uniform by the
    /// trust left to the prior at a state with Q values `q`, acted in
    /// `visits` times; the paper leaves it as it is.
    pub fn mix(&self, theta: &mut [f64], q: &[f64], initial_q: f64, visits: u64) {
        let Exploration::Guarded(Guard {
            patience: Some(patience),
            ..
        }) = *self
        else {
            return;
        };
        let w = trust(q, theta.iter().copied(), initial_q, visits as f64, patience);
        let share = (1.0 - w) / theta.len() as f64;
        for t in theta.iter_mut() {
            *t = w * *t + share;
        }
    }
}

/// The weight the prior keeps at a state (the rest goes to uniform): the
/// larger of how far the state's Q values confirm it and
/// `patience / (patience + visits)`. Confirmation compares, over the actions
/// tried (whose Q left `initial_q`: an untried action's optimistic value is
/// no evidence), the prior's expectation of their Q with their plain mean: 1
/// once it lies half their spread above, 0 at or below it. A flat prior has
/// nothing to distrust and keeps weight 1.
pub fn trust(
    q: &[f64],
    theta: impl IntoIterator<Item = f64>,
    initial_q: f64,
    visits: f64,
    patience: f64,
) -> f64 {
    let (mut tried, mut sum, mut mass, mut weighted) = (0usize, 0.0, 0.0, 0.0);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let (mut least, mut most) = (f64::INFINITY, f64::NEG_INFINITY);
    for (&v, t) in q.iter().zip(theta) {
        least = least.min(t);
        most = most.max(t);
        if v != initial_q {
            tried += 1;
            sum += v;
            mass += t;
            weighted += t * v;
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    if most - least <= ROUNDING {
        return 1.0;
    }
    let decay = patience / (patience + visits);
    if tried < 2 || hi <= lo || mass <= 0.0 {
        return decay;
    }
    let agreement = (weighted / mass - sum / tried as f64) / (hi - lo);
    (2.0 * agreement).clamp(0.0, 1.0).max(decay)
}

impl Guard {
    /// Line 5 of Algorithm 1 with the exploratory draw guarded; `visits`
    /// counts the actions chosen at each state.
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
        rng: &mut R,
    ) -> usize {
        let row = q.row(state);
        let seen = visits.get_mut(state as usize).map_or(0, |v| {
            *v = v.saturating_add(1);
            *v - 1
        });
        if rng.random::<f64>() < epsilon {
            return self.explore(row, prior, state, config, f64::from(seen), rng);
        }
        greedy(row, prior, state, config.tie_break, rng)
    }

    /// a ~ w theta + (1 - w) uniform. The mean draw spends one number, as
    /// the paper's does, so that at full trust it takes the same action.
    #[inline]
    fn explore<R: Rng>(
        &self,
        row: &[f64],
        prior: &ExplorationPrior,
        state: StateId,
        config: &LearnerConfig,
        visits: f64,
        rng: &mut R,
    ) -> usize {
        let w = self.patience.map_or(1.0, |patience| {
            trust(row, prior.thetas(state), config.initial_q, visits, patience)
        });
        let n = prior.n_actions();
        let uniform = |u: f64| ((u * n as f64) as usize).min(n - 1);
        match config.draw {
            ExplorationDraw::Mean => {
                let u: f64 = rng.random();
                if u < w {
                    prior.action_at(state, u / w)
                } else {
                    uniform((u - w) / (1.0 - w))
                }
            }
            ExplorationDraw::Dirichlet => {
                if w >= 1.0 || rng.random::<f64>() < w {
                    prior.sample_through_dirichlet(state, rng)
                } else {
                    uniform(rng.random())
                }
            }
        }
    }
}

impl fmt::Display for Exploration {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Exploration::Paper => f.write_str("paper"),
            Exploration::Guarded(Guard { patience, pool }) => {
                let name = match (patience, pool) {
                    (Some(_), true) => "guarded",
                    (Some(_), false) => "trust",
                    (None, _) => "pooled",
                };
                match patience {
                    Some(p) if p != DEFAULT_PATIENCE => write!(f, "{name}:{p}"),
                    _ => f.write_str(name),
                }
            }
        }
    }
}

impl FromStr for Exploration {
    type Err = String;

    /// `paper`, `trust[:PATIENCE]`, `pooled` or `guarded[:PATIENCE]`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (name, patience) = match s.split_once(':') {
            Some((name, value)) => {
                let value: f64 = value
                    .parse()
                    .map_err(|e| format!("patience {value:?}: {e}"))?;
                (name, Some(value))
            }
            None => (s, None),
        };
        let with = |pool| {
            Exploration::Guarded(Guard {
                patience: Some(patience.unwrap_or(DEFAULT_PATIENCE)),
                pool,
            })
        };
        let exploration = match (name, patience) {
            ("paper", None) => Exploration::Paper,
            ("pooled", None) => Exploration::POOLED,
            ("trust", _) => with(false),
            ("guarded", _) => with(true),
            _ => {
                return Err(format!(
                    "{s:?} is not an exploration: use paper, trust[:PATIENCE], pooled or guarded[:PATIENCE]"
                ));
            }
        };
        exploration.validate().map_err(|e| e.to_string())?;
        Ok(exploration)
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand_xoshiro::Xoshiro256PlusPlus;

    use super::*;

    const Q0: f64 = 0.0;
    const PATIENCE: f64 = DEFAULT_PATIENCE;

    fn guarded(initial_q: f64) -> (Guard, LearnerConfig) {
        let guard = Guard {
            patience: Some(PATIENCE),
            pool: false,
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
        assert_eq!(trust(&[Q0, Q0, Q0], theta, Q0, 0.0, PATIENCE), 1.0);
        assert_eq!(trust(&[-5.0, Q0, Q0], theta, Q0, 0.0, PATIENCE), 1.0);
    }

    #[test]
    fn a_wrong_priors_weight_falls_with_the_visits_its_q_values_do_not_confirm() {
        // The prior favours action 0; the learner's Q of it sinks below action 1's.
        let theta = [0.9, 0.05, 0.05];
        let weights: Vec<f64> = [0.0, 5.0, 20.0, 100.0, 1000.0]
            .iter()
            .map(|&visits| trust(&[-3.0, -1.0, Q0], theta, Q0, visits, PATIENCE))
            .collect();
        assert!(weights.windows(2).all(|w| w[1] < w[0]), "{weights:?}");
        assert_eq!(weights[2], 0.5, "half at the patience");
        assert!(weights[4] < 0.02, "{weights:?}");
        // Where Q confirms the prior, it keeps its weight however often visited.
        assert_eq!(trust(&[-1.0, -6.0, -6.0], theta, Q0, 1000.0, PATIENCE), 1.0);
    }

    #[test]
    fn a_uniform_prior_is_never_distrusted() {
        let prior = ExplorationPrior::uniform(1, 6);
        let q = [-3.0, -1.0, -7.5, -0.25, -100.0, -2.0];
        assert_eq!(trust(&q, prior.thetas(0), Q0, 1e6, PATIENCE), 1.0);
    }

    #[test]
    fn at_full_trust_the_guarded_draw_is_the_papers() {
        let prior =
            ExplorationPrior::from_counts(1, 4, |_, c| c.copy_from_slice(&[5.0, 1.0, 2.0, 1.0]));
        let (guard, config) = guarded(Q0);
        let mut a = Xoshiro256PlusPlus::seed_from_u64(3);
        let mut b = a.clone();
        for _ in 0..1000 {
            let action = guard.explore(&[Q0; 4], &prior, 0, &config, 0.0, &mut a);
            assert_eq!(action, prior.sample_from_mean(0, &mut b));
        }
    }

    #[test]
    fn a_distrusted_prior_explores_nearly_uniformly() {
        // Action 0 holds all the prior's mass and the worst tried Q value.
        let prior =
            ExplorationPrior::from_counts(1, 3, |_, c| c.copy_from_slice(&[1e6, 1e-3, 1e-3]));
        let row = [-10.0, -1.0, Q0];
        let visits = 1e6;
        let w = trust(&row, prior.thetas(0), Q0, visits, PATIENCE);
        assert!(w < 1e-4, "{w}");
        let (guard, config) = guarded(Q0);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
        let mut counts = [0u32; 3];
        let n = 30_000;
        for _ in 0..n {
            counts[guard.explore(&row, &prior, 0, &config, visits, &mut rng)] += 1;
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
                .map(|_| guard.explore(&row, &prior, 0, &config, 50.0, &mut rng))
                .collect::<Vec<_>>()
        };
        assert_eq!(actions(9), actions(9));
        assert_ne!(actions(9), actions(10));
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
        ] {
            let exploration: Exploration = name.parse().unwrap();
            assert_eq!(exploration.to_string(), name);
        }
        assert!("guarded:0".parse::<Exploration>().is_err());
        assert!("pooled:2".parse::<Exploration>().is_err());
        assert!("careful".parse::<Exploration>().is_err());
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
        ) {
            let total: f64 = counts.iter().sum();
            let mut theta: Vec<f64> = counts.iter().map(|c| c / total).collect();
            let guard = Guard { patience: Some(patience), pool: false };
            Exploration::Guarded(guard).mix(&mut theta, &q, Q0, visits);
            prop_assert!(theta.iter().all(|&p| (0.0..=1.0).contains(&p)));
            prop_assert!((theta.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        }

        #[test]
        fn trust_lies_in_the_unit_interval_and_never_rises_with_visits(
            (counts, q) in pmf_and_q(),
            visits in 0.0..1e6f64,
            more in 0.0..1e6f64,
        ) {
            let w = trust(&q, counts.iter().copied(), Q0, visits, PATIENCE);
            let later = trust(&q, counts.iter().copied(), Q0, visits + more, PATIENCE);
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
            let mut after = before.clone();
            after[favourite] = (before[favourite] - drop).max(floor);
            prop_assume!(after[favourite] != Q0);
            let w = |q: &[f64]| trust(q, counts.iter().copied(), Q0, visits, PATIENCE);
            prop_assert!(w(&after) <= w(&before) + 1e-9);
        }
    }
}
