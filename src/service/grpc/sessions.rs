//! `actionpriors.v1.Sessions`: epsilon-QSAP against environments the client
//! steps. Each session is its own response stream: polling it reads the next
//! request and answers it inline (a step takes microseconds; only the
//! snapshot and the commit touch the store, on the blocking pool), so a round
//! trip wakes no task but the stream's own. A watchdog task per session ends
//! it after the idle timeout also when the stream is not polled.

use std::pin::Pin;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use tokio::sync::{Notify, OwnedSemaphorePermit, Semaphore};
use tokio::task::JoinHandle;
use tokio_stream::Stream;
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
use crate::engine::learner::{CommitRule, Observation, OnlineQsap};
use crate::engine::prior::PriorTable;
use crate::service::budget::{MemoryBudget, OverBudget, Reservation};
use crate::service::config::ServeSettings;
use crate::service::metrics;
use crate::service::model::{CommitPlan, DomainName, DomainSpec};
use crate::service::store::{PriorStore, StoreError};

const SERVICE: &str = <SessionsServer<SessionsService> as NamedService>::NAME;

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
    #[error(transparent)]
    OverBudget(#[from] OverBudget),
}

/// The bounds on sessions, from the serve flags.
#[derive(Clone, Copy, Debug)]
pub struct SessionLimits {
    pub max_sessions: usize,
    pub max_keys: usize,
    pub max_memory_mib: u64,
    pub idle_timeout: Duration,
}

impl SessionLimits {
    pub fn from_settings(settings: &ServeSettings) -> Self {
        let to_usize = |n: u64| usize::try_from(n).unwrap_or(usize::MAX);
        SessionLimits {
            // More permits than tokio's semaphore holds would panic it.
            max_sessions: to_usize(settings.max_sessions).min(Semaphore::MAX_PERMITS),
            max_keys: to_usize(settings.max_session_keys),
            max_memory_mib: settings.max_session_memory_mib,
            idle_timeout: Duration::from_secs(settings.session_idle_timeout_secs),
        }
    }
}

pub struct SessionsService {
    store: Arc<dyn PriorStore>,
    limits: SessionLimits,
    open: Arc<Semaphore>,
    memory: MemoryBudget,
}

impl SessionsService {
    pub fn new(store: Arc<dyn PriorStore>, limits: SessionLimits) -> Self {
        SessionsService {
            store,
            open: Arc::new(Semaphore::new(limits.max_sessions)),
            memory: MemoryBudget::new(limits.max_memory_mib),
            limits,
        }
    }
}

/// A session's answers, computed as they are polled.
type Responses = Pin<Box<dyn Stream<Item = Result<SessionResponse, Status>> + Send>>;

#[tonic::async_trait]
impl Sessions for SessionsService {
    type LearnStream = Responses;

    async fn learn(
        &self,
        request: Request<Streaming<SessionRequest>>,
    ) -> Result<Response<Self::LearnStream>, Status> {
        let access = Access::of(&request)?;
        let shared = Arc::new(Shared {
            id: format!("{:016x}", rand::random::<u64>()),
            started: Instant::now(),
            state: Mutex::default(),
            idle: Notify::new(),
        });
        let Ok(permit) = self.open.clone().try_acquire_owned() else {
            let status = Status::from(SessionError::TooManySessions(self.limits.max_sessions));
            shared.log(None, End::Error, Some(&status));
            return Err(status);
        };
        {
            let mut state = shared.lock();
            state.slot = Some(Slot {
                _permit: permit,
                _open: metrics::session_opened(),
            });
            state.active = Some(shared.started);
        }
        let session = Session {
            access,
            store: self.store.clone(),
            limits: self.limits,
            memory: self.memory.clone(),
            requests: request.into_inner(),
            phase: Phase::Opening,
            ended: false,
            end: End::Error,
            watchdog: tokio::spawn(watch(shared.clone(), self.limits.idle_timeout)),
            shared,
        };
        Ok(Response::new(Box::pin(session.responses())))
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

/// Where a session is in its protocol.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    Opening,
    Open,
}

/// What an open session holds until it ends: its place among the open
/// sessions and in the gauge of them.
struct Slot {
    _permit: OwnedSemaphorePermit,
    _open: metrics::OpenSession,
}

/// What a session's stream and its watchdog share. The session ends once,
/// by whichever of them comes first.
struct Shared {
    id: String,
    started: Instant,
    state: Mutex<State>,
    /// Wakes a stream waiting for a request: the watchdog ended its session.
    idle: Notify,
}

#[derive(Default)]
struct State {
    /// Some from the permit to the session's end.
    slot: Option<Slot>,
    /// Set by the open message, dropped at the end (also when the stream
    /// itself lives on: a stalled client's).
    learning: Option<Learning>,
    /// When the client last gave the session work (a request, or the
    /// store's answer to it); None while the store works for it.
    active: Option<Instant>,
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
    /// The learner's share of the session memory budget.
    memory: Reservation,
}

impl Learning {
    /// While the domain's key width is not fixed, the session's first key
    /// fixes it for the session's later steps and its commit.
    fn fix_key_width(&mut self, step: &Observation) {
        let key = step.observation.as_ref().unwrap_or(&step.state);
        self.spec.key_width.get_or_insert(key.values().len());
    }

