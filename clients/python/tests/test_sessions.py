"""Client-stepped learning sessions against the real server."""

from __future__ import annotations

import numpy as np
import pytest

from action_priors import (
    Client,
    Constant,
    ExplorationStrategy,
    FailedPrecondition,
    InvalidArgument,
    KeyKind,
    LearnerSettings,
    NotFound,
    Session,
)

from conftest import LENGTH, SETTINGS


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


def test_the_commit_carries_its_id_weight_and_label_and_a_replay_is_a_duplicate(
    client: Client, corridor: str
) -> None:
    summaries = []
    for _ in range(2):
        with client.session(
            corridor, settings=SETTINGS, seed=5, commit=True, policy_id="walker", weight=2.5,
            label="replayed",
        ) as session:
            walk(session, 10)
        summaries.append(session.summary)

    first, second = (s.commit for s in summaries if s is not None)
    assert first is not None and second is not None
    assert first.policy_id == second.policy_id == "walker"
    assert first.entries_applied > 0 and not first.duplicate
    assert second.duplicate and second.domain_version == first.domain_version
    (policy,) = client.list_policies(corridor)
    assert (policy.policy_id, policy.weight, policy.label) == ("walker", 2.5, "replayed")


def test_a_session_reports_its_identity_and_counts(client: Client, corridor: str) -> None:
    with client.session(corridor, settings=SETTINGS, seed=11) as session:
        assert isinstance(session, Session)
        assert session.session_id and session.seed == 11 and session.domain_version == 0
        taken = walk(session, 2)
    summary = session.summary
    assert summary is not None and summary.session_id == session.session_id
    assert summary.episodes == 2
    # Every action taken was a step, and so was each episode's terminal report.
    assert summary.steps == len(taken) + 2


def test_the_prior_guides_exploration_by_observation(client: Client) -> None:
    client.create_domain(
        "seen", ["left", "right"], key_kind=KeyKind.OBSERVATION, feature_names=["wall_left"]
    )
    client.submit_policy("seen", "go-right", best_actions={(1,): [1]}, weight=100.0)
    explore_only = LearnerSettings(epsilon=Constant(1.0))
    with pytest.raises(InvalidArgument) as raised:
        with client.session("seen", settings=explore_only, seed=2) as session:
            session.act((17, 4), observation=(1,))
            assert session.pmf is not None and session.pmf[1] > 0.95
            session.act((17, 5), observation=(1, 0))
    assert "observation" in raised.value.message


def test_a_guarded_session_stops_trusting_a_prior_its_q_values_contradict(
    client: Client,
) -> None:
    client.create_domain("misled", ["costly", "cheap", "other"])
    client.submit_policy("misled", "wrong", best_actions={(0,): [0]}, weight=50.0)

    def last_pmf(strategy: ExplorationStrategy) -> np.ndarray:
        settings = LearnerSettings(epsilon=Constant(1.0), exploration=strategy)
        with client.session("misled", settings=settings, seed=4) as session:
            reward = 0.0
            for _ in range(200):
                action = session.act((0,), reward)
                reward = -10.0 if action == 0 else -1.0
            assert session.pmf is not None
            return session.pmf

    assert last_pmf(ExplorationStrategy.PAPER)[0] == pytest.approx(51 / 53)
    # After 199 visits the prior keeps 20 / 219 of its weight.
    trust = 20 / 219
    expected = [trust * 51 / 53 + (1 - trust) / 3, *[trust / 53 + (1 - trust) / 3] * 2]
    assert last_pmf(ExplorationStrategy.GUARDED) == pytest.approx(expected)


def test_a_shaped_sessions_first_greedy_step_follows_the_prior(client: Client) -> None:
    client.create_domain("shaped", ["favoured", "left", "right"])
    client.submit_policy("shaped", "hint", best_actions={(0,): [0]}, weight=50.0)

    def first_pmf(strategy: ExplorationStrategy) -> np.ndarray:
        settings = LearnerSettings(epsilon=Constant(0.0), exploration=strategy)
        with client.session("shaped", settings=settings, seed=4) as session:
            session.act((0,), 0.0)
            assert session.pmf is not None
            return session.pmf

    # Q starts tied under the paper; shaped, the others start 3 ln(1/51) below.
    assert first_pmf(ExplorationStrategy.PAPER) == pytest.approx([1 / 3] * 3)
    assert first_pmf(ExplorationStrategy.SHAPED) == pytest.approx([1.0, 0.0, 0.0])
    assert first_pmf(ExplorationStrategy.WARY_SHAPED) == pytest.approx([1.0, 0.0, 0.0])
    assert first_pmf(ExplorationStrategy.WARY_BACKED_SHAPED) == pytest.approx([1.0, 0.0, 0.0])


def test_a_boltzmann_sessions_draw_turns_from_a_cost_it_learnt(client: Client) -> None:
    client.create_domain("boltzmann", ["favoured", "left", "right"])
    client.submit_policy("boltzmann", "hint", best_actions={(0,): [0]}, weight=50.0)
    settings = LearnerSettings(
        epsilon=Constant(1.0),
        learning_rate=Constant(0.5),
        gamma=0.0,
        exploration=ExplorationStrategy.BOLTZMANN,
    )
    with client.session("boltzmann", settings=settings, seed=4) as session:
        # Nothing learnt yet: the draw is theta, counts (51, 1, 1).
        taken = session.act((0,), 0.0)
        assert taken is not None
        assert session.pmf == pytest.approx([51 / 53, 1 / 53, 1 / 53])
        # With gamma 0, a cost of 30 moves Q(0, taken) half way from its
        # shaped start Q0 to -30, and its share falls by exp(-change / 3).
        session.act((0,), -30.0)
        q0 = 3.0 * np.log(np.array([51.0, 1.0, 1.0]) / 51.0)
        weights = np.array([51.0, 1.0, 1.0])
        weights[taken] *= np.exp(0.5 * (-30.0 - q0[taken]) / 3.0)
        assert session.pmf == pytest.approx(weights / weights.sum())


def test_committing_a_session_that_saw_nothing_is_refused(client: Client, corridor: str) -> None:
    with pytest.raises(FailedPrecondition):
        with client.session(corridor, seed=1, commit=True):
            pass
    assert client.get_domain(corridor).policy_count == 0


def test_bad_settings_are_refused_at_the_open(client: Client, corridor: str) -> None:
    with pytest.raises(InvalidArgument) as raised:
        client.session(corridor, settings=LearnerSettings(epsilon=Constant(1.5)))
    assert "epsilon" in raised.value.message
    with pytest.raises(InvalidArgument):
        client.session(corridor, commit=True, weight=-1.0)
