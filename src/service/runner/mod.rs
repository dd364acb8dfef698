//! The service's learning runs: checked and snapshotted at start, queued
//! FIFO, executed by [`run::execute`] on at most `max_concurrent` blocking
//! threads, published to watchers through a watch channel per run, and
//! recorded in the [`RunStore`].
//!
//! Every change to a live run's record happens under its mutex, so writes of
//! one run reach the store in order. Cancellation and shutdown set flags
//! that the run's observer checks after every episode.

use std::collections::{HashMap, VecDeque};
use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use sha2::{Digest, Sha256};
use tokio::runtime::Handle;
use tokio::sync::watch;

use crate::engine::domain::{KeyScheme, N_ACTIONS};
use crate::engine::prior::{Key, PriorTable};
use crate::engine::run::Point;
use crate::engine::run::{self, RunEvent};
use crate::service::metrics;
use crate::service::model::{
    DomainName, DomainRecord, PolicyEntry, PolicySubmission, RunDefinition, RunProgress, RunRecord,
    RunState, TaskCurve, ValidationError,
};
use crate::service::store::{PriorStore, RunStore, StoreError};

/// At most one episode event per this interval reaches watchers.
const EPISODE_EVENT_INTERVAL: Duration = Duration::from_millis(100);
/// A running run's curve is written to the store at least this often.
const CHECKPOINT_INTERVAL: Duration = Duration::from_secs(2);

#[derive(Clone, Copy, Debug)]
pub struct RunLimits {
    pub max_concurrent: usize,
    /// The largest `RunSpec::step_budget` accepted.
    pub max_steps: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum RunsError {
    #[error(transparent)]
    Invalid(#[from] ValidationError),
    /// The request is valid but a domain it names does not fit the run.
    #[error("{0}")]
    Precondition(String),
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
    /// Threads executing runs; apart from `inner` so that the last thread
    /// has let go of the stores when it reaches 0.
    active: Arc<watch::Sender<usize>>,
}

struct Inner {
    priors: Arc<dyn PriorStore>,
    records: Arc<dyn RunStore>,
    limits: RunLimits,
    handle: Handle,
    registry: Mutex<Registry>,
}

#[derive(Default)]
struct Registry {
    /// Queued and running runs.
    live: HashMap<String, Arc<LiveRun>>,
    /// Waiting runs, first to start first.
    queue: VecDeque<Arc<LiveRun>>,
    running: usize,
    /// Run id by request id, for every run with one.
    by_request: HashMap<String, String>,
    stopping: bool,
}

struct LiveRun {
    record: Mutex<RunRecord>,
    /// The stored prior, read when the run was started.
    snapshot: Option<PriorTable>,
    cancel: AtomicBool,
    interrupt: AtomicBool,
    events: watch::Sender<RunProgress>,
}

fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(PoisonError::into_inner)
}

/// A run id that sorts in creation order (milliseconds, then a counter for
/// runs created in the same one), unique across restarts.
fn run_id(created_ms: u64) -> String {
    static NEXT: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    format!(
        "{created_ms:012x}{:08x}",
        NEXT.fetch_add(1, Ordering::Relaxed)
    )
}

fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

impl LiveRun {
    fn id(&self) -> String {
        lock(&self.record).id.clone()
    }

    fn record(&self) -> RunRecord {
        lock(&self.record).clone()
    }

    /// Applies `change` and publishes the progress.
    fn update(&self, change: impl FnOnce(&mut RunRecord)) {
        drop(self.apply(change));
    }

    /// Updates, then writes the record under the same lock.
    fn persist(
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
    fn end_unstarted(&self, store: &dyn RunStore, state: RunState) -> Result<(), StoreError> {
        self.persist(store, |record| {
            record.state = state;
            record.queue_position = 0;
            record.finished_ms = Some(now_ms());
        })
    }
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
        let mut registry = Registry::default();
        for mut record in records.list_runs()? {
            if !record.state.is_final() {
                record.state = RunState::Interrupted;
                record.queue_position = 0;
                record.finished_ms = Some(now_ms());
                records.put_run(&record)?;
                tracing::warn!(id = record.id, "run interrupted by a server stop");
            }
            if !record.request_id.is_empty() {
                registry.by_request.insert(record.request_id, record.id);
            }
        }
        Ok(Runner {
            inner: Arc::new(Inner {
                priors,
                records,
                limits,
                handle: Handle::current(),
                registry: Mutex::new(registry),
            }),
            active: Arc::new(watch::Sender::new(0)),
        })
    }

