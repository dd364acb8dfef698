//! The prior service on loopback: GetPriors with 1 and 1,000 keys (the
//! 1,000 both per key and packed), Explore,
//! and durable SubmitPolicy of 10,000-entry policies (per entry and packed),
//! each next to a bare
//! tonic service answering the same messages without a store (the echo),
//! measured in the same run. Calls are issued 16 at a time over one channel.
//!
//! Under load: 64 clients, each over its own connection and waiting for each
//! answer before its next call, on GetPriors (1 key), Explore, SubmitPolicy
//! of small policies, and GetPriors while a writer submits without pause;
//! throughput from criterion, p50 and p99 latency printed per target.

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Mutex;
use std::time::{Duration, Instant};

#[allow(dead_code)]
#[path = "support/priors.rs"]
mod priors;

use priors::*;

use action_priors::service::grpc::proto::priors_client::PriorsClient;
use action_priors::service::grpc::proto::priors_server::{Priors, PriorsServer};
use action_priors::service::grpc::proto::{
    ExploreRequest, ExploreResponse, ExportPriorsRequest, GetPriorsRequest, GetPriorsResponse, Key,
    ListPoliciesRequest, ListPoliciesResponse, PackedPriors, Prior, RetractPolicyRequest,
    RetractPolicyResponse, SubmitPolicyRequest, SubmitPolicyResponse, SubmitTrajectoryRequest,
};
use action_priors::service::server::Application;
use clap::Parser;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use tokio::runtime::Runtime;
use tonic::transport::server::TcpIncoming;
use tonic::transport::{Channel, Server};
use tonic::{Request, Response, Status};

const IN_FLIGHT: usize = 16;
/// Clients of the load benchmark, each over its own connection.
const CLIENTS: usize = 64;
/// Entries of a policy submitted under load.
const SMALL_POLICY: usize = 10;

/// The same messages, answered from the request alone: what tonic and the
/// network cost without the store and the prior mathematics.
struct Echo;

fn echo_prior(key: Option<Key>) -> Prior {
    Prior {
        key,
        counts: vec![1.0; ACTIONS],
        probabilities: vec![1.0 / ACTIONS as f64; ACTIONS],
        observed: false,
        sample: Vec::new(),
        evidence: Vec::new(),
    }
}

#[tonic::async_trait]
impl Priors for Echo {
    async fn submit_policy(
        &self,
        request: Request<SubmitPolicyRequest>,
    ) -> Result<Response<SubmitPolicyResponse>, Status> {
        let request = request.into_inner();
        let entries = match request.key_width {
            0 => request.entries.len(),
            width => request.packed_keys.len() / (8 * width as usize),
        } as u64;
        Ok(Response::new(SubmitPolicyResponse {
            domain_version: 1,
            entries_applied: entries,
            duplicate: false,
        }))
    }

    async fn submit_trajectory(
        &self,
        _: Request<SubmitTrajectoryRequest>,
    ) -> Result<Response<SubmitPolicyResponse>, Status> {
        Err(Status::unimplemented("echo"))
    }

    async fn retract_policy(
        &self,
        _: Request<RetractPolicyRequest>,
    ) -> Result<Response<RetractPolicyResponse>, Status> {
        Err(Status::unimplemented("echo"))
    }

    async fn list_policies(
        &self,
        _: Request<ListPoliciesRequest>,
    ) -> Result<Response<ListPoliciesResponse>, Status> {
        Err(Status::unimplemented("echo"))
    }

    async fn get_priors(
        &self,
        request: Request<GetPriorsRequest>,
    ) -> Result<Response<GetPriorsResponse>, Status> {
        let request = request.into_inner();
        if request.packed {
            let n = request.packed_keys.len() / (8 * request.key_width as usize);
            let packed = PackedPriors {
                domain_version: 1,
                n_actions: ACTIONS as u32,
                key_width: request.key_width,
                keys: request.packed_keys,
                counts: 1.0f64.to_le_bytes().repeat(n * ACTIONS),
                observed: vec![0; n],
                ..Default::default()
            };
            return Ok(Response::new(GetPriorsResponse {
                domain_version: 1,
                priors: Vec::new(),
                packed: Some(packed),
            }));
        }
        let priors = request
            .keys
            .into_iter()
            .map(|k| echo_prior(Some(k)))
            .collect();
        Ok(Response::new(GetPriorsResponse {
            domain_version: 1,
            priors,
            packed: None,
        }))
    }

