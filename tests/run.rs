//! Learning runs through the library, as the service executes them.

use std::ops::ControlFlow;

use action_priors::engine::domain::KeyScheme;
use action_priors::engine::learner::LearnerConfig;
use action_priors::engine::run::{
    Accumulate, Environment, PriorChoice, RunError, RunEvent, RunSpec, TaskChoice, execute,
};

fn spec() -> RunSpec {
    RunSpec {
        environment: Environment::Fixed,
        task: TaskChoice::Random { size: 1 },
        prior: PriorChoice::Uniform,
        accumulate_scheme: KeyScheme::State,
        hand_weight: 35.0,
        pseudocount: 1.0,
        repeats: 3,
        tasks: 1,
        lifelong: false,
        accumulate: Accumulate::Solved,
        learner: LearnerConfig::paper(40),
        seed: 5,
    }
}

fn run_to_end(spec: &RunSpec) -> action_priors::engine::run::RunOutcome {
    execute(spec, None, |_| ControlFlow::Continue(())).unwrap()
}

#[test]
fn the_same_spec_gives_the_same_outcome() {
    assert_eq!(run_to_end(&spec()), run_to_end(&spec()));
}

#[test]
fn repeats_advance_in_lockstep_and_report_every_episode() {
    let mut episodes = Vec::new();
    let outcome = execute(&spec(), None, |event| {
        if let RunEvent::Episode { episode, .. } = event {
            episodes.push(episode);
        }
        ControlFlow::Continue(())
    })
    .unwrap();
    assert_eq!(episodes, (1..=40).collect::<Vec<_>>());
    let curve = &outcome.tasks[0].curve;
    assert_eq!(curve.len(), 40);
    assert!(curve.iter().all(|p| p.runs == 3));
}

#[test]
fn breaking_from_the_observer_cancels_the_run() {
    let outcome = execute(&spec(), None, |event| match event {
        RunEvent::Episode { episode: 7, .. } => ControlFlow::Break(()),
        _ => ControlFlow::Continue(()),
    })
    .unwrap();
    assert!(outcome.cancelled);
    assert_eq!(outcome.tasks[0].curve.len(), 7);
}

#[test]
fn a_lifelong_run_finishes_every_task_and_learns_cheaper_with_its_prior() {
    let from_scratch = RunSpec {
        tasks: 8,
        repeats: 2,
        ..spec()
    };
    let accumulating = RunSpec {
        lifelong: true,
        ..from_scratch.clone()
    };
    let mut finished = Vec::new();
    let lifelong = execute(&accumulating, None, |event| {
        if let RunEvent::TaskFinished { task, policies } = event {
            assert_eq!(policies.len(), 2);
            assert!((0..policies.len()).all(|r| !policies.repeat(r).is_empty()));
            finished.push(task);
        }
        ControlFlow::Continue(())
    })
    .unwrap();
    assert_eq!(finished, (0..8).collect::<Vec<_>>());
    let scratch = run_to_end(&from_scratch);
    // Same seed: the same tasks in the same order.
    let components = |o: &action_priors::engine::run::RunOutcome| -> Vec<_> {
        o.tasks.iter().map(|t| t.components.clone()).collect()
    };
    assert_eq!(components(&scratch), components(&lifelong));
    let late = |o: &action_priors::engine::run::RunOutcome| {
        o.tasks[4..].iter().map(|t| t.mean_reward()).sum::<f64>()
    };
    assert!(late(&lifelong) > late(&scratch));
}

#[test]
fn invalid_specs_name_the_field() {
    let field_of = |spec: RunSpec| match execute(&spec, None, |_| ControlFlow::Continue(())) {
        Err(RunError::Invalid { field, .. }) => field,
        other => panic!("{other:?}"),
    };
    assert_eq!(
        field_of(RunSpec {
            repeats: 0,
            ..spec()
        }),
        "repeats"
    );
    assert_eq!(
        field_of(RunSpec {
            task: TaskChoice::Random { size: 10 },
            ..spec()
        }),
        "task.random_size"
    );
    assert_eq!(
        field_of(RunSpec {
            task: TaskChoice::Components(vec![9]),
            ..spec()
        }),
        "task.components"
    );
    assert_eq!(
        field_of(RunSpec {
            prior: PriorChoice::Stored {
                scheme: KeyScheme::Phi3
            },
            ..spec()
        }),
        "prior"
    );
    assert_eq!(
        field_of(RunSpec {
            hand_weight: f64::NAN,
            ..spec()
        }),
        "hand_weight"
    );
}

#[test]
fn a_shared_solution_gives_the_policy_entries_and_optimal_return_of_value_iteration() {
    use action_priors::engine::domain::{FactoryTask, Layout, Task};
    use action_priors::engine::run::SolvedTasks;
    use action_priors::engine::solver::value_iteration;

    let solved_tasks = SolvedTasks::new();
    let layouts = [Layout::fixed(), std::sync::Arc::new(Layout::modified(3))];
    for layout in layouts {
        let task = FactoryTask::new(layout, Task::new(&[1, 4]).unwrap());
        let exact = value_iteration(task.mdp(), 0.99);
        let solved = solved_tasks.solve(&task, 0.99);
        assert_eq!(solved.optimal_return(), exact.optimal_return());
        for scheme in [KeyScheme::State, KeyScheme::Phi3] {
            let entries = task.policy_entries(&exact, scheme);
            assert_eq!(task.solved_policy_entries(&solved, scheme), entries);
        }
        // Asked again, the fixed factory's task is not solved again.
        let again = solved_tasks.solve(&task, 0.99);
        assert_eq!(
            std::sync::Arc::ptr_eq(&solved, &again),
            std::ptr::eq(task.layout(), &*Layout::fixed())
        );
    }
}

