//! The protocol of each figure.

use std::ops::ControlFlow;
use std::sync::Arc;

use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;
use rayon::prelude::*;

use super::{Figure, FigureData, PriorSource, Protocol, Series, Settings, derive_seed};
use crate::domain::{FactoryTask, HandPrior, KeyScheme, Layout, N_ACTIONS, Task};
use crate::learner::{ExplorationPrior, LearnerConfig, learn};
use crate::prior::{Key, PriorTable, Pseudocount};
use crate::solver::value_iteration;

pub(super) struct Context<'a> {
    pub figure: Figure,
    pub protocol: Protocol,
    pub learner: LearnerConfig,
    pub settings: &'a Settings,
    pub on_learning_run: &'a (dyn Fn() + Sync),
}

/// What a seed is for, so that streams never overlap.
#[derive(Clone, Copy)]
enum Purpose {
    TrainingTasks = 1,
    TestTask = 2,
    Learning = 3,
    Layout = 4,
}

impl Context<'_> {
    fn seed(&self, purpose: Purpose, index: u64) -> u64 {
        derive_seed(
            self.settings.seed,
            &[self.figure as u64, purpose as u64, index],
        )
    }

    fn rng(&self, purpose: Purpose, index: u64) -> Xoshiro256PlusPlus {
        Xoshiro256PlusPlus::seed_from_u64(self.seed(purpose, index))
    }

    fn empty_prior(&self) -> PriorTable {
        PriorTable::new(N_ACTIONS, &Pseudocount::Uniform(self.settings.pseudocount))
            .expect("pseudocount validated with the settings")
    }

    /// Learns `task` with `prior`; returns the reward of every episode and the steps.
    fn learn(&self, task: &FactoryTask, prior: &ExplorationPrior, seed: u64) -> (Vec<f64>, u64) {
        let learned = learn(task.mdp(), prior, &self.learner, seed, |_, _| {
            ControlFlow::Continue(())
        })
        .expect("learner configuration validated with the settings");
        (self.on_learning_run)();
        let rewards = learned.episodes.iter().map(|e| e.total_reward).collect();
        (rewards, learned.total_steps())
    }

    /// The optimal policy of `task` read under each of `schemes`, and its return.
    fn solve(&self, task: &FactoryTask, schemes: &[KeyScheme]) -> (Vec<PolicyEntries>, f64) {
        let solution = value_iteration(task.mdp(), self.learner.gamma);
        let entries = schemes
            .iter()
            .map(|&s| task.policy_entries(&solution, s))
            .collect();
        (entries, solution.optimal_return())
    }

    /// One prior per scheme from the solved policies of `tasks`, each weighted 1.
    fn learned_priors(&self, tasks: &[FactoryTask], schemes: &[KeyScheme]) -> Vec<PriorTable> {
        let mut tables = vec![self.empty_prior(); schemes.len()];
        // Solved in parallel, a few at a time, so that entries never pile up.
        for chunk in tasks.chunks(2 * rayon::current_num_threads()) {
            let solved: Vec<_> = chunk.par_iter().map(|t| self.solve(t, schemes).0).collect();
            for entries in solved {
                for (table, entries) in tables.iter_mut().zip(entries) {
                    table
                        .add_policy(&entries, 1.0)
                        .expect("solved policies are valid");
                }
            }
        }
        tables
    }
}

type PolicyEntries = Vec<(Key, Vec<usize>)>;

/// Learning curves per method from `(run, method) -> (curve, steps)`.
fn curves_by_method(
    cx: &Context,
    job: impl Fn(usize, usize) -> (Vec<f64>, u64) + Sync,
) -> FigureData {
    let methods = cx.figure.methods();
    let jobs: Vec<(usize, usize)> = (0..cx.protocol.runs)
        .flat_map(|run| (0..methods.len()).map(move |m| (run, m)))
        .collect();
    let results: Vec<(Vec<f64>, u64)> = jobs.par_iter().map(|&(run, m)| job(run, m)).collect();
    let series = (0..methods.len())
        .map(|m| {
            let runs: Vec<Vec<f64>> = jobs
                .iter()
                .zip(&results)
                .filter(|((_, method), _)| *method == m)
                .map(|(_, (curve, _))| curve.clone())
                .collect();
            Series::from_runs(methods[m], 1, &runs)
        })
        .collect();
    FigureData {
        figure: cx.figure,
        protocol: cx.protocol,
        series,
        steps: results.iter().map(|(_, steps)| steps).sum(),
    }
}

/// Figure 2: the fixed factory; uniform, a state prior learned from the solved
/// policies of `prior_tasks` random tasks, and the expert and incorrect priors
/// weighted as that many policies. Each run draws a new test task; its methods
/// share the test task and the learning seed.
pub(super) fn fig2(cx: &Context) -> FigureData {
    let layout = Layout::fixed();
    let p = cx.protocol;
    let mut rng = cx.rng(Purpose::TrainingTasks, 0);
    let training: Vec<FactoryTask> = (0..p.prior_tasks)
        .map(|_| FactoryTask::new(layout.clone(), Task::random(p.task_size, &mut rng)))
        .collect();
    let scheme = cx.settings.key_scheme;
    let learned = cx.learned_priors(&training, &[scheme]).remove(0);
    let hand = |kind| PriorSource::Hand {
        kind,
        weight: p.prior_tasks as f64,
        pseudocount: cx.settings.pseudocount,
    };
    let sources = [
        PriorSource::Uniform,
        PriorSource::Learned {
            table: &learned,
            scheme,
        },
        hand(HandPrior::Expert),
        hand(HandPrior::Incorrect),
    ];
    curves_by_method(cx, |run, method| {
        let task_of_run = Task::random(p.task_size, &mut cx.rng(Purpose::TestTask, run as u64));
        let task = FactoryTask::new(layout.clone(), task_of_run);
        cx.learn(
            &task,
            &sources[method].compile(&task),
            cx.seed(Purpose::Learning, run as u64),
        )
    })
}

