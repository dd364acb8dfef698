//! A learning run on the built-in factory domains: the unit of work that the
//! `experiment` command orchestrates and that the service's Runs execute.
//!
//! A run learns one task, or a lifelong sequence of tasks (each with the
//! prior accumulated from the ones before, as in Figures 3 and 4), in
//! `repeats` independent copies advanced episode by episode in lockstep, so
//! that progress can be reported as a mean and spread over repeats.
//! Deterministic given the spec and the stored prior.

mod dense;
mod seed;
mod solved;
mod sources;
mod stats;

pub use seed::derive_seed;
pub use solved::SolvedTasks;
pub use sources::PriorSource;
pub use stats::{Point, Series, mean_and_std};

pub use dense::DenseEvidence;

use std::borrow::Cow;
use std::ops::ControlFlow;
use std::sync::Arc;

use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

use crate::engine::domain::{
    FactoryTask, HandPrior, KeyScheme, Layout, N_ACTIONS, N_COMPONENTS, Task,
};
use crate::engine::learner::{LearnerConfig, LearnerError, QTable, Qsap};
use crate::engine::prior::{
    Key, MAX_EVIDENCE, PSEUDOCOUNT_RANGE, PriorTable, Pseudocount, validate_weight,
};

/// Which factory floor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Environment {
    /// The fixed factory of the paper's Figure 1.
    Fixed,
    /// A new modified-factory layout for every task, from the run's seed.
    Modified,
}

/// Which task, or tasks, to learn.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum TaskChoice {
    /// The same task every time.
    Components(Vec<u8>),
    /// A random task of this many components per repeat and per task of a
    /// lifelong sequence, drawn from the run's seed.
    Random { size: usize },
}

/// Where exploration's prior comes from.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum PriorChoice {
    Uniform,
    /// A stored domain's prior (a snapshot given to [`execute`]), read by `scheme`.
    Stored {
        scheme: KeyScheme,
    },
    Expert,
    Incorrect,
}

/// Which policy of a finished task joins the accumulated prior of a lifelong run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum Accumulate {
    /// The task's optimal policy, solved exactly (the paper's definition).
    #[default]
    Solved,
    /// The learner's greedy policy over the states it visited.
    Learned,
}

/// Everything a run needs, validated by [`RunSpec::validate`] (a stored
/// prior's snapshot is [`execute`]'s to check).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSpec {
    pub environment: Environment,
    pub task: TaskChoice,
    pub prior: PriorChoice,
    /// The scheme a lifelong run accumulates under when the prior is not stored.
    pub accumulate_scheme: KeyScheme,
    /// How many policies the expert or incorrect prior weighs as.
    pub hand_weight: f64,
    /// alpha0 of hand-made and accumulated priors (a stored prior has its own).
    pub pseudocount: f64,
    pub repeats: usize,
    /// Tasks learned in sequence; 1 for a single task.
    pub tasks: usize,
    /// Whether task n of a lifelong run explores with the policies of tasks
    /// 0..n added to its prior.
    pub lifelong: bool,
    pub accumulate: Accumulate,
    pub learner: LearnerConfig,
    pub seed: u64,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RunError {
    #[error("{field}: {message}")]
    Invalid {
        field: &'static str,
        message: String,
    },
    #[error(transparent)]
    Learner(#[from] LearnerError),
}

fn invalid(field: &'static str, message: impl Into<String>) -> RunError {
    RunError::Invalid {
        field,
        message: message.into(),
    }
}

impl RunSpec {
    pub fn validate(&self) -> Result<(), RunError> {
        self.learner.validate()?;
        match &self.task {
            TaskChoice::Components(components) => {
                Task::new(components).map_err(|e| invalid("task.components", e.to_string()))?;
            }
            TaskChoice::Random { size } if !(1..=N_COMPONENTS).contains(size) => {
                return Err(invalid(
                    "task.random_size",
                    format!("must lie in 1..={N_COMPONENTS}, got {size}"),
                ));
            }
            TaskChoice::Random { .. } => {}
        }
        if self.repeats == 0 {
            return Err(invalid("repeats", "must be at least 1"));
        }
        if self.tasks == 0 {
            return Err(invalid("tasks", "must be at least 1"));
        }
        if self.learner.episodes == 0 {
            return Err(invalid("episodes", "must be at least 1"));
        }
        // The ranges a stored domain and a submitted policy have.
        if validate_weight(self.hand_weight).is_err() {
            return Err(invalid(
                "hand_weight",
                format!(
                    "must lie in (0, {MAX_EVIDENCE:e}], got {}",
                    self.hand_weight
                ),
            ));
        }
        if !PSEUDOCOUNT_RANGE.contains(&self.pseudocount) {
            return Err(invalid(
                "pseudocount",
                format!(
                    "must lie in [{:e}, {:e}], got {}",
                    PSEUDOCOUNT_RANGE.start(),
                    PSEUDOCOUNT_RANGE.end(),
                    self.pseudocount
                ),
            ));
        }
        Ok(())
    }

    /// Environment steps at most: the figure a service bounds a run's size by.
    pub fn step_budget(&self) -> u128 {
        self.learner.episodes as u128
            * self.repeats as u128
            * self.tasks as u128
            * u128::from(self.learner.step_cap)
    }

    /// The key scheme the run reads a stored prior by and writes policies by.
    pub fn scheme(&self) -> KeyScheme {
        match self.prior {
            PriorChoice::Stored { scheme } => scheme,
            _ => self.accumulate_scheme,
        }
    }
}

/// Progress reported while a run works.
#[derive(Clone, Copy, Debug)]
pub enum RunEvent<'a> {
    /// Every repeat finished `episode` (1-based) of task `task`.
    Episode {
        task: usize,
        episode: usize,
        mean: f64,
        std: f64,
        steps: u64,
    },
    /// Task `task` is learned; `policies` gives each repeat's greedy policy
    /// over the states it visited.
    TaskFinished {
        task: usize,
        policies: GreedyPolicies<'a>,
    },
}

