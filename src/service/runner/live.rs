//! A run this process executes, as the runner holds it: its record (the
//! one copy every change goes through, under its mutex, so that one run's
//! writes reach the store in order), what it was admitted with, its stop
//! flags and the channel its watchers follow.

use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Mutex, MutexGuard, PoisonError};
use std::time::{SystemTime, UNIX_EPOCH};

use tokio::sync::watch;

use crate::service::model::{RunProgress, RunRecord};
use crate::service::store::{RunInputs, RunStore, StoreError};

pub(super) struct LiveRun {
    record: Mutex<RunRecord>,
    /// The stored prior and contributed domain, read when it was started.
    pub(super) inputs: RunInputs,
    pub(super) cancel: AtomicBool,
    /// Set for shutdown, and when this process no longer holds the run.
    pub(super) interrupt: AtomicBool,
    events: watch::Sender<RunProgress>,
}

pub(super) fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(PoisonError::into_inner)
}

/// A run id that sorts in creation order (milliseconds, then a counter for
/// runs this process created in the same one), unique across restarts and
/// replicas (the creating replica's `tag` ends it).
pub(super) fn run_id(created_ms: u64, tag: &str) -> String {
    static NEXT: AtomicU32 = AtomicU32::new(0);
    format!(
        "{created_ms:012x}{:08x}{tag}",
        NEXT.fetch_add(1, Ordering::Relaxed)
    )
}

pub(super) fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// Whether a watcher would see a difference (the rate aside, which moves
/// with the clock).
pub(super) fn differs(a: &RunProgress, b: &RunProgress) -> bool {
    a != &RunProgress {
        steps_per_second: a.steps_per_second,
        ..b.clone()
    }
}

impl LiveRun {
    pub(super) fn new(record: RunRecord, inputs: RunInputs) -> Self {
        LiveRun {
            events: watch::Sender::new(record.progress(now_ms())),
            record: Mutex::new(record),
            inputs,
            cancel: AtomicBool::new(false),
            interrupt: AtomicBool::new(false),
        }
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

    /// Writes the changed record as `holder`, under the record's lock, and
    /// then lets watchers see it. False when the store says `holder` holds
    /// the run no more: then nothing changes here (watchers never see what
    /// the store refused), the run is asked to stop, and nothing more of it
    /// is written. A write that fails still changes the record here: this
    /// process knows how its run went.
    pub(super) fn persist(
        &self,
        store: &dyn RunStore,
        holder: &str,
        change: impl FnOnce(&mut RunRecord),
    ) -> Result<bool, StoreError> {
        let mut record = lock(&self.record);
        let mut changed = record.clone();
        change(&mut changed);
        let held = store.update_run(holder, &changed);
        if let Ok(false) = held {
            self.interrupt.store(true, Ordering::Relaxed);
        } else {
            *record = changed;
            self.events.send_replace(record.progress(now_ms()));
        }
        held
    }

    fn apply(&self, change: impl FnOnce(&mut RunRecord)) -> MutexGuard<'_, RunRecord> {
        let mut record = lock(&self.record);
        change(&mut record);
        self.events.send_replace(record.progress(now_ms()));
        record
    }
}
