"""Transfer across FrozenLake maps with action priors learnt through sessions.

Each task is a new random FrozenLake map (Gymnasium, not slippery). The agent
learns it with epsilon-QSAP in a session on the server; the prior is keyed by
an observation of the agent's surroundings (the tiles left, down, right and
up of it, and whether more rows than columns separate it from the goal), so
what was learnt on one map applies to another. Every training map is learnt
by a vector session over a Gymnasium vector environment of that map
(``--environments`` copies stepped at once), and its greedy policy committed
into one domain, over the states ``--commit-rule`` admits. Fresh test maps are then learnt
twice, exploring with that prior and with a domain holding no policies (a
uniform prior), and the first episodes compared.

The prior can only carry what the training sessions learnt. With Q starting
at 0 and reward only at the goal, a learner random-walks until its first
success, which on 8x8 maps rarely comes within 300 episodes: the committed
policies then tie every action and the prior stays uniform. The training
sessions therefore start Q at 1 (optimistic exploration, so that they solve
their maps); both test arms start it at 0, so the comparison is between the
same learner with and without the prior. ``--train-initial-q 0`` shows what
happens when the training tasks are not solved (no gain: measured 0.001
against 0.001). ``--test-initial-q 1`` gives both test arms the optimistic
start too, a stronger baseline. The summary says how many maps each arm solved.

Measured with the default settings (paper exploration, 3 seeds x 5 fresh 8x8
maps): mean return over the first 50 episodes 0.324 with the prior against
0.001 with the uniform prior, 14 of 15 maps solved against 1. ``--quick`` is
the first of those seeds (0.392 against 0.004, 5 of 5 maps against 1); over
seeds 0 to 8 it solved 4 or 5 maps with the prior and at most 1 without, and
over 0 to 12 its mean return was 0.184 to 0.456 against at most 0.004.

    python examples/frozenlake_transfer.py --quick                 # one seed; starts a server
    python examples/frozenlake_transfer.py                         # three seeds
    python examples/frozenlake_transfer.py --server 127.0.0.1:50051 --seeds 5
    python examples/frozenlake_transfer.py --train-initial-q 0
    python examples/frozenlake_transfer.py --test-initial-q 1
    python examples/frozenlake_transfer.py --commit-rule decided   # or visited, visits:5
    python examples/frozenlake_transfer.py --exploration wary  # or paper, trust, pooled, guarded, lapse, watchful, fade, shaped, wary+shaped, wary+backed+shaped, boltzmann

Needs gymnasium (pip install -e 'clients/python[example]').
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
from collections.abc import Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.toy_text.frozen_lake import generate_random_map

from action_priors import (
    Client,
    CommitRule,
    ExplorationStrategy,
    Exponential,
    KeyKind,
    LearnerSettings,
    TieBreak,
)

import _server

ACTIONS = ("left", "down", "right", "up")  # FrozenLake's action order
MOVES = ((0, -1), (1, 0), (0, 1), (-1, 0))
FEATURES = ("left", "down", "right", "up", "rows_over_columns")
TILES = {"S": 1, "F": 1, "H": 2, "G": 3}  # 0 is off the map


def observe(desc: Sequence[str], state: int) -> tuple[int, ...]:
    """The observation key of a state: its four neighbours' tiles and a flag."""
    size = len(desc)
    row, column = divmod(state, size)
    neighbours = [
        TILES[desc[row + dr][column + dc]]
        if 0 <= row + dr < size and 0 <= column + dc < size
        else 0
        for dr, dc in MOVES
    ]
    return (*neighbours, int(size - 1 - row > size - 1 - column))


@dataclass(frozen=True)
class Outcome:
    """How a test map went: its episode returns and the first success (1-based)."""

    returns: list[float]

    @property
    def mean_return(self) -> float:
        return statistics.fmean(self.returns)

    @property
    def first_success(self) -> int | None:
        return next((i + 1 for i, r in enumerate(self.returns) if r > 0), None)


def observations(desc: Sequence[str]) -> np.ndarray:
    """Every state's observation key, one row per state: a lookup for a vector of states."""
    return np.array([observe(desc, state) for state in range(len(desc) ** 2)], dtype=np.int64)


