//! Sessions on loopback, lock-step (each reply awaited before the next
//! request): one environment per message (`SessionStep`) next to 64 per
//! message (`SessionSteps`), measured in the same run against the release
//! server binary in its own process; beside them a bare tonic echo of the
//! 64-environment messages, which learns nothing (the floor of a lock-step
//! round trip on this machine), served both in the bench process and, like
//! the server, in a process of its own (this bench binary run again); then
//! the server's CPU time per environment step of the 64-environment stream
//! (Linux: /proc/<pid>/stat).

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::pin::Pin;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use action_priors::service::grpc::proto::session_request::Kind;
use action_priors::service::grpc::proto::session_response::Kind as Reply;
use action_priors::service::grpc::proto::sessions_client::SessionsClient;
use action_priors::service::grpc::proto::sessions_server::{Sessions, SessionsServer};
use action_priors::service::grpc::proto::{
    Key, SessionActions, SessionOpen, SessionOpened, SessionRequest, SessionResponse, SessionStep,
};
use criterion::{Criterion, Throughput, criterion_group};
use futures_util::StreamExt;
use tokio::runtime::Runtime;
use tokio::sync::mpsc;
use tokio_stream::wrappers::{ReceiverStream, TcpListenerStream};
use tonic::{Request, Response, Status, Streaming};

#[allow(dead_code)]
#[path = "support/priors.rs"]
mod priors;

use priors::{DOMAIN, channel, create_domain};

#[path = "support/walk.rs"]
mod walk;

use walk::ENVIRONMENTS;

/// Set in the environment of this bench binary run again as the echo's
/// process.
const ECHO_PROCESS: &str = "ACTION_PRIORS_BENCH_ECHO_PROCESS";

/// A process serving on a free loopback port: the server binary over a
/// temporary store, or the echo.
struct Server {
    process: Child,
    address: SocketAddr,
    /// The server's store; the echo keeps none.
    _data_dir: Option<tempfile::TempDir>,
}

impl Server {
    fn start() -> Server {
        let data_dir = tempfile::tempdir().unwrap();
        let mut command = Command::new(env!("CARGO_BIN_EXE_action-priors"));
        command
            .args(["serve", "--listen", "127.0.0.1:0", "--data-dir"])
            .arg(data_dir.path());
        Server::spawn(command, Some(data_dir))
    }

    fn start_echo() -> Server {
        let mut command = Command::new(std::env::current_exe().unwrap());
        command.env(ECHO_PROCESS, "1");
        Server::spawn(command, None)
    }

    /// Runs `command` until it prints the address it listens on.
    fn spawn(mut command: Command, data_dir: Option<tempfile::TempDir>) -> Server {
        let mut process = command
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let mut line = String::new();
        BufReader::new(process.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        let address = line
            .trim()
            .strip_prefix("listening on ")
            .unwrap()
            .parse()
            .unwrap();
        Server {
            process,
            address,
            _data_dir: data_dir,
        }
    }

    /// User plus system CPU time of the server process so far.
    fn cpu_time(&self) -> Duration {
        let stat = std::fs::read_to_string(format!("/proc/{}/stat", self.process.id())).unwrap();
        // Fields after the command name, which ends with the last ')'.
        let fields: Vec<&str> = stat[stat.rfind(')').unwrap() + 2..].split(' ').collect();
        let ticks: u64 = fields[11].parse::<u64>().unwrap() + fields[12].parse::<u64>().unwrap();
        // The kernel's USER_HZ is 100 on every Linux this runs on.
        Duration::from_millis(ticks * 10)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.process.kill();
        let _ = self.process.wait();
    }
}

/// Answers each request of a `Learn` stream at once with a reply of the
/// session's shape (an action per environment), learning nothing.
struct Echo;

type EchoStream = Pin<Box<dyn futures_util::Stream<Item = Result<SessionResponse, Status>> + Send>>;

#[tonic::async_trait]
impl Sessions for Echo {
    type LearnStream = EchoStream;

    async fn learn(
        &self,
        request: Request<Streaming<SessionRequest>>,
    ) -> Result<Response<EchoStream>, Status> {
        let replies = request.into_inner().map(|request| {
            let kind = match request?.kind {
                Some(Kind::Steps(steps)) => Reply::Actions(SessionActions {
                    actions: vec![0; steps.rewards.len() / 8],
                    ..Default::default()
                }),
                _ => Reply::Opened(SessionOpened::default()),
            };
            Ok(SessionResponse { kind: Some(kind) })
        });
        Ok(Response::new(Box::pin(replies)))
    }
}

/// The echo served on a free loopback port by a runtime of its own, with as
/// many workers as the server binary's; `bound` learns the port.
fn serve_echo(bound: impl FnOnce(SocketAddr)) {
    let runtime = tokio::runtime::Runtime::new().unwrap();
    runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        bound(listener.local_addr().unwrap());
        let incoming = TcpListenerStream::new(listener)
            .map(|stream| stream.inspect(|s| s.set_nodelay(true).unwrap()));
        tonic::transport::Server::builder()
            .add_service(SessionsServer::new(Echo))
            .serve_with_incoming(incoming)
            .await
            .unwrap();
    });
}

