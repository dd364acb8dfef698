//! A prior compiled into a dense table per learner state, so that no hash
//! lookup sits on the step path.

use foldhash::{HashMap, HashMapExt};

use rand::Rng;

use crate::engine::mdp::{Dynamic, StateId, Width};
use crate::engine::prior::{mean, sample_dirichlet};

/// The Dirichlet counts and the cumulative mean (theta) of every learner state.
///
/// States with the same counts share one row: a uniform or observation-keyed
/// prior has a handful of distinct rows, which stay in the first-level cache
/// however many states there are.
#[derive(Clone, Debug, PartialEq)]
pub struct ExplorationPrior {
    n_actions: usize,
    /// The row of each state.
    row_of: Vec<u32>,
    /// alpha of each distinct row.
    alpha: Vec<f64>,
    cumulative_theta: Vec<f64>,
}

impl ExplorationPrior {
    /// The uniform prior: standard epsilon-greedy Q-learning.
    pub fn uniform(n_states: usize, n_actions: usize) -> Self {
        let mut prior = Self::empty(n_states, n_actions);
        prior.push_row(&vec![1.0; n_actions]);
        prior.row_of.resize(n_states, 0);
        prior
    }

    /// Compiles the counts `counts_at(state, counts)` writes (alpha,
    /// pseudocount included, one per action) for every state; `counts` is
    /// one buffer reused for every state.
    pub fn from_counts(
        n_states: usize,
        n_actions: usize,
        mut counts_at: impl FnMut(StateId, &mut [f64]),
    ) -> Self {
        let mut prior = Self::empty(n_states, n_actions);
        let mut rows: HashMap<Vec<u64>, u32> = HashMap::new();
        let mut counts = vec![0.0; n_actions];
        let mut bits = Vec::with_capacity(n_actions);
        for state in 0..n_states {
            counts_at(state as StateId, &mut counts);
            bits.clear();
            bits.extend(counts.iter().map(|c| c.to_bits()));
            let row = match rows.get(bits.as_slice()) {
                Some(&row) => row,
                None => {
                    let row = prior.push_row(&counts);
                    rows.insert(bits.clone(), row);
                    row
                }
            };
            prior.row_of.push(row);
        }
        prior
    }

    fn empty(n_states: usize, n_actions: usize) -> Self {
        ExplorationPrior {
            n_actions,
            row_of: Vec::with_capacity(n_states),
            alpha: Vec::new(),
            cumulative_theta: Vec::new(),
        }
    }

    /// Adds a distinct row of counts; its index.
    fn push_row(&mut self, counts: &[f64]) -> u32 {
        let row = (self.alpha.len() / self.n_actions) as u32;
        let mut cumulative = 0.0;
        for p in mean(counts) {
            cumulative += p;
            self.cumulative_theta.push(cumulative);
        }
        self.alpha.extend_from_slice(counts);
        row
    }

    /// alpha of each distinct row, whichever states share it.
    pub(super) fn distinct_counts(&self) -> impl Iterator<Item = &[f64]> {
        self.alpha.chunks(self.n_actions)
    }

    pub fn n_states(&self) -> usize {
        self.row_of.len()
    }

    pub fn n_actions(&self) -> usize {
        self.n_actions
    }

    #[inline]
    fn start(&self, state: StateId) -> usize {
        self.start_in(Dynamic(self.n_actions), state)
    }

    #[inline(always)]
    fn start_in<W: Width>(&self, width: W, state: StateId) -> usize {
        debug_assert_eq!(width.get(), self.n_actions);
        self.row_of[state as usize] as usize * width.get()
    }

    /// alpha at `state`.
    pub fn counts(&self, state: StateId) -> &[f64] {
        let start = self.start(state);
        &self.alpha[start..start + self.n_actions]
    }

    /// theta(a) at `state`: the prior mean.
    pub fn theta(&self, state: StateId, action: usize) -> f64 {
        let row = self.cumulative_row(state);
        row[action] - if action == 0 { 0.0 } else { row[action - 1] }
    }

    /// theta at `state`, action by action.
    #[inline]
    pub fn thetas(&self, state: StateId) -> impl Iterator<Item = f64> + '_ {
        let row = self.cumulative_row(state);
        (0..row.len()).map(move |a| row[a] - if a == 0 { 0.0 } else { row[a - 1] })
    }

    #[inline]
    fn cumulative_row(&self, state: StateId) -> &[f64] {
        let start = self.start(state);
        &self.cumulative_theta[start..start + self.n_actions]
    }

    /// a ~ Cat(theta_state). Drawing theta ~ Dir(alpha) first gives the same
    /// marginal distribution (see the prior tests), so this is the fast path.
    /// `width` is the action count, [`Dynamic`] unless the caller's step is
    /// compiled for one.
    #[inline(always)]
    pub fn sample_from_mean<W: Width, R: Rng>(
        &self,
        width: W,
        state: StateId,
        rng: &mut R,
    ) -> usize {
        self.action_at_in(width, state, rng.random())
    }

    /// The action whose share of theta_state holds `u` in [0, 1).
    #[inline]
    pub fn action_at(&self, state: StateId, u: f64) -> usize {
        self.action_at_in(Dynamic(self.n_actions), state, u)
    }

    /// [`Self::action_at`] with the prior's width given as `width`.
    #[inline(always)]
    pub(super) fn action_at_in<W: Width>(&self, width: W, state: StateId, u: f64) -> usize {
        // The first action whose cumulative theta exceeds u, counted without
        // branches: the row never decreases. The last entry may round below
        // 1; anything past it is the last action. Both sides are
        // non-negative, whose bits order as their values do: compared as
        // integers the count takes two instructions an action, compared as
        // floats it vectorises into a longer reduction.
        debug_assert!(u.is_sign_positive());
        let start = self.start_in(width, state);
        let below = self.cumulative_theta[start..start + width.get()]
            .iter()
            .map(|&c| usize::from(c.to_bits() <= u.to_bits()))
            .sum::<usize>();
        below.min(width.get() - 1)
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
