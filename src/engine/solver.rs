//! Exact solution of a [`DenseMdp`] by value iteration: the optimal policies
//! whose tied-best actions make a learned prior, and the paper's "optimal" line.

use crate::engine::mdp::{DenseMdp, StateId};
use crate::engine::prior::best_actions_from_q;

/// Absolute tolerance within which Q values count as tied: sums of rewards
/// along equally good paths differ only by rounding, far below this.
pub const TIE_TOLERANCE: f64 = 1e-6;

/// Value iteration stops once the values are provably within this of the
/// optimum (sup norm).
const VALUE_TOLERANCE: f64 = 1e-10;

/// The optimal values of an MDP for one discount factor.
#[derive(Clone, Debug, PartialEq)]
pub struct Solution {
    /// Q*(s, a) at `s * n_actions + a`; 0 in terminal states.
    pub q: Vec<f64>,
    /// V*(s); 0 in terminal states.
    pub v: Vec<f64>,
    n_actions: usize,
    optimal_return: f64,
}

impl Solution {
    /// Q*(state, .).
    pub fn q_values(&self, state: StateId) -> &[f64] {
        let start = state as usize * self.n_actions;
        &self.q[start..start + self.n_actions]
    }

    /// The actions within [`TIE_TOLERANCE`] of the best at `state`, ascending.
    pub fn best_actions(&self, state: StateId) -> Vec<usize> {
        best_actions_from_q(self.q_values(state), TIE_TOLERANCE)
            .expect("q values are finite and the tolerance valid")
    }

    /// The undiscounted sum of rewards of one episode of the optimal policy
    /// from the start, taking the lowest-numbered of tied-best actions;
    /// negative infinity if that policy never reaches a terminal state.
    pub fn optimal_return(&self) -> f64 {
        self.optimal_return
    }
}

/// Solves `mdp` for discount `gamma` in (0, 1).
///
/// Gauss-Seidel sweeps (values updated in place), alternately up and down
/// the state numbering, until the largest change guarantees values within
/// 1e-10 of the optimum. A four-component task of
/// the fixed factory (23,814 states) takes about 20 ms in release.
///
/// # Panics
///
/// If `gamma` is not in (0, 1).
pub fn value_iteration(mdp: &DenseMdp, gamma: f64) -> Solution {
    assert!(
        gamma > 0.0 && gamma < 1.0,
        "gamma must lie in (0, 1), got {gamma}"
    );
    let n_actions = mdp.n_actions();
    let backup = |v: &[f64], s: StateId, a: usize| {
        let (next, reward) = mdp.step(s, a);
        reward + gamma * v[next as usize]
    };
    let mut v = vec![0.0; mdp.n_states()];
    // ||v - v*|| <= gamma / (1 - gamma) * (largest change of the last sweep).
    let threshold = VALUE_TOLERANCE * (1.0 - gamma) / gamma;
    let mut sweep = |s: StateId, change: &mut f64| {
        if mdp.is_terminal(s) {
            return;
        }
        let best = (0..n_actions)
            .map(|a| backup(&v, s, a))
            .fold(f64::NEG_INFINITY, f64::max);
        *change = change.max((best - v[s as usize]).abs());
        v[s as usize] = best;
    };
    // Sweeps alternate direction, so that values travel both ways along the
    // state numbering in one round trip.
    let states = 0..mdp.n_states() as StateId;
    for forward in [true, false].into_iter().cycle() {
        let mut change: f64 = 0.0;
        if forward {
            states.clone().for_each(|s| sweep(s, &mut change));
        } else {
            states.clone().rev().for_each(|s| sweep(s, &mut change));
        }
        if change <= threshold {
            break;
        }
    }
    let q = (0..mdp.n_states() as StateId)
        .flat_map(|s| (0..n_actions).map(move |a| (s, a)))
        .map(|(s, a)| {
            if mdp.is_terminal(s) {
                0.0
            } else {
                backup(&v, s, a)
            }
        })
        .collect();
    let mut solution = Solution {
        q,
        v,
        n_actions,
        optimal_return: 0.0,
    };
    solution.optimal_return = follow_greedy(mdp, &solution);
    solution
}

/// The undiscounted return of the greedy policy from the start.
fn follow_greedy(mdp: &DenseMdp, solution: &Solution) -> f64 {
    let mut state = mdp.start();
    let mut total = 0.0;
    // A deterministic policy that has not terminated after visiting every
    // state once is in a loop.
    for _ in 0..=mdp.n_states() {
        if mdp.is_terminal(state) {
            return total;
        }
        let (next, reward) = mdp.step(state, solution.best_actions(state)[0]);
        total += reward;
        state = next;
    }
    f64::NEG_INFINITY
}
