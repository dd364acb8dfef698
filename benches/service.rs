//! The prior service on loopback: GetPriors with 1 and 1,000 keys, Explore,
//! and durable SubmitPolicy of 10,000-entry policies, each next to a bare
//! tonic service answering the same messages without a store (the echo),
//! measured in the same run. Calls are issued 16 at a time over one channel.

use std::future::Future;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use action_priors::service::config::ServeSettings;
use action_priors::service::grpc::proto::domains_client::DomainsClient;
use action_priors::service::grpc::proto::priors_client::PriorsClient;
use action_priors::service::grpc::proto::priors_server::{Priors, PriorsServer};
use action_priors::service::grpc::proto::{
    CreateDomainRequest, Domain, ExploreRequest, ExploreResponse, ExportPriorsRequest,
    GetPriorsRequest, GetPriorsResponse, Key, KeyKind, ListPoliciesRequest, ListPoliciesResponse,
    PolicyEntry, Prior, RetractPolicyRequest, RetractPolicyResponse, SubmitPolicyRequest,
    SubmitPolicyResponse,
};
use action_priors::service::server::Application;
use clap::Parser;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use tokio::runtime::Runtime;
use tonic::transport::{Channel, Server};
use tonic::{Request, Response, Status};

const DOMAIN: &str = "bench";
const ACTIONS: usize = 6;
const IN_FLIGHT: usize = 16;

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
        let entries = request.into_inner().entries.len() as u64;
        Ok(Response::new(SubmitPolicyResponse {
            domain_version: 1,
            entries_applied: entries,
            duplicate: false,
        }))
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
        let priors = request
            .into_inner()
            .keys
            .into_iter()
            .map(|k| echo_prior(Some(k)))
            .collect();
        Ok(Response::new(GetPriorsResponse {
            domain_version: 1,
            priors,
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
}

#[derive(Parser)]
struct Serve {
    #[command(flatten)]
    settings: ServeSettings,
}

struct Servers {
    service: PriorsClient<Channel>,
    echo: PriorsClient<Channel>,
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
    let incoming = tokio_stream::wrappers::TcpListenerStream::new(listener);
    tokio::spawn(
        Server::builder()
            .tcp_nodelay(true)
            .add_service(PriorsServer::new(Echo))
            .serve_with_incoming(incoming),
    );

    let channel = |addr: SocketAddr| async move {
        Channel::from_shared(format!("http://{addr}"))
            .unwrap()
            .connect()
            .await
            .unwrap()
    };
    let service_channel = channel(service_addr).await;
    DomainsClient::new(service_channel.clone())
        .create_domain(CreateDomainRequest {
            domain: Some(Domain {
                name: DOMAIN.into(),
                actions: (0..ACTIONS).map(|a| format!("a{a}")).collect(),
                key_kind: KeyKind::State as i32,
                ..Default::default()
            }),
        })
        .await
        .unwrap();
    let mut service = PriorsClient::new(service_channel);
    service
        .submit_policy(policy("warm-up", 10_000))
        .await
        .unwrap();
    Servers {
        service,
        echo: PriorsClient::new(channel(echo_addr).await),
        _data_dir: data_dir,
    }
}

fn key(i: usize) -> Key {
    Key {
        values: vec![(i % 1000) as i64, (i / 1000) as i64],
    }
}

fn policy(id: &str, entries: usize) -> SubmitPolicyRequest {
    SubmitPolicyRequest {
        domain: DOMAIN.into(),
        policy_id: id.into(),
        entries: (0..entries)
            .map(|i| PolicyEntry {
                key: Some(key(i)),
                best_actions: vec![(i % ACTIONS) as u32],
                q_values: Vec::new(),
            })
            .collect(),
        ..Default::default()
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

fn service_calls(c: &mut Criterion) {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap();
    let servers = rt.block_on(start());
    let targets = [("service", &servers.service), ("echo", &servers.echo)];

    let one_key = GetPriorsRequest {
        domain: DOMAIN.into(),
        keys: vec![key(7)],
        ..Default::default()
    };
    let many_keys = GetPriorsRequest {
        domain: DOMAIN.into(),
        keys: (0..1000).map(key).collect(),
        ..Default::default()
    };
    let explore = ExploreRequest {
        domain: DOMAIN.into(),
        key: Some(key(7)),
        epsilon: 0.3,
        q_values: vec![0.0, 1.0, 1.0, -2.0, 0.5, 0.0],
        ..Default::default()
    };

    let get_priors = |request: &GetPriorsRequest| {
        let request = request.clone();
        move |mut client: PriorsClient<Channel>| {
            let request = request.clone();
            async move {
                client.get_priors(request).await.unwrap();
            }
        }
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
        "explore",
        1,
        IN_FLIGHT,
        move |mut client: PriorsClient<Channel>| {
            let request = explore.clone();
            async move {
                client.explore(request).await.unwrap();
            }
        },
    );
    // Durable submits, one at a time: each is flushed to disk before it returns.
    let template = policy("template", 10_000);
    compare(
        c,
        &rt,
        &targets,
        "submit_policy_10000_entries",
        10_000,
        1,
        move |mut client: PriorsClient<Channel>| {
            let request = SubmitPolicyRequest {
                policy_id: unique_policy_id(),
                ..template.clone()
            };
            async move {
                client.submit_policy(request).await.unwrap();
            }
        },
    );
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

/// Policy ids unique across criterion's repeated iterations, so that every
/// submit counts (a repeated id would be answered as a duplicate).
fn unique_policy_id() -> String {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    format!(
        "p{}",
        NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    )
}

criterion_group!(benches, service_calls);
criterion_main!(benches);
