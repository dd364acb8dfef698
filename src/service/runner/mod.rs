//! The service's learning runs: admitted (validated, checked against the
//! domains they name, a stored prior snapshotted), queued FIFO, executed by
//! [`run::execute`](crate::engine::run::execute) on at most `max_concurrent`
//! blocking threads, published to watchers through a watch channel per run,
//! and recorded in the [`RunStore`].
//!
//! By concern: [`admission`] validates and snapshots, [`queue`] holds the
//! waiting and live runs and hands out places in the [`pool`], [`live`] is a
//! run's record and stop flags (every change under its mutex, so one run's
//! writes reach the store in order), [`execute`] drives a run and writes its
//! record, [`contribution`] is what a run submits. Cancellation and shutdown
//! set flags that the run's observer checks after every episode.

mod admission;
mod contribution;
mod execute;
mod live;
mod pool;
mod queue;

use std::collections::HashMap;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};

use tokio::sync::watch;

use crate::service::config::ServeSettings;
use crate::service::model::{RunDefinition, RunProgress, RunRecord, RunState, ValidationError};
use crate::service::store::{PriorStore, RunStore, StoreError};
use live::{LiveRun, lock, now_ms, run_id};
use pool::Pool;
use queue::Queue;

#[derive(Clone, Copy, Debug)]
pub struct RunLimits {
    pub max_concurrent: usize,
    /// The largest `RunSpec::step_budget` accepted.
    pub max_steps: u64,
}

