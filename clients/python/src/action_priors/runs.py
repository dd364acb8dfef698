"""Learning runs on the server's factory domains: what starts one and what it reports.

A run is described by a ``RunSpec``, or by the same fields as keyword arguments
of ``Client.start_run``; what comes back is plain dataclasses. The factory
domains, their tasks of components 1 to 9 and their key schemes are described
in the repository's docs.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from datetime import datetime
from collections.abc import Mapping, Sequence
from typing import Literal, TypeVar, get_args

from ._proto import runs_pb2
from .models import LearnerSettings

__all__ = [
    "Accumulate",
    "CurvePoint",
    "Environment",
    "HandPrior",
    "Run",
    "RunEvent",
    "RunSpec",
    "RunState",
    "StoredPrior",
    "TaskCurve",
]

Environment = Literal["fixed", "modified"]
"""``"fixed"``: the fixed factory of the paper's Figure 1; ``"modified"``: a new
modified-factory layout for every repeat and task, drawn from the seed."""

HandPrior = Literal["uniform", "expert", "incorrect"]
"""A prior the server makes: ``"uniform"``, or the hand-made priors of the
paper's Figure 2, ``"expert"`` and ``"incorrect"``."""

Accumulate = Literal["solved", "learned"]
"""Which policy of a finished task joins a lifelong run's prior: ``"solved"``,
the task's optimal policy solved exactly (the paper's definition), or
``"learned"``, the learner's greedy policy over the states it visited."""

Name = TypeVar("Name", bound=str)

_ENVIRONMENTS: dict[Environment, runs_pb2.Environment] = {
    "fixed": runs_pb2.ENVIRONMENT_FIXED,
    "modified": runs_pb2.ENVIRONMENT_MODIFIED,
}
_HAND_PRIORS: dict[HandPrior, runs_pb2.PriorKind] = {
    "uniform": runs_pb2.PRIOR_KIND_UNIFORM,
    "expert": runs_pb2.PRIOR_KIND_EXPERT,
    "incorrect": runs_pb2.PRIOR_KIND_INCORRECT,
}
_ACCUMULATE: dict[Accumulate, runs_pb2.Accumulate] = {
    "solved": runs_pb2.ACCUMULATE_SOLVED,
    "learned": runs_pb2.ACCUMULATE_LEARNED,
}


@dataclass(frozen=True)
class StoredPrior:
    """A stored domain's prior, read from a snapshot taken when the run starts.

    The domain must list the factory's six actions in this order: north,
    south, east, west, procure, assemble; and have the run's ``key_scheme``
    as its key scheme (else ``FailedPrecondition`` naming ``prior.domain``).
    """

    domain: str
    """The domain read."""


