"""Server-side learning runs against the real server."""

from __future__ import annotations

import pytest

from action_priors import (
    AlreadyExists,
    Client,
    Constant,
    ExplorationStrategy,
    FailedPrecondition,
    InvalidArgument,
    LearnerSettings,
    NotFound,
    Run,
    RunEvent,
    RunSpec,
    RunState,
    StoredPrior,
)

FINAL = {RunState.FINISHED, RunState.CANCELLED, RunState.FAILED, RunState.INTERRUPTED}

SPEC = RunSpec(components=[1], episodes=5, seed=1)
"""A run on the fixed factory learning component 1 with a uniform prior."""


def test_a_watched_run_ends_finished_with_its_curve(client: Client) -> None:
    run = client.start_run(SPEC, repeats=2)
    assert run.id and run.state in {RunState.QUEUED, RunState.RUNNING}

    events = list(client.watch_run(run.id))

    assert events and events[-1].state == RunState.FINISHED
    assert [e for e in events if e.state in FINAL] == events[-1:]
    assert all(e.run_id == run.id for e in events)
    assert events[-1].episode == 5 and events[-1].steps > 0
    finished = client.get_run(run.id)
    assert finished.state == RunState.FINISHED
    assert finished.steps == events[-1].steps
    assert finished.spec.episodes == 5 and finished.spec.repeats == 2
    (task,) = finished.tasks
    assert [p.episode for p in task.points] == [1, 2, 3, 4, 5]
    assert task.components == ((1,), (1,))  # numbered 1 to 9, as given
    assert task.optimal_return is not None and finished.optimal_return is not None
    assert finished.started is not None and finished.finished is not None
    assert finished.created is not None and finished.created <= finished.started <= finished.finished
    assert isinstance(finished, Run) and isinstance(events[-1], RunEvent)
    assert finished.state is RunState.FINISHED and finished.state.ended
    # A run that has ended: watching it gives its final event only, and
    # cancelling it returns it unchanged.
    (again,) = client.watch_run(run.id)
    assert again.state == RunState.FINISHED and again.steps == finished.steps
    assert client.cancel_run(run.id).state == RunState.FINISHED


def test_runs_list_oldest_first(client: Client) -> None:
    assert client.list_runs() == []
    ids = [client.start_run(SPEC, seed=seed).id for seed in (1, 2, 3)]
    for run_id in ids:
        list(client.watch_run(run_id))
    runs = client.list_runs()
    assert [r.id for r in runs] == ids
    assert [r.spec.seed for r in runs] == [1, 2, 3]


def test_cancelling_a_long_run_keeps_its_partial_curve(client: Client) -> None:
    run = client.start_run(SPEC, episodes=1_000_000, step_cap=200)
    events = client.watch_run(run.id)
    # Wait until it has learnt a few episodes, then cancel it from the side.
    for event in events:
        if event.episode >= 3:
            break
    cancelled = client.cancel_run(run.id)
    assert cancelled.state == RunState.CANCELLED
    assert cancelled.tasks and 3 <= len(cancelled.tasks[0].points) < 1_000_000
    # The watch ends with the same final state.
    rest = list(events)
    assert rest and rest[-1].state == RunState.CANCELLED
    assert client.get_run(run.id).state == RunState.CANCELLED


def test_a_retry_with_the_same_request_id_starts_nothing(client: Client) -> None:
    first = client.start_run(SPEC, request_id="retry-1")
    assert client.start_run(SPEC, request_id="retry-1").id == first.id
    with pytest.raises(AlreadyExists):
        client.start_run(SPEC, episodes=6, request_id="retry-1")
    assert [r.id for r in client.list_runs()] == [first.id]


def test_learner_settings_reach_the_run(client: Client) -> None:
    settings = LearnerSettings(epsilon=Constant(0.1), gamma=0.9)
    run = client.start_run(SPEC, learner=settings)
    list(client.watch_run(run.id))
    stored = client.get_run(run.id).spec.learner
    assert stored.epsilon == Constant(0.1)
    assert stored.gamma == pytest.approx(0.9)


