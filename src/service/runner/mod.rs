//! The service's learning runs: admitted (validated, checked against the
//! domains they name, a stored prior snapshotted), queued FIFO in the
//! [`RunStore`], claimed by a replica with room in its pool of
//! `max_concurrent` blocking threads, executed by
//! [`run::execute`](crate::engine::run::execute) under a lease the replica
//! renews, and published to watchers.
//!
//! One code path for both stores: sled keeps the queue in this process,
//! PostgreSQL in the database, where every replica claims from it. By
//! concern: [`admission`] validates and snapshots, [`live`] is a run this
//! process executes (its record, stop flags and watch channel; every
//! change under its mutex, so one run's writes reach the store in order),
//! [`pool`] the threads, [`execute`] drives a run and writes its record,
//! [`contribution`] is what a run submits, [`rounds`] the periodic round
//! (renew leases, learn of cancellations, claim, end expired leases) and
//! [`follow`] how a run executed elsewhere is watched (by polling the
//! store). Cancellation and shutdown set flags that the run's observer
//! checks after every episode.

mod admission;
mod contribution;
mod execute;
mod follow;
mod live;
mod pool;
mod rounds;

use std::collections::HashMap;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::sync::watch;

use crate::service::config::ServeSettings;
use crate::service::metrics;
use crate::service::model::{RunDefinition, RunProgress, RunRecord, RunState, ValidationError};
use crate::service::store::{Enqueued, PriorStore, RunStore, StoreError};
use live::{LiveRun, lock, now_ms, run_id};
use pool::Pool;

#[derive(Clone, Copy, Debug)]
pub struct RunLimits {
    /// Runs this process executes at once.
    pub max_concurrent: usize,
    /// The largest `RunSpec::step_budget` accepted.
    pub max_steps: u64,
    /// How long a lease on a run lasts unrenewed.
    pub lease: Duration,
    /// The interval of the runner's rounds and of reads of a followed run.
    pub poll: Duration,
}

