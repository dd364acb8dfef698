//! Both store backends against the `PriorStore` contract, each test on a
//! fresh store (`contract!` runs a test once per backend), then what only
//! sled (layouts) or only PostgreSQL (replicas sharing a database) has.

#[macro_use]
#[path = "support/contract.rs"]
mod contract;
#[path = "support/counts.rs"]
mod counts;
#[path = "support/postgres.rs"]
mod test_database;

use std::ops::Deref;
use std::path::Path;
use std::sync::Arc;

use action_priors::engine::prior::KeyKind;
use action_priors::engine::prior::{Key, PriorTable, Pseudocount};
use action_priors::service::model::{DomainName, DomainSpec, PolicySubmission, ValidationError};
use action_priors::service::store::postgres::SCHEMA_VERSION;
use action_priors::service::store::{
    Backup, BackupFileError, CountsReader, KeyRows, PgStore, PriorStore, ReadKeys, SledStore,
    StoreError, sled_config, sled_store::LAYOUT_VERSION,
};
use contract::Backend;
use counts::get_counts;
use proptest::prelude::*;
use test_database::TestDatabase;

/// A key, its tied-best actions.
type Entry = (Vec<i64>, Vec<usize>);

fn name(s: &str) -> DomainName {
    DomainName::parse("name", s).unwrap()
}

fn spec(domain: &str, n_actions: usize, pseudocount: f64) -> DomainSpec {
    let actions = (0..n_actions).map(|a| format!("a{a}")).collect();
    DomainSpec::new(
        domain,
        actions,
        KeyKind::State,
        vec![],
        Some(pseudocount),
        "",
        String::new(),
    )
    .unwrap()
}

fn entries(list: &[(&[i64], &[usize])]) -> Vec<Entry> {
    list.iter().map(|(k, b)| (k.to_vec(), b.to_vec())).collect()
}

/// A submission whose fingerprint is derived from its content, as the
/// service derives it from the request.
fn policy(domain: &str, id: &str, weight: f64, entries: &[Entry]) -> PolicySubmission {
    use sha2::{Digest, Sha256};
    let fingerprint = Sha256::digest(format!("{weight:?}{entries:?}")).into();
    PolicySubmission {
        domain: name(domain),
        policy_id: id.to_owned(),
        weight,
        label: format!("label of {id}"),
        entries: entries
            .iter()
            .map(|(key, best)| (key.as_slice(), best.as_slice()))
            .collect(),
        fingerprint,
        earlier_fingerprint: None,
    }
}

/// What the batch form of eqs. (3)-(4) gives for these policies, in order.
fn expected_table(
    n_actions: usize,
    pseudocount: f64,
    policies: &[(f64, Vec<Entry>)],
) -> PriorTable {
    let converted: Vec<_> = policies
        .iter()
        .map(|(w, es)| {
            let es = es.iter().map(|(k, b)| (Key::new(k.clone()), b.clone()));
            (*w, es.collect::<Vec<_>>())
        })
        .collect();
    PriorTable::from_policies(
        n_actions,
        &Pseudocount::Uniform(pseudocount),
        converted.iter().map(|(w, es)| (*w, es.as_slice())),
    )
    .unwrap()
}

trait Store: PriorStore + Backup {}
impl<S: PriorStore + Backup> Store for S {}

/// A store under test with what keeps it (its directory or database), so
/// that it can be opened again.
struct TestStore {
    store: Box<dyn Store>,
    place: Place,
}

enum Place {
    Dir(tempfile::TempDir),
    Database(TestDatabase),
}

impl Place {
    fn open(&self) -> Box<dyn Store> {
        match self {
            Place::Dir(dir) => Box::new(open_store(dir.path()).unwrap()),
            Place::Database(database) => Box::new(PgStore::connect(&database.url).unwrap()),
        }
    }
}

impl Deref for TestStore {
    type Target = dyn Store;

    fn deref(&self) -> &Self::Target {
        &*self.store
    }
}

impl Backend {
    /// A fresh, empty store.
    fn store(self) -> TestStore {
        let place = match self {
            Backend::Sled => Place::Dir(tempfile::tempdir().unwrap()),
            Backend::Postgres => Place::Database(TestDatabase::create()),
        };
        TestStore {
            store: place.open(),
            place,
        }
    }

    /// A fresh store holding one domain.
    fn store_with(self, domain: &str, n_actions: usize, pseudocount: f64) -> TestStore {
        let store = self.store();
        store
            .create_domain(spec(domain, n_actions, pseudocount))
            .unwrap();
        store
    }
}

impl TestStore {
    /// The same store, closed and opened again.
    fn reopen(self) -> TestStore {
        let TestStore { store, place } = self;
        drop(store);
        TestStore {
            store: place.open(),
            place,
        }
    }
}

/// sled 0.34 releases its file lock a moment after the last handle is
/// dropped (spacejam/sled#1234), so an immediate reopen may find it held:
/// retry for up to a second.
fn retry_while_locked<T, E: std::fmt::Display>(open: impl Fn() -> Result<T, E>) -> Result<T, E> {
    for _ in 0..100 {
        match open() {
            Err(e) if e.to_string().contains("could not acquire lock") => {
                std::thread::sleep(std::time::Duration::from_millis(10));
            }
            done => return done,
        }
    }
    open()
}

fn open_store(path: &Path) -> Result<SledStore, StoreError> {
    retry_while_locked(|| SledStore::open(path))
}

/// The store's sled database itself, for writing fixtures and inspecting.
fn open_raw(path: &Path) -> sled::Db {
    retry_while_locked(|| sled_config(path).unwrap().open()).unwrap()
}

fn counts_at(store: &dyn Store, domain: &str, key: &[i64]) -> (Vec<f64>, bool) {
    let (_, mut counts) = get_counts(store, &name(domain), &[Key::new(key)]).unwrap();
    let counts = counts.pop().unwrap();
    (counts.counts, counts.observed)
}

fn counts_equal_the_pseudocount_plus_the_summed_weights_of_tied_best_entries(backend: Backend) {
    let store = backend.store_with("d", 3, 0.5);
    let a = entries(&[(&[1], &[0]), (&[1], &[0, 2]), (&[2], &[1])]);
    let b = entries(&[(&[1], &[2])]);
    store.submit_policy(policy("d", "a", 2.0, &a)).unwrap();
    let outcome = store.submit_policy(policy("d", "b", 0.25, &b)).unwrap();
    assert_eq!((outcome.domain_version, outcome.entries_applied), (2, 1));

    assert_eq!(counts_at(&*store, "d", &[1]), (vec![4.5, 0.5, 2.75], true));
    assert_eq!(counts_at(&*store, "d", &[2]), (vec![0.5, 2.5, 0.5], true));
    assert_eq!(counts_at(&*store, "d", &[3]), (vec![0.5; 3], false));

    let (record, table) = store.snapshot(&name("d")).unwrap();
    assert_eq!(
        (record.version, record.policy_count, record.key_count),
        (2, 2, 2)
    );
    assert_eq!(table, expected_table(3, 0.5, &[(2.0, a), (0.25, b)]));
}

fn get_counts_reads_each_key_in_order_at_one_version(backend: Backend) {
    let store = backend.store_with("d", 2, 1.0);
    store
        .submit_policy(policy("d", "a", 1.0, &entries(&[(&[-5, 7], &[1])])))
        .unwrap();
    let keys = [Key::new([9]), Key::new([-5, 7]), Key::new([-5])];
    let (version, counts) = get_counts(&*store, &name("d"), &keys).unwrap();
    assert_eq!(version, 1);
    let observed: Vec<_> = counts.iter().map(|c| (c.key.clone(), c.observed)).collect();
    assert_eq!(
        observed,
        vec![
            (keys[0].clone(), false),
            (keys[1].clone(), true),
            (keys[2].clone(), false)
        ]
    );
    assert_eq!(counts[1].counts, vec![1.0, 2.0]);
}

