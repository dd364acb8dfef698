//! An in-memory prior over keys: what a learner reads, and the batch form
//! of eqs. (3)-(4).

use std::borrow::Cow;

use foldhash::{HashMap, HashMapExt};

use crate::engine::heap;

use super::{
    Key, PriorError, Pseudocount, apply_update, mean, normalise_best_actions, validate_weight,
};

/// Dirichlet counts per key: alpha_s(a) = alpha0(a) + sum of policy weights
/// for which a was tied-best at s. Hashed with foldhash: keys are short
/// integer tuples, and compiling a prior looks up every state of a task.
#[derive(Clone, Debug, PartialEq)]
pub struct PriorTable {
    n_actions: usize,
    pseudocount: Vec<f64>,
    evidence: HashMap<Key, Vec<f64>>,
    policies: u64,
}

impl PriorTable {
    pub fn new(n_actions: usize, pseudocount: &Pseudocount) -> Result<Self, PriorError> {
        pseudocount.validate(n_actions)?;
        Ok(PriorTable {
            n_actions,
            pseudocount: pseudocount.to_vec(n_actions),
            evidence: HashMap::new(),
            policies: 0,
        })
    }

    /// Builds a table from stored evidence (counts without the pseudocount).
    pub fn from_evidence(
        n_actions: usize,
        pseudocount: &Pseudocount,
        evidence: impl IntoIterator<Item = (Key, Vec<f64>)>,
        policies: u64,
    ) -> Result<Self, PriorError> {
        let mut table = PriorTable::new(n_actions, pseudocount)?;
        table.evidence = evidence.into_iter().collect();
        table.policies = policies;
        Ok(table)
    }

    /// The batch form, eqs. (3)-(4): every policy's tied-best actions, weighted.
    pub fn from_policies<'a>(
        n_actions: usize,
        pseudocount: &Pseudocount,
        policies: impl IntoIterator<Item = (f64, &'a [(Key, Vec<usize>)])>,
    ) -> Result<Self, PriorError> {
        let mut table = PriorTable::new(n_actions, pseudocount)?;
        for (weight, entries) in policies {
            table.add_policy(entries, weight)?;
        }
        Ok(table)
    }

    pub fn n_actions(&self) -> usize {
        self.n_actions
    }

    pub fn policy_count(&self) -> u64 {
        self.policies
    }

    pub fn key_count(&self) -> usize {
        self.evidence.len()
    }

    /// The least [`heap_bytes`](Self::heap_bytes) of a table of `keys`
    /// keys (of one value each) and `n_actions` actions: known before the
    /// table is built, from its domain's key count.
    pub fn least_heap_bytes(keys: usize, n_actions: usize) -> usize {
        let entry = size_of::<(Key, Vec<f64>)>() + 1;
        let key = super::values_bytes(1);
        let counts = n_actions * size_of::<f64>() + heap::ALLOCATION_OVERHEAD;
        keys * (entry + key + counts)
    }

    /// What the table holds on the heap, estimated (walks every key).
    pub fn heap_bytes(&self) -> usize {
        let entries: usize = self
            .evidence
            .iter()
            .map(|(key, counts)| {
                key.heap_bytes() + heap::vec_bytes(counts) + heap::ALLOCATION_OVERHEAD
            })
            .sum();
        heap::map_bytes(&self.evidence) + entries + heap::vec_bytes(&self.pseudocount)
    }

    pub fn pseudocount(&self) -> &[f64] {
        &self.pseudocount
    }

    /// Eq. (5) for one entry: adds `weight` to each tied-best action at `key`.
    pub fn update(&mut self, key: &Key, best: &[usize], weight: f64) -> Result<(), PriorError> {
        let weight = validate_weight(weight)?;
        let best = normalise_best_actions(best.to_vec(), self.n_actions)?;
        self.apply(key, &best, weight);
        Ok(())
    }

