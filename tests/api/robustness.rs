//! 10 000 seeded random and malformed requests against a running server:
//! every one is answered with a status, none crafted to be invalid changes
//! the store, and the server still answers health checks afterwards.

use std::net::SocketAddr;

use action_priors::service::grpc::proto::{
    DeleteDomainRequest, Domain, ExploreRequest, GetPriorsRequest, Key, ListDomainsRequest,
    ListPoliciesRequest, PolicyEntry, RetractPolicyRequest, SubmitPolicyRequest,
};
use bytes::Bytes;
use rand::seq::IndexedRandom;
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use tokio::task::JoinSet;
use tonic::{Code, Status};
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};

use crate::helpers::{GRID, TestApp, best, grid_domain, spawn_app_with_grid, weighted};
use crate::metrics::{http_get, spawn_with_metrics};

const REQUESTS: usize = 10_000;
const IN_FLIGHT: usize = 32;
const SEED: u64 = 0x0bad_5eed;

/// What the server may answer to a well-formed but invalid request.
const REFUSALS: [Code; 4] = [
    Code::InvalidArgument,
    Code::NotFound,
    Code::AlreadyExists,
    Code::OutOfRange,
];

const METHODS: [&str; 11] = [
    "/actionpriors.v1.Domains/CreateDomain",
    "/actionpriors.v1.Domains/GetDomain",
    "/actionpriors.v1.Domains/ListDomains",
    "/actionpriors.v1.Domains/DeleteDomain",
    "/actionpriors.v1.Priors/SubmitPolicy",
    "/actionpriors.v1.Priors/RetractPolicy",
    "/actionpriors.v1.Priors/GetPriors",
    "/actionpriors.v1.Priors/Explore",
    "/actionpriors.v1.Priors/ExportPriors",
    "/actionpriors.v1.Priors/ExportPackedPriors",
    "/actionpriors.v1.Priors/NoSuchMethod",
];

type Rand = Xoshiro256PlusPlus;

enum Call {
    Submit(SubmitPolicyRequest),
    GetPriors(GetPriorsRequest),
    Explore(ExploreRequest),
    Create(Domain),
    Retract(RetractPolicyRequest),
    Delete(String),
    /// Bytes sent as a gRPC request body over a raw HTTP/2 stream; `reset`
    /// abandons the stream half-sent instead of ending it.
    Raw {
        path: &'static str,
        body: Vec<u8>,
        reset: bool,
    },
}

impl Call {
    /// A short description for failure messages (requests may be huge).
    fn describe(&self) -> String {
        let text = match self {
            Call::Submit(r) => format!("{r:?}"),
            Call::GetPriors(r) => format!("{r:?}"),
            Call::Explore(r) => format!("{r:?}"),
            Call::Create(r) => format!("{r:?}"),
            Call::Retract(r) => format!("{r:?}"),
            Call::Delete(name) => format!("delete {name:?}"),
            Call::Raw { path, reset, .. } => format!("raw {path} reset={reset}"),
        };
        text.chars().take(300).collect()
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

fn random_call(rng: &mut Rand) -> Call {
    match rng.random_range(0..10) {
        0 | 1 => Call::Submit(bad_submission(rng)),
        2 => Call::GetPriors(bad_get_priors(rng)),
        3 => Call::Explore(bad_explore(rng)),
        4 => Call::Create(bad_domain(rng)),
        5 => Call::Retract(RetractPolicyRequest {
            domain: if rng.random_bool(0.7) {
                GRID.into()
            } else {
                bad_name(rng)
            },
            policy_id: format!("never-{}", rng.random::<u32>()),
        }),
        6 => Call::Delete(bad_name(rng)),
        _ => Call::Raw {
            path: METHODS.choose(rng).unwrap(),
            body: raw_body(rng),
            reset: rng.random_bool(0.1),
        },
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
    match call {
        Call::Submit(r) => refused(priors.submit_policy(r).await.map(drop)),
        Call::GetPriors(r) => refused(priors.get_priors(r).await.map(drop)),
        Call::Explore(r) => refused(priors.explore(r).await.map(drop)),
        Call::Create(domain) => {
            let request = action_priors::service::grpc::proto::CreateDomainRequest {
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
        Call::Raw { path, body, reset } => raw(app.h2.clone(), app.addr, path, body, reset).await,
    }
}

/// One gRPC call over a bare HTTP/2 stream: the reply must carry a
/// grpc-status (in its headers or trailers) unless the stream was reset.
async fn raw(
    h2: h2::client::SendRequest<Bytes>,
    addr: SocketAddr,
    path: &str,
    body: Vec<u8>,
    reset: bool,
) -> Result<(), String> {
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
        return Ok(());
    }
    stream
        .send_data(body.into(), true)
        .map_err(|e| e.to_string())?;
    grpc_status(response).await.map(drop)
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
    domains: action_priors::service::grpc::proto::domains_client::DomainsClient<
        tonic::transport::Channel,
    >,
    priors:
        action_priors::service::grpc::proto::priors_client::PriorsClient<tonic::transport::Channel>,
    h2: h2::client::SendRequest<Bytes>,
}

/// Everything a client can see of the store.
async fn everything(app: &TestApp) -> Vec<String> {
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
    all
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ten_thousand_malformed_requests_get_statuses_and_change_nothing() {
    let app = spawn_app_with_grid().await;
    app.submit(weighted(
        "seed",
        2.0,
        vec![best(&[0], &[1]), best(&[1, 2], &[0, 3])],
    ))
    .await
    .unwrap();
    let before = everything(&app).await;

    let tcp = tokio::net::TcpStream::connect(app.addr).await.unwrap();
    let (h2, connection) = h2::client::handshake(tcp).await.unwrap();
    tokio::spawn(connection);
    let clients = Clients {
        addr: app.addr,
        domains: app.domains.clone(),
        priors: app.priors.clone(),
        h2,
    };

    let mut rng = Rand::seed_from_u64(SEED);
    let mut in_flight = JoinSet::new();
    let mut failures = Vec::new();
    for n in 0..REQUESTS {
        let call = random_call(&mut rng);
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

    let mut health = HealthClient::new(app.channel.clone());
    let reply = health
        .check(HealthCheckRequest {
            service: String::new(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(reply.status(), ServingStatus::Serving);
    assert_eq!(everything(&app).await, before);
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
