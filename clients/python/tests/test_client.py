"""Every Client method against the real server, and the errors it raises."""

from __future__ import annotations

import subprocess
from pathlib import Path

import grpc
import numpy as np
import pytest
from conftest import server_binary

from action_priors import (
    ActionPriorsError,
    AlreadyExists,
    Client,
    Domain,
    FailedPrecondition,
    FeatureAnalysis,
    InvalidArgument,
    KeyKind,
    NotFound,
    TrajectoryNormalisation,
    Unauthenticated,
    Unavailable,
)
from action_priors.local import local_server

ACTIONS = ("up", "down", "left", "right")


@pytest.fixture
def grid(client: Client) -> str:
    """A four-action state domain, pseudocount 1."""
    client.create_domain("grid", ACTIONS)
    return "grid"


def counts(client: Client, domain: str, key: tuple[int, ...]) -> list[float]:
    return [float(c) for c in client.get_priors(domain, [key]).counts[0]]


def test_a_created_domain_reads_back_with_its_definition(client: Client) -> None:
    created = client.create_domain(
        "obs",
        ACTIONS,
        key_kind=KeyKind.OBSERVATION,
        feature_names=("wall", "goal"),
        pseudocount=0.5,
        description="an observation domain",
    )

    assert created == Domain(
        name="obs",
        actions=ACTIONS,
        key_kind=KeyKind.OBSERVATION,
        feature_names=("wall", "goal"),
        pseudocount=0.5,
        key_scheme="custom",
        description="an observation domain",
        key_width=2,  # one value per feature
    )
    assert client.get_domain("obs") == created
    assert client.list_domains() == [created]


def test_creating_again_is_idempotent_but_a_new_definition_already_exists(
    client: Client, grid: str
) -> None:
    assert client.create_domain(grid, ACTIONS, description="new text").name == grid
    with pytest.raises(AlreadyExists) as raised:
        client.create_domain(grid, ACTIONS[:3])
    assert raised.value.code == grpc.StatusCode.ALREADY_EXISTS
    assert grid in raised.value.message


def test_a_deleted_domain_is_not_found(client: Client, grid: str) -> None:
    client.delete_domain(grid)
    with pytest.raises(NotFound) as raised:
        client.get_domain(grid)
    assert raised.value.code == grpc.StatusCode.NOT_FOUND
    assert client.list_domains() == []
    with pytest.raises(NotFound):
        client.delete_domain(grid)


def test_invalid_input_names_the_field(client: Client) -> None:
    with pytest.raises(InvalidArgument) as raised:
        client.create_domain("Not A Name", ACTIONS)
    assert raised.value.code == grpc.StatusCode.INVALID_ARGUMENT
    assert "name" in raised.value.message
    assert isinstance(raised.value, ActionPriorsError)


def test_a_key_width_declared_or_fixed_by_the_first_policy_refuses_other_widths(
    client: Client,
) -> None:
    declared = client.create_domain("declared", ACTIONS, key_width=2)
    assert declared.key_width == 2
    with pytest.raises(InvalidArgument) as raised:
        client.submit_policy("declared", "p", best_actions={(0,): [1]})
    assert raised.value.field == "entries[0].key"

    client.create_domain("open", ACTIONS)
    assert client.get_domain("open").key_width is None
    client.submit_policy("open", "p", best_actions={(0, 0): [1]})
    assert client.get_domain("open").key_width == 2
    with pytest.raises(InvalidArgument):
        client.get_priors("open", [(0,)])


def test_best_actions_count_their_weight(client: Client, grid: str) -> None:
    result = client.submit_policy(
        grid, "a", best_actions={(0, 0): [1], (0, 1): [1, 3]}, weight=2.0, label="task a"
    )

    assert (result.entries_applied, result.duplicate) == (2, False)
    assert counts(client, grid, (0, 0)) == [1.0, 3.0, 1.0, 1.0]
    assert counts(client, grid, (0, 1)) == [1.0, 3.0, 1.0, 3.0]
    assert client.get_domain(grid).version == result.domain_version
    [info] = client.list_policies(grid)
    assert (info.policy_id, info.weight, info.label, info.entry_count) == ("a", 2.0, "task a", 2)
    assert not info.retracted


