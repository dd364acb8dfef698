from . import learning_pb2 as _learning_pb2
from . import priors_pb2 as _priors_pb2
from . import types_pb2 as _types_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class SessionRequest(_message.Message):
    __slots__ = ("open", "step", "close", "steps")
    OPEN_FIELD_NUMBER: _ClassVar[int]
    STEP_FIELD_NUMBER: _ClassVar[int]
    CLOSE_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    open: SessionOpen
    step: SessionStep
    close: SessionClose
    steps: SessionSteps
    def __init__(self, open: _Optional[_Union[SessionOpen, _Mapping]] = ..., step: _Optional[_Union[SessionStep, _Mapping]] = ..., close: _Optional[_Union[SessionClose, _Mapping]] = ..., steps: _Optional[_Union[SessionSteps, _Mapping]] = ...) -> None: ...

class SessionOpen(_message.Message):
    __slots__ = ("domain", "settings", "seed", "commit", "policy_id", "weight", "label", "environments", "commit_rule")
    DOMAIN_FIELD_NUMBER: _ClassVar[int]
    SETTINGS_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    COMMIT_FIELD_NUMBER: _ClassVar[int]
    POLICY_ID_FIELD_NUMBER: _ClassVar[int]
    WEIGHT_FIELD_NUMBER: _ClassVar[int]
    LABEL_FIELD_NUMBER: _ClassVar[int]
    ENVIRONMENTS_FIELD_NUMBER: _ClassVar[int]
    COMMIT_RULE_FIELD_NUMBER: _ClassVar[int]
    domain: str
    settings: _learning_pb2.LearnerSettings
    seed: int
    commit: bool
    policy_id: str
    weight: float
    label: str
    environments: int
    commit_rule: CommitRule
    def __init__(self, domain: _Optional[str] = ..., settings: _Optional[_Union[_learning_pb2.LearnerSettings, _Mapping]] = ..., seed: _Optional[int] = ..., commit: _Optional[bool] = ..., policy_id: _Optional[str] = ..., weight: _Optional[float] = ..., label: _Optional[str] = ..., environments: _Optional[int] = ..., commit_rule: _Optional[_Union[CommitRule, _Mapping]] = ...) -> None: ...

class CommitRule(_message.Message):
    __slots__ = ("min_visits", "decided")
    MIN_VISITS_FIELD_NUMBER: _ClassVar[int]
    DECIDED_FIELD_NUMBER: _ClassVar[int]
    min_visits: int
    decided: bool
    def __init__(self, min_visits: _Optional[int] = ..., decided: _Optional[bool] = ...) -> None: ...

class SessionStep(_message.Message):
    __slots__ = ("state", "observation", "reward", "terminal", "allowed", "truncated")
    STATE_FIELD_NUMBER: _ClassVar[int]
    OBSERVATION_FIELD_NUMBER: _ClassVar[int]
    REWARD_FIELD_NUMBER: _ClassVar[int]
    TERMINAL_FIELD_NUMBER: _ClassVar[int]
    ALLOWED_FIELD_NUMBER: _ClassVar[int]
    TRUNCATED_FIELD_NUMBER: _ClassVar[int]
    state: _types_pb2.Key
    observation: _types_pb2.Key
    reward: float
    terminal: bool
    allowed: _containers.RepeatedScalarFieldContainer[bool]
    truncated: bool
    def __init__(self, state: _Optional[_Union[_types_pb2.Key, _Mapping]] = ..., observation: _Optional[_Union[_types_pb2.Key, _Mapping]] = ..., reward: _Optional[float] = ..., terminal: _Optional[bool] = ..., allowed: _Optional[_Iterable[bool]] = ..., truncated: _Optional[bool] = ...) -> None: ...

