"""Client-stepped learning: epsilon-QSAP on the server, the environment here."""

from __future__ import annotations

import queue
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from types import TracebackType

import numpy as np

from ._proto import sessions_pb2, sessions_pb2_grpc
from .errors import translated
from .models import FloatArray, KeyLike, key_to_proto

__all__ = ["Session", "SessionSummary", "Commit"]


@dataclass(frozen=True)
class Commit:
    """The greedy policy a session submitted to its domain when it closed."""

    policy_id: str
    domain_version: int
    entries_applied: int
    duplicate: bool
    """The same policy had been committed before: nothing was counted this time."""


class _Abandon(Exception):
    """Raised by the request iterator to have gRPC cancel the stream."""


_ABANDON = _Abandon()


@dataclass(frozen=True)
class SessionSummary:
    """What the server reports when a session closes."""

    session_id: str
    steps: int
    episodes: int
    states: int
    """Distinct state keys seen."""
    commit: Commit | None
    """Set when the session was opened with ``commit=True``."""


class Session:
    """An epsilon-QSAP learner kept by the server, stepped by the client (``Learn``).

    Open one with ``Client.session``; it reads like a Gymnasium agent loop::

        with client.session("lake", seed=1, commit=True) as session:
            for episode in range(100):
                state, _ = env.reset()
                reward, terminal = 0.0, False
                while (action := session.act(state, reward, terminal)) is not None:
                    state, reward, terminated, truncated, _ = env.step(action)
                    terminal = terminated or truncated
        print(session.episode_returns, session.summary)

    Leaving the block normally closes the session (committing its greedy
    policy if it was opened with ``commit=True``); leaving it by an exception
    cancels the stream, and nothing is committed.
    """

    def __init__(self, stub: sessions_pb2_grpc.SessionsStub, open: sessions_pb2.SessionOpen,
                 metadata: Sequence[tuple[str, str]]) -> None:
        """Opens the stream; use ``Client.session`` rather than this."""
        self._requests: queue.SimpleQueue[sessions_pb2.SessionRequest | None | _Abandon] = (
            queue.SimpleQueue()
        )
        self._responses: Iterator[sessions_pb2.SessionResponse] = stub.Learn(
            self._outgoing(), metadata=metadata
        )
        opened = self._exchange(sessions_pb2.SessionRequest(open=open), "opened").opened
        self.session_id: str = opened.session_id
        self.domain_version: int = opened.domain_version
        """The version of the domain's prior the session explores with."""
        self.actions: tuple[str, ...] = tuple(opened.actions)
        self.seed: int = opened.seed
        self.pmf: FloatArray | None = None
        """The distribution the last action was drawn from (None after a terminal step)."""
        self.episode_returns: list[float] = []
        """The undiscounted return of every episode ended so far."""
        self.summary: SessionSummary | None = None
        """Set once the session has closed."""

    def act(
        self,
        state: KeyLike,
        reward: float = 0.0,
        terminal: bool = False,
        *,
        observation: KeyLike | None = None,
        mask: Sequence[bool] | None = None,
    ) -> int | None:
        """Reports a step and returns the action to take, or None when ``terminal``.

        ``state`` indexes the session's Q table; ``observation`` is what the
        prior sees of it (default: the state key, which must then fit the
        domain). ``reward`` is that of the previous action (ignored at an
        episode's first step); ``terminal`` means the previous action ended
        the episode here, whose return is then appended to
        ``episode_returns``. ``mask`` holds one bool per action, True where
        allowed.
        """
        step = sessions_pb2.SessionStep(
            state=key_to_proto(state),
            observation=None if observation is None else key_to_proto(observation),
            reward=reward,
            terminal=terminal,
            allowed=() if mask is None else [bool(m) for m in mask],
        )
        if terminal:
            episode = self._exchange(sessions_pb2.SessionRequest(step=step), "episode").episode
            self.episode_returns.append(episode.total_reward)
            self.pmf = None
            return None
        decision = self._exchange(sessions_pb2.SessionRequest(step=step), "action").action
        self.pmf = np.array(decision.pmf, dtype=np.float64)
        return int(decision.action)

    def close(self) -> SessionSummary:
        """Ends the session (committing if so opened) and returns the server's summary."""
        if self.summary is None:
            request = sessions_pb2.SessionRequest(close=sessions_pb2.SessionClose())
            closed = self._exchange(request, "closed").closed
            self._requests.put(None)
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
            self.summary = SessionSummary(
                closed.session_id, closed.steps, closed.episodes, closed.states, commit
            )
        return self.summary

    def cancel(self) -> None:
        """Abandons the session: the stream is cancelled and nothing is committed."""
        # Never a plain end of the requests: that half-closes the stream, which
        # the server takes as a close (and commits, if so opened). A request
        # iterator that raises makes gRPC cancel the call instead.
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

    def __enter__(self) -> Session:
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
        self._requests.put(request)
        try:
            with translated():
                response = next(self._responses, None)
            if response is None:
                raise RuntimeError(f"the server ended the session before its `{expected}` reply")
        except BaseException:
            # The call has ended (a bad request, or the server went away):
            # end the request iterator too, so its thread does not wait on.
            self._requests.put(None)
            raise
        kind = response.WhichOneof("kind")
        if kind != expected:
            self.cancel()
            raise RuntimeError(f"expected a `{expected}` reply, got `{kind}`")
        return response
