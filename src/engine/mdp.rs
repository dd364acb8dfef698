//! A finite, deterministic MDP laid out densely: what the solver and the
//! learner work on, whatever grid domain produced it.

/// Index of a state in a [`DenseMdp`].
pub type StateId = u32;

/// What taking one action in one state does.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transition {
    pub reward: f64,
    pub next: StateId,
    /// Whether `next` is terminal, so that a step reads one entry.
    pub terminal: bool,
}

/// Transitions in one flat array indexed by `state * n_actions + action`,
/// so that the learner's inner loop does no hashing, no branching on the
/// domain, and one memory access per step.
#[derive(Clone, Debug, PartialEq)]
pub struct DenseMdp {
    n_actions: usize,
    start: StateId,
    transitions: Vec<Transition>,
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
        let transitions = next
            .iter()
            .zip(&reward)
            .map(|(&next, &reward)| Transition {
                reward,
                next,
                terminal: terminal[next as usize],
            })
            .collect();
        DenseMdp {
            n_actions,
            start,
            transitions,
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
        let t = self.transition(state, action);
        (t.next, t.reward)
    }

    #[inline]
    pub fn transition(&self, state: StateId, action: usize) -> Transition {
        self.transitions[state as usize * self.n_actions + action]
    }

    #[inline]
    pub fn is_terminal(&self, state: StateId) -> bool {
        self.terminal[state as usize]
    }
}