    /// Reserves what the learner may hold after `steps`, before they change
    /// anything: refused, they are not taken.
    fn cover_memory<'a>(
        &mut self,
        steps: impl IntoIterator<Item = &'a Observation>,
    ) -> Result<(), SessionError> {
        Ok(self.memory.cover(self.learner.heap_bytes_after(steps))?)
    }
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        // Whoever panicked holding the lock left whole values in it.
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Logs the end and frees the slot, the first time only: before the
    /// stream ends, so that a client that saw its session end can open
    /// another at once.
    fn finish(&self, state: &mut State, end: End, failure: Option<&Status>) {
        if state.slot.is_some() {
            self.log(state.learning.as_ref(), end, failure);
            state.slot = None;
            state.learning = None;
        }
    }

    /// The one event per session (fields in docs/operations.md).
    fn log(&self, learning: Option<&Learning>, end: End, failure: Option<&Status>) {
        let code = failure.map_or(Code::Ok, Status::code);
        metrics::call(SERVICE, "Learn", code, self.started.elapsed());
        tracing::info!(
            target: "action_priors::session",
            service = SERVICE,
            session_id = self.id,
            domain = learning.map_or("", |l| l.domain.as_str()),
            steps = learning.map_or(0, |l| l.steps),
            episodes = learning.map_or(0, |l| l.learner.episodes_done()),
            states = learning.map_or(0, |l| l.learner.state_count()),
            memory_bytes = learning.map_or(0, |l| l.learner.heap_bytes()),
            committed = learning.is_some_and(|l| l.committed),
            seconds = self.started.elapsed().as_secs_f64(),
            end = end.as_str(),
            code = ?code,
            grpc_code = code as i32,
            error = failure.map(Status::message),
            "session ended"
        );
    }
}

fn idle(timeout: Duration) -> Status {
    SessionError::Idle(timeout.as_secs()).into()
}

/// Ends the session once its client has given it no work for the idle
/// timeout, whether or not its stream is polled: a client that stops
/// reading its replies stops the polls too (HTTP/2 flow control).
async fn watch(shared: Arc<Shared>, timeout: Duration) {
    loop {
        let since = {
            let mut state = shared.lock();
            match state.active {
                _ if state.slot.is_none() => return,
                Some(active) if active.elapsed() >= timeout => {
                    shared.finish(&mut state, End::IdleTimeout, Some(&idle(timeout)));
                    shared.idle.notify_one();
                    return;
                }
                Some(active) => active,
                // The store works for the client: not idle before it is done.
                None => Instant::now(),
            }
        };
        // A timeout beyond the clock's range never ends a session.
        let Some(deadline) = since.checked_add(timeout) else {
            return;
        };
        tokio::time::sleep_until(deadline.into()).await;
    }
}

struct Session {
    /// Who called: the domain the open names must be theirs to run on.
    access: Access,
    store: Arc<dyn PriorStore>,
    limits: SessionLimits,
    memory: MemoryBudget,
    requests: Streaming<SessionRequest>,
    phase: Phase,
    /// The last item is out: the stream ends at its next poll.
    ended: bool,
    /// How the session ends if the request at hand fails.
    end: End,
    shared: Arc<Shared>,
    watchdog: JoinHandle<()>,
}

