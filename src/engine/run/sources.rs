//! Where a learner's exploration prior comes from, compiled for one task.

use crate::engine::domain::{FactoryTask, HandPrior, KeyScheme, hand_prior_counts};
use crate::engine::learner::ExplorationPrior;
use crate::engine::prior::{Key, PriorTable};

/// A prior to explore with, before it is compiled for a task.
#[derive(Clone, Copy, Debug)]
pub enum PriorSource<'a> {
    /// Standard epsilon-greedy Q-learning.
    Uniform,
    /// A learned prior, read at each state's key under `scheme`.
    Learned {
        table: &'a PriorTable,
        scheme: KeyScheme,
    },
    /// A learned prior read at each state's key, and where no policy has
    /// seen that key at its pooled key ([`KeyScheme::pooled_key`], the
    /// table's evidence summed over the keys it pools): guarded
    /// exploration's backoff.
    Pooled {
        table: &'a PriorTable,
        scheme: KeyScheme,
    },
    /// The expert or incorrect prior of Figure 2: `weight` policies' worth of
    /// counts on the chosen actions, on top of `pseudocount`.
    Hand {
        kind: HandPrior,
        weight: f64,
        pseudocount: f64,
    },
}

impl PriorSource<'_> {
    /// A dense table over every state of `task`.
    pub fn compile(&self, task: &FactoryTask) -> ExplorationPrior {
        let mdp = task.mdp();
        match *self {
            PriorSource::Uniform => ExplorationPrior::uniform(mdp.n_states(), mdp.n_actions()),
            PriorSource::Learned { table, scheme } => {
                let mut key = Key(Vec::new());
                ExplorationPrior::from_counts(mdp.n_states(), mdp.n_actions(), |state, counts| {
                    task.write_key(state, scheme, &mut key);
                    table.counts_into(&key, counts);
                })
            }
            PriorSource::Pooled { table, scheme } => {
                let pooled = table.pooled(|key| scheme.pooled_key(key));
                let mut key = Key(Vec::new());
                ExplorationPrior::from_counts(mdp.n_states(), mdp.n_actions(), |state, counts| {
                    task.write_key(state, scheme, &mut key);
                    match scheme.pooled_key(&key) {
                        Some(coarse) if !table.observed(&key) => {
                            pooled.counts_into(&coarse, counts);
                        }
                        _ => table.counts_into(&key, counts),
                    }
                })
            }
            PriorSource::Hand {
                kind,
                weight,
                pseudocount,
            } => {
                let mut key = Key(Vec::new());
                ExplorationPrior::from_counts(mdp.n_states(), mdp.n_actions(), |state, counts| {
                    task.write_key(state, KeyScheme::State, &mut key);
                    counts.copy_from_slice(&hand_prior_counts(
                        task.layout(),
                        kind,
                        &key,
                        weight,
                        pseudocount,
                    ));
                })
            }
        }
    }
}