/// Each repeat's greedy policy over the states it visited, built only when
/// asked: a policy is a key per visited state, and most observers never ask.
#[derive(Clone, Copy, Debug)]
pub struct GreedyPolicies<'a> {
    tasks: &'a [FactoryTask],
    q: &'a [&'a QTable],
    initial_q: f64,
    scheme: KeyScheme,
}

impl GreedyPolicies<'_> {
    /// The number of repeats.
    pub fn len(&self) -> usize {
        self.q.len()
    }

    pub fn is_empty(&self) -> bool {
        self.q.is_empty()
    }

    /// The greedy actions at every state of repeat `repeat` whose Q values
    /// moved from their start.
    pub fn repeat(&self, repeat: usize) -> Vec<(Key, Vec<usize>)> {
        let (task, q) = (&self.tasks[repeat], self.q[repeat]);
        (0..q.n_states() as u32)
            .filter(|&s| q.row(s).iter().any(|&v| v != self.initial_q))
            .map(|s| (task.key(s, self.scheme), q.greedy_actions(s)))
            .collect()
    }
}

/// What a run solves exactly, beyond what its prior needs.
#[derive(Clone, Copy, Debug, Default)]
pub struct Solving<'a> {
    /// Leave [`TaskResult::optimal_return`] out, sparing a solve of every
    /// task that nothing else needs solved.
    pub skip_optimal_return: bool,
    /// Solutions shared with other runs.
    pub shared: Option<&'a SolvedTasks>,
}

/// What one task of a run gave.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskResult {
    /// The components of each repeat's task.
    pub components: Vec<Vec<u8>>,
    /// Mean and spread over repeats of each episode's return.
    pub curve: Vec<Point>,
    /// The mean over repeats of the optimal policy's return, unless the
    /// run was asked to skip it ([`Solving::skip_optimal_return`]).
    pub optimal_return: Option<f64>,
}

