//! 10 000 seeded random and malformed requests against a running server, to
//! every RPC of every service (streams included, their first message or a
//! later one malformed): every one is answered with a refusal, none with a
//! server fault, each is logged and counted once, the store is unchanged
//! byte for byte, and the server still answers health checks afterwards.

use std::collections::{BTreeMap, HashMap};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use action_priors::service::grpc::proto::runs_client::RunsClient;
use action_priors::service::grpc::proto::session_request::Kind;
use action_priors::service::grpc::proto::sessions_client::SessionsClient;
use action_priors::service::grpc::proto::{
    self, AnalyzeFeaturesRequest, CancelRunRequest, DeleteDomainRequest, Domain, ExploreRequest,
    ExportPriorsRequest, FILE_DESCRIPTOR_SET, GetDomainRequest, GetPriorsRequest, GetRunRequest,
    Key, LearnerSettings, ListDomainsRequest, ListPoliciesRequest, ListRunsRequest, PolicyEntry,
    PriorChoice, PriorKind, RetractPolicyRequest, RunSpec, SessionOpen, SessionRequest,
    SessionStep, SessionSteps, SubmitPolicyRequest, SubmitTrajectoryRequest, TaskChoice,
    TrajectoryStep, WatchRunRequest, task_choice,
};
use bytes::Bytes;
use prost::Message;
use rand::seq::IndexedRandom;
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use tokio::task::JoinSet;
use tonic::transport::Channel;
use tonic::{Code, Status};
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};
use tracing::field::{Field, Visit};
use tracing_subscriber::layer::{Context, Layer, SubscriberExt};

use crate::backup::backup_bytes;
use crate::helpers::{GRID, TestApp, best, grid_domain, spawn_app_with, weighted};
use crate::metrics::{http_get, spawn_with_metrics};

const REQUESTS: usize = 10_000;
const IN_FLIGHT: usize = 32;
const SEED: u64 = 0x0bad_5eed;

/// What the server may answer to a well-formed but invalid request (a
/// stored domain unfit for a run, a session step before its open, are
/// FAILED_PRECONDITION).
const REFUSALS: [Code; 5] = [
    Code::InvalidArgument,
    Code::NotFound,
    Code::AlreadyExists,
    Code::OutOfRange,
    Code::FailedPrecondition,
];

/// What no request, however malformed, may be answered: the codes of
/// server faults.
const FAULTS: [Code; 3] = [Code::Internal, Code::Unknown, Code::DataLoss];

/// A path the API does not serve.
const NO_SUCH_METHOD: &str = "/actionpriors.v1.Priors/NoSuchMethod";

type Rand = Xoshiro256PlusPlus;

/// Every RPC of the API as its path (`/package.Service/Method`), from the
/// compiled descriptors: a new RPC is fuzzed, or the test fails.
fn api_paths() -> Vec<String> {
    let set = prost_types::FileDescriptorSet::decode(FILE_DESCRIPTOR_SET).unwrap();
    set.file
        .iter()
        .filter(|file| file.package() == "actionpriors.v1")
        .flat_map(|file| {
            file.service.iter().flat_map(move |service| {
                let name = format!("/{}.{}", file.package(), service.name());
                service
                    .method
                    .iter()
                    .map(move |method| format!("{name}/{}", method.name()))
            })
        })
        .collect()
}

enum Call {
    Submit(SubmitPolicyRequest),
    Demonstrate(SubmitTrajectoryRequest),
    GetPriors(GetPriorsRequest),
    Explore(ExploreRequest),
    Create(Domain),
    Retract(RetractPolicyRequest),
    Delete(String),
    GetDomain(String),
    Analyze(AnalyzeFeaturesRequest),
    ListPolicies(String),
    Export {
        domain: String,
        packed: bool,
    },
    StartRun(Box<RunSpec>),
    /// WatchRun, GetRun or CancelRun of an id.
    RunId(&'static str, String),
    /// The messages of one Learn stream, the last (at least) malformed.
    Learn(Vec<SessionRequest>),
    /// Bytes sent as a gRPC request body over a raw HTTP/2 stream; `reset`
    /// abandons the stream half-sent instead of ending it.
    Raw {
        path: String,
        body: Vec<u8>,
        reset: bool,
    },
}

impl Call {
    /// A short description for failure messages (requests may be huge).
    fn describe(&self) -> String {
        let text = match self {
            Call::Submit(r) => format!("{r:?}"),
            Call::Demonstrate(r) => format!("{r:?}"),
            Call::GetPriors(r) => format!("{r:?}"),
            Call::Explore(r) => format!("{r:?}"),
            Call::Create(r) => format!("{r:?}"),
            Call::Retract(r) => format!("{r:?}"),
            Call::Delete(name) => format!("delete {name:?}"),
            Call::GetDomain(name) => format!("get domain {name:?}"),
            Call::Analyze(r) => format!("{r:?}"),
            Call::ListPolicies(name) => format!("list policies {name:?}"),
            Call::Export { domain, packed } => format!("export {domain:?} packed={packed}"),
            Call::StartRun(spec) => format!("{spec:?}"),
            Call::RunId(method, id) => format!("{method} {id:?}"),
            Call::Learn(messages) => format!("{messages:?}"),
            Call::Raw { path, reset, .. } => format!("raw {path} reset={reset}"),
        };
        text.chars().take(300).collect()
    }