def test_features_are_analysed_from_the_evidence_and_a_state_domain_is_refused(
    client: Client, grid: str
) -> None:
    sensors = client.create_domain(
        "sensors",
        ["left", "right"],
        key_kind=KeyKind.OBSERVATION,
        feature_names=["decisive", "noise"],
    )
    # The first feature decides the action; the second is noise.
    result = client.submit_policy(
        sensors.name, "a", best_actions={(0, 0): [0], (0, 1): [0], (1, 0): [1], (1, 1): [1]}
    )

    analysis = client.analyze_features(sensors.name)
    assert isinstance(analysis, FeatureAnalysis)
    assert analysis.domain_version == result.domain_version
    assert analysis.entropy == 0.0
    assert [f.name for f in analysis.features] == ["decisive", "noise"]
    assert analysis.features[0].delta == pytest.approx(np.log(2))
    assert analysis.features[1].delta == 0.0
    assert analysis.threshold == pytest.approx(np.log(2) / 2)
    assert analysis.kept == ("decisive",)
    assert client.analyze_features(sensors.name, threshold=0.0).kept == ("decisive", "noise")
    with pytest.raises(InvalidArgument) as raised:
        client.analyze_features(sensors.name, threshold=-1.0)
    assert "threshold" in raised.value.message
    with pytest.raises(FailedPrecondition):
        client.analyze_features(grid)


def test_q_values_from_a_mapping_or_an_array_count_their_ties(client: Client, grid: str) -> None:
    client.submit_policy(grid, "mapping", q_values={7: [0.0, 2.0, 2.0, 1.0]})
    q = np.array([[0.0, 2.0, 2.0, 1.0], [5.0, 0.0, 0.0, 4.95]])
    client.submit_policy(grid, "array", q_values=q, keys=[7, (8,)], tie_tolerance=0.1)

    assert counts(client, grid, (7,)) == [1.0, 3.0, 3.0, 1.0]
    assert counts(client, grid, (8,)) == [2.0, 1.0, 1.0, 2.0]


def test_a_retry_is_a_duplicate_and_other_content_under_the_id_already_exists(
    client: Client, grid: str
) -> None:
    first = client.submit_policy(grid, "p", best_actions={(0,): [2]})
    retry = client.submit_policy(grid, "p", best_actions={(0,): [2]})

    assert retry.duplicate and retry.domain_version == first.domain_version
    assert counts(client, grid, (0,)) == [1.0, 1.0, 2.0, 1.0]
    with pytest.raises(AlreadyExists):
        client.submit_policy(grid, "p", best_actions={(0,): [1]})


def test_a_policy_as_arrays_counts_as_its_mapping_and_a_retry_may_use_either(
    client: Client, grid: str
) -> None:
    keys = np.array([[3, 0], [3, 1]])
    best = np.array([[False, True, False, True], [True, False, False, False]])
    first = client.submit_policy_array(grid, "arrays", keys, best, weight=2.0)
    retry = client.submit_policy(
        grid, "arrays", best_actions={(3, 0): [1, 3], (3, 1): [0]}, weight=2.0
    )

    assert first.entries_applied == 2 and not first.duplicate
    assert retry.duplicate and retry.domain_version == first.domain_version
    assert counts(client, grid, (3, 0)) == [1.0, 3.0, 1.0, 3.0]
    assert counts(client, grid, (3, 1)) == [3.0, 1.0, 1.0, 1.0]
    assert client.submit_policy_array(grid, "arrays", keys, best, weight=2.0).duplicate
    with pytest.raises(InvalidArgument, match=r"packed_best_actions\[1\]"):
        client.submit_policy_array(grid, "none", keys, [[True, False, False, False], [False] * 4])
    with pytest.raises(ValueError, match="best_actions has shape"):
        client.submit_policy_array(grid, "short", keys, [[True, False, False, False]])
    assert client.get_domain(grid).version == first.domain_version