/// What a read of `keys` (rows of `width` values) in a domain of 2 actions
/// hands out: the version, and per key its counts and whether it is
/// observed.
fn visited(store: &dyn Store, values: Vec<i64>, width: usize) -> (u64, Vec<(Vec<f64>, bool)>) {
    let rows = KeyRows::new(values, width).unwrap();
    let mut reader = Reader::accepting(2);
    let read = store.read_counts(&name("d"), ReadKeys::Rows(&rows), &mut reader);
    (read.unwrap().unwrap(), reader.found)
}

fn a_read_of_rows_hands_out_each_key_in_order_as_get_counts_reads_it(backend: Backend) {
    let store = backend.store_with("d", 2, 0.5);
    let es = entries(&[(&[-5, 7], &[1]), (&[3, 3], &[0, 1])]);
    store.submit_policy(policy("d", "a", 2.0, &es)).unwrap();
    let values = vec![9, 9, -5, 7, 3, 3, -5, 7];
    let keys: Vec<Key> = values.chunks(2).map(Key::from).collect();
    let (version, counts) = get_counts(&*store, &name("d"), &keys).unwrap();
    let read: Vec<_> = counts.into_iter().map(|c| (c.counts, c.observed)).collect();
    assert_eq!(visited(&*store, values, 2), (version, read));
    assert_eq!(visited(&*store, Vec::new(), 0), (1, Vec::new()));
}

/// A reader visiting many keys while a writer submits sees each answer at
/// one version, never older than the last it saw.
fn a_read_of_rows_sees_one_version_while_a_writer_submits(backend: Backend) {
    const KEYS: i64 = 40;
    const WRITES: u64 = 20;
    let store = backend.store_with("d", 2, 1.0);
    // Every policy counts action 0 at every key: at version v, 1 + v there.
    let all: Vec<Entry> = (0..KEYS).map(|k| (vec![k], vec![0])).collect();
    std::thread::scope(|scope| {
        scope.spawn(|| {
            for i in 0..WRITES {
                store
                    .submit_policy(policy("d", &format!("p{i}"), 1.0, &all))
                    .unwrap();
            }
        });
        let mut last = 0;
        while last < WRITES {
            let (version, counts) = visited(&*store, (0..KEYS).collect(), 1);
            assert!(version >= last, "version {version} after {last}");
            last = version;
            let expected = (vec![1.0 + version as f64, 1.0], version > 0);
            assert!(
                counts.iter().all(|c| *c == expected),
                "{counts:?} at {version}"
            );
        }
    });
}

/// A reader that accepts a domain of `accepts` actions only, noting the
/// number of actions of each definition it is shown and each key's counts.
struct Reader {
    accepts: usize,
    shown: Vec<usize>,
    found: Vec<(Vec<f64>, bool)>,
}

impl Reader {
    fn accepting(accepts: usize) -> Self {
        Reader {
            accepts,
            shown: Vec::new(),
            found: Vec::new(),
        }
    }
}

impl CountsReader for Reader {
    fn check(&mut self, spec: &DomainSpec) -> Result<(), ValidationError> {
        self.shown.push(spec.n_actions());
        match spec.n_actions() == self.accepts {
            true => Ok(()),
            false => Err(ValidationError::new("keys", spec.n_actions())),
        }
    }

    fn visit(&mut self, counts: &[f64], observed: bool) {
        self.found.push((counts.to_vec(), observed));
    }
}

fn read_counts_checks_the_definition_then_reads_as_get_counts_or_reads_nothing(backend: Backend) {
    let store = backend.store_with("d", 3, 0.5);
    let es = entries(&[(&[-5, 7], &[1]), (&[3, 0], &[0, 2])]);
    store.submit_policy(policy("d", "a", 2.0, &es)).unwrap();
    let keys = [Key::new([3, 0]), Key::new([9, 0]), Key::new([-5, 7])];
    let (version, counts) = get_counts(&*store, &name("d"), &keys).unwrap();
    let expected: Vec<_> = counts.into_iter().map(|c| (c.counts, c.observed)).collect();

    let mut reader = Reader::accepting(3);
    let read = store.read_counts(&name("d"), ReadKeys::Listed(&keys), &mut reader);
    assert_eq!(read.unwrap(), Ok(version));
    assert_eq!((reader.shown, reader.found), (vec![3], expected.clone()));
    let rows = KeyRows::new(vec![3, 0, 9, 0], 2).unwrap();
    let mut reader = Reader::accepting(3);
    let read = store.read_counts(&name("d"), ReadKeys::Rows(&rows), &mut reader);
    assert_eq!(read.unwrap(), Ok(version));
    assert_eq!(reader.found, expected[..2]);

    let mut refusing = Reader::accepting(2);
    let read = store.read_counts(&name("d"), ReadKeys::Listed(&keys), &mut refusing);
    assert_eq!(read.unwrap(), Err(ValidationError::new("keys", 3)));
    assert!(refusing.found.is_empty());
    // Not found, whatever the reader would say, also once read before.
    store.delete_domain(&name("d")).unwrap();
    for domain in ["d", "never"] {
        let read = store.read_counts(&name(domain), ReadKeys::Listed(&keys), &mut refusing);
        assert!(
            matches!(read, Err(StoreError::DomainNotFound(_))),
            "{read:?}"
        );
    }
}

/// Awaited on a runtime of the caller's (not the store's), a read answers
/// as the same read waited for.
fn read_counts_async_answers_as_read_counts(backend: Backend) {
    let store = backend.store_with("d", 3, 0.5);
    let es = entries(&[(&[1], &[1]), (&[2], &[0, 2])]);
    store.submit_policy(policy("d", "a", 2.0, &es)).unwrap();
    let keys = [Key::new([2]), Key::new([5]), Key::new([1])];
    let runtime = tokio::runtime::Builder::new_current_thread()
        .build()
        .unwrap();
    for (domain, accepts) in [("d", 3), ("d", 2), ("never", 3)] {
        let (mut waited, mut awaited) = (Reader::accepting(accepts), Reader::accepting(accepts));
        let domain = name(domain);
        let read = store.read_counts(&domain, ReadKeys::Listed(&keys), &mut waited);
        let reading = store.read_counts_async(&domain, ReadKeys::Listed(&keys), &mut awaited);
        let answer = runtime.block_on(reading);
        assert_eq!(format!("{answer:?}"), format!("{read:?}"));
        assert_eq!(awaited.found, waited.found);
    }
}

fn a_duplicate_submit_counts_nothing_and_returns_the_first_outcome(backend: Backend) {
    let store = backend.store_with("d", 2, 1.0);
    let a = entries(&[(&[1], &[0])]);
    let first = store.submit_policy(policy("d", "a", 1.0, &a)).unwrap();
    store
        .submit_policy(policy("d", "b", 1.0, &entries(&[(&[2], &[1])])))
        .unwrap();
    let again = store.submit_policy(policy("d", "a", 1.0, &a)).unwrap();
    assert!(!first.duplicate && again.duplicate);
    assert_eq!((again.domain_version, again.entries_applied), (1, 1));
    assert_eq!(counts_at(&*store, "d", &[1]).0, vec![2.0, 1.0]);
    assert_eq!(store.get_domain(&name("d")).unwrap().version, 2);
}

