"""Truncation handled: Taxi under a time limit, learnt through a vector session.

Gymnasium's Taxi-v4 (500 states, 6 actions, -1 per step, +20 for a delivery)
is cut here by a time limit of ``--limit`` steps, so that most early episodes
end truncated rather than terminated. A step cut by the limit is reported as
``truncated``: the episode ends, but its last update still bootstraps from
the value of the state it was cut in, since the task itself goes on. The
same learner is run a second time with every truncation reported as a
terminal state (what a session without ``truncated`` was told), which
teaches it that the state where time ran out has no future; the summary
compares the two.

    python examples/taxi_time_limit.py --quick       # starts a server
    python examples/taxi_time_limit.py --server 127.0.0.1:50051 --episodes 3000

Needs gymnasium (pip install -e 'clients/python[example]').
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
from collections.abc import Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from action_priors import Client, Constant, Exponential, LearnerSettings
from action_priors.local import local_server

ACTIONS = ("south", "north", "east", "west", "pickup", "dropoff")
REPO_ROOT = Path(__file__).resolve().parent.parent


class TruncationAsTerminal(gym.vector.VectorWrapper):
    """Reports every truncated step as terminated: the mistake being measured."""

    def step(self, actions: Any) -> Any:
        observations, rewards, terminated, truncated, infos = self.env.step(actions)
        return observations, rewards, terminated | truncated, np.zeros_like(truncated), infos


def run(client: Client, args: argparse.Namespace, as_terminal: bool) -> Any:
    envs: Any = gym.make_vec("Taxi-v4", num_envs=args.environments, max_episode_steps=args.limit)
    if as_terminal:
        envs = TruncationAsTerminal(envs)
    domain = "taxi-as-terminal" if as_terminal else "taxi"
    client.create_domain(domain, ACTIONS)
    settings = LearnerSettings(
        epsilon=Exponential(start=0.5, decay=0.999, floor=0.02),
        learning_rate=Constant(0.5),
        gamma=0.99,
    )
    session = client.learn(
        envs, domain, lambda states: states, args.episodes, settings=settings, seed=args.seed
    )
    envs.close()
    return session


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=2000, help="episodes over all environments")
    parser.add_argument("--environments", type=int, default=16, help="copies stepped at once")
    parser.add_argument("--limit", type=int, default=40, help="the time limit, in steps")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--quick", action="store_true", help="a small version, for tests")
    parser.add_argument("--server", help="host:port of a running server (default: start one)")
    args = parser.parse_args(argv)
    if args.quick:
        args.episodes, args.environments = 120, 8

    with ExitStack() as stack:
        address = args.server or stack.enter_context(
            local_server(os.environ.get("ACTION_PRIORS_BIN", REPO_ROOT / "target/release/action-priors"))
        )
        client = stack.enter_context(Client(address, timeout=None))
        for as_terminal in (False, True):
            session = run(client, args, as_terminal)
            episodes = session.episodes[: args.episodes]
            last = episodes[-len(episodes) // 5 :]
            truncated = sum(e.truncated for e in episodes)
            label = "truncation as terminal" if as_terminal else "truncated"
            print(
                f"{label:>22}: {truncated}/{len(episodes)} episodes reported truncated; "
                f"last {len(last)} episodes: mean return "
                f"{statistics.fmean(e.total_reward for e in last):.2f}, "
                f"deliveries {sum(e.total_reward > 0 for e in last)}, "
                f"mean steps {statistics.fmean(e.steps for e in last):.1f}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