    async fn explore(
        &self,
        _: Request<ExploreRequest>,
    ) -> Result<Response<ExploreResponse>, Status> {
        let pmf = vec![1.0 / ACTIONS as f64; ACTIONS];
        Ok(Response::new(ExploreResponse {
            pmf,
            action: 0,
            probability: 1.0 / ACTIONS as f64,
            domain_version: 1,
        }))
    }

    type ExportPriorsStream = tokio_stream::Iter<std::vec::IntoIter<Result<Prior, Status>>>;

    async fn export_priors(
        &self,
        _: Request<ExportPriorsRequest>,
    ) -> Result<Response<Self::ExportPriorsStream>, Status> {
        Err(Status::unimplemented("echo"))
    }

    type ExportPackedPriorsStream =
        tokio_stream::Iter<std::vec::IntoIter<Result<PackedPriors, Status>>>;

    async fn export_packed_priors(
        &self,
        _: Request<ExportPriorsRequest>,
    ) -> Result<Response<Self::ExportPackedPriorsStream>, Status> {
        Err(Status::unimplemented("echo"))
    }
}

struct Servers {
    service: PriorsClient<Channel>,
    echo: PriorsClient<Channel>,
    service_addr: SocketAddr,
    echo_addr: SocketAddr,
    _data_dir: tempfile::TempDir,
}

async fn start() -> Servers {
    let data_dir = tempfile::tempdir().unwrap();
    let dir = data_dir.path().to_str().unwrap();
    let Serve { settings } =
        Serve::parse_from(["serve", "--listen", "127.0.0.1:0", "--data-dir", dir]);
    let app = Application::build(settings).await.unwrap();
    let service_addr = app.local_addr();
    tokio::spawn(app.run_until(std::future::pending()));

    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let echo_addr = listener.local_addr().unwrap();
    // As the service sets it: the builder's `tcp_nodelay` reaches only
    // listeners tonic binds itself, so the echo's connections waited on
    // Nagle's algorithm.
    let incoming = TcpIncoming::from(listener).with_nodelay(Some(true));
    tokio::spawn(
        Server::builder()
            .add_service(PriorsServer::new(Echo))
            .serve_with_incoming(incoming),
    );

    let service_channel = channel(service_addr).await;
    let service = prepare(service_channel).await;
    Servers {
        service,
        echo: PriorsClient::new(channel(echo_addr).await),
        service_addr,
        echo_addr,
        _data_dir: data_dir,
    }
}

/// Times `iters` calls made by `call`, `in_flight` at a time.
fn time_calls<F, Fut>(rt: &Runtime, iters: u64, in_flight: usize, call: F) -> Duration
where
    F: Fn() -> Fut,
    Fut: Future<Output = ()> + Send + 'static,
{
    rt.block_on(async {
        let start = Instant::now();
        let mut calls = tokio::task::JoinSet::new();
        for _ in 0..iters {
            if calls.len() == in_flight {
                calls.join_next().await.unwrap().unwrap();
            }
            calls.spawn(call());
        }
        calls.join_all().await;
        start.elapsed()
    })
}

/// A durable submit of a fresh policy of a few entries.
fn submit_small(mut client: PriorsClient<Channel>) -> Call {
    let request = SubmitPolicyRequest {
        policy_id: unique_policy_id(),
        ..policy("small", SMALL_POLICY)
    };
    Box::pin(async move {
        client.submit_policy(request).await.unwrap();
    })
}

fn service_calls(c: &mut Criterion) {
    let rt = runtime();
    let servers = rt.block_on(start());
    let targets = [("service", &servers.service), ("echo", &servers.echo)];

    let one_key = one_key();
    let many_keys = GetPriorsRequest {
        domain: DOMAIN.into(),
        keys: (0..1000).map(key).collect(),
        ..Default::default()
    };
    compare(
        c,
        &rt,
        &targets,
        "get_priors_1_key",
        1,
        IN_FLIGHT,
        get_priors(&one_key),
    );
    compare(
        c,
        &rt,
        &targets,
        "get_priors_1000_keys",
        1000,
        IN_FLIGHT,
        get_priors(&many_keys),
    );
    compare(
        c,
        &rt,
        &targets,
        "get_priors_1000_keys_packed",
        1000,
        IN_FLIGHT,
        get_priors(&packed_keys(1000)),
    );
    compare(c, &rt, &targets, "explore", 1, IN_FLIGHT, explore);
    // Durable submits, one at a time: each is flushed to disk before it returns.
    compare(
        c,
        &rt,
        &targets,
        "submit_policy_10000_entries",
        10_000,
        1,
        submit(policy("template", 10_000)),
    );
    compare(
        c,
        &rt,
        &targets,
        "submit_policy_10000_entries_packed",
        10_000,
        1,
        submit(packed_policy("template", 10_000)),
    );
}

