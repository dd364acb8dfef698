"""Learning a Gymnasium environment through an open session (what ``Client.learn`` runs)."""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

import numpy as np

from .models import KeyLike
from .session import Session, VectorSession, _Stream

__all__ = ["check_autoreset", "learn_env", "learn_vector"]


def check_autoreset(envs: Any) -> None:
    """Raises ``ValueError`` unless the vector environment resets on the step
    after an episode ends (Gymnasium's default autoreset), which
    ``learn_vector`` relies on."""
    mode = getattr(envs, "metadata", {}).get("autoreset_mode")
    if mode is not None and getattr(mode, "name", str(mode)) != "NEXT_STEP":
        raise ValueError(f"the vector environment resets in mode {mode}; learn needs NEXT_STEP")


def learn_env(
    session: Session,
    env: Any,
    key_fn: Callable[[Any], KeyLike],
    episodes: int,
    observation_fn: Callable[[Any], KeyLike] | None = None,
    seed: int | None = None,
    progress: bool = False,
) -> None:
    """Steps a Gymnasium ``Env`` through an open session for ``episodes`` episodes.

    What ``Client.learn`` does for an ``Env`` once it has opened the session;
    the arguments are its own.
    """
    bar = _Progress(episodes) if progress else None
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


def learn_vector(
    session: VectorSession,
    envs: Any,
    key_fn: Callable[[Any], Any],
    episodes: int,
    observation_fn: Callable[[Any], Any] | None = None,
    seed: int | None = None,
    progress: bool = False,
) -> None:
    """Steps a Gymnasium ``VectorEnv`` through an open vector session until
    ``episodes`` episodes have ended.

    What ``Client.learn`` does for a ``VectorEnv`` once it has opened the
    session; the arguments are its own.
    """
    bar = _Progress(episodes) if progress else None
    observations, _ = envs.reset(seed=seed)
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
        observations, rewards, terminated, truncated, _ = envs.step(np.maximum(actions, 0))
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
