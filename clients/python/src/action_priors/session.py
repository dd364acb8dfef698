"""Client-stepped learning: epsilon-QSAP on the server, the environment here."""

from __future__ import annotations

import queue
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from types import TracebackType

import grpc
import numpy as np
import numpy.typing as npt

from ._proto import sessions_pb2, sessions_pb2_grpc
from .errors import AlreadyExists, translated
from .models import FloatArray, KeyLike, SubmitResult, key_from_proto, key_to_proto

__all__ = [
    "Commit",
    "CommitRule",
    "Episode",
    "Session",
    "SessionClosedError",
    "SessionSummary",
    "VectorSession",
]

Policy = dict[tuple[int, ...], tuple[int, ...]]
"""A greedy policy as data: prior key -> its greedy (tied-best) actions."""


@dataclass(frozen=True)
class Commit:
    """The greedy policy a session submitted to its domain when it closed."""

    policy_id: str
    domain_version: int
    """The domain's version after the commit."""
    entries_applied: int
    """The states the committed policy covers."""
    duplicate: bool
    """The same policy had been committed before: nothing was counted this time."""


@dataclass(frozen=True)
class CommitRule:
    """Which states a session's greedy policy covers when it is committed."""

    min_visits: int = 1
    """Only states an action was chosen in at least this many times."""
    decided: bool = False
    """Only states whose Q values are not all tied (learning told the actions apart)."""

    def _to_proto(self) -> sessions_pb2.CommitRule:
        return sessions_pb2.CommitRule(min_visits=self.min_visits, decided=self.decided)


@dataclass(frozen=True)
class Episode:
    """An episode a session's step ended."""

    episode: int
    """0-based, over every environment of the session."""
    environment: int
    """The index of the environment it ran in (0 for a ``Session``)."""
    total_reward: float
    """The undiscounted return."""
    steps: int
    """The actions taken in it."""
    truncated: bool
    """A time limit (``truncated``) ended it, not a terminal state."""

    @staticmethod
    def _from_proto(episode: sessions_pb2.SessionEpisode) -> Episode:
        return Episode(
            episode.episode,
            episode.environment,
            episode.total_reward,
            episode.steps,
            episode.truncated,
        )


class SessionClosedError(RuntimeError):
    """Raised when a session is used after it closed or the server ended it."""


class _Abandon(Exception):
    """Raised by the request iterator to have gRPC cancel the stream."""


_ABANDON = _Abandon()


@dataclass(frozen=True)
class SessionSummary:
    """What the server reports when a session closes."""

    session_id: str
    steps: int
    """Steps taken, over every environment."""
    episodes: int
    """Episodes ended, over every environment."""
    states: int
    """Distinct state keys seen."""
    commit: Commit | None
    """Set when the session was opened with ``commit=True`` and the commit was made."""
    commit_refused: str = ""
    """Why the domain refused the commit (its policy id holds other content), else empty."""


@dataclass(frozen=True)
class _Opening:
    """What opening a session takes: the stub, the open message, the call's
    metadata and the client's ``submit_policy`` (for ``commit``)."""

    stub: sessions_pb2_grpc.SessionsStub
    message: sessions_pb2.SessionOpen
    metadata: Sequence[tuple[str, str]]
    submit: Callable[..., SubmitResult]


