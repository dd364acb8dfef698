"""Server-side learning runs against the real server."""

from __future__ import annotations

import pytest

from action_priors import (
    AlreadyExists,
    Client,
    FailedPrecondition,
    InvalidArgument,
    NotFound,
    Run,
    RunEvent,
    RunState,
)
from action_priors._proto import learning_pb2, runs_pb2

FINAL = {
    runs_pb2.RUN_STATE_FINISHED,
    runs_pb2.RUN_STATE_CANCELLED,
    runs_pb2.RUN_STATE_FAILED,
    runs_pb2.RUN_STATE_INTERRUPTED,
}


def spec(episodes: int = 5, **fields: object) -> runs_pb2.RunSpec:
    """A run on the fixed factory learning component 1 with a uniform prior."""
    defaults: dict[str, object] = {
        "environment": runs_pb2.ENVIRONMENT_FIXED,
        "task": runs_pb2.TaskChoice(components=runs_pb2.TaskComponents(components=[1])),
        "prior": runs_pb2.PriorChoice(kind=runs_pb2.PRIOR_KIND_UNIFORM),
        "repeats": 1,
        "seed": 1,
    }
    return runs_pb2.RunSpec(episodes=episodes, **(defaults | fields))  # type: ignore[arg-type]


def test_a_watched_run_ends_finished_with_its_curve(client: Client) -> None:
    run = client.start_run(spec(repeats=2))
    assert run.id and run.state in {runs_pb2.RUN_STATE_QUEUED, runs_pb2.RUN_STATE_RUNNING}

    events = list(client.watch_run(run.id))

    assert events and events[-1].state == runs_pb2.RUN_STATE_FINISHED
    assert [e for e in events if e.state in FINAL] == events[-1:]
    assert all(e.run_id == run.id for e in events)
    assert events[-1].episode == 5 and events[-1].steps > 0
    finished = client.get_run(run.id)
    assert finished.state == runs_pb2.RUN_STATE_FINISHED
    assert finished.steps == events[-1].steps
    assert finished.spec.episodes == 5 and finished.spec.repeats == 2
    (task,) = finished.tasks
    assert [p.episode for p in task.points] == [1, 2, 3, 4, 5]
    assert task.optimal_return is not None and finished.optimal_return is not None
    assert finished.started is not None and finished.finished is not None
    assert finished.created is not None and finished.created <= finished.started <= finished.finished
    assert isinstance(finished, Run) and isinstance(events[-1], RunEvent)
    assert finished.state is RunState.FINISHED and finished.state.ended
    # A run that has ended: watching it gives its final event only, and
    # cancelling it returns it unchanged.
    (again,) = client.watch_run(run.id)
    assert again.state == runs_pb2.RUN_STATE_FINISHED and again.steps == finished.steps
    assert client.cancel_run(run.id).state == runs_pb2.RUN_STATE_FINISHED


def test_runs_list_oldest_first(client: Client) -> None:
    assert client.list_runs() == []
    ids = [client.start_run(spec(seed=seed)).id for seed in (1, 2, 3)]
    for run_id in ids:
        list(client.watch_run(run_id))
    runs = client.list_runs()
    assert [r.id for r in runs] == ids
    assert [r.spec.seed for r in runs] == [1, 2, 3]


def test_cancelling_a_long_run_keeps_its_partial_curve(client: Client) -> None:
    run = client.start_run(spec(episodes=1_000_000, step_cap=200))
    events = client.watch_run(run.id)
    # Wait until it has learnt a few episodes, then cancel it from the side.
    for event in events:
        if event.episode >= 3:
            break
    cancelled = client.cancel_run(run.id)
    assert cancelled.state == runs_pb2.RUN_STATE_CANCELLED
    assert cancelled.tasks and 3 <= len(cancelled.tasks[0].points) < 1_000_000
    # The watch ends with the same final state.
    rest = list(events)
    assert rest and rest[-1].state == runs_pb2.RUN_STATE_CANCELLED
    assert client.get_run(run.id).state == runs_pb2.RUN_STATE_CANCELLED


def test_a_retry_with_the_same_request_id_starts_nothing(client: Client) -> None:
    first = client.start_run(spec(request_id="retry-1"))
    assert client.start_run(spec(request_id="retry-1")).id == first.id
    with pytest.raises(AlreadyExists):
        client.start_run(spec(episodes=6, request_id="retry-1"))
    assert [r.id for r in client.list_runs()] == [first.id]


def test_learner_settings_reach_the_run(client: Client) -> None:
    settings = learning_pb2.LearnerSettings(
        epsilon=learning_pb2.Schedule(constant=0.1), gamma=0.9
    )
    run = client.start_run(spec(learner=settings))
    list(client.watch_run(run.id))
    stored = client.get_run(run.id)
    assert stored.spec.learner.epsilon.constant == pytest.approx(0.1)
    assert stored.spec.learner.gamma == pytest.approx(0.9)


def test_bad_specs_and_unknown_runs_raise_their_codes(client: Client) -> None:
    with pytest.raises(InvalidArgument) as raised:
        client.start_run(spec(episodes=0))
    assert "episodes" in raised.value.message
    with pytest.raises(InvalidArgument):
        client.start_run(runs_pb2.RunSpec(episodes=5, repeats=1))  # no environment
    with pytest.raises(NotFound):
        client.get_run("no-such-run")
    with pytest.raises(NotFound):
        client.cancel_run("no-such-run")
    with pytest.raises(NotFound):
        list(client.watch_run("no-such-run"))
    # A stored prior must be a 6-action domain with the run's key scheme.
    client.create_domain("grid", ["up", "down", "left", "right"])
    stored = runs_pb2.PriorChoice(kind=runs_pb2.PRIOR_KIND_STORED, domain="grid", key_scheme="state")
    with pytest.raises(FailedPrecondition):
        client.start_run(spec(prior=stored))
    with pytest.raises(NotFound):
        client.start_run(spec(prior=runs_pb2.PriorChoice(
            kind=runs_pb2.PRIOR_KIND_STORED, domain="absent", key_scheme="state")))