fn the_first_policy_fixes_the_key_width_and_a_key_of_another_is_refused(backend: Backend) {
    let store = backend.store_with("d", 2, 1.0);
    assert_eq!(store.get_domain(&name("d")).unwrap().spec.key_width, None);
    let mixed = store.submit_policy(policy(
        "d",
        "m",
        1.0,
        &entries(&[(&[1, 2], &[0]), (&[1], &[0])]),
    ));
    assert!(
        matches!(mixed, Err(StoreError::InvalidSubmission(_))),
        "{mixed:?}"
    );
    store
        .submit_policy(policy("d", "a", 1.0, &entries(&[(&[1, 2], &[0])])))
        .unwrap();
    assert_eq!(
        store.get_domain(&name("d")).unwrap().spec.key_width,
        Some(2)
    );
    // What the service checks before the store, the store checks again
    // under the domain's lock: two first submissions cannot both count.
    let other = store.submit_policy(policy("d", "b", 1.0, &entries(&[(&[1], &[1])])));
    assert!(
        matches!(other, Err(StoreError::InvalidSubmission(_))),
        "{other:?}"
    );
    assert_eq!(store.get_domain(&name("d")).unwrap().policy_count, 1);
}

fn the_same_id_with_other_content_conflicts(backend: Backend) {
    let store = backend.store_with("d", 2, 1.0);
    store
        .submit_policy(policy("d", "a", 1.0, &entries(&[(&[1], &[0])])))
        .unwrap();
    let other = store.submit_policy(policy("d", "a", 1.0, &entries(&[(&[1], &[1])])));
    assert!(matches!(other, Err(StoreError::PolicyConflict { .. })));
    assert_eq!(counts_at(&*store, "d", &[1]).0, vec![2.0, 1.0]);
}

fn retract_restores_the_counts_exactly(backend: Backend) {
    let awkward = [
        (0.1, entries(&[(&[1], &[0]), (&[1], &[0, 1]), (&[2], &[2])])),
        (0.7, entries(&[(&[1], &[0]), (&[3], &[1]), (&[1], &[0])])),
        (
            1e-3,
            entries(&[(&[1], &[0, 2]), (&[2], &[2]), (&[4], &[0])]),
        ),
        (0.3, entries(&[(&[2], &[2]), (&[1], &[0])])),
    ];
    let store = backend.store_with("d", 3, 1.0);
    for (i, (w, es)) in awkward.iter().enumerate() {
        store
            .submit_policy(policy("d", &format!("p{i}"), *w, es))
            .unwrap();
    }
    store.retract_policy(&name("d"), "p1").unwrap();
    store.retract_policy(&name("d"), "p2").unwrap();

    let remaining = [awkward[0].clone(), awkward[3].clone()];
    let (record, table) = store.snapshot(&name("d")).unwrap();
    assert_eq!(table, expected_table(3, 1.0, &remaining));
    assert_eq!((record.policy_count, record.key_count), (2, 2));
    assert_eq!(counts_at(&*store, "d", &[3]), (vec![1.0; 3], false));

    let fresh = backend.store_with("d", 3, 1.0);
    for (i, (w, es)) in remaining.iter().enumerate() {
        fresh
            .submit_policy(policy("d", &format!("p{i}"), *w, es))
            .unwrap();
    }
    for key in [[1], [2], [3], [4]] {
        assert_eq!(counts_at(&*store, "d", &key), counts_at(&*fresh, "d", &key));
    }
}

fn retracting_twice_is_harmless(backend: Backend) {
    let store = backend.store_with("d", 2, 1.0);
    store
        .submit_policy(policy("d", "a", 1.0, &entries(&[(&[1], &[0])])))
        .unwrap();
    assert_eq!(store.retract_policy(&name("d"), "a").unwrap(), 2);
    assert_eq!(store.retract_policy(&name("d"), "a").unwrap(), 2);
    assert_eq!(counts_at(&*store, "d", &[1]), (vec![1.0, 1.0], false));
    let policies = store.list_policies(&name("d")).unwrap();
    assert_eq!(policies.len(), 1);
    assert!(policies[0].retracted);
}

fn a_retracted_id_stays_reserved(backend: Backend) {
    let store = backend.store_with("d", 2, 1.0);
    let a = policy("d", "a", 1.0, &entries(&[(&[1], &[0])]));
    store.submit_policy(a.clone()).unwrap();
    store.retract_policy(&name("d"), "a").unwrap();
    let again = store.submit_policy(a);
    assert!(matches!(again, Err(StoreError::PolicyRetracted { .. })));
    assert_eq!(store.get_domain(&name("d")).unwrap().version, 2);
}

fn retracting_an_unknown_policy_is_not_found(backend: Backend) {
    let store = backend.store_with("d", 2, 1.0);
    let missing = store.retract_policy(&name("d"), "nobody");
    assert!(matches!(missing, Err(StoreError::PolicyNotFound { .. })));
    let no_domain = store.retract_policy(&name("e"), "nobody");
    assert!(matches!(no_domain, Err(StoreError::DomainNotFound(_))));
}

fn a_submission_that_does_not_fit_the_domain_counts_nothing(backend: Backend) {
    let store = backend.store_with("d", 2, 1.0);
    let out_of_range = policy("d", "a", 1.0, &entries(&[(&[1], &[0]), (&[2], &[2])]));
    let refused = store.submit_policy(out_of_range);
    assert!(matches!(refused, Err(StoreError::InvalidSubmission(_))));
    let record = store.get_domain(&name("d")).unwrap();
    assert_eq!((record.version, record.key_count), (0, 0));
    assert!(store.list_policies(&name("d")).unwrap().is_empty());
    let unknown = store.submit_policy(policy("e", "a", 1.0, &entries(&[(&[1], &[0])])));
    assert!(matches!(unknown, Err(StoreError::DomainNotFound(_))));
}

fn creating_a_domain_again_returns_it_unless_the_definition_differs(backend: Backend) {
    let store = backend.store();
    let (record, created) = store.create_domain(spec("d", 2, 1.0)).unwrap();
    assert!(created);
    let mut described = spec("d", 2, 1.0);
    described.description = "other words".into();
    assert_eq!(store.create_domain(described).unwrap(), (record, false));
    let conflict = store.create_domain(spec("d", 3, 1.0));
    assert!(matches!(conflict, Err(StoreError::DomainConflict(_))));
    store.create_domain(spec("a", 4, 2.0)).unwrap();
    let names: Vec<_> = store
        .list_domains()
        .unwrap()
        .into_iter()
        .map(|d| d.spec.name.to_string())
        .collect();
    assert_eq!(names, ["a", "d"]);
}

fn everything_survives_a_restart(backend: Backend) {
    let store = backend.store_with("d", 3, 0.5);
    for i in 0..3 {
        let es = entries(&[(&[i], &[0]), (&[7], &[1, 2])]);
        store
            .submit_policy(policy("d", &format!("p{i}"), 0.1, &es))
            .unwrap();
    }
    store.retract_policy(&name("d"), "p1").unwrap();
    let before = (
        store.snapshot(&name("d")).unwrap(),
        store.list_policies(&name("d")).unwrap(),
    );
    let store = store.reopen();
    assert_eq!(store.snapshot(&name("d")).unwrap(), before.0);
    assert_eq!(store.list_policies(&name("d")).unwrap(), before.1);
    let next = store
        .submit_policy(policy("d", "p9", 1.0, &entries(&[(&[7], &[0])])))
        .unwrap();
    assert_eq!(next.domain_version, 5);
}