    /// The path of the RPC called, and whether the call ends as a call (a
    /// reset stream may be cut off before it is logged).
    fn path(&self) -> (String, bool) {
        let path = |service: &str, method: &str| format!("/actionpriors.v1.{service}/{method}");
        let path = match self {
            Call::Submit(_) => path("Priors", "SubmitPolicy"),
            Call::Demonstrate(_) => path("Priors", "SubmitTrajectory"),
            Call::GetPriors(_) => path("Priors", "GetPriors"),
            Call::Explore(_) => path("Priors", "Explore"),
            Call::Create(_) => path("Domains", "CreateDomain"),
            Call::Retract(_) => path("Priors", "RetractPolicy"),
            Call::Delete(_) => path("Domains", "DeleteDomain"),
            Call::GetDomain(_) => path("Domains", "GetDomain"),
            Call::Analyze(_) => path("Domains", "AnalyzeFeatures"),
            Call::ListPolicies(_) => path("Priors", "ListPolicies"),
            Call::Export { packed: false, .. } => path("Priors", "ExportPriors"),
            Call::Export { packed: true, .. } => path("Priors", "ExportPackedPriors"),
            Call::StartRun(_) => path("Runs", "StartRun"),
            Call::RunId(method, _) => path("Runs", method),
            Call::Learn(_) => path("Sessions", "Learn"),
            Call::Raw { path, reset, .. } => return (path.clone(), !reset),
        };
        (path, true)
    }
}

/// A valid, unknown or malformed domain name.
fn bad_name(rng: &mut Rand) -> String {
    match rng.random_range(0..5) {
        0 => String::new(),
        1 => "x".repeat(rng.random_range(65..5000)),
        2 => "nowhere".into(),
        3 => "has space/and\0nul".into(),
        _ => (0..rng.random_range(1..40))
            .map(|_| char::from_u32(rng.random_range(0..0x11_0000)).unwrap_or('\u{fffd}'))
            .collect(),
    }
}

fn bad_key(rng: &mut Rand) -> Key {
    let len = if rng.random_bool(0.3) {
        0
    } else {
        rng.random_range(65..20_000)
    };
    Key {
        values: (0..len).map(|_| rng.random()).collect(),
    }
}

fn valid_key(rng: &mut Rand) -> Key {
    let extremes = [i64::MIN, -1, 0, 1, i64::MAX];
    Key {
        values: (0..rng.random_range(1..5))
            .map(|_| *extremes.choose(rng).unwrap())
            .collect(),
    }
}

/// A float that no positive-and-finite check accepts.
fn bad_float(rng: &mut Rand) -> f64 {
    *[
        f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
        -0.0,
        -1.0,
        -1e-300,
        1e308 * 10.0,
    ]
    .choose(rng)
    .unwrap()
}

fn valid_entry(rng: &mut Rand) -> PolicyEntry {
    let key = Some(valid_key(rng));
    if rng.random_bool(0.5) {
        // Repeated actions are allowed (deduplicated).
        let best_actions = (0..rng.random_range(1..6))
            .map(|_| rng.random_range(0..4))
            .collect();
        PolicyEntry {
            key,
            best_actions,
            q_values: vec![],
        }
    } else {
        let q_values = (0..4).map(|_| rng.random_range(-1e6..1e6)).collect();
        PolicyEntry {
            key,
            best_actions: vec![],
            q_values,
        }
    }
}

/// A submission to grid with exactly the entries' content valid but for one
/// defect.
fn bad_submission(rng: &mut Rand) -> SubmitPolicyRequest {
    let mut entries: Vec<_> = (0..rng.random_range(1..20))
        .map(|_| valid_entry(rng))
        .collect();
    if rng.random_bool(0.3) {
        // Duplicate entries are valid too.
        entries.push(entries[0].clone());
    }
    let mut request = weighted(&format!("fuzz-{}", rng.random::<u32>()), 1.0, entries);
    let i = rng.random_range(0..request.entries.len());
    let entry = &mut request.entries[i];
    match rng.random_range(0..11) {
        0 => request.policy_id.clear(),
        1 => request.weight = Some(bad_float(rng)),
        2 => {
            let tolerance = [f64::NAN, f64::INFINITY, -1.0, -1e-300].choose(rng);
            request.tie_tolerance = tolerance.copied();
        }
        3 => request.entries.clear(),
        4 => {
            entry.best_actions = vec![0];
            entry.q_values = vec![0.0; 4];
        }
        5 => {
            entry.best_actions.clear();
            entry.q_values.clear();
        }
        6 => {
            entry.q_values.clear();
            entry.best_actions = vec![rng.random_range(4..=u32::MAX)];
        }
        7 => {
            entry.best_actions.clear();
            let len = *[1, 3, 5, 1000].choose(rng).unwrap();
            entry.q_values = vec![1.0; len];
        }
        8 => {
            entry.best_actions.clear();
            entry.q_values = vec![0.0, 1.0, 2.0, 3.0];
            entry.q_values[rng.random_range(0..4)] = *[f64::NAN, f64::INFINITY, f64::NEG_INFINITY]
                .choose(rng)
                .unwrap();
        }
        9 => entry.key = Some(bad_key(rng)),
        _ => request.domain = bad_name(rng),
    }
    request
}

/// A trajectory in grid with valid steps but for one defect.
fn bad_trajectory(rng: &mut Rand) -> SubmitTrajectoryRequest {
    let steps = (0..rng.random_range(1..20))
        .map(|_| TrajectoryStep {
            key: Some(valid_key(rng)),
            action: rng.random_range(0..4),
        })
        .collect();
    let mut request = SubmitTrajectoryRequest {
        domain: GRID.into(),
        trajectory_id: format!("fuzz-{}", rng.random::<u32>()),
        weight: None,
        label: String::new(),
        steps,
        normalisation: rng.random_range(0..3),
    };
    let i = rng.random_range(0..request.steps.len());
    match rng.random_range(0..8) {
        0 => request.trajectory_id.clear(),
        1 => request.weight = Some(bad_float(rng)),
        2 => request.steps.clear(),
        3 => request.steps[i].action = rng.random_range(4..=u32::MAX),
        4 => request.steps[i].key = rng.random_bool(0.5).then(|| bad_key(rng)),
        5 => request.normalisation = rng.random_range(3..=i32::MAX),
        6 => request.label = "l".repeat(1025),
        _ => request.domain = bad_name(rng),
    }
    request
}

fn bad_get_priors(rng: &mut Rand) -> GetPriorsRequest {
    let mut keys: Vec<_> = (0..rng.random_range(0..10))
        .map(|_| valid_key(rng))
        .collect();
    let mut domain = GRID.to_string();
    if rng.random_bool(0.5) {
        keys.insert(rng.random_range(0..=keys.len()), bad_key(rng));
    } else {
        domain = bad_name(rng);
    }
    GetPriorsRequest {
        domain,
        keys,
        dirichlet_sample: rng.random(),
        seed: rng.random_bool(0.5).then(|| rng.random()),
        packed: rng.random(),
        ..Default::default()
    }
}

fn bad_explore(rng: &mut Rand) -> ExploreRequest {
    let mut request = ExploreRequest {
        domain: GRID.into(),
        key: Some(valid_key(rng)),
        epsilon: rng.random(),
        q_values: vec![],
        dirichlet_sample: rng.random(),
        seed: rng.random_bool(0.5).then(|| rng.random()),
    };
    match rng.random_range(0..5) {
        0 => {
            request.epsilon = *[f64::NAN, f64::INFINITY, -0.5, 1.5, -1e-300]
                .choose(rng)
                .unwrap();
        }
        1 => request.q_values = vec![0.5; *[1, 3, 5].choose(rng).unwrap()],
        2 => request.q_values = vec![f64::NAN, 0.0, 1.0, 2.0],
        3 => request.key = rng.random_bool(0.5).then(|| bad_key(rng)),
        _ => request.domain = bad_name(rng),
    }
    request
}

fn bad_domain(rng: &mut Rand) -> Domain {
    let mut domain = Domain {
        name: "other".into(),
        ..grid_domain()
    };
    match rng.random_range(0..7) {
        0 => domain.actions.truncate(rng.random_range(0..2)),
        1 => {
            domain.actions = (0..rng.random_range(257..2000))
                .map(|a| a.to_string())
                .collect()
        }
        2 => domain.actions[3] = domain.actions[0].clone(),
        3 => domain.actions[1].clear(),
        4 => domain.key_kind = *[0, 3, -1, i32::MAX, i32::MIN].choose(rng).unwrap(),
        5 => domain.pseudocount = Some(bad_float(rng)),
        // grid itself with another definition.
        _ => {
            return Domain {
                actions: vec!["only".into(), "two".into()],
                ..grid_domain()
            };
        }
    }
    if rng.random_bool(0.1) {
        domain.name = bad_name(rng);
    }
    domain
}

/// A gRPC message frame: the compressed flag, the length and the payload.
fn frame(flag: u8, len: u32, payload: &[u8]) -> Vec<u8> {
    let mut body = vec![flag];
    body.extend_from_slice(&len.to_be_bytes());
    body.extend_from_slice(payload);
    body
}

/// A gRPC body: a 5-byte frame header (compressed flag, length) and a
/// payload, each possibly wrong.
fn raw_body(rng: &mut Rand) -> Vec<u8> {
    let payload: Vec<u8> = (0..rng.random_range(0..300))
        .map(|_| rng.random())
        .collect();
    match rng.random_range(0..6) {
        // No framing at all.
        0 => payload,
        // Well framed random protobuf (unknown fields, wrong wire types).
        1 => frame(0, payload.len() as u32, &payload),
        // Truncated: the header promises more than comes.
        2 => frame(
            0,
            payload.len() as u32 + rng.random_range(1..1000),
            &payload,
        ),
        // Compressed, though no compression was negotiated.
        3 => frame(1, payload.len() as u32, &payload),
        // Larger than any message the server accepts.
        4 => frame(0, u32::MAX, &payload),
        // Two messages for a unary call.
        _ => [frame(0, 0, &[]), frame(0, payload.len() as u32, &payload)].concat(),
    }
}

/// A run spec valid but for one defect the server refuses.
fn bad_run_spec(rng: &mut Rand) -> RunSpec {
    let mut spec = RunSpec {
        environment: proto::Environment::Fixed.into(),
        task: Some(TaskChoice {
            kind: Some(task_choice::Kind::RandomSize(2)),
        }),
        episodes: 5,
        repeats: 1,
        step_cap: Some(100),
        seed: rng.random(),
        ..Default::default()
    };
    let stored = |domain: String| PriorChoice {
        kind: PriorKind::Stored.into(),
        domain,
        key_scheme: "factory.state".into(),
    };
    match rng.random_range(0..8) {
        0 => spec.episodes = 0,
        1 => spec.repeats = *[0, 1001, u32::MAX].choose(rng).unwrap(),
        2 => spec.step_cap = Some(0),
        3 => {
            let size = *[0, 10, u32::MAX].choose(rng).unwrap();
            spec.task = Some(TaskChoice {
                kind: Some(task_choice::Kind::RandomSize(size)),
            });
        }
        // grid has 4 actions, not the factory's 6.
        4 => spec.prior = Some(stored(GRID.into())),
        5 => spec.prior = Some(stored(bad_name(rng))),
        6 => spec.contribute_to = bad_name(rng),
        _ => spec.request_id = "r".repeat(rng.random_range(257..5000)),
    }
    spec
}

/// A Learn stream whose first message, or a later one, is refused.
fn bad_session(rng: &mut Rand) -> Vec<SessionRequest> {
    let request = |kind| SessionRequest { kind: Some(kind) };
    let open = SessionOpen {
        domain: GRID.into(),
        seed: Some(rng.random()),
        ..Default::default()
    };
    let step = SessionStep {
        state: Some(valid_key(rng)),
        ..Default::default()
    };
    let first_bad = match rng.random_range(0..5) {
        0 => request(Kind::Step(step.clone())),
        1 => SessionRequest { kind: None },
        2 => request(Kind::Open(SessionOpen {
            domain: bad_name(rng),
            ..open.clone()
        })),
        3 => request(Kind::Open(SessionOpen {
            settings: Some(LearnerSettings {
                gamma: Some(bad_float(rng).abs() + 1.0),
                ..Default::default()
            }),
            ..open.clone()
        })),
        _ => request(Kind::Open(SessionOpen {
            commit: true,
            weight: Some(bad_float(rng)),
            policy_id: "s".into(),
            ..open.clone()
        })),
    };
    if rng.random_bool(0.5) {
        return vec![first_bad];
    }
    let later_bad = match rng.random_range(0..5) {
        0 => request(Kind::Step(SessionStep {
            reward: *[f64::NAN, f64::INFINITY].choose(rng).unwrap(),
            ..step.clone()
        })),
        1 => request(Kind::Step(SessionStep {
            state: rng.random_bool(0.5).then(|| bad_key(rng)),
            ..step.clone()
        })),
        2 => request(Kind::Open(open.clone())),
        3 => request(Kind::Steps(SessionSteps {
            environments: vec![rng.random_range(1..u32::MAX)],
            ..Default::default()
        })),
        _ => SessionRequest { kind: None },
    };
    let steps = (0..rng.random_range(0..3)).map(|_| request(Kind::Step(step.clone())));
    std::iter::once(request(Kind::Open(open)))
        .chain(steps)
        .chain([later_bad])
        .collect()
}

/// A run id no run has, or that is malformed.
fn bad_run_id(rng: &mut Rand) -> String {
    if rng.random_bool(0.5) {
        format!("{:016x}", rng.random::<u64>())
    } else {
        bad_name(rng)
    }
}

/// A raw body for `path`: for a method taking a request stream, possibly
/// after a first message that is valid.
fn raw_call(rng: &mut Rand, path: &str) -> Call {
    let mut body = raw_body(rng);
    if path.ends_with("/Learn") && rng.random_bool(0.5) {
        let open = SessionRequest {
            kind: Some(Kind::Open(SessionOpen {
                domain: GRID.into(),
                ..Default::default()
            })),
        }
        .encode_to_vec();
        body = [frame(0, open.len() as u32, &open), body].concat();
    }
    Call::Raw {
        path: path.to_owned(),
        body,
        reset: rng.random_bool(0.1),
    }
}

/// A malformed or invalid call of the RPC at `path`.
fn random_call(rng: &mut Rand, path: &str) -> Call {
    if path == NO_SUCH_METHOD || rng.random_bool(0.3) {
        return raw_call(rng, path);
    }
    let method = path.rsplit('/').next().unwrap();
    match method {
        "SubmitPolicy" => Call::Submit(bad_submission(rng)),
        "SubmitTrajectory" => Call::Demonstrate(bad_trajectory(rng)),
        "GetPriors" => Call::GetPriors(bad_get_priors(rng)),
        "Explore" => Call::Explore(bad_explore(rng)),
        "CreateDomain" => Call::Create(bad_domain(rng)),
        "RetractPolicy" => Call::Retract(RetractPolicyRequest {
            domain: if rng.random_bool(0.7) {
                GRID.into()
            } else {
                bad_name(rng)
            },
            policy_id: if rng.random_bool(0.8) {
                format!("never-{}", rng.random::<u32>())
            } else {
                String::new()
            },
        }),
        "DeleteDomain" => Call::Delete(bad_name(rng)),
        "GetDomain" => Call::GetDomain(bad_name(rng)),
        // grid is state-keyed: even a good threshold is refused there.
        "AnalyzeFeatures" => Call::Analyze(AnalyzeFeaturesRequest {
            domain: if rng.random_bool(0.5) {
                GRID.into()
            } else {
                bad_name(rng)
            },
            threshold: rng.random_bool(0.7).then(|| bad_float(rng)),
        }),
        "ListPolicies" => Call::ListPolicies(bad_name(rng)),
        "ExportPriors" | "ExportPackedPriors" => Call::Export {
            domain: bad_name(rng),
            packed: method == "ExportPackedPriors",
        },
        "StartRun" => Call::StartRun(Box::new(bad_run_spec(rng))),
        "WatchRun" => Call::RunId("WatchRun", bad_run_id(rng)),
        "GetRun" => Call::RunId("GetRun", bad_run_id(rng)),
        "CancelRun" => Call::RunId("CancelRun", bad_run_id(rng)),
        "Learn" => Call::Learn(bad_session(rng)),
        // Requests of no fields: only their bytes can be wrong.
        "ListDomains" | "ListRuns" | "Backup" => raw_call(rng, path),
        _ => panic!("{path} has no malformed requests: add them to random_call"),
    }
}

/// Sends one call; returns what went wrong with the reply, if anything.
async fn send(app: &Clients, call: Call) -> Result<(), String> {
    let description = call.describe();
    let refused = |result: Result<(), Status>| match result {
        Err(status) if REFUSALS.contains(&status.code()) => Ok(()),
        other => Err(format!("{description}: {other:?}")),
    };
    let mut domains = app.domains.clone();
    let mut priors = app.priors.clone();
    let mut runs = RunsClient::new(app.channel.clone());
    match call {
        Call::Submit(r) => refused(priors.submit_policy(r).await.map(drop)),
        Call::Demonstrate(r) => refused(priors.submit_trajectory(r).await.map(drop)),
        Call::GetPriors(r) => refused(priors.get_priors(r).await.map(drop)),
        Call::Explore(r) => refused(priors.explore(r).await.map(drop)),
        Call::Create(domain) => {
            let request = proto::CreateDomainRequest {
                domain: Some(domain),
            };
            refused(domains.create_domain(request).await.map(drop))
        }
        Call::Retract(r) => refused(priors.retract_policy(r).await.map(drop)),
        Call::Delete(name) => refused(
            domains
                .delete_domain(DeleteDomainRequest { name })
                .await
                .map(drop),
        ),
        Call::GetDomain(name) => refused(
            domains
                .get_domain(GetDomainRequest { name })
                .await
                .map(drop),
        ),
        Call::Analyze(r) => refused(domains.analyze_features(r).await.map(drop)),
        Call::ListPolicies(domain) => refused(
            priors
                .list_policies(ListPoliciesRequest { domain })
                .await
                .map(drop),
        ),
        Call::Export { domain, packed } => {
            let request = ExportPriorsRequest { domain };
            refused(if packed {
                priors.export_packed_priors(request).await.map(drop)
            } else {
                priors.export_priors(request).await.map(drop)
            })
        }
        Call::StartRun(spec) => refused(runs.start_run(*spec).await.map(drop)),
        Call::RunId(method, id) => refused(match method {
            "WatchRun" => runs.watch_run(WatchRunRequest { id }).await.map(drop),
            "GetRun" => runs.get_run(GetRunRequest { id }).await.map(drop),
            _ => runs.cancel_run(CancelRunRequest { id }).await.map(drop),
        }),
        Call::Learn(messages) => refused(learn(&app.channel, messages).await),
        Call::Raw { path, body, reset } => {
            match raw(app.h2.clone(), app.addr, &path, body, reset).await? {
                Some(status) if FAULTS.contains(&status.code()) => {
                    Err(format!("{description}: {status:?}"))
                }
                _ => Ok(()),
            }
        }
    }
}

/// One Learn stream of `messages`, read to its end: its status.
async fn learn(channel: &Channel, messages: Vec<SessionRequest>) -> Result<(), Status> {
    let mut client = SessionsClient::new(channel.clone());
    let mut replies = client
        .learn(tokio_stream::iter(messages))
        .await?
        .into_inner();
    while replies.message().await?.is_some() {}
    Ok(())
}

/// One gRPC call over a bare HTTP/2 stream: the reply must carry a
/// grpc-status (in its headers or trailers) unless the stream was reset
/// (None).
async fn raw(
    h2: h2::client::SendRequest<Bytes>,
    addr: SocketAddr,
    path: &str,
    body: Vec<u8>,
    reset: bool,
) -> Result<Option<Status>, String> {
    let request = http::Request::post(format!("http://{addr}{path}"))
        .header("content-type", "application/grpc")
        .header("te", "trailers")
        .body(())
        .unwrap();
    let mut h2 = h2.ready().await.map_err(|e| e.to_string())?;
    let (response, mut stream) = h2.send_request(request, false).map_err(|e| e.to_string())?;
    if reset {
        let half = body.len() / 2;
        stream
            .send_data(Bytes::copy_from_slice(&body[..half]), false)
            .map_err(|e| e.to_string())?;
        stream.send_reset(h2::Reason::CANCEL);
        return Ok(None);
    }
    stream
        .send_data(body.into(), true)
        .map_err(|e| e.to_string())?;
    grpc_status(response).await.map(Some)
}

/// The status of a reply, from its headers or trailers.
async fn grpc_status(response: h2::client::ResponseFuture) -> Result<Status, String> {
    let response = response.await.map_err(|e| e.to_string())?;
    if let Some(status) = Status::from_header_map(response.headers()) {
        return Ok(status);
    }
    let mut body = response.into_body();
    while let Some(chunk) = body.data().await {
        let chunk = chunk.map_err(|e| e.to_string())?;
        let _ = body.flow_control().release_capacity(chunk.len());
    }
    let trailers = body.trailers().await.map_err(|e| e.to_string())?;
    trailers
        .as_ref()
        .and_then(Status::from_header_map)
        .ok_or_else(|| format!("no grpc-status: {trailers:?}"))
}

#[derive(Clone)]
struct Clients {
    addr: SocketAddr,
    channel: Channel,
    domains: action_priors::service::grpc::proto::domains_client::DomainsClient<
        tonic::transport::Channel,
    >,
    priors:
        action_priors::service::grpc::proto::priors_client::PriorsClient<tonic::transport::Channel>,
    h2: h2::client::SendRequest<Bytes>,
}

/// Everything a client can see of the store: its backup (byte for byte),
/// every domain's policies and priors, the runs.
async fn everything(app: &TestApp) -> (Vec<u8>, Vec<String>) {
    let domains = app
        .domains
        .clone()
        .list_domains(ListDomainsRequest {})
        .await;
    let mut all = Vec::new();
    for domain in domains.unwrap().into_inner().domains {
        let policies = app
            .priors
            .clone()
            .list_policies(ListPoliciesRequest {
                domain: domain.name.clone(),
            })
            .await
            .unwrap()
            .into_inner();
        all.push(format!("{:?} {policies:?}", app.state(&domain.name).await));
    }
    let runs = RunsClient::new(app.channel.clone())
        .list_runs(ListRunsRequest {})
        .await
        .unwrap()
        .into_inner();
    all.push(format!("{runs:?}"));
    (backup_bytes(app).await, all)
}

/// How many call (or session) events were logged per RPC path, on the
/// threads of the runtime serving one test (the recorder of metrics and the
/// global subscriber are shared by every test of the process).
#[derive(Clone, Default)]
struct Events(Arc<Mutex<HashMap<String, u64>>>);

impl Events {
    fn take(&self) -> HashMap<String, u64> {
        std::mem::take(&mut self.0.lock().unwrap())
    }
}

impl<S: tracing::Subscriber> Layer<S> for Events {
    fn on_event(&self, event: &tracing::Event<'_>, _: Context<'_, S>) {
        let target = event.metadata().target();
        let mut fields = EventFields::default();
        match target {
            "action_priors::call" => {}
            "action_priors::session" => fields.method = "Learn".into(),
            _ => return,
        }
        event.record(&mut fields);
        if fields.message != "call" && fields.message != "session ended" {
            return;
        }
        let path = format!("/{}/{}", fields.service, fields.method);
        *self.0.lock().unwrap().entry(path).or_default() += 1;
    }
}

#[derive(Default)]
struct EventFields {
    message: String,
    service: String,
    method: String,
}

impl Visit for EventFields {
    fn record_str(&mut self, field: &Field, value: &str) {
        match field.name() {
            "service" => self.service = value.into(),
            "method" => self.method = value.into(),
            _ => {}
        }
    }

    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            self.message = format!("{value:?}");
        }
    }
}

