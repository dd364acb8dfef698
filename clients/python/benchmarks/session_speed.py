"""Environment steps per second of Python sessions on loopback, lock-step.

One environment per message (``Session.act``) next to 64 per message
(``VectorSession.step``), against one server started here, in the same run::

    cargo build --release
    python clients/python/benchmarks/session_speed.py            # or --server HOST:PORT

Each reply is awaited before the next request; the environment is a trivial
numpy stand-in (64 walkers over 1,000 states, episodes of 50 steps), so what
is measured is the client and the service.
"""

from __future__ import annotations

import argparse
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from action_priors import Client
from action_priors.local import local_server

STATES = 1000
EPISODE = 50
DEFAULT_BINARY = Path(__file__).resolve().parents[3] / "target" / "release" / "action-priors"


def single(client: Client, seconds: float) -> float:
    """Steps/s of one environment, one step per message."""
    with client.session("bench", seed=1) as session:
        steps, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            for _ in range(100):
                session.act(steps % STATES, -1.0, steps % EPISODE == EPISODE - 1)
                steps += 1
        return steps / (time.perf_counter() - start)


def vector(client: Client, seconds: float, n: int) -> float:
    """Environment steps/s of ``n`` environments, one message per lock-step."""
    offsets = np.arange(n, dtype=np.int64) * 7
    rewards = np.full(n, -1.0)
    with client.vector_session("bench", n, seed=1) as session:
        batches, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            for _ in range(20):
                clock = batches + offsets
                session.step(clock % STATES, rewards, clock % EPISODE == EPISODE - 1)
                batches += 1
        return batches * n / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--server", help="an existing server (default: start the release binary)")
    parser.add_argument("--binary", type=Path, default=DEFAULT_BINARY)
    parser.add_argument("--seconds", type=float, default=5.0, help="per measurement")
    parser.add_argument("--environments", type=int, default=64)
    args = parser.parse_args()
    with ExitStack() as stack:
        address = args.server or stack.enter_context(local_server(args.binary))
        client = stack.enter_context(Client(address))
        client.create_domain("bench", [f"a{a}" for a in range(6)])
        one = single(client, args.seconds)
        many = vector(client, args.seconds, args.environments)
    print(f"1 environment per message:  {one:12,.0f} environment steps/s")
    print(f"{args.environments} environments per message: {many:12,.0f} environment steps/s")
    print(f"ratio: {many / one:.1f}")


if __name__ == "__main__":
    main()