impl TaskResult {
    /// The mean reward per episode over the whole task (Figures 3 and 4).
    pub fn mean_reward(&self) -> f64 {
        self.curve.iter().map(|p| p.mean).sum::<f64>() / self.curve.len() as f64
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunOutcome {
    pub tasks: Vec<TaskResult>,
    pub steps: u64,
    /// The observer stopped the run: the last task may be partial.
    pub cancelled: bool,
}

/// What a seed is for; part of every derived seed.
#[derive(Clone, Copy)]
enum Stream {
    Task = 1,
    Layout = 2,
    Learning = 3,
}

/// Runs `spec`; `stored` is the snapshot a stored prior is read from.
pub fn execute(
    spec: &RunSpec,
    stored: Option<&PriorTable>,
    observer: impl FnMut(RunEvent) -> ControlFlow<()>,
) -> Result<RunOutcome, RunError> {
    execute_with(
        spec,
        stored.map(Snapshot::Table),
        Solving::default(),
        observer,
    )
}

/// Where a stored prior is read from.
#[derive(Clone, Copy, Debug)]
pub enum Snapshot<'a> {
    /// A domain's table, as the service keeps it.
    Table(&'a PriorTable),
    /// Solved policies counted densely, as the experiments learn their
    /// training priors. A run that reads its prior key by key, on floors of
    /// their size, reads them in place; any other reads the table they
    /// stand for, built once for all such runs.
    Dense(&'a DenseEvidence),
}

/// [`execute`], from any snapshot, solving tasks as `solving` says.
pub fn execute_with(
    spec: &RunSpec,
    stored: Option<Snapshot<'_>>,
    solving: Solving,
    mut observer: impl FnMut(RunEvent) -> ControlFlow<()>,
) -> Result<RunOutcome, RunError> {
    spec.validate()?;
    let own = SolvedTasks::new();
    let solver = solving.shared.unwrap_or(&own);
    let accumulate_solved = spec.lifelong && spec.accumulate == Accumulate::Solved;
    let in_place = match stored {
        Some(Snapshot::Dense(dense)) if reads_in_place(spec, dense) => Some(dense),
        _ => None,
    };
    // Only a stored prior reads the snapshot.
    let table = match stored {
        Some(Snapshot::Table(table)) => Some(table),
        Some(Snapshot::Dense(dense))
            if in_place.is_none() && matches!(spec.prior, PriorChoice::Stored { .. }) =>
        {
            Some(dense.table())
        }
        _ => None,
    };
    let start = match in_place {
        Some(dense) => Accumulated::Dense(Cow::Borrowed(dense)),
        None => Accumulated::new(spec, base_prior(spec, table)?),
    };
    let mut accumulated: Vec<Accumulated> = vec![start; spec.repeats];
    let fixed = Layout::fixed();
    let mut outcome = RunOutcome {
        tasks: Vec::new(),
        steps: 0,
        cancelled: false,
    };
    for task_index in 0..spec.tasks {
        let seed = |stream: Stream, repeat: usize| {
            derive_seed(
                spec.seed,
                &[stream as u64, repeat as u64, task_index as u64],
            )
        };
        let tasks: Vec<FactoryTask> = (0..spec.repeats)
            .map(|repeat| {
                let layout = match spec.environment {
                    Environment::Fixed => fixed.clone(),
                    Environment::Modified => {
                        Arc::new(Layout::modified(seed(Stream::Layout, repeat)))
                    }
                };
                let task = match &spec.task {
                    TaskChoice::Components(components) => Task::new(components).expect("validated"),
                    TaskChoice::Random { size } => Task::random(
                        *size,
                        &mut Xoshiro256PlusPlus::seed_from_u64(seed(Stream::Task, repeat)),
                    ),
                };
                FactoryTask::new(layout, task)
            })
            .collect();
        let priors: Vec<_> = tasks
            .iter()
            .zip(&accumulated)
            .map(|(task, accumulated)| match accumulated {
                Accumulated::Table(table) => source(spec, table).compile(task),
                Accumulated::Dense(evidence) => evidence.compile(task),
            })
            .collect();
        let mut learners = tasks
            .iter()
            .zip(&priors)
            .enumerate()
            .map(|(repeat, (task, prior))| {
                Qsap::new(
                    task.mdp(),
                    prior,
                    &spec.learner,
                    seed(Stream::Learning, repeat),
                )
            })
            .collect::<Result<Vec<_>, _>>()?;
        let mut curve = Vec::with_capacity(spec.learner.episodes);
        for episode in 1..=spec.learner.episodes {
            let returns: Vec<f64> = learners
                .iter_mut()
                .map(|learner| {
                    let stats = learner.run_episode();
                    outcome.steps += stats.steps;
                    stats.total_reward
                })
                .collect();
            let (mean, std) = mean_and_std(&returns);
            curve.push(Point {
                x: episode,
                mean,
                std,
                runs: returns.len(),
            });
            let event = RunEvent::Episode {
                task: task_index,
                episode,
                mean,
                std,
                steps: outcome.steps,
            };
            if observer(event).is_break() {
                outcome.cancelled = true;
                break;
            }
        }
        let solutions: Vec<_> = if accumulate_solved || !solving.skip_optimal_return {
            tasks
                .iter()
                .map(|t| solver.solve(t, spec.learner.gamma))
                .collect()
        } else {
            Vec::new()
        };
        outcome.tasks.push(TaskResult {
            components: tasks
                .iter()
                .map(|t| t.task().components().to_vec())
                .collect(),
            curve,
            optimal_return: (!solving.skip_optimal_return).then(|| {
                solutions.iter().map(|s| s.optimal_return()).sum::<f64>() / tasks.len() as f64
            }),
        });
        if outcome.cancelled {
            break;
        }
        let scheme = spec.scheme();
        let q: Vec<&QTable> = learners.iter().map(Qsap::q).collect();
        let policies = GreedyPolicies {
            tasks: &tasks,
            q: &q,
            initial_q: spec.learner.initial_q,
            scheme,
        };
        if observer(RunEvent::TaskFinished {
            task: task_index,
            policies,
        })
        .is_break()
        {
            outcome.cancelled = true;
            break;
        }
        if spec.lifelong {
            for (repeat, accumulated) in accumulated.iter_mut().enumerate() {
                let table = match accumulated {
                    Accumulated::Dense(evidence) => {
                        evidence
                            .to_mut()
                            .add_solved(&tasks[repeat], &solutions[repeat]);
                        continue;
                    }
                    Accumulated::Table(table) => table,
                };
                let entries = match spec.accumulate {
                    Accumulate::Solved => {
                        tasks[repeat].solved_policy_entries(&solutions[repeat], scheme)
                    }
                    Accumulate::Learned => policies.repeat(repeat),
                };
                table
                    .to_mut()
                    .add_policy(&entries, 1.0)
                    .expect("policies of the factory are valid");
            }
        }
    }
    Ok(outcome)
}

/// A repeat's prior, with the policies its lifelong run has added.
#[derive(Clone)]
enum Accumulated<'a> {
    Table(Cow<'a, PriorTable>),
    /// The table's counts held densely, where they can be: a lifelong run
    /// of solved policies on the fixed floor, read straight from a table
    /// that starts with no evidence, under a scheme with key groups; or a
    /// dense snapshot read in place.
    Dense(Cow<'a, DenseEvidence>),
}

impl<'a> Accumulated<'a> {
    fn new(spec: &RunSpec, base: Cow<'a, PriorTable>) -> Self {
        let scheme = spec.scheme();
        let dense = spec.lifelong
            && spec.accumulate == Accumulate::Solved
            && spec.environment == Environment::Fixed
            && base.key_count() == 0
            && matches!(source(spec, &base), PriorSource::Learned { .. });
        let evidence = dense.then(|| {
            DenseEvidence::new(
                scheme,
                Layout::fixed(),
                base.n_actions(),
                base.pseudocount(),
            )
        });
        match evidence.flatten() {
            Some(evidence) => Accumulated::Dense(Cow::Owned(evidence)),
            None => Accumulated::Table(base),
        }
    }
}

/// Whether `spec` can read `dense` in place: a run that does not add to its
/// prior (not lifelong) and reads the stored prior under `dense`'s scheme
/// key by key ([`PriorSource::Learned`]), on floors of `dense`'s size.
fn reads_in_place(spec: &RunSpec, dense: &DenseEvidence) -> bool {
    let floor_size = match spec.environment {
        Environment::Fixed => Layout::fixed().size(),
        Environment::Modified => Layout::modified_size(),
    };
    !spec.lifelong
        && matches!(spec.prior, PriorChoice::Stored { scheme } if scheme == dense.scheme())
        && reads_key_by_key(spec)
        && dense.n_actions() == N_ACTIONS
        && dense.floor_size() == floor_size
}

/// The prior every repeat starts from: the stored snapshot, which must be
/// the factory's, or the uniform one; borrowed until a lifelong run adds to
/// it, since a stored table can be large.
fn base_prior<'a>(
    spec: &RunSpec,
    stored: Option<&'a PriorTable>,
) -> Result<Cow<'a, PriorTable>, RunError> {
    match (spec.prior, stored) {
        (PriorChoice::Stored { .. }, None) => {
            Err(invalid("prior", "a stored prior needs a domain snapshot"))
        }
        (PriorChoice::Stored { .. }, Some(table)) if table.n_actions() != N_ACTIONS => {
            Err(invalid(
                "prior.domain",
                format!(
                    "has {} actions, the factory has {N_ACTIONS}",
                    table.n_actions()
                ),
            ))
        }
        (PriorChoice::Stored { .. }, Some(table)) => Ok(Cow::Borrowed(table)),
        _ => Ok(Cow::Owned(
            PriorTable::new(N_ACTIONS, &Pseudocount::Uniform(spec.pseudocount))
                .expect("pseudocount validated"),
        )),
    }
}

fn source<'a>(spec: &RunSpec, table: &'a PriorTable) -> PriorSource<'a> {
    let hand = |kind| PriorSource::Hand {
        kind,
        weight: spec.hand_weight,
        pseudocount: spec.pseudocount,
    };
    let scheme = spec.scheme();
    match spec.prior {
        PriorChoice::Uniform if !spec.lifelong => PriorSource::Uniform,
        PriorChoice::Expert => hand(HandPrior::Expert),
        PriorChoice::Incorrect => hand(HandPrior::Incorrect),
        _ if reads_key_by_key(spec) => PriorSource::Learned { table, scheme },
        _ => PriorSource::Pooled { table, scheme },
    }
}

/// Whether `spec`'s learned prior, stored or accumulated, is read key by key
/// ([`PriorSource::Learned`]) rather than with guarded exploration's pooled
/// backoff.
fn reads_key_by_key(spec: &RunSpec) -> bool {
    match spec.prior {
        PriorChoice::Uniform if !spec.lifelong => false,
        // Cells are the same places only on the fixed floor.
        PriorChoice::Uniform | PriorChoice::Stored { .. } => {
            !(spec.learner.exploration.pools() && spec.environment == Environment::Fixed)
        }
        PriorChoice::Expert | PriorChoice::Incorrect => false,
    }
}
