//! Learning runs shared by two replicas over one PostgreSQL database, each
//! an in-process server: any replica follows, lists and cancels any run,
//! a request id makes one run whichever replicas it reaches, a replica with
//! room runs what another queued, and a run whose replica stops renewing
//! its lease is reported interrupted by the other.

use std::future::Future;
use std::num::NonZeroUsize;
use std::path::Path;
use std::time::Duration;

use action_priors::engine::run;
use action_priors::service::config::ServeSettings;
use action_priors::service::grpc::proto::{ListRunsRequest, PriorKind, RunSpec, RunState};
use tokio::time::timeout;

use crate::helpers::{Backend, TestApp, on, spawn_app_with, spawn_replica_with};
use crate::runs::{
    cancel, curve, finish, get, library_curve, long_spec, prior, quick_library_spec, quick_spec,
    runs, start, watch_until,
};

/// Rounds every 100 ms: what the tests wait on stays short.
fn quick_rounds(settings: &mut ServeSettings, _: &Path) {
    settings.run_poll_ms = 100;
}

/// Runs `test` over PostgreSQL.
async fn on_postgres(test: impl Future<Output = ()>) {
    on(Backend::Postgres, test).await;
}

async fn replicas() -> (TestApp, TestApp) {
    let a = spawn_app_with(quick_rounds).await;
    let b = spawn_replica_with(&a, quick_rounds).await;
    (a, b)
}

/// A run that lasts a minute or more: what another replica sees of it
/// comes from checkpoints, seconds apart, and `long_spec` may be over by
/// then. Bounded all the same (5 x 10^8 steps).
fn longer_spec() -> RunSpec {
    RunSpec {
        repeats: 50,
        ..long_spec()
    }
}

fn uniform() -> RunSpec {
    quick_spec(prior(PriorKind::Uniform, "", ""))
}

async fn listed(app: &TestApp) -> Vec<String> {
    let runs = runs(app).list_runs(ListRunsRequest {}).await.unwrap();
    runs.into_inner().runs.into_iter().map(|r| r.id).collect()
}

/// Far more than the latencies the tests wait on (a few poll intervals and
/// an episode), so that only a run that never gets there fails.
const BOUND: Duration = Duration::from_secs(20);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_run_started_on_one_replica_is_watched_to_its_end_and_cancelled_from_another() {
    on_postgres(async {
        // Both runs started before b exists, so that a executes them.
        let a = spawn_app_with(|settings, path| {
            quick_rounds(settings, path);
            settings.max_concurrent_runs = NonZeroUsize::new(2).unwrap();
        })
        .await;
        let quick = start(&a, uniform()).await;
        let long = start(&a, longer_spec()).await;
        assert_eq!(quick.state(), RunState::Running);
        assert_eq!(long.state(), RunState::Running);
        let b = spawn_replica_with(&a, quick_rounds).await;

        let on_b = timeout(BOUND, finish(&b, &quick.id)).await.unwrap();
        assert_eq!(on_b.state(), RunState::Finished);
        assert_eq!(on_b, get(&a, &quick.id).await);
        let expected = library_curve(&quick_library_spec(run::PriorChoice::Uniform), None);
        assert_eq!(curve(&on_b), expected);

        let watched = watch_until(&b, &long.id, |e| e.episode >= 1);
        timeout(BOUND, watched).await.unwrap();
        let cancelled = timeout(BOUND, cancel(&b, &long.id)).await.unwrap();

        assert_eq!(cancelled.state(), RunState::Cancelled);
        let points = cancelled.tasks[0].points.len();
        assert!((1..50_000).contains(&points), "{points} points");
        assert_eq!(get(&a, &long.id).await, cancelled);
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn list_runs_on_one_replica_shows_the_runs_of_the_other_in_creation_order() {
    on_postgres(async {
        let (a, b) = replicas().await;
        let first = start(&a, uniform()).await;
        let second = start(&b, uniform()).await;
        let third = start(&a, uniform()).await;

        let ids = [first.id, second.id, third.id];
        assert_eq!(listed(&b).await, ids);
        assert_eq!(listed(&a).await, ids);
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_request_id_retried_on_two_replicas_at_once_makes_one_run() {
    on_postgres(async {
        let (a, b) = replicas().await;
        for n in 0..5 {
            let spec = RunSpec {
                request_id: format!("retried-{n}"),
                ..uniform()
            };
            let (on_a, on_b) = tokio::join!(start(&a, spec.clone()), start(&b, spec));
            assert_eq!(on_a.id, on_b.id);
        }
        assert_eq!(listed(&a).await.len(), 5);
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_run_queued_on_a_full_replica_is_executed_by_one_with_room() {
    on_postgres(async {
        // a fills its one place before b exists, so that b takes the next run.
        let a = spawn_app_with(quick_rounds).await;
        let long = start(&a, longer_spec()).await;
        assert_eq!(long.state(), RunState::Running);
        let b = spawn_replica_with(&a, quick_rounds).await;
        let queued = start(&a, uniform()).await;
        assert_ne!(queued.state(), RunState::Finished);

        let done = timeout(BOUND, finish(&a, &queued.id)).await.unwrap();

        assert_eq!(done.state(), RunState::Finished);
        assert_eq!(get(&b, &long.id).await.state(), RunState::Running);
        cancel(&a, &long.id).await;
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replica_stopping_interrupts_its_own_runs_and_leaves_the_queued_ones_to_the_others() {
    on_postgres(async {
        // One place each: a fills its own before b exists, b then runs
        // on_b, and nobody has room for the third.
        let a = spawn_app_with(quick_rounds).await;
        let on_a = start(&a, longer_spec()).await;
        assert_eq!(on_a.state(), RunState::Running);
        let b = spawn_replica_with(&a, quick_rounds).await;
        let on_b = start(&b, longer_spec()).await;
        assert_eq!(on_b.state(), RunState::Running);
        let queued = start(&b, uniform()).await;
        assert_eq!(queued.state(), RunState::Queued);

        // b, not a: a's server owns the database.
        b.stop().await;

        assert_eq!(get(&a, &on_b.id).await.state(), RunState::Interrupted);
        assert_eq!(get(&a, &queued.id).await.state(), RunState::Queued);
        cancel(&a, &on_a.id).await;
        let done = timeout(BOUND, finish(&a, &queued.id)).await.unwrap();
        assert_eq!(done.state(), RunState::Finished);
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_run_whose_replica_stopped_renewing_its_lease_is_reported_interrupted_by_another() {
    on_postgres(async {
        // A renews never again after starting its run, so its lease of one
        // second runs out as if A had died.
        let a = spawn_app_with(|settings, _| {
            settings.run_lease_secs = 1;
            settings.run_poll_ms = 3_600_000;
        })
        .await;
        let run = start(&a, longer_spec()).await;
        assert_eq!(run.state(), RunState::Running);
        // Only now: a replica polling already could claim the run first.
        let b = spawn_replica_with(&a, quick_rounds).await;

        let events = timeout(BOUND, watch_until(&b, &run.id, |_| false))
            .await
            .unwrap();

        assert_eq!(events.last().unwrap().state(), RunState::Interrupted);
        // A learns it at its next checkpoint, and stops the run.
        let on_a = timeout(BOUND, finish(&a, &run.id)).await.unwrap();
        assert_eq!(on_a.state(), RunState::Interrupted);
        assert_eq!(get(&b, &run.id).await.state(), RunState::Interrupted);
    })
    .await
}
