"""Truncation handled: Taxi under a time limit, learnt through a vector session.

Gymnasium's Taxi-v4 (500 states, 6 actions, -1 per step, +20 for a delivery)
is cut here by a time limit of ``--limit`` steps: 20 by default, just above
the longest delivery (18 steps), so that an episode with a few exploring
steps ends truncated rather than terminated. A step cut by the limit is
reported as ``truncated``: the episode ends, but its last update still
bootstraps from the value of the state it was cut in, since the task itself
goes on. The same learner is run a second time with every truncation
reported as a terminal state (what a session without ``truncated`` was
told), which teaches it that the state where time ran out has no future.

Each arm is judged by the greedy policy it ends with, run from every one of
Taxi's 300 starts without a time limit, and by its deliveries per fifth of
its episodes. Told the truth, the learner gets there sooner: after 2000
episodes its greedy policy delivers from 203 to 267 starts against 79 to
220 told that truncation is terminal (seeds 1 to 15, ahead on every one by
23 starts or more);
with 4000 episodes (seed 1) both end delivering from all 300, the truthful
one sooner (525 deliveries in episodes 1601 to 2400 against 416).

    python examples/taxi_time_limit.py --quick       # one seed; starts a server
    python examples/taxi_time_limit.py               # five seeds
    python examples/taxi_time_limit.py --quick --episodes 4000
    python examples/taxi_time_limit.py --server 127.0.0.1:50051 --limit 40

Needs gymnasium (pip install -e 'clients/python[example]').
"""

from __future__ import annotations

import argparse
import statistics
import sys
from collections.abc import Sequence
from contextlib import ExitStack
from dataclasses import dataclass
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


def run(client: Client, args: argparse.Namespace, seed: int, as_terminal: bool) -> Any:
    envs: Any = gym.make_vec("Taxi-v4", num_envs=args.environments, max_episode_steps=args.limit)
    if as_terminal:
        envs = TruncationAsTerminal(envs)
    domain = f"taxi-as-terminal-{seed}{args.suffix}" if as_terminal else f"taxi-{seed}{args.suffix}"
    client.create_domain(domain, ACTIONS)
    settings = LearnerSettings(
        epsilon=Exponential(start=0.5, decay=0.999, floor=0.02),
        learning_rate=Constant(0.5),
        gamma=0.99,
    )
    session = client.learn(
        envs, domain, lambda states: states, args.episodes, settings=settings, seed=seed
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


@dataclass(frozen=True)
class Arm:
    """How one learner of one seed ended: its greedy policy's deliveries, its last block's."""

    starts: int
    """Taxi's starts (of ``of``) from which the greedy policy delivers."""
    of: int
    last: int
    """Deliveries in the last block of episodes."""


def learn_arm(client: Client, args: argparse.Namespace, seed: int, as_terminal: bool) -> Arm:
    """Learns one arm of one seed; prints its line."""
    session = run(client, args, seed, as_terminal)
    episodes = session.episodes[: args.episodes]
    block = len(episodes) // BLOCKS
    curve = [
        sum(e.total_reward > 0 for e in episodes[i * block : (i + 1) * block])
        for i in range(BLOCKS)
    ]
    label = "told terminal" if as_terminal else "told truncated"
    delivered, starts = starts_delivered(session.policy)
    print(
        f"seed {seed}, {label:>14}: {sum(e.truncated for e in episodes)}/{len(episodes)} episodes "
        f"reported truncated; deliveries per {block} episodes {', '.join(map(str, curve))}; "
        f"greedy policy delivers from {delivered}/{starts} starts",
        flush=True,
    )
    return Arm(delivered, starts, curve[-1])


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Learns Taxi under a time limit twice: once told which episodes the limit "
        "cut (truncated), once told they ended (terminal). The last line is the verdict: "
        "from how many of Taxi's 300 starts each arm's greedy policy delivers.",
        epilog="Needs gymnasium: pip install -e 'clients/python[example]'. Without --server "
        "it starts a server binary of its own over a temporary store.",
    )
    parser.add_argument(
        "--episodes", type=int, default=2000, help="episodes per arm (default %(default)s)"
    )
    parser.add_argument(
        "--environments", type=int, default=64, help="copies stepped at once (default %(default)s)"
    )
    parser.add_argument(
        "--limit", type=int, default=20, help="the time limit, in steps (default %(default)s)"
    )
    # --quick is --seeds 1 by another name; both at once would leave one unheeded.
    repetitions = parser.add_mutually_exclusive_group()
    repetitions.add_argument(
        "--seeds", type=int, default=5, help="independent repetitions (default %(default)s)"
    )
    parser.add_argument(
        "--first-seed",
        type=int,
        default=1,
        help="the first repetition's seed (default %(default)s)",
    )
    repetitions.add_argument(
        "--quick",
        action="store_true",
        help="one seed instead of five; the same as --seeds 1",
    )
    _server.add_options(parser)
    args = parser.parse_args(argv)
    if args.quick:
        args.seeds = 1
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    args.suffix = _server.domain_suffix(args)
    print(
        f"{args.seeds} seed{'s' if args.seeds != 1 else ''} of Taxi-v4 cut at {args.limit} steps, "
        f"{args.episodes} episodes over {args.environments} environments per arm",
        flush=True,
    )

    with ExitStack() as stack:
        client = stack.enter_context(
            Client(_server.address(args, stack, args.suffix), timeout=None)
        )
        arms = [
            (learn_arm(client, args, s, False), learn_arm(client, args, s, True)) for s in seeds
        ]
    truth = statistics.fmean(t.starts for t, _ in arms)
    mistaken = statistics.fmean(m.starts for _, m in arms)
    last = statistics.fmean(t.last for t, _ in arms)
    mistaken_last = statistics.fmean(m.last for _, m in arms)
    of = arms[0][0].of
    print(
        f"greedy policy delivers from {truth:g}/{of} starts told truncated vs {mistaken:g}/{of} "
        f"told terminal (mean over seeds), ahead on {sum(t.starts > m.starts for t, m in arms)} "
        f"of {len(arms)} seeds; deliveries in the last {args.episodes // BLOCKS} episodes "
        f"{last:g} vs {mistaken_last:g}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
