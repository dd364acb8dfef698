//! What the benchmarks of the prior service share: the `bench` domain, its
//! keys and policies, servers' settings, the calls and a closed loop of
//! clients.

use std::future::Future;
use std::net::SocketAddr;
use std::pin::Pin;
use std::time::{Duration, Instant};

use action_priors::service::config::ServeSettings;
use action_priors::service::grpc::proto::domains_client::DomainsClient;
use action_priors::service::grpc::proto::priors_client::PriorsClient;
use action_priors::service::grpc::proto::{
    CreateDomainRequest, Domain, ExploreRequest, GetPriorsRequest, Key, KeyKind, PolicyEntry,
    SubmitPolicyRequest,
};
use clap::Parser;
use tokio::runtime::Runtime;
use tonic::transport::Channel;

pub const DOMAIN: &str = "bench";
pub const ACTIONS: usize = 6;

#[derive(Parser)]
pub struct Serve {
    #[command(flatten)]
    pub settings: ServeSettings,
}

pub async fn channel(addr: SocketAddr) -> Channel {
    Channel::from_shared(format!("http://{addr}"))
        .unwrap()
        .connect()
        .await
        .unwrap()
}

/// Creates the `bench` domain: state-keyed, of `ACTIONS` actions.
pub async fn create_domain(channel: Channel) {
    DomainsClient::new(channel)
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
}

/// Creates the `bench` domain and submits one 10,000-entry policy, so that
/// reads find evidence; the client to go on with.
pub async fn prepare(channel: Channel) -> PriorsClient<Channel> {
    create_domain(channel.clone()).await;
    let mut client = PriorsClient::new(channel);
    client
        .submit_policy(policy("warm-up", 10_000))
        .await
        .unwrap();
    client
}

pub fn key(i: usize) -> Key {
    Key {
        values: vec![(i % 1000) as i64, (i / 1000) as i64],
    }
}

pub fn policy(id: &str, entries: usize) -> SubmitPolicyRequest {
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

pub fn runtime() -> Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap()
}

pub fn one_key() -> GetPriorsRequest {
    GetPriorsRequest {
        domain: DOMAIN.into(),
        keys: vec![key(7)],
        ..Default::default()
    }
}

/// The first `n` keys as one packed column, to be answered as one packed block.
pub fn packed_keys(n: usize) -> GetPriorsRequest {
    GetPriorsRequest {
        domain: DOMAIN.into(),
        packed: true,
        key_width: 2,
        packed_keys: (0..n)
            .flat_map(|i| key(i).values)
            .flat_map(i64::to_le_bytes)
            .collect(),
        ..Default::default()
    }
}

pub fn explore_request() -> ExploreRequest {
    ExploreRequest {
        domain: DOMAIN.into(),
        key: Some(key(7)),
        epsilon: 0.3,
        q_values: vec![0.0, 1.0, 1.0, -2.0, 0.5, 0.0],
        ..Default::default()
    }
}

/// One call in flight, boxed so that call makers can be named.
pub type Call = Pin<Box<dyn Future<Output = ()> + Send>>;

pub fn get_priors(
    request: &GetPriorsRequest,
) -> impl Fn(PriorsClient<Channel>) -> Call + Clone + Send + 'static {
    let request = request.clone();
    move |mut client: PriorsClient<Channel>| {
        let request = request.clone();
        Box::pin(async move {
            client.get_priors(request).await.unwrap();
        })
    }
}

pub async fn explore(mut client: PriorsClient<Channel>) {
    client.explore(explore_request()).await.unwrap();
}

/// `policy(id, entries)` as packed columns.
pub fn packed_policy(id: &str, entries: usize) -> SubmitPolicyRequest {
    let mut best_actions = vec![0; entries * ACTIONS];
    for i in 0..entries {
        best_actions[i * ACTIONS + i % ACTIONS] = 1;
    }
    SubmitPolicyRequest {
        key_width: 2,
        packed_keys: (0..entries)
            .flat_map(|i| key(i).values)
            .flat_map(i64::to_le_bytes)
            .collect(),
        packed_best_actions: best_actions,
        ..policy(id, 0)
    }
}

/// A durable submit of `template` under a fresh policy id.
pub fn submit(
    template: SubmitPolicyRequest,
) -> impl Fn(PriorsClient<Channel>) -> Call + Clone + Send + 'static {
    move |mut client: PriorsClient<Channel>| {
        let request = SubmitPolicyRequest {
            policy_id: unique_policy_id(),
            ..template.clone()
        };
        Box::pin(async move {
            client.submit_policy(request).await.unwrap();
        })
    }
}

/// `iters` calls spread over the clients, each client calling in turn;
/// the wall time and every call's latency.
pub async fn closed_loop<F, Fut>(
    clients: &[PriorsClient<Channel>],
    iters: u64,
    call: &F,
) -> (Duration, Vec<Duration>)
where
    F: Fn(PriorsClient<Channel>) -> Fut + Clone + Send + 'static,
    Fut: Future<Output = ()> + Send + 'static,
{
    let n = clients.len() as u64;
    let start = Instant::now();
    let mut tasks = tokio::task::JoinSet::new();
    for (i, client) in clients.iter().enumerate() {
        let calls = iters / n + u64::from((i as u64) < iters % n);
        let (client, call) = (client.clone(), call.clone());
        tasks.spawn(async move {
            let mut latencies = Vec::with_capacity(calls as usize);
            for _ in 0..calls {
                let sent = Instant::now();
                call(client.clone()).await;
                latencies.push(sent.elapsed());
            }
            latencies
        });
    }
    let latencies = tasks.join_all().await.concat();
    (start.elapsed(), latencies)
}

/// Policy ids unique across criterion's repeated iterations, so that every
/// submit counts (a repeated id would be answered as a duplicate).
pub fn unique_policy_id() -> String {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    format!(
        "p{}",
        NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    )
}
