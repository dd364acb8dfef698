"""Fixtures: the real server binary on a free loopback port over a temporary store."""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import pytest

from action_priors import Client, Constant, LearnerSettings
from action_priors.local import local_server

CLIENT_DIR = Path(__file__).resolve().parent.parent
REPO_ROOT = CLIENT_DIR.parent.parent


def module_from_file(name: str, path: Path) -> ModuleType:
    """The Python file ``path``, outside any package, imported as module ``name``."""
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def server_binary() -> Path:
    """$ACTION_PRIORS_BIN (relative to clients/python), or ../../target/release/action-priors."""
    binary = CLIENT_DIR / os.environ.get("ACTION_PRIORS_BIN", "../../target/release/action-priors")
    if not binary.is_file():
        raise FileNotFoundError(
            f"no server binary at {binary}: run `cargo build --release` or set ACTION_PRIORS_BIN"
        )
    return binary


@pytest.fixture
def server(tmp_path: Path) -> Iterator[str]:
    """The address of a fresh server over an empty store, stopped after the test."""
    with local_server(server_binary(), tmp_path / "data") as address:
        yield address


@pytest.fixture
def client(server: str) -> Iterator[Client]:
    with Client(server) as client:
        yield client


LENGTH = 4
"""The corridor's goal state."""
SETTINGS = LearnerSettings(epsilon=Constant(0.2), learning_rate=Constant(0.5), gamma=0.9)
"""Settings that learn the corridor within a few dozen episodes."""


@pytest.fixture
def corridor(client: Client) -> str:
    """Two actions, left and right, over states 0..LENGTH; the goal is at LENGTH."""
    client.create_domain("corridor", ["left", "right"])
    return "corridor"