    /// Eq. (5) for a whole policy, applied wholly or not at all. Entries that
    /// share a key (an observation pooling states) each count.
    pub fn add_policy(
        &mut self,
        entries: &[(Key, Vec<usize>)],
        weight: f64,
    ) -> Result<(), PriorError> {
        let weight = validate_weight(weight)?;
        let checked = entries
            .iter()
            .map(|(key, best)| Ok((key, self.normalised(best)?)))
            .collect::<Result<Vec<_>, PriorError>>()?;
        for (key, best) in checked {
            self.apply(key, &best, weight);
        }
        self.policies += 1;
        Ok(())
    }

    /// `best` sorted and deduplicated, copied only when it is not already
    /// (solved policies list their actions ascending).
    fn normalised<'b>(&self, best: &'b [usize]) -> Result<Cow<'b, [usize]>, PriorError> {
        let ascending = best.windows(2).all(|pair| pair[0] < pair[1]);
        match best.last() {
            Some(&last) if ascending && last < self.n_actions => Ok(Cow::Borrowed(best)),
            _ => normalise_best_actions(best.to_vec(), self.n_actions).map(Cow::Owned),
        }
    }

    fn apply(&mut self, key: &Key, best: &[usize], weight: f64) {
        // Clones the key only when it is new.
        match self.evidence.get_mut(key) {
            Some(counts) => apply_update(counts, best, weight),
            None => {
                let mut counts = vec![0.0; self.n_actions];
                apply_update(&mut counts, best, weight);
                self.evidence.insert(key.clone(), counts);
            }
        }
    }

    /// Whether any policy has counted at this key.
    pub fn observed(&self, key: &Key) -> bool {
        self.evidence.contains_key(key)
    }

    /// alpha at `key`, pseudocount included; the hyperprior when unseen.
    pub fn counts(&self, key: &Key) -> Vec<f64> {
        let mut counts = vec![0.0; self.n_actions];
        self.counts_into(key, &mut counts);
        counts
    }

    /// [`PriorTable::counts`] written into `counts` (one per action), with
    /// no allocation.
    pub fn counts_into(&self, key: &Key, counts: &mut [f64]) {
        match self.evidence.get(key) {
            Some(evidence) => {
                for ((c, e), p) in counts.iter_mut().zip(evidence).zip(&self.pseudocount) {
                    *c = e + p;
                }
            }
            None => counts.copy_from_slice(&self.pseudocount),
        }
    }

    /// The prior mean theta at `key`.
    pub fn probabilities(&self, key: &Key) -> Vec<f64> {
        mean(&self.counts(key))
    }

    /// The evidence of every key summed under `coarse(key)` (keys it maps
    /// to None are left out), over the same pseudocount and policies. The
    /// sums do not depend on the table's hash order: whole counts add up
    /// exactly in any order, and other values are added in sorted order.
    pub fn pooled(&self, coarse: impl Fn(&Key) -> Option<Key>) -> PriorTable {
        let mut groups: HashMap<Key, Vec<&[f64]>> = HashMap::new();
        for (key, counts) in &self.evidence {
            if let Some(pooled) = coarse(key) {
                groups.entry(pooled).or_default().push(counts);
            }
        }
        let mut column = Vec::new();
        let evidence = groups
            .into_iter()
            .map(|(key, members)| {
                let sums = (0..self.n_actions)
                    .map(|a| {
                        column.clear();
                        column.extend(members.iter().map(|counts| counts[a]));
                        order_free_sum(&mut column)
                    })
                    .collect();
                (key, sums)
            })
            .collect();
        PriorTable {
            n_actions: self.n_actions,
            pseudocount: self.pseudocount.clone(),
            evidence,
            policies: self.policies,
        }
    }

    /// The keys that hold evidence, with their evidence (no pseudocount).
    pub fn evidence(&self) -> impl Iterator<Item = (&Key, &[f64])> {
        self.evidence.iter().map(|(k, v)| (k, v.as_slice()))
    }
}

/// Below this every sum of whole numbers is exact in f64.
const EXACT_WHOLE: f64 = 9_007_199_254_740_992.0;

/// The sum of `values`, the same in whatever order they come.
fn order_free_sum(values: &mut [f64]) -> f64 {
    let whole = values.iter().all(|v| v.fract() == 0.0);
    if !(whole && values.iter().sum::<f64>() < EXACT_WHOLE) {
        values.sort_unstable_by(f64::total_cmp);
    }
    values.iter().sum()
}
