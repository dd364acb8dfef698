//! `actionpriors.v1.Sessions`: epsilon-QSAP against environments the client
//! steps. Each session is one task driving an [`OnlineQsap`] inline (a step
//! takes microseconds; only the snapshot and the commit touch the store, on
//! the blocking pool), answering through a bounded channel.

use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::sync::mpsc::error::SendTimeoutError;
use tokio::sync::{OwnedSemaphorePermit, Semaphore, mpsc};
use tokio_stream::wrappers::ReceiverStream;
use tonic::server::NamedService;
use tonic::{Code, Request, Response, Status, Streaming};

use super::access::Access;
use super::proto::session_request::Kind;
use super::proto::session_response::Kind as Reply;
use super::proto::sessions_server::{Sessions, SessionsServer};
use super::proto::{
    SessionClosed, SessionCommit, SessionOpen, SessionOpened, SessionRequest, SessionResponse,
    SessionStep, SessionSteps,
};
use super::{blocking, convert};
use crate::engine::learner::{CommitRule, OnlineQsap};
use crate::service::config::ServeSettings;
use crate::service::metrics;
use crate::service::model::{CommitPlan, DomainName, DomainSpec};
use crate::service::store::{PriorStore, StoreError};

const SERVICE: &str = <SessionsServer<SessionsService> as NamedService>::NAME;

/// Responses a session may queue ahead of its client: enough to keep the
/// stream busy, few enough that a client that stops reading holds little.
const RESPONSE_BUFFER: usize = 64;

/// The ways a session ends early that are not another layer's error.
#[derive(Debug, thiserror::Error)]
pub(super) enum SessionError {
    #[error("the first message of a session must be `open`")]
    NotOpen,
    #[error("the session is already open: `open` comes once, first")]
    AlreadyOpen,
    #[error("request.kind: must be open, step or close")]
    EmptyRequest,
    #[error("all {0} sessions are in use (--max-sessions); retry later")]
    TooManySessions(usize),
    #[error("the session was idle for more than {0} s (--session-idle-timeout-secs)")]
    Idle(u64),
    #[error("the client went away")]
    ClientGone,
    #[error("nothing to commit: no state the session acted in meets its commit rule")]
    NothingToCommit,
    #[error("the learner answered a step with neither an action nor an episode")]
    NoDecision,
}

/// The bounds on sessions, from the serve flags.
#[derive(Clone, Copy, Debug)]
pub struct SessionLimits {
    pub max_sessions: usize,
    pub max_keys: usize,
    pub idle_timeout: Duration,
}

impl SessionLimits {
    pub fn from_settings(settings: &ServeSettings) -> Self {
        let to_usize = |n: u64| usize::try_from(n).unwrap_or(usize::MAX);
        SessionLimits {
            // More permits than tokio's semaphore holds would panic it.
            max_sessions: to_usize(settings.max_sessions).min(Semaphore::MAX_PERMITS),
            max_keys: to_usize(settings.max_session_keys),
            idle_timeout: Duration::from_secs(settings.session_idle_timeout_secs),
        }
    }
}

pub struct SessionsService {
    store: Arc<dyn PriorStore>,
    limits: SessionLimits,
    open: Arc<Semaphore>,
}

impl SessionsService {
    pub fn new(store: Arc<dyn PriorStore>, limits: SessionLimits) -> Self {
        SessionsService {
            store,
            open: Arc::new(Semaphore::new(limits.max_sessions)),
            limits,
        }
    }
}

#[tonic::async_trait]
impl Sessions for SessionsService {
    type LearnStream = ReceiverStream<Result<SessionResponse, Status>>;

    async fn learn(
        &self,
        request: Request<Streaming<SessionRequest>>,
    ) -> Result<Response<Self::LearnStream>, Status> {
        let access = Access::of(&request)?;
        let (responses, receiver) = mpsc::channel(RESPONSE_BUFFER);
        let session = Session {
            id: format!("{:016x}", rand::random::<u64>()),
            access,
            store: self.store.clone(),
            limits: self.limits,
            responses,
            started: Instant::now(),
            end: End::Error,
            learning: None,
        };
        let Ok(permit) = self.open.clone().try_acquire_owned() else {
            let status = Status::from(SessionError::TooManySessions(self.limits.max_sessions));
            session.log(Some(&status));
            return Err(status);
        };
        tokio::spawn(session.run(request.into_inner(), permit));
        Ok(Response::new(ReceiverStream::new(receiver)))
    }
}

/// Why a session ended, as its log event says.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum End {
    Closed,
    HalfClosed,
    IdleTimeout,
    ClientGone,
    /// A bad request or a failure of the store: the status says which.
    Error,
}

