//! The blocking threads runs execute on, and the runner's rounds, counted
//! so that shutdown can wait for the last one.

use std::future::Future;
use std::sync::Arc;

use tokio::runtime::Handle;
use tokio::sync::watch;

#[derive(Clone)]
pub(super) struct Pool {
    handle: Handle,
    /// Threads executing work.
    active: Arc<watch::Sender<usize>>,
}

impl Pool {
    /// A pool on the current tokio runtime.
    pub(super) fn current() -> Self {
        Pool {
            handle: Handle::current(),
            active: Arc::new(watch::Sender::new(0)),
        }
    }

    /// Runs `work` on a blocking thread. The thread counts as active until
    /// `work` has returned and dropped what it holds (the stores, say).
    pub(super) fn spawn(&self, work: impl FnOnce() + Send + 'static) {
        self.active.send_modify(|n| *n += 1);
        let active = self.active.clone();
        self.handle.spawn_blocking(move || {
            work();
            active.send_modify(|n| *n -= 1);
        });
    }

    /// Runs `task` on the runtime (not counted: it must end by itself when
    /// the runner stops).
    pub(super) fn spawn_task(&self, task: impl Future<Output = ()> + Send + 'static) {
        self.handle.spawn(task);
    }

    /// Runs `task` on the runtime, counted as active until it ends.
    pub(super) fn spawn_counted(&self, task: impl Future<Output = ()> + Send + 'static) {
        self.active.send_modify(|n| *n += 1);
        let active = self.active.clone();
        self.handle.spawn(async move {
            task.await;
            active.send_modify(|n| *n -= 1);
        });
    }

    /// Resolves when no thread (or counted task) is active.
    pub(super) async fn idle(&self) {
        // The sender lives in `self`, so waiting cannot fail.
        let _ = self.active.subscribe().wait_for(|&n| n == 0).await;
    }
}
