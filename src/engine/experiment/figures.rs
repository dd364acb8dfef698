//! The protocol of each figure, as orchestrations of [`run::execute`]: the
//! same code that runs a learning run on the service.

use std::ops::ControlFlow;

use foldhash::{HashMap, HashMapExt};
use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;
use rayon::prelude::*;

use super::{Figure, FigureData, Protocol, Settings};
use crate::engine::domain::{FactoryTask, KeyScheme, Layout, N_ACTIONS, SolvedTask, Task};
use crate::engine::learner::LearnerConfig;
use crate::engine::prior::{Key, PriorTable, Pseudocount, apply_update};
use crate::engine::run::{
    Accumulate, DenseEvidence, Environment, PriorChoice, RunEvent, RunOutcome, RunSpec, Snapshot,
    SolvedTasks, Solving, TaskChoice, TaskResult, execute_with,
};
use crate::engine::run::{Series, derive_seed};

pub(super) struct Context<'a> {
    pub figure: Figure,
    pub protocol: Protocol,
    pub learner: LearnerConfig,
    pub settings: &'a Settings,
    pub on_learning_run: &'a (dyn Fn() + Sync),
    pub solved: &'a SolvedTasks,
}

/// What a seed is for, so that streams never overlap.
#[derive(Clone, Copy)]
pub(super) enum Purpose {
    TrainingTasks = 1,
    TestTask = 2,
    Learning = 3,
    Layout = 4,
    Demonstration = 5,
}

impl Context<'_> {
    fn seed(&self, purpose: Purpose, index: u64) -> u64 {
        derive_seed(
            self.settings.seed,
            &[self.figure as u64, purpose as u64, index],
        )
    }

    pub(super) fn rng(&self, purpose: Purpose, index: u64) -> Xoshiro256PlusPlus {
        Xoshiro256PlusPlus::seed_from_u64(self.seed(purpose, index))
    }

    /// A single-repeat run of run `run` of the figure.
    fn spec(
        &self,
        environment: Environment,
        task: TaskChoice,
        prior: PriorChoice,
        run: usize,
    ) -> RunSpec {
        RunSpec {
            environment,
            task,
            prior,
            accumulate_scheme: self.settings.key_scheme,
            hand_weight: self.protocol.prior_tasks as f64,
            pseudocount: self.settings.pseudocount,
            repeats: 1,
            tasks: 1,
            lifelong: false,
            accumulate: Accumulate::Solved,
            learner: self.learner.clone(),
            seed: self.seed(Purpose::Learning, run as u64),
        }
    }

    /// Runs `spec`, solving its tasks for their optimal return only if
    /// `optimal_return` (only the lifelong figures plot it).
    fn execute(
        &self,
        spec: &RunSpec,
        stored: Option<Snapshot>,
        optimal_return: bool,
    ) -> RunOutcome {
        let observer = |event: RunEvent| {
            if let RunEvent::TaskFinished { .. } = event {
                (self.on_learning_run)();
            }
            ControlFlow::Continue(())
        };
        let solving = Solving {
            skip_optimal_return: !optimal_return,
            shared: Some(self.solved),
        };
        execute_with(spec, stored, solving, observer)
            .expect("run specs are built from validated settings")
    }

    /// One prior per scheme from the solved policies of `tasks`, each weighted
    /// 1: the counts eq. (5) gives, summed straight from the solutions
    /// without building each policy's entries.
    pub(super) fn learned_priors(
        &self,
        tasks: &[FactoryTask],
        schemes: &[KeyScheme],
    ) -> Vec<LearnedPrior> {
        let pseudocount = Pseudocount::Uniform(self.settings.pseudocount).to_vec(N_ACTIONS);
        let mut counts: Vec<TrainingCounts> = schemes
            .iter()
            .map(|&scheme| TrainingCounts::new(scheme, tasks, &pseudocount))
            .collect();
        // Solved in parallel, a few at a time, so that solutions never pile up.
        for chunk in tasks.chunks(2 * rayon::current_num_threads()) {
            let solved: Vec<_> = chunk
                .par_iter()
                .map(|task| self.solved.solve(task, self.learner.gamma))
                .collect();
            counts.par_iter_mut().for_each(|counts| {
                for (task, solved) in chunk.iter().zip(&solved) {
                    counts.add_solved(task, solved);
                }
            });
        }
        counts
            .into_iter()
            .map(|counts| match counts {
                TrainingCounts::Dense(dense) => LearnedPrior::Dense(dense),
                TrainingCounts::Hashed(_, evidence) => {
                    LearnedPrior::Table(self.table(evidence, tasks.len()))
                }
            })
            .collect()
    }

    /// The prior of `policies` policies' `evidence`, on the settings'
    /// pseudocount.
    pub(super) fn table(
        &self,
        evidence: impl IntoIterator<Item = (Key, Vec<f64>)>,
        policies: usize,
    ) -> PriorTable {
        let pseudocount = Pseudocount::Uniform(self.settings.pseudocount);
        PriorTable::from_evidence(N_ACTIONS, &pseudocount, evidence, policies as u64)
            .expect("pseudocount validated with the settings")
    }
}

