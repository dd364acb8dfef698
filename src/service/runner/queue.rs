//! The queue of runs in memory: runs waiting, first to start first, the
//! runs live (queued or running), how many run, and the run of each request
//! id. Every claim of a place in the pool goes through here; the caller
//! holds the queue's mutex and records each change in the run store.

use std::collections::{HashMap, VecDeque};
use std::sync::Arc;

use super::live::LiveRun;
use crate::service::metrics;
use crate::service::model::RunRecord;

#[derive(Default)]
pub(super) struct Queue {
    /// Queued and running runs.
    live: HashMap<String, Arc<LiveRun>>,
    waiting: VecDeque<Arc<LiveRun>>,
    running: usize,
    /// Run id by request id, for every run with one.
    by_request: HashMap<String, String>,
    stopping: bool,
}

impl Queue {
    /// The queue after a restart: nothing live, the request ids of `records`
    /// remembered.
    pub(super) fn recovered(records: &[RunRecord]) -> Self {
        let by_request = records
            .iter()
            .filter(|record| !record.request_id.is_empty())
            .map(|record| (record.request_id.clone(), record.id.clone()))
            .collect();
        Queue {
            by_request,
            ..Queue::default()
        }
    }

    pub(super) fn stopping(&self) -> bool {
        self.stopping
    }

    pub(super) fn live(&self, id: &str) -> Option<Arc<LiveRun>> {
        self.live.get(id).cloned()
    }

    pub(super) fn live_records(&self) -> Vec<RunRecord> {
        self.live.values().map(|run| run.record()).collect()
    }

    /// The id of the run started for `request_id`.
    pub(super) fn run_of_request(&self, request_id: &str) -> Option<&str> {
        self.by_request.get(request_id).map(String::as_str)
    }

    /// The place a run queued now would take (1: next to start).
    pub(super) fn next_position(&self) -> u32 {
        self.waiting.len() as u32 + 1
    }

    /// Adds a run; true when it claimed a place in the pool at once (the
    /// caller launches it), false when it waits.
    pub(super) fn add(&mut self, run: Arc<LiveRun>, max_running: usize) -> bool {
        let record = run.record();
        if !record.request_id.is_empty() {
            self.by_request.insert(record.request_id, record.id.clone());
        }
        self.live.insert(record.id, run.clone());
        if self.running < max_running {
            self.running += 1;
            true
        } else {
            self.waiting.push_back(run);
            false
        }
    }

    /// Takes a waiting run out of the queue; false if it was not waiting.
    pub(super) fn withdraw(&mut self, run: &Arc<LiveRun>) -> bool {
        let Some(place) = self.waiting.iter().position(|r| Arc::ptr_eq(r, run)) else {
            return false;
        };
        self.waiting.remove(place);
        self.live.remove(&run.id());
        true
    }

    /// Frees the place of a run that ended; returns the next run, which
    /// claimed the place (the caller launches it), unless stopping.
    pub(super) fn finish(&mut self, id: &str) -> Option<Arc<LiveRun>> {
        self.live.remove(id);
        self.running -= 1;
        if self.stopping {
            return None;
        }
        let next = self.waiting.pop_front()?;
        self.running += 1;
        Some(next)
    }

    /// Stops admitting and claiming: returns the waiting runs (no longer
    /// live) and the running ones.
    pub(super) fn stop(&mut self) -> (Vec<Arc<LiveRun>>, Vec<Arc<LiveRun>>) {
        self.stopping = true;
        let waiting: Vec<_> = std::mem::take(&mut self.waiting).into();
        for run in &waiting {
            self.live.remove(&run.id());
        }
        (waiting, self.live.values().cloned().collect())
    }

    /// Tells every waiting run its new place, and the metrics the pool's size.
    pub(super) fn publish(&self) {
        for (place, run) in self.waiting.iter().enumerate() {
            // Positions are not persisted.
            run.update(|record| {
                record.queue_position = place as u32 + 1;
            });
        }
        metrics::runs_queued(self.waiting.len());
        metrics::runs_running(self.running);
    }
}
