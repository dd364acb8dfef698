//! The user code of a vector session's message, without the network: the
//! learner's `step_batch` of 64 environments, the conversion of a decoded
//! `SessionSteps` to its batch and of the decisions to the reply, and the
//! whole message from its bytes to the reply's bytes. The key space is the
//! session bench's (64 environments walking 1000 int keys, an episode every
//! 50 steps) over a prior with evidence at every key.

use std::sync::Arc;

use action_priors::engine::learner::{
    Decision, Exploration, ExplorationDraw, Observation, OnlineConfig, OnlineQsap, Schedule,
    TieBreak,
};
use action_priors::engine::prior::{Key, KeyKind, PriorTable, Pseudocount};
use action_priors::service::grpc::proto::session_request::Kind;
use action_priors::service::grpc::proto::session_response::Kind as Reply;
use action_priors::service::grpc::proto::{SessionRequest, SessionResponse, SessionSteps};
use action_priors::service::grpc::session_path::{actions_response, batch};
use action_priors::service::model::DomainSpec;
use criterion::{BatchSize, Criterion, Throughput, criterion_group, criterion_main};
use prost::Message;

#[path = "support/walk.rs"]
mod walk;

use walk::{ENVIRONMENTS, STATES, steps};

const ACTIONS: usize = 4;
/// Messages before the walk repeats: every key recurs, as in a long session.
const CYCLE: u64 = STATES;

fn spec() -> DomainSpec {
    DomainSpec::new(
        "lake",
        (0..ACTIONS).map(|a| format!("a{a}")).collect(),
        KeyKind::State,
        Vec::new(),
        None,
        "",
        String::new(),
    )
    .unwrap()
}

/// One solved policy's evidence at every key.
fn prior() -> Arc<PriorTable> {
    let policy: Vec<(Key, Vec<usize>)> = (0..STATES as i64)
        .map(|s| (Key::new([s]), vec![s as usize % ACTIONS]))
        .collect();
    Arc::new(
        PriorTable::from_policies(ACTIONS, &Pseudocount::Uniform(1.0), [(1.0, &policy[..])])
            .unwrap(),
    )
}

/// The server's defaults for a session.
fn learner() -> OnlineQsap {
    let config = OnlineConfig {
        epsilon: Schedule::Exponential {
            start: 0.9,
            decay: 0.999,
            floor: 0.0,
        },
        learning_rate: Schedule::Constant(0.5),
        gamma: 0.99,
        initial_q: 0.0,
        tie_break: TieBreak::Uniform,
        draw: ExplorationDraw::Mean,
        exploration: Exploration::Paper,
        max_states: 1_000_000,
    };
    OnlineQsap::vector(config, prior(), 1, ENVIRONMENTS).unwrap()
}

fn online(c: &mut Criterion) {
    let spec = spec();
    let messages: Vec<SessionSteps> = (0..CYCLE).map(steps).collect();
    let batches: Vec<Vec<(usize, Observation)>> = messages
        .iter()
        .map(|m| batch(m.clone(), &spec, ENVIRONMENTS).unwrap())
        .collect();
    let requests: Vec<Vec<u8>> = messages
        .iter()
        .map(|m| {
            SessionRequest {
                kind: Some(Kind::Steps(m.clone())),
            }
            .encode_to_vec()
        })
        .collect();

    let mut group = c.benchmark_group("online_hot_path");
    group.throughput(Throughput::Elements(ENVIRONMENTS as u64));

    let mut stepped = learner();
    let mut clock = 0;
    group.bench_function("step_batch_64_environments", |b| {
        b.iter(|| {
            clock = (clock + 1) % CYCLE as usize;
            stepped.step_batch(&batches[clock], false).unwrap()
        })
    });

    group.bench_function("steps_to_batch_64_environments", |b| {
        b.iter_batched(
            || messages[7].clone(),
            |m| batch(m, &spec, ENVIRONMENTS).unwrap(),
            BatchSize::SmallInput,
        )
    });

    let decisions: Vec<Decision> = learner().step_batch(&batches[7], false).unwrap();
    group.bench_function("decisions_to_reply_64_environments", |b| {
        b.iter_batched(
            || decisions.clone(),
            |d| actions_response(d, 0..ENVIRONMENTS, 2, ACTIONS, false),
            BatchSize::SmallInput,
        )
    });

    let mut learner = learner();
    let mut reply = Vec::new();
    let mut clock = 0;
    group.bench_function("message_bytes_to_reply_bytes_64_environments", |b| {
        b.iter(|| {
            clock = (clock + 1) % CYCLE as usize;
            let request = SessionRequest::decode(&requests[clock][..]).unwrap();
            let Some(Kind::Steps(steps)) = request.kind else {
                unreachable!("every request holds steps")
            };
            let with_pmfs = steps.with_pmfs;
            let batch = batch(steps, &spec, ENVIRONMENTS).unwrap();
            let decisions = learner.step_batch(&batch, with_pmfs).unwrap();
            let actions = actions_response(
                decisions,
                batch.iter().map(|(environment, _)| *environment),
                learner.episodes_done(),
                ACTIONS,
                with_pmfs,
            );
            reply.clear();
            SessionResponse {
                kind: Some(Reply::Actions(actions)),
            }
            .encode(&mut reply)
            .unwrap();
            reply.len()
        })
    });
    group.finish();
}

criterion_group!(benches, online);
criterion_main!(benches);