impl Session {
    /// The response stream: each poll serves the next request. A failure is
    /// its last item (none when the client is gone).
    fn responses(self) -> impl Stream<Item = Result<SessionResponse, Status>> + Send {
        futures_util::stream::unfold(self, |mut session| async move {
            if session.ended {
                return None;
            }
            let item = match session.advance().await {
                Ok(Some(reply)) => Ok(SessionResponse { kind: Some(reply) }),
                Ok(None) => {
                    session.finish(End::HalfClosed, None);
                    return None;
                }
                Err(status) => {
                    session.finish(session.end, Some(&status));
                    if session.end == End::ClientGone {
                        return None;
                    }
                    Err(status)
                }
            };
            Some((item, session))
        })
    }

    fn finish(&mut self, end: End, failure: Option<&Status>) {
        self.ended = true;
        self.shared.finish(&mut self.shared.lock(), end, failure);
    }

    /// The reply to the next request; None when the client half-closed
    /// before the open.
    async fn advance(&mut self) -> Result<Option<Reply>, Status> {
        let request = self.next().await?;
        let reply = match (self.phase, request) {
            (Phase::Opening, Some(Kind::Open(open))) => {
                self.phase = Phase::Open;
                self.open(open).await?
            }
            (Phase::Opening, Some(Kind::Step(_) | Kind::Steps(_) | Kind::Close(_))) => {
                return Err(SessionError::NotOpen.into());
            }
            (Phase::Opening, None) => return Ok(None),
            (Phase::Open, Some(Kind::Step(step))) => self.step(step)?,
            (Phase::Open, Some(Kind::Steps(steps))) => self.steps(steps)?,
            (Phase::Open, Some(Kind::Open(_))) => return Err(SessionError::AlreadyOpen.into()),
            // Only an explicit close commits: a stream that merely ends may
            // be a client that gave up (a cancelled call can look like a
            // half-close).
            (Phase::Open, Some(Kind::Close(close))) => {
                self.close(End::Closed, close.return_policy).await?
            }
            (Phase::Open, None) => self.close(End::HalfClosed, false).await?,
        };
        Ok(Some(reply))
    }

    /// The next request's content; None once the client half-closed. The
    /// watchdog bounds the wait, also when the client stopped reading and
    /// so this is not polled.
    async fn next(&mut self) -> Result<Option<Kind>, Status> {
        let request = tokio::select! {
            biased;
            () = self.shared.idle.notified() => None,
            request = self.requests.message() => Some(request),
        };
        let mut state = self.shared.lock();
        // The watchdog may have ended the session as the request came.
        let Some(request) = request.filter(|_| state.slot.is_some()) else {
            self.end = End::IdleTimeout;
            return Err(idle(self.limits.idle_timeout));
        };
        state.active = Some(Instant::now());
        match request {
            // A request that does not decode (the codec's refusal) is
            // answered; any other stream error means the client is gone.
            Err(status) => {
                if status.code() != Code::InvalidArgument {
                    self.end = End::ClientGone;
                }
                Err(status)
            }
            Ok(None) => Ok(None),
            Ok(Some(request)) => request
                .kind
                .map(Some)
                .ok_or_else(|| SessionError::EmptyRequest.into()),
        }
    }

    /// Snapshots the domain's prior and starts the learner.
    async fn open(&mut self, open: SessionOpen) -> Result<Reply, Status> {
        self.access.authorize(&open.domain)?;
        let opening =
            convert::sessions::session_opening(open, &self.shared.id, self.limits.max_keys)?;
        let store = self.store.clone();
        let domain = opening.domain.clone();
        let seed = opening.seed.unwrap_or_else(rand::random);
        let (config, environments) = (opening.config, opening.environments);
        let mut memory = self.memory.reservation();
        self.shared.lock().active = None;
        // The snapshot's least size is reserved before it is built, so that
        // opens on a full budget are refused before they take memory.
        let (record, learner, memory) = blocking(move || {
            let record = store.get_domain(&domain)?;
            let keys = usize::try_from(record.key_count).unwrap_or(usize::MAX);
            let least = PriorTable::least_heap_bytes(keys, record.spec.actions.len());
            memory.cover(least).map_err(SessionError::from)?;
            let (record, prior) = store.snapshot(&domain)?;
            let learner = OnlineQsap::vector(config, Arc::new(prior), seed, environments)?;
            memory
                .cover(learner.heap_bytes())
                .map_err(SessionError::from)?;
            Ok((record, learner, memory))
        })
        .await?;
        let opened = SessionOpened {
            session_id: self.shared.id.clone(),
            domain_version: record.version,
            actions: record.spec.actions.clone(),
            seed,
        };
        let mut state = self.shared.lock();
        state.active = Some(Instant::now());
        state.learning = Some(Learning {
            domain: opening.domain,
            spec: record.spec,
            learner,
            commit: opening.commit,
            commit_rule: opening.commit_rule,
            steps: 0,
            committed: false,
            memory,
        });
        Ok(Reply::Opened(opened))
    }

