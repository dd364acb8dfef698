"""Client-stepped learning sessions against the real server."""

from __future__ import annotations

import numpy as np
import pytest

from action_priors import Client, Constant, InvalidArgument, LearnerSettings, NotFound
from conftest import requires_sessions

pytestmark = requires_sessions

LENGTH = 4
SETTINGS = LearnerSettings(epsilon=Constant(0.2), learning_rate=Constant(0.5), gamma=0.9)


@pytest.fixture
def corridor(client: Client) -> str:
    """Two actions, left and right, over states 0..LENGTH; the goal is at LENGTH."""
    client.create_domain("corridor", ["left", "right"])
    return "corridor"


def walk(session, episodes: int, mask=None) -> list[int]:  # type: ignore[no-untyped-def]
    """Runs ``episodes`` episodes of the corridor (reward 1 at the goal); returns the actions."""
    taken = []
    for _ in range(episodes):
        position, reward, terminal = 0, 0.0, False
        for _ in range(50):
            action = session.act((position,), reward, terminal, mask=mask)
            if action is None:
                break
            taken.append(action)
            position = max(0, position - 1) if action == 0 else position + 1
            reward, terminal = (1.0, True) if position == LENGTH else (0.0, False)
        else:
            session.act((position,), reward, True)
    return taken


def test_a_session_learns_the_corridor_and_commits_its_greedy_policy(
    client: Client, corridor: str
) -> None:
    with client.session(corridor, settings=SETTINGS, seed=7, commit=True, label="c") as session:
        walk(session, 40)
        assert session.pmf is None
        assert session.actions == ("left", "right")

    assert len(session.episode_returns) == 40
    assert session.episode_returns[-1] == 1.0
    summary = session.summary
    assert summary is not None and summary.episodes == 40 and summary.states == LENGTH + 1
    assert summary.commit is not None and not summary.commit.duplicate
    assert client.get_domain(corridor).policy_count == 1
    priors = client.get_priors(corridor, [(p,) for p in range(LENGTH)])
    assert (priors.counts[:, 1] > priors.counts[:, 0]).all(), priors.counts


def test_the_pmf_mixes_greedy_and_prior_and_respects_the_mask(
    client: Client, corridor: str
) -> None:
    with client.session(corridor, settings=SETTINGS, seed=1) as session:
        action = session.act((0,))
        assert session.pmf is not None
        np.testing.assert_allclose(session.pmf.sum(), 1.0)
        assert session.pmf[action] > 0
        assert set(walk(session, 3, mask=[False, True])) == {1}

    assert session.summary is not None and session.summary.commit is None
    assert client.get_domain(corridor).policy_count == 0


def test_the_same_seed_takes_the_same_actions(client: Client, corridor: str) -> None:
    runs = []
    for _ in range(2):
        with client.session(corridor, settings=SETTINGS, seed=3) as session:
            runs.append(walk(session, 5))
    assert runs[0] == runs[1]


def test_leaving_by_an_exception_commits_nothing(client: Client, corridor: str) -> None:
    with pytest.raises(KeyError), client.session(corridor, seed=1, commit=True) as session:
        walk(session, 3)
        raise KeyError("the environment broke")
    assert client.get_domain(corridor).policy_count == 0


def test_bad_steps_and_unknown_domains_raise_their_codes(client: Client, corridor: str) -> None:
    with pytest.raises(InvalidArgument) as raised:
        with client.session(corridor, seed=1) as session:
            session.act((0,), mask=[True, True, True])
    assert "allowed" in raised.value.message
    with pytest.raises(NotFound):
        client.session("absent", seed=1)