impl RunLimits {
    pub fn from_settings(settings: &ServeSettings) -> Self {
        RunLimits {
            max_concurrent: settings.max_concurrent_runs.get(),
            max_steps: settings.max_run_steps,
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
    queue: Mutex<Queue>,
}

impl Runner {
    /// The runs of `records`, after marking those a previous server left
    /// queued or running as interrupted. Must be called within a tokio
    /// runtime, on which runs are then executed.
    pub fn new(
        priors: Arc<dyn PriorStore>,
        records: Arc<dyn RunStore>,
        limits: RunLimits,
    ) -> Result<Runner, StoreError> {
        let mut stored = records.list_runs()?;
        for record in &mut stored {
            if !record.state.is_final() {
                record.state = RunState::Interrupted;
                record.queue_position = 0;
                record.finished_ms = Some(now_ms());
                records.put_run(record)?;
                tracing::warn!(id = record.id, "run interrupted by a server stop");
            }
        }
        Ok(Runner {
            inner: Arc::new(Inner {
                priors,
                records,
                limits,
                queue: Mutex::new(Queue::recovered(&stored)),
            }),
            pool: Pool::current(),
        })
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

        let mut queue = lock(&inner.queue);
        if queue.stopping() {
            return Err(RunsError::ShuttingDown);
        }
        if let Some(id) = queue.run_of_request(&request_id) {
            let earlier = match queue.live(id) {
                Some(run) => run.record(),
                None => inner.records.get_run(id)?,
            };
            return if earlier.definition == definition {
                Ok(earlier)
            } else {
                Err(RunsError::RequestConflict(request_id))
            };
        }
        let created_ms = now_ms();
        let record = RunRecord {
            id: run_id(created_ms),
            request_id,
            definition,
            state: RunState::Queued,
            queue_position: queue.next_position(),
            tasks: Vec::new(),
            domain_version: admission.domain_version,
            created_ms,
            started_ms: None,
            finished_ms: None,
            steps: 0,
            error: String::new(),
        };
        inner.records.put_run(&record)?;
        let run = Arc::new(LiveRun::new(record, admission));
        if queue.add(run.clone(), inner.limits.max_concurrent) {
            self.launch(run.clone());
        }
        queue.publish();
        Ok(run.record())
    }

    /// The run as it stands. Blocks on the store.
    pub fn get(&self, id: &str) -> Result<RunRecord, RunsError> {
        let live = lock(&self.inner.queue).live(id);
        match live {
            Some(run) => Ok(run.record()),
            None => Ok(self.inner.records.get_run(id)?),
        }
    }

    /// Every run, oldest first. Blocks on the store.
    pub fn list(&self) -> Result<Vec<RunRecord>, RunsError> {
        let live = lock(&self.inner.queue).live_records();
        let mut runs: HashMap<String, RunRecord> = self
            .inner
            .records
            .list_runs()?
            .into_iter()
            .map(|record| (record.id.clone(), record))
            .collect();
        runs.extend(live.into_iter().map(|record| (record.id.clone(), record)));
        let mut runs: Vec<RunRecord> = runs.into_values().collect();
        runs.sort_by(|a, b| (a.created_ms, &a.id).cmp(&(b.created_ms, &b.id)));
        Ok(runs)
    }

    /// Follows a run. Blocks on the store.
    pub fn watch(&self, id: &str) -> Result<Watch, RunsError> {
        let live = lock(&self.inner.queue).live(id);
        Ok(match live {
            Some(run) => Watch::Live(run.subscribe()),
            None => Watch::Ended(self.inner.records.get_run(id)?.progress(now_ms())),
        })
    }

    /// Cancels a run: a queued one ends at once, a running one after its
    /// current episode (wait on the receiver returned). A run that has ended
    /// is left as it is. Blocks on the store.
    pub fn cancel(&self, id: &str) -> Result<Option<watch::Receiver<RunProgress>>, RunsError> {
        let mut queue = lock(&self.inner.queue);
        let Some(run) = queue.live(id) else {
            drop(queue);
            self.inner.records.get_run(id)?;
            return Ok(None);
        };
        if queue.withdraw(&run) {
            queue.publish();
            run.end_unstarted(&*self.inner.records, RunState::Cancelled)?;
            return Ok(None);
        }
        run.cancel.store(true, Ordering::Relaxed);
        Ok(Some(run.subscribe()))
    }

    /// Stops everything for shutdown: queued runs end interrupted at once,
    /// running ones after their current episode; nothing starts any more.
    /// Blocks on the store.
    pub fn interrupt_all(&self) {
        let mut queue = lock(&self.inner.queue);
        let (waiting, running) = queue.stop();
        for run in waiting {
            if let Err(error) = run.end_unstarted(&*self.inner.records, RunState::Interrupted) {
                tracing::error!(id = run.id(), %error, "cannot record an interrupted run");
            }
        }
        for run in running {
            run.interrupt.store(true, Ordering::Relaxed);
        }
        queue.publish();
    }

    /// Resolves when no run is executing any more (after [`interrupt_all`](Self::interrupt_all)).
    pub async fn stopped(&self) {
        self.pool.idle().await;
    }

    /// Starts a run that claimed a place on a thread of the pool (which
    /// records it).
    fn launch(&self, run: Arc<LiveRun>) {
        // Made durable by the run's thread.
        run.update(|record| {
            record.state = RunState::Running;
            record.queue_position = 0;
            record.started_ms = Some(now_ms());
        });
        let runner = self.clone();
        self.pool.spawn(move || runner.execute(&run));
    }

    /// Frees the run's place in the pool for the next queued run.
    fn finished(&self, id: &str) {
        let mut queue = lock(&self.inner.queue);
        if let Some(next) = queue.finish(id) {
            self.launch(next);
        }
        queue.publish();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::domain::KeyScheme;
    use crate::engine::learner::LearnerConfig;
    use crate::engine::run::{Accumulate, Environment, PriorChoice, RunSpec, TaskChoice};
    use crate::service::store::SledStore;

    fn record(id: &str, state: RunState) -> RunRecord {
        let spec = RunSpec {
            environment: Environment::Fixed,
            task: TaskChoice::Random { size: 1 },
            prior: PriorChoice::Uniform,
            accumulate_scheme: KeyScheme::State,
            hand_weight: 1.0,
            pseudocount: 1.0,
            repeats: 1,
            tasks: 1,
            lifelong: false,
            accumulate: Accumulate::Solved,
            learner: LearnerConfig::paper(3),
            seed: 0,
        };
        RunRecord {
            id: id.into(),
            request_id: format!("request-{id}"),
            definition: RunDefinition {
                spec,
                prior_domain: None,
                contribute_to: None,
            },
            state,
            queue_position: 0,
            tasks: Vec::new(),
            domain_version: None,
            created_ms: 1,
            started_ms: None,
            finished_ms: None,
            steps: 0,
            error: String::new(),
        }
    }

    #[tokio::test]
    async fn runs_a_crashed_server_left_queued_or_running_are_interrupted_at_start() {
        let store = Arc::new(SledStore::temporary().unwrap());
        for (id, state) in [
            ("queued", RunState::Queued),
            ("running", RunState::Running),
            ("finished", RunState::Finished),
        ] {
            store.put_run(&record(id, state)).unwrap();
        }
        let limits = RunLimits {
            max_concurrent: 1,
            max_steps: u64::MAX,
        };
        let runner = Runner::new(store.clone(), store, limits).unwrap();

        let state = |id: &str| runner.get(id).unwrap().state;
        assert_eq!(state("queued"), RunState::Interrupted);
        assert_eq!(state("running"), RunState::Interrupted);
        assert_eq!(state("finished"), RunState::Finished);
        let retried = runner
            .start(
                record("other", RunState::Queued).definition,
                "request-running".into(),
            )
            .unwrap();
        assert_eq!(retried.id, "running");
    }
}