impl End {
    fn as_str(self) -> &'static str {
        match self {
            End::Closed => "closed",
            End::HalfClosed => "half_closed",
            End::IdleTimeout => "idle_timeout",
            End::ClientGone => "client_gone",
            End::Error => "error",
        }
    }
}

struct Session {
    id: String,
    /// Who called: the domain the open names must be theirs to run on.
    access: Access,
    store: Arc<dyn PriorStore>,
    limits: SessionLimits,
    responses: mpsc::Sender<Result<SessionResponse, Status>>,
    started: Instant,
    end: End,
    /// Set by the open message.
    learning: Option<Learning>,
}

/// An open session's state.
struct Learning {
    domain: DomainName,
    spec: DomainSpec,
    learner: OnlineQsap,
    commit: Option<CommitPlan>,
    commit_rule: CommitRule,
    /// Environment steps, over every environment.
    steps: u64,
    committed: bool,
}

impl Session {
    /// Serves the stream to its end, reports a failure on it, logs the end.
    /// The permit is held (the session counts as open) until then.
    async fn run(mut self, mut requests: Streaming<SessionRequest>, permit: OwnedSemaphorePermit) {
        let open_gauge = metrics::session_opened();
        let result = self.serve(&mut requests).await;
        self.log(result.as_ref().err());
        if let Err(status) = result {
            if self.end != End::ClientGone {
                // Best effort: the client may be gone or not reading.
                let _ = self
                    .responses
                    .send_timeout(Err(status), self.limits.idle_timeout)
                    .await;
            }
        }
        // Before the response stream ends (with `self`), so that a client that
        // saw its session end can open another at once.
        drop(permit);
        drop(open_gauge);
    }

    async fn serve(&mut self, requests: &mut Streaming<SessionRequest>) -> Result<(), Status> {
        match self.next(requests).await? {
            Some(Kind::Open(open)) => self.open(open).await?,
            Some(Kind::Step(_) | Kind::Steps(_) | Kind::Close(_)) => {
                return Err(SessionError::NotOpen.into());
            }
            None => {
                self.end = End::HalfClosed;
                return Ok(());
            }
        }
        let end = loop {
            match self.next(requests).await? {
                Some(Kind::Step(step)) => {
                    let reply = self.step(step)?;
                    self.send(reply).await?;
                }
                Some(Kind::Steps(steps)) => {
                    let reply = self.steps(steps)?;
                    self.send(reply).await?;
                }
                Some(Kind::Open(_)) => return Err(SessionError::AlreadyOpen.into()),
                Some(Kind::Close(close)) => break (End::Closed, close.return_policy),
                None => break (End::HalfClosed, false),
            }
        };
        let (end, return_policy) = end;
        // Only an explicit close commits: a stream that merely ends may be a
        // client that gave up (a cancelled call can look like a half-close).
        self.close(end == End::Closed, return_policy).await?;
        self.end = end;
        Ok(())
    }

    /// The next request's content; None once the client half-closed.
    async fn next(
        &mut self,
        requests: &mut Streaming<SessionRequest>,
    ) -> Result<Option<Kind>, Status> {
        match tokio::time::timeout(self.limits.idle_timeout, requests.message()).await {
            Err(_elapsed) => {
                self.end = End::IdleTimeout;
                Err(SessionError::Idle(self.limits.idle_timeout.as_secs()).into())
            }
            // A request that does not decode (the codec's refusal) is
            // answered; any other stream error means the client is gone.
            Ok(Err(status)) => {
                if status.code() != Code::InvalidArgument {
                    self.end = End::ClientGone;
                }
                Err(status)
            }
            Ok(Ok(None)) => Ok(None),
            Ok(Ok(Some(request))) => request
                .kind
                .map(Some)
                .ok_or_else(|| SessionError::EmptyRequest.into()),
        }
    }

    async fn send(&mut self, reply: Reply) -> Result<(), Status> {
        let response = SessionResponse { kind: Some(reply) };
        match self
            .responses
            .send_timeout(Ok(response), self.limits.idle_timeout)
            .await
        {
            Ok(()) => Ok(()),
            Err(SendTimeoutError::Timeout(_)) => {
                self.end = End::IdleTimeout;
                Err(SessionError::Idle(self.limits.idle_timeout.as_secs()).into())
            }
            Err(SendTimeoutError::Closed(_)) => {
                self.end = End::ClientGone;
                Err(SessionError::ClientGone.into())
            }
        }
    }

