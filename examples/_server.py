"""The server an example talks to: the one given by --server, or one it starts itself."""

from __future__ import annotations

import argparse
import os
import secrets
import shutil
from contextlib import ExitStack
from pathlib import Path

from action_priors.local import local_server

REPO_BUILD = Path(__file__).resolve().parent.parent / "target" / "release" / "action-priors"


def add_options(parser: argparse.ArgumentParser) -> None:
    """Adds --server and --binary to an example's options."""
    parser.add_argument(
        "--server",
        metavar="HOST:PORT",
        help="a running server to use, its token in $ACTION_PRIORS_TOKEN (default: start one "
        "over a temporary store; $ACTION_PRIORS_SERVER is not read, so that a run writes into "
        "a server of yours only when asked)",
    )
    parser.add_argument(
        "--binary",
        type=Path,
        help="the server binary to start (default: $ACTION_PRIORS_BIN, else this "
        "checkout's target/release/action-priors, else action-priors on PATH)",
    )


def find_binary(given: Path | None) -> Path:
    """The binary to start: the one named (--binary, then $ACTION_PRIORS_BIN), else found.

    A name given is used as given, or fails. Otherwise this checkout's own
    release build comes before PATH, since it speaks the protocol of the
    client beside it and an installed copy may be older.
    """
    from_env = os.environ.get("ACTION_PRIORS_BIN")
    named = given or (Path(from_env) if from_env else None)
    if named is not None:
        if not named.is_file():
            raise SystemExit(f"no server binary at {named}")
        return named
    if REPO_BUILD.is_file():
        return REPO_BUILD
    on_path = shutil.which("action-priors")
    if on_path is not None:
        return Path(on_path)
    raise SystemExit(
        "no action-priors binary: build it with `cargo build --release` (or install it "
        "with `cargo install --path .`) at the repository's root, or pass --server HOST:PORT"
    )


def address(args: argparse.Namespace, stack: ExitStack, suffix: str) -> str:
    """The address of --server, or of a server started for the run (stopped with ``stack``)."""
    if args.server:
        print(f"server: {args.server}; this run's domains end in {suffix}", flush=True)
        return str(args.server)
    binary = find_binary(args.binary)
    started = stack.enter_context(local_server(binary))
    print(f"server: started {binary} on {started}", flush=True)
    return started


def domain_suffix(args: argparse.Namespace) -> str:
    """What the run's domain names end with: a fresh tag on a --server, so that runs there
    do not collide with earlier ones; nothing on a server of the run's own."""
    return f"-{secrets.token_hex(3)}" if args.server else ""
