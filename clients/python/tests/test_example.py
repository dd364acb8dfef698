"""The FrozenLake transfer example runs end to end (its --quick version)."""

from __future__ import annotations

import subprocess
import sys

from conftest import REPO_ROOT

EXAMPLE = REPO_ROOT / "examples" / "frozenlake_transfer.py"


def run_example(server: str, *options: str) -> subprocess.CompletedProcess[str]:
    """Runs the FrozenLake example's --quick version against ``server``."""
    return subprocess.run(
        [sys.executable, str(EXAMPLE), "--quick", "--server", server, *options],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def test_the_frozenlake_example_compares_learning_with_and_without_the_prior(server: str) -> None:
    result = run_example(server)

    assert result.returncode == 0, result.stderr
    assert "with the prior: mean return over the first 20 episodes" in result.stdout
    assert "uniform prior: mean return over the first 20 episodes" in result.stdout
    assert "training maps solved at least once:" in result.stdout
    assert "difference in mean return:" in result.stdout


def test_the_frozenlake_example_learns_with_guarded_exploration_and_compares_map_by_map(
    server: str,
) -> None:
    result = run_example(server, "--exploration", "guarded")

    assert result.returncode == 0, result.stderr
    assert "per map: the prior ahead on" in result.stdout
    assert "largest deficit" in result.stdout


def test_the_taxi_example_reports_truncated_episodes(server: str) -> None:
    result = subprocess.run(
        [sys.executable, str(REPO_ROOT / "examples" / "taxi_time_limit.py"), "--quick",
         "--server", server],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )

    assert result.returncode == 0, result.stderr
    truncated, as_terminal = result.stdout.splitlines()
    assert "episodes reported truncated" in truncated and not truncated.strip().startswith("0/")
    assert as_terminal.strip().startswith("truncation as terminal: 0/120 episodes reported")
