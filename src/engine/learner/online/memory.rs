//! What a session learner holds on the heap, now or after a request: what
//! the service's memory budget counts.

use super::{Observation, OnlineQsap};
use crate::engine::heap;

impl OnlineQsap {
    /// What the learner holds on the heap, its prior snapshot included,
    /// estimated from the capacities: what a memory budget counts.
    pub fn heap_bytes(&self) -> usize {
        self.heap_bytes_growing(0, 0)
    }

    /// At least what [`heap_bytes`](Self::heap_bytes) will be once `steps`
    /// (one step or a batch) are taken, were each of them a new state: so
    /// that a budget can refuse them before anything changes.
    pub fn heap_bytes_after<'a>(&self, steps: impl IntoIterator<Item = &'a Observation>) -> usize {
        let (count, key_bytes) = steps.into_iter().fold((0, 0), |(count, bytes), step| {
            let observation = step.observation.as_ref().unwrap_or(&step.state);
            let copies = step.state.copy_heap_bytes() + observation.copy_heap_bytes();
            (count + 1, bytes + copies)
        });
        self.heap_bytes_growing(count, key_bytes)
    }

    /// The heap once `count` new states whose keys hold `key_bytes` join.
    fn heap_bytes_growing(&self, count: usize, key_bytes: usize) -> usize {
        let n = self.n_actions();
        let rows = self.q.heap_bytes_after(count)
            + heap::vec_bytes_after(&self.alpha, n, count)
            + heap::vec_bytes_after(&self.visits, 1, count);
        let scratch = heap::vec_bytes_refilled(&self.known, count) + heap::vec_bytes(&self.theta);
        self.prior_bytes
            + heap::map_bytes_after(&self.states, count)
            + heap::vec_bytes_after(&self.observations, 1, count)
            + self.key_bytes
            + key_bytes
            + rows
            + heap::vec_bytes(&self.environments)
            + scratch
    }
}
