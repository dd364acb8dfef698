//! Environment steps per second of epsilon-QSAP on the fixed factory with a
//! 4-component task, one thread, for the uniform, state and phi3 priors (and
//! the state prior under the boltzmann strategy), next to a plain
//! epsilon-greedy Q-learner with no prior measured in the same run
//! (first-index argmax, and ties broken at random as epsilon-QSAP breaks them).
//! Then the set-up of one learning run beside the run itself: compiling the
//! task, solving it, and compiling a state prior, each against 300 episodes
//! of learning with that prior.

use std::ops::ControlFlow;

use action_priors::engine::domain::{FactoryTask, KeyScheme, Layout, Task};
use action_priors::engine::learner::{Exploration, ExplorationPrior, LearnerConfig, QTable, learn};
use action_priors::engine::mdp::{DenseMdp, Dynamic};
use action_priors::engine::prior::{PriorTable, Pseudocount};
use action_priors::engine::run::PriorSource;
use action_priors::engine::solver::value_iteration;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

const EPISODES: usize = 300;
const SEED: u64 = 42;

fn config() -> LearnerConfig {
    LearnerConfig::paper(EPISODES)
}

/// Textbook epsilon-greedy Q-learning: uniform exploration, no prior table,
/// the greedy action the first of the best (`random_ties` false) or one of
/// them at random, which epsilon-QSAP does. The baseline the prior-guided
/// learner is compared with.
fn plain_q_learning(mdp: &DenseMdp, config: &LearnerConfig, seed: u64, random_ties: bool) -> u64 {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let mut q = QTable::new(mdp.n_states(), mdp.n_actions(), config.initial_q);
    let mut steps = 0;
    for episode in 0..config.episodes {
        let (epsilon, lr) = (config.epsilon.at(episode), config.learning_rate.at(episode));
        let mut state = mdp.start();
        for _ in 0..config.step_cap {
            let action = if rng.random::<f64>() < epsilon {
                rng.random_range(0..mdp.n_actions())
            } else {
                let row = q.row(state);
                let first =
                    (1..row.len()).fold(0, |best, a| if row[a] > row[best] { a } else { best });
                // The first-index baseline counts no ties.
                let ties = match random_ties {
                    true => row.iter().filter(|&&v| v == row[first]).count(),
                    false => 1,
                };
                if ties > 1 {
                    let pick = rng.random_range(0..ties);
                    (0..row.len())
                        .filter(|&a| row[a] == row[first])
                        .nth(pick)
                        .unwrap_or(first)
                } else {
                    first
                }
            };
            let (next, reward) = mdp.step(state, action);
            let terminal = mdp.is_terminal(next);
            q.update(
                Dynamic(mdp.n_actions()),
                state,
                action,
                reward,
                (!terminal).then_some(next),
                config.gamma,
                lr,
            );
            steps += 1;
            state = next;
            if terminal {
                break;
            }
        }
    }
    steps
}

fn learner_steps(c: &mut Criterion) {
    let layout = Layout::fixed();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(SEED);
    let task = FactoryTask::new(layout.clone(), Task::random(4, &mut rng));
    let (state_table, phi3_table) = priors_from_training_tasks(&layout, &mut rng);
    let config = config();

    let mut group = c.benchmark_group("env_steps_fixed_factory_4_components");
    group.sample_size(10);
    for (name, random_ties) in [
        ("plain_q_learning", false),
        ("plain_q_learning_random_ties", true),
    ] {
        let steps = plain_q_learning(task.mdp(), &config, SEED, random_ties);
        group.throughput(Throughput::Elements(steps));
        group.bench_function(name, |b| {
            b.iter(|| plain_q_learning(task.mdp(), &config, SEED, random_ties))
        });
    }

    let state = PriorSource::Learned {
        table: &state_table,
        scheme: KeyScheme::State,
    };
    let phi3 = PriorSource::Learned {
        table: &phi3_table,
        scheme: KeyScheme::Phi3,
    };
    // The last arm explores by the softmax of the shaped values (the
    // learner's step; the pooled key is the prior's compilation, not timed).
    let arms = [
        ("qsap_uniform", PriorSource::Uniform, Exploration::Paper),
        ("qsap_state", state, Exploration::Paper),
        ("qsap_phi3", phi3, Exploration::Paper),
        ("qsap_state_boltzmann", state, Exploration::BOLTZMANN),
    ];
    for (name, source, exploration) in arms {
        let prior: ExplorationPrior = source.compile(&task);
        let config = LearnerConfig {
            exploration,
            ..config.clone()
        };
        let run = || {
            learn(task.mdp(), &prior, &config, SEED, |_, _| {
                ControlFlow::Continue(())
            })
            .unwrap()
        };
        group.throughput(Throughput::Elements(run().total_steps()));
        group.bench_function(name, |b| b.iter(run));
    }
    group.finish();
}

fn set_up(c: &mut Criterion) {
    let layout = Layout::fixed();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(SEED);
    let components = Task::random(4, &mut rng);
    let (state_table, _) = priors_from_training_tasks(&layout, &mut rng);
    let task = FactoryTask::new(layout.clone(), components.clone());
    let source = PriorSource::Learned {
        table: &state_table,
        scheme: KeyScheme::State,
    };
    let prior = source.compile(&task);
    let config = config();

    let mut group = c.benchmark_group("set_up_fixed_factory_4_components");
    group.sample_size(10);
    group.bench_function("learn_300_episodes", |b| {
        b.iter(|| {
            learn(task.mdp(), &prior, &config, SEED, |_, _| {
                ControlFlow::Continue(())
            })
        })
    });
    group.bench_function("compile_task", |b| {
        b.iter(|| FactoryTask::new(layout.clone(), components.clone()))
    });
    group.bench_function("value_iteration", |b| {
        b.iter(|| value_iteration(task.mdp(), 0.99))
    });
    group.bench_function("compile_state_prior", |b| b.iter(|| source.compile(&task)));
    group.finish();
}

fn priors_from_training_tasks(
    layout: &std::sync::Arc<Layout>,
    rng: &mut Xoshiro256PlusPlus,
) -> (PriorTable, PriorTable) {
    let mut state = PriorTable::new(6, &Pseudocount::Uniform(1.0)).unwrap();
    let mut phi3 = state.clone();
    for _ in 0..35 {
        let task = FactoryTask::new(layout.clone(), Task::random(4, rng));
        let solution = value_iteration(task.mdp(), 0.99);
        state
            .add_policy(&task.policy_entries(&solution, KeyScheme::State), 1.0)
            .unwrap();
        phi3.add_policy(&task.policy_entries(&solution, KeyScheme::Phi3), 1.0)
            .unwrap();
    }
    (state, phi3)
}

criterion_group!(benches, learner_steps, set_up);
criterion_main!(benches);