/// The calls counted per RPC path, whatever their code.
async fn counted(app: &TestApp) -> HashMap<String, u64> {
    let (_, body) = http_get(app.metrics_addr.unwrap(), "/metrics").await;
    let mut counts = HashMap::new();
    for line in body.lines() {
        let Some(labels) = line.strip_prefix("action_priors_calls_total{") else {
            continue;
        };
        let (labels, value) = labels.split_once("} ").unwrap();
        let label = |name: &str| {
            let start = labels.find(&format!("{name}=\"")).unwrap() + name.len() + 2;
            let end = start + labels[start..].find('"').unwrap();
            labels[start..end].to_owned()
        };
        let path = format!("/{}/{}", label("service"), label("method"));
        *counts.entry(path).or_default() += value.parse::<u64>().unwrap();
    }
    counts
}

/// Held by the tests that read the calls counters, which every test of the
/// process shares, so that one's calls do not show in the other's counts.
static COUNTERS: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

#[test]
fn ten_thousand_malformed_requests_to_every_rpc_are_refused_logged_once_and_change_nothing() {
    let _counting = COUNTERS.blocking_lock();
    let events = Events::default();
    let dispatch = tracing::Dispatch::new(tracing_subscriber::registry().with(events.clone()));
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .on_thread_start(move || {
            // For the thread's life, which ends with the runtime.
            std::mem::forget(tracing::dispatcher::set_default(&dispatch));
        })
        .build()
        .unwrap();
    runtime.block_on(malformed_requests(events));
}

