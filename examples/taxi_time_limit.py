"""Truncation handled: Taxi under a time limit, learnt through a vector session.

Gymnasium's Taxi-v4 (500 states, 6 actions, -1 per step, +20 for a delivery)
is cut here by a time limit of ``--limit`` steps: 20 by default, just above
the longest delivery (18 steps), so that an episode with a few exploring
steps ends truncated rather than terminated. A step cut by the limit is
reported as ``truncated``: the episode ends, but its last update still
bootstraps from the value of the state it was cut in, since the task itself
goes on. The same learner is run a second time with every truncation
reported as a terminal state (what a session without ``truncated`` was
told), which teaches it that the state where time ran out, often a step or
two from the destination, has no future.

The summary gives each arm's deliveries per fifth of its episodes and
judges the two by the greedy policy each ends with, run from every one of
Taxi's 300 starts without a time limit. Told the truth, the learner gets
there sooner: after 2000 episodes (--quick) its greedy policy delivers from
203 to 267 starts against 125 to 220 told that truncation is terminal
(seeds 1 to 10, ahead on every seed); after 4000 both deliver from all 300.

    python examples/taxi_time_limit.py --quick       # starts a server
    python examples/taxi_time_limit.py --server 127.0.0.1:50051 --seed 2

Needs gymnasium (pip install -e 'clients/python[example]').
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from contextlib import ExitStack
from typing import Any

import gymnasium as gym
import numpy as np

from action_priors import Client, Constant, Exponential, LearnerSettings

import _server

ACTIONS = ("south", "north", "east", "west", "pickup", "dropoff")
BLOCKS = 5
"""The learning curve is told in this many equal blocks of episodes."""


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


def starts_delivered(policy: dict[Any, Sequence[int]], cap: int = 100) -> tuple[int, int]:
    """From how many of Taxi's starts the greedy policy delivers within ``cap`` steps, of how many.

    Taxi is deterministic, so each start is run once, taking the first tied-best action.
    """
    env: Any = gym.make("Taxi-v4").unwrapped
    env.reset(seed=0)
    delivered = starts = 0
    for row in range(5):
        for column in range(5):
            for passenger in range(4):
                for destination in range(4):
                    if passenger == destination:
                        continue
                    starts += 1
                    env.s = state = env.encode(row, column, passenger, destination)
                    for _ in range(cap):
                        actions = policy.get((state,))
                        if not actions:
                            break
                        state, _, terminated, _, _ = env.step(actions[0])
                        if terminated:
                            delivered += 1
                            break
    env.close()
    return delivered, starts


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Learns Taxi under a time limit twice: once told which episodes the limit "
        "cut (truncated), once told they ended (terminal). The last line is the verdict: "
        "from how many starts each arm's greedy policy delivers.",
        epilog="Needs gymnasium: pip install -e 'clients/python[example]'. Without --server "
        "it starts a server binary of its own over a temporary store.",
    )
    parser.add_argument("--episodes", type=int, default=4000, help="episodes per arm, over all environments (default %(default)s)")
    parser.add_argument("--environments", type=int, default=64, help="copies stepped at once (default %(default)s)")
    parser.add_argument("--limit", type=int, default=20, help="the time limit, in steps (default %(default)s)")
    parser.add_argument(
        "--seed", type=int, default=1, help="seeds both sessions and environments (default %(default)s)"
    )
    parser.add_argument(
        "--quick", action="store_true", help="2000 episodes, about half the time: mid-learning"
    )
    _server.add_options(parser)
    args = parser.parse_args(argv)
    if args.quick:
        args.episodes = 2000
    print(
        f"Taxi-v4 cut at {args.limit} steps, {args.episodes} episodes over {args.environments} "
        f"environments per arm, seed {args.seed}",
        flush=True,
    )

    with ExitStack() as stack:
        client = stack.enter_context(Client(_server.address(args, stack), timeout=None))
        verdicts = []
        for as_terminal in (False, True):
            session = run(client, args, as_terminal)
            episodes = session.episodes[: args.episodes]
            size = len(episodes) // BLOCKS
            curve = [
                sum(e.total_reward > 0 for e in episodes[i * size : (i + 1) * size])
                for i in range(BLOCKS)
            ]
            delivered, starts = starts_delivered(session.policy)
            verdicts.append((f"{delivered}/{starts}", curve[-1]))
            label = "truncation as terminal" if as_terminal else "truncated"
            print(
                f"{label:>22}: {sum(e.truncated for e in episodes)}/{len(episodes)} episodes "
                f"reported truncated; deliveries per {size} episodes {', '.join(map(str, curve))}",
                flush=True,
            )
    (truth, last), (mistaken, mistaken_last) = verdicts
    print(
        f"greedy policy delivers from {truth} starts told truncated vs {mistaken} told terminal; "
        f"deliveries in the last {size} episodes {last} vs {mistaken_last}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