def test_an_invalid_policy_is_rejected_whole(client: Client, grid: str) -> None:
    with pytest.raises(InvalidArgument) as raised:
        client.submit_policy(grid, "bad", best_actions={(0,): [1], (1,): [9]})
    assert "entries[1]" in raised.value.message
    assert client.get_domain(grid).version == 0
    with pytest.raises(NotFound):
        client.submit_policy("absent", "p", best_actions={(0,): [1]})


@pytest.mark.parametrize(
    "arguments",
    [
        {},
        {"best_actions": {0: [1]}, "q_values": {0: [1.0, 0.0, 0.0, 0.0]}},
        {"q_values": np.zeros((2, 4))},
        {"q_values": np.zeros((2, 4)), "keys": [0]},
        {"q_values": {0: [1.0, 0.0, 0.0, 0.0]}, "keys": [0]},
    ],
)
def test_a_policy_in_no_or_an_ambiguous_form_is_refused_locally(
    client: Client, arguments: dict[str, object]
) -> None:
    with pytest.raises(ValueError):
        client.submit_policy("grid", "p", **arguments)  # type: ignore[arg-type]


def test_retracting_removes_exactly_that_policy(client: Client, grid: str) -> None:
    client.submit_policy(grid, "keep", best_actions={(0,): [0]})
    client.submit_policy(grid, "drop", best_actions={(0,): [3]})
    version = client.retract_policy(grid, "drop")

    assert counts(client, grid, (0,)) == [2.0, 1.0, 1.0, 1.0]
    assert client.get_domain(grid).version == version
    assert {p.policy_id: p.retracted for p in client.list_policies(grid)} == {
        "keep": False,
        "drop": True,
    }
    with pytest.raises(AlreadyExists):
        client.submit_policy(grid, "drop", best_actions={(0,): [3]})
    with pytest.raises(NotFound):
        client.retract_policy(grid, "never")


def test_priors_are_arrays_with_a_row_per_key(client: Client, grid: str) -> None:
    client.submit_policy(grid, "a", best_actions={(5,): [1]}, weight=2.0)
    priors = client.get_priors(grid, [5, (6,)])

    assert priors.keys == [(5,), (6,)]
    np.testing.assert_allclose(priors.counts, [[1, 3, 1, 1], [1, 1, 1, 1]])
    np.testing.assert_allclose(priors.probabilities, [[1 / 6, 1 / 2, 1 / 6, 1 / 6], [0.25] * 4])
    assert priors.observed.tolist() == [True, False]
    assert priors.samples is None
    assert priors.domain_version == 1


def test_seeded_dirichlet_samples_are_reproducible(client: Client, grid: str) -> None:
    first = client.get_priors(grid, [1, 2], dirichlet_sample=True, seed=3)
    again = client.get_priors(grid, [1, 2], dirichlet_sample=True, seed=3)

    assert first.samples is not None and again.samples is not None
    assert first.samples.shape == (2, 4)
    np.testing.assert_array_equal(first.samples, again.samples)
    np.testing.assert_allclose(first.samples.sum(axis=1), 1.0)


def test_packed_priors_are_the_per_key_priors_as_arrays(client: Client, grid: str) -> None:
    client.submit_policy(grid, "a", best_actions={(5, 1): [1], (6, 1): [0, 2]}, weight=2.0)
    keys = np.array([[5, 1], [7, 1], [6, 1]])
    packed = client.get_priors_array(grid, keys, dirichlet_sample=True, seed=4)
    per_key = client.get_priors(grid, [tuple(k) for k in keys], dirichlet_sample=True, seed=4)

    np.testing.assert_array_equal(packed.keys, keys)
    np.testing.assert_array_equal(packed.counts, per_key.counts)
    np.testing.assert_array_equal(packed.probabilities, per_key.probabilities)
    np.testing.assert_array_equal(packed.samples, per_key.samples)
    assert packed.observed.tolist() == [True, False, True]
    assert packed.evidence is None
    assert packed.domain_version == per_key.domain_version == 1
    with pytest.raises(InvalidArgument, match=r"packed_keys\[0\]"):
        client.get_priors_array(grid, np.arange(3))  # keys of one value, in a domain of two


