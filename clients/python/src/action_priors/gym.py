"""Learning a Gymnasium environment end to end through a session."""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from .models import KeyLike
from .session import Session, VectorSession, _Stream

if TYPE_CHECKING:
    from .client import Client

__all__ = ["learn"]


def learn(
    client: Client,
    env: Any,
    domain: str,
    key_fn: Callable[[Any], Any],
    episodes: int,
    *,
    observation_fn: Callable[[Any], Any] | None = None,
    seed: int | None = None,
    progress: bool = False,
    **options: Any,
) -> Session | VectorSession:
    """Learns ``env`` (a Gymnasium ``Env`` or ``VectorEnv``) for ``episodes`` episodes.

    ``key_fn`` maps an observation to the state key (for a ``VectorEnv``: the
    batch of observations to an int array of shape (N,) or (N, width));
    ``observation_fn`` likewise to what the prior sees (default: the state
    key). Terminated and truncated steps are reported as such. A
    ``VectorEnv`` must reset on the step after an episode ends (Gymnasium's
    default autoreset). ``seed`` seeds the session and the environment's
    first reset. ``progress`` draws a progress bar on stderr. Returns the
    closed session: its ``episodes``, ``summary`` and ``policy``; the other
    options are ``Client.session``'s.
    """
    bar = _Progress(episodes) if progress else None
    n = getattr(env, "num_envs", None)
    if n is None:
        with client.session(domain, seed=seed, **options) as session:
            _learn_env(session, env, key_fn, observation_fn, episodes, seed, bar)
        return session
    mode = getattr(env, "metadata", {}).get("autoreset_mode")
    if mode is not None and getattr(mode, "name", str(mode)) != "NEXT_STEP":
        raise ValueError(f"the vector environment resets in mode {mode}; learn needs NEXT_STEP")
    with client.vector_session(domain, n, seed=seed, **options) as vector:
        _learn_vector(vector, env, key_fn, observation_fn, episodes, seed, bar)
    return vector


def _learn_env(
    session: Session,
    env: Any,
    key_fn: Callable[[Any], KeyLike],
    observation_fn: Callable[[Any], KeyLike] | None,
    episodes: int,
    seed: int | None,
    bar: _Progress | None,
) -> None:
    for episode in range(episodes):
        observation, _ = env.reset(seed=seed if episode == 0 else None)
        reward, terminated, truncated = 0.0, False, False
        while True:
            action = session.act(
                key_fn(observation),
                float(reward),
                bool(terminated),
                bool(truncated),
                observation=None if observation_fn is None else observation_fn(observation),
            )
            if action is None:
                break
            observation, reward, terminated, truncated, _ = env.step(action)
        if bar is not None:
            bar.show(session)
    if bar is not None:
        bar.done()


def _learn_vector(
    session: VectorSession,
    env: Any,
    key_fn: Callable[[Any], Any],
    observation_fn: Callable[[Any], Any] | None,
    episodes: int,
    seed: int | None,
    bar: _Progress | None,
) -> None:
    observations, _ = env.reset(seed=seed)
    n = session.environments
    rewards = np.zeros(n)
    terminated = truncated = np.zeros(n, dtype=bool)
    while len(session.episodes) < episodes:
        actions = session.step(
            key_fn(observations),
            rewards,
            terminated,
            truncated,
            observations=None if observation_fn is None else observation_fn(observations),
        )
        # -1: the episode ended; the environment resets now and ignores its action.
        observations, rewards, terminated, truncated, _ = env.step(np.maximum(actions, 0))
        if bar is not None:
            bar.show(session)
    if bar is not None:
        bar.done()


class _Progress:
    """A one-line progress bar on stderr: episodes done and the recent mean return."""

    WIDTH = 30

    def __init__(self, total: int) -> None:
        self.total = total

    def show(self, session: _Stream) -> None:
        done = min(len(session.episodes), self.total)
        filled = self.WIDTH * done // max(self.total, 1)
        recent = session.episode_returns[-100:]
        mean = f"{np.mean(recent):.3f}" if recent else "-"
        sys.stderr.write(
            f"\r[{'#' * filled}{'.' * (self.WIDTH - filled)}] {done}/{self.total} episodes,"
            f" mean return (last 100) {mean}"
        )
        sys.stderr.flush()

    def done(self) -> None:
        sys.stderr.write("\n")
