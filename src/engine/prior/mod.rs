//! The prior mathematics of the paper: Dirichlet counts over actions per key,
//! the utility of eq. (1), the online update of eq. (5) and the batch form of
//! eqs. (3)-(4), mean probabilities, Dirichlet draws and entropy, and the
//! choice of observation features by prior entropy (`selection.rs`).
//!
//! Pure and deterministic: no I/O, no clocks; randomness only through the
//! caller's RNG.

mod dirichlet;
mod sampling;
mod selection;
mod table;

pub use dirichlet::sample_dirichlet;
pub use sampling::{Explored, Sampler, SamplingError};
pub use selection::{
    FeatureAnalysis, FeatureScore, SelectionError, analyze_features, validate_threshold,
    weighted_entropy,
};
pub use table::PriorTable;

use std::ops::RangeInclusive;

use serde::{Deserialize, Serialize};

use crate::engine::heap;

fn values_bytes(capacity: usize) -> usize {
    match capacity {
        0 => 0,
        _ => capacity * size_of::<i64>() + heap::ALLOCATION_OVERHEAD,
    }
}

/// The default absolute tolerance within which Q values count as tied.
pub const DEFAULT_TIE_TOLERANCE: f64 = 1e-9;

/// The largest number of values a key may hold.
pub const MAX_KEY_LEN: usize = 64;

/// Whether a domain's keys identify states or observations of states.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum KeyKind {
    State,
    Observation,
}

/// A state or an observation: a tuple of integers.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Key(pub Vec<i64>);

impl Key {
    pub fn new(values: impl Into<Vec<i64>>) -> Self {
        Key(values.into())
    }

    pub fn values(&self) -> &[i64] {
        &self.0
    }

    /// The values' buffer and its allocation.
    pub fn heap_bytes(&self) -> usize {
        values_bytes(self.0.capacity())
    }

    /// What a copy of the key holds: as many values as it has, no spare.
    pub fn copy_heap_bytes(&self) -> usize {
        values_bytes(self.0.len())
    }

    /// Checks the key's length against the service's bounds (1..=64 values).
    pub fn validate(&self) -> Result<(), PriorError> {
        validate_key(&self.0)
    }
}

/// [`Key::validate`] of a key's values.
pub fn validate_key(values: &[i64]) -> Result<(), PriorError> {
    match values.len() {
        0 => Err(PriorError::EmptyKey),
        n if n > MAX_KEY_LEN => Err(PriorError::KeyTooLong(n)),
        _ => Ok(()),
    }
}

impl From<&[i64]> for Key {
    fn from(values: &[i64]) -> Self {
        Key(values.to_vec())
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PriorError {
    #[error("weight must be positive and at most {MAX_EVIDENCE:e}, got {0}")]
    InvalidWeight(f64),
    #[error("pseudocount must be from {lo} to {hi}, got {0}", lo = PSEUDOCOUNT_RANGE.start(), hi = PSEUDOCOUNT_RANGE.end())]
    InvalidPseudocount(f64),
    #[error("pseudocount has {got} values but there are {expected} actions")]
    PseudocountLength { expected: usize, got: usize },
    #[error("action {action} is out of range for {n_actions} actions")]
    ActionOutOfRange { action: usize, n_actions: usize },
    #[error("{got} q values given but there are {expected} actions")]
    QValueCount { expected: usize, got: usize },
    #[error("q value {index} is not a finite number")]
    QValueNotFinite { index: usize },
    #[error("tie tolerance must be finite and non-negative, got {0}")]
    InvalidTieTolerance(f64),
    #[error("no best action given")]
    NoBestAction,
    #[error("key has no values")]
    EmptyKey,
    #[error("key has {0} values, at most {MAX_KEY_LEN} are allowed")]
    KeyTooLong(usize),
    #[error("epsilon must lie in [0, 1], got {0}")]
    InvalidEpsilon(f64),
}

/// The accepted range of a pseudocount alpha0: below it Dirichlet draws lose
/// all precision, above it no evidence could move the prior.
pub const PSEUDOCOUNT_RANGE: RangeInclusive<f64> = 1e-3..=1e6;
/// The most evidence one (key, action) may hold: with the ranges above every
/// count, sum and draw stays finite (and exact to well below one unit of
/// weight). A submission that would pass it is refused whole.
pub const MAX_EVIDENCE: f64 = 1e15;

/// A policy's weight w(pi) in eqs. (2)-(5): positive and at most
/// [`MAX_EVIDENCE`] (an import carries a key's whole evidence as one weight).
pub fn validate_weight(weight: f64) -> Result<f64, PriorError> {
    if weight > 0.0 && weight <= MAX_EVIDENCE {
        Ok(weight)
    } else {
        Err(PriorError::InvalidWeight(weight))
    }
}

/// The hyperprior alpha0: the same for every action, or one value per action.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Pseudocount {
    Uniform(f64),
    PerAction(Vec<f64>),
}

impl Default for Pseudocount {
    fn default() -> Self {
        Pseudocount::Uniform(1.0)
    }
}

impl Pseudocount {
    pub fn validate(&self, n_actions: usize) -> Result<(), PriorError> {
        let check = |v: f64| {
            if PSEUDOCOUNT_RANGE.contains(&v) {
                Ok(())
            } else {
                Err(PriorError::InvalidPseudocount(v))
            }
        };
        match self {
            Pseudocount::Uniform(v) => check(*v),
            Pseudocount::PerAction(values) => {
                if values.len() != n_actions {
                    return Err(PriorError::PseudocountLength {
                        expected: n_actions,
                        got: values.len(),
                    });
                }
                values.iter().try_for_each(|v| check(*v))
            }
        }
    }