class _Stream:
    """The ``Learn`` stream both session kinds share: open, exchange, close, cancel."""

    def __init__(self, opening: _Opening) -> None:
        """Opens the stream; use ``Client.session`` or ``Client.vector_session``."""
        message = opening.message
        self._requests: queue.SimpleQueue[sessions_pb2.SessionRequest | None | _Abandon] = (
            queue.SimpleQueue()
        )
        self._submit = opening.submit
        self._ended = False
        self.domain: str = message.domain
        """The domain whose prior the session explores with."""
        self.environments: int = max(1, message.environments)
        """The environments stepping the session (1 for a ``Session``)."""
        self._responses: Iterator[sessions_pb2.SessionResponse] = opening.stub.Learn(
            self._outgoing(), metadata=opening.metadata
        )
        opened = self._exchange(sessions_pb2.SessionRequest(open=message), "opened").opened
        self.session_id: str = opened.session_id
        """The server's id of the session (logs and the default commit id name it)."""
        self.domain_version: int = opened.domain_version
        """The version of the domain's prior the session explores with."""
        self.actions: tuple[str, ...] = tuple(opened.actions)
        """The domain's action names, in index order."""
        self.seed: int = opened.seed
        """The seed of the session's draws: the one given, or the server's pick."""
        self.episodes: list[Episode] = []
        """Every episode ended so far, in order."""
        self.summary: SessionSummary | None = None
        """Set once the session has closed."""
        self.policy: Policy | None = None
        """The greedy policy as data (what a commit submits), set once the session has closed."""

    @property
    def episode_returns(self) -> list[float]:
        """The undiscounted return of every episode ended so far."""
        return [e.total_reward for e in self.episodes]

    @property
    def episode_steps(self) -> list[int]:
        """The number of steps of every episode ended so far."""
        return [e.steps for e in self.episodes]

    def close(self) -> SessionSummary:
        """Ends the session (committing if so opened) and returns the server's summary.

        When the domain refuses the commit because the policy id holds other
        content, the summary and ``policy`` are kept and ``AlreadyExists`` is
        raised: ``commit`` it under another id, or use ``policy`` as data.
        """
        if self.summary is None:
            close = sessions_pb2.SessionClose(return_policy=True)
            closed = self._exchange(sessions_pb2.SessionRequest(close=close), "closed").closed
            self._end()
            with translated():
                for _ in self._responses:  # the stream ends after `closed`
                    pass
            commit = (
                Commit(
                    closed.commit.policy_id,
                    closed.commit.domain_version,
                    closed.commit.entries_applied,
                    closed.commit.duplicate,
                )
                if closed.HasField("commit")
                else None
            )
            self.policy = {
                key_from_proto(e.key): tuple(e.best_actions) for e in closed.policy
            }
            self.summary = SessionSummary(
                closed.session_id,
                closed.steps,
                closed.episodes,
                closed.states,
                commit,
                closed.commit_refused,
            )
        if self.summary.commit_refused:
            raise AlreadyExists(grpc.StatusCode.ALREADY_EXISTS, self.summary.commit_refused)
        return self.summary

    def commit(self, policy_id: str, *, weight: float | None = None, label: str = "") -> SubmitResult:
        """Submits the closed session's greedy policy to its domain as ``policy_id``.

        For a commit the domain refused at the close, or one not asked for at
        the open; the same content as a commit at the close (same weight and
        label) counts once under the same id.
        """
        if self.policy is None:
            raise SessionClosedError("the session has not closed: close it before committing")
        return self._submit(
            self.domain,
            policy_id,
            best_actions={key: list(actions) for key, actions in self.policy.items()},
            weight=weight,
            label=label,
        )

    def cancel(self) -> None:
        """Abandons the session: the stream is cancelled and nothing is committed."""
        # Never a plain end of the requests: that half-closes the stream, which
        # the server takes as a close (and commits, if so opened). A request
        # iterator that raises makes gRPC cancel the call instead.
        self._ended = True
        self._requests.put(_ABANDON)
        self._responses.cancel()  # type: ignore[attr-defined]

    def _outgoing(self) -> Iterator[sessions_pb2.SessionRequest]:
        """The requests put on the queue, until None (a close) or an abandon."""
        while True:
            request = self._requests.get()
            if request is None:
                return
            if isinstance(request, _Abandon):
                raise _Abandon()
            yield request

    def _end(self) -> None:
        """Ends the request iterator, so that its thread does not wait on."""
        self._ended = True
        self._requests.put(None)

    def __enter__(self) -> _Stream:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.cancel()

    def _exchange(
        self, request: sessions_pb2.SessionRequest, expected: str
    ) -> sessions_pb2.SessionResponse:
        """Sends one request and returns its reply, which must be of kind ``expected``."""
        if self._ended:
            raise SessionClosedError(
                f"session {getattr(self, 'session_id', '')} is closed: open a new one"
            )
        self._requests.put(request)
        try:
            with translated():
                response = next(self._responses, None)
            if response is None:
                raise SessionClosedError(f"the server ended the session before its `{expected}` reply")
        except BaseException:
            # The call has ended (a bad request, or the server went away).
            self._end()
            raise
        kind = response.WhichOneof("kind")
        if kind != expected:
            self.cancel()
            raise RuntimeError(f"expected a `{expected}` reply, got `{kind}`")
        return response


class Session(_Stream):
    """An epsilon-QSAP learner kept by the server, stepped by the client (``Learn``).

    Open one with ``Client.session``; it reads like a Gymnasium agent loop:

        with client.session("lake", seed=1, commit=True) as session:
            for episode in range(100):
                state, _ = env.reset()
                reward, terminated, truncated = 0.0, False, False
                while (action := session.act(state, reward, terminated, truncated)) is not None:
                    state, reward, terminated, truncated, _ = env.step(action)
        print(session.episode_returns, session.episode_steps, session.summary)

    Leaving the block normally closes the session (committing its greedy
    policy if it was opened with ``commit=True``); leaving it by an exception
    cancels the stream, and nothing is committed. For N environments at once
    (a Gymnasium ``VectorEnv``) use ``VectorSession``.
    """

    pmf: FloatArray | None = None
    """The distribution the last action was drawn from (None after an episode's end)."""

    def act(
        self,
        state: KeyLike,
        reward: float = 0.0,
        terminal: bool = False,
        truncated: bool = False,
        *,
        observation: KeyLike | None = None,
        mask: Sequence[bool] | None = None,
    ) -> int | None:
        """Reports a step and returns the action to take, or None when the episode ended.

        ``state`` indexes the session's Q table; ``observation`` is what the
        prior sees of it (default: the state key, which must then fit the
        domain). ``reward`` is that of the previous action (ignored at an
        episode's first step). ``terminal`` (Gymnasium's ``terminated``) means
        the previous action ended the episode here; ``truncated`` that a time
        limit cut it here, so the state keeps its value. Either ends the
        episode, which is then appended to ``episodes``. ``mask`` holds one
        bool per action, True where allowed.
        """
        step = sessions_pb2.SessionStep(
            state=key_to_proto(state),
            observation=None if observation is None else key_to_proto(observation),
            reward=reward,
            terminal=terminal,
            truncated=truncated,
            allowed=() if mask is None else [bool(m) for m in mask],
        )
        if terminal or truncated:
            episode = self._exchange(sessions_pb2.SessionRequest(step=step), "episode").episode
            self.episodes.append(Episode._from_proto(episode))
            self.pmf = None
            return None
        decision = self._exchange(sessions_pb2.SessionRequest(step=step), "action").action
        self.pmf = np.array(decision.pmf, dtype=np.float64)
        return int(decision.action)

    def __enter__(self) -> Session:
        return self