@dataclass(frozen=True)
class RunSpec:
    """Everything that defines a run; the defaults are the server's (and the CLI's).

    The task is given by exactly one of ``components`` and ``task_size``:

        RunSpec(components=(1, 4), episodes=50)                      # components 1 and 4
        RunSpec(task_size=3, episodes=200, repeats=10, seed=1)       # a random task of 3

    The server checks the ranges and answers ``InvalidArgument`` naming the field.
    """

    episodes: int
    """Episodes per task, at least 1; ``episodes * tasks`` at most 1,000,000, and
    ``episodes * repeats * tasks * step_cap`` within the server's ``--max-run-steps``."""
    components: Sequence[int] = ()
    """The task's components, 1 to 9, distinct: the same task for every repeat and task."""
    task_size: int | None = None
    """A random task of this many components (1 to 9) per repeat and task, drawn
    from the seed (the components each repeat learnt are in its ``TaskCurve``)."""
    environment: Environment = "fixed"
    """``"fixed"``: the fixed factory of the paper's Figure 1; ``"modified"``: a
    new modified-factory layout for every repeat and task, drawn from the seed."""
    prior: HandPrior | StoredPrior = "uniform"
    """``"uniform"``; the hand-made priors of the paper's Figure 2,
    ``"expert"`` and ``"incorrect"``; or ``StoredPrior(domain)``."""
    key_scheme: str = ""
    """The key scheme the run reads and writes priors by: ``factory.state``,
    ``factory.cell_flag``, ``factory.phi1`` to ``factory.phi4`` or
    ``factory.rich`` (the short forms ``state``, ``phi3``, ... are accepted).
    Required with a ``StoredPrior``; otherwise the scheme a lifelong run
    accumulates under and ``contribute_to`` is written by. Empty: ``factory.state``."""
    repeats: int = 1
    """Independent copies learned in lockstep, 1 to 1000."""
    tasks: int = 1
    """Tasks learned in sequence, 1 to 1000."""
    lifelong: bool = False
    """Task n explores with the policies of tasks 0 to n - 1 added to its prior."""
    accumulate: Accumulate = "solved"
    """Which policy of a finished task joins a lifelong run's prior: ``"solved"``,
    the task's optimal policy solved exactly (the paper's definition), or
    ``"learned"``, the learner's greedy policy over the states it visited."""
    learner: LearnerSettings = field(default_factory=LearnerSettings)
    """epsilon-QSAP's settings; those left None take a run's defaults, scaled
    to ``episodes`` (epsilon from 0.9, reaching 1% of it halfway; the learning
    rate from 0.5, reaching 10% of it at the end; gamma 0.99)."""
    step_cap: int | None = None
    """Steps after which an episode is cut, at least 1; None: 100,000."""
    seed: int = 0
    """Seeds every draw of the run: the same spec learns the same curves."""
    contribute_to: str = ""
    """A domain (the factory's six actions, the run's key scheme) into which each
    repeat's greedy policy over the states it visited is submitted as each task
    finishes, as policy ``run-<id>/task-<n>/repeat-<r>`` (n and r from 0)."""
    request_id: str = ""
    """An idempotency key of at most 128 bytes: a start with the request id of an
    earlier run returns that run (``AlreadyExists`` if the spec differs)."""
    hand_weight: float | None = None
    """How many policies the expert or incorrect prior weighs as, in (0, 1e15]; None: 35."""
    pseudocount: float | None = None
    """alpha0 of the hand-made and accumulated priors (a stored prior has its
    own), in [1e-3, 1e6]; None: 1."""

    def __post_init__(self) -> None:
        _check_choice("environment", self.environment, Environment)
        _check_choice("accumulate", self.accumulate, Accumulate)
        if not isinstance(self.prior, StoredPrior):
            _check_choice("prior", self.prior, HandPrior)
        if bool(self.components) == (self.task_size is not None):
            raise ValueError("give exactly one of components and task_size")
        object.__setattr__(self, "components", tuple(int(c) for c in self.components))

    def _to_proto(self) -> runs_pb2.RunSpec:
        if isinstance(self.prior, StoredPrior):
            prior = runs_pb2.PriorChoice(
                kind=runs_pb2.PRIOR_KIND_STORED,
                domain=self.prior.domain,
                key_scheme=self.key_scheme,
            )
        else:
            prior = runs_pb2.PriorChoice(kind=_HAND_PRIORS[self.prior], key_scheme=self.key_scheme)
        return runs_pb2.RunSpec(
            environment=_ENVIRONMENTS[self.environment],
            task=self._task(),
            prior=prior,
            episodes=self.episodes,
            repeats=self.repeats,
            tasks=self.tasks,
            lifelong=self.lifelong,
            accumulate=_ACCUMULATE[self.accumulate],
            learner=self.learner._to_proto(),
            step_cap=self.step_cap,
            seed=self.seed,
            contribute_to=self.contribute_to,
            request_id=self.request_id,
            hand_weight=self.hand_weight,
            pseudocount=self.pseudocount,
        )

    def _task(self) -> runs_pb2.TaskChoice:
        if self.task_size is not None:
            return runs_pb2.TaskChoice(random_size=self.task_size)
        return runs_pb2.TaskChoice(components=runs_pb2.TaskComponents(components=self.components))

    @staticmethod
    def _from_proto(message: runs_pb2.RunSpec) -> RunSpec:
        random = message.task.WhichOneof("kind") == "random_size"
        kind = message.prior.kind
        prior: HandPrior | StoredPrior = (
            StoredPrior(message.prior.domain)
            if kind == runs_pb2.PRIOR_KIND_STORED
            else _name_of(_HAND_PRIORS, kind)
        )
        return RunSpec(
            components=() if random else tuple(message.task.components.components),
            task_size=message.task.random_size if random else None,
            episodes=message.episodes,
            environment=_name_of(_ENVIRONMENTS, message.environment),
            prior=prior,
            key_scheme=message.prior.key_scheme,
            repeats=message.repeats,
            tasks=message.tasks,
            lifelong=message.lifelong,
            # Unspecified is the server's default, solved.
            accumulate=_name_of(_ACCUMULATE, message.accumulate or runs_pb2.ACCUMULATE_SOLVED),
            learner=LearnerSettings._from_proto(message.learner),
            step_cap=message.step_cap if message.HasField("step_cap") else None,
            seed=message.seed,
            contribute_to=message.contribute_to,
            request_id=message.request_id,
            hand_weight=message.hand_weight if message.HasField("hand_weight") else None,
            pseudocount=message.pseudocount if message.HasField("pseudocount") else None,
        )