fn concurrent_writers_lose_no_updates(backend: Backend) {
    const THREADS: usize = 32;
    const PER_THREAD: usize = 50;
    let store = Arc::new(backend.store_with("d", 4, 1.0));
    let policy_of = |t: usize, i: usize| {
        let es = entries(&[
            (&[0], &[t % 4]),
            (&[1 + (i % 5) as i64], &[0, 3]),
            (&[0], &[1]),
        ]);
        (0.5, es)
    };
    std::thread::scope(|scope| {
        for t in 0..THREADS {
            let store = Arc::clone(&store);
            scope.spawn(move || {
                for i in 0..PER_THREAD {
                    let (w, es) = policy_of(t, i);
                    store
                        .submit_policy(policy("d", &format!("{t}-{i}"), w, &es))
                        .unwrap();
                    let (_, counts) = get_counts(&**store, &name("d"), &[Key::new([0])]).unwrap();
                    assert!(counts[0].observed);
                }
            });
        }
    });
    let all: Vec<_> = (0..THREADS)
        .flat_map(|t| (0..PER_THREAD).map(move |i| policy_of(t, i)))
        .collect();
    let (record, table) = store.snapshot(&name("d")).unwrap();
    let n = (THREADS * PER_THREAD) as u64;
    assert_eq!((record.version, record.policy_count), (n, n));
    // Halves sum exactly in any order, so the interleaving does not matter.
    assert_eq!(table, expected_table(4, 1.0, &all));
}

/// Every policy sent twice at once, and two that cannot both fit: each
/// policy counts once, and a refusal leaves no trace of its own policy,
/// however the store groups concurrent writers.
fn concurrent_submissions_count_each_policy_once_and_refuse_only_their_own(backend: Backend) {
    const POLICIES: usize = 16;
    let store = backend.store_with("d", 2, 1.0);
    let light = |i: usize| {
        let es = entries(&[(&[1], &[i % 2]), (&[2 + i as i64], &[0])]);
        policy("d", &format!("p{i}"), 0.5, &es)
    };
    // Either fits alone at key [9]; both would pass MAX_EVIDENCE (1e15).
    let heavy = |i: usize| {
        policy(
            "d",
            &format!("h{i}"),
            6e14,
            &entries(&[(&[9], &[0]), (&[1], &[1])]),
        )
    };
    let sends: Vec<PolicySubmission> = (0..POLICIES)
        .flat_map(|i| [light(i), light(i)])
        .chain([heavy(0), heavy(1)])
        .collect();
    let start = std::sync::Barrier::new(sends.len());
    let outcomes: Vec<_> = std::thread::scope(|scope| {
        let threads: Vec<_> = sends
            .into_iter()
            .map(|send| {
                let (store, start) = (&store, &start);
                scope.spawn(move || {
                    start.wait();
                    store.submit_policy(send)
                })
            })
            .collect();
        threads.into_iter().map(|t| t.join().unwrap()).collect()
    });

    let mut versions = Vec::new();
    for pair in outcomes[..2 * POLICIES].chunks(2) {
        let (a, b) = (pair[0].as_ref().unwrap(), pair[1].as_ref().unwrap());
        assert!(a.duplicate != b.duplicate, "one of {a:?} and {b:?} counted");
        assert_eq!(a.domain_version, b.domain_version);
        versions.push(a.domain_version);
    }
    let heavies = &outcomes[2 * POLICIES..];
    let counted_heavy = heavies
        .iter()
        .position(Result::is_ok)
        .expect("one heavy fits");
    let refused = &heavies[1 - counted_heavy];
    assert!(
        matches!(refused, Err(StoreError::EvidenceOutOfRange { key, action: 0 }) if key == &[9]),
        "{refused:?}"
    );
    versions.push(heavies[counted_heavy].as_ref().unwrap().domain_version);
    versions.sort_unstable();
    let n = POLICIES as u64 + 1;
    assert_eq!(versions, (1..=n).collect::<Vec<_>>());

    let (record, table) = store.snapshot(&name("d")).unwrap();
    assert_eq!((record.version, record.policy_count), (n, n));
    let listed = store.list_policies(&name("d")).unwrap();
    assert_eq!(listed.len() as u64, n);
    assert!(
        !listed
            .iter()
            .any(|p| p.policy_id == format!("h{}", 1 - counted_heavy))
    );
    // Halves and 6e14 sum exactly in any order.
    let counted: Vec<_> = (0..POLICIES)
        .map(light)
        .chain([heavy(counted_heavy)])
        .map(|p| {
            let es = p
                .entries
                .iter()
                .map(|(key, best)| (key.to_vec(), best.to_vec()));
            (p.weight, es.collect())
        })
        .collect();
    assert_eq!(table, expected_table(2, 1.0, &counted));
}

#[test]
fn a_newer_layout_refuses_to_open() {
    let dir = tempfile::tempdir().unwrap();
    {
        let db = open_raw(dir.path());
        db.insert(b"\x00layout_version", &(LAYOUT_VERSION + 1).to_le_bytes())
            .unwrap();
        db.flush().unwrap();
    }
    match open_store(dir.path()) {
        Err(error @ StoreError::UnsupportedLayout { found, supported }) => {
            assert_eq!((found, supported), (LAYOUT_VERSION + 1, LAYOUT_VERSION));
            assert!(error.to_string().contains("upgrade action-priors"));
        }
        other => panic!("expected UnsupportedLayout, got {:?}", other.map(|_| ())),
    }
}

#[test]
fn an_empty_directory_gets_the_current_layout() {
    let dir = tempfile::tempdir().unwrap();
    drop(open_store(dir.path()).unwrap());
    let db = open_raw(dir.path());
    let version = db.get(b"\x00layout_version").unwrap().unwrap();
    assert_eq!(version.as_ref(), LAYOUT_VERSION.to_le_bytes());
}

/// Writes layout v1 or v2 byte for byte as `migrations/sled/0001-initial-layout.md`
/// and `0002-binary-domain-records.md` document them, independently of the
/// store's own encoders.
mod old {
    use super::*;

