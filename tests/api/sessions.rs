//! `actionpriors.v1.Sessions`: a client steps its environment, the server
//! learns.

use std::time::Duration;

use action_priors::engine::domain::{Action, FactoryTask, KeyScheme, Layout, Task};
use action_priors::engine::solver::value_iteration;
use action_priors::service::config::ServeSettings;
use action_priors::service::grpc::proto::session_request::Kind;
use action_priors::service::grpc::proto::session_response::Kind as Reply;
use action_priors::service::grpc::proto::sessions_client::SessionsClient;
use action_priors::service::grpc::proto::{
    Domain, Key, KeyKind, LearnerSettings, LinearSchedule, PolicyEntry, Schedule, SessionClose,
    SessionClosed, SessionCommit, SessionOpen, SessionOpened, SessionRequest, SessionResponse,
    SessionStep, SubmitPolicyRequest, schedule,
};
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Code, Status, Streaming};

use crate::helpers::{TestApp, best, grid_domain, key, policy, spawn_app_with};

/// One session, seen from the client.
struct Client {
    requests: mpsc::Sender<SessionRequest>,
    responses: Streaming<SessionResponse>,
}

impl Client {
    async fn start(app: &TestApp) -> Result<Client, Status> {
        let (requests, receiver) = mpsc::channel(16);
        let responses = SessionsClient::new(app.channel.clone())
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
        match self.call(Kind::Close(SessionClose {})).await.unwrap() {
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

#[tokio::test]
async fn a_client_stepped_session_learns_the_optimal_return_of_a_fixed_factory_task() {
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
    let mdp = task.mdp();
    let optimal = value_iteration(mdp, 0.99).optimal_return();
    // Exploration ends at episode 800; from then on every episode is greedy.
    // Optimistic initial values keep the greedy episodes exploring what the
    // random ones missed.
    let exploring: u32 = 800;
    let settings = LearnerSettings {
        epsilon: Some(Schedule {
            kind: Some(schedule::Kind::Linear(LinearSchedule {
                start: 0.9,
                end: 0.0,
                episodes: exploring,
            })),
        }),
        learning_rate: constant(0.5),
        gamma: Some(0.99),
        initial_q: Some(50.0),
        ..Default::default()
    };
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
        client.call(Kind::Close(SessionClose {})).await,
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