impl RunLimits {
    pub fn from_settings(settings: &ServeSettings) -> Self {
        RunLimits {
            max_concurrent: settings.max_concurrent_runs.get(),
            max_steps: settings.max_run_steps,
            lease: Duration::from_secs(settings.run_lease_secs),
            poll: Duration::from_millis(settings.run_poll_ms),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RunsError {
    #[error(transparent)]
    Invalid(#[from] ValidationError),
    /// The request is valid but the domain its `field` names does not fit
    /// the run.
    #[error("{field}: {message}")]
    Precondition { field: String, message: String },
    /// A domain the run names is not stored.
    #[error("{field}: domain {name} not found")]
    DomainNotFound { field: &'static str, name: String },
    #[error("request_id {0:?} was used for a run with another spec")]
    RequestConflict(String),
    #[error("the server is shutting down")]
    ShuttingDown,
    #[error(transparent)]
    Store(#[from] StoreError),
}

/// How a watcher follows a run.
pub enum Watch {
    Live(watch::Receiver<RunProgress>),
    Ended(RunProgress),
}

/// Runs on a bounded pool; cheap to clone.
#[derive(Clone)]
pub struct Runner {
    inner: Arc<Inner>,
    /// Apart from `inner` so that the last thread has let go of the stores
    /// when the pool is idle.
    pool: Pool,
}

struct Inner {
    priors: Arc<dyn PriorStore>,
    records: Arc<dyn RunStore>,
    limits: RunLimits,
    /// This process as the holder of the runs it executes: random, logged
    /// at start-up.
    replica: String,
    local: Mutex<Local>,
    /// Serialises claims, so that the pool never takes more than its room.
    claiming: Mutex<()>,
    /// Bumped by every change this process makes, waking its followers.
    changes: watch::Sender<u64>,
}

/// What this process holds.
#[derive(Default)]
struct Local {
    /// The runs it executes.
    live: HashMap<String, Arc<LiveRun>>,
    stopping: bool,
}

impl Runner {
    /// The runs of `records`. Must be called within a tokio runtime, on
    /// which runs are then executed once [`serve`](Self::serve) is called.
    pub fn new(
        priors: Arc<dyn PriorStore>,
        records: Arc<dyn RunStore>,
        limits: RunLimits,
    ) -> Runner {
        Runner {
            inner: Arc::new(Inner {
                priors,
                records,
                limits,
                replica: format!("{:016x}", rand::random::<u64>()),
                local: Mutex::default(),
                claiming: Mutex::new(()),
                changes: watch::Sender::new(0),
            }),
            pool: Pool::current(),
        }
    }

    /// This process's replica id, the holder of the runs it executes.
    pub fn replica(&self) -> &str {
        &self.inner.replica
    }

    /// Starts the rounds: from now on this process claims queued runs and
    /// ends those whose lease expired, until [`interrupt_all`](Self::interrupt_all).
    pub fn serve(&self) {
        self.pool.spawn_counted(self.clone().rounds());
    }

    /// Admits a run and queues it (starting it if the pool has room).
    /// Returns the run as recorded, or the earlier run of the same request id.
    /// Blocks on the store.
    pub fn start(
        &self,
        definition: RunDefinition,
        request_id: String,
    ) -> Result<RunRecord, RunsError> {
        let inner = &self.inner;
        let admission = admission::admit(&definition, &request_id, &inner.limits, &*inner.priors)?;
        if lock(&inner.local).stopping {
            return Err(RunsError::ShuttingDown);
        }
        let created_ms = now_ms();
        let record = RunRecord {
            id: run_id(created_ms, &inner.replica[..8]),
            request_id,
            definition,
            state: RunState::Queued,
            queue_position: 0,
            tasks: Vec::new(),
            domain_version: admission.domain_version,
            created_ms,
            started_ms: None,
            finished_ms: None,
            steps: 0,
            error: String::new(),
        };
        if let Enqueued::Existing(earlier) = inner.records.enqueue(&record, &admission.inputs)? {
            return if earlier.definition == record.definition {
                Ok(self.local_record(&earlier.id).unwrap_or(*earlier))
            } else {
                Err(RunsError::RequestConflict(record.request_id))
            };
        }
        self.claim();
        self.changed();
        self.get(&record.id)
    }

    /// The run as it stands. Blocks on the store.
    pub fn get(&self, id: &str) -> Result<RunRecord, RunsError> {
        match self.local_record(id) {
            Some(record) => Ok(record),
            None => Ok(self.inner.records.get_run(id)?),
        }
    }

    /// Every run, oldest first. Blocks on the store.
    pub fn list(&self) -> Result<Vec<RunRecord>, RunsError> {
        let mut runs = self.inner.records.list_runs()?;
        let local = lock(&self.inner.local);
        for record in &mut runs {
            if let Some(run) = local.live.get(&record.id) {
                *record = run.record();
            }
        }
        Ok(runs)
    }

    /// Follows a run, wherever it executes. Blocks on the store.
    pub fn watch(&self, id: &str) -> Result<Watch, RunsError> {
        if let Some(run) = self.local(id) {
            return Ok(Watch::Live(run.subscribe()));
        }
        let record = self.inner.records.get_run(id)?;
        Ok(if record.state.is_final() {
            Watch::Ended(record.progress(now_ms()))
        } else {
            Watch::Live(self.follow(record))
        })
    }

    /// Cancels a run: a queued one ends at once, a running one after its
    /// current episode (wait on the receiver returned), on whichever
    /// replica executes it. A run that has ended is left as it is. Blocks
    /// on the store.
    pub fn cancel(&self, id: &str) -> Result<Option<watch::Receiver<RunProgress>>, RunsError> {
        let record = self.inner.records.cancel_run(id)?;
        if let Some(run) = self.local(id) {
            run.cancel.store(true, Ordering::Relaxed);
            return Ok(Some(run.subscribe()));
        }
        if record.state == RunState::Running {
            return Ok(Some(self.follow(record)));
        }
        self.changed();
        Ok(None)
    }

    /// Stops everything for shutdown: running runs end interrupted after
    /// their current episode, queued ones that no other process will run
    /// at once; nothing is claimed any more. Blocks on the store.
    pub fn interrupt_all(&self) {
        {
            let mut local = lock(&self.inner.local);
            local.stopping = true;
            for run in local.live.values() {
                run.interrupt.store(true, Ordering::Relaxed);
            }
        }
        if let Err(error) = self.inner.records.abandon_queued() {
            tracing::error!(%error, "cannot record the queued runs interrupted");
        }
        self.changed();
    }

    /// Resolves when no run is executing any more (after [`interrupt_all`](Self::interrupt_all)).
    pub async fn stopped(&self) {
        self.pool.idle().await;
    }

    fn local(&self, id: &str) -> Option<Arc<LiveRun>> {
        lock(&self.inner.local).live.get(id).cloned()
    }

    fn local_record(&self, id: &str) -> Option<RunRecord> {
        self.local(id).map(|run| run.record())
    }

    /// Tells this process's followers that something changed.
    fn changed(&self) {
        self.inner.changes.send_modify(|n| *n = n.wrapping_add(1));
    }

    /// Claims as many queued runs as the pool has room for and starts them.
    fn claim(&self) {
        let inner = &self.inner;
        let _claiming = lock(&inner.claiming);
        let room = {
            let local = lock(&inner.local);
            if local.stopping {
                return;
            }
            inner.limits.max_concurrent.saturating_sub(local.live.len())
        };
        if room == 0 {
            return;
        }
        let claimed = match inner
            .records
            .claim(&inner.replica, room, inner.limits.lease)
        {
            Ok(claimed) => claimed,
            Err(error) => {
                tracing::warn!(%error, "cannot claim queued runs");
                return;
            }
        };
        if claimed.is_empty() {
            return;
        }
        let mut local = lock(&inner.local);
        for claimed in claimed {
            let run = Arc::new(LiveRun::new(claimed.record, claimed.inputs));
            // Claimed while stopping: it ends at its first episode.
            if local.stopping {
                run.interrupt.store(true, Ordering::Relaxed);
            }
            local.live.insert(run.record().id, run.clone());
            let runner = self.clone();
            self.pool.spawn(move || runner.execute(&run));
        }
        metrics::runs_running(local.live.len());
        self.changed();
    }

    /// Frees the place of a run that ended for the next queued run.
    fn finished(&self, id: &str) {
        lock(&self.inner.local).live.remove(id);
        self.claim();
        metrics::runs_running(lock(&self.inner.local).live.len());
        self.changed();
    }
}
