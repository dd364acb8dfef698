//! The runner's round, every poll interval on a task of the pool until
//! the runner stops and its last run has ended: end the runs whose lease
//! expired (their replica died or lost the database), renew this
//! process's leases and learn which of its runs were cancelled elsewhere,
//! claim queued runs while the pool has room, and report the queue.

use std::sync::atomic::Ordering;

use tokio::time::Instant;

use super::Runner;
use super::live::lock;
use crate::service::metrics;

impl Runner {
    /// Runs rounds until stopped with nothing left executing. A task, not
    /// a thread: a runtime dropped without a shutdown drops it too.
    pub(super) async fn rounds(self) {
        let mut changes = self.inner.changes.subscribe();
        let mut next = Instant::now();
        loop {
            {
                let local = lock(&self.inner.local);
                if local.stopping && local.live.is_empty() {
                    return;
                }
            }
            if Instant::now() >= next {
                let runner = self.clone();
                if tokio::task::spawn_blocking(move || runner.round())
                    .await
                    .is_err()
                {
                    return;
                }
                next = Instant::now() + self.inner.limits.poll;
            }
            // Woken early by changes, to see the stop.
            tokio::select! {
                () = tokio::time::sleep_until(next) => {}
                _ = changes.changed() => {}
            }
        }
    }

    fn round(&self) {
        let inner = &self.inner;
        let store = &*inner.records;
        match store.expire_leases() {
            Ok(expired) => {
                for record in &expired {
                    metrics::run_lease_expired();
                    tracing::warn!(
                        id = record.id,
                        "run interrupted: the replica running it stopped renewing its lease"
                    );
                }
                if !expired.is_empty() {
                    self.changed();
                }
            }
            Err(error) => tracing::warn!(%error, "cannot end the runs whose lease expired"),
        }

        let live: Vec<_> = lock(&inner.local).live.values().cloned().collect();
        let ids: Vec<String> = live.iter().map(|run| run.record().id).collect();
        match store.renew(&inner.replica, &ids, inner.limits.lease) {
            Ok(renewal) => {
                for (id, run) in ids.iter().zip(&live) {
                    if renewal.cancelled.contains(id) {
                        run.cancel.store(true, Ordering::Relaxed);
                    }
                    // Ended elsewhere (or just now, here): stop writing.
                    if renewal.lost.contains(id) {
                        run.interrupt.store(true, Ordering::Relaxed);
                    }
                }
            }
            Err(error) => tracing::warn!(%error, "cannot renew the leases of this replica's runs"),
        }

        self.claim();
        match store.queued() {
            Ok(queued) => metrics::runs_queued(queued),
            Err(error) => tracing::warn!(%error, "cannot count the queued runs"),
        }
    }
}
