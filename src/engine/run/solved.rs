//! Exact solutions of the tasks runs learn, shared between runs.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, PoisonError};

use crate::engine::domain::{FactoryTask, Layout, SolvedTask};

/// Solutions by task components and the discount factor's bits.
type ByTask = HashMap<(Vec<u8>, u64), Arc<SolvedTask>>;

/// Solutions of fixed-factory tasks, each solved once per discount factor:
/// the fixed factory has only 511 tasks, and the lifelong figures draw the
/// same ones again and again. Tasks on other layouts are solved every time.
#[derive(Debug, Default)]
pub struct SolvedTasks {
    fixed: Mutex<ByTask>,
}

impl SolvedTasks {
    pub fn new() -> Self {
        Self::default()
    }

    /// `task` solved for discount `gamma`.
    pub fn solve(&self, task: &FactoryTask, gamma: f64) -> Arc<SolvedTask> {
        if !std::ptr::eq(task.layout(), &*Layout::fixed()) {
            return Arc::new(task.solve(gamma));
        }
        let key = (task.task().components().to_vec(), gamma.to_bits());
        if let Some(solved) = self.lock().get(&key) {
            return solved.clone();
        }
        // Solved outside the lock: two threads may both solve a task, to
        // the same result.
        let solved = Arc::new(task.solve(gamma));
        self.lock().entry(key).or_insert(solved).clone()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, ByTask> {
        // The map is valid whatever a panicking thread was doing.
        self.fixed.lock().unwrap_or_else(PoisonError::into_inner)
    }
}