def learn(
    client: Client,
    domain: str,
    desc: list[str],
    episodes: int,
    settings: LearnerSettings,
    seed: int,
    commit_rule: CommitRule | None,
    environments: int = 1,
) -> Outcome:
    """Learns one map for ``episodes`` episodes; commits over ``commit_rule`` unless None.

    With ``environments`` above 1 the map is stepped as a Gymnasium vector
    environment; its time limit (200 steps) ends episodes as truncated.
    """
    table = observations(desc)

    def make() -> Any:
        return gym.make("FrozenLake-v1", desc=desc, is_slippery=False)

    env = make() if environments == 1 else gym.vector.SyncVectorEnv([make] * environments)
    session = client.learn(
        env,
        domain,
        lambda states: states,
        episodes,
        observation_fn=lambda states: table[states],
        settings=settings,
        seed=seed,
        commit=commit_rule is not None,
        commit_rule=commit_rule,
    )
    env.close()
    return Outcome(session.episode_returns[:episodes])


def commit_rule(text: str) -> CommitRule:
    """``visited`` (every state acted in), ``decided`` (Q not all tied) or ``visits:K``."""
    if text == "visited":
        return CommitRule()
    if text == "decided":
        return CommitRule(decided=True)
    if text.startswith("visits:"):
        return CommitRule(min_visits=int(text.removeprefix("visits:")))
    raise argparse.ArgumentTypeError(f"unknown commit rule {text!r}")


def create_domain(client: Client, name: str) -> str:
    """Creates an observation-keyed FrozenLake domain holding no policies yet."""
    client.create_domain(name, ACTIONS, key_kind=KeyKind.OBSERVATION, feature_names=FEATURES)
    return name


def compare(
    client: Client, args: argparse.Namespace, seed: int
) -> tuple[list[Outcome], list[Outcome], list[Outcome]]:
    """Trains a prior on ``train_tasks`` maps, then learns each test map with and without it.

    Returns the training maps' outcomes, then the test maps' with and without the prior.
    """
    settings = LearnerSettings(
        epsilon=Exponential(start=0.5, decay=0.97, floor=0.05),
        learning_rate=0.5,
        gamma=0.95,
        tie_break=TieBreak.PRIOR,
        exploration=args.exploration,
        initial_q=args.test_initial_q,
    )
    prior = create_domain(client, f"frozenlake-prior-{seed}{args.suffix}")
    uniform = create_domain(client, f"frozenlake-uniform-{seed}{args.suffix}")
    # A training map that is never solved commits a policy with every action
    # tied (all Q values equal), which adds nothing but uniform counts.
    training_settings = dataclasses.replace(settings, initial_q=args.train_initial_q)
    base = 1_000 * seed
    training = []
    for task in range(args.train_tasks):
        desc = generate_random_map(args.size, args.frozen, seed=base + task)
        training.append(
            learn(
                client,
                prior,
                desc,
                args.train_episodes,
                training_settings,
                base + task,
                args.commit_rule,
                args.environments,
            )
        )
    with_prior, without = [], []
    for task in range(args.test_tasks):
        desc = generate_random_map(args.size, args.frozen, seed=base + 500 + task)
        session_seed = base + 500 + task
        with_prior.append(learn(client, prior, desc, args.episodes, settings, session_seed, None))
        without.append(learn(client, uniform, desc, args.episodes, settings, session_seed, None))
    return training, with_prior, without


def summarise(label: str, outcomes: list[Outcome], episodes: int) -> str:
    means = [o.mean_return for o in outcomes]
    # A map never solved counts as solved one episode after the last.
    firsts = [o.first_success or episodes + 1 for o in outcomes]
    solved = sum(o.first_success is not None for o in outcomes)
    spread = statistics.stdev(means) if len(means) > 1 else 0.0
    return (
        f"{label:>14}: mean return over the first {episodes} episodes "
        f"{statistics.fmean(means):.3f} (sd {spread:.3f} over maps), "
        f"episodes to first success {statistics.fmean(firsts):.1f} "
        f"(median {statistics.median(firsts):g}; {episodes + 1} if never), "
        f"solved {solved}/{len(outcomes)} maps"
    )


