//! The runner's round, every poll interval on a thread of the pool until
//! the runner stops and its last run has ended: end the runs whose lease
//! expired (their replica died or lost the database), renew this
//! process's leases and learn which of its runs were cancelled elsewhere,
//! claim queued runs while the pool has room, and report the queue.

use std::sync::PoisonError;
use std::sync::atomic::Ordering;

use super::Runner;
use super::live::lock;
use crate::service::metrics;

impl Runner {
    /// Runs rounds until stopped with nothing left executing.
    pub(super) fn rounds(&self) {
        let inner = &self.inner;
        loop {
            self.round();
            let local = lock(&inner.local);
            let (local, _) = inner
                .wake
                .wait_timeout_while(local, inner.limits.poll, |local| {
                    !(local.stopping && local.live.is_empty())
                })
                .unwrap_or_else(PoisonError::into_inner);
            if local.stopping && local.live.is_empty() {
                return;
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
