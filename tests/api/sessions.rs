//! `actionpriors.v1.Sessions`: a client steps its environment, the server
//! learns.

use std::time::{Duration, Instant};

use action_priors::engine::domain::{Action, FactoryTask, KeyScheme, Layout, Task};
use action_priors::engine::mdp::StateId;
use action_priors::engine::solver::value_iteration;
use action_priors::service::config::ServeSettings;
use action_priors::service::grpc::proto::session_request::Kind;
use action_priors::service::grpc::proto::session_response::Kind as Reply;
use action_priors::service::grpc::proto::sessions_client::SessionsClient;
use action_priors::service::grpc::proto::{
    CommitRule, Domain, Key, KeyKind, LearnerSettings, LinearSchedule, PolicyEntry, Schedule,
    SessionActions, SessionClose, SessionClosed, SessionCommit, SessionOpen, SessionOpened,
    SessionRequest, SessionResponse, SessionStep, SessionSteps, SubmitPolicyRequest, schedule,
};
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::{Channel, Endpoint};
use tonic::{Code, Status, Streaming};

use crate::helpers::{GRID, TestApp, best, grid_domain, key, policy, spawn_app_with};

/// One session, seen from the client.
struct Client {
    requests: mpsc::Sender<SessionRequest>,
    responses: Streaming<SessionResponse>,
}

impl Client {
    async fn start(app: &TestApp) -> Result<Client, Status> {
        Client::start_on(app.channel.clone()).await
    }

    async fn start_on(channel: Channel) -> Result<Client, Status> {
        let (requests, receiver) = mpsc::channel(16);
        let responses = SessionsClient::new(channel)
            .learn(ReceiverStream::new(receiver))
            .await?
            .into_inner();
        Ok(Client {
            requests,
            responses,
        })
    }

    async fn open(app: &TestApp, open: SessionOpen) -> (Client, SessionOpened) {
        let mut client = Client::start(app).await.unwrap();
        match client.call(Kind::Open(open)).await.unwrap() {
            Reply::Opened(opened) => (client, opened),
            other => panic!("expected opened, got {other:?}"),
        }
    }

    /// Sends a request (ignoring a stream the server already ended) and
    /// reads the reply.
    async fn call(&mut self, kind: Kind) -> Result<Reply, Status> {
        let _ = self
            .requests
            .send(SessionRequest { kind: Some(kind) })
            .await;
        self.reply().await
    }

    async fn reply(&mut self) -> Result<Reply, Status> {
        let response = self.responses.message().await?;
        Ok(response.and_then(|r| r.kind).expect("a reply with content"))
    }

    async fn step(&mut self, step: SessionStep) -> Result<Reply, Status> {
        self.call(Kind::Step(step)).await
    }

    async fn close(&mut self) -> SessionClosed {
        match self
            .call(Kind::Close(SessionClose::default()))
            .await
            .unwrap()
        {
            Reply::Closed(closed) => closed,
            other => panic!("expected closed, got {other:?}"),
        }
    }

    /// Half-closes the stream instead of sending a close.
    async fn half_close(self) -> SessionClosed {
        let Client {
            requests,
            mut responses,
        } = self;
        drop(requests);
        match responses.message().await.unwrap().and_then(|r| r.kind) {
            Some(Reply::Closed(closed)) => closed,
            other => panic!("expected closed, got {other:?}"),
        }
    }
}

/// The grid with two named features: prior keys hold two values.
const PLANE: &str = "plane";

async fn spawn_app_with_plane(configure: impl FnOnce(&mut ServeSettings)) -> TestApp {
    let app = spawn_app_with(|settings, _| configure(settings)).await;
    app.create_domain(Domain {
        name: PLANE.into(),
        feature_names: vec!["x".into(), "y".into()],
        ..grid_domain()
    })
    .await
    .unwrap();
    app
}

async fn spawn_plane() -> TestApp {
    spawn_app_with_plane(|_| {}).await
}

fn plane_policy(entries: Vec<PolicyEntry>) -> SubmitPolicyRequest {
    SubmitPolicyRequest {
        domain: PLANE.into(),
        ..policy("p", entries)
    }
}

fn open(domain: &str) -> SessionOpen {
    SessionOpen {
        domain: domain.into(),
        seed: Some(7),
        ..Default::default()
    }
}

fn step(state: &[i64]) -> SessionStep {
    SessionStep {
        state: Some(key(state)),
        ..Default::default()
    }
}

fn observed(state: &[i64], observation: &[i64]) -> SessionStep {
    SessionStep {
        observation: Some(key(observation)),
        ..step(state)
    }
}

