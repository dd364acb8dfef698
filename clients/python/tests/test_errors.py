"""Errors name the field at fault and the resource missing, from the status details."""

from __future__ import annotations

import math

import pytest

from action_priors import (
    AlreadyExists,
    Client,
    FailedPrecondition,
    InvalidArgument,
    NotFound,
    Resource,
    RunSpec,
    StoredPrior,
)

ACTIONS = ["up", "down", "left", "right"]


def test_an_invalid_argument_names_its_field(client: Client) -> None:
    client.create_domain("grid", ACTIONS)
    with pytest.raises(InvalidArgument) as raised:
        client.submit_policy("grid", "p", best_actions={(0,): [0]}, weight=math.nan)
    assert raised.value.field == "weight"
    assert raised.value.resource is None
    with pytest.raises(InvalidArgument) as raised:
        client.submit_policy("grid", "p", best_actions={(0,): [0], (1,): [7]})
    assert raised.value.field == "entries[1].best_actions"


def test_a_domain_not_found_is_named_as_the_resource(client: Client) -> None:
    with pytest.raises(NotFound) as raised:
        client.get_domain("nowhere")
    assert raised.value.resource == Resource("domain", "nowhere")
    assert raised.value.field is None


def test_a_policy_not_found_is_named_with_its_domain(client: Client) -> None:
    client.create_domain("grid", ACTIONS)
    with pytest.raises(NotFound) as raised:
        client.retract_policy("grid", "never")
    assert raised.value.resource == Resource("policy", "never", owner="grid")


def test_a_conflicting_domain_is_named_as_the_resource(client: Client) -> None:
    client.create_domain("grid", ACTIONS)
    with pytest.raises(AlreadyExists) as raised:
        client.create_domain("grid", ["a", "b"])
    assert raised.value.resource == Resource("domain", "grid")


def test_a_domain_unfit_for_a_run_names_the_field_naming_it(client: Client) -> None:
    client.create_domain("grid", ACTIONS)
    spec = RunSpec(
        task_size=2,
        prior=StoredPrior("grid"),
        key_scheme="factory.state",
        episodes=5,
    )
    with pytest.raises(FailedPrecondition) as raised:
        client.start_run(spec)
    assert raised.value.field == "prior.domain"