def verdict(with_prior: list[Outcome], without: list[Outcome], episodes: int) -> str:
    """One line: both arms' mean return, the maps each solved, and map by map who led."""
    prior = statistics.fmean(o.mean_return for o in with_prior)
    uniform = statistics.fmean(o.mean_return for o in without)
    gaps = [p.mean_return - u.mean_return for p, u in zip(with_prior, without)]
    solved = [sum(o.first_success is not None for o in arm) for arm in (with_prior, without)]
    behind = sum(g < 0 for g in gaps)
    # How far behind matters as much as how often: a prior that misleads costs most there.
    deficit = f" by at most {-min(gaps):.3f}" if behind else ""
    return (
        f"prior {prior:.3f} vs uniform {uniform:.3f} over the first {episodes} episodes: "
        f"{solved[0]}/{len(with_prior)} maps solved vs {solved[1]}, the prior ahead on "
        f"{sum(g > 0 for g in gaps)} and behind on {behind}{deficit} "
        f"({'a gain' if prior > uniform else 'no gain'} from the prior)"
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Learns random FrozenLake maps, commits their policies as a prior, then "
        "learns fresh maps with that prior and without it (a uniform prior) and compares "
        "their first episodes. The last line is the verdict.",
        epilog="Needs gymnasium: pip install -e 'clients/python[example]'. Without --server "
        "it starts a server binary of its own over a temporary store.",
    )
    parser.add_argument(
        "--train-tasks",
        type=int,
        default=8,
        help="maps the prior learns from (default %(default)s)",
    )
    parser.add_argument(
        "--train-episodes",
        type=int,
        default=300,
        help="episodes per training map (default %(default)s)",
    )
    parser.add_argument(
        "--test-tasks", type=int, default=5, help="fresh maps per seed (default %(default)s)"
    )
    parser.add_argument(
        "--episodes", type=int, default=50, help="episodes per test map (default %(default)s)"
    )
    # --quick is --seeds 1 by another name; both at once would leave one unheeded.
    repetitions = parser.add_mutually_exclusive_group()
    repetitions.add_argument(
        "--seeds", type=int, default=3, help="independent repetitions (default %(default)s)"
    )
    parser.add_argument(
        "--first-seed",
        type=int,
        default=0,
        help="the first repetition's seed (default %(default)s)",
    )
    parser.add_argument("--size", type=int, default=8, help="map side (default %(default)s)")
    parser.add_argument(
        "--frozen",
        type=float,
        default=0.8,
        help="probability of a frozen tile (default %(default)s)",
    )
    parser.add_argument(
        "--train-initial-q",
        type=float,
        default=1.0,
        help="initial Q of the training sessions (default %(default)s: optimistic, so they solve "
        "their maps)",
    )
    parser.add_argument(
        "--test-initial-q",
        type=float,
        default=0.0,
        help="initial Q of both arms on the test maps (default %(default)s)",
    )
    parser.add_argument(
        "--environments",
        type=int,
        default=8,
        help="copies of a training map stepped at once (default %(default)s)",
    )
    parser.add_argument(
        "--commit-rule",
        type=commit_rule,
        default=CommitRule(),
        help="which states a training map commits: visited (default), decided, visits:K",
    )
    parser.add_argument(
        "--exploration",
        type=lambda name: ExplorationStrategy[name.upper().replace("+", "_")],
        default=ExplorationStrategy.PAPER,
        help="paper (epsilon-QSAP, default), or beyond the paper trust, pooled, guarded, lapse, "
        "watchful, fade, wary, shaped, wary+shaped, wary+backed+shaped or boltzmann",
    )
    repetitions.add_argument(
        "--quick",
        action="store_true",
        help="one seed instead of three (about a third of the time); the same as --seeds 1",
    )
    _server.add_options(parser)
    args = parser.parse_args(argv)
    if args.quick:
        args.seeds = 1
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    args.suffix = _server.domain_suffix(args)
    print(
        f"{args.seeds} seed{'s' if args.seeds != 1 else ''} x {args.test_tasks} fresh "
        f"{args.size}x{args.size} maps, each learnt for {args.episodes} episodes with the prior "
        f"and without; the prior from "
        f"{args.train_tasks} maps x {args.train_episodes} episodes per seed",
        flush=True,
    )

    with ExitStack() as stack:
        client = stack.enter_context(
            Client(_server.address(args, stack, args.suffix), timeout=None)
        )
        training, with_prior, without = [], [], []
        for seed in seeds:
            training_outcomes, prior_outcomes, uniform_outcomes = compare(client, args, seed)
            training += training_outcomes
            with_prior += prior_outcomes
            without += uniform_outcomes
            prior_mean = statistics.fmean(o.mean_return for o in prior_outcomes)
            uniform_mean = statistics.fmean(o.mean_return for o in uniform_outcomes)
            print(
                f"seed {seed}: mean return {prior_mean:.3f} with the prior, {uniform_mean:.3f} without",
                flush=True,
            )

    trained = sum(o.first_success is not None for o in training)
    print(
        f"training maps solved at least once: {trained}/{len(training)}; "
        f"mean training return {statistics.fmean(o.mean_return for o in training):.3f}"
    )
    print(summarise("with the prior", with_prior, args.episodes))
    print(summarise("uniform prior", without, args.episodes))
    print(verdict(with_prior, without, args.episodes))
    return 0


if __name__ == "__main__":
    sys.exit(main())
