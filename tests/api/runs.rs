//! Learning runs over gRPC: the same curves as the library, cancellation, the
//! queue, restarts, contributions, snapshot isolation and bad requests.

use std::ops::ControlFlow;
use std::process::Command;

use action_priors::engine::domain::{FactoryTask, KeyScheme, Layout, Task};
use action_priors::engine::learner::LearnerConfig;
use action_priors::engine::prior::{Key, PriorTable, Pseudocount};
use action_priors::engine::run::{self, Accumulate, Environment, TaskChoice as LibraryTask};
use action_priors::engine::solver::value_iteration;
use action_priors::service::grpc::proto::runs_client::RunsClient;
use action_priors::service::grpc::proto::{
    self, CancelRunRequest, Domain, GetRunRequest, KeyKind, ListPoliciesRequest, ListRunsRequest,
    PriorChoice, PriorKind, Run, RunEvent, RunSpec, RunState, TaskChoice, TaskComponents,
    WatchRunRequest, task_choice,
};
use tonic::Code;
use tonic::transport::Channel;

use crate::helpers::{TestApp, spawn_app};

const FACTORY: &str = "factory";
const COMPONENTS: [u32; 4] = [1, 4, 6, 9];

pub(crate) fn runs(app: &TestApp) -> RunsClient<Channel> {
    RunsClient::new(app.channel.clone())
}

/// A domain for the factory's priors under `scheme`.
fn factory_domain(name: &str, scheme: KeyScheme) -> Domain {
    Domain {
        name: name.into(),
        actions: ["north", "south", "east", "west", "procure", "assemble"]
            .map(String::from)
            .to_vec(),
        key_kind: match scheme.key_kind() {
            action_priors::engine::prior::KeyKind::State => KeyKind::State,
            action_priors::engine::prior::KeyKind::Observation => KeyKind::Observation,
        }
        .into(),
        key_scheme: scheme.name().into(),
        ..Default::default()
    }
}

/// Submits the solved policy of the fixed-factory task `components` (0-based).
async fn submit_solved(app: &TestApp, id: &str, components: &[u8]) {
    let task = FactoryTask::new(Layout::fixed(), Task::new(components).unwrap());
    let solution = value_iteration(task.mdp(), 0.99);
    let entries = task
        .policy_entries(&solution, KeyScheme::State)
        .into_iter()
        .map(|(key, best)| proto::PolicyEntry {
            key: Some(proto::Key { values: key.0 }),
            best_actions: best.into_iter().map(|a| a as u32).collect(),
            q_values: Vec::new(),
        })
        .collect();
    app.submit(proto::SubmitPolicyRequest {
        domain: FACTORY.into(),
        policy_id: id.into(),
        entries,
        ..Default::default()
    })
    .await
    .unwrap();
}

/// A server with the `factory` domain holding three solved policies.
async fn spawn_app_with_factory_prior() -> TestApp {
    let app = spawn_app().await;
    app.create_domain(factory_domain(FACTORY, KeyScheme::State))
        .await
        .unwrap();
    for (id, task) in [("a", &[0u8, 3][..]), ("b", &[5, 8]), ("c", &[1, 3])] {
        submit_solved(&app, id, task).await;
    }
    app
}

/// The domain's prior exactly as stored, as a run's snapshot holds it.
async fn snapshot(app: &TestApp) -> (u64, PriorTable) {
    let (record, priors) = app.state(FACTORY).await;
    let evidence = priors
        .into_iter()
        .map(|p| (Key(p.key.unwrap().values), p.evidence));
    let table = PriorTable::from_evidence(
        6,
        &Pseudocount::Uniform(record.pseudocount.unwrap()),
        evidence,
        record.policy_count,
    )
    .unwrap();
    (record.version, table)
}

pub(crate) fn prior(kind: PriorKind, domain: &str, scheme: &str) -> Option<PriorChoice> {
    Some(PriorChoice {
        kind: kind.into(),
        domain: domain.into(),
        key_scheme: scheme.into(),
    })
}