/// 64 clients at once, each with its own connection, against the service
/// and the echo.
fn many_clients(c: &mut Criterion) {
    let rt = runtime();
    let servers = rt.block_on(start());
    let connect = |addr| {
        rt.block_on(async {
            // One more for a background writer.
            let mut clients = Vec::with_capacity(CLIENTS + 1);
            for _ in 0..=CLIENTS {
                clients.push(PriorsClient::new(channel(addr).await));
            }
            clients
        })
    };
    let targets = [
        ("service", connect(servers.service_addr)),
        ("echo", connect(servers.echo_addr)),
    ];
    let one_key = one_key();
    load(
        c,
        &rt,
        &targets,
        "load_64_clients_get_priors_1_key",
        None,
        get_priors(&one_key),
    );
    load(c, &rt, &targets, "load_64_clients_explore", None, explore);
    load(
        c,
        &rt,
        &targets,
        "load_64_clients_submit_policy_10_entries",
        None,
        submit_small,
    );
    // Readers must not wait for a writer's flush.
    load(
        c,
        &rt,
        &targets,
        "load_64_clients_get_priors_1_key_while_submitting",
        Some(submit_small),
        get_priors(&one_key),
    );
}

/// Throughput of `call` from every client of each target but the last in a
/// closed loop, with `background` (if any) called without pause on the last;
/// prints the p50 and p99 latency of `call` over all samples.
fn load<F, Fut>(
    c: &mut Criterion,
    rt: &Runtime,
    targets: &[(&str, Vec<PriorsClient<Channel>>)],
    group_name: &str,
    background: Option<fn(PriorsClient<Channel>) -> Call>,
    call: F,
) where
    F: Fn(PriorsClient<Channel>) -> Fut + Clone + Send + 'static,
    Fut: Future<Output = ()> + Send + 'static,
{
    let mut group = c.benchmark_group(group_name);
    group.throughput(Throughput::Elements(1));
    group.sample_size(10);
    for (name, connections) in targets {
        let (spare, clients) = connections.split_last().expect("clients connected");
        let latencies = Mutex::new(Vec::new());
        let writer = background.map(|background| {
            let client = spare.clone();
            rt.spawn(async move {
                loop {
                    background(client.clone()).await;
                }
            })
        });
        group.bench_function(*name, |b| {
            b.iter_custom(|iters| {
                let (elapsed, mut sample) = rt.block_on(closed_loop(clients, iters, &call));
                latencies.lock().unwrap().append(&mut sample);
                elapsed
            })
        });
        if let Some(writer) = writer {
            writer.abort();
        }
        let mut latencies = latencies.into_inner().unwrap();
        if latencies.is_empty() {
            // Filtered out.
            continue;
        }
        latencies.sort_unstable();
        let at = |q: f64| latencies[((latencies.len() - 1) as f64 * q) as usize];
        println!(
            "{group_name}/{name}: {} calls, p50 {:?}, p99 {:?}",
            latencies.len(),
            at(0.5),
            at(0.99)
        );
    }
    group.finish();
}

/// The service and the echo side by side in one criterion group.
fn compare<F, Fut>(
    c: &mut Criterion,
    rt: &Runtime,
    targets: &[(&str, &PriorsClient<Channel>)],
    group_name: &str,
    elements_per_call: u64,
    in_flight: usize,
    call: F,
) where
    F: Fn(PriorsClient<Channel>) -> Fut,
    Fut: Future<Output = ()> + Send + 'static,
{
    let mut group = c.benchmark_group(group_name);
    group.throughput(Throughput::Elements(elements_per_call));
    if in_flight == 1 {
        group.sample_size(10);
    }
    for (name, client) in targets {
        group.bench_function(*name, |b| {
            b.iter_custom(|iters| time_calls(rt, iters, in_flight, || call((*client).clone())))
        });
    }
    group.finish();
}

criterion_group!(benches, service_calls, many_clients);
criterion_main!(benches);