/// A prior learned from training tasks' solved policies, kept as it was
/// counted.
pub(super) enum LearnedPrior {
    Dense(DenseEvidence),
    Table(PriorTable),
}

impl LearnedPrior {
    pub(super) fn snapshot(&self) -> Snapshot<'_> {
        match self {
            LearnedPrior::Dense(dense) => Snapshot::Dense(dense),
            LearnedPrior::Table(table) => Snapshot::Table(table),
        }
    }

    pub(super) fn into_table(self) -> PriorTable {
        match self {
            LearnedPrior::Dense(dense) => dense.into_table(),
            LearnedPrior::Table(table) => table,
        }
    }
}

/// The training policies' counts under one scheme: dense, with no key built
/// per state, where every task's floor has the first's size and the scheme
/// has key groups; else hashed per key.
enum TrainingCounts {
    Dense(DenseEvidence),
    Hashed(KeyScheme, Evidence),
}

impl TrainingCounts {
    fn new(scheme: KeyScheme, tasks: &[FactoryTask], pseudocount: &[f64]) -> Self {
        let size = |task: &FactoryTask| task.layout().size();
        let dense = tasks
            .first()
            .filter(|first| tasks.iter().all(|task| size(task) == size(first)))
            .and_then(|first| {
                DenseEvidence::new(
                    scheme,
                    first.shared_layout().clone(),
                    N_ACTIONS,
                    pseudocount,
                )
            });
        match dense {
            Some(dense) => TrainingCounts::Dense(dense),
            None => TrainingCounts::Hashed(scheme, Evidence::new()),
        }
    }

    fn add_solved(&mut self, task: &FactoryTask, solved: &SolvedTask) {
        match self {
            TrainingCounts::Dense(dense) => dense.add_solved(task, solved),
            TrainingCounts::Hashed(scheme, evidence) => {
                task.for_each_solved_key(solved, *scheme, |key, counts| {
                    add_counts(evidence, key, counts);
                });
            }
        }
    }
}

/// Summed weights per key and action, before the pseudocount.
pub(super) type Evidence = HashMap<Key, Vec<f64>>;

/// Eq. (5) with weight 1: `best` at `key`, each counted once.
pub(super) fn count(evidence: &mut Evidence, key: &Key, best: &[usize]) {
    with_counts(evidence, key, |counts| apply_update(counts, best, 1.0));
}

/// `added` summed into the evidence of `key`.
fn add_counts(evidence: &mut Evidence, key: &Key, added: &[f64]) {
    with_counts(evidence, key, |counts| {
        for (count, added) in counts.iter_mut().zip(added) {
            *count += added;
        }
    });
}

