//! Watching a run this process does not execute (queued, or running on
//! another replica): a task reads it from the store every poll interval,
//! and at once whenever this process changes a run, and publishes what
//! changed; once this process claims the run, its live channel is
//! forwarded instead. The task ends with the run, when the watcher goes
//! away, or when the runner stops.

use tokio::sync::watch;

use super::Runner;
use super::live::{differs, lock, now_ms};
use crate::service::model::{RunProgress, RunRecord};

impl Runner {
    /// A receiver of `record`'s run's progress, starting from `record`.
    pub(super) fn follow(&self, record: RunRecord) -> watch::Receiver<RunProgress> {
        let (events, receiver) = watch::channel(record.progress(now_ms()));
        self.pool
            .spawn_task(self.clone().follow_store(record.id, events));
        receiver
    }

    async fn follow_store(self, id: String, events: watch::Sender<RunProgress>) {
        let mut changes = self.inner.changes.subscribe();
        loop {
            tokio::select! {
                () = events.closed() => return,
                () = tokio::time::sleep(self.inner.limits.poll) => {}
                _ = changes.changed() => {}
            }
            if lock(&self.inner.local).stopping {
                return;
            }
            if let Some(run) = self.local(&id) {
                return forward(run.subscribe(), events).await;
            }
            let (runner, read) = (self.clone(), id.clone());
            let record = tokio::task::spawn_blocking(move || runner.inner.records.get_run(&read));
            let progress = match record.await {
                Ok(Ok(record)) => record.progress(now_ms()),
                Ok(Err(error)) => {
                    tracing::warn!(id, %error, "cannot read a watched run");
                    continue;
                }
                Err(_) => return,
            };
            let ended = progress.state.is_final();
            events.send_if_modified(|current| {
                let changed = differs(current, &progress);
                *current = progress;
                changed
            });
            if ended {
                return;
            }
        }
    }
}

/// Forwards a live run's progress until it ends or the watcher goes away.
async fn forward(mut live: watch::Receiver<RunProgress>, events: watch::Sender<RunProgress>) {
    loop {
        let progress = live.borrow_and_update().clone();
        let ended = progress.state.is_final();
        events.send_replace(progress);
        if ended {
            return;
        }
        tokio::select! {
            () = events.closed() => return,
            changed = live.changed() => if changed.is_err() { return },
        }
    }
}
