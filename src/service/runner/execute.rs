//! One run on a thread of the pool: [`run::execute`] with an observer that
//! publishes progress, checkpoints the record, contributes each finished
//! task's policies and stops the run when asked.

use std::ops::ControlFlow;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use super::Runner;
use super::contribution::contribution;
use super::live::{LiveRun, now_ms};
use crate::engine::run::{self, Point, RunEvent};
use crate::service::metrics;
use crate::service::model::{DomainName, DomainSpec, RunRecord, RunState, TaskCurve};
use crate::service::store::{PriorStore, RunStore};

/// At most one episode event per this interval reaches watchers.
const EPISODE_EVENT_INTERVAL: Duration = Duration::from_millis(100);
/// A running run's curve is written to the store at least this often.
const CHECKPOINT_INTERVAL: Duration = Duration::from_secs(2);

impl Runner {
    /// Executes a run that claimed a place in the pool, records its end and
    /// frees the place.
    pub(super) fn execute(&self, run: &LiveRun) {
        let started = Instant::now();
        let store = &*self.inner.records;
        let holder = self.inner.replica.as_str();
        let RunRecord { id, definition, .. } = run.record();
        let mut failure = None;
        let mut observer = Observer {
            records: store,
            holder,
            priors: &*self.inner.priors,
            run,
            id: &id,
            contribute_to: definition
                .contribute_to
                .as_ref()
                .zip(run.inputs.contribute_to.as_ref()),
            repeats: definition.spec.repeats,
            episodes: definition.spec.learner.episodes,
            last_event: started,
            last_checkpoint: started,
            failure: &mut failure,
        };
        let outcome = run::execute(&definition.spec, run.inputs.snapshot.as_ref(), |event| {
            observer.observe(event)
        })
        .map_err(|e| e.to_string());
        let error = failure.or_else(|| outcome.as_ref().err().cloned());
        let state = match &outcome {
            _ if error.is_some() => RunState::Failed,
            Ok(o) if o.cancelled && run.interrupt.load(Ordering::Relaxed) => RunState::Interrupted,
            Ok(o) if o.cancelled => RunState::Cancelled,
            _ => RunState::Finished,
        };
        let ended = run.persist(store, holder, |record| {
            record.state = state;
            record.finished_ms = Some(now_ms());
            record.error = error.unwrap_or_default();
            if let Ok(outcome) = outcome {
                record.steps = outcome.steps;
                record.tasks = outcome.tasks.into_iter().map(TaskCurve::from).collect();
            }
        });
        match ended {
            Ok(true) => metrics::run_finished(run.record().state.as_str()),
            Ok(false) => {
                tracing::warn!(
                    id,
                    "run lost: another replica recorded it interrupted after this one's lease expired"
                );
                // Watchers here see the run as the store has it.
                match store.get_run(&id) {
                    Ok(stored) => run.update(|record| *record = stored),
                    Err(error) => tracing::error!(id, %error, "cannot read a lost run's record"),
                }
            }
            Err(error) => tracing::error!(id, %error, "cannot record the end of a run"),
        }
        let record = run.record();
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
        self.finished(&id);
    }
}

/// What a run's observer keeps between events.
struct Observer<'a> {
    records: &'a dyn RunStore,
    /// This replica, as the run's holder.
    holder: &'a str,
    priors: &'a dyn PriorStore,
    run: &'a LiveRun,
    id: &'a str,
    /// The domain contributed to, and its definition.
    contribute_to: Option<(&'a DomainName, &'a DomainSpec)>,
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
        if self.run.stop_asked() {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    }

    fn record(&mut self, event: RunEvent) -> Result<(), String> {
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
                    return self
                        .run
                        .persist(self.records, self.holder, change)
                        .map(drop)
                        .map_err(|e| e.to_string());
                }
                if publish {
                    self.last_event = now;
                    self.run.update(change);
                } else {
                    self.run.quietly(change);
                }
                Ok(())
            }
            RunEvent::TaskFinished { task, policies } => {
                if let Some((domain, spec)) = self.contribute_to {
                    let failed =
                        |e: &dyn std::fmt::Display| format!("contributing to {domain}: {e}");
                    for repeat in 0..policies.len() {
                        let policy = policies.repeat(repeat);
                        let submission = contribution(domain, spec, self.id, task, repeat, &policy)
                            .map_err(|e| failed(&e))?;
                        self.priors
                            .submit_policy(submission)
                            .map_err(|e| failed(&e))?;
                    }
                }
                self.last_checkpoint = Instant::now();
                self.run
                    .persist(self.records, self.holder, |_| {})
                    .map(drop)
                    .map_err(|e| e.to_string())
            }
        }
    }
}