/// The echo on threads of the bench process.
fn start_echo_in_process() -> SocketAddr {
    let (sender, receiver) = std::sync::mpsc::channel();
    std::thread::spawn(move || serve_echo(|address| sender.send(address).unwrap()));
    receiver.recv().unwrap()
}

/// An open session stepped lock-step, with each environment's position.
struct Stream {
    requests: mpsc::Sender<SessionRequest>,
    responses: Streaming<SessionResponse>,
    clock: u64,
}

impl Stream {
    async fn open(address: SocketAddr, environments: u32) -> Stream {
        let channel = channel(address).await;
        let (requests, receiver) = mpsc::channel(4);
        let mut responses = SessionsClient::new(channel)
            .learn(ReceiverStream::new(receiver))
            .await
            .unwrap()
            .into_inner();
        let open = SessionOpen {
            domain: DOMAIN.into(),
            seed: Some(1),
            environments,
            ..Default::default()
        };
        requests
            .send(SessionRequest {
                kind: Some(Kind::Open(open)),
            })
            .await
            .unwrap();
        responses.message().await.unwrap().unwrap();
        Stream {
            requests,
            responses,
            clock: 0,
        }
    }

    async fn exchange(&mut self, kind: Kind) -> Reply {
        self.clock += 1;
        self.requests
            .send(SessionRequest { kind: Some(kind) })
            .await
            .unwrap();
        self.responses
            .message()
            .await
            .unwrap()
            .and_then(|r| r.kind)
            .unwrap()
    }

    async fn step_one(&mut self) {
        let (state, terminal) = walk::position(self.clock, 0);
        let step = SessionStep {
            state: Some(Key {
                values: vec![state],
            }),
            reward: -1.0,
            terminal,
            ..Default::default()
        };
        self.exchange(Kind::Step(step)).await;
    }

    async fn step_many(&mut self) {
        let steps = walk::steps(self.clock);
        let Reply::Actions(_) = self.exchange(Kind::Steps(steps)).await else {
            panic!("expected actions");
        };
    }
}

fn time(rt: &Runtime, stream: &mut Stream, iters: u64, vector: bool) -> Duration {
    rt.block_on(async {
        let start = Instant::now();
        for _ in 0..iters {
            if vector {
                stream.step_many().await;
            } else {
                stream.step_one().await;
            }
        }
        start.elapsed()
    })
}

fn sessions(c: &mut Criterion) {
    // A lock-step client has one thing to do at a time: on one thread its
    // tasks (the call, hyper's request-body pipe, the connection) hand each
    // message over without waking another thread.
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let server = Server::start();
    rt.block_on(async { create_domain(channel(server.address).await).await });
    let mut single = rt.block_on(Stream::open(server.address, 1));
    let mut vector = rt.block_on(Stream::open(server.address, ENVIRONMENTS as u32));
    let mut echo = rt.block_on(Stream::open(start_echo_in_process(), ENVIRONMENTS as u32));
    let echo_process = Server::start_echo();
    let mut echo_apart = rt.block_on(Stream::open(echo_process.address, ENVIRONMENTS as u32));

    let mut group = c.benchmark_group("session_lock_step");
    group.throughput(Throughput::Elements(1));
    group.bench_function("1_environment_per_message", |b| {
        b.iter_custom(|iters| time(&rt, &mut single, iters, false))
    });
    group.throughput(Throughput::Elements(ENVIRONMENTS as u64));
    group.bench_function("64_environments_per_message", |b| {
        b.iter_custom(|iters| time(&rt, &mut vector, iters, true))
    });
    group.bench_function("64_environments_per_message_bare_echo", |b| {
        b.iter_custom(|iters| time(&rt, &mut echo, iters, true))
    });
    group.bench_function("64_environments_per_message_bare_echo_own_process", |b| {
        b.iter_custom(|iters| time(&rt, &mut echo_apart, iters, true))
    });
    group.finish();

    // Long enough for the kernel's 10 ms CPU-time ticks to be precise to 1%.
    let batches = 100_000;
    for (name, process, stream) in [
        ("64_environments_per_message", &server, &mut vector),
        (
            "64_environments_per_message_bare_echo_own_process",
            &echo_process,
            &mut echo_apart,
        ),
    ] {
        let before = process.cpu_time();
        let wall = time(&rt, stream, batches, true);
        let cpu = process.cpu_time() - before;
        let steps = batches as f64 * ENVIRONMENTS as f64;
        eprintln!(
            "session_lock_step/{name}: serving process's CPU {:.3} us per environment step \
             ({:.0} environment steps/s over {:.1} s)",
            cpu.as_secs_f64() * 1e6 / steps,
            steps / wall.as_secs_f64(),
            wall.as_secs_f64()
        );
    }
}

criterion_group!(benches, sessions);

fn main() {
    if std::env::var_os(ECHO_PROCESS).is_some() {
        serve_echo(|address| println!("listening on {address}"));
        return;
    }
    benches();
    Criterion::default().configure_from_args().final_summary();
}