/// A quick fig2-style run on the fixed factory: the four components given.
pub(crate) fn quick_spec(prior: Option<PriorChoice>) -> RunSpec {
    RunSpec {
        environment: proto::Environment::Fixed.into(),
        task: Some(TaskChoice {
            kind: Some(task_choice::Kind::Components(TaskComponents {
                components: COMPONENTS.to_vec(),
            })),
        }),
        prior,
        episodes: 25,
        repeats: 2,
        step_cap: Some(3000),
        seed: 11,
        ..Default::default()
    }
}

/// The library's spec of `quick_spec`, with the service's documented defaults.
pub(crate) fn quick_library_spec(prior: run::PriorChoice) -> run::RunSpec {
    run::RunSpec {
        environment: Environment::Fixed,
        task: LibraryTask::Components(COMPONENTS.iter().map(|&c| c as u8 - 1).collect()),
        prior,
        accumulate_scheme: KeyScheme::State,
        hand_weight: 35.0,
        pseudocount: 1.0,
        repeats: 2,
        tasks: 1,
        lifelong: false,
        accumulate: Accumulate::Solved,
        learner: LearnerConfig {
            step_cap: 3000,
            ..LearnerConfig::paper(25)
        },
        seed: 11,
    }
}

/// A run long enough to be caught running, yet bounded (at most 10^7
/// steps) should a failing test leave it running.
pub(crate) fn long_spec() -> RunSpec {
    RunSpec {
        episodes: 50_000,
        repeats: 1,
        step_cap: Some(200),
        ..quick_spec(prior(PriorKind::Uniform, "", ""))
    }
}

pub(crate) async fn start(app: &TestApp, spec: RunSpec) -> Run {
    runs(app).start_run(spec).await.unwrap().into_inner()
}

pub(crate) async fn get(app: &TestApp, id: &str) -> Run {
    let request = GetRunRequest { id: id.into() };
    runs(app).get_run(request).await.unwrap().into_inner()
}

pub(crate) async fn cancel(app: &TestApp, id: &str) -> Run {
    let request = CancelRunRequest { id: id.into() };
    runs(app).cancel_run(request).await.unwrap().into_inner()
}

/// Watches the run until `stop` holds for an event (or the stream ends);
/// returns the events seen.
pub(crate) async fn watch_until(
    app: &TestApp,
    id: &str,
    stop: impl Fn(&RunEvent) -> bool,
) -> Vec<RunEvent> {
    let request = WatchRunRequest { id: id.into() };
    let mut stream = runs(app).watch_run(request).await.unwrap().into_inner();
    let mut events = Vec::new();
    while let Some(event) = stream.message().await.unwrap() {
        let done = stop(&event);
        events.push(event);
        if done {
            break;
        }
    }
    events
}

/// Waits for the run to end and returns it.
pub(crate) async fn finish(app: &TestApp, id: &str) -> Run {
    let events = watch_until(app, id, |_| false).await;
    let last = events.last().expect("a final event");
    assert!(
        ![RunState::Queued, RunState::Running].contains(&last.state()),
        "{last:?}"
    );
    get(app, id).await
}

/// The library's curve, as (episode, mean bits, std bits) per task.
pub(crate) fn library_curve(
    spec: &run::RunSpec,
    snapshot: Option<&PriorTable>,
) -> Vec<Vec<(u32, u64, u64)>> {
    let outcome = run::execute(spec, snapshot, |_| ControlFlow::Continue(())).unwrap();
    outcome
        .tasks
        .iter()
        .map(|t| {
            t.curve
                .iter()
                .map(|p| (p.x as u32, p.mean.to_bits(), p.std.to_bits()))
                .collect()
        })
        .collect()
}

