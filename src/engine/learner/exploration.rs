//! A prior compiled into a dense table per learner state, so that no hash
//! lookup sits on the step path.

use rand::Rng;

use crate::engine::mdp::StateId;
use crate::engine::prior::{mean, sample_dirichlet};

/// The Dirichlet counts and the cumulative mean (theta) of every learner state.
#[derive(Clone, Debug, PartialEq)]
pub struct ExplorationPrior {
    n_actions: usize,
    alpha: Vec<f64>,
    cumulative_theta: Vec<f64>,
}

impl ExplorationPrior {
    /// The uniform prior: standard epsilon-greedy Q-learning.
    pub fn uniform(n_states: usize, n_actions: usize) -> Self {
        Self::from_counts(n_states, n_actions, |_| vec![1.0; n_actions])
    }

    /// Compiles `counts_at(state)` (alpha, pseudocount included) for every state.
    pub fn from_counts(
        n_states: usize,
        n_actions: usize,
        mut counts_at: impl FnMut(StateId) -> Vec<f64>,
    ) -> Self {
        let mut alpha = Vec::with_capacity(n_states * n_actions);
        let mut cumulative_theta = Vec::with_capacity(n_states * n_actions);
        for state in 0..n_states {
            let counts = counts_at(state as StateId);
            assert_eq!(
                counts.len(),
                n_actions,
                "counts of state {state} have one value per action"
            );
            let mut cumulative = 0.0;
            for p in mean(&counts) {
                cumulative += p;
                cumulative_theta.push(cumulative);
            }
            alpha.extend_from_slice(&counts);
        }
        ExplorationPrior {
            n_actions,
            alpha,
            cumulative_theta,
        }
    }

    pub fn n_states(&self) -> usize {
        self.alpha.len() / self.n_actions
    }

    pub fn n_actions(&self) -> usize {
        self.n_actions
    }

    /// alpha at `state`.
    pub fn counts(&self, state: StateId) -> &[f64] {
        let start = state as usize * self.n_actions;
        &self.alpha[start..start + self.n_actions]
    }

    /// theta(a) at `state`: the prior mean.
    pub fn theta(&self, state: StateId, action: usize) -> f64 {
        let row = self.cumulative_row(state);
        row[action] - if action == 0 { 0.0 } else { row[action - 1] }
    }

    #[inline]
    fn cumulative_row(&self, state: StateId) -> &[f64] {
        let start = state as usize * self.n_actions;
        &self.cumulative_theta[start..start + self.n_actions]
    }

    /// a ~ Cat(theta_state). Drawing theta ~ Dir(alpha) first gives the same
    /// marginal distribution (see the prior tests), so this is the fast path.
    #[inline]
    pub fn sample_from_mean<R: Rng>(&self, state: StateId, rng: &mut R) -> usize {
        let u: f64 = rng.random();
        let row = self.cumulative_row(state);
        // The last entry may round below 1; anything past it is the last action.
        row.iter()
            .position(|&c| u < c)
            .unwrap_or(self.n_actions - 1)
    }

    /// theta ~ Dir(alpha_state), then a ~ Cat(theta): the paper's explicit form.
    pub fn sample_through_dirichlet<R: Rng>(&self, state: StateId, rng: &mut R) -> usize {
        let theta = sample_dirichlet(self.counts(state), rng);
        let u: f64 = rng.random();
        let mut cumulative = 0.0;
        for (a, p) in theta.iter().enumerate() {
            cumulative += p;
            if u < cumulative {
                return a;
            }
        }
        self.n_actions - 1
    }
}