    /// Snapshots the domain's prior and starts the learner.
    async fn open(&mut self, open: SessionOpen) -> Result<(), Status> {
        self.access.authorize(&open.domain)?;
        let opening = convert::sessions::session_opening(open, &self.id, self.limits.max_keys)?;
        let store = self.store.clone();
        let domain = opening.domain.clone();
        let (record, prior) = blocking(move || Ok(store.snapshot(&domain)?)).await?;
        let seed = opening.seed.unwrap_or_else(rand::random);
        let learner =
            OnlineQsap::vector(opening.config, Arc::new(prior), seed, opening.environments)?;
        let opened = SessionOpened {
            session_id: self.id.clone(),
            domain_version: record.version,
            actions: record.spec.actions.clone(),
            seed,
        };
        self.learning = Some(Learning {
            domain: opening.domain,
            spec: record.spec,
            learner,
            commit: opening.commit,
            commit_rule: opening.commit_rule,
            steps: 0,
            committed: false,
        });
        self.send(Reply::Opened(opened)).await
    }

    fn step(&mut self, step: SessionStep) -> Result<Reply, Status> {
        let learning = self.learning.as_mut().ok_or(SessionError::NotOpen)?;
        let observation = convert::sessions::observation(step, &learning.spec)?;
        let decision = learning.learner.step(observation)?;
        learning.steps += 1;
        convert::sessions::step_response(decision, learning.learner.episodes_done())
            .ok_or_else(|| SessionError::NoDecision.into())
    }

    fn steps(&mut self, steps: SessionSteps) -> Result<Reply, Status> {
        let learning = self.learning.as_mut().ok_or(SessionError::NotOpen)?;
        let with_pmfs = steps.with_pmfs;
        let batch = convert::sessions::batch(steps, &learning.spec)?;
        let decisions = learning.learner.step_batch(&batch)?;
        learning.steps += batch.len() as u64;
        Ok(Reply::Actions(convert::sessions::actions_response(
            decisions,
            batch.iter().map(|(environment, _)| *environment),
            learning.learner.episodes_done(),
            learning.learner.n_actions(),
            with_pmfs,
        )))
    }

    /// Commits the greedy policy if the open asked for it, then says goodbye
    /// (with the policy when asked: then a refused commit is reported, not
    /// an error).
    async fn close(&mut self, commit_if_asked: bool, return_policy: bool) -> Result<(), Status> {
        let learning = self.learning.as_mut().ok_or(SessionError::NotOpen)?;
        let policy = learning.learner.greedy_policy(learning.commit_rule);
        let mut commit_refused = String::new();
        let commit = match learning.commit.clone().filter(|_| commit_if_asked) {
            None => None,
            Some(plan) => {
                if policy.is_empty() {
                    return Err(SessionError::NothingToCommit.into());
                }
                let policy_id = plan.policy_id.clone();
                let (store, domain, spec, policy) = (
                    self.store.clone(),
                    learning.domain.clone(),
                    learning.spec.clone(),
                    policy.clone(),
                );
                let outcome = blocking(move || {
                    let submission =
                        convert::sessions::commit_submission(domain, plan, policy, &spec)?;
                    Ok(store.submit_policy(submission))
                })
                .await?;
                match outcome {
                    Ok(outcome) => {
                        learning.committed = true;
                        Some(SessionCommit {
                            policy_id,
                            domain_version: outcome.domain_version,
                            entries_applied: outcome.entries_applied,
                            duplicate: outcome.duplicate,
                        })
                    }
                    Err(error @ StoreError::PolicyConflict { .. }) if return_policy => {
                        commit_refused = error.to_string();
                        None
                    }
                    Err(error) => return Err(error.into()),
                }
            }
        };
        let closed = SessionClosed {
            session_id: self.id.clone(),
            steps: learning.steps,
            episodes: learning.learner.episodes_done() as u64,
            states: learning.learner.state_count() as u64,
            commit,
            policy: if return_policy {
                convert::sessions::policy_entries(policy)
            } else {
                Vec::new()
            },
            commit_refused,
        };
        self.send(Reply::Closed(closed)).await
    }

    /// The one event per session (fields in docs/operations.md).
    fn log(&self, failure: Option<&Status>) {
        let code = failure.map_or(Code::Ok, Status::code);
        metrics::call(SERVICE, "Learn", code, self.started.elapsed());
        let learning = self.learning.as_ref();
        tracing::info!(
            target: "action_priors::session",
            service = SERVICE,
            session_id = self.id,
            domain = learning.map_or("", |l| l.domain.as_str()),
            steps = learning.map_or(0, |l| l.steps),
            episodes = learning.map_or(0, |l| l.learner.episodes_done()),
            states = learning.map_or(0, |l| l.learner.state_count()),
            committed = learning.is_some_and(|l| l.committed),
            seconds = self.started.elapsed().as_secs_f64(),
            end = self.end.as_str(),
            code = ?code,
            grpc_code = code as i32,
            error = failure.map(Status::message),
            "session ended"
        );
    }
}