IntArray = npt.NDArray[np.int64]


class VectorSession(_Stream):
    """One session stepped by N environments of one task at once (a Gymnasium ``VectorEnv``).

    They share one Q table and one prior; each has its own episodes. Each
    ``step`` sends every environment's step in one message and returns one
    action per environment, with no Python loop over the environments:

        with client.vector_session("lake", environments=64, seed=1) as session:
            states, _ = envs.reset(seed=1)
            rewards = np.zeros(64)
            terminated = truncated = np.zeros(64, dtype=bool)
            for _ in range(1000):
                actions = session.step(states, rewards, terminated, truncated)
                states, rewards, terminated, truncated, _ = envs.step(np.maximum(actions, 0))

    An action of -1 means that the step ended its environment's episode: a
    vector environment that resets on the next step (Gymnasium's default
    autoreset) ignores the action it is given then, and that next step is
    the new episode's first.
    """

    pmfs: FloatArray | None = None
    """The pmf of each action of the last step (one row per environment), when asked."""

    def step(
        self,
        states: npt.ArrayLike,
        rewards: npt.ArrayLike,
        terminated: npt.ArrayLike | None = None,
        truncated: npt.ArrayLike | None = None,
        *,
        observations: npt.ArrayLike | None = None,
        masks: npt.ArrayLike | None = None,
        with_pmfs: bool = False,
    ) -> IntArray:
        """Reports one step of every environment; returns their actions (-1: episode ended).

        ``states`` holds one int key per environment (shape (N,)) or one row
        of key values each (shape (N, width)); ``observations`` likewise for
        what the prior sees (default: the states). ``rewards``,
        ``terminated`` and ``truncated`` have one entry per environment, as
        Gymnasium's ``VectorEnv.step`` returns them; ``masks`` one row of
        bools per environment. ``with_pmfs`` also fills ``pmfs``.
        """
        state_keys = _key_rows(states, "states")
        n = state_keys.shape[0]
        # Filled in place: a SessionSteps passed to the request's constructor
        # would be copied, which costs more than building it.
        request = sessions_pb2.SessionRequest()
        steps = request.steps
        steps.state_width = state_keys.shape[1]
        steps.states = state_keys.tobytes()
        steps.rewards = np.ascontiguousarray(rewards, dtype="<f8").tobytes()
        steps.with_pmfs = with_pmfs
        if observations is not None:
            observation_keys = _key_rows(observations, "observations")
            steps.observation_width = observation_keys.shape[1]
            steps.observations = observation_keys.tobytes()
        if terminated is not None:
            steps.terminated = np.ascontiguousarray(terminated, dtype=np.uint8).tobytes()
        if truncated is not None:
            steps.truncated = np.ascontiguousarray(truncated, dtype=np.uint8).tobytes()
        if masks is not None:
            steps.allowed = np.ascontiguousarray(masks, dtype=np.uint8).tobytes()
        reply = self._exchange(request, "actions").actions
        for episode in reply.episodes:
            self.episodes.append(Episode._from_proto(episode))
        self.pmfs = (
            np.frombuffer(reply.pmfs, dtype="<f8").reshape(n, len(self.actions))
            if with_pmfs
            else None
        )
        return np.frombuffer(reply.actions, dtype="<i4").astype(np.int64)

    def __enter__(self) -> VectorSession:
        return self


def _key_rows(keys: npt.ArrayLike, name: str) -> IntArray:
    """Keys as a C-contiguous little-endian int64 array of shape (N, width)."""
    array = np.ascontiguousarray(keys, dtype="<i8")
    if array.ndim == 1:
        array = array.reshape(-1, 1)
    if array.ndim != 2:
        raise ValueError(f"{name} must have shape (N,) or (N, width), got {array.shape}")
    return array
