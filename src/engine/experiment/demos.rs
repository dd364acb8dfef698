//! Priors from demonstrations (beyond the paper's figures): on Figure 2's
//! protocol, a state prior counted from one noisy demonstration per training
//! task against the prior of the same tasks' full solved policies.

use foldhash::HashMapExt;
use rand::Rng;
use rayon::prelude::*;

use super::FigureData;
use super::figures::{Context, Evidence, LearnedPrior, Purpose, count, curves_by_method};
use crate::engine::domain::{FactoryTask, SolvedTask};
use crate::engine::mdp::StateId;
use crate::engine::run::PriorChoice;

/// The demonstrations' noise levels, one method each (after uniform and the
/// full policies), named `demos<noise>` in the CSV.
pub const NOISE_LEVELS: [f64; 4] = [0.0, 0.1, 0.3, 0.5];

/// One demonstration of a solved task: from the start state until the goal
/// (or `step_cap` steps), each step a uniformly random action with
/// probability `noise`, else one of the state's tied-best actions drawn
/// uniformly. Every (state, action) taken, in order.
pub fn demonstrate(
    task: &FactoryTask,
    solved: &SolvedTask,
    noise: f64,
    step_cap: u64,
    rng: &mut impl Rng,
) -> Vec<(StateId, usize)> {
    let mdp = task.mdp();
    let mut state = mdp.start();
    let mut steps = Vec::new();
    while !mdp.is_terminal(state) && (steps.len() as u64) < step_cap {
        let action = if rng.random::<f64>() < noise {
            rng.random_range(0..mdp.n_actions())
        } else {
            let best = solved.best_actions(state);
            best[rng.random_range(0..best.len())]
        };
        steps.push((state, action));
        state = mdp.step(state, action).0;
    }
    steps
}

/// Uniform, the prior of the training tasks' full policies, and a prior from
/// one demonstration of each training task per noise level, each step
/// counting 1 at its state's key for the action taken (per occurrence, as
/// SubmitTrajectory counts by default). The demonstrations of task i at
/// noise level l come from their own seed, whatever the threads.
pub(super) fn demos(cx: &Context) -> FigureData {
    let training = cx.fixed_training_tasks();
    let scheme = cx.settings.key_scheme;
    let mut priors = cx.learned_priors(&training, &[scheme]);
    let gamma = cx.learner.gamma;
    let demonstrated: Vec<_> = NOISE_LEVELS
        .par_iter()
        .enumerate()
        .map(|(level, &noise)| {
            let mut evidence = Evidence::new();
            for (i, task) in training.iter().enumerate() {
                let solved = cx.solved.solve(task, gamma);
                let index = (i * NOISE_LEVELS.len() + level) as u64;
                let mut rng = cx.rng(Purpose::Demonstration, index);
                let steps = demonstrate(task, &solved, noise, cx.learner.step_cap, &mut rng);
                for (state, action) in steps {
                    count(&mut evidence, &task.key(state, scheme), &[action]);
                }
            }
            LearnedPrior::Table(cx.table(evidence, training.len()))
        })
        .collect();
    priors.extend(demonstrated);
    curves_by_method(cx, |run, method| match method {
        0 => cx.fixed_test_run(run, PriorChoice::Uniform, None),
        m => cx.fixed_test_run(
            run,
            PriorChoice::Stored { scheme },
            Some(priors[m - 1].snapshot()),
        ),
    })
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_xoshiro::Xoshiro256PlusPlus;

    use super::*;
    use crate::engine::domain::{Layout, Task};

    fn task() -> FactoryTask {
        FactoryTask::new(Layout::fixed(), Task::new(&[2, 5]).unwrap())
    }

    #[test]
    fn a_noiseless_demonstration_earns_the_optimal_return_and_takes_only_best_actions() {
        let task = task();
        let solved = task.solve(0.99);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
        let steps = demonstrate(&task, &solved, 0.0, 100_000, &mut rng);
        let mut reward = 0.0;
        let mut state = task.mdp().start();
        for &(s, action) in &steps {
            assert_eq!(s, state);
            assert!(solved.best_actions(s).contains(&action));
            let (next, r) = task.mdp().step(s, action);
            reward += r;
            state = next;
        }
        assert!(task.mdp().is_terminal(state));
        assert!((reward - solved.optimal_return()).abs() < 1e-9);
    }

    #[test]
    fn a_noisy_demonstration_still_reaches_the_goal_and_is_reproducible_from_its_seed() {
        let task = task();
        let solved = task.solve(0.99);
        let run = |seed| {
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
            demonstrate(&task, &solved, 0.5, 100_000, &mut rng)
        };
        let steps = run(3);
        assert_eq!(steps, run(3));
        let &(last, action) = steps.last().unwrap();
        assert!(task.mdp().is_terminal(task.mdp().step(last, action).0));
        assert!(
            steps
                .iter()
                .any(|&(s, a)| !solved.best_actions(s).contains(&a))
        );
    }

    #[test]
    fn the_figure_names_one_method_per_noise_level() {
        let names: Vec<String> = NOISE_LEVELS.iter().map(|n| format!("demos{n}")).collect();
        assert_eq!(super::super::Figure::Demos.methods()[2..], names);
    }

    #[test]
    fn a_demonstration_stops_at_the_step_cap() {
        let task = task();
        let solved = task.solve(0.99);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        assert_eq!(demonstrate(&task, &solved, 1.0, 5, &mut rng).len(), 5);
    }
}
