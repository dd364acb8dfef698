//! The runs' queue of both store backends (`RunStore`): what both share
//! runs once per backend (`on_sled::name`, `on_postgres::name`), then what
//! only PostgreSQL has: holders other than this process, leases that
//! expire, replicas claiming and enqueueing at once; and what only sled
//! does: interrupt, when it opens, the runs a stopped server left.

#[macro_use]
#[path = "support/contract.rs"]
mod contract;
// This crate uses part of the support module.
#[allow(dead_code)]
#[path = "support/postgres.rs"]
mod test_database;

use std::collections::HashSet;
use std::sync::Arc;
use std::time::Duration;

use action_priors::engine::domain::KeyScheme;
use action_priors::engine::learner::LearnerConfig;
use action_priors::engine::run::{Accumulate, Environment, PriorChoice, RunSpec, TaskChoice};
use action_priors::service::model::{RunDefinition, RunRecord, RunState};
use action_priors::service::store::{
    Enqueued, PgStore, RunInputs, RunStore, SledStore, StoreError,
};
use contract::Backend;
use test_database::TestDatabase;

const LEASE: Duration = Duration::from_secs(60);
const ME: &str = "replica-1";

/// A fresh store of `backend` with what keeps it (a database, if any).
fn store(backend: Backend) -> (Arc<dyn RunStore>, Option<TestDatabase>) {
    match backend {
        Backend::Sled => (Arc::new(SledStore::temporary().unwrap()), None),
        Backend::Postgres => {
            let database = TestDatabase::create();
            (Arc::new(connect(&database)), Some(database))
        }
    }
}

fn connect(database: &TestDatabase) -> PgStore {
    PgStore::connect(&database.url).unwrap()
}

fn record(id: &str, request_id: &str) -> RunRecord {
    let spec = RunSpec {
        environment: Environment::Fixed,
        task: TaskChoice::Random { size: 1 },
        prior: PriorChoice::Uniform,
        accumulate_scheme: KeyScheme::State,
        hand_weight: 1.0,
        pseudocount: 1.0,
        repeats: 1,
        tasks: 1,
        lifelong: false,
        accumulate: Accumulate::Solved,
        learner: LearnerConfig::paper(3),
        seed: 0,
    };
    RunRecord {
        id: id.into(),
        request_id: request_id.into(),
        definition: RunDefinition {
            spec,
            prior_domain: None,
            contribute_to: None,
        },
        state: RunState::Queued,
        queue_position: 0,
        tasks: Vec::new(),
        domain_version: None,
        created_ms: 1,
        started_ms: None,
        finished_ms: None,
        steps: 0,
        error: String::new(),
    }
}

fn enqueue(store: &dyn RunStore, id: &str) {
    let queued = store.enqueue(&record(id, ""), &RunInputs::default());
    assert!(matches!(queued, Ok(Enqueued::New)), "{queued:?}");
}

fn claim(store: &dyn RunStore, limit: usize) -> Vec<String> {
    let claimed = store.claim(ME, limit, LEASE).unwrap();
    claimed.into_iter().map(|c| c.record.id).collect()
}

fn state(store: &dyn RunStore, id: &str) -> RunState {
    store.get_run(id).unwrap().state
}

fn ended(mut record: RunRecord, state: RunState) -> RunRecord {
    record.state = state;
    record.finished_ms = Some(2);
    record
}

fn queued_runs_are_claimed_oldest_first_up_to_the_limit(backend: Backend) {
    let (store, _db) = store(backend);
    for id in ["a", "b", "c"] {
        enqueue(&*store, id);
    }
    assert_eq!(store.get_run("c").unwrap().queue_position, 3);

    assert_eq!(claim(&*store, 2), ["a", "b"]);

    let a = store.get_run("a").unwrap();
    assert_eq!((a.state, a.queue_position), (RunState::Running, 0));
    assert!(a.started_ms.is_some());
    assert_eq!(store.get_run("c").unwrap().queue_position, 1);
    assert_eq!(store.queued().unwrap(), 1);
    let listed: Vec<_> = store
        .list_runs()
        .unwrap()
        .into_iter()
        .map(|r| (r.id, r.queue_position))
        .collect();
    assert_eq!(listed, [("a".into(), 0), ("b".into(), 0), ("c".into(), 1)]);
    assert_eq!(claim(&*store, 5), ["c"]);
    assert!(claim(&*store, 5).is_empty());
}

