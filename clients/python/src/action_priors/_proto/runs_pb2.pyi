import datetime

from . import learning_pb2 as _learning_pb2
from google.protobuf import timestamp_pb2 as _timestamp_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Environment(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    ENVIRONMENT_UNSPECIFIED: _ClassVar[Environment]
    ENVIRONMENT_FIXED: _ClassVar[Environment]
    ENVIRONMENT_MODIFIED: _ClassVar[Environment]

class PriorKind(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    PRIOR_KIND_UNSPECIFIED: _ClassVar[PriorKind]
    PRIOR_KIND_UNIFORM: _ClassVar[PriorKind]
    PRIOR_KIND_STORED: _ClassVar[PriorKind]
    PRIOR_KIND_EXPERT: _ClassVar[PriorKind]
    PRIOR_KIND_INCORRECT: _ClassVar[PriorKind]

class Accumulate(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    ACCUMULATE_UNSPECIFIED: _ClassVar[Accumulate]
    ACCUMULATE_SOLVED: _ClassVar[Accumulate]
    ACCUMULATE_LEARNED: _ClassVar[Accumulate]

class RunState(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    RUN_STATE_UNSPECIFIED: _ClassVar[RunState]
    RUN_STATE_QUEUED: _ClassVar[RunState]
    RUN_STATE_RUNNING: _ClassVar[RunState]
    RUN_STATE_FINISHED: _ClassVar[RunState]
    RUN_STATE_CANCELLED: _ClassVar[RunState]
    RUN_STATE_FAILED: _ClassVar[RunState]
    RUN_STATE_INTERRUPTED: _ClassVar[RunState]
ENVIRONMENT_UNSPECIFIED: Environment
ENVIRONMENT_FIXED: Environment
ENVIRONMENT_MODIFIED: Environment
PRIOR_KIND_UNSPECIFIED: PriorKind
PRIOR_KIND_UNIFORM: PriorKind
PRIOR_KIND_STORED: PriorKind
PRIOR_KIND_EXPERT: PriorKind
PRIOR_KIND_INCORRECT: PriorKind
ACCUMULATE_UNSPECIFIED: Accumulate
ACCUMULATE_SOLVED: Accumulate
ACCUMULATE_LEARNED: Accumulate
RUN_STATE_UNSPECIFIED: RunState
RUN_STATE_QUEUED: RunState
RUN_STATE_RUNNING: RunState
RUN_STATE_FINISHED: RunState
RUN_STATE_CANCELLED: RunState
RUN_STATE_FAILED: RunState
RUN_STATE_INTERRUPTED: RunState

class TaskComponents(_message.Message):
    __slots__ = ("components",)
    COMPONENTS_FIELD_NUMBER: _ClassVar[int]
    components: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, components: _Optional[_Iterable[int]] = ...) -> None: ...

class TaskChoice(_message.Message):
    __slots__ = ("components", "random_size")
    COMPONENTS_FIELD_NUMBER: _ClassVar[int]
    RANDOM_SIZE_FIELD_NUMBER: _ClassVar[int]
    components: TaskComponents
    random_size: int
    def __init__(self, components: _Optional[_Union[TaskComponents, _Mapping]] = ..., random_size: _Optional[int] = ...) -> None: ...

class PriorChoice(_message.Message):
    __slots__ = ("kind", "domain", "key_scheme")
    KIND_FIELD_NUMBER: _ClassVar[int]
    DOMAIN_FIELD_NUMBER: _ClassVar[int]
    KEY_SCHEME_FIELD_NUMBER: _ClassVar[int]
    kind: PriorKind
    domain: str
    key_scheme: str
    def __init__(self, kind: _Optional[_Union[PriorKind, str]] = ..., domain: _Optional[str] = ..., key_scheme: _Optional[str] = ...) -> None: ...

class RunSpec(_message.Message):
    __slots__ = ("environment", "task", "prior", "episodes", "repeats", "tasks", "lifelong", "accumulate", "learner", "step_cap", "seed", "contribute_to", "request_id", "hand_weight", "pseudocount")
    ENVIRONMENT_FIELD_NUMBER: _ClassVar[int]
    TASK_FIELD_NUMBER: _ClassVar[int]
    PRIOR_FIELD_NUMBER: _ClassVar[int]
    EPISODES_FIELD_NUMBER: _ClassVar[int]
    REPEATS_FIELD_NUMBER: _ClassVar[int]
    TASKS_FIELD_NUMBER: _ClassVar[int]
    LIFELONG_FIELD_NUMBER: _ClassVar[int]
    ACCUMULATE_FIELD_NUMBER: _ClassVar[int]
    LEARNER_FIELD_NUMBER: _ClassVar[int]
    STEP_CAP_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    CONTRIBUTE_TO_FIELD_NUMBER: _ClassVar[int]
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    HAND_WEIGHT_FIELD_NUMBER: _ClassVar[int]
    PSEUDOCOUNT_FIELD_NUMBER: _ClassVar[int]
    environment: Environment
    task: TaskChoice
    prior: PriorChoice
    episodes: int
    repeats: int
    tasks: int
    lifelong: bool
    accumulate: Accumulate
    learner: _learning_pb2.LearnerSettings
    step_cap: int
    seed: int
    contribute_to: str
    request_id: str
    hand_weight: float
    pseudocount: float
    def __init__(self, environment: _Optional[_Union[Environment, str]] = ..., task: _Optional[_Union[TaskChoice, _Mapping]] = ..., prior: _Optional[_Union[PriorChoice, _Mapping]] = ..., episodes: _Optional[int] = ..., repeats: _Optional[int] = ..., tasks: _Optional[int] = ..., lifelong: _Optional[bool] = ..., accumulate: _Optional[_Union[Accumulate, str]] = ..., learner: _Optional[_Union[_learning_pb2.LearnerSettings, _Mapping]] = ..., step_cap: _Optional[int] = ..., seed: _Optional[int] = ..., contribute_to: _Optional[str] = ..., request_id: _Optional[str] = ..., hand_weight: _Optional[float] = ..., pseudocount: _Optional[float] = ...) -> None: ...

class CurvePoint(_message.Message):
    __slots__ = ("episode", "mean", "std")
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    MEAN_FIELD_NUMBER: _ClassVar[int]
    STD_FIELD_NUMBER: _ClassVar[int]
    episode: int
    mean: float
    std: float
    def __init__(self, episode: _Optional[int] = ..., mean: _Optional[float] = ..., std: _Optional[float] = ...) -> None: ...

class TaskCurve(_message.Message):
    __slots__ = ("points", "optimal_return", "components")
    POINTS_FIELD_NUMBER: _ClassVar[int]
    OPTIMAL_RETURN_FIELD_NUMBER: _ClassVar[int]
    COMPONENTS_FIELD_NUMBER: _ClassVar[int]
    points: _containers.RepeatedCompositeFieldContainer[CurvePoint]
    optimal_return: float
    components: _containers.RepeatedCompositeFieldContainer[TaskComponents]
    def __init__(self, points: _Optional[_Iterable[_Union[CurvePoint, _Mapping]]] = ..., optimal_return: _Optional[float] = ..., components: _Optional[_Iterable[_Union[TaskComponents, _Mapping]]] = ...) -> None: ...

class Run(_message.Message):
    __slots__ = ("id", "spec", "state", "queue_position", "tasks", "optimal_return", "domain_version", "created", "started", "finished", "steps", "error")
    ID_FIELD_NUMBER: _ClassVar[int]
    SPEC_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    QUEUE_POSITION_FIELD_NUMBER: _ClassVar[int]
    TASKS_FIELD_NUMBER: _ClassVar[int]
    OPTIMAL_RETURN_FIELD_NUMBER: _ClassVar[int]
    DOMAIN_VERSION_FIELD_NUMBER: _ClassVar[int]
    CREATED_FIELD_NUMBER: _ClassVar[int]
    STARTED_FIELD_NUMBER: _ClassVar[int]
    FINISHED_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    id: str
    spec: RunSpec
    state: RunState
    queue_position: int
    tasks: _containers.RepeatedCompositeFieldContainer[TaskCurve]
    optimal_return: float
    domain_version: int
    created: _timestamp_pb2.Timestamp
    started: _timestamp_pb2.Timestamp
    finished: _timestamp_pb2.Timestamp
    steps: int
    error: str
    def __init__(self, id: _Optional[str] = ..., spec: _Optional[_Union[RunSpec, _Mapping]] = ..., state: _Optional[_Union[RunState, str]] = ..., queue_position: _Optional[int] = ..., tasks: _Optional[_Iterable[_Union[TaskCurve, _Mapping]]] = ..., optimal_return: _Optional[float] = ..., domain_version: _Optional[int] = ..., created: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., started: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., finished: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., steps: _Optional[int] = ..., error: _Optional[str] = ...) -> None: ...

class RunEvent(_message.Message):
    __slots__ = ("run_id", "state", "queue_position", "task", "episode", "mean_return", "std_return", "steps", "steps_per_second", "error")
    RUN_ID_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    QUEUE_POSITION_FIELD_NUMBER: _ClassVar[int]
    TASK_FIELD_NUMBER: _ClassVar[int]
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    MEAN_RETURN_FIELD_NUMBER: _ClassVar[int]
    STD_RETURN_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    STEPS_PER_SECOND_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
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
    def __init__(self, run_id: _Optional[str] = ..., state: _Optional[_Union[RunState, str]] = ..., queue_position: _Optional[int] = ..., task: _Optional[int] = ..., episode: _Optional[int] = ..., mean_return: _Optional[float] = ..., std_return: _Optional[float] = ..., steps: _Optional[int] = ..., steps_per_second: _Optional[float] = ..., error: _Optional[str] = ...) -> None: ...

class WatchRunRequest(_message.Message):
    __slots__ = ("id",)
    ID_FIELD_NUMBER: _ClassVar[int]
    id: str
    def __init__(self, id: _Optional[str] = ...) -> None: ...

class GetRunRequest(_message.Message):
    __slots__ = ("id",)
    ID_FIELD_NUMBER: _ClassVar[int]
    id: str
    def __init__(self, id: _Optional[str] = ...) -> None: ...

class ListRunsRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ListRunsResponse(_message.Message):
    __slots__ = ("runs",)
    RUNS_FIELD_NUMBER: _ClassVar[int]
    runs: _containers.RepeatedCompositeFieldContainer[Run]
    def __init__(self, runs: _Optional[_Iterable[_Union[Run, _Mapping]]] = ...) -> None: ...

class CancelRunRequest(_message.Message):
    __slots__ = ("id",)
    ID_FIELD_NUMBER: _ClassVar[int]
    id: str
    def __init__(self, id: _Optional[str] = ...) -> None: ...