/// `update` applied to the evidence of `key`, which starts at zero.
fn with_counts(evidence: &mut Evidence, key: &Key, update: impl FnOnce(&mut [f64])) {
    match evidence.get_mut(key) {
        Some(counts) => update(counts),
        None => {
            let mut counts = vec![0.0; N_ACTIONS];
            update(&mut counts);
            evidence.insert(key.clone(), counts);
        }
    }
}

/// Learning curves per method from `(run, method) -> outcome` of one task.
pub(super) fn curves_by_method(
    cx: &Context,
    job: impl Fn(usize, usize) -> RunOutcome + Sync,
) -> FigureData {
    let methods = cx.figure.methods();
    let jobs: Vec<(usize, usize)> = (0..cx.protocol.runs)
        .flat_map(|run| (0..methods.len()).map(move |m| (run, m)))
        .collect();
    let outcomes: Vec<RunOutcome> = jobs.par_iter().map(|&(run, m)| job(run, m)).collect();
    let series = (0..methods.len())
        .map(|m| {
            let runs: Vec<Vec<f64>> = jobs
                .iter()
                .zip(&outcomes)
                .filter(|((_, method), _)| *method == m)
                .map(|(_, outcome)| outcome.tasks[0].curve.iter().map(|p| p.mean).collect())
                .collect();
            Series::from_runs(methods[m], 1, &runs)
        })
        .collect();
    FigureData {
        figure: cx.figure,
        protocol: cx.protocol,
        series,
        steps: outcomes.iter().map(|o| o.steps).sum(),
        selection: None,
    }
}

/// Figure 2: the fixed factory; uniform, a state prior learned from the solved
/// policies of `prior_tasks` random tasks, and the expert and incorrect priors
/// weighted as that many policies. Each run draws a new test task; its methods
/// share the test task and the learning seed.
pub(super) fn fig2(cx: &Context) -> FigureData {
    let training = cx.fixed_training_tasks();
    let scheme = cx.settings.key_scheme;
    let learned = cx.learned_priors(&training, &[scheme]).remove(0);
    let learned = learned.snapshot();
    let priors = [
        PriorChoice::Uniform,
        PriorChoice::Stored { scheme },
        PriorChoice::Expert,
        PriorChoice::Incorrect,
    ];
    curves_by_method(cx, |run, method| {
        cx.fixed_test_run(run, priors[method], Some(learned))
    })
}

impl Context<'_> {
    /// Figure 2's training tasks: `prior_tasks` random tasks on the fixed
    /// factory.
    pub(super) fn fixed_training_tasks(&self) -> Vec<FactoryTask> {
        let layout = Layout::fixed();
        let mut rng = self.rng(Purpose::TrainingTasks, 0);
        // Drawn in order from one generator, compiled in parallel.
        let tasks: Vec<Task> = (0..self.protocol.prior_tasks)
            .map(|_| Task::random(self.protocol.task_size, &mut rng))
            .collect();
        tasks
            .into_par_iter()
            .map(|task| FactoryTask::new(layout.clone(), task))
            .collect()
    }

    /// Run `run` of Figure 2's protocol: learning the run's own random test
    /// task on the fixed factory with `prior`.
    pub(super) fn fixed_test_run(
        &self,
        run: usize,
        prior: PriorChoice,
        stored: Option<Snapshot>,
    ) -> RunOutcome {
        let size = self.protocol.task_size;
        let test_task = Task::random(size, &mut self.rng(Purpose::TestTask, run as u64));
        let task = TaskChoice::Components(test_task.components().to_vec());
        self.execute(
            &self.spec(Environment::Fixed, task, prior, run),
            stored,
            false,
        )
    }
}

