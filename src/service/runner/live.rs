//! A queued or running run as the runner holds it: its record (the one
//! copy every change goes through, under its mutex, so that one run's
//! writes reach the store in order), what it was admitted with, its stop
//! flags and the channel its watchers follow.

use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Mutex, MutexGuard, PoisonError};
use std::time::{SystemTime, UNIX_EPOCH};

use tokio::sync::watch;

use super::admission::Admission;
use crate::engine::prior::PriorTable;
use crate::service::model::{DomainSpec, RunProgress, RunRecord, RunState};
use crate::service::store::{RunStore, StoreError};

pub(super) struct LiveRun {
    record: Mutex<RunRecord>,
    /// The stored prior, read when the run was started.
    pub(super) snapshot: Option<PriorTable>,
    /// The definition of the domain it contributes to, read then too.
    pub(super) contribute_to: Option<DomainSpec>,
    pub(super) cancel: AtomicBool,
    pub(super) interrupt: AtomicBool,
    events: watch::Sender<RunProgress>,
}

pub(super) fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(PoisonError::into_inner)
}

/// A run id that sorts in creation order (milliseconds, then a counter for
/// runs created in the same one), unique across restarts.
pub(super) fn run_id(created_ms: u64) -> String {
    static NEXT: AtomicU32 = AtomicU32::new(0);
    format!(
        "{created_ms:012x}{:08x}",
        NEXT.fetch_add(1, Ordering::Relaxed)
    )
}

pub(super) fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

impl LiveRun {
    pub(super) fn new(record: RunRecord, admission: Admission) -> Self {
        LiveRun {
            events: watch::Sender::new(record.progress(now_ms())),
            record: Mutex::new(record),
            snapshot: admission.snapshot,
            contribute_to: admission.contribute_to,
            cancel: AtomicBool::new(false),
            interrupt: AtomicBool::new(false),
        }
    }

    pub(super) fn id(&self) -> String {
        lock(&self.record).id.clone()
    }

    pub(super) fn record(&self) -> RunRecord {
        lock(&self.record).clone()
    }

    pub(super) fn subscribe(&self) -> watch::Receiver<RunProgress> {
        self.events.subscribe()
    }

    /// Whether the run was asked to stop (cancelled or interrupted).
    pub(super) fn stop_asked(&self) -> bool {
        self.cancel.load(Ordering::Relaxed) || self.interrupt.load(Ordering::Relaxed)
    }

    /// Applies `change` without telling watchers (between two publications).
    pub(super) fn quietly(&self, change: impl FnOnce(&mut RunRecord)) {
        change(&mut lock(&self.record));
    }

    /// Applies `change` and publishes the progress.
    pub(super) fn update(&self, change: impl FnOnce(&mut RunRecord)) {
        drop(self.apply(change));
    }

    /// Updates, then writes the record under the same lock.
    pub(super) fn persist(
        &self,
        store: &dyn RunStore,
        change: impl FnOnce(&mut RunRecord),
    ) -> Result<(), StoreError> {
        store.put_run(&self.apply(change))
    }

    fn apply(&self, change: impl FnOnce(&mut RunRecord)) -> MutexGuard<'_, RunRecord> {
        let mut record = lock(&self.record);
        change(&mut record);
        self.events.send_replace(record.progress(now_ms()));
        record
    }

    /// Ends a run that never started.
    pub(super) fn end_unstarted(
        &self,
        store: &dyn RunStore,
        state: RunState,
    ) -> Result<(), StoreError> {
        self.persist(store, |record| {
            record.state = state;
            record.queue_position = 0;
            record.finished_ms = Some(now_ms());
        })
    }
}