    pub struct Policy<'a> {
        pub seq: u64,
        pub id: &'a str,
        pub weight: f64,
        pub retracted: bool,
        pub entries: Vec<Entry>,
    }

    fn domain_prefix(tag: u8, domain: &str) -> Vec<u8> {
        let mut out = vec![tag, domain.len() as u8];
        out.extend_from_slice(domain.as_bytes());
        out
    }

    fn key(values: &[i64]) -> Vec<u8> {
        let mut out = vec![values.len() as u8];
        for v in values {
            out.extend_from_slice(&((*v as u64) ^ (1 << 63)).to_be_bytes());
        }
        out
    }

    fn put(db: &sled::Db, parts: &[&[u8]], value: impl AsRef<[u8]>) {
        db.insert(parts.concat(), value.as_ref()).unwrap();
    }

    fn str(s: &str) -> Vec<u8> {
        [&(s.len() as u32).to_le_bytes(), s.as_bytes()].concat()
    }

    fn domain_record(
        layout: u32,
        domain: &str,
        n_actions: usize,
        figures: [u64; 3],
        description: &str,
    ) -> Vec<u8> {
        let actions: Vec<_> = (0..n_actions).map(|a| format!("a{a}")).collect();
        if layout == 1 {
            let record = serde_json::json!({
                "spec": {
                    "name": domain, "actions": actions, "key_kind": "State",
                    "feature_names": [], "pseudocount": 1.0, "key_scheme": "custom",
                    "description": description,
                },
                "version": figures[0],
            });
            return record.to_string().into_bytes();
        }
        let mut out: Vec<u8> = figures.iter().flat_map(|f| f.to_le_bytes()).collect();
        out.extend_from_slice(&1.0f64.to_le_bytes());
        out.push(0);
        out.extend(str(domain));
        out.extend_from_slice(&(n_actions as u32).to_le_bytes());
        actions.iter().for_each(|a| out.extend(str(a)));
        out.extend_from_slice(&0u32.to_le_bytes());
        out.extend(str("custom"));
        out.extend(str(description));
        out
    }

    /// One domain with policies already applied: evidence folded in seq
    /// order from the contributions of the policies not retracted.
    pub fn write(
        path: &Path,
        layout: u32,
        domain: &str,
        n_actions: usize,
        version: u64,
        policies: &[Policy],
    ) {
        let db = open_raw(path);
        put(&db, &[b"\x00layout_version"], layout.to_le_bytes());

        let mut evidence = std::collections::BTreeMap::<Vec<u8>, Vec<f64>>::new();
        for p in policies {
            let seq = p.seq.to_be_bytes();
            let mut record = [0u8; 32].to_vec();
            record.extend_from_slice(&p.weight.to_le_bytes());
            record.extend_from_slice(&(p.entries.len() as u64).to_le_bytes());
            record.extend_from_slice(&1_700_000_000_000u64.to_le_bytes());
            record.push(u8::from(p.retracted));
            record.extend_from_slice(&(p.id.len() as u32).to_le_bytes());
            record.extend_from_slice(p.id.as_bytes());
            record.extend_from_slice(b"v1 label");
            put(&db, &[&domain_prefix(b'P', domain), &seq], record);
            put(
                &db,
                &[&domain_prefix(b'I', domain), p.id.as_bytes()],
                p.seq.to_le_bytes(),
            );
            if p.retracted {
                continue;
            }
            let mut per_key = std::collections::BTreeMap::<Vec<u8>, Vec<u32>>::new();
            for (k, best) in &p.entries {
                let hits = per_key.entry(key(k)).or_insert_with(|| vec![0; n_actions]);
                best.iter().for_each(|&a| hits[a] += 1);
            }
            let mut keys = Vec::new();
            for (k, hits) in per_key {
                let mut contribution = p.weight.to_le_bytes().to_vec();
                let e = evidence
                    .entry(k.clone())
                    .or_insert_with(|| vec![0.0; n_actions]);
                for (a, &m) in hits.iter().enumerate().filter(|(_, m)| **m > 0) {
                    contribution.push(a as u8);
                    contribution.extend_from_slice(&m.to_le_bytes());
                    (0..m).for_each(|_| e[a] += p.weight);
                }
                put(&db, &[&domain_prefix(b'C', domain), &k, &seq], contribution);
                keys.extend_from_slice(&k);
            }
            put(&db, &[&domain_prefix(b'K', domain), &seq], keys);
        }
        let counted = policies.iter().filter(|p| !p.retracted).count() as u64;
        let figures = [version, counted, evidence.len() as u64];
        let description = format!("written as layout v{layout}");
        let record = domain_record(layout, domain, n_actions, figures, &description);
        put(&db, &[b"D", domain.as_bytes()], record);
        for (k, e) in evidence {
            let bytes: Vec<u8> = e.iter().flat_map(|x| x.to_le_bytes()).collect();
            put(&db, &[&domain_prefix(b'E', domain), &k], bytes);
        }
        db.flush().unwrap();
    }
}

/// Opens a store written in an older layout and checks it reads and works as
/// a current one.
fn an_old_store_opens_migrated_with_every_domain_count_and_policy(layout: u32) {
    let dir = tempfile::tempdir().unwrap();
    let policies = [
        old::Policy {
            seq: 1,
            id: "first",
            weight: 0.1,
            retracted: false,
            entries: entries(&[(&[1, -2], &[0]), (&[1, -2], &[0, 1]), (&[3, 4], &[2])]),
        },
        old::Policy {
            seq: 2,
            id: "gone",
            weight: 5.0,
            retracted: true,
            entries: entries(&[(&[9, 9], &[1])]),
        },
        old::Policy {
            seq: 4,
            id: "third",
            weight: 0.7,
            retracted: false,
            entries: entries(&[(&[3, 4], &[2]), (&[-8, 0], &[1])]),
        },
    ];
    old::write(dir.path(), layout, "old", 3, 4, &policies);

    let store = open_store(dir.path()).unwrap();
    let d = name("old");
    let record = store.get_domain(&d).unwrap();
    assert_eq!(
        record.spec.description,
        format!("written as layout v{layout}")
    );
    assert_eq!(
        (record.version, record.policy_count, record.key_count),
        (4, 2, 3)
    );
    // Fixed at the migration to layout 5 by the width of its keys.
    assert_eq!(record.spec.key_width, Some(2));
    let counted: Vec<_> = policies
        .iter()
        .filter(|p| !p.retracted)
        .map(|p| (p.weight, p.entries.clone()))
        .collect();
    assert_eq!(
        store.snapshot(&d).unwrap().1,
        expected_table(3, 1.0, &counted)
    );
    let listed: Vec<_> = store
        .list_policies(&d)
        .unwrap()
        .into_iter()
        .map(|p| (p.policy_id, p.retracted, p.entry_count, p.label))
        .collect();
    assert_eq!(
        listed,
        [
            ("first".into(), false, 3, "v1 label".into()),
            ("gone".into(), true, 1, "v1 label".into()),
            ("third".into(), false, 2, "v1 label".into()),
        ]
    );

    // The migrated store works as a current one: retract, resubmit, reopen.
    assert_eq!(store.retract_policy(&d, "first").unwrap(), 5);
    assert!(matches!(
        store.submit_policy(policy("old", "gone", 5.0, &policies[1].entries)),
        Err(StoreError::PolicyRetracted { .. })
    ));
    assert_eq!(
        store.snapshot(&d).unwrap().1,
        expected_table(3, 1.0, &counted[1..])
    );
    drop(store);
    let reopened = open_store(dir.path()).unwrap();
    assert_eq!(reopened.get_domain(&d).unwrap().policy_count, 1);
    assert_eq!(
        reopened.snapshot(&d).unwrap().1,
        expected_table(3, 1.0, &counted[1..])
    );
    drop(reopened);

    // Nothing of the per-key records of layouts 1 and 2 is left.
    let db = open_raw(dir.path());
    let version = db.get(b"\x00layout_version").unwrap().unwrap();
    assert_eq!(version.as_ref(), LAYOUT_VERSION.to_le_bytes());
    for tag in [b"E", b"C", b"K"] {
        assert_eq!(db.scan_prefix(tag).count(), 0);
    }
}

#[test]
fn an_old_store_whose_keys_have_several_widths_keeps_taking_keys_of_any_width() {
    let dir = tempfile::tempdir().unwrap();
    let policies = [old::Policy {
        seq: 1,
        id: "mixed",
        weight: 1.0,
        retracted: false,
        entries: entries(&[(&[1], &[0]), (&[1, 2], &[1])]),
    }];
    old::write(dir.path(), 2, "old", 3, 1, &policies);

    let store = open_store(dir.path()).unwrap();
    assert_eq!(store.get_domain(&name("old")).unwrap().spec.key_width, None);
    for (id, key) in [("one", &[5][..]), ("three", &[5, 6, 7])] {
        store
            .submit_policy(policy("old", id, 1.0, &entries(&[(key, &[2])])))
            .unwrap();
    }
    assert_eq!(store.get_domain(&name("old")).unwrap().spec.key_width, None);
}

#[test]
fn a_v1_store_opens_migrated_with_every_domain_count_and_policy() {
    an_old_store_opens_migrated_with_every_domain_count_and_policy(1);
}

#[test]
fn a_v2_store_opens_migrated_with_every_domain_count_and_policy() {
    an_old_store_opens_migrated_with_every_domain_count_and_policy(2);
}