def test_packed_keys_that_do_not_fit_the_domain_name_the_key(client: Client) -> None:
    client.create_domain("obs", ACTIONS, feature_names=("wall", "goal"))
    with pytest.raises(InvalidArgument, match=r"packed_keys\[0\]"):
        client.get_priors_array("obs", np.zeros((2, 3), dtype=np.int64))


def test_the_packed_export_holds_every_counted_key_with_its_evidence_by_width(
    client: Client, grid: str
) -> None:
    assert client.export_priors_arrays(grid) == (0, {})
    client.submit_policy(grid, "a", best_actions={(2, 0): [1], (1, 5): [3], (4, 4): [0, 1]},
                         weight=0.5)
    version, tables = client.export_priors_arrays(grid)

    assert version == 1 and sorted(tables) == [2]  # a domain's keys have one width
    pairs = tables[2]
    np.testing.assert_array_equal(pairs.keys, [[1, 5], [2, 0], [4, 4]])
    assert pairs.evidence is not None
    np.testing.assert_array_equal(
        pairs.evidence, [[0, 0, 0, 0.5], [0, 0.5, 0, 0], [0.5, 0.5, 0, 0]]
    )
    np.testing.assert_array_equal(pairs.counts, pairs.evidence + 1.0)
    assert pairs.observed.all() and pairs.domain_version == 1


def test_explore_mixes_the_greedy_actions_with_the_prior(client: Client, grid: str) -> None:
    client.submit_policy(grid, "a", best_actions={(5,): [1]}, weight=2.0)
    exploration = client.explore(grid, 5, 0.3, np.array([0.0, 5.0, 5.0, 1.0]), seed=1)

    np.testing.assert_allclose(exploration.pmf, [0.05, 0.5, 0.4, 0.05])
    assert exploration.probability == exploration.pmf[exploration.action]
    assert exploration.domain_version == 1
    np.testing.assert_allclose(client.explore(grid, 5, 1.0).pmf, [1 / 6, 1 / 2, 1 / 6, 1 / 6])
    with pytest.raises(InvalidArgument):
        client.explore(grid, 5, 1.5)


def test_an_unreachable_server_is_unavailable() -> None:
    with Client("127.0.0.1:1", timeout=5) as client, pytest.raises(Unavailable) as raised:
        client.list_domains()
    assert raised.value.code == grpc.StatusCode.UNAVAILABLE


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


def test_a_client_without_a_target_reads_the_environment_else_the_default_port(
    server: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("ACTION_PRIORS_SERVER", raising=False)
    assert Client().target == "127.0.0.1:50051"
    monkeypatch.setenv("ACTION_PRIORS_SERVER", "")
    assert Client().target == "127.0.0.1:50051"
    for form in (server, f"http://{server}", f"http://{server}/"):
        monkeypatch.setenv("ACTION_PRIORS_SERVER", form)
        with Client() as client:
            assert client.target == server
            assert client.list_domains() == []
    assert Client("http://elsewhere:1").target == "elsewhere:1"
    with pytest.raises(ValueError, match="plaintext gRPC"):
        Client("https://elsewhere:1")


def test_a_client_sends_the_token_of_the_environment_unless_given_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    made = subprocess.run(
        [str(server_binary()), "token", "new", "--scopes", "read:*", "--name", "reader"],
        capture_output=True, text=True, check=True,
    )
    token, line = made.stdout.splitlines()
    tokens = tmp_path / "tokens.toml"
    tokens.write_text(line + "\n")
    with local_server(server_binary(), tmp_path / "data", ["--tokens-file", str(tokens)]) as address:
        monkeypatch.delenv("ACTION_PRIORS_TOKEN", raising=False)
        with Client(address) as client, pytest.raises(Unauthenticated):
            client.list_domains()
        monkeypatch.setenv("ACTION_PRIORS_TOKEN", token)
        with Client(address) as client:
            assert client.list_domains() == []
        with Client(address, token="not-the-token") as client, pytest.raises(Unauthenticated):
            client.list_domains()