fn constant(value: f64) -> Option<Schedule> {
    Some(Schedule {
        kind: Some(schedule::Kind::Constant(value)),
    })
}

fn assert_status(result: Result<Reply, Status>, code: Code, mentions: &str) {
    let status = result.expect_err("the request is refused");
    assert_eq!(status.code(), code, "{status:?}");
    assert!(
        status.message().contains(mentions),
        "{:?} does not mention {mentions:?}",
        status.message()
    );
}

/// Opens a session on the plane and takes one good step.
async fn stepping_on_the_plane() -> (TestApp, Client) {
    let app = spawn_plane().await;
    let (mut client, _) = Client::open(&app, open(PLANE)).await;
    client.step(step(&[0, 0])).await.unwrap();
    (app, client)
}

/// A factory domain keyed by phi3, one single-component task on the fixed
/// map, and settings that learn it: exploration ends at episode 800, from
/// then on every episode is greedy; optimistic initial values keep the
/// greedy episodes exploring what the random ones missed.
async fn factory_app() -> (TestApp, FactoryTask, LearnerSettings) {
    let scheme = KeyScheme::Phi3;
    let app = spawn_app_with(|_, _| {}).await;
    app.create_domain(Domain {
        name: "factory".into(),
        actions: Action::ALL.map(|a| a.name().to_owned()).to_vec(),
        key_kind: KeyKind::Observation.into(),
        feature_names: scheme
            .feature_names()
            .iter()
            .map(|f| f.to_string())
            .collect(),
        key_scheme: scheme.name().into(),
        ..Default::default()
    })
    .await
    .unwrap();
    let task = FactoryTask::new(Layout::fixed(), Task::new(&[2]).unwrap());
    let settings = LearnerSettings {
        epsilon: Some(Schedule {
            kind: Some(schedule::Kind::Linear(LinearSchedule {
                start: 0.9,
                end: 0.0,
                episodes: EXPLORING,
            })),
        }),
        learning_rate: constant(0.5),
        gamma: Some(0.99),
        initial_q: Some(50.0),
        ..Default::default()
    };
    (app, task, settings)
}

const EXPLORING: u32 = 800;

#[tokio::test]
async fn a_client_stepped_session_learns_the_optimal_return_of_a_fixed_factory_task() {
    let scheme = KeyScheme::Phi3;
    let (app, task, settings) = factory_app().await;
    let mdp = task.mdp();
    let optimal = value_iteration(mdp, 0.99).optimal_return();
    let exploring = EXPLORING;
    let (mut client, opened) = Client::open(
        &app,
        SessionOpen {
            settings: Some(settings),
            seed: Some(1),
            ..open("factory")
        },
    )
    .await;
    assert_eq!(opened.actions.len(), 6);

    let at = |state| SessionStep {
        state: Some(task.key(state, KeyScheme::State).into()),
        observation: Some(task.key(state, scheme).into()),
        ..Default::default()
    };
    let mut greedy_return = None;
    'episodes: for _ in 0..exploring + 300 {
        let (mut state, mut reward) = (mdp.start(), 0.0);
        loop {
            let terminal = mdp.is_terminal(state);
            let reply = client
                .step(SessionStep {
                    reward,
                    terminal,
                    ..at(state)
                })
                .await
                .unwrap();
            match reply {
                Reply::Action(action) => {
                    (state, reward) = mdp.step(state, action.action as usize);
                }
                Reply::Episode(episode) => {
                    if episode.episode >= u64::from(exploring) {
                        greedy_return = Some(episode.total_reward);
                        if episode.total_reward == optimal {
                            break 'episodes;
                        }
                    }
                    break;
                }
                other => panic!("unexpected {other:?}"),
            }
        }
    }
    assert_eq!(greedy_return, Some(optimal));
    let closed = client.close().await;
    assert!(closed.episodes > u64::from(exploring));
    assert_eq!(closed.commit, None);
}