def _check_choice(name: str, value: object, choices: object) -> None:
    allowed = get_args(choices)
    if value not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, allowed))}, got {value!r}")


def _name_of(names: Mapping[Name, int], value: int) -> Name:
    """The name a message's enum value stands for."""
    for name, number in names.items():
        if number == value:
            return name
    raise ValueError(f"the server sent {value}, which this client does not know: upgrade it")


class RunState(enum.IntEnum):
    """Where a run is in its life."""

    QUEUED = runs_pb2.RUN_STATE_QUEUED
    """Waiting for a place in the server's pool; ``queue_position`` says where."""
    RUNNING = runs_pb2.RUN_STATE_RUNNING
    """Learning."""
    FINISHED = runs_pb2.RUN_STATE_FINISHED
    """Every task learnt; the curves are complete."""
    CANCELLED = runs_pb2.RUN_STATE_CANCELLED
    """Stopped by ``Client.cancel_run``; the partial curves are kept."""
    FAILED = runs_pb2.RUN_STATE_FAILED
    """See the run's ``error``."""
    INTERRUPTED = runs_pb2.RUN_STATE_INTERRUPTED
    """The server stopped while the run was queued or running."""

    @property
    def ended(self) -> bool:
        """Whether the run has stopped for good (any state but queued and running)."""
        return self not in (RunState.QUEUED, RunState.RUNNING)


@dataclass(frozen=True)
class CurvePoint:
    """The return of one episode (1-based), mean and standard deviation over repeats."""

    episode: int
    mean: float
    std: float
    """The sample standard deviation over repeats (0 for one repeat)."""


@dataclass(frozen=True)
class TaskCurve:
    """The learning curve of one task of a run."""

    points: tuple[CurvePoint, ...]
    optimal_return: float | None
    """The mean over repeats of the optimal return; set when the run ends."""
    components: tuple[tuple[int, ...], ...]
    """Per repeat, the components (1 to 9) of the task it learnt (random tasks
    differ by repeat); set when the run ends."""

    @staticmethod
    def _from_proto(message: runs_pb2.TaskCurve) -> TaskCurve:
        return TaskCurve(
            tuple(CurvePoint(p.episode, p.mean, p.std) for p in message.points),
            message.optimal_return if message.HasField("optimal_return") else None,
            tuple(tuple(c.components) for c in message.components),
        )


def _time(message: runs_pb2.Run, name: str) -> datetime | None:
    if not message.HasField(name):
        return None
    stamp: datetime = getattr(message, name).ToDatetime()
    return stamp


@dataclass(frozen=True)
class Run:
    """A run's record: its definition, state, curves and timings."""

    id: str
    """The server's id of the run."""
    spec: RunSpec
    """The spec as the run executes it, every default filled in."""
    state: RunState
    """Where it is: ``state.ended`` once it has stopped."""
    queue_position: int
    """While queued: 1 for the next run to start."""
    tasks: tuple[TaskCurve, ...]
    """One per task begun."""
    optimal_return: float | None
    """The mean of the tasks' optimal returns, once the run has ended."""
    domain_version: int | None
    """The version of the stored prior the run read, for a stored prior."""
    created: datetime | None
    """When it was queued (UTC)."""
    started: datetime | None
    """When it began learning, if it has."""
    finished: datetime | None
    """When it ended, if it has."""
    steps: int
    """Environment steps taken."""
    error: str
    """Why a failed run failed."""

    @staticmethod
    def _from_proto(message: runs_pb2.Run) -> Run:
        return Run(
            id=message.id,
            spec=RunSpec._from_proto(message.spec),
            state=RunState(message.state),
            queue_position=message.queue_position,
            tasks=tuple(TaskCurve._from_proto(t) for t in message.tasks),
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
    """One progress event of a watched run; the last is its final state.

    A live run sends one when its state changes, when a task ends, and at
    most every 100 ms in between; a slow watcher sees the latest.
    """

    run_id: str
    state: RunState
    queue_position: int
    """While queued: 1 for the next run to start."""
    task: int
    """The task reached, from 0."""
    episode: int
    """The task's episodes done, from 1."""
    mean_return: float
    """The last episode's return, mean over repeats."""
    std_return: float
    """Its standard deviation over repeats."""
    steps: int
    """Environment steps taken so far."""
    steps_per_second: float
    """Over the time the run has been running."""
    error: str
    """Why a failed run failed."""

    @staticmethod
    def _from_proto(message: runs_pb2.RunEvent) -> RunEvent:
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
