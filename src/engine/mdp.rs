//! A finite, deterministic MDP laid out densely: what the solver and the
//! learner work on, whatever grid domain produced it.

/// Index of a state in a [`DenseMdp`].
pub type StateId = u32;

/// How many actions each state has: known when the step is compiled, so that
/// the loops over a row of actions unroll and a row's offset is a shift and
/// an add, or read at run time.
pub trait Width: Copy {
    fn get(self) -> usize;
}

/// A width the step is compiled for.
#[derive(Clone, Copy, Debug)]
pub struct Fixed<const N: usize>;

impl<const N: usize> Width for Fixed<N> {
    #[inline(always)]
    fn get(self) -> usize {
        N
    }
}

/// A width read at run time.
#[derive(Clone, Copy, Debug)]
pub struct Dynamic(pub usize);

impl Width for Dynamic {
    #[inline(always)]
    fn get(self) -> usize {
        self.0
    }
}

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
    /// Each transition in 4 bytes, so that the learner's working set stays
    /// in the second-level cache: the successor in the low 27 bits, whether
    /// it is terminal in bit 27, the index of its reward in `rewards` above.
    transitions: Vec<u32>,
    /// The distinct rewards (a domain has a handful), in an array as long
    /// as the index can reach, so that reading one needs no bounds check.
    rewards: [f64; MAX_REWARDS],
    terminal: Vec<bool>,
}

const TERMINAL_BIT: u32 = 1 << 27;
const REWARD_SHIFT: u32 = 28;
/// The most states a [`DenseMdp`] holds (a factory task has at most 5.8M).
const MAX_STATES: usize = TERMINAL_BIT as usize;
const MAX_REWARDS: usize = 1 << (32 - REWARD_SHIFT);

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
        assert!(n_states <= MAX_STATES, "at most {MAX_STATES} states");
        assert!(
            next.iter().all(|&s| (s as usize) < n_states),
            "every successor is a state of the MDP"
        );
        // Rewards are told apart by their bits, so each reads back exactly;
        // a search of the few seen so far is quicker than hashing each.
        let mut rewards = [0.0f64; MAX_REWARDS];
        let mut distinct = 0;
        let transitions = next
            .iter()
            .zip(&reward)
            .map(|(&next, &reward)| {
                let seen = rewards[..distinct]
                    .iter()
                    .position(|r| r.to_bits() == reward.to_bits());
                let index = seen.unwrap_or_else(|| {
                    assert!(distinct < MAX_REWARDS, "too many distinct rewards");
                    rewards[distinct] = reward;
                    distinct += 1;
                    distinct - 1
                });
                let terminal = if terminal[next as usize] {
                    TERMINAL_BIT
                } else {
                    0
                };
                next | terminal | (index as u32) << REWARD_SHIFT
            })
            .collect();
        DenseMdp {
            n_actions,
            start,
            transitions,
            rewards,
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
        self.transition_in(Dynamic(self.n_actions), state, action)
    }

    /// [`Self::transition`] with this MDP's width given as `width`.
    #[inline(always)]
    pub fn transition_in<W: Width>(&self, width: W, state: StateId, action: usize) -> Transition {
        debug_assert_eq!(width.get(), self.n_actions);
        let packed = self.transitions[state as usize * width.get() + action];
        Transition {
            reward: self.rewards[(packed >> REWARD_SHIFT) as usize],
            next: packed & (TERMINAL_BIT - 1),
            terminal: packed & TERMINAL_BIT != 0,
        }
    }

    /// Reads both ends of `state`'s row of transitions, so that their
    /// loads start before the row is needed.
    #[inline(always)]
    pub fn touch_row<W: Width>(&self, width: W, state: StateId) {
        let start = state as usize * width.get();
        if let Some(row) = self.transitions.get(start..start + width.get()) {
            std::hint::black_box(row[0] ^ row[width.get() - 1]);
        }
    }

    #[inline]
    pub fn is_terminal(&self, state: StateId) -> bool {
        self.terminal[state as usize]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[should_panic(expected = "too many distinct rewards")]
    fn a_seventeenth_distinct_reward_is_refused() {
        let reward = (0..17).map(f64::from).collect();
        DenseMdp::new(1, 0, vec![0; 17], reward, vec![false; 17]);
    }
}
