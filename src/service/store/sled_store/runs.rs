//! [`RunStore`] on sled: records under tag `R` (JSON), the queue in memory.
//! Only one process opens a store (sled locks its files), so the queue and
//! every lease belong to it: a run left unfinished when the store opens was
//! left by a stopped server and is recorded interrupted then, and leases
//! never expire while the process lives.

use std::collections::{HashMap, VecDeque};
use std::time::Duration;

use super::codec::{self, RUN};
use super::durable::DurableDb;
use super::{SledStore, lock};
use crate::service::model::{RunRecord, RunState};
use crate::service::store::{Claimed, Enqueued, Renewal, RunInputs, RunStore, StoreError};

/// The queue of the process that opened the store.
#[derive(Default)]
pub(super) struct Queue {
    /// Queued runs, next to start first.
    waiting: VecDeque<(String, RunInputs)>,
    /// Claimed runs not yet ended, and whether cancelling was asked.
    running: HashMap<String, bool>,
    /// Run id by request id, for every run with one.
    by_request: HashMap<String, String>,
}

impl Queue {
    /// Records every run the last process left unfinished as interrupted,
    /// and remembers every run's request id.
    pub(super) fn recover(db: &DurableDb) -> Result<Queue, StoreError> {
        let mut queue = Queue::default();
        let mut batch = sled::Batch::default();
        for item in db.scan_prefix([RUN]).values() {
            let mut record = codec::decode_run(&item?)?;
            if !record.request_id.is_empty() {
                queue
                    .by_request
                    .insert(record.request_id.clone(), record.id.clone());
            }
            if !record.state.is_final() {
                end(&mut record, RunState::Interrupted);
                batch.insert(codec::run_key(&record.id), codec::encode_run(&record)?);
                tracing::warn!(id = record.id, "run interrupted by a server stop");
            }
        }
        db.apply_batch(batch)?;
        db.flush()?;
        Ok(queue)
    }

    fn position(&self, id: &str) -> Option<usize> {
        self.waiting.iter().position(|(waiting, _)| waiting == id)
    }
}

/// Ends a run that will not run (any more) in `state`.
fn end(record: &mut RunRecord, state: RunState) {
    record.state = state;
    record.queue_position = 0;
    record.finished_ms = Some(codec::now_ms());
}

impl SledStore {
    fn put_run(&self, record: &RunRecord) -> Result<(), StoreError> {
        self.db
            .insert(codec::run_key(&record.id), codec::encode_run(record)?)?;
        self.db.flush()?;
        Ok(())
    }

    fn read_run(&self, id: &str) -> Result<RunRecord, StoreError> {
        let bytes = self
            .db
            .get(codec::run_key(id))?
            .ok_or_else(|| StoreError::RunNotFound(id.to_owned()))?;
        codec::decode_run(&bytes)
    }
}

impl RunStore for SledStore {
    fn enqueue(&self, record: &RunRecord, inputs: &RunInputs) -> Result<Enqueued, StoreError> {
        let _writing = self.writing();
        let mut queue = lock(&self.runs);
        if let Some(id) = queue.by_request.get(&record.request_id) {
            let mut earlier = self.read_run(id)?;
            earlier.queue_position = queue.position(id).map_or(0, |p| p as u32 + 1);
            return Ok(Enqueued::Existing(Box::new(earlier)));
        }
        self.put_run(record)?;
        if !record.request_id.is_empty() {
            queue
                .by_request
                .insert(record.request_id.clone(), record.id.clone());
        }
        queue.waiting.push_back((record.id.clone(), inputs.clone()));
        Ok(Enqueued::New)
    }

    fn claim(&self, _: &str, limit: usize, _: Duration) -> Result<Vec<Claimed>, StoreError> {
        let _writing = self.writing();
        let mut queue = lock(&self.runs);
        let mut claimed = Vec::new();
        while claimed.len() < limit {
            let Some((id, inputs)) = queue.waiting.pop_front() else {
                break;
            };
            let mut record = self.read_run(&id)?;
            record.state = RunState::Running;
            record.queue_position = 0;
            record.started_ms = Some(codec::now_ms());
            self.put_run(&record)?;
            queue.running.insert(id, false);
            claimed.push(Claimed { record, inputs });
        }
        Ok(claimed)
    }

    fn renew(&self, _: &str, ids: &[String], _: Duration) -> Result<Renewal, StoreError> {
        let queue = lock(&self.runs);
        let mut renewal = Renewal::default();
        for id in ids {
            match queue.running.get(id) {
                Some(true) => renewal.cancelled.push(id.clone()),
                Some(false) => {}
                None => renewal.lost.push(id.clone()),
            }
        }
        Ok(renewal)
    }

    fn update_run(&self, _: &str, record: &RunRecord) -> Result<bool, StoreError> {
        let _writing = self.writing();
        let mut queue = lock(&self.runs);
        if !queue.running.contains_key(&record.id) {
            return Ok(false);
        }
        self.put_run(record)?;
        if record.state.is_final() {
            queue.running.remove(&record.id);
        }
        Ok(true)
    }

    fn cancel_run(&self, id: &str) -> Result<RunRecord, StoreError> {
        let _writing = self.writing();
        let mut queue = lock(&self.runs);
        let mut record = self.read_run(id)?;
        if let Some(place) = queue.position(id) {
            queue.waiting.remove(place);
            end(&mut record, RunState::Cancelled);
            self.put_run(&record)?;
        } else if let Some(cancel) = queue.running.get_mut(id) {
            *cancel = true;
        }
        Ok(record)
    }

    fn expire_leases(&self) -> Result<Vec<RunRecord>, StoreError> {
        Ok(Vec::new())
    }

    fn abandon_queued(&self) -> Result<Vec<RunRecord>, StoreError> {
        let _writing = self.writing();
        let mut queue = lock(&self.runs);
        let mut abandoned = Vec::new();
        while let Some((id, _)) = queue.waiting.pop_front() {
            let mut record = self.read_run(&id)?;
            end(&mut record, RunState::Interrupted);
            self.put_run(&record)?;
            abandoned.push(record);
        }
        Ok(abandoned)
    }

    fn get_run(&self, id: &str) -> Result<RunRecord, StoreError> {
        let queue = lock(&self.runs);
        let mut record = self.read_run(id)?;
        record.queue_position = queue.position(id).map_or(0, |p| p as u32 + 1);
        Ok(record)
    }

    fn list_runs(&self) -> Result<Vec<RunRecord>, StoreError> {
        let queue = lock(&self.runs);
        let places: HashMap<&str, u32> = queue
            .waiting
            .iter()
            .enumerate()
            .map(|(place, (id, _))| (id.as_str(), place as u32 + 1))
            .collect();
        // Keys sort by id, and ids by creation.
        self.db
            .scan_prefix([RUN])
            .values()
            .map(|bytes| {
                let mut record = codec::decode_run(&bytes?)?;
                record.queue_position = places.get(record.id.as_str()).copied().unwrap_or(0);
                Ok(record)
            })
            .collect()
    }

    fn queued(&self) -> Result<usize, StoreError> {
        Ok(lock(&self.runs).waiting.len())
    }
}