/// Figures 3 and 4: a sequence of `prior_tasks + 1` random tasks; task n is
/// learned from scratch and with the prior accumulated from the solved
/// policies of tasks 0..n. The point at x = n is the mean reward per episode
/// of learning task n; "optimal" is the return of task n's optimal policy.
pub(super) fn lifelong(cx: &Context) -> FigureData {
    let p = cx.protocol;
    let layout = Layout::fixed();
    let scheme = cx.settings.key_scheme;
    let per_run: Vec<([Vec<f64>; 3], u64)> = (0..p.runs)
        .into_par_iter()
        .map(|run| {
            let mut rng = cx.rng(Purpose::TrainingTasks, run as u64);
            let tasks: Vec<FactoryTask> = (0..=p.prior_tasks)
                .map(|_| FactoryTask::new(layout.clone(), Task::random(p.task_size, &mut rng)))
                .collect();
            // The priors depend on each other in sequence; the learning does not.
            let mut accumulated = cx.empty_prior();
            let mut priors = Vec::with_capacity(tasks.len());
            let mut optimal = Vec::with_capacity(tasks.len());
            for task in &tasks {
                priors.push(
                    PriorSource::Learned {
                        table: &accumulated,
                        scheme,
                    }
                    .compile(task),
                );
                let (mut entries, optimal_return) = cx.solve(task, &[scheme]);
                accumulated
                    .add_policy(&entries.remove(0), 1.0)
                    .expect("solved policies are valid");
                optimal.push(optimal_return);
            }
            let learned: Vec<(f64, f64, u64)> = (0..tasks.len())
                .into_par_iter()
                .map(|n| {
                    let seed = derive_seed(cx.seed(Purpose::Learning, run as u64), &[n as u64]);
                    let uniform = PriorSource::Uniform.compile(&tasks[n]);
                    let mean = |curve: &[f64]| curve.iter().sum::<f64>() / curve.len() as f64;
                    let (from_scratch, scratch_steps) = cx.learn(&tasks[n], &uniform, seed);
                    let (with_prior, prior_steps) = cx.learn(&tasks[n], &priors[n], seed);
                    (
                        mean(&from_scratch),
                        mean(&with_prior),
                        scratch_steps + prior_steps,
                    )
                })
                .collect();
            let uniform = learned.iter().map(|l| l.0).collect();
            let prior = learned.iter().map(|l| l.1).collect();
            ([uniform, prior, optimal], learned.iter().map(|l| l.2).sum())
        })
        .collect();
    let series = cx
        .figure
        .methods()
        .iter()
        .enumerate()
        .map(|(m, method)| {
            let runs: Vec<Vec<f64>> = per_run.iter().map(|(r, _)| r[m].clone()).collect();
            Series::from_runs(method, 0, &runs)
        })
        .collect();
    let steps = per_run.iter().map(|(_, steps)| steps).sum();
    FigureData {
        figure: cx.figure,
        protocol: p,
        series,
        steps,
    }
}

/// Figure 6: the modified factory, a new layout per task. Priors under the
/// state key and phi1..phi4 are learned from the solved policies of
/// `prior_tasks` training tasks, each on its own layout; every run learns a
/// task on a fresh layout with each of them.
pub(super) fn fig6(cx: &Context) -> FigureData {
    let p = cx.protocol;
    let schemes = [
        KeyScheme::State,
        KeyScheme::Phi1,
        KeyScheme::Phi2,
        KeyScheme::Phi3,
        KeyScheme::Phi4,
    ];
    let task_on_new_layout = |purpose, index: u64| {
        let layout = Arc::new(Layout::modified(
            cx.seed(Purpose::Layout, index * 2 + purpose as u64),
        ));
        let task = Task::random(p.task_size, &mut cx.rng(purpose, index));
        FactoryTask::new(layout, task)
    };
    let training: Vec<FactoryTask> = (0..p.prior_tasks as u64)
        .map(|i| task_on_new_layout(Purpose::TrainingTasks, i))
        .collect();
    let tables = cx.learned_priors(&training, &schemes);
    drop(training);
    curves_by_method(cx, |run, method| {
        let task = task_on_new_layout(Purpose::TestTask, run as u64);
        let source = match method {
            0 => PriorSource::Uniform,
            m => PriorSource::Learned {
                table: &tables[m - 1],
                scheme: schemes[m - 1],
            },
        };
        cx.learn(
            &task,
            &source.compile(&task),
            cx.seed(Purpose::Learning, run as u64),
        )
    })
}