fn a_request_id_names_one_run_and_no_request_id_names_none(backend: Backend) {
    let (store, _db) = store(backend);
    let first = store.enqueue(&record("a", "request"), &RunInputs::default());
    assert!(matches!(first, Ok(Enqueued::New)));
    let again = store.enqueue(&record("b", "request"), &RunInputs::default());
    assert!(matches!(again, Ok(Enqueued::Existing(r)) if r.id == "a" && r.queue_position == 1));
    enqueue(&*store, "c");
    enqueue(&*store, "d");
    assert!(matches!(
        store.get_run("b"),
        Err(StoreError::RunNotFound(_))
    ));
    assert_eq!(store.list_runs().unwrap().len(), 3);
}

fn a_cancelled_queued_run_ends_at_once_and_a_running_one_hears_it_at_renewal(backend: Backend) {
    let (store, _db) = store(backend);
    enqueue(&*store, "running");
    enqueue(&*store, "queued");
    assert_eq!(claim(&*store, 1), ["running"]);

    assert_eq!(
        store.cancel_run("queued").unwrap().state,
        RunState::Cancelled
    );
    assert_eq!(
        store.cancel_run("running").unwrap().state,
        RunState::Running
    );

    assert!(claim(&*store, 1).is_empty());
    let ids = ["running".to_owned()];
    let renewal = store.renew(ME, &ids, LEASE).unwrap();
    assert_eq!((renewal.cancelled, renewal.lost.len()), (ids.to_vec(), 0));
    let record = store.get_run("running").unwrap();
    assert!(
        store
            .update_run(ME, &ended(record, RunState::Cancelled))
            .unwrap()
    );
    assert_eq!(store.renew(ME, &ids, LEASE).unwrap().lost, ids);
    // An ended run stays as it is.
    assert_eq!(
        store.cancel_run("running").unwrap().state,
        RunState::Cancelled
    );
    assert!(matches!(
        store.cancel_run("none"),
        Err(StoreError::RunNotFound(_))
    ));
}

fn queued_runs_are_abandoned_at_shutdown_only_where_no_other_process_claims_them(backend: Backend) {
    let (store, _db) = store(backend);
    enqueue(&*store, "a");
    let abandoned = store.abandon_queued().unwrap();
    match backend {
        Backend::Sled => {
            assert_eq!(abandoned.len(), 1);
            assert_eq!(state(&*store, "a"), RunState::Interrupted);
        }
        Backend::Postgres => {
            assert!(abandoned.is_empty());
            assert_eq!(state(&*store, "a"), RunState::Queued);
        }
    }
}

fn the_inputs_a_run_was_queued_with_come_back_with_its_claim(backend: Backend) {
    use action_priors::engine::prior::{Key, PriorTable, Pseudocount};
    let (store, _db) = store(backend);
    let evidence = [(Key(vec![4, -1]), vec![1.0, 0.5, 0.0])];
    let table = PriorTable::from_evidence(3, &Pseudocount::PerAction(vec![1.0; 3]), evidence, 2);
    let inputs = RunInputs {
        snapshot: Some(table.unwrap()),
        contribute_to: None,
    };
    store.enqueue(&record("a", ""), &inputs).unwrap();
    let claimed = store.claim(ME, 1, LEASE).unwrap();
    assert_eq!(claimed[0].inputs, inputs);
}

contract![
    queued_runs_are_claimed_oldest_first_up_to_the_limit,
    a_request_id_names_one_run_and_no_request_id_names_none,
    a_cancelled_queued_run_ends_at_once_and_a_running_one_hears_it_at_renewal,
    queued_runs_are_abandoned_at_shutdown_only_where_no_other_process_claims_them,
    the_inputs_a_run_was_queued_with_come_back_with_its_claim,
];

/// Runs `test` on a fresh database.
fn on_postgres(test: impl FnOnce(&TestDatabase)) {
    test(&TestDatabase::create());
}

#[test]
fn a_lease_not_renewed_in_time_expires_once_and_its_holder_may_write_no_more() {
    on_postgres(|database| {
        let store = connect(database);
        enqueue(&store, "lapsed");
        enqueue(&store, "renewed");
        assert_eq!(store.claim(ME, 1, Duration::ZERO).unwrap().len(), 1);
        assert_eq!(claim(&store, 1), ["renewed"]);

        let expired = store.expire_leases().unwrap();

        let ids: Vec<_> = expired.iter().map(|r| (r.id.as_str(), r.state)).collect();
        assert_eq!(ids, [("lapsed", RunState::Interrupted)]);
        assert!(store.expire_leases().unwrap().is_empty());
        assert_eq!(state(&store, "lapsed"), RunState::Interrupted);
        assert_eq!(state(&store, "renewed"), RunState::Running);
        let lapsed = ended(store.get_run("lapsed").unwrap(), RunState::Finished);
        assert!(!store.update_run(ME, &lapsed).unwrap());
        assert_eq!(state(&store, "lapsed"), RunState::Interrupted);
        let ids = ["lapsed".to_owned(), "renewed".to_owned()];
        let renewal = store.renew(ME, &ids, LEASE).unwrap();
        assert_eq!(renewal.lost, ["lapsed"]);
    })
}

