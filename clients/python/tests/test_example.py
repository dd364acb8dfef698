"""The examples' quick modes show the effect each exists for, in their verdict line;
the examples find a server binary as a user has one.

The bounds come from the quick modes run over several seeds (the comment by
each says which); each holds on every seed measured, with some room, so a
change that loses the effect fails here while the fixed seed's run passes.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest
from conftest import REPO_ROOT, module_from_file

EXAMPLES = REPO_ROOT / "examples"


def run_example(name: str, server: str, *options: str) -> list[str]:
    """Runs ``examples/<name>`` against ``server``; returns its output's lines."""
    result = subprocess.run(
        [sys.executable, str(EXAMPLES / name), "--server", server, *options],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    return result.stdout.splitlines()


def test_the_frozenlake_quick_mode_shows_the_prior_solving_fresh_maps_the_uniform_prior_does_not(
    server: str,
) -> None:
    lines = run_example("frozenlake_transfer.py", server, "--quick")

    verdict = re.fullmatch(
        r"prior (\S+) vs uniform (\S+) over the first 50 episodes: (\d)/5 maps solved vs (\d), "
        r"the prior ahead on (\d) and behind on (\d) \(a gain from the prior\)",
        lines[-1],
    )
    assert verdict, lines[-1]
    prior, uniform, solved, uniform_solved, ahead, behind = map(float, verdict.groups())
    # Over seeds 0-8: prior 0.184 to 0.456, uniform at most 0.004; solved 4 or 5 against
    # at most 1; ahead on at least 4 maps, behind on none.
    assert prior >= 0.15 and uniform <= 0.01
    assert solved >= 4 and uniform_solved <= 1
    assert ahead >= 4 and behind == 0
    assert len(lines) <= 10


def test_the_frozenlake_example_takes_a_strategy_beyond_the_paper_by_its_name(server: str) -> None:
    lines = run_example(
        "frozenlake_transfer.py",
        server,
        "--exploration",
        "wary+backed+shaped",
        "--size",
        "4",
        "--train-tasks",
        "2",
        "--train-episodes",
        "30",
        "--test-tasks",
        "2",
        "--episodes",
        "10",
        "--seeds",
        "1",
    )

    assert lines[-1].startswith("prior ") and "over the first 10 episodes: " in lines[-1]


def test_the_taxi_quick_mode_shows_reporting_truncation_learns_faster_than_calling_it_terminal(
    server: str,
) -> None:
    lines = run_example("taxi_time_limit.py", server, "--quick")

    truncated, as_terminal, verdict_line = lines[-3:]
    assert re.match(r"seed 1, told truncated: [1-9]\d*/2000 episodes reported truncated", truncated)
    assert as_terminal.startswith("seed 1,  told terminal: 0/2000 episodes reported truncated")
    verdict = re.fullmatch(
        r"greedy policy delivers from (\d+)/300 starts told truncated vs (\d+)/300 told terminal "
        r"\(mean over seeds\), ahead on 1 of 1 seeds; deliveries in the last 400 episodes "
        r"(\d+) vs (\d+)",
        verdict_line,
    )
    assert verdict, verdict_line
    starts, mistaken_starts, last, mistaken_last = map(int, verdict.groups())
    # Over seeds 1-15: starts 203 to 267 against 79 to 220, ahead by 23 or more; over
    # seeds 1-10 the last 400 episodes 185 to 237 deliveries, ahead by 23 or more.
    assert starts >= 180 and starts - mistaken_starts >= 20
    assert last - mistaken_last >= 15


def load_server_module() -> ModuleType:
    """examples/_server.py, the examples' way to their server, imported as a module."""
    return module_from_file("examples_server", EXAMPLES / "_server.py")


def executable(path: Path) -> Path:
    """An empty shell script at ``path``, marked executable: a stand-in binary."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("#!/bin/sh\n")
    path.chmod(0o755)
    return path


def test_the_examples_take_the_binary_named_then_the_checkouts_build_then_the_one_on_path(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    servers = load_server_module()
    named, from_env = executable(tmp_path / "named"), executable(tmp_path / "env")
    build, on_path = executable(tmp_path / "build"), executable(tmp_path / "bin" / "action-priors")
    monkeypatch.setattr(servers, "REPO_BUILD", build)
    monkeypatch.setenv("PATH", str(on_path.parent))
    monkeypatch.setenv("ACTION_PRIORS_BIN", str(from_env))

    assert servers.find_binary(named) == named
    assert servers.find_binary(None) == from_env
    monkeypatch.delenv("ACTION_PRIORS_BIN")
    assert servers.find_binary(None) == build
    build.unlink()
    assert servers.find_binary(None) == on_path


def test_an_example_without_a_binary_says_how_to_build_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    servers = load_server_module()
    monkeypatch.setattr(servers, "REPO_BUILD", tmp_path / "absent")
    monkeypatch.setenv("PATH", str(tmp_path))
    monkeypatch.delenv("ACTION_PRIORS_BIN", raising=False)

    with pytest.raises(SystemExit, match=r"cargo build --release.*cargo install --path \."):
        servers.find_binary(None)
    with pytest.raises(SystemExit, match="no server binary at"):
        servers.find_binary(tmp_path / "absent")