    fn step(&mut self, step: SessionStep) -> Result<Reply, Status> {
        let mut state = self.shared.lock();
        let learning = state.learning.as_mut().ok_or(SessionError::NotOpen)?;
        let observation = convert::sessions::observation(step, &learning.spec)?;
        learning.fix_key_width(&observation);
        learning.cover_memory([&observation])?;
        let decision = learning.learner.step(observation)?;
        learning.steps += 1;
        convert::sessions::step_response(decision, learning.learner.episodes_done())
            .ok_or_else(|| SessionError::NoDecision.into())
    }

    fn steps(&mut self, steps: SessionSteps) -> Result<Reply, Status> {
        let mut state = self.shared.lock();
        let learning = state.learning.as_mut().ok_or(SessionError::NotOpen)?;
        let with_pmfs = steps.with_pmfs;
        let environments = learning.learner.environment_count();
        let batch = convert::sessions::batch(steps, &learning.spec, environments)?;
        // A batch's keys are columns of one width.
        if let Some((_, first)) = batch.first() {
            learning.fix_key_width(first);
        }
        learning.cover_memory(batch.iter().map(|(_, step)| step))?;
        let decisions = learning.learner.step_batch(&batch, with_pmfs)?;
        learning.steps += batch.len() as u64;
        Ok(Reply::Actions(convert::sessions::actions_response(
            decisions,
            batch.iter().map(|(environment, _)| *environment),
            learning.learner.episodes_done(),
            learning.learner.n_actions(),
            with_pmfs,
        )))
    }

    /// Commits the greedy policy if the open asked for it and the session
    /// ends by a close message, then says goodbye (with the policy when
    /// asked: then a refused commit is reported, not an error) and ends.
    async fn close(&mut self, end: End, return_policy: bool) -> Result<Reply, Status> {
        let commit_if_asked = end == End::Closed;
        let (policy, plan, domain, spec) = {
            let state = self.shared.lock();
            let learning = state.learning.as_ref().ok_or(SessionError::NotOpen)?;
            (
                learning.learner.greedy_policy(learning.commit_rule),
                learning.commit.clone().filter(|_| commit_if_asked),
                learning.domain.clone(),
                learning.spec.clone(),
            )
        };
        let mut commit_refused = String::new();
        let commit = match plan {
            None => None,
            Some(plan) => {
                if policy.is_empty() {
                    return Err(SessionError::NothingToCommit.into());
                }
                let policy_id = plan.policy_id.clone();
                let (store, policy) = (self.store.clone(), policy.clone());
                self.shared.lock().active = None;
                let outcome = blocking(move || {
                    let submission =
                        convert::sessions::commit_submission(domain, plan, policy, &spec)?;
                    Ok(store.submit_policy(submission))
                })
                .await?;
                match outcome {
                    Ok(outcome) => Some(SessionCommit {
                        policy_id,
                        domain_version: outcome.domain_version,
                        entries_applied: outcome.entries_applied,
                        duplicate: outcome.duplicate,
                    }),
                    Err(error @ StoreError::PolicyConflict { .. }) if return_policy => {
                        commit_refused = error.to_string();
                        None
                    }
                    Err(error) => return Err(error.into()),
                }
            }
        };
        let mut state = self.shared.lock();
        let learning = state.learning.as_mut().ok_or(SessionError::NotOpen)?;
        learning.committed = commit.is_some();
        let closed = SessionClosed {
            session_id: self.shared.id.clone(),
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
        self.shared.finish(&mut state, end, None);
        self.ended = true;
        Ok(Reply::Closed(closed))
    }
}

/// A stream dropped before its end is a client that went away (reset the
/// call or disconnected) while the session waited.
impl Drop for Session {
    fn drop(&mut self) {
        self.watchdog.abort();
        let gone = Status::from(SessionError::ClientGone);
        self.shared
            .finish(&mut self.shared.lock(), End::ClientGone, Some(&gone));
    }
}