class SessionSteps(_message.Message):
    __slots__ = ("environments", "state_width", "states", "observation_width", "observations", "rewards", "terminated", "truncated", "allowed", "with_pmfs")
    ENVIRONMENTS_FIELD_NUMBER: _ClassVar[int]
    STATE_WIDTH_FIELD_NUMBER: _ClassVar[int]
    STATES_FIELD_NUMBER: _ClassVar[int]
    OBSERVATION_WIDTH_FIELD_NUMBER: _ClassVar[int]
    OBSERVATIONS_FIELD_NUMBER: _ClassVar[int]
    REWARDS_FIELD_NUMBER: _ClassVar[int]
    TERMINATED_FIELD_NUMBER: _ClassVar[int]
    TRUNCATED_FIELD_NUMBER: _ClassVar[int]
    ALLOWED_FIELD_NUMBER: _ClassVar[int]
    WITH_PMFS_FIELD_NUMBER: _ClassVar[int]
    environments: _containers.RepeatedScalarFieldContainer[int]
    state_width: int
    states: bytes
    observation_width: int
    observations: bytes
    rewards: bytes
    terminated: bytes
    truncated: bytes
    allowed: bytes
    with_pmfs: bool
    def __init__(self, environments: _Optional[_Iterable[int]] = ..., state_width: _Optional[int] = ..., states: _Optional[bytes] = ..., observation_width: _Optional[int] = ..., observations: _Optional[bytes] = ..., rewards: _Optional[bytes] = ..., terminated: _Optional[bytes] = ..., truncated: _Optional[bytes] = ..., allowed: _Optional[bytes] = ..., with_pmfs: _Optional[bool] = ...) -> None: ...

class SessionClose(_message.Message):
    __slots__ = ("return_policy",)
    RETURN_POLICY_FIELD_NUMBER: _ClassVar[int]
    return_policy: bool
    def __init__(self, return_policy: _Optional[bool] = ...) -> None: ...

class SessionResponse(_message.Message):
    __slots__ = ("opened", "action", "episode", "closed", "actions")
    OPENED_FIELD_NUMBER: _ClassVar[int]
    ACTION_FIELD_NUMBER: _ClassVar[int]
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    CLOSED_FIELD_NUMBER: _ClassVar[int]
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    opened: SessionOpened
    action: SessionAction
    episode: SessionEpisode
    closed: SessionClosed
    actions: SessionActions
    def __init__(self, opened: _Optional[_Union[SessionOpened, _Mapping]] = ..., action: _Optional[_Union[SessionAction, _Mapping]] = ..., episode: _Optional[_Union[SessionEpisode, _Mapping]] = ..., closed: _Optional[_Union[SessionClosed, _Mapping]] = ..., actions: _Optional[_Union[SessionActions, _Mapping]] = ...) -> None: ...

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

class SessionActions(_message.Message):
    __slots__ = ("actions", "pmfs", "episodes")
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    PMFS_FIELD_NUMBER: _ClassVar[int]
    EPISODES_FIELD_NUMBER: _ClassVar[int]
    actions: bytes
    pmfs: bytes
    episodes: _containers.RepeatedCompositeFieldContainer[SessionEpisode]
    def __init__(self, actions: _Optional[bytes] = ..., pmfs: _Optional[bytes] = ..., episodes: _Optional[_Iterable[_Union[SessionEpisode, _Mapping]]] = ...) -> None: ...

class SessionEpisode(_message.Message):
    __slots__ = ("episode", "total_reward", "steps", "environment", "truncated")
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    TOTAL_REWARD_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    ENVIRONMENT_FIELD_NUMBER: _ClassVar[int]
    TRUNCATED_FIELD_NUMBER: _ClassVar[int]
    episode: int
    total_reward: float
    steps: int
    environment: int
    truncated: bool
    def __init__(self, episode: _Optional[int] = ..., total_reward: _Optional[float] = ..., steps: _Optional[int] = ..., environment: _Optional[int] = ..., truncated: _Optional[bool] = ...) -> None: ...

class SessionClosed(_message.Message):
    __slots__ = ("session_id", "steps", "episodes", "states", "commit", "policy", "commit_refused")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    EPISODES_FIELD_NUMBER: _ClassVar[int]
    STATES_FIELD_NUMBER: _ClassVar[int]
    COMMIT_FIELD_NUMBER: _ClassVar[int]
    POLICY_FIELD_NUMBER: _ClassVar[int]
    COMMIT_REFUSED_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    steps: int
    episodes: int
    states: int
    commit: SessionCommit
    policy: _containers.RepeatedCompositeFieldContainer[_priors_pb2.PolicyEntry]
    commit_refused: str
    def __init__(self, session_id: _Optional[str] = ..., steps: _Optional[int] = ..., episodes: _Optional[int] = ..., states: _Optional[int] = ..., commit: _Optional[_Union[SessionCommit, _Mapping]] = ..., policy: _Optional[_Iterable[_Union[_priors_pb2.PolicyEntry, _Mapping]]] = ..., commit_refused: _Optional[str] = ...) -> None: ...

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