#[test]
fn a_tasks_solved_keys_sum_to_the_evidence_of_its_policy_entries_under_every_scheme() {
    use action_priors::engine::domain::{FactoryTask, Layout, N_ACTIONS, RichFeatures, Task};
    use action_priors::engine::prior::{Key, PriorTable, Pseudocount};
    use std::collections::HashMap;

    let subsets = [&[9][..], &[1, 2, 3, 4], &[0, 9, 10], &[11]].map(|features| {
        KeyScheme::RichSubset(RichFeatures::new(features.iter().copied()).unwrap())
    });
    let layouts = [Layout::fixed(), std::sync::Arc::new(Layout::modified(5))];
    for layout in layouts {
        let task = FactoryTask::new(layout, Task::new(&[2, 4, 7]).unwrap());
        let solved = task.solve(0.99);
        for scheme in KeyScheme::ALL.into_iter().chain(subsets) {
            let mut table = PriorTable::new(N_ACTIONS, &Pseudocount::Uniform(1.0)).unwrap();
            table
                .add_policy(&task.solved_policy_entries(&solved, scheme), 1.0)
                .unwrap();
            let mut summed: HashMap<Key, Vec<f64>> = HashMap::new();
            task.for_each_solved_key(&solved, scheme, |key, counts| {
                let sum = summed.entry(key.clone()).or_insert(vec![0.0; N_ACTIONS]);
                sum.iter_mut().zip(counts).for_each(|(s, c)| *s += c);
            });
            let expected: HashMap<Key, Vec<f64>> = table
                .evidence()
                .map(|(key, counts)| (key.clone(), counts.to_vec()))
                .collect();
            assert_eq!(summed, expected, "{}", scheme.name());
        }
    }
}

#[test]
fn a_dense_mdp_reads_back_every_reward_and_successor_it_was_given() {
    use action_priors::engine::mdp::{DenseMdp, Fixed};

    let rewards = vec![-1.0, -0.0, 0.0, 0.1 + 0.2, f64::MIN_POSITIVE, -1.0];
    let next = vec![1, 2, 0, 2, 2, 1];
    let mdp = DenseMdp::new(
        2,
        0,
        next.clone(),
        rewards.clone(),
        vec![false, false, true],
    );
    for (i, (&to, &reward)) in next.iter().zip(&rewards).enumerate() {
        let t = mdp.transition((i / 2) as u32, i % 2);
        assert_eq!(t.next, to);
        assert_eq!(t.reward.to_bits(), reward.to_bits());
        assert_eq!(t.terminal, to == 2);
        assert_eq!(mdp.transition_in(Fixed::<2>, (i / 2) as u32, i % 2), t);
    }
}

#[test]
fn a_run_from_dense_counts_is_the_run_from_the_table_they_stand_for() {
    use action_priors::engine::domain::{FactoryTask, Layout, N_ACTIONS, Task};
    use action_priors::engine::learner::Exploration;
    use action_priors::engine::run::{DenseEvidence, Snapshot, Solving, execute_with};

    let counted = |floors: &[std::sync::Arc<Layout>]| {
        let mut dense = DenseEvidence::new(
            KeyScheme::State,
            floors[0].clone(),
            N_ACTIONS,
            &[0.5; N_ACTIONS],
        )
        .unwrap();
        for (components, floor) in [&[0, 3][..], &[1, 4], &[2]]
            .into_iter()
            .zip(floors.iter().cycle())
        {
            let task = FactoryTask::new(floor.clone(), Task::new(components).unwrap());
            dense.add_solved(&task, &task.solve(0.99));
        }
        dense
    };
    let fixed = counted(&[Layout::fixed()]);
    let modified = counted(&[3, 4].map(|seed| std::sync::Arc::new(Layout::modified(seed))));
    let stored = RunSpec {
        prior: PriorChoice::Stored {
            scheme: KeyScheme::State,
        },
        pseudocount: 0.5,
        ..spec()
    };
    let pooled = RunSpec {
        learner: LearnerConfig {
            exploration: Exploration::POOLED,
            ..stored.learner.clone()
        },
        ..stored.clone()
    };
    let lifelong = RunSpec {
        lifelong: true,
        tasks: 2,
        ..stored.clone()
    };
    let on_modified_layouts = RunSpec {
        environment: Environment::Modified,
        ..stored.clone()
    };
    let cases = [
        (&stored, &fixed),
        (&pooled, &fixed),
        (&lifelong, &fixed),
        (&on_modified_layouts, &modified),
        (
            &RunSpec {
                environment: Environment::Modified,
                ..stored.clone()
            },
            &fixed,
        ),
        (&spec(), &fixed),
    ];
    for (spec, dense) in cases {
        let from_dense = execute_with(
            spec,
            Some(Snapshot::Dense(dense)),
            Solving::default(),
            |_| ControlFlow::Continue(()),
        );
        let from_table = execute(spec, Some(dense.table()), |_| ControlFlow::Continue(()));
        assert_eq!(from_dense.unwrap(), from_table.unwrap());
    }
}