def test_keyword_arguments_start_the_run_their_spec_describes(client: Client) -> None:
    run = client.start_run(
        environment="modified",
        task_size=2,
        prior="expert",
        episodes=3,
        repeats=2,
        tasks=2,
        lifelong=True,
        accumulate="learned",
        learner=LearnerSettings(exploration=ExplorationStrategy.TRUST),
        step_cap=500,
        seed=7,
        request_id="every-field",
        hand_weight=10.0,
        pseudocount=2.0,
    )
    (event,) = [e for e in client.watch_run(run.id) if e.state.ended]
    assert event.state is RunState.FINISHED, event.error
    spec = client.get_run(run.id).spec
    # The server fills in every default; what was given comes back as given.
    assert spec.environment == "modified" and (spec.components, spec.task_size) == ((), 2)
    assert spec.prior == "expert" and spec.key_scheme == "factory.state"
    assert (spec.episodes, spec.repeats, spec.tasks, spec.step_cap, spec.seed) == (3, 2, 2, 500, 7)
    assert spec.lifelong and spec.accumulate == "learned"
    assert spec.learner.exploration is ExplorationStrategy.TRUST
    assert (spec.hand_weight, spec.pseudocount, spec.request_id) == (10.0, 2.0, "every-field")
    # The spec as returned starts the same run again.
    assert client.start_run(spec).id == run.id


FACTORY_ACTIONS = ["north", "south", "east", "west", "procure", "assemble"]


def test_a_run_reads_a_stored_prior_and_contributes_its_policies_to_a_domain(
    client: Client,
) -> None:
    for name in ("factory", "learnt"):
        client.create_domain(name, FACTORY_ACTIONS, key_scheme="factory.state")
    run = client.start_run(
        SPEC, repeats=2, prior=StoredPrior("factory"), key_scheme="state", contribute_to="learnt"
    )
    list(client.watch_run(run.id))

    finished = client.get_run(run.id)
    assert finished.state is RunState.FINISHED, finished.error
    assert finished.spec.prior == StoredPrior("factory")
    assert finished.spec.key_scheme == "factory.state"
    assert finished.domain_version == client.get_domain("factory").version
    assert sorted(p.policy_id for p in client.list_policies("learnt")) == [
        f"run-{run.id}/task-0/repeat-{r}" for r in (0, 1)
    ]


def test_a_spec_with_an_unknown_choice_is_refused_before_it_is_sent() -> None:
    with pytest.raises(ValueError, match="environment must be one of 'fixed', 'modified'"):
        RunSpec(task_size=1, episodes=1, environment="fixd")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="prior must be one of"):
        RunSpec(task_size=1, episodes=1, prior="stored")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="exactly one of components and task_size"):
        RunSpec(components=[1], task_size=2, episodes=1)
    with pytest.raises(ValueError, match="exactly one of components and task_size"):
        RunSpec(episodes=1)
    with Client("127.0.0.1:1") as nowhere:
        with pytest.raises(TypeError, match="no_such_field"):
            nowhere.start_run(SPEC, no_such_field=1)
        with pytest.raises(TypeError, match="no_such_field"):
            nowhere.start_run(task_size=1, episodes=1, no_such_field=1)


def test_bad_specs_and_unknown_runs_raise_their_codes(client: Client) -> None:
    with pytest.raises(InvalidArgument) as raised:
        client.start_run(SPEC, episodes=0)
    assert raised.value.field == "episodes"
    with pytest.raises(InvalidArgument) as raised:
        client.start_run(SPEC, components=[10])
    assert raised.value.field == "task.components"
    with pytest.raises(NotFound):
        client.get_run("no-such-run")
    with pytest.raises(NotFound):
        client.cancel_run("no-such-run")
    with pytest.raises(NotFound):
        list(client.watch_run("no-such-run"))
    # A stored prior must be a 6-action domain with the run's key scheme.
    client.create_domain("grid", ["up", "down", "left", "right"])
    with pytest.raises(FailedPrecondition):
        client.start_run(SPEC, prior=StoredPrior("grid"), key_scheme="state")
    with pytest.raises(NotFound):
        client.start_run(SPEC, prior=StoredPrior("absent"), key_scheme="state")
    with pytest.raises(InvalidArgument) as raised:
        client.start_run(SPEC, prior=StoredPrior("grid"))
    assert raised.value.field == "prior.key_scheme"
