"""Vector sessions, truncation, the Gymnasium adapter and the life of a closed session."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from action_priors import (
    AlreadyExists,
    Client,
    CommitRule,
    Constant,
    LearnerSettings,
    SessionClosedError,
)

from conftest import LENGTH, SETTINGS


class Corridors:
    """N corridors stepped at once, as a vector environment resetting on the next step."""

    def __init__(self, n: int, limit: int) -> None:
        self.limit = limit
        self.position = np.zeros(n, dtype=np.int64)
        self.elapsed = np.zeros(n, dtype=np.int64)
        self.ended = np.zeros(n, dtype=bool)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        moved = np.where(actions == 1, self.position + 1, np.maximum(self.position - 1, 0))
        self.position = np.where(self.ended, 0, moved)
        self.elapsed = np.where(self.ended, 0, self.elapsed + 1)
        terminated = (self.position == LENGTH) & ~self.ended
        truncated = (self.elapsed >= self.limit) & ~terminated & ~self.ended
        rewards = np.where(terminated, 1.0, 0.0)
        self.ended = terminated | truncated
        return self.position.copy(), rewards, terminated, truncated

    def reset(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """What the first step reports: the start states, no reward, no episode ended."""
        n = len(self.position)
        return self.position.copy(), np.zeros(n), np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)


def test_a_vector_session_learns_sixteen_corridors_at_once_and_commits(
    client: Client, corridor: str
) -> None:
    n = 16
    envs = Corridors(n, limit=50)
    states, rewards, terminated, truncated = envs.reset()
    with client.vector_session(corridor, n, settings=SETTINGS, seed=3, commit=True) as session:
        for _ in range(100):
            actions = session.step(states, rewards, terminated, truncated)
            assert actions.shape == (n,) and actions.dtype == np.int64
            assert ((actions == -1) == (terminated | truncated)).all()
            states, rewards, terminated, truncated = envs.step(actions)
    assert len(session.episodes) > n
    assert {e.environment for e in session.episodes} == set(range(n))
    assert session.episode_steps == [e.steps for e in session.episodes]
    assert np.mean(session.episode_returns[-n:]) == 1.0
    assert session.summary is not None and session.summary.steps == 100 * n
    priors = client.get_priors(corridor, [(p,) for p in range(LENGTH)])
    assert (priors.counts[:, 1] > priors.counts[:, 0]).all(), priors.counts


def test_a_time_limit_ends_episodes_as_truncated_and_pmfs_come_when_asked(
    client: Client, corridor: str
) -> None:
    n = 4
    envs = Corridors(n, limit=2)
    states, rewards, terminated, truncated = envs.reset()
    left_only = np.tile([True, False], (n, 1))
    with client.vector_session(corridor, n, settings=SETTINGS, seed=1) as session:
        for _ in range(9):
            actions = session.step(
                states, rewards, terminated, truncated, masks=left_only, with_pmfs=True
            )
            assert session.pmfs is not None and session.pmfs.shape == (n, 2)
            playing = actions >= 0
            np.testing.assert_array_equal(session.pmfs[playing], np.tile([1.0, 0.0], (playing.sum(), 1)))
            states, rewards, terminated, truncated = envs.step(actions)
    # Walking left never reaches the goal: every episode hits the limit.
    assert len(session.episodes) == 3 * n
    assert all(e.truncated and e.steps == 2 and e.total_reward == 0.0 for e in session.episodes)


def test_a_single_session_reports_truncation_and_step_counts(client: Client, corridor: str) -> None:
    with client.session(corridor, settings=SETTINGS, seed=2) as session:
        for limit in (1, 3):
            position, reward = 0, 0.0
            for _ in range(limit):
                action = session.act(position, reward)
                assert action is not None
                position = max(0, position - 1) if action == 0 else position + 1
            assert session.act(position, reward, truncated=True) is None
    assert session.episode_steps == [1, 3]
    assert [e.truncated for e in session.episodes] == [True, True]


def test_acting_after_close_raises_session_closed(client: Client, corridor: str) -> None:
    with client.session(corridor, seed=1) as session:
        session.act(0)
    with pytest.raises(SessionClosedError, match="closed"):
        session.act(0)
    with client.vector_session(corridor, 2, seed=1) as vector:
        vector.step([0, 1], [0.0, 0.0])
    with pytest.raises(SessionClosedError, match="closed"):
        vector.step([0, 1], [0.0, 0.0])


def test_a_refused_commit_keeps_the_policy_to_commit_under_another_id(
    client: Client, corridor: str
) -> None:
    client.submit_policy(corridor, "taken", best_actions={(9,): [0]})
    with pytest.raises(AlreadyExists):
        with client.session(corridor, settings=SETTINGS, seed=4, commit=True,
                            policy_id="taken") as session:
            for position in (0, 1, 1):
                session.act(position)
    summary = session.summary
    assert summary is not None and summary.commit is None and "other content" in summary.commit_refused
    assert session.policy is not None and set(session.policy) == {(0,), (1,)}
    result = session.commit("mine")
    assert result.entries_applied == 2 and not result.duplicate
    assert {p.policy_id for p in client.list_policies(corridor)} == {"taken", "mine"}


def test_a_commit_rule_leaves_out_states_visited_too_rarely(client: Client, corridor: str) -> None:
    rule = CommitRule(min_visits=2)
    with client.session(corridor, seed=4, commit=True, commit_rule=rule) as session:
        for position in (0, 0, 1):
            session.act(position)
    assert session.summary is not None and session.summary.commit is not None
    assert session.summary.commit.entries_applied == 1
    assert session.policy is not None and set(session.policy) == {(0,)}


def lake_domain(client: Client) -> str:
    client.create_domain("lake", ["left", "down", "right", "up"])
    return "lake"


def lake() -> gym.Env:
    return gym.make("FrozenLake-v1", map_name="4x4", is_slippery=False, max_episode_steps=20)


def test_learn_runs_a_gymnasium_env_and_a_vector_env_end_to_end(
    client: Client, capsys: pytest.CaptureFixture[str]
) -> None:
    domain = lake_domain(client)
    settings = LearnerSettings(epsilon=Constant(0.3), learning_rate=Constant(0.5), initial_q=1.0)
    single = client.learn(lake(), domain, int, episodes=60, settings=settings, seed=1,
                          progress=True)
    assert len(single.episodes) == 60
    assert "60/60 episodes" in capsys.readouterr().err
    envs = gym.vector.SyncVectorEnv([lake for _ in range(8)])
    vector = client.learn(envs, domain, lambda obs: obs, episodes=200, settings=settings, seed=1,
                          commit=True)
    envs.close()
    assert len(vector.episodes) >= 200
    assert any(e.truncated for e in vector.episodes)
    assert max(vector.episode_returns) == 1.0
    assert vector.summary is not None and vector.summary.commit is not None


def test_the_explorer_draws_locally_what_explore_draws_and_refreshes_when_the_domain_moves(
    client: Client,
) -> None:
    client.create_domain("grid", ["up", "down", "left", "right"])
    client.submit_policy("grid", "p", best_actions={(0, 0): [1], (0, 1): [1, 3], (5, 5): [2]},
                         weight=3.0)
    explorer = client.explorer("grid")
    assert explorer.version == client.get_domain("grid").version
    keys = np.array([[0, 0], [0, 1], [9, 9]])
    q = np.array([[0.0, 1.0, 1.0, 0.0], [0.5, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    pmf = explorer.pmf(keys, 0.3, q)
    for row, key in enumerate(keys):
        served = client.explore("grid", tuple(key), 0.3, q[row]).pmf
        np.testing.assert_allclose(pmf[row], served, rtol=1e-12)
    np.testing.assert_allclose(explorer.pmf([(5, 5)], 1.0),
                               [client.explore("grid", (5, 5), 1.0).pmf])

    # Draws: each action's count within 5 standard deviations of its binomial
    # mean (each side fails with probability below 3e-7), for the mean and
    # for Dirichlet draws of theta, whose marginal is the same.
    n = 20_000
    rng = np.random.default_rng(7)
    for dirichlet_sample in (False, True):
        actions, _ = explorer.explore(np.tile(keys[1], (n, 1)), 0.3, np.tile(q[1], (n, 1)),
                                      dirichlet_sample=dirichlet_sample, rng=rng)
        counts = np.bincount(actions, minlength=4)
        expected = n * pmf[1]
        assert (np.abs(counts - expected) <= 5 * np.sqrt(expected * (1 - pmf[1]))).all(), counts

    assert not explorer.refresh()
    client.submit_policy("grid", "q", best_actions={(9, 9): [0]})
    assert explorer.refresh() and explorer.version == client.get_domain("grid").version
    np.testing.assert_allclose(explorer.counts([[9, 9]]), [[2.0, 1.0, 1.0, 1.0]])
