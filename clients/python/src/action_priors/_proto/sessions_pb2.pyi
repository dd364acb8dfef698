from . import learning_pb2 as _learning_pb2
from . import types_pb2 as _types_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class SessionRequest(_message.Message):
    __slots__ = ("open", "step", "close")
    OPEN_FIELD_NUMBER: _ClassVar[int]
    STEP_FIELD_NUMBER: _ClassVar[int]
    CLOSE_FIELD_NUMBER: _ClassVar[int]
    open: SessionOpen
    step: SessionStep
    close: SessionClose
    def __init__(self, open: _Optional[_Union[SessionOpen, _Mapping]] = ..., step: _Optional[_Union[SessionStep, _Mapping]] = ..., close: _Optional[_Union[SessionClose, _Mapping]] = ...) -> None: ...

class SessionOpen(_message.Message):
    __slots__ = ("domain", "settings", "seed", "commit", "policy_id", "weight", "label")
    DOMAIN_FIELD_NUMBER: _ClassVar[int]
    SETTINGS_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    COMMIT_FIELD_NUMBER: _ClassVar[int]
    POLICY_ID_FIELD_NUMBER: _ClassVar[int]
    WEIGHT_FIELD_NUMBER: _ClassVar[int]
    LABEL_FIELD_NUMBER: _ClassVar[int]
    domain: str
    settings: _learning_pb2.LearnerSettings
    seed: int
    commit: bool
    policy_id: str
    weight: float
    label: str
    def __init__(self, domain: _Optional[str] = ..., settings: _Optional[_Union[_learning_pb2.LearnerSettings, _Mapping]] = ..., seed: _Optional[int] = ..., commit: _Optional[bool] = ..., policy_id: _Optional[str] = ..., weight: _Optional[float] = ..., label: _Optional[str] = ...) -> None: ...

class SessionStep(_message.Message):
    __slots__ = ("state", "observation", "reward", "terminal", "allowed")
    STATE_FIELD_NUMBER: _ClassVar[int]
    OBSERVATION_FIELD_NUMBER: _ClassVar[int]
    REWARD_FIELD_NUMBER: _ClassVar[int]
    TERMINAL_FIELD_NUMBER: _ClassVar[int]
    ALLOWED_FIELD_NUMBER: _ClassVar[int]
    state: _types_pb2.Key
    observation: _types_pb2.Key
    reward: float
    terminal: bool
    allowed: _containers.RepeatedScalarFieldContainer[bool]
    def __init__(self, state: _Optional[_Union[_types_pb2.Key, _Mapping]] = ..., observation: _Optional[_Union[_types_pb2.Key, _Mapping]] = ..., reward: _Optional[float] = ..., terminal: _Optional[bool] = ..., allowed: _Optional[_Iterable[bool]] = ...) -> None: ...

class SessionClose(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class SessionResponse(_message.Message):
    __slots__ = ("opened", "action", "episode", "closed")
    OPENED_FIELD_NUMBER: _ClassVar[int]
    ACTION_FIELD_NUMBER: _ClassVar[int]
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    CLOSED_FIELD_NUMBER: _ClassVar[int]
    opened: SessionOpened
    action: SessionAction
    episode: SessionEpisode
    closed: SessionClosed
    def __init__(self, opened: _Optional[_Union[SessionOpened, _Mapping]] = ..., action: _Optional[_Union[SessionAction, _Mapping]] = ..., episode: _Optional[_Union[SessionEpisode, _Mapping]] = ..., closed: _Optional[_Union[SessionClosed, _Mapping]] = ...) -> None: ...

class SessionOpened(_message.Message):
    __slots__ = ("session_id", "domain_version", "actions", "seed")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    DOMAIN_VERSION_FIELD_NUMBER: _ClassVar[int]
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    domain_version: int
    actions: _containers.RepeatedScalarFieldContainer[str]
    seed: int
    def __init__(self, session_id: _Optional[str] = ..., domain_version: _Optional[int] = ..., actions: _Optional[_Iterable[str]] = ..., seed: _Optional[int] = ...) -> None: ...

class SessionAction(_message.Message):
    __slots__ = ("action", "pmf")
    ACTION_FIELD_NUMBER: _ClassVar[int]
    PMF_FIELD_NUMBER: _ClassVar[int]
    action: int
    pmf: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, action: _Optional[int] = ..., pmf: _Optional[_Iterable[float]] = ...) -> None: ...

class SessionEpisode(_message.Message):
    __slots__ = ("episode", "total_reward", "steps")
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    TOTAL_REWARD_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    episode: int
    total_reward: float
    steps: int
    def __init__(self, episode: _Optional[int] = ..., total_reward: _Optional[float] = ..., steps: _Optional[int] = ...) -> None: ...

class SessionClosed(_message.Message):
    __slots__ = ("session_id", "steps", "episodes", "states", "commit")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    EPISODES_FIELD_NUMBER: _ClassVar[int]
    STATES_FIELD_NUMBER: _ClassVar[int]
    COMMIT_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    steps: int
    episodes: int
    states: int
    commit: SessionCommit
    def __init__(self, session_id: _Optional[str] = ..., steps: _Optional[int] = ..., episodes: _Optional[int] = ..., states: _Optional[int] = ..., commit: _Optional[_Union[SessionCommit, _Mapping]] = ...) -> None: ...

class SessionCommit(_message.Message):
    __slots__ = ("policy_id", "domain_version", "entries_applied", "duplicate")
    POLICY_ID_FIELD_NUMBER: _ClassVar[int]
    DOMAIN_VERSION_FIELD_NUMBER: _ClassVar[int]
    ENTRIES_APPLIED_FIELD_NUMBER: _ClassVar[int]
    DUPLICATE_FIELD_NUMBER: _ClassVar[int]
    policy_id: str
    domain_version: int
    entries_applied: int
    duplicate: bool
    def __init__(self, policy_id: _Optional[str] = ..., domain_version: _Optional[int] = ..., entries_applied: _Optional[int] = ..., duplicate: _Optional[bool] = ...) -> None: ...
