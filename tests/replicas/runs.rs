//! Learning runs over real replica processes: a run started on one is
//! watched and cancelled from the other, and a run whose replica is
//! SIGKILLed is reported interrupted by the other once the lease is out.

use std::time::Duration;

use action_priors::service::grpc::proto::runs_client::RunsClient;
use action_priors::service::grpc::proto::{
    CancelRunRequest, Environment, GetRunRequest, PriorChoice, PriorKind, Run, RunEvent, RunSpec,
    RunState, TaskChoice, TaskComponents, WatchRunRequest, task_choice,
};
use tokio::time::timeout;
use tonic::transport::Channel;

use crate::harness::{Cluster, Replica};

/// The lease the replicas of these tests hold their runs under.
const LEASE_SECS: u64 = 2;
/// Rounds every 100 ms, and that lease.
const ARGS: [&str; 4] = ["--run-poll-ms", "100", "--run-lease-secs", "2"];
/// Far more than what the tests wait on, so that only a run that never
/// gets there fails.
const BOUND: Duration = Duration::from_secs(30);

/// A run of 50 000 episodes of 50 repeats of at most 200 steps: still
/// running after the seconds between two checkpoints, and bounded should a
/// failing test leave it running.
fn long_spec() -> RunSpec {
    RunSpec {
        environment: Environment::Fixed.into(),
        task: Some(TaskChoice {
            kind: Some(task_choice::Kind::Components(TaskComponents {
                components: vec![1, 4, 6, 9],
            })),
        }),
        prior: Some(PriorChoice {
            kind: PriorKind::Uniform.into(),
            ..Default::default()
        }),
        episodes: 50_000,
        repeats: 50,
        step_cap: Some(200),
        seed: 11,
        ..Default::default()
    }
}

async fn runs(replica: &Replica) -> RunsClient<Channel> {
    RunsClient::new(replica.channel().await)
}

async fn start(replica: &Replica) -> Run {
    let run = runs(replica).await.start_run(long_spec()).await.unwrap();
    run.into_inner()
}

async fn get(replica: &Replica, id: &str) -> Run {
    let request = GetRunRequest { id: id.into() };
    runs(replica)
        .await
        .get_run(request)
        .await
        .unwrap()
        .into_inner()
}

/// The events of watching `id` on `replica` until `stop` holds for one.
async fn watch_until(replica: &Replica, id: &str, stop: impl Fn(&RunEvent) -> bool) -> RunEvent {
    let request = WatchRunRequest { id: id.into() };
    let mut stream = runs(replica)
        .await
        .watch_run(request)
        .await
        .unwrap()
        .into_inner();
    while let Some(event) = stream.message().await.unwrap() {
        if stop(&event) {
            return event;
        }
    }
    panic!("the watch of run {id} ended early");
}

fn ended(event: &RunEvent) -> bool {
    ![RunState::Queued, RunState::Running].contains(&event.state())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_run_started_on_one_replica_is_watched_and_cancelled_from_the_other() {
    let cluster = Cluster::start(2, &ARGS).await;
    let run = start(&cluster[0]).await;

    let progress = watch_until(&cluster[1], &run.id, |e| e.episode >= 1);
    timeout(BOUND, progress).await.unwrap();
    let request = CancelRunRequest { id: run.id.clone() };
    let mut client = runs(&cluster[1]).await;
    let cancelled = timeout(BOUND, client.cancel_run(request)).await.unwrap();
    let cancelled = cancelled.unwrap().into_inner();

    assert_eq!(cancelled.state(), RunState::Cancelled);
    assert!(!cancelled.tasks[0].points.is_empty());
    assert_eq!(get(&cluster[0], &run.id).await, cancelled);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replica_killed_while_running_a_run_leaves_the_other_to_report_it_interrupted() {
    let mut cluster = Cluster::start(2, &ARGS).await;
    // Each replica has one place, so each runs one of the two, whichever
    // claims first.
    let started = [start(&cluster[1]).await, start(&cluster[0]).await];
    for run in &started {
        let running = watch_until(&cluster[1], &run.id, |e| e.episode >= 1);
        timeout(BOUND, running).await.unwrap();
    }

    cluster[0].kill();

    // The killed replica's run ends first, within the lease and a round or
    // two of the kill.
    let within = Duration::from_secs(LEASE_SECS + 2);
    let first_end = async {
        tokio::select! {
            last = watch_until(&cluster[1], &started[0].id, ended) => (0, last),
            last = watch_until(&cluster[1], &started[1].id, ended) => (1, last),
        }
    };
    let (victim, last) = timeout(within, first_end)
        .await
        .expect("a run is reported ended within the lease");
    assert_eq!(last.state(), RunState::Interrupted);
    let interrupted = get(&cluster[1], &started[victim].id).await;
    assert_eq!(interrupted.state(), RunState::Interrupted);
    assert!(!interrupted.tasks[0].points.is_empty());
    assert_eq!(
        get(&cluster[1], &started[1 - victim].id).await.state(),
        RunState::Running
    );
}