#[tokio::test]
async fn closing_with_commit_submits_the_greedy_policy_by_observation_once() {
    let app = spawn_plane().await;
    let committing = || SessionOpen {
        commit: true,
        policy_id: "learnt".into(),
        label: "a session".into(),
        ..open(PLANE)
    };
    let episode = [
        observed(&[0], &[5, 5]),
        SessionStep {
            reward: -1.0,
            ..observed(&[1], &[6, 6])
        },
        SessionStep {
            reward: 1.0,
            terminal: true,
            ..observed(&[2], &[6, 6])
        },
    ];

    let (mut client, opened) = Client::open(&app, committing()).await;
    for step in episode.clone() {
        client.step(step).await.unwrap();
    }
    let first = client.close().await;
    // The same steps with the same seed: the same policy.
    let (mut again, _) = Client::open(&app, committing()).await;
    for step in episode.clone() {
        again.step(step).await.unwrap();
    }
    let second = again.close().await;
    // A stream that only ends commits nothing: it may be a client giving up.
    let (mut abandoned, _) = Client::open(
        &app,
        SessionOpen {
            policy_id: "other".into(),
            ..committing()
        },
    )
    .await;
    for step in episode {
        abandoned.step(step).await.unwrap();
    }
    assert_eq!(abandoned.half_close().await.commit, None);

    let commit = |domain_version, duplicate| {
        Some(SessionCommit {
            policy_id: "learnt".into(),
            domain_version,
            // The two states an action was chosen in; the terminal one has none.
            entries_applied: 2,
            duplicate,
        })
    };
    assert_eq!(first.commit, commit(opened.domain_version + 1, false));
    assert_eq!(second.commit, commit(opened.domain_version + 1, true));
    assert_eq!((first.steps, first.episodes, first.states), (3, 1, 3));
    let (record, priors) = app.state(PLANE).await;
    assert_eq!(record.policy_count, 1);
    let keys: Vec<Key> = priors.into_iter().filter_map(|p| p.key).collect();
    assert_eq!(keys, [key(&[5, 5]), key(&[6, 6])]);
}

#[tokio::test]
async fn a_commit_without_a_policy_id_is_named_after_the_session() {
    let app = spawn_plane().await;
    let (mut client, opened) = Client::open(
        &app,
        SessionOpen {
            commit: true,
            ..open(PLANE)
        },
    )
    .await;
    client.step(step(&[1, 2])).await.unwrap();
    let closed = client.close().await;
    let expected = format!("session-{}", opened.session_id);
    assert_eq!(closed.commit.unwrap().policy_id, expected);
}

#[tokio::test]
async fn closing_with_commit_before_any_step_is_failed_precondition() {
    let app = spawn_plane().await;
    let (mut client, _) = Client::open(
        &app,
        SessionOpen {
            commit: true,
            ..open(PLANE)
        },
    )
    .await;
    assert_status(
        client.call(Kind::Close(SessionClose::default())).await,
        Code::FailedPrecondition,
        "nothing to commit",
    );
}

