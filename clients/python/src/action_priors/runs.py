"""Learning runs on the server's factory domains, as the client reports them.

A run is started from the API's own ``runs_pb2.RunSpec`` (its fields are
documented in runs.proto); what comes back is plain dataclasses.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from datetime import datetime

from ._proto import runs_pb2

__all__ = ["CurvePoint", "Run", "RunEvent", "RunState", "TaskCurve"]


class RunState(enum.IntEnum):
    """Where a run is in its life."""

    QUEUED = runs_pb2.RUN_STATE_QUEUED
    RUNNING = runs_pb2.RUN_STATE_RUNNING
    FINISHED = runs_pb2.RUN_STATE_FINISHED
    CANCELLED = runs_pb2.RUN_STATE_CANCELLED
    FAILED = runs_pb2.RUN_STATE_FAILED
    INTERRUPTED = runs_pb2.RUN_STATE_INTERRUPTED
    """The server stopped while the run was queued or running."""

    @property
    def ended(self) -> bool:
        return self not in (RunState.QUEUED, RunState.RUNNING)


@dataclass(frozen=True)
class CurvePoint:
    """The return of one episode (1-based), mean and standard deviation over repeats."""

    episode: int
    mean: float
    std: float


@dataclass(frozen=True)
class TaskCurve:
    """The learning curve of one task of a run."""

    points: tuple[CurvePoint, ...]
    optimal_return: float | None
    components: tuple[tuple[int, ...], ...]
    """Per repeat, the components of the task it learnt (random tasks differ by repeat)."""

    @staticmethod
    def from_proto(message: runs_pb2.TaskCurve) -> TaskCurve:
        return TaskCurve(
            tuple(CurvePoint(p.episode, p.mean, p.std) for p in message.points),
            message.optimal_return if message.HasField("optimal_return") else None,
            tuple(tuple(c.components) for c in message.components),
        )


def _time(message: runs_pb2.Run, field: str) -> datetime | None:
    return getattr(message, field).ToDatetime() if message.HasField(field) else None


@dataclass(frozen=True)
class Run:
    """A run's record: its definition, state, curves and timings."""

    id: str
    spec: runs_pb2.RunSpec
    state: RunState
    queue_position: int
    tasks: tuple[TaskCurve, ...]
    optimal_return: float | None
    domain_version: int | None
    """The version of the stored prior the run read, for a stored prior."""
    created: datetime | None
    started: datetime | None
    finished: datetime | None
    steps: int
    error: str

    @staticmethod
    def from_proto(message: runs_pb2.Run) -> Run:
        return Run(
            id=message.id,
            spec=message.spec,
            state=RunState(message.state),
            queue_position=message.queue_position,
            tasks=tuple(TaskCurve.from_proto(t) for t in message.tasks),
            optimal_return=(
                message.optimal_return if message.HasField("optimal_return") else None
            ),
            domain_version=(
                message.domain_version if message.HasField("domain_version") else None
            ),
            created=_time(message, "created"),
            started=_time(message, "started"),
            finished=_time(message, "finished"),
            steps=message.steps,
            error=message.error,
        )


@dataclass(frozen=True)
class RunEvent:
    """One progress event of a watched run; the last is its final state."""

    run_id: str
    state: RunState
    queue_position: int
    task: int
    episode: int
    mean_return: float
    std_return: float
    steps: int
    steps_per_second: float
    error: str

    @staticmethod
    def from_proto(message: runs_pb2.RunEvent) -> RunEvent:
        return RunEvent(
            message.run_id,
            RunState(message.state),
            message.queue_position,
            message.task,
            message.episode,
            message.mean_return,
            message.std_return,
            message.steps,
            message.steps_per_second,
            message.error,
        )