/// Figures 3 and 4: a sequence of `prior_tasks + 1` random tasks; task n is
/// learned from scratch and with the prior accumulated from the solved
/// policies of tasks 0..n. The point at x = n is the mean reward per episode
/// of learning task n; "optimal" is the return of task n's optimal policy.
pub(super) fn lifelong(cx: &Context) -> FigureData {
    let p = cx.protocol;
    let per_run: Vec<[RunOutcome; 2]> = (0..p.runs)
        .into_par_iter()
        .map(|run| {
            let from_scratch = RunSpec {
                tasks: p.prior_tasks + 1,
                ..cx.spec(
                    Environment::Fixed,
                    TaskChoice::Random { size: p.task_size },
                    PriorChoice::Uniform,
                    run,
                )
            };
            let accumulating = RunSpec {
                lifelong: true,
                ..from_scratch.clone()
            };
            // Both methods at once, so that a few runs still fill the cores.
            let (scratch, accumulated) = rayon::join(
                || cx.execute(&from_scratch, None, false),
                || cx.execute(&accumulating, None, true),
            );
            [scratch, accumulated]
        })
        .collect();
    let per_task = |value: &dyn Fn(&[RunOutcome; 2]) -> Vec<f64>| -> Vec<Vec<f64>> {
        per_run.iter().map(value).collect()
    };
    let uniform =
        per_task(&|[scratch, _]| scratch.tasks.iter().map(TaskResult::mean_reward).collect());
    let prior = per_task(&|[_, acc]| acc.tasks.iter().map(TaskResult::mean_reward).collect());
    let optimal = per_task(&|[_, acc]| {
        acc.tasks
            .iter()
            .map(|t| t.optimal_return.expect("asked for"))
            .collect()
    });
    let series = vec![
        Series::from_runs("uniform", 0, &uniform),
        Series::from_runs("prior", 0, &prior),
        Series::from_runs("optimal", 0, &optimal),
    ];
    let steps = per_run.iter().flatten().map(|o| o.steps).sum();
    FigureData {
        figure: cx.figure,
        protocol: p,
        series,
        steps,
        selection: None,
    }
}

/// The training tasks of Figure 6: `prior_tasks` random tasks, each on its
/// own modified layout.
pub(super) fn modified_training(cx: &Context) -> Vec<FactoryTask> {
    let p = cx.protocol;
    (0..p.prior_tasks as u64)
        .into_par_iter()
        .map(|i| {
            let layout = Layout::modified(cx.seed(Purpose::Layout, i));
            let task = Task::random(p.task_size, &mut cx.rng(Purpose::TrainingTasks, i));
            FactoryTask::new(layout.into(), task)
        })
        .collect()
}

/// A modified-factory run of a random task with `prior` read from `stored`.
pub(super) fn modified_run(
    cx: &Context,
    run: usize,
    prior: PriorChoice,
    stored: Option<Snapshot>,
) -> RunOutcome {
    let task = TaskChoice::Random {
        size: cx.protocol.task_size,
    };
    cx.execute(
        &cx.spec(Environment::Modified, task, prior, run),
        stored,
        false,
    )
}

/// Figure 6: the modified factory, a new layout per task. Priors under the
/// state key and phi1..phi4 are learned from the solved policies of
/// `prior_tasks` training tasks, each on its own layout; every run learns a
/// task on a fresh layout with each of them.
pub(super) fn fig6(cx: &Context) -> FigureData {
    let schemes = [
        KeyScheme::State,
        KeyScheme::Phi1,
        KeyScheme::Phi2,
        KeyScheme::Phi3,
        KeyScheme::Phi4,
    ];
    let tables = cx.learned_priors(&modified_training(cx), &schemes);
    curves_by_method(cx, |run, method| {
        let (prior, stored) = match method {
            0 => (PriorChoice::Uniform, None),
            m => (
                PriorChoice::Stored {
                    scheme: schemes[m - 1],
                },
                Some(tables[m - 1].snapshot()),
            ),
        };
        modified_run(cx, run, prior, stored)
    })
}
