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
/// Gauss-Seidel sweeps (values updated in place) until the largest change
/// guarantees values within 1e-10 of the optimum. Values start from a
/// lower bound and the states are swept nearest a terminal state first, so
/// that each sweep carries the values back along whole paths: an
/// optimistic start instead leaves neighbours pointing at each other's
/// overestimates, and the values fall by a factor gamma per sweep. A
/// four-component task takes 3 to 9 sweeps, against 15 to 80 from zero
/// in the state numbering's order.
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
    // V* is at least the worst reward forever.
    let mut worst_reward: f64 = 0.0;
    for_each_transition(mdp, |_, _, reward| worst_reward = worst_reward.min(reward));
    let mut v: Vec<f64> = (0..mdp.n_states() as StateId)
        .map(|s| {
            if mdp.is_terminal(s) {
                0.0
            } else {
                worst_reward / (1.0 - gamma)
            }
        })
        .collect();
    let order = nearest_terminal_first(mdp);
    // ||v - v*|| <= gamma / (1 - gamma) * (largest change of the last sweep).
    let threshold = VALUE_TOLERANCE * (1.0 - gamma) / gamma;
    loop {
        let mut change: f64 = 0.0;
        for &s in &order {
            let best = (0..n_actions)
                .map(|a| backup(&v, s, a))
                .fold(f64::NEG_INFINITY, f64::max);
            change = change.max((best - v[s as usize]).abs());
            v[s as usize] = best;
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

/// Calls `f` with every transition of a non-terminal state: its state, next
/// state and reward.
fn for_each_transition(mdp: &DenseMdp, mut f: impl FnMut(StateId, StateId, f64)) {
    for s in (0..mdp.n_states() as StateId).filter(|&s| !mdp.is_terminal(s)) {
        for a in 0..mdp.n_actions() {
            let (next, reward) = mdp.step(s, a);
            f(s, next, reward);
        }
    }
}

/// The non-terminal states in breadth-first order of their fewest steps
/// to a terminal state, then those that never reach one.
fn nearest_terminal_first(mdp: &DenseMdp) -> Vec<StateId> {
    let n_states = mdp.n_states();
    // The states that step into each state, grouped by that state.
    let mut first_from = vec![0u32; n_states + 1];
    for_each_transition(mdp, |_, next, _| first_from[next as usize + 1] += 1);
    for s in 0..n_states {
        first_from[s + 1] += first_from[s];
    }
    let mut filled = first_from.clone();
    let mut from = vec![0; first_from[n_states] as usize];
    for_each_transition(mdp, |s, next, _| {
        from[filled[next as usize] as usize] = s;
        filled[next as usize] += 1;
    });
    let mut queued = vec![false; n_states];
    let mut queue: Vec<StateId> = (0..n_states as StateId)
        .filter(|&s| mdp.is_terminal(s))
        .collect();
    queue.iter().for_each(|&s| queued[s as usize] = true);
    let mut head = 0;
    while let Some(&s) = queue.get(head) {
        head += 1;
        let predecessors =
            &from[first_from[s as usize] as usize..first_from[s as usize + 1] as usize];
        for &p in predecessors {
            if !queued[p as usize] {
                queued[p as usize] = true;
                queue.push(p);
            }
        }
    }
    queue.retain(|&s| !mdp.is_terminal(s));
    queue.extend((0..n_states as StateId).filter(|&s| !queued[s as usize]));
    queue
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
