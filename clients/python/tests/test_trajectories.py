"""submit_trajectory against the real server: counts per step, normalisation, idempotency."""

from __future__ import annotations

import numpy as np
import pytest

from action_priors import AlreadyExists, Client, InvalidArgument, TrajectoryNormalisation

ACTIONS = ("up", "down", "left", "right")


@pytest.fixture
def grid(client: Client) -> str:
    client.create_domain("grid", ACTIONS)
    return "grid"


def counts(client: Client, domain: str, key: tuple[int, ...]) -> list[float]:
    return client.get_priors(domain, [key]).counts[0].tolist()


def test_each_step_counts_its_action_and_a_retry_is_a_duplicate(client: Client, grid: str) -> None:
    first = client.submit_trajectory(grid, "t", [(0,), (0,), (1,)], [1, 1, 3], weight=2.0)
    retry = client.submit_trajectory(grid, "t", [(0,), (0,), (1,)], [1, 1, 3], weight=2.0)

    assert (first.entries_applied, first.duplicate) == (3, False)
    assert retry == type(first)(first.domain_version, 3, True)
    assert counts(client, grid, (0,)) == [1.0, 5.0, 1.0, 1.0]
    assert counts(client, grid, (1,)) == [1.0, 1.0, 1.0, 3.0]


def test_numpy_keys_and_actions_spread_the_weight_over_the_steps(client: Client, grid: str) -> None:
    keys = np.array([[0, 1], [0, 1], [2, 2], [0, 1]], dtype=np.int64)
    actions = np.array([0, 0, 2, 3], dtype=np.int32)
    client.submit_trajectory(
        grid, "t", keys, actions, weight=2.0, normalisation=TrajectoryNormalisation.SPREAD
    )

    assert counts(client, grid, (0, 1)) == [2.0, 1.0, 1.0, 1.5]
    assert counts(client, grid, (2, 2)) == [1.0, 1.0, 1.5, 1.0]
    [info] = client.list_policies(grid)
    assert (info.policy_id, info.weight, info.entry_count) == ("t", 0.5, 4)
    client.retract_policy(grid, "t")
    assert counts(client, grid, (0, 1)) == [1.0, 1.0, 1.0, 1.0]


def test_other_content_under_a_taken_id_and_bad_steps_are_refused(client: Client, grid: str) -> None:
    client.submit_policy(grid, "p", best_actions={(0,): [1]})
    with pytest.raises(AlreadyExists):
        client.submit_trajectory(grid, "p", [(0,)], [1])
    with pytest.raises(InvalidArgument, match=r"steps\[1\]\.action"):
        client.submit_trajectory(grid, "t", [0, 1], np.array([0, 4]))
    with pytest.raises(ValueError, match="2 keys but 1 actions"):
        client.submit_trajectory(grid, "t", [0, 1], [0])
    assert [p.policy_id for p in client.list_policies(grid)] == ["p"]
