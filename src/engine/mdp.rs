//! A finite, deterministic MDP laid out densely: what the solver and the
//! learner work on, whatever grid domain produced it.

/// Index of a state in a [`DenseMdp`].
pub type StateId = u32;

/// Transitions and rewards in flat arrays indexed by `state * n_actions + action`,
/// so that the learner's inner loop does no hashing and no branching on the domain.
#[derive(Clone, Debug, PartialEq)]
pub struct DenseMdp {
    n_actions: usize,
    start: StateId,
    next: Vec<StateId>,
    reward: Vec<f64>,
    terminal: Vec<bool>,
}

impl DenseMdp {
    /// `next` and `reward` hold `terminal.len() * n_actions` entries; a
    /// terminal state ends the episode on entry and its rows are never used.
    pub fn new(
        n_actions: usize,
        start: StateId,
        next: Vec<StateId>,
        reward: Vec<f64>,
        terminal: Vec<bool>,
    ) -> Self {
        let n_states = terminal.len();
        assert!(n_actions > 0, "an MDP needs at least one action");
        assert_eq!(
            next.len(),
            n_states * n_actions,
            "next has one entry per state and action"
        );
        assert_eq!(
            reward.len(),
            n_states * n_actions,
            "reward has one entry per state and action"
        );
        assert!((start as usize) < n_states, "start state out of range");
        assert!(
            next.iter().all(|&s| (s as usize) < n_states),
            "every successor is a state of the MDP"
        );
        DenseMdp {
            n_actions,
            start,
            next,
            reward,
            terminal,
        }
    }

    #[inline]
    pub fn n_states(&self) -> usize {
        self.terminal.len()
    }

    #[inline]
    pub fn n_actions(&self) -> usize {
        self.n_actions
    }

    #[inline]
    pub fn start(&self) -> StateId {
        self.start
    }

    /// The successor and reward of taking `action` in `state`.
    #[inline]
    pub fn step(&self, state: StateId, action: usize) -> (StateId, f64) {
        let index = state as usize * self.n_actions + action;
        (self.next[index], self.reward[index])
    }

    #[inline]
    pub fn is_terminal(&self, state: StateId) -> bool {
        self.terminal[state as usize]
    }
}