pub(crate) fn curve(run: &Run) -> Vec<Vec<(u32, u64, u64)>> {
    run.tasks
        .iter()
        .map(|t| {
            t.points
                .iter()
                .map(|p| (p.episode, p.mean.to_bits(), p.std.to_bits()))
                .collect()
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_run_over_grpc_gives_exactly_the_curve_of_the_library_run() {
    let app = spawn_app_with_factory_prior().await;
    let (version, table) = snapshot(&app).await;

    let stored = start(
        &app,
        quick_spec(prior(PriorKind::Stored, FACTORY, "factory.state")),
    )
    .await;
    let uniform = start(&app, quick_spec(prior(PriorKind::Uniform, "", ""))).await;
    let stored = finish(&app, &stored.id).await;
    let uniform = finish(&app, &uniform.id).await;

    assert_eq!(stored.state(), RunState::Finished);
    assert_eq!(stored.domain_version, Some(version));
    let scheme = KeyScheme::State;
    let expected = library_curve(
        &quick_library_spec(run::PriorChoice::Stored { scheme }),
        Some(&table),
    );
    assert_eq!(curve(&stored), expected);
    assert_eq!(
        curve(&uniform),
        library_curve(&quick_library_spec(run::PriorChoice::Uniform), None)
    );
    assert_eq!(uniform.domain_version, None);
    assert_ne!(curve(&stored), curve(&uniform));

    let task = &stored.tasks[0];
    assert_eq!(task.components.len(), 2);
    assert_eq!(task.components[0].components, COMPONENTS);
    assert!(task.optimal_return.is_some());
    assert_eq!(stored.optimal_return, task.optimal_return);
    assert!(stored.steps > 0 && stored.started.is_some() && stored.finished.is_some());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancelling_a_run_in_the_middle_keeps_its_partial_curve() {
    let app = spawn_app().await;
    // Repeats slow it without adding points: 50,000 converged episodes alone
    // can end before the cancel arrives.
    let spec = RunSpec {
        repeats: 20,
        ..long_spec()
    };
    let run = start(&app, spec).await;
    watch_until(&app, &run.id, |e| e.episode >= 5).await;

    let cancelled = cancel(&app, &run.id).await;

    assert_eq!(cancelled.state(), RunState::Cancelled);
    let points = cancelled.tasks[0].points.len();
    assert!((5..50_000).contains(&points), "{points} points");
    assert!(cancelled.finished.is_some());
    // Cancelling a run that has ended changes nothing.
    assert_eq!(cancel(&app, &run.id).await, cancelled);
    let events = watch_until(&app, &run.id, |_| false).await;
    assert_eq!(events.len(), 1);
    assert_eq!(events[0].state(), RunState::Cancelled);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn runs_beyond_the_pool_wait_in_a_fifo_queue() {
    let app = spawn_app().await;
    let first = start(&app, long_spec()).await;
    let second = start(&app, quick_spec(prior(PriorKind::Uniform, "", ""))).await;
    let third = start(&app, quick_spec(prior(PriorKind::Expert, "", ""))).await;

    assert_eq!(first.state(), RunState::Running);
    assert_eq!(
        (second.state(), second.queue_position),
        (RunState::Queued, 1)
    );
    assert_eq!((third.state(), third.queue_position), (RunState::Queued, 2));
    let events = watch_until(&app, &second.id, |_| true).await;
    assert_eq!(
        (events[0].state(), events[0].queue_position),
        (RunState::Queued, 1)
    );

    let first = cancel(&app, &first.id).await;
    let second = finish(&app, &second.id).await;
    let third = finish(&app, &third.id).await;

    assert_eq!(second.state(), RunState::Finished);
    assert_eq!(third.state(), RunState::Finished);
    let millis = |t: &Option<prost_types::Timestamp>| {
        let t = t.unwrap();
        t.seconds * 1000 + i64::from(t.nanos) / 1_000_000
    };
    assert!(millis(&second.started) >= millis(&first.finished));
    assert!(millis(&third.started) >= millis(&second.finished));
    let listed = runs(&app)
        .list_runs(ListRunsRequest {})
        .await
        .unwrap()
        .into_inner()
        .runs;
    let ids: Vec<&str> = listed.iter().map(|r| r.id.as_str()).collect();
    assert_eq!(ids, [&first.id, &second.id, &third.id]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn after_a_restart_finished_runs_remain_and_in_flight_ones_are_interrupted() {
    let app = spawn_app().await;
    let finished = start(&app, quick_spec(prior(PriorKind::Uniform, "", ""))).await;
    let finished = finish(&app, &finished.id).await;
    let in_flight = start(&app, long_spec()).await;
    let queued = start(&app, long_spec()).await;
    watch_until(&app, &in_flight.id, |e| e.episode >= 1).await;

    let app = app.restart().await;

    assert_eq!(get(&app, &finished.id).await, finished);
    let interrupted = get(&app, &in_flight.id).await;
    assert_eq!(interrupted.state(), RunState::Interrupted);
    assert!(!interrupted.tasks[0].points.is_empty());
    assert_eq!(get(&app, &queued.id).await.state(), RunState::Interrupted);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lifelong_run_contributes_one_policy_per_task_and_a_retry_starts_nothing() {
    let app = spawn_app().await;
    app.create_domain(factory_domain(FACTORY, KeyScheme::Phi3))
        .await
        .unwrap();
    let spec = RunSpec {
        task: Some(TaskChoice {
            kind: Some(task_choice::Kind::RandomSize(1)),
        }),
        tasks: 3,
        repeats: 1,
        lifelong: true,
        contribute_to: FACTORY.into(),
        request_id: "lifelong-1".into(),
        ..quick_spec(prior(PriorKind::Uniform, "", "phi3"))
    };

    let run = start(&app, spec.clone()).await;
    let run = finish(&app, &run.id).await;
    let retried = start(&app, spec.clone()).await;

    assert_eq!(run.state(), RunState::Finished);
    assert_eq!(run.tasks.len(), 3);
    assert_eq!(retried, run);
    let policies = app
        .priors
        .clone()
        .list_policies(ListPoliciesRequest {
            domain: FACTORY.into(),
        })
        .await
        .unwrap()
        .into_inner()
        .policies;
    let ids: Vec<String> = policies.into_iter().map(|p| p.policy_id).collect();
    let expected: Vec<String> = (0..3)
        .map(|n| format!("run-{}/task-{n}/repeat-0", run.id))
        .collect();
    assert_eq!(ids, expected);
    let listed = runs(&app).list_runs(ListRunsRequest {}).await.unwrap();
    assert_eq!(listed.into_inner().runs.len(), 1);

    let other = RunSpec { seed: 12, ..spec };
    let status = runs(&app).start_run(other).await.unwrap_err();
    assert_eq!(status.code(), Code::AlreadyExists, "{status:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_run_reads_the_domain_version_it_was_started_at() {
    let app = spawn_app_with_factory_prior().await;
    let (version, table) = snapshot(&app).await;
    let blocker = start(&app, long_spec()).await;
    let run = start(&app, quick_spec(prior(PriorKind::Stored, FACTORY, "state"))).await;
    assert_eq!(run.state(), RunState::Queued);

    submit_solved(&app, "submitted-while-queued", &[2, 7]).await;
    cancel(&app, &blocker.id).await;
    let run = finish(&app, &run.id).await;

    assert!(app.get_domain(FACTORY).await.unwrap().version > version);
    assert_eq!(run.domain_version, Some(version));
    let scheme = KeyScheme::State;
    let expected = library_curve(
        &quick_library_spec(run::PriorChoice::Stored { scheme }),
        Some(&table),
    );
    assert_eq!(curve(&run), expected);
}

#[tokio::test]
async fn every_bad_request_gets_a_clear_status() {
    let app = spawn_app_with_factory_prior().await;
    let mut grid = factory_domain("grid6", KeyScheme::State);
    grid.actions.pop();
    app.create_domain(grid).await.unwrap();
    let uniform = || quick_spec(prior(PriorKind::Uniform, "", ""));
    let stored = |domain: &str, scheme: &str| quick_spec(prior(PriorKind::Stored, domain, scheme));
    let schedule = |value| proto::Schedule {
        kind: Some(proto::schedule::Kind::Constant(value)),
    };
    let components = |components: Vec<u32>| {
        Some(TaskChoice {
            kind: Some(task_choice::Kind::Components(TaskComponents { components })),
        })
    };
    let cases: Vec<(RunSpec, Code, &str)> = vec![
        (
            stored("nowhere", "state"),
            Code::NotFound,
            "prior.domain: domain nowhere not found",
        ),
        (
            stored(FACTORY, "phi3"),
            Code::FailedPrecondition,
            "key scheme",
        ),
        (
            stored("grid6", "state"),
            Code::FailedPrecondition,
            "5 actions",
        ),
        (
            RunSpec {
                contribute_to: "nowhere".into(),
                ..uniform()
            },
            Code::NotFound,
            "contribute_to: domain nowhere not found",
        ),
        (
            RunSpec {
                contribute_to: FACTORY.into(),
                ..quick_spec(prior(PriorKind::Uniform, "", "phi1"))
            },
            Code::FailedPrecondition,
            "contribute_to",
        ),
        (
            RunSpec {
                episodes: 1_000_000,
                repeats: 1000,
                ..uniform()
            },
            Code::InvalidArgument,
            "--max-run-steps",
        ),
        (
            RunSpec {
                environment: 0,
                ..uniform()
            },
            Code::InvalidArgument,
            "environment",
        ),
        (
            quick_spec(prior(PriorKind::Unspecified, "", "")),
            Code::InvalidArgument,
            "prior.kind",
        ),
        (quick_spec(None), Code::InvalidArgument, "prior"),
        (
            stored(FACTORY, ""),
            Code::InvalidArgument,
            "prior.key_scheme",
        ),
        (
            stored(FACTORY, "factory.nope"),
            Code::InvalidArgument,
            "prior.key_scheme",
        ),
        (
            quick_spec(prior(PriorKind::Expert, FACTORY, "")),
            Code::InvalidArgument,
            "prior.domain",
        ),
        (
            RunSpec {
                episodes: 0,
                ..uniform()
            },
            Code::InvalidArgument,
            "episodes",
        ),
        (
            RunSpec {
                repeats: 0,
                ..uniform()
            },
            Code::InvalidArgument,
            "repeats",
        ),
        (
            RunSpec {
                repeats: 1001,
                ..uniform()
            },
            Code::InvalidArgument,
            "repeats",
        ),
        (
            RunSpec {
                tasks: 1001,
                ..uniform()
            },
            Code::InvalidArgument,
            "tasks",
        ),
        (
            RunSpec {
                episodes: 600_000,
                tasks: 2,
                step_cap: Some(1),
                ..uniform()
            },
            Code::InvalidArgument,
            "episodes x tasks",
        ),
        (
            RunSpec {
                accumulate: 7,
                ..uniform()
            },
            Code::InvalidArgument,
            "accumulate",
        ),
        (
            RunSpec {
                request_id: "x".repeat(129),
                ..uniform()
            },
            Code::InvalidArgument,
            "request_id",
        ),
        (
            RunSpec {
                step_cap: Some(0),
                ..uniform()
            },
            Code::InvalidArgument,
            "step_cap",
        ),
        (
            RunSpec {
                task: None,
                ..uniform()
            },
            Code::InvalidArgument,
            "task",
        ),
        (
            RunSpec {
                task: components(vec![0]),
                ..uniform()
            },
            Code::InvalidArgument,
            "task.components",
        ),
        (
            RunSpec {
                task: components(vec![10]),
                ..uniform()
            },
            Code::InvalidArgument,
            "task.components",
        ),
        (
            RunSpec {
                task: components(vec![2, 2]),
                ..uniform()
            },
            Code::InvalidArgument,
            "task.components",
        ),
        (
            RunSpec {
                task: components(vec![]),
                ..uniform()
            },
            Code::InvalidArgument,
            "task.components",
        ),
        (
            RunSpec {
                task: Some(TaskChoice {
                    kind: Some(task_choice::Kind::RandomSize(10)),
                }),
                ..uniform()
            },
            Code::InvalidArgument,
            "task.random_size",
        ),
        (
            RunSpec {
                learner: Some(proto::LearnerSettings {
                    epsilon: Some(schedule(1.5)),
                    ..Default::default()
                }),
                ..uniform()
            },
            Code::InvalidArgument,
            "learner.epsilon",
        ),
        (
            RunSpec {
                learner: Some(proto::LearnerSettings {
                    learning_rate: Some(schedule(-0.1)),
                    ..Default::default()
                }),
                ..uniform()
            },
            Code::InvalidArgument,
            "learner.learning_rate",
        ),
        (
            RunSpec {
                learner: Some(proto::LearnerSettings {
                    gamma: Some(1.0),
                    ..Default::default()
                }),
                ..uniform()
            },
            Code::InvalidArgument,
            "learner.gamma",
        ),
        (
            RunSpec {
                hand_weight: Some(f64::NAN),
                ..uniform()
            },
            Code::InvalidArgument,
            "hand_weight",
        ),
        (
            RunSpec {
                contribute_to: "Bad Name".into(),
                ..uniform()
            },
            Code::InvalidArgument,
            "contribute_to",
        ),
    ];
    for (spec, code, needle) in cases {
        let status = runs(&app).start_run(spec.clone()).await.unwrap_err();
        assert_eq!(status.code(), code, "{spec:?}: {status:?}");
        assert!(
            status.message().contains(needle),
            "{needle:?} not in {status:?}"
        );
    }

    let unknown = runs(&app)
        .get_run(GetRunRequest { id: "0123".into() })
        .await
        .unwrap_err();
    assert_eq!(unknown.code(), Code::NotFound);
    let request = CancelRunRequest { id: "0123".into() };
    let unknown = runs(&app).cancel_run(request).await.unwrap_err();
    assert_eq!(unknown.code(), Code::NotFound);
    let request = WatchRunRequest { id: "0123".into() };
    let unknown = runs(&app).watch_run(request).await.unwrap_err();
    assert_eq!(unknown.code(), Code::NotFound);
    let listed = runs(&app).list_runs(ListRunsRequest {}).await.unwrap();
    assert!(listed.into_inner().runs.is_empty());
}

#[tokio::test]
async fn a_domain_with_six_actions_named_or_ordered_otherwise_is_refused_for_a_factory_run() {
    let app = spawn_app().await;
    let with_actions = |name: &str, actions: [&str; 6]| Domain {
        actions: actions.map(String::from).to_vec(),
        ..factory_domain(name, KeyScheme::State)
    };
    let reordered = ["south", "north", "east", "west", "procure", "assemble"];
    let renamed = ["north", "south", "east", "west", "pick", "assemble"];
    for domain in [
        with_actions("reordered", reordered),
        with_actions("renamed", renamed),
    ] {
        app.create_domain(domain).await.unwrap();
    }
    let before = (app.state("reordered").await, app.state("renamed").await);

    let cases = [
        ("reordered", "action 0 is \"south\", not \"north\""),
        ("renamed", "action 4 is \"pick\", not \"procure\""),
    ];
    for (domain, difference) in cases {
        let read = quick_spec(prior(PriorKind::Stored, domain, "state"));
        let written = RunSpec {
            contribute_to: domain.into(),
            ..quick_spec(prior(PriorKind::Uniform, "", ""))
        };
        for (spec, field) in [(read, "prior.domain"), (written, "contribute_to")] {
            let status = runs(&app).start_run(spec).await.unwrap_err();
            assert_eq!(status.code(), Code::FailedPrecondition, "{status:?}");
            for needle in [field, difference] {
                assert!(
                    status.message().contains(needle),
                    "{needle:?} not in {status:?}"
                );
            }
        }
    }

    let after = (app.state("reordered").await, app.state("renamed").await);
    assert_eq!(after, before);
    let listed = runs(&app).list_runs(ListRunsRequest {}).await.unwrap();
    assert!(listed.into_inner().runs.is_empty());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_cli_starts_watches_summarizes_and_plots_a_run_numbering_components_as_given() {
    let app = spawn_app().await;
    let dir = tempfile::tempdir().unwrap();
    let plot = dir.path().join("out.svg");
    let (url, plot_path) = (app.url(), plot.clone());

    let (id, watched, summary, json, missing) = tokio::task::spawn_blocking(move || {
        let run_cli = |args: &[&str]| {
            Command::new(env!("CARGO_BIN_EXE_action-priors"))
                .args(args)
                .args(["--server", &url])
                .output()
                .unwrap()
        };
        let cli = |args: &[&str]| {
            let output = run_cli(args);
            let stderr = String::from_utf8_lossy(&output.stderr);
            assert!(output.status.success(), "{args:?}: {stderr}");
            String::from_utf8(output.stdout).unwrap()
        };
        let id = cli(&[
            "run",
            "start",
            "--environment",
            "fixed",
            "--components",
            "1,4",
            "--prior",
            "uniform",
            "--episodes",
            "20",
            "--repeats",
            "2",
            "--step-cap",
            "2000",
            "--seed",
            "3",
        ])
        .trim()
        .to_owned();
        let watched = cli(&["run", "watch", &id]);
        let summary = cli(&["run", "get", &id, "--plot", plot_path.to_str().unwrap()]);
        let json = cli(&["run", "get", &id, "--json"]);
        let missing = run_cli(&["run", "get", "no-such-run"]);
        (id, watched, summary, json, missing)
    })
    .await
    .unwrap();

    let run = get(&app, &id).await;
    assert_eq!(run.state(), RunState::Finished);
    assert_eq!(run.tasks[0].points.len(), 20);
    // Not a terminal: one line per progress event, then the final state.
    let (last, events) = watched
        .trim_end()
        .lines()
        .collect::<Vec<_>>()
        .split_last()
        .map(|(l, e)| (*l, e.to_vec()))
        .unwrap();
    assert_eq!(last, "finished", "{watched}");
    assert!(!events.is_empty(), "{watched}");
    for line in &events {
        assert!(
            line.contains(" task 1/1 episode ") && line.contains(" return "),
            "{line}"
        );
    }
    assert!(
        events.last().unwrap().contains("episode 20/20"),
        "{watched}"
    );

    assert!(summary.lines().count() < 10, "{summary}");
    for part in [
        format!("run {id}: finished"),
        "components 1,4".to_owned(),
        "task 1: components 1,4; return ".to_owned(),
        format!("steps: {}", run.steps),
    ] {
        assert!(summary.contains(&part), "{part:?} not in {summary}");
    }

    let record: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(record["id"], id.as_str());
    assert_eq!(record["state"], "Finished");
    assert_eq!(
        record["definition"]["spec"]["task"]["Components"],
        serde_json::json!([1, 4])
    );
    assert_eq!(
        record["tasks"][0]["components"][0],
        serde_json::json!([1, 4])
    );

    let stderr = String::from_utf8_lossy(&missing.stderr);
    assert_eq!(missing.status.code(), Some(1), "{stderr}");
    assert!(stderr.starts_with("error: NOT_FOUND: "), "{stderr}");
    let svg = std::fs::read_to_string(&plot).unwrap();
    assert!(svg.starts_with("<svg"), "{}", &svg[..svg.len().min(100)]);
}

#[test]
fn run_start_names_every_missing_argument_on_one_line() {
    let start = |args: &[&str]| {
        let output = Command::new(env!("CARGO_BIN_EXE_action-priors"))
            .args(["run", "start"])
            .args(args)
            .output()
            .unwrap();
        assert_eq!(output.status.code(), Some(2));
        String::from_utf8(output.stderr).unwrap()
    };

    let neither = start(&["--episodes", "5"]);
    assert!(
        neither.contains("--components") && neither.contains("--task-size"),
        "{neither}"
    );
    let no_episodes = start(&["--components", "1"]);
    assert!(no_episodes.contains("--episodes"), "{no_episodes}");
    let nothing = start(&[]);
    assert!(
        nothing.contains("--episodes") && nothing.contains("--components"),
        "{nothing}"
    );
    for message in [neither, no_episodes, nothing] {
        assert_eq!(message.lines().count(), 1, "{message}");
    }
}
