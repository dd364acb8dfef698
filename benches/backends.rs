//! The store backends side by side in one run: sled (one server) and
//! PostgreSQL with one and with two replicas (in-process servers over one
//! database), each with its prior cache (reads after the first are hits
//! while no write moves the version) and without (every key fetched), on GetPriors of 1 and 1,000 keys, Explore and durable
//! SubmitPolicy of 10,000 entries, each with 1 and with 64 clients (each
//! over its own connection, waiting for each answer, spread evenly over the
//! replicas).
//!
//! The PostgreSQL arms create a throwaway database on the server of
//! ACTION_PRIORS_TEST_DATABASE_URL; without it only sled runs, and the bench
//! says so.

#[allow(dead_code)]
#[path = "support/priors.rs"]
mod priors;

#[allow(dead_code)]
#[path = "../tests/support/postgres.rs"]
mod test_database;

use std::future::Future;
use std::net::SocketAddr;
use std::time::Duration;

use action_priors::service::grpc::proto::GetPriorsRequest;
use action_priors::service::grpc::proto::priors_client::PriorsClient;
use action_priors::service::server::Application;
use action_priors::service::store::DEFAULT_PRIOR_CACHE_KEYS;
use clap::Parser;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use priors::{
    DOMAIN, Serve, channel, closed_loop, explore, get_priors, key, one_key, packed_keys, policy,
    prepare, runtime, submit,
};
use tokio::runtime::Runtime;
use tonic::transport::Channel;

use test_database::{TestDatabase, URL_VARIABLE};

/// Concurrent clients of each measurement.
const CLIENTS: [usize; 2] = [1, 64];

/// Where a target's servers keep their store, kept for the run.
enum Store {
    Dir(#[allow(dead_code)] tempfile::TempDir),
    Database(#[allow(dead_code)] TestDatabase),
}

/// One backend with its servers, and the most clients any bench uses.
struct Target {
    name: &'static str,
    clients: Vec<PriorsClient<Channel>>,
    _store: Store,
}

/// `replicas` servers over the store of `store_args`; their addresses.
async fn serve(store_args: &[&str], replicas: usize) -> Vec<SocketAddr> {
    let mut addrs = Vec::with_capacity(replicas);
    for _ in 0..replicas {
        let args = ["serve", "--listen", "127.0.0.1:0"]
            .into_iter()
            .chain(store_args.iter().copied());
        let Serve { settings } = Serve::parse_from(args);
        let app = Application::build(settings).await.unwrap();
        addrs.push(app.local_addr());
        tokio::spawn(app.run_until(std::future::pending()));
    }
    addrs
}

/// A target of `replicas` servers; `cache_keys` is their prior cache's
/// size over PostgreSQL.
async fn target(name: &'static str, store: Store, replicas: usize, cache_keys: &str) -> Target {
    let addrs = match &store {
        Store::Dir(dir) => serve(&["--data-dir", dir.path().to_str().unwrap()], replicas).await,
        Store::Database(database) => {
            let args = [
                "--database-url",
                &database.url,
                "--prior-cache-keys",
                cache_keys,
            ];
            serve(&args, replicas).await
        }
    };
    prepare(channel(addrs[0]).await).await;
    let most = CLIENTS.into_iter().max().unwrap();
    let mut clients = Vec::with_capacity(most);
    for i in 0..most {
        clients.push(PriorsClient::new(channel(addrs[i % replicas]).await));
    }
    Target {
        name,
        clients,
        _store: store,
    }
}

async fn targets() -> Vec<Target> {
    let sled = Store::Dir(tempfile::tempdir().unwrap());
    let mut targets = vec![target("sled", sled, 1, "").await];
    if std::env::var_os(URL_VARIABLE).is_none() {
        eprintln!(
            "the PostgreSQL arms are SKIPPED: {URL_VARIABLE} is not set; start a throwaway \
             server with `eval \"$(scripts/postgres-test-server start)\"`"
        );
        return targets;
    }
    let default_cache = DEFAULT_PRIOR_CACHE_KEYS.to_string();
    for (name, replicas, cache_keys) in [
        ("postgres_1_replica", 1, &default_cache[..]),
        ("postgres_1_replica_no_cache", 1, "0"),
        ("postgres_2_replicas", 2, &default_cache),
        ("postgres_2_replicas_no_cache", 2, "0"),
    ] {
        let database = Store::Database(TestDatabase::create());
        targets.push(target(name, database, replicas, cache_keys).await);
    }
    targets
}

fn backends(c: &mut Criterion) {
    let rt = runtime();
    let targets = rt.block_on(targets());
    let many_keys = GetPriorsRequest {
        domain: DOMAIN.into(),
        keys: (0..1000).map(key).collect(),
        ..Default::default()
    };
    for clients in CLIENTS {
        let group = |call: &str| format!("backends_{call}_{clients}_clients");
        let one_key = get_priors(&one_key());
        compare(
            c,
            &rt,
            &targets,
            &group("get_priors_1_key"),
            1,
            clients,
            one_key,
        );
        let many_keys = get_priors(&many_keys);
        compare(
            c,
            &rt,
            &targets,
            &group("get_priors_1000_keys"),
            1000,
            clients,
            many_keys,
        );
        let packed = get_priors(&packed_keys(1000));
        compare(
            c,
            &rt,
            &targets,
            &group("get_priors_1000_keys_packed"),
            1000,
            clients,
            packed,
        );
        compare(c, &rt, &targets, &group("explore"), 1, clients, explore);
        let submit = submit(policy("template", 10_000));
        compare(
            c,
            &rt,
            &targets,
            &group("submit_policy_10000_entries"),
            10_000,
            clients,
            submit,
        );
    }
}

/// Every target in one criterion group: `call` from the first `clients`
/// clients in a closed loop. An iteration is one call from each client, so
/// that all of them are busy however few iterations a slow call gets.
fn compare<F, Fut>(
    c: &mut Criterion,
    rt: &Runtime,
    targets: &[Target],
    group_name: &str,
    elements_per_call: u64,
    clients: usize,
    call: F,
) where
    F: Fn(PriorsClient<Channel>) -> Fut + Clone + Send + 'static,
    Fut: Future<Output = ()> + Send + 'static,
{
    let mut group = c.benchmark_group(group_name);
    group.throughput(Throughput::Elements(elements_per_call * clients as u64));
    group.sample_size(10);
    group.warm_up_time(Duration::from_secs(1));
    group.measurement_time(Duration::from_secs(3));
    for target in targets {
        let clients = &target.clients[..clients];
        group.bench_function(target.name, |b| {
            let calls = |iters| iters * clients.len() as u64;
            b.iter_custom(|iters| rt.block_on(closed_loop(clients, calls(iters), &call)).0)
        });
    }
    group.finish();
}

criterion_group!(benches, backends);
criterion_main!(benches);