#[test]
fn only_the_holder_of_a_run_writes_it() {
    on_postgres(|database| {
        let store = connect(database);
        enqueue(&store, "a");
        assert_eq!(claim(&store, 1), ["a"]);
        let finished = ended(store.get_run("a").unwrap(), RunState::Finished);

        assert!(!store.update_run("replica-2", &finished).unwrap());
        let ids = ["a".to_owned()];
        assert_eq!(store.renew("replica-2", &ids, LEASE).unwrap().lost, ids);
        assert_eq!(state(&store, "a"), RunState::Running);
        assert!(store.update_run(ME, &finished).unwrap());
        assert_eq!(state(&store, "a"), RunState::Finished);
    })
}

#[test]
fn replicas_claiming_at_once_never_claim_the_same_run() {
    on_postgres(|database| {
        let first = connect(database);
        let runs = 40;
        for n in 0..runs {
            enqueue(&first, &format!("run-{n:03}"));
        }
        let claimers: Vec<_> = (0..4)
            .map(|replica| {
                let store = connect(database);
                std::thread::spawn(move || {
                    let holder = format!("replica-{replica}");
                    let mut mine = Vec::new();
                    loop {
                        let claimed = store.claim(&holder, 2, LEASE).unwrap();
                        if claimed.is_empty() {
                            return mine;
                        }
                        mine.extend(claimed.into_iter().map(|c| c.record.id));
                    }
                })
            })
            .collect();
        let claimed: Vec<String> = claimers
            .into_iter()
            .flat_map(|c| c.join().unwrap())
            .collect();
        let distinct: HashSet<_> = claimed.iter().collect();
        assert_eq!((claimed.len(), distinct.len()), (runs, runs));
    })
}

#[test]
fn the_same_request_enqueued_by_replicas_at_once_makes_one_run() {
    on_postgres(|database| {
        for attempt in 0..10 {
            let request = format!("request-{attempt}");
            let enqueuers: Vec<_> = (0..3)
                .map(|replica| {
                    let (store, request) = (connect(database), request.clone());
                    std::thread::spawn(move || {
                        let id = format!("{request}-by-{replica}");
                        match store.enqueue(&record(&id, &request), &RunInputs::default()) {
                            Ok(Enqueued::New) => id,
                            Ok(Enqueued::Existing(earlier)) => earlier.id,
                            Err(error) => panic!("{error}"),
                        }
                    })
                })
                .collect();
            let ids: HashSet<String> = enqueuers.into_iter().map(|e| e.join().unwrap()).collect();
            assert_eq!(ids.len(), 1, "{ids:?}");
        }
        assert_eq!(connect(database).list_runs().unwrap().len(), 10);
    })
}

#[test]
fn runs_a_stopped_server_left_queued_or_running_are_interrupted_when_the_sled_store_opens() {
    let dir = tempfile::tempdir().unwrap();
    {
        let store = SledStore::open(dir.path()).unwrap();
        for id in ["a", "b", "c"] {
            let queued =
                store.enqueue(&record(id, &format!("request-{id}")), &RunInputs::default());
            assert!(matches!(queued, Ok(Enqueued::New)), "{queued:?}");
        }
        let finished = store.claim(ME, 1, LEASE).unwrap().remove(0).record;
        assert!(
            store
                .update_run(ME, &ended(finished, RunState::Finished))
                .unwrap()
        );
        assert_eq!(claim(&store, 1), ["b"]);
        assert_eq!(store.get_run("c").unwrap().queue_position, 1);
    }
    let store = reopen(dir.path());

    assert_eq!(state(&store, "a"), RunState::Finished);
    assert_eq!(state(&store, "b"), RunState::Interrupted);
    assert_eq!(state(&store, "c"), RunState::Interrupted);
    assert!(claim(&store, 3).is_empty());
    let retried = store.enqueue(&record("a", "request-a"), &RunInputs::default());
    assert!(matches!(retried, Ok(Enqueued::Existing(r)) if r.state == RunState::Finished));
    let retried = store.enqueue(&record("d", "request-b"), &RunInputs::default());
    assert!(matches!(retried, Ok(Enqueued::Existing(r)) if r.id == "b"));
}

/// sled releases its file lock a moment after the last handle is gone.
fn reopen(dir: &std::path::Path) -> SledStore {
    for _ in 0..100 {
        if let Ok(store) = SledStore::open(dir) {
            return store;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    SledStore::open(dir).unwrap()
}