#[test]
fn damaged_contributions_are_corrupt_at_open_not_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    {
        let store = open_store(dir.path()).unwrap();
        store.create_domain(spec("d", 2, 1.0)).unwrap();
        let es = entries(&[(&[1, 2], &[0]), (&[3, 4], &[0, 1])]);
        store.submit_policy(policy("d", "a", 1.0, &es)).unwrap();
    }
    let contributions = {
        let db = open_raw(dir.path());
        let (key, value) = db.scan_prefix(b"B").next().unwrap().unwrap();
        (key.to_vec(), value.to_vec())
    };
    let damages: [&dyn Fn(&sled::Db); 3] = [
        &|db| drop(db.insert(&contributions.0, &contributions.1[..12]).unwrap()),
        &|db| {
            let mut value = contributions.1.clone();
            // The first key's first hit's action: out of range for 2 actions.
            value[8 + 17 + 2] = 9;
            db.insert(&contributions.0, value).unwrap();
        },
        // The domain record then counts a policy that has no contributions.
        &|db| drop(db.remove(&contributions.0).unwrap()),
    ];
    for damage in damages {
        {
            let db = open_raw(dir.path());
            damage(&db);
            db.flush().unwrap();
        }
        let opened = open_store(dir.path());
        assert!(matches!(opened, Err(StoreError::Corrupt(_))));
    }
}

fn delete_domain_removes_all_its_data(backend: Backend) {
    let store = backend.store();
    for domain in ["d", "dd"] {
        store.create_domain(spec(domain, 2, 1.0)).unwrap();
        let es = entries(&[(&[1], &[0])]);
        store.submit_policy(policy(domain, "a", 1.0, &es)).unwrap();
    }
    store
        .submit_policy(policy("d", "b", 1.0, &entries(&[(&[2], &[1])])))
        .unwrap();
    store.retract_policy(&name("d"), "b").unwrap();
    store.delete_domain(&name("d")).unwrap();

    assert!(matches!(
        store.get_domain(&name("d")),
        Err(StoreError::DomainNotFound(_))
    ));
    assert!(matches!(
        store.delete_domain(&name("d")),
        Err(StoreError::DomainNotFound(_))
    ));
    store.create_domain(spec("d", 2, 1.0)).unwrap();
    assert_eq!(counts_at(&*store, "d", &[1]), (vec![1.0, 1.0], false));
    assert!(store.list_policies(&name("d")).unwrap().is_empty());
    // Ids of the deleted domain are free again; the neighbour is untouched.
    store
        .submit_policy(policy("d", "b", 1.0, &entries(&[(&[1], &[1])])))
        .unwrap();
    assert_eq!(counts_at(&*store, "dd", &[1]), (vec![2.0, 1.0], true));
    // The layout version; each domain's record and one policy's P, I and B
    // records: nothing of the deleted domain is left.
    let summary = store.backup(&mut Vec::new()).unwrap();
    assert_eq!(summary.records, 1 + 2 * 4);
}

fn stats_count_domains_keys_and_policies(backend: Backend) {
    let store = backend.store();
    assert_eq!(store.stats().unwrap().domains, 0);
    store.create_domain(spec("d", 2, 1.0)).unwrap();
    store.create_domain(spec("e", 2, 1.0)).unwrap();
    let es = entries(&[(&[1], &[0]), (&[2], &[0]), (&[2], &[1])]);
    store.submit_policy(policy("d", "a", 1.0, &es)).unwrap();
    store
        .submit_policy(policy("d", "b", 1.0, &es[..1]))
        .unwrap();
    store
        .submit_policy(policy("e", "a", 1.0, &es[2..]))
        .unwrap();
    store.retract_policy(&name("d"), "b").unwrap();
    let stats = store.stats().unwrap();
    assert_eq!((stats.domains, stats.keys, stats.policies), (2, 3, 2));
    assert!(stats.bytes_on_disk > 0);
}

/// Any run of submits and retracts leaves exactly the batch form of the
/// policies still counted.
fn the_store_always_equals_the_batch_form_of_its_counted_policies(backend: Backend) {
    let policies = prop::collection::vec(
        (
            prop::sample::select(vec![0.1, 0.7, 1e-3, 1.0, 2.5]),
            prop::collection::vec(
                (
                    // Keys of one width: the first policy fixes it.
                    prop::collection::vec(-2i64..2, 2),
                    prop::collection::btree_set(0usize..3, 1..3),
                ),
                1..8,
            ),
            any::<bool>(),
        ),
        1..8,
    );
    let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig::with_cases(12));
    let outcome = runner.run(&policies, |policies| {
        let store = backend.store_with("d", 3, 0.5);
        let mut counted = Vec::new();
        for (i, (weight, es, _)) in policies.iter().enumerate() {
            let es: Vec<Entry> = es
                .iter()
                .map(|(k, b)| (k.clone(), b.iter().copied().collect()))
                .collect();
            store
                .submit_policy(policy("d", &i.to_string(), *weight, &es))
                .unwrap();
            counted.push((i, *weight, es));
        }
        for (i, (_, _, retract)) in policies.iter().enumerate() {
            if *retract {
                store.retract_policy(&name("d"), &i.to_string()).unwrap();
                counted.retain(|(j, _, _)| *j != i);
            }
        }
        let remaining: Vec<_> = counted.into_iter().map(|(_, w, es)| (w, es)).collect();
        let (record, table) = store.snapshot(&name("d")).unwrap();
        prop_assert_eq!(record.key_count as usize, table.key_count());
        prop_assert_eq!(table, expected_table(3, 0.5, &remaining));
        Ok(())
    });
    if let Err(failure) = outcome {
        panic!("{failure}");
    }
}

contract![
    the_first_policy_fixes_the_key_width_and_a_key_of_another_is_refused,
    counts_equal_the_pseudocount_plus_the_summed_weights_of_tied_best_entries,
    get_counts_reads_each_key_in_order_at_one_version,
    a_read_of_rows_hands_out_each_key_in_order_as_get_counts_reads_it,
    a_read_of_rows_sees_one_version_while_a_writer_submits,
    read_counts_checks_the_definition_then_reads_as_get_counts_or_reads_nothing,
    read_counts_async_answers_as_read_counts,
    a_duplicate_submit_counts_nothing_and_returns_the_first_outcome,
    the_same_id_with_other_content_conflicts,
    retract_restores_the_counts_exactly,
    retracting_twice_is_harmless,
    a_retracted_id_stays_reserved,
    retracting_an_unknown_policy_is_not_found,
    a_submission_that_does_not_fit_the_domain_counts_nothing,
    creating_a_domain_again_returns_it_unless_the_definition_differs,
    everything_survives_a_restart,
    concurrent_writers_lose_no_updates,
    concurrent_submissions_count_each_policy_once_and_refuse_only_their_own,
    delete_domain_removes_all_its_data,
    stats_count_domains_keys_and_policies,
    the_store_always_equals_the_batch_form_of_its_counted_policies,
];

/// Two stores over one database: replicas of one service.
fn replicas() -> (TestDatabase, PgStore, PgStore) {
    let database = TestDatabase::create();
    let a = PgStore::connect(&database.url).unwrap();
    let b = PgStore::connect(&database.url).unwrap();
    (database, a, b)
}

