"""Fixtures: the real server binary on a free loopback port over a temporary store."""

from __future__ import annotations

import os
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from action_priors import Client

HERE = Path(__file__).resolve().parent
DEFAULT_BIN = HERE.parent.parent.parent / "target" / "release" / "action-priors"


@dataclass(frozen=True)
class Server:
    """A running server: its address, ``host:port``."""

    address: str


def server_binary() -> Path:
    """$ACTION_PRIORS_BIN, or target/release/action-priors of this repository."""
    binary = Path(os.environ.get("ACTION_PRIORS_BIN", DEFAULT_BIN))
    if not binary.is_file():
        raise FileNotFoundError(
            f"no server binary at {binary}: run `cargo build --release` or set ACTION_PRIORS_BIN"
        )
    return binary


def start_server(data_dir: Path) -> tuple[subprocess.Popen[str], str]:
    """Starts ``serve`` on 127.0.0.1:0 and waits for its ``listening on ADDR`` line."""
    process = subprocess.Popen(
        [str(server_binary()), "serve", "--listen", "127.0.0.1:0", "--data-dir", str(data_dir)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    assert process.stdout is not None
    line = process.stdout.readline()
    if not line.startswith("listening on "):
        process.kill()
        raise RuntimeError(f"the server did not start (exit {process.wait()}): {line!r}")
    return process, line.removeprefix("listening on ").strip()


def stop_server(process: subprocess.Popen[str]) -> None:
    process.terminate()
    try:
        process.wait(timeout=10)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


@pytest.fixture
def server(tmp_path: Path) -> Iterator[Server]:
    """A fresh server over an empty store, stopped after the test."""
    process, address = start_server(tmp_path / "data")
    try:
        yield Server(address)
    finally:
        stop_server(process)


@pytest.fixture
def client(server: Server) -> Iterator[Client]:
    with Client(server.address) as client:
        yield client