async fn malformed_requests(events: Events) {
    let app = spawn_app_with(|settings, _| {
        settings.metrics_listen = Some("127.0.0.1:0".parse().unwrap());
        settings.max_sessions = IN_FLIGHT as u64;
    })
    .await;
    app.create_domain(grid_domain()).await.unwrap();
    app.submit(weighted(
        "seed",
        2.0,
        vec![best(&[0, 1], &[1]), best(&[1, 2], &[0, 3])],
    ))
    .await
    .unwrap();
    let before = everything(&app).await;
    let counted_before = counted(&app).await;

    let tcp = tokio::net::TcpStream::connect(app.addr).await.unwrap();
    let (h2, connection) = h2::client::handshake(tcp).await.unwrap();
    tokio::spawn(connection);
    let clients = Clients {
        addr: app.addr,
        channel: app.channel.clone(),
        domains: app.domains.clone(),
        priors: app.priors.clone(),
        h2,
    };

    let mut paths = api_paths();
    paths.push(NO_SUCH_METHOD.into());
    let mut rng = Rand::seed_from_u64(SEED);
    // Per path: calls that end as calls, and calls sent.
    let mut sent: BTreeMap<String, (u64, u64)> = BTreeMap::new();
    events.take();
    let mut in_flight = JoinSet::new();
    let mut failures = Vec::new();
    for n in 0..REQUESTS {
        let path = paths.choose(&mut rng).unwrap();
        let call = random_call(&mut rng, path);
        let (path, ends) = call.path();
        let entry = sent.entry(path).or_default();
        entry.0 += u64::from(ends);
        entry.1 += 1;
        let clients = clients.clone();
        in_flight.spawn(async move { send(&clients, call).await.map_err(|e| (n, e)) });
        if in_flight.len() >= IN_FLIGHT {
            if let Err(failure) = in_flight.join_next().await.unwrap().unwrap() {
                failures.push(failure);
            }
        }
    }
    while let Some(done) = in_flight.join_next().await {
        if let Err(failure) = done.unwrap() {
            failures.push(failure);
        }
    }
    assert!(
        failures.is_empty(),
        "{} bad replies, e.g. {:?}",
        failures.len(),
        &failures[..failures.len().min(5)]
    );
    let logged = events.take();
    let counted_after = counted(&app).await;
    for (path, &(ends, all)) in &sent {
        let logged = logged.get(path).copied().unwrap_or(0);
        if path == NO_SUCH_METHOD {
            assert_eq!(logged, 0, "{path}");
            continue;
        }
        assert!(
            (ends..=all).contains(&logged),
            "{path}: {logged} logged of {ends} calls ({all} with reset streams)"
        );
        // Other tests of the process count too: at least ours.
        let counted = counted_after[path] - counted_before.get(path).copied().unwrap_or(0);
        assert!(
            counted >= logged,
            "{path}: {counted} counted, {logged} logged"
        );
    }
    let fuzzed: Vec<_> = sent.keys().cloned().collect();
    let mut expected = api_paths();
    expected.push(NO_SUCH_METHOD.into());
    expected.sort();
    assert_eq!(fuzzed, expected, "every RPC is called");

    let mut health = HealthClient::new(app.channel.clone());
    let reply = health
        .check(HealthCheckRequest {
            service: String::new(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(reply.status(), ServingStatus::Serving);
    assert!(everything(&app).await == before, "the store changed");
}

/// The value of the calls counter of `method` (of `service`) ending InvalidArgument.
async fn invalid_argument_calls(app: &TestApp, service: &str, method: &str) -> u64 {
    let (_, body) = http_get(app.metrics_addr.unwrap(), "/metrics").await;
    let series = format!(
        r#"action_priors_calls_total{{service="{service}",method="{method}",code="InvalidArgument"}} "#
    );
    body.lines()
        .find_map(|line| line.strip_prefix(&series))
        .map_or(0, |value| value.parse().unwrap())
}

#[tokio::test]
async fn undecodable_requests_are_invalid_argument_naming_the_message_and_counted() {
    let _counting = COUNTERS.lock().await;
    let app = spawn_with_metrics().await;
    let tcp = tokio::net::TcpStream::connect(app.addr).await.unwrap();
    let (h2, connection) = h2::client::handshake(tcp).await.unwrap();
    tokio::spawn(connection);
    // Field 1 (a string in each request) holding bytes that are not UTF-8;
    // field 15 (unknown) a varint whose last byte still says "more".
    let not_utf8 = [0x0a, 0x02, 0xff, 0xfe];
    let truncated_varint = [0x78, 0xff];
    let calls = [
        ("Runs", "GetRun", "GetRunRequest"),
        ("Runs", "WatchRun", "WatchRunRequest"),
        ("Sessions", "Learn", "SessionRequest"),
    ];
    for (service, method, message) in calls {
        let service = format!("actionpriors.v1.{service}");
        let before = invalid_argument_calls(&app, &service, method).await;
        for payload in [&not_utf8[..], &truncated_varint[..]] {
            let request = http::Request::post(format!("http://{}/{service}/{method}", app.addr))
                .header("content-type", "application/grpc")
                .header("te", "trailers")
                .body(())
                .unwrap();
            let mut h2 = h2.clone().ready().await.unwrap();
            let (response, mut stream) = h2.send_request(request, false).unwrap();
            let body = frame(0, payload.len() as u32, payload);
            stream.send_data(body.into(), true).unwrap();
            let status = grpc_status(response).await.unwrap();
            assert_eq!(status.code(), Code::InvalidArgument, "{method}: {status:?}");
            let needle = format!("cannot decode actionpriors.v1.{message}: ");
            assert!(
                status.message().contains(&needle),
                "{needle:?} not in {status:?}"
            );
        }
        // A session is logged by its own event, not as a call.
        if method != "Learn" {
            let after = invalid_argument_calls(&app, &service, method).await;
            assert_eq!(after - before, 2, "{service}/{method}");
        }
    }
}