#[test]
fn postgres_replicas_read_each_others_writes_and_count_a_concurrent_retry_once() {
    let (_database, a, b) = replicas();
    a.create_domain(spec("d", 2, 1.0)).unwrap();
    assert!(!b.create_domain(spec("d", 2, 1.0)).unwrap().1);
    let retry = policy("d", "p", 0.5, &entries(&[(&[1], &[0]), (&[2], &[0, 1])]));
    const SENDERS: usize = 8;
    let barrier = std::sync::Barrier::new(SENDERS);
    let outcomes: Vec<_> = std::thread::scope(|scope| {
        let senders: Vec<_> = (0..SENDERS)
            .map(|i| {
                let (store, retry, barrier) = (if i % 2 == 0 { &a } else { &b }, &retry, &barrier);
                scope.spawn(move || {
                    barrier.wait();
                    store.submit_policy(retry.clone()).unwrap()
                })
            })
            .collect();
        senders.into_iter().map(|s| s.join().unwrap()).collect()
    });
    assert_eq!(outcomes.iter().filter(|o| !o.duplicate).count(), 1);
    assert!(outcomes.iter().all(|o| o.domain_version == 1));
    for store in [&a, &b] {
        assert_eq!(counts_at(store, "d", &[1]), (vec![1.5, 1.0], true));
        assert_eq!(counts_at(store, "d", &[2]), (vec![1.5, 1.5], true));
        assert_eq!(store.get_domain(&name("d")).unwrap().policy_count, 1);
    }
}

/// A replica's writer reuses the evidence its last write left in its cache
/// only while no other replica has written since.
#[test]
fn postgres_a_replica_counts_on_top_of_what_another_wrote_since_its_own_last_write() {
    let (database, a, b) = replicas();
    a.create_domain(spec("d", 2, 1.0)).unwrap();
    let sent = [("a1", 0), ("b1", 1), ("a2", 1), ("a3", 0)];
    let policies: Vec<_> = sent
        .iter()
        .map(|&(_, action)| (0.5, entries(&[(&[1], &[action]), (&[2], &[0])])))
        .collect();
    for (&(id, _), (weight, es)) in sent.iter().zip(&policies) {
        let replica = if id.starts_with('a') { &a } else { &b };
        replica.submit_policy(policy("d", id, *weight, es)).unwrap();
    }
    let expected = expected_table(2, 1.0, &policies);
    let uncached = PgStore::connect_with_cache(&database.url, 0).unwrap();
    for store in [&a, &b, &uncached] {
        assert_eq!(store.snapshot(&name("d")).unwrap().1, expected);
        for key in [1, 2] {
            assert_eq!(
                counts_at(store, "d", &[key]),
                counts_at(&uncached, "d", &[key])
            );
        }
    }
}

/// A replica prepares a submission with the domain it last read: one
/// created again since by another replica, with more actions or the same,
/// is counted as itself.
#[test]
fn postgres_a_replica_counts_on_a_domain_another_created_again_since_it_last_read_it() {
    let (_database, a, b) = replicas();
    for n_actions in [3, 2] {
        a.create_domain(spec("d", 2, 1.0)).unwrap();
        b.get_domain(&name("d")).unwrap();
        a.delete_domain(&name("d")).unwrap();
        a.create_domain(spec("d", n_actions, 1.0)).unwrap();
        let counted = (1.0, entries(&[(&[1], &[n_actions - 1])]));
        let outcome = b
            .submit_policy(policy("d", "p", counted.0, &counted.1))
            .unwrap();
        assert_eq!(outcome.domain_version, 1);
        let expected = expected_table(n_actions, 1.0, &[counted]);
        assert_eq!(a.snapshot(&name("d")).unwrap().1, expected);
        a.delete_domain(&name("d")).unwrap();
    }
}

#[test]
fn postgres_cached_reads_follow_what_another_replica_writes_retracts_and_recreates() {
    let (_database, a, b) = replicas();
    a.create_domain(spec("d", 2, 1.0)).unwrap();
    let keys = [Key::new([1]), Key::new([2])];
    let read = |store: &PgStore| {
        let (version, counts) = get_counts(store, &name("d"), &keys).unwrap();
        let counts: Vec<_> = counts.into_iter().map(|c| (c.counts, c.observed)).collect();
        (version, counts)
    };
    let unobserved = vec![(vec![1.0, 1.0], false); 2];
    assert_eq!(read(&b), (0, unobserved.clone()));
    a.submit_policy(policy("d", "p", 2.0, &entries(&[(&[1], &[1])])))
        .unwrap();
    let counted = vec![(vec![1.0, 3.0], true), (vec![1.0, 1.0], false)];
    assert_eq!(read(&b), (1, counted.clone()));
    assert_eq!(read(&b), (1, counted));
    a.retract_policy(&name("d"), "p").unwrap();
    assert_eq!(read(&b), (2, unobserved.clone()));
    a.delete_domain(&name("d")).unwrap();
    assert!(matches!(
        get_counts(&b, &name("d"), &keys),
        Err(StoreError::DomainNotFound(_))
    ));
    // Created again, the domain starts over at version 0 with other counts.
    a.create_domain(spec("d", 2, 0.5)).unwrap();
    assert_eq!(read(&b), (0, vec![(vec![0.5, 0.5], false); 2]));
}

/// A replica checks a read against the definition it remembers, and
/// against the new one when the statement finds the domain created again
/// by another replica; a refusal by a remembered definition stands only if
/// the domain is unchanged.
#[test]
fn postgres_a_replica_checks_a_read_against_a_domain_another_created_again() {
    let (_database, a, b) = replicas();
    let keys = [Key::new([1])];
    let read = |store: &PgStore, accepts| {
        let mut reader = Reader::accepting(accepts);
        let read = store.read_counts(&name("d"), ReadKeys::Listed(&keys), &mut reader);
        (read.unwrap(), reader.shown, reader.found)
    };
    a.create_domain(spec("d", 2, 1.0)).unwrap();
    assert_eq!(read(&b, 2), (Ok(0), vec![2], vec![(vec![1.0; 2], false)]));
    a.delete_domain(&name("d")).unwrap();
    a.create_domain(spec("d", 3, 0.5)).unwrap();
    a.submit_policy(policy("d", "p", 1.0, &entries(&[(&[1], &[2])])))
        .unwrap();
    // Accepted as remembered, then shown the domain the statement found.
    let counted = vec![(vec![0.5, 0.5, 1.5], true)];
    assert_eq!(read(&b, 3), (Ok(1), vec![2, 3], counted.clone()));
    assert_eq!(read(&b, 3), (Ok(1), vec![3], counted));
    a.delete_domain(&name("d")).unwrap();
    a.create_domain(spec("d", 2, 1.0)).unwrap();
    // Accepted as remembered, then refused by the domain found.
    let refused = Err(ValidationError::new("keys", 2));
    assert_eq!(read(&b, 3), (refused.clone(), vec![3, 2], vec![]));
    // Refused as remembered, and the domain read again is the same.
    assert_eq!(read(&b, 3), (refused, vec![2], vec![]));
    a.delete_domain(&name("d")).unwrap();
    a.create_domain(spec("d", 3, 1.0)).unwrap();
    // Refused as remembered, accepted by the domain read again.
    let unobserved = vec![(vec![1.0; 3], false)];
    assert_eq!(read(&b, 3), (Ok(0), vec![2, 3], unobserved));
    // Deleted since: not found, whatever the reader says.
    a.delete_domain(&name("d")).unwrap();
    let mut refusing = Reader::accepting(2);
    let read = b.read_counts(&name("d"), ReadKeys::Listed(&keys), &mut refusing);
    assert!(
        matches!(read, Err(StoreError::DomainNotFound(_))),
        "{read:?}"
    );
}

