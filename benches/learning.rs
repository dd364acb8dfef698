//! Learning over gRPC on loopback: session steps per second over one stream
//! (pipelined, as fast as the server answers) and the round-trip latency of
//! one step (lockstep, as a client that waits for each action steps); and a
//! server-side run's environment steps per second next to the same run made
//! through the library in the same process.

use std::ops::ControlFlow;
use std::time::{Duration, Instant};

use action_priors::engine::run;
use action_priors::service::config::ServeSettings;
use action_priors::service::grpc::proto::domains_client::DomainsClient;
use action_priors::service::grpc::proto::runs_client::RunsClient;
use action_priors::service::grpc::proto::session_request::Kind;
use action_priors::service::grpc::proto::sessions_client::SessionsClient;
use action_priors::service::grpc::proto::{
    self, CreateDomainRequest, Domain, GetRunRequest, Key, KeyKind, PriorChoice, PriorKind,
    RunSpec, SessionOpen, SessionRequest, SessionResponse, SessionStep, TaskChoice, TaskComponents,
    WatchRunRequest, task_choice,
};
use action_priors::service::grpc::run_record;
use action_priors::service::server::Application;
use clap::Parser;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use tokio::runtime::Runtime;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Streaming;
use tonic::transport::Channel;

const DOMAIN: &str = "bench";
/// Steps a pipelining client keeps in flight.
const WINDOW: u64 = 64;

#[derive(Parser)]
struct Serve {
    #[command(flatten)]
    settings: ServeSettings,
}

async fn start_server(data_dir: &std::path::Path) -> Channel {
    let dir = data_dir.to_str().unwrap();
    let Serve { settings } =
        Serve::parse_from(["serve", "--listen", "127.0.0.1:0", "--data-dir", dir]);
    let app = Application::build(settings).await.unwrap();
    let addr = app.local_addr();
    tokio::spawn(app.run_until(std::future::pending()));
    let channel = Channel::from_shared(format!("http://{addr}"))
        .unwrap()
        .connect()
        .await
        .unwrap();
    DomainsClient::new(channel.clone())
        .create_domain(CreateDomainRequest {
            domain: Some(Domain {
                name: DOMAIN.into(),
                actions: (0..6).map(|a| format!("a{a}")).collect(),
                key_kind: KeyKind::State as i32,
                ..Default::default()
            }),
        })
        .await
        .unwrap();
    channel
}

/// An open session: the request sender and the response stream.
struct Session {
    requests: mpsc::Sender<SessionRequest>,
    responses: Streaming<SessionResponse>,
    next_state: i64,
}

impl Session {
    async fn open(channel: Channel) -> Session {
        let (requests, receiver) = mpsc::channel(2 * WINDOW as usize);
        let open = SessionOpen {
            domain: DOMAIN.into(),
            seed: Some(1),
            ..Default::default()
        };
        requests
            .send(SessionRequest {
                kind: Some(Kind::Open(open)),
            })
            .await
            .unwrap();
        let mut responses = SessionsClient::new(channel)
            .learn(ReceiverStream::new(receiver))
            .await
            .unwrap()
            .into_inner();
        responses
            .message()
            .await
            .unwrap()
            .expect("the session opens");
        Session {
            requests,
            responses,
            next_state: 0,
        }
    }

    /// A step in a 1,000-state environment where every step earns -1.
    async fn send(&mut self) {
        let step = SessionStep {
            state: Some(Key {
                values: vec![self.next_state % 1000],
            }),
            reward: -1.0,
            ..Default::default()
        };
        self.next_state += 1;
        self.requests
            .send(SessionRequest {
                kind: Some(Kind::Step(step)),
            })
            .await
            .unwrap();
    }

    async fn receive(&mut self) {
        self.responses.message().await.unwrap().expect("an action");
    }

    /// `steps` steps, at most `window` unanswered at any time.
    async fn steps(&mut self, steps: u64, window: u64) -> Duration {
        let started = Instant::now();
        let mut sent = 0;
        let mut answered = 0;
        while answered < steps {
            while sent < steps && sent - answered < window {
                self.send().await;
                sent += 1;
            }
            self.receive().await;
            answered += 1;
        }
        started.elapsed()
    }
}

fn session_steps(c: &mut Criterion) {
    let rt = Runtime::new().unwrap();
    let data_dir = tempfile::tempdir().unwrap();
    let channel = rt.block_on(start_server(data_dir.path()));
    let mut group = c.benchmark_group("session_steps_one_stream");
    group.throughput(Throughput::Elements(1));
    for (name, window) in [("pipelined", WINDOW), ("lockstep_round_trip", 1)] {
        let mut session = rt.block_on(Session::open(channel.clone()));
        group.bench_function(name, |b| {
            b.iter_custom(|iters| rt.block_on(session.steps(iters, window)))
        });
    }
    group.finish();
}

/// The fixed factory, a 4-component task, uniform exploration, 8 repeats:
/// long enough (about half a second) that the fixed costs of a call are
/// small beside the learning.
fn run_spec() -> RunSpec {
    RunSpec {
        environment: proto::Environment::Fixed.into(),
        task: Some(TaskChoice {
            kind: Some(task_choice::Kind::Components(TaskComponents {
                components: vec![1, 4, 6, 9],
            })),
        }),
        prior: Some(PriorChoice {
            kind: PriorKind::Uniform.into(),
            ..Default::default()
        }),
        episodes: 500,
        repeats: 8,
        seed: 42,
        ..Default::default()
    }
}

async fn server_run(channel: Channel) -> (Duration, u64, run::RunSpec) {
    let mut runs = RunsClient::new(channel);
    let started = Instant::now();
    let id = runs.start_run(run_spec()).await.unwrap().into_inner().id;
    let mut events = runs
        .watch_run(WatchRunRequest { id: id.clone() })
        .await
        .unwrap()
        .into_inner();
    while events.message().await.unwrap().is_some() {}
    let elapsed = started.elapsed();
    let run = runs
        .get_run(GetRunRequest { id })
        .await
        .unwrap()
        .into_inner();
    let steps = run.steps;
    let record = run_record(run).expect("the server's run converts back");
    (elapsed, steps, record.definition.spec)
}

fn run_steps(c: &mut Criterion) {
    let rt = Runtime::new().unwrap();
    let data_dir = tempfile::tempdir().unwrap();
    let channel = rt.block_on(start_server(data_dir.path()));
    // The library runs exactly the spec the server ran, defaults filled in.
    let (_, steps, library_spec) = rt.block_on(server_run(channel.clone()));
    let mut group = c.benchmark_group("run_env_steps_fixed_factory_4_components");
    group
        .throughput(Throughput::Elements(steps))
        .sample_size(10);
    group.bench_function("server_run_over_grpc", |b| {
        b.iter_custom(|iters| {
            (0..iters)
                .map(|_| rt.block_on(server_run(channel.clone())).0)
                .sum()
        })
    });
    group.bench_function("library_run", |b| {
        b.iter(|| run::execute(&library_spec, None, |_| ControlFlow::Continue(())).unwrap())
    });
    group.finish();
}

criterion_group!(benches, session_steps, run_steps);
criterion_main!(benches);