    /// alpha0 as a vector over `n_actions` actions.
    pub fn to_vec(&self, n_actions: usize) -> Vec<f64> {
        match self {
            Pseudocount::Uniform(v) => vec![*v; n_actions],
            Pseudocount::PerAction(values) => values.clone(),
        }
    }
}

/// Eq. (1) from Q values: every action within `tolerance` of the maximum is a
/// tied-best action.
pub fn best_actions_from_q(q_values: &[f64], tolerance: f64) -> Result<Vec<usize>, PriorError> {
    if !(tolerance.is_finite() && tolerance >= 0.0) {
        return Err(PriorError::InvalidTieTolerance(tolerance));
    }
    if let Some(index) = q_values.iter().position(|q| !q.is_finite()) {
        return Err(PriorError::QValueNotFinite { index });
    }
    let max = q_values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let best: Vec<usize> = (0..q_values.len())
        .filter(|&a| q_values[a] >= max - tolerance)
        .collect();
    if best.is_empty() {
        return Err(PriorError::NoBestAction);
    }
    Ok(best)
}

/// Checks a set of tied-best actions and returns it sorted and deduplicated.
pub fn normalise_best_actions(
    mut best: Vec<usize>,
    n_actions: usize,
) -> Result<Vec<usize>, PriorError> {
    if best.is_empty() {
        return Err(PriorError::NoBestAction);
    }
    if let Some(&action) = best.iter().find(|&&a| a >= n_actions) {
        return Err(PriorError::ActionOutOfRange { action, n_actions });
    }
    best.sort_unstable();
    best.dedup();
    Ok(best)
}

/// The utility vector U(a) of eq. (1): 1 for each tied-best action, else 0.
pub fn utility(best: &[usize], n_actions: usize) -> Vec<f64> {
    let mut u = vec![0.0; n_actions];
    for &a in best {
        u[a] = 1.0;
    }
    u
}

/// Eq. (5): adds `weight` to the count of each tied-best action.
pub fn apply_update(counts: &mut [f64], best: &[usize], weight: f64) {
    for &a in best {
        counts[a] += weight;
    }
}

/// The mean of Dir(alpha): alpha / sum(alpha).
pub fn mean(alpha: &[f64]) -> Vec<f64> {
    let total: f64 = alpha.iter().sum();
    alpha.iter().map(|a| a / total).collect()
}

/// Shannon entropy (nats) of a categorical distribution.
pub fn entropy(probabilities: &[f64]) -> f64 {
    probabilities
        .iter()
        .filter(|&&p| p > 0.0)
        .map(|&p| -p * p.ln())
        .sum()
}

/// The exploration distribution of epsilon-QSAP (Algorithm 1, line 5):
/// (1 - epsilon) spread over the greedy actions, epsilon times theta.
/// Without Q values it is theta itself.
pub fn exploration_pmf(
    theta: &[f64],
    epsilon: f64,
    q_values: Option<&[f64]>,
) -> Result<Vec<f64>, PriorError> {
    if !(0.0..=1.0).contains(&epsilon) {
        return Err(PriorError::InvalidEpsilon(epsilon));
    }
    let Some(q) = q_values else {
        return Ok(theta.to_vec());
    };
    if q.len() != theta.len() {
        return Err(PriorError::QValueCount {
            expected: theta.len(),
            got: q.len(),
        });
    }
    let greedy = best_actions_from_q(q, 0.0)?;
    let share = (1.0 - epsilon) / greedy.len() as f64;
    let mut pmf: Vec<f64> = theta.iter().map(|t| epsilon * t).collect();
    for a in greedy {
        pmf[a] += share;
    }
    Ok(pmf)
}

#[cfg(test)]
mod tests;