#[test]
fn postgres_cached_reads_answer_at_one_version_while_another_replica_writes() {
    let (database, a, _) = replicas();
    // A cache smaller than what is read, so that it also starts over.
    let b = PgStore::connect_with_cache(&database.url, 25).unwrap();
    const KEYS: i64 = 40;
    const WRITES: u64 = 20;
    a.create_domain(spec("d", 2, 1.0)).unwrap();
    // Every policy counts action 0 at every key: at version v, 1 + v there.
    let all: Vec<(Vec<i64>, Vec<usize>)> = (0..KEYS).map(|k| (vec![k], vec![0])).collect();
    let keys: Vec<Key> = (0..KEYS).map(|k| Key::new([k])).collect();
    std::thread::scope(|scope| {
        scope.spawn(|| {
            for i in 0..WRITES {
                a.submit_policy(policy("d", &format!("p{i}"), 1.0, &all))
                    .unwrap();
            }
        });
        let mut last = 0;
        while last < WRITES {
            // Overlapping windows: answers mix cached and fetched keys.
            for start in [0, 10, 20] {
                let (version, counts) =
                    get_counts(&b, &name("d"), &keys[start..start + 20]).unwrap();
                assert!(version >= last, "version {version} after {last}");
                last = version;
                for c in counts {
                    assert_eq!(
                        (c.counts, c.observed),
                        (vec![1.0 + version as f64, 1.0], version > 0)
                    );
                }
            }
        }
    });
}

#[test]
fn postgres_refuses_a_schema_newer_than_it_knows() {
    let database = TestDatabase::create();
    drop(PgStore::connect(&database.url).unwrap());
    let newer = SCHEMA_VERSION + 1;
    database.execute(&format!(
        "INSERT INTO _sqlx_migrations (version, description, success, checksum, execution_time) \
         VALUES ({newer}, 'from a newer release', true, '\\x00', 0)"
    ));
    match PgStore::connect(&database.url) {
        Err(error @ StoreError::UnsupportedLayout { found, supported }) => {
            assert_eq!((found, supported), (newer, SCHEMA_VERSION));
            assert!(error.to_string().contains("upgrade action-priors"));
        }
        other => panic!("expected UnsupportedLayout, got {:?}", other.map(|_| ())),
    }
}

#[test]
fn postgres_migration_5_fixes_a_domains_key_width_from_its_evidence_unless_it_has_several() {
    let database = TestDatabase::create();
    let store = PgStore::connect(&database.url).unwrap();
    for domain in ["d", "mixed"] {
        store.create_domain(spec(domain, 2, 1.0)).unwrap();
        store
            .submit_policy(policy(domain, "a", 1.0, &entries(&[(&[1, 2], &[0])])))
            .unwrap();
    }
    drop(store);
    // Back to schema 4, where `mixed` also counted the key [5] (a length
    // byte, then the value big-endian with its sign bit flipped).
    database.execute(
        "ALTER TABLE domains DROP COLUMN key_width; \
         DELETE FROM _sqlx_migrations WHERE version = 5; \
         INSERT INTO evidence (domain_id, key, counts) \
         SELECT id, '\\x018000000000000005'::bytea, '{1, 0}' FROM domains WHERE name = 'mixed'",
    );

    let store = PgStore::connect(&database.url).unwrap();
    let width = |domain| store.get_domain(&name(domain)).unwrap().spec.key_width;
    assert_eq!((width("d"), width("mixed")), (Some(2), None));
}

/// Submissions with weights whose sums round, and retractions that make the
/// store recompute keys.
fn fill_awkwardly(store: &dyn Store) {
    store.create_domain(spec("d", 3, 0.5)).unwrap();
    store.create_domain(spec("e", 2, 2.0)).unwrap();
    let weights = [0.1, 0.7, 1e-3, 0.3, 1.0 / 3.0, 2.5e-7];
    for (i, weight) in weights.into_iter().enumerate() {
        let i = i as i64;
        let es = entries(&[
            (&[1, 0], &[0]),
            (&[1, 0], &[0, 2]),
            (&[i % 3, 0], &[1]),
            (&[-4, i], &[0, 1, 2]),
        ]);
        store
            .submit_policy(policy("d", &format!("p{i}"), weight, &es))
            .unwrap();
    }
    store.retract_policy(&name("d"), "p1").unwrap();
    store.retract_policy(&name("d"), "p4").unwrap();
    store
        .submit_policy(policy("e", "q", 0.1, &entries(&[(&[9], &[1])])))
        .unwrap();
}

fn bits(store: &dyn Store, domain: &str, keys: &[Key]) -> (u64, Vec<(Vec<u64>, bool)>) {
    let (version, counts) = get_counts(store, &name(domain), keys).unwrap();
    let bits = counts
        .into_iter()
        .map(|c| (c.counts.iter().map(|x| x.to_bits()).collect(), c.observed))
        .collect();
    (version, bits)
}

#[test]
fn both_backends_count_the_same_submissions_bit_for_bit() {
    let (sled, postgres) = (Backend::Sled.store(), Backend::Postgres.store());
    fill_awkwardly(&*sled);
    fill_awkwardly(&*postgres);
    let keys: Vec<Key> = [
        vec![1, 0],
        vec![0, 0],
        vec![2, 0],
        vec![-4, 3],
        vec![-4, 1],
        vec![8, 0],
    ]
    .into_iter()
    .map(Key::new)
    .collect();
    assert_eq!(bits(&*sled, "d", &keys), bits(&*postgres, "d", &keys));
    assert_eq!(
        sled.snapshot(&name("d")).unwrap(),
        postgres.snapshot(&name("d")).unwrap()
    );
    assert_eq!(
        sled.list_domains().unwrap(),
        postgres.list_domains().unwrap()
    );
}

fn backup_of(store: &dyn Store) -> Vec<u8> {
    let mut bytes = Vec::new();
    store.backup(&mut bytes).unwrap();
    bytes
}

#[test]
fn a_backup_moves_between_the_backends_record_for_record() {
    let sled = SledStore::temporary().unwrap();
    fill_awkwardly(&sled);
    let from_sled = backup_of(&sled);

    let database = TestDatabase::create();
    let (postgres, summary) = PgStore::restore(&database.url, &mut &from_sled[..], false).unwrap();
    assert_eq!(summary.bytes, from_sled.len() as u64);
    // The same records, times of submission included, in the same order.
    let from_postgres = backup_of(&postgres);
    assert_eq!(from_postgres, from_sled);
    for domain in ["d", "e"] {
        assert_eq!(
            postgres.snapshot(&name(domain)).unwrap(),
            sled.snapshot(&name(domain)).unwrap()
        );
        assert_eq!(
            postgres.list_policies(&name(domain)).unwrap(),
            sled.list_policies(&name(domain)).unwrap()
        );
    }
    // Counting goes on from the restored versions.
    let next = postgres
        .submit_policy(policy("d", "p9", 1.0, &entries(&[(&[1, 0], &[1])])))
        .unwrap();
    assert_eq!(
        next.domain_version,
        sled.get_domain(&name("d")).unwrap().version + 1
    );

    let dir = tempfile::tempdir().unwrap();
    let (back, _) = SledStore::restore(dir.path(), &mut &from_postgres[..], false).unwrap();
    assert_eq!(backup_of(&back), from_sled);
}

#[test]
fn restoring_into_a_database_in_use_needs_force() {
    let sled = SledStore::temporary().unwrap();
    fill_awkwardly(&sled);
    let bytes = backup_of(&sled);
    let database = TestDatabase::create();
    let postgres = PgStore::connect(&database.url).unwrap();
    postgres.create_domain(spec("other", 2, 1.0)).unwrap();
    drop(postgres);

    let refused = PgStore::restore(&database.url, &mut &bytes[..], false);
    assert!(matches!(refused, Err(BackupFileError::DatabaseNotEmpty)));
    let (forced, _) = PgStore::restore(&database.url, &mut &bytes[..], true).unwrap();
    assert_eq!(backup_of(&forced), bytes);
}
