"""Server-side learning runs against the real server."""

from __future__ import annotations

import pytest

from action_priors import Client, InvalidArgument, NotFound
from conftest import requires_runs

pytestmark = requires_runs


def spec(episodes: int = 5):  # type: ignore[no-untyped-def]
    from action_priors._proto import runs_pb2

    return runs_pb2.RunSpec(
        environment=runs_pb2.ENVIRONMENT_FIXED,
        task=runs_pb2.TaskChoice(components=runs_pb2.TaskComponents(components=[1])),
        prior=runs_pb2.PriorChoice(kind=runs_pb2.PRIOR_KIND_UNIFORM),
        episodes=episodes,
        repeats=1,
        seed=1,
    )


def test_a_watched_run_ends_finished_with_its_curve(client: Client) -> None:
    from action_priors._proto import runs_pb2

    run = client.start_run(spec())
    events = list(client.watch_run(run.id))

    assert events and events[-1].state == runs_pb2.RUN_STATE_FINISHED
    assert all(e.run_id == run.id for e in events)
    finished = client.get_run(run.id)
    assert finished.state == runs_pb2.RUN_STATE_FINISHED
    assert [p.episode for p in finished.tasks[0].points] == [1, 2, 3, 4, 5]
    assert [r.id for r in client.list_runs()] == [run.id]
    assert client.cancel_run(run.id).state == runs_pb2.RUN_STATE_FINISHED


def test_bad_specs_and_unknown_runs_raise_their_codes(client: Client) -> None:
    with pytest.raises(InvalidArgument):
        client.start_run(spec(episodes=0))
    with pytest.raises(NotFound):
        client.get_run("no-such-run")
    with pytest.raises(NotFound):
        list(client.watch_run("no-such-run"))