    /// Checks a run against the limits and the domains it names, snapshots a
    /// stored prior, and queues the run (starting it if the pool has room).
    /// Returns the run as recorded, or the earlier run of the same request id.
    /// Blocks on the store.
    pub fn start(
        &self,
        definition: RunDefinition,
        request_id: String,
    ) -> Result<RunRecord, RunsError> {
        let inner = &self.inner;
        let budget = definition.spec.step_budget();
        if budget > u128::from(inner.limits.max_steps) {
            return Err(ValidationError::new(
                "episodes",
                format!(
                    "episodes x repeats x tasks x step_cap is {budget} steps, above this server's limit of {} (--max-run-steps)",
                    inner.limits.max_steps
                ),
            )
            .into());
        }
        let scheme = definition.spec.scheme();
        let (snapshot, domain_version) = match &definition.prior_domain {
            Some(name) => {
                let (record, table) = inner.priors.snapshot(name)?;
                check_factory_domain(&record, scheme, "prior.domain")?;
                (Some(table), Some(record.version))
            }
            None => (None, None),
        };
        if let Some(name) = &definition.contribute_to {
            check_factory_domain(&inner.priors.get_domain(name)?, scheme, "contribute_to")?;
        }

        let mut registry = lock(&inner.registry);
        if registry.stopping {
            return Err(RunsError::ShuttingDown);
        }
        if let Some(id) = registry.by_request.get(&request_id) {
            let earlier = match registry.live.get(id) {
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
            queue_position: registry.queue.len() as u32 + 1,
            tasks: Vec::new(),
            domain_version,
            created_ms,
            started_ms: None,
            finished_ms: None,
            steps: 0,
            error: String::new(),
        };
        let run = Arc::new(LiveRun {
            events: watch::Sender::new(record.progress(now_ms())),
            record: Mutex::new(record.clone()),
            snapshot,
            cancel: AtomicBool::new(false),
            interrupt: AtomicBool::new(false),
        });
        inner.records.put_run(&record)?;
        if !record.request_id.is_empty() {
            registry
                .by_request
                .insert(record.request_id.clone(), record.id.clone());
        }
        registry.live.insert(record.id.clone(), run.clone());
        if registry.running < inner.limits.max_concurrent {
            self.launch(&mut registry, run.clone());
        } else {
            registry.queue.push_back(run.clone());
        }
        self.queue_changed(&registry);
        Ok(run.record())
    }

    /// The run as it stands. Blocks on the store.
    pub fn get(&self, id: &str) -> Result<RunRecord, RunsError> {
        let live = lock(&self.inner.registry).live.get(id).cloned();
        match live {
            Some(run) => Ok(run.record()),
            None => Ok(self.inner.records.get_run(id)?),
        }
    }

    /// Every run, oldest first. Blocks on the store.
    pub fn list(&self) -> Result<Vec<RunRecord>, RunsError> {
        let live: Vec<RunRecord> = lock(&self.inner.registry)
            .live
            .values()
            .map(|run| run.record())
            .collect();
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
        let live = lock(&self.inner.registry).live.get(id).cloned();
        Ok(match live {
            Some(run) => Watch::Live(run.events.subscribe()),
            None => Watch::Ended(self.inner.records.get_run(id)?.progress(now_ms())),
        })
    }

    /// Cancels a run: a queued one ends at once, a running one after its
    /// current episode (wait on the receiver returned). A run that has ended
    /// is left as it is. Blocks on the store.
    pub fn cancel(&self, id: &str) -> Result<Option<watch::Receiver<RunProgress>>, RunsError> {
        let mut registry = lock(&self.inner.registry);
        let Some(run) = registry.live.get(id).cloned() else {
            drop(registry);
            self.inner.records.get_run(id)?;
            return Ok(None);
        };
        if let Some(place) = registry.queue.iter().position(|r| Arc::ptr_eq(r, &run)) {
            registry.queue.remove(place);
            registry.live.remove(id);
            self.queue_changed(&registry);
            run.end_unstarted(&*self.inner.records, RunState::Cancelled)?;
            return Ok(None);
        }
        run.cancel.store(true, Ordering::Relaxed);
        Ok(Some(run.events.subscribe()))
    }

    /// Stops everything for shutdown: queued runs end interrupted at once,
    /// running ones after their current episode; nothing starts any more.
    /// Blocks on the store.
    pub fn interrupt_all(&self) {
        let mut registry = lock(&self.inner.registry);
        registry.stopping = true;
        for run in std::mem::take(&mut registry.queue) {
            registry.live.remove(&run.id());
            if let Err(error) = run.end_unstarted(&*self.inner.records, RunState::Interrupted) {
                tracing::error!(id = run.id(), %error, "cannot record an interrupted run");
            }
        }
        for run in registry.live.values() {
            run.interrupt.store(true, Ordering::Relaxed);
        }
        self.queue_changed(&registry);
    }

    /// Resolves when no run is executing any more (after [`interrupt_all`](Self::interrupt_all)).
    pub async fn stopped(&self) {
        // The sender lives in `self`, so waiting cannot fail.
        let _ = self.active.subscribe().wait_for(|&n| n == 0).await;
    }

    /// Starts a run on a blocking thread of the pool (which records it).
    fn launch(&self, registry: &mut Registry, run: Arc<LiveRun>) {
        // Made durable by the run's thread.
        run.update(|record| {
            record.state = RunState::Running;
            record.queue_position = 0;
            record.started_ms = Some(now_ms());
        });
        registry.running += 1;
        self.active.send_modify(|n| *n += 1);
        let runner = self.clone();
        self.inner.handle.spawn_blocking(move || {
            let active = runner.active.clone();
            runner.execute(&run);
            drop((runner, run));
            active.send_modify(|n| *n -= 1);
        });
    }

    /// Tells every queued run its new place, and the metrics the pool's size.
    fn queue_changed(&self, registry: &Registry) {
        for (place, run) in registry.queue.iter().enumerate() {
            // Positions are not persisted.
            run.update(|record| {
                record.queue_position = place as u32 + 1;
            });
        }
        metrics::runs_queued(registry.queue.len());
        metrics::runs_running(registry.running);
    }

    fn execute(&self, run: &LiveRun) {
        let started = Instant::now();
        let store = &*self.inner.records;
        let RunRecord { id, definition, .. } = run.record();
        let mut failure = None;
        let outcome = match run.persist(store, |_| {}) {
            Err(error) => Err(error.to_string()),
            Ok(()) => {
                let mut observer = Observer {
                    runner: self,
                    run,
                    id: &id,
                    contribute_to: definition.contribute_to.as_ref(),
                    repeats: definition.spec.repeats,
                    episodes: definition.spec.learner.episodes,
                    last_event: started,
                    last_checkpoint: started,
                    failure: &mut failure,
                };
                run::execute(&definition.spec, run.snapshot.as_ref(), |event| {
                    observer.observe(event)
                })
                .map_err(|e| e.to_string())
            }
        };
        let error = failure.or_else(|| outcome.as_ref().err().cloned());
        let state = match &outcome {
            _ if error.is_some() => RunState::Failed,
            Ok(o) if o.cancelled && run.interrupt.load(Ordering::Relaxed) => RunState::Interrupted,
            Ok(o) if o.cancelled => RunState::Cancelled,
            _ => RunState::Finished,
        };
        let ended = run.persist(store, |record| {
            record.state = state;
            record.finished_ms = Some(now_ms());
            record.error = error.unwrap_or_default();
            if let Ok(outcome) = outcome {
                record.steps = outcome.steps;
                record.tasks = outcome.tasks.into_iter().map(TaskCurve::from).collect();
            }
        });
        let record = run.record();
        metrics::run_finished(record.state.as_str());
        let seconds = started.elapsed().as_secs_f64();
        tracing::info!(
            target: "action_priors::runs",
            id,
            state = record.state.as_str(),
            tasks = record.tasks.len(),
            episodes = record.tasks.iter().map(|t| t.points.len()).sum::<usize>(),
            steps = record.steps,
            seconds,
            steps_per_s = record.steps as f64 / seconds.max(1e-9),
            error = record.error,
            "run ended"
        );
        if let Err(error) = ended {
            tracing::error!(id, %error, "cannot record the end of a run");
        }
        self.finished(&id);
    }

    /// Frees the run's place in the pool for the next queued run.
    fn finished(&self, id: &str) {
        let mut registry = lock(&self.inner.registry);
        registry.live.remove(id);
        registry.running -= 1;
        if !registry.stopping {
            if let Some(next) = registry.queue.pop_front() {
                self.launch(&mut registry, next);
            }
        }
        self.queue_changed(&registry);
    }
}

/// What a run's observer keeps between events.
struct Observer<'a> {
    runner: &'a Runner,
    run: &'a LiveRun,
    id: &'a str,
    contribute_to: Option<&'a DomainName>,
    repeats: usize,
    episodes: usize,
    last_event: Instant,
    last_checkpoint: Instant,
    /// The error that stopped the run.
    failure: &'a mut Option<String>,
}

impl Observer<'_> {
    fn observe(&mut self, event: RunEvent) -> ControlFlow<()> {
        if let Err(error) = self.record(event) {
            *self.failure = Some(error);
            return ControlFlow::Break(());
        }
        let stop =
            self.run.cancel.load(Ordering::Relaxed) || self.run.interrupt.load(Ordering::Relaxed);
        if stop {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    }

    fn record(&mut self, event: RunEvent) -> Result<(), String> {
        let store = &*self.runner.inner.records;
        match event {
            RunEvent::Episode {
                task,
                episode,
                mean,
                std,
                steps,
            } => {
                let now = Instant::now();
                let last_episode = episode == self.episodes;
                let publish = last_episode || now - self.last_event >= EPISODE_EVENT_INTERVAL;
                let durable = now - self.last_checkpoint >= CHECKPOINT_INTERVAL;
                let point = Point {
                    x: episode,
                    mean,
                    std,
                    runs: self.repeats,
                };
                let change = |record: &mut RunRecord| {
                    if record.tasks.len() <= task {
                        record.tasks.push(TaskCurve {
                            points: Vec::new(),
                            optimal_return: None,
                            components: Vec::new(),
                        });
                    }
                    record.tasks[task].points.push(point);
                    record.steps = steps;
                };
                if durable {
                    (self.last_event, self.last_checkpoint) = (now, now);
                    return self.run.persist(store, change).map_err(|e| e.to_string());
                }
                if publish {
                    self.last_event = now;
                    self.run.update(change);
                } else {
                    change(&mut lock(&self.run.record));
                }
                Ok(())
            }
            RunEvent::TaskFinished { task, policies } => {
                if let Some(domain) = self.contribute_to {
                    for (repeat, policy) in policies.iter().enumerate() {
                        let submission = contribution(domain, self.id, task, repeat, policy);
                        self.runner
                            .inner
                            .priors
                            .submit_policy(submission)
                            .map_err(|e| format!("contributing to {domain}: {e}"))?;
                    }
                }
                self.last_checkpoint = Instant::now();
                self.run.persist(store, |_| {}).map_err(|e| e.to_string())
            }
        }
    }
}

/// A stored domain a run reads or writes must be a factory domain of the
/// run's key scheme.
fn check_factory_domain(
    record: &DomainRecord,
    scheme: KeyScheme,
    field: &str,
) -> Result<(), RunsError> {
    let name = &record.spec.name;
    if record.spec.n_actions() != N_ACTIONS {
        return Err(RunsError::Precondition(format!(
            "{field}: domain {name} has {} actions, the factory has {N_ACTIONS}",
            record.spec.n_actions()
        )));
    }
    if record.spec.key_scheme != scheme.name() {
        return Err(RunsError::Precondition(format!(
            "{field}: domain {name} has key scheme {:?}, the run uses {:?}",
            record.spec.key_scheme,
            scheme.name()
        )));
    }
    Ok(())
}

/// A repeat's greedy policy of a finished task, as a submission whose id and
/// content depend only on the run, so that nothing counts twice.
fn contribution(
    domain: &DomainName,
    run_id: &str,
    task: usize,
    repeat: usize,
    policy: &[(Key, Vec<usize>)],
) -> PolicySubmission {
    let policy_id = format!("run-{run_id}/task-{task}/repeat-{repeat}");
    let mut hasher = Sha256::new();
    hasher.update(b"actionpriors.runs.contribution\0");
    hasher.update((policy.len() as u64).to_le_bytes());
    for (key, actions) in policy {
        hasher.update((key.0.len() as u64).to_le_bytes());
        for v in &key.0 {
            hasher.update(v.to_le_bytes());
        }
        hasher.update((actions.len() as u64).to_le_bytes());
        for &a in actions {
            hasher.update((a as u64).to_le_bytes());
        }
    }
    PolicySubmission {
        domain: domain.clone(),
        label: format!("run {run_id}"),
        policy_id,
        weight: 1.0,
        entries: policy
            .iter()
            .map(|(key, actions)| PolicyEntry {
                key: key.clone(),
                best_actions: actions.clone(),
            })
            .collect(),
        fingerprint: hasher.finalize().into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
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