#[tokio::test]
async fn every_pmf_is_a_distribution_that_gives_the_chosen_action_positive_probability() {
    let app = spawn_plane().await;
    app.submit(plane_policy(vec![
        best(&[0, 0], &[2]),
        best(&[0, 1], &[1, 3]),
    ]))
    .await
    .unwrap();
    let (mut client, _) = Client::open(
        &app,
        SessionOpen {
            settings: Some(LearnerSettings {
                epsilon: constant(0.5),
                ..Default::default()
            }),
            ..open(PLANE)
        },
    )
    .await;
    for i in 0..200 {
        let reply = client
            .step(SessionStep {
                reward: -1.0,
                ..step(&[0, i % 3])
            })
            .await
            .unwrap();
        let Reply::Action(action) = reply else {
            panic!("expected an action, got {reply:?}");
        };
        assert_eq!(action.pmf.len(), 4);
        assert!(action.pmf.iter().all(|p| (0.0..=1.0).contains(p)));
        assert!((action.pmf.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(action.pmf[action.action as usize] > 0.0);
    }
}

#[tokio::test]
async fn a_mask_gives_the_disallowed_actions_no_probability() {
    let (_app, mut client) = stepping_on_the_plane().await;
    for _ in 0..50 {
        let reply = client
            .step(SessionStep {
                allowed: vec![true, false, true, false],
                ..step(&[0, 0])
            })
            .await
            .unwrap();
        let Reply::Action(action) = reply else {
            panic!("expected an action, got {reply:?}");
        };
        assert_eq!((action.pmf[1], action.pmf[3]), (0.0, 0.0));
        assert!(matches!(action.action, 0 | 2));
    }
}

#[tokio::test]
async fn a_step_before_the_open_is_failed_precondition() {
    let app = spawn_plane().await;
    let mut client = Client::start(&app).await.unwrap();
    assert_status(
        client.step(step(&[0, 0])).await,
        Code::FailedPrecondition,
        "open",
    );
}

#[tokio::test]
async fn a_second_open_is_failed_precondition() {
    let (_app, mut client) = stepping_on_the_plane().await;
    assert_status(
        client.call(Kind::Open(open(PLANE))).await,
        Code::FailedPrecondition,
        "already open",
    );
}

#[tokio::test]
async fn a_request_without_content_is_invalid_argument() {
    let (_app, mut client) = stepping_on_the_plane().await;
    let _ = client.requests.send(SessionRequest { kind: None }).await;
    assert_status(client.reply().await, Code::InvalidArgument, "request.kind");
}

#[tokio::test]
async fn opening_on_an_unknown_domain_is_not_found() {
    let app = spawn_plane().await;
    let mut client = Client::start(&app).await.unwrap();
    assert_status(
        client.call(Kind::Open(open("nowhere"))).await,
        Code::NotFound,
        "nowhere",
    );
}

#[tokio::test]
async fn opening_with_a_schedule_outside_the_unit_interval_is_invalid_argument() {
    let app = spawn_plane().await;
    let mut client = Client::start(&app).await.unwrap();
    let bad = SessionOpen {
        settings: Some(LearnerSettings {
            epsilon: constant(2.0),
            ..Default::default()
        }),
        ..open(PLANE)
    };
    assert_status(
        client.call(Kind::Open(bad)).await,
        Code::InvalidArgument,
        "open.settings.epsilon",
    );
}

#[tokio::test]
async fn a_mask_of_the_wrong_length_is_invalid_argument() {
    let (_app, mut client) = stepping_on_the_plane().await;
    let bad = SessionStep {
        allowed: vec![true; 3],
        ..step(&[0, 0])
    };
    assert_status(
        client.step(bad).await,
        Code::InvalidArgument,
        "step.allowed",
    );
}

#[tokio::test]
async fn a_mask_that_allows_no_action_is_invalid_argument() {
    let (_app, mut client) = stepping_on_the_plane().await;
    let bad = SessionStep {
        allowed: vec![false; 4],
        ..step(&[0, 0])
    };
    assert_status(
        client.step(bad).await,
        Code::InvalidArgument,
        "step.allowed",
    );
}

#[tokio::test]
async fn an_observation_that_does_not_fit_the_domain_features_is_invalid_argument() {
    let (_app, mut client) = stepping_on_the_plane().await;
    assert_status(
        client.step(observed(&[0], &[1, 2, 3])).await,
        Code::InvalidArgument,
        "step.observation",
    );
}

#[tokio::test]
async fn a_state_key_without_values_is_invalid_argument() {
    let (_app, mut client) = stepping_on_the_plane().await;
    assert_status(
        client.step(observed(&[], &[1, 2])).await,
        Code::InvalidArgument,
        "step.state",
    );
}

#[tokio::test]
async fn a_nan_reward_is_invalid_argument() {
    let (_app, mut client) = stepping_on_the_plane().await;
    let bad = SessionStep {
        reward: f64::NAN,
        ..step(&[0, 0])
    };
    assert_status(client.step(bad).await, Code::InvalidArgument, "step.reward");
}

#[tokio::test]
async fn a_session_over_the_open_sessions_limit_is_resource_exhausted_until_one_closes() {
    let app = spawn_app_with_plane(|settings| settings.max_sessions = 1).await;
    let (mut first, _) = Client::open(&app, open(PLANE)).await;

    let refused = Client::start(&app).await.err().expect("no room");
    assert_eq!(refused.code(), Code::ResourceExhausted);
    assert!(refused.message().contains("--max-sessions"), "{refused:?}");

    first.close().await;
    assert!(first.responses.message().await.unwrap().is_none());
    Client::open(&app, open(PLANE)).await;
}

#[tokio::test]
async fn a_step_over_the_keys_per_session_limit_is_resource_exhausted() {
    let app = spawn_app_with_plane(|settings| settings.max_session_keys = 2).await;
    let (mut client, _) = Client::open(&app, open(PLANE)).await;
    client.step(step(&[0, 0])).await.unwrap();
    client.step(step(&[0, 1])).await.unwrap();
    client.step(step(&[0, 0])).await.unwrap();
    assert_status(
        client.step(step(&[0, 2])).await,
        Code::ResourceExhausted,
        "--max-session-keys",
    );
}

/// Steps new states until the session is refused: how many it took, and
/// the refusal.
async fn new_states_until_refused(client: &mut Client) -> (i64, Status) {
    for x in 0..1_000_000 {
        if let Err(status) = client.step(step(&[x, 0])).await {
            return (x, status);
        }
    }
    panic!("a million states fit in the budget");
}

async fn step_new_states(client: &mut Client, count: i64) {
    for x in 0..count {
        client.step(step(&[x, 0])).await.unwrap();
    }
}

#[tokio::test]
async fn sessions_share_the_memory_budget_and_one_past_it_ends_until_another_gives_its_share_back()
{
    let app = spawn_app_with_plane(|settings| settings.max_session_memory_mib = 1).await;
    let (mut alone, _) = Client::open(&app, open(PLANE)).await;
    let (solo, refused) = new_states_until_refused(&mut alone).await;
    assert_status(
        Err(refused),
        Code::ResourceExhausted,
        "--max-session-memory-mib",
    );
    // A few hundred bytes a state: thousands fit in 1 MiB.
    assert!((1_000..10_000).contains(&solo), "{solo}");

    // The refused session gave its share back.
    let (mut holder, _) = Client::open(&app, open(PLANE)).await;
    step_new_states(&mut holder, solo * 3 / 4).await;
    let (mut beside, _) = Client::open(&app, open(PLANE)).await;
    let (shared, _) = new_states_until_refused(&mut beside).await;
    assert!(shared < solo / 2, "{shared} states beside {}", solo * 3 / 4);

    holder.close().await;
    let (mut after, _) = Client::open(&app, open(PLANE)).await;
    step_new_states(&mut after, solo * 3 / 4).await;
}

#[tokio::test]
async fn an_open_whose_prior_cannot_fit_in_the_memory_budget_is_resource_exhausted() {
    let app = spawn_app_with_plane(|settings| settings.max_session_memory_mib = 1).await;
    // 20,000 keys: over 2 MB however small each key is.
    let entries = (0..20_000).map(|x| best(&[x, 0], &[1])).collect();
    app.submit(plane_policy(entries)).await.unwrap();
    let mut client = Client::start(&app).await.unwrap();
    assert_status(
        client.call(Kind::Open(open(PLANE))).await,
        Code::ResourceExhausted,
        "--max-session-memory-mib",
    );
}

#[tokio::test]
async fn an_idle_session_ends_with_deadline_exceeded() {
    let app = spawn_app_with_plane(|settings| settings.session_idle_timeout_secs = 1).await;
    let (mut client, _) = Client::open(&app, open(PLANE)).await;
    tokio::time::sleep(Duration::from_millis(1_200)).await;
    assert_status(
        client.reply().await,
        Code::DeadlineExceeded,
        "--session-idle-timeout-secs",
    );
}

#[tokio::test]
async fn a_session_that_steps_within_its_idle_timeout_outlives_it() {
    let app = spawn_app_with_plane(|settings| settings.session_idle_timeout_secs = 1).await;
    let (mut client, _) = Client::open(&app, open(PLANE)).await;
    // Two seconds in all, never more than 0.4 s without a request.
    for _ in 0..5 {
        tokio::time::sleep(Duration::from_millis(400)).await;
        client.step(step(&[0, 0])).await.unwrap();
    }
    assert_eq!(client.close().await.steps, 5);
}

/// Steps of 256 environments with pmfs (about 9 KiB a reply): more than
/// HTTP/2's default 64 KiB stream window holds unread.
const STALLED_STEPS: usize = 16;

#[tokio::test]
async fn a_client_that_stops_reading_its_replies_frees_its_session_within_the_idle_timeout() {
    let timeout = Duration::from_secs(1);
    let app = spawn_app_with_plane(|settings| {
        settings.max_sessions = 1;
        settings.session_idle_timeout_secs = timeout.as_secs();
    })
    .await;
    // Its own connection, with HTTP/2's default stream window (not
    // hyper's 2 MiB), so that a few unread replies fill it.
    let channel = Endpoint::from_shared(app.url())
        .unwrap()
        .initial_stream_window_size(65_535)
        .connect()
        .await
        .unwrap();
    let mut stalled = Client::start_on(channel).await.unwrap();
    let opening = SessionOpen {
        environments: 256,
        ..open(PLANE)
    };
    stalled.call(Kind::Open(opening)).await.unwrap();
    let steps = SessionSteps {
        with_pmfs: true,
        ..plane_steps(&[0; 256], &[])
    };
    for _ in 0..STALLED_STEPS {
        let request = SessionRequest {
            kind: Some(Kind::Steps(steps.clone())),
        };
        stalled.requests.send(request).await.unwrap();
    }
    let stopped = Instant::now();
    let refused = Client::start(&app).await.err().expect("the slot is taken");
    assert_eq!(refused.code(), Code::ResourceExhausted);

    // The server read its last request at the latest when it stopped
    // answering (soon after the sends): the timeout runs from then, plus a
    // second for scheduling.
    let bound = timeout + Duration::from_secs(1);
    loop {
        if Client::start(&app).await.is_ok() {
            break;
        }
        assert!(
            stopped.elapsed() < bound,
            "the stalled session still holds the only slot after {bound:?}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }

    // Reading again, it gets the replies computed before the session ended
    // (fewer than it asked for: the server stopped at the full window), then
    // the end.
    let mut answered = 0;
    let end = loop {
        match stalled.reply().await {
            Ok(_) => answered += 1,
            Err(status) => break status,
        }
    };
    assert!(answered < STALLED_STEPS, "answered all {answered} requests");
    assert_eq!(end.code(), Code::DeadlineExceeded, "{end:?}");
    assert!(
        end.message().contains("--session-idle-timeout-secs"),
        "{end:?}"
    );
}

/// Little-endian bytes, as SessionSteps' columns hold values.
fn ints(values: impl IntoIterator<Item = i64>) -> Vec<u8> {
    values.into_iter().flat_map(i64::to_le_bytes).collect()
}

fn floats(values: &[f64]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

fn flags(values: impl IntoIterator<Item = bool>) -> Vec<u8> {
    values.into_iter().map(u8::from).collect()
}

/// A SessionActions' actions, and its pmfs as one row per step.
fn decoded(actions: &SessionActions) -> (Vec<i32>, Vec<Vec<f64>>) {
    let pmfs: Vec<f64> = actions
        .pmfs
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
        .collect();
    (
        actions
            .actions
            .chunks_exact(4)
            .map(|b| i32::from_le_bytes(b.try_into().unwrap()))
            .collect(),
        pmfs.chunks(4).map(<[f64]>::to_vec).collect(),
    )
}

/// One lock-step batch of a vector session over the factory task: every
/// environment's state, reward and whether its last action ended the episode.
fn factory_steps(task: &FactoryTask, states: &[StateId], rewards: &[f64]) -> SessionSteps {
    let mdp = task.mdp();
    let keys = |scheme| ints(states.iter().flat_map(|&s| task.key(s, scheme).0));
    SessionSteps {
        state_width: task.key(states[0], KeyScheme::State).0.len() as u32,
        states: keys(KeyScheme::State),
        observation_width: task.key(states[0], KeyScheme::Phi3).0.len() as u32,
        observations: keys(KeyScheme::Phi3),
        rewards: floats(rewards),
        terminated: flags(states.iter().map(|&s| mdp.is_terminal(s))),
        ..Default::default()
    }
}

#[tokio::test]
async fn a_vector_session_of_eight_environments_learns_the_optimal_return_of_a_fixed_factory_task()
{
    const N: usize = 8;
    let (app, task, settings) = factory_app().await;
    let mdp = task.mdp();
    let optimal = value_iteration(mdp, 0.99).optimal_return();
    let (mut client, _) = Client::open(
        &app,
        SessionOpen {
            settings: Some(settings),
            seed: Some(1),
            environments: N as u32,
            ..open("factory")
        },
    )
    .await;
    let (mut states, mut rewards) = (vec![mdp.start(); N], vec![0.0; N]);
    let mut greedy_returns = Vec::new();
    let mut batches = 0;
    while greedy_returns.last() != Some(&optimal) {
        batches += 1;
        assert!(batches < 200_000, "greedy returns {greedy_returns:?}");
        let reply = client
            .call(Kind::Steps(factory_steps(&task, &states, &rewards)))
            .await
            .unwrap();
        let Reply::Actions(actions) = reply else {
            panic!("expected actions, got {reply:?}");
        };
        assert!(actions.pmfs.is_empty(), "pmfs only when asked");
        for episode in &actions.episodes {
            assert!(!episode.truncated);
            assert!(mdp.is_terminal(states[episode.environment as usize]));
            if episode.episode >= u64::from(EXPLORING) {
                greedy_returns.push(episode.total_reward);
            }
        }
        let (chosen, _) = decoded(&actions);
        assert_eq!(chosen.len(), N);
        for (i, &action) in chosen.iter().enumerate() {
            (states[i], rewards[i]) = match usize::try_from(action) {
                Ok(action) => mdp.step(states[i], action),
                // The episode ended: the next step is the next episode's first.
                Err(_) => (mdp.start(), 0.0),
            };
        }
    }
    let closed = client.close().await;
    assert!(closed.episodes > u64::from(EXPLORING));
    assert_eq!(closed.steps, batches * N as u64);
}

#[tokio::test]
async fn a_truncated_step_ends_the_episode_and_says_it_was_truncated() {
    let (_app, mut client) = stepping_on_the_plane().await;
    let reply = client
        .step(SessionStep {
            reward: 2.0,
            truncated: true,
            ..step(&[0, 1])
        })
        .await
        .unwrap();
    let Reply::Episode(episode) = reply else {
        panic!("expected an episode, got {reply:?}");
    };
    assert_eq!((episode.steps, episode.total_reward), (1, 2.0));
    assert!(episode.truncated);
    // The next step starts the next episode.
    assert!(matches!(
        client.step(step(&[0, 0])).await.unwrap(),
        Reply::Action(_)
    ));
}

fn plane_steps(states: &[i64], environments: &[u32]) -> SessionSteps {
    SessionSteps {
        environments: environments.to_vec(),
        state_width: 2,
        states: ints(states.iter().flat_map(|&s| [s, 0])),
        rewards: floats(&vec![-1.0; states.len()]),
        ..Default::default()
    }
}

#[tokio::test]
async fn a_vector_step_answers_each_environment_and_pmfs_when_asked() {
    let app = spawn_plane().await;
    let (mut client, _) = Client::open(
        &app,
        SessionOpen {
            environments: 3,
            ..open(PLANE)
        },
    )
    .await;
    let reply = client
        .call(Kind::Steps(SessionSteps {
            with_pmfs: true,
            allowed: flags([[true, true, false, false]; 3].concat()),
            truncated: flags([false, true, false]),
            ..plane_steps(&[0, 1, 2], &[2, 0, 1])
        }))
        .await
        .unwrap();
    let Reply::Actions(actions) = reply else {
        panic!("expected actions, got {reply:?}");
    };
    let (chosen, pmfs) = decoded(&actions);
    assert_eq!(chosen[1], -1);
    assert!(chosen.iter().all(|&a| (-1..2).contains(&a)));
    assert_eq!(pmfs.len(), 3);
    assert_eq!(pmfs[1], [0.0; 4]);
    for i in [0, 2] {
        assert!((pmfs[i].iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(pmfs[i][chosen[i] as usize] > 0.0);
    }
    let [episode] = actions.episodes.as_slice() else {
        panic!("one episode ended: {:?}", actions.episodes);
    };
    // Environment 0's first step ended its episode: nothing was learnt.
    assert_eq!((episode.environment, episode.steps), (0, 0));
    assert!(episode.truncated);
}

#[tokio::test]
async fn a_vector_step_with_columns_that_disagree_is_invalid_argument_naming_the_column() {
    let app = spawn_plane().await;
    let opening = SessionOpen {
        environments: 2,
        ..open(PLANE)
    };
    let cases = [
        (
            SessionSteps {
                rewards: floats(&[0.0]),
                ..plane_steps(&[0, 1], &[])
            },
            "steps.states",
        ),
        (
            SessionSteps {
                terminated: flags([true]),
                ..plane_steps(&[0, 1], &[])
            },
            "steps.terminated",
        ),
        (plane_steps(&[0, 1, 2], &[]), "steps.rewards"),
        (plane_steps(&[0, 1], &[0, 2]), "steps.environments[1]"),
        (plane_steps(&[0, 1], &[1, 1]), "steps.environments[1]"),
        (
            SessionSteps {
                rewards: floats(&[0.0, f64::NAN]),
                ..plane_steps(&[0, 1], &[])
            },
            "steps.rewards[1]",
        ),
        (
            SessionSteps {
                state_width: 1,
                states: ints([0, 1]),
                ..plane_steps(&[0, 1], &[])
            },
            "steps.states[0]",
        ),
        (
            SessionSteps {
                rewards: vec![0; 12],
                ..plane_steps(&[0, 1], &[])
            },
            "steps.rewards",
        ),
    ];
    for (steps, field) in cases {
        let (mut client, _) = Client::open(&app, opening.clone()).await;
        assert_status(
            client.call(Kind::Steps(steps)).await,
            Code::InvalidArgument,
            field,
        );
    }
}

#[tokio::test]
async fn opening_with_too_many_environments_is_invalid_argument() {
    let app = spawn_plane().await;
    let mut client = Client::start(&app).await.unwrap();
    let opening = SessionOpen {
        environments: 1 << 20,
        ..open(PLANE)
    };
    assert_status(
        client.call(Kind::Open(opening)).await,
        Code::InvalidArgument,
        "open.environments",
    );
}

/// A session on the plane that acts at [0, 0] twice and at [0, 1] once.
async fn plane_session(app: &TestApp, opening: SessionOpen) -> Client {
    let (mut client, _) = Client::open(app, opening).await;
    for state in [[0, 0], [0, 0], [0, 1]] {
        client.step(step(&state)).await.unwrap();
    }
    client
}

#[tokio::test]
async fn a_commit_rule_of_two_visits_commits_only_the_states_acted_in_twice() {
    let app = spawn_plane().await;
    let opening = SessionOpen {
        commit: true,
        commit_rule: Some(CommitRule {
            min_visits: 2,
            decided: false,
        }),
        ..open(PLANE)
    };
    let closed = plane_session(&app, opening).await.close().await;
    assert_eq!(closed.commit.unwrap().entries_applied, 1);
    let (_, priors) = app.state(PLANE).await;
    let keys: Vec<Key> = priors.into_iter().filter_map(|p| p.key).collect();
    assert_eq!(keys, [key(&[0, 0])]);
}

#[tokio::test]
async fn a_close_that_asks_for_the_policy_reports_a_refused_commit_and_keeps_the_policy() {
    let app = spawn_plane().await;
    app.submit(plane_policy(vec![best(&[7, 7], &[0])]))
        .await
        .unwrap();
    let opening = SessionOpen {
        commit: true,
        policy_id: "p".into(),
        ..open(PLANE)
    };
    let mut client = plane_session(&app, opening).await;
    let reply = client
        .call(Kind::Close(SessionClose {
            return_policy: true,
        }))
        .await
        .unwrap();
    let Reply::Closed(closed) = reply else {
        panic!("expected closed, got {reply:?}");
    };
    assert_eq!(closed.commit, None);
    assert!(
        closed.commit_refused.contains("other content"),
        "{closed:?}"
    );
    let keys: Vec<Key> = closed.policy.iter().filter_map(|e| e.key.clone()).collect();
    assert_eq!(keys, [key(&[0, 0]), key(&[0, 1])]);
    assert!(closed.policy.iter().all(|e| !e.best_actions.is_empty()));
    assert_eq!(closed.steps, 3);
    // Without asking, the same refusal ends the stream with ALREADY_EXISTS.
    let opening = SessionOpen {
        commit: true,
        policy_id: "p".into(),
        ..open(PLANE)
    };
    let mut client = plane_session(&app, opening).await;
    assert_status(
        client.call(Kind::Close(SessionClose::default())).await,
        Code::AlreadyExists,
        "other content",
    );
}

#[tokio::test]
async fn a_commit_that_no_state_meets_the_rule_of_is_failed_precondition() {
    let app = spawn_plane().await;
    let opening = SessionOpen {
        commit: true,
        commit_rule: Some(CommitRule {
            min_visits: 0,
            decided: true,
        }),
        ..open(PLANE)
    };
    // One step per state and no episode ended: every Q value is still tied.
    let (mut client, _) = Client::open(&app, opening).await;
    client.step(step(&[0, 0])).await.unwrap();
    assert_status(
        client.call(Kind::Close(SessionClose::default())).await,
        Code::FailedPrecondition,
        "commit rule",
    );
}

#[tokio::test]
async fn a_session_refuses_a_key_of_another_width_than_its_domains_naming_the_field() {
    let app = spawn_app_with(|_, _| {}).await;
    app.create_domain(grid_domain()).await.unwrap();
    let one_value = || SessionSteps {
        state_width: 1,
        states: ints([3]),
        rewards: floats(&[0.0]),
        ..Default::default()
    };

    // Not fixed yet: a session's first step fixes it for the session.
    let (mut client, _) = Client::open(&app, open(GRID)).await;
    client.step(step(&[1, 2])).await.unwrap();
    assert_status(
        client.step(step(&[3])).await,
        Code::InvalidArgument,
        "step.state",
    );
    let (mut client, _) = Client::open(&app, open(GRID)).await;
    client.step(step(&[1, 2])).await.unwrap();
    let refused = client.call(Kind::Steps(one_value())).await;
    assert_status(refused, Code::InvalidArgument, "steps.states[0]");

    // Fixed by the domain's first policy.
    app.submit(policy("first", vec![best(&[1, 2], &[0])]))
        .await
        .unwrap();
    let (mut client, _) = Client::open(&app, open(GRID)).await;
    assert_status(
        client.step(step(&[3])).await,
        Code::InvalidArgument,
        "step.state",
    );
    let (mut client, _) = Client::open(&app, open(GRID)).await;
    let refused = client.call(Kind::Steps(one_value())).await;
    assert_status(refused, Code::InvalidArgument, "steps.states[0]");
}
