import datetime

from . import types_pb2 as _types_pb2
from google.protobuf import timestamp_pb2 as _timestamp_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class TrajectoryNormalisation(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    TRAJECTORY_NORMALISATION_UNSPECIFIED: _ClassVar[TrajectoryNormalisation]
    TRAJECTORY_NORMALISATION_PER_OCCURRENCE: _ClassVar[TrajectoryNormalisation]
    TRAJECTORY_NORMALISATION_SPREAD: _ClassVar[TrajectoryNormalisation]
TRAJECTORY_NORMALISATION_UNSPECIFIED: TrajectoryNormalisation
TRAJECTORY_NORMALISATION_PER_OCCURRENCE: TrajectoryNormalisation
TRAJECTORY_NORMALISATION_SPREAD: TrajectoryNormalisation

class PolicyEntry(_message.Message):
    __slots__ = ("key", "best_actions", "q_values")
    KEY_FIELD_NUMBER: _ClassVar[int]
    BEST_ACTIONS_FIELD_NUMBER: _ClassVar[int]
    Q_VALUES_FIELD_NUMBER: _ClassVar[int]
    key: _types_pb2.Key
    best_actions: _containers.RepeatedScalarFieldContainer[int]
    q_values: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, key: _Optional[_Union[_types_pb2.Key, _Mapping]] = ..., best_actions: _Optional[_Iterable[int]] = ..., q_values: _Optional[_Iterable[float]] = ...) -> None: ...

class SubmitPolicyRequest(_message.Message):
    __slots__ = ("domain", "policy_id", "weight", "label", "entries", "tie_tolerance", "key_width", "packed_keys", "packed_best_actions")
    DOMAIN_FIELD_NUMBER: _ClassVar[int]
    POLICY_ID_FIELD_NUMBER: _ClassVar[int]
    WEIGHT_FIELD_NUMBER: _ClassVar[int]
    LABEL_FIELD_NUMBER: _ClassVar[int]
    ENTRIES_FIELD_NUMBER: _ClassVar[int]
    TIE_TOLERANCE_FIELD_NUMBER: _ClassVar[int]
    KEY_WIDTH_FIELD_NUMBER: _ClassVar[int]
    PACKED_KEYS_FIELD_NUMBER: _ClassVar[int]
    PACKED_BEST_ACTIONS_FIELD_NUMBER: _ClassVar[int]
    domain: str
    policy_id: str
    weight: float
    label: str
    entries: _containers.RepeatedCompositeFieldContainer[PolicyEntry]
    tie_tolerance: float
    key_width: int
    packed_keys: bytes
    packed_best_actions: bytes
    def __init__(self, domain: _Optional[str] = ..., policy_id: _Optional[str] = ..., weight: _Optional[float] = ..., label: _Optional[str] = ..., entries: _Optional[_Iterable[_Union[PolicyEntry, _Mapping]]] = ..., tie_tolerance: _Optional[float] = ..., key_width: _Optional[int] = ..., packed_keys: _Optional[bytes] = ..., packed_best_actions: _Optional[bytes] = ...) -> None: ...

class TrajectoryStep(_message.Message):
    __slots__ = ("key", "action")
    KEY_FIELD_NUMBER: _ClassVar[int]
    ACTION_FIELD_NUMBER: _ClassVar[int]
    key: _types_pb2.Key
    action: int
    def __init__(self, key: _Optional[_Union[_types_pb2.Key, _Mapping]] = ..., action: _Optional[int] = ...) -> None: ...

class SubmitTrajectoryRequest(_message.Message):
    __slots__ = ("domain", "trajectory_id", "weight", "label", "steps", "normalisation")
    DOMAIN_FIELD_NUMBER: _ClassVar[int]
    TRAJECTORY_ID_FIELD_NUMBER: _ClassVar[int]
    WEIGHT_FIELD_NUMBER: _ClassVar[int]
    LABEL_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    NORMALISATION_FIELD_NUMBER: _ClassVar[int]
    domain: str
    trajectory_id: str
    weight: float
    label: str
    steps: _containers.RepeatedCompositeFieldContainer[TrajectoryStep]
    normalisation: TrajectoryNormalisation
    def __init__(self, domain: _Optional[str] = ..., trajectory_id: _Optional[str] = ..., weight: _Optional[float] = ..., label: _Optional[str] = ..., steps: _Optional[_Iterable[_Union[TrajectoryStep, _Mapping]]] = ..., normalisation: _Optional[_Union[TrajectoryNormalisation, str]] = ...) -> None: ...

class SubmitPolicyResponse(_message.Message):
    __slots__ = ("domain_version", "entries_applied", "duplicate")
    DOMAIN_VERSION_FIELD_NUMBER: _ClassVar[int]
    ENTRIES_APPLIED_FIELD_NUMBER: _ClassVar[int]
    DUPLICATE_FIELD_NUMBER: _ClassVar[int]
    domain_version: int
    entries_applied: int
    duplicate: bool
    def __init__(self, domain_version: _Optional[int] = ..., entries_applied: _Optional[int] = ..., duplicate: _Optional[bool] = ...) -> None: ...

class RetractPolicyRequest(_message.Message):
    __slots__ = ("domain", "policy_id")
    DOMAIN_FIELD_NUMBER: _ClassVar[int]
    POLICY_ID_FIELD_NUMBER: _ClassVar[int]
    domain: str
    policy_id: str
    def __init__(self, domain: _Optional[str] = ..., policy_id: _Optional[str] = ...) -> None: ...

class RetractPolicyResponse(_message.Message):
    __slots__ = ("domain_version",)
    DOMAIN_VERSION_FIELD_NUMBER: _ClassVar[int]
    domain_version: int
    def __init__(self, domain_version: _Optional[int] = ...) -> None: ...

class ListPoliciesRequest(_message.Message):
    __slots__ = ("domain",)
    DOMAIN_FIELD_NUMBER: _ClassVar[int]
    domain: str
    def __init__(self, domain: _Optional[str] = ...) -> None: ...

class PolicyInfo(_message.Message):
    __slots__ = ("policy_id", "weight", "label", "entry_count", "submitted_at", "retracted")
    POLICY_ID_FIELD_NUMBER: _ClassVar[int]
    WEIGHT_FIELD_NUMBER: _ClassVar[int]
    LABEL_FIELD_NUMBER: _ClassVar[int]
    ENTRY_COUNT_FIELD_NUMBER: _ClassVar[int]
    SUBMITTED_AT_FIELD_NUMBER: _ClassVar[int]
    RETRACTED_FIELD_NUMBER: _ClassVar[int]
    policy_id: str
    weight: float
    label: str
    entry_count: int
    submitted_at: _timestamp_pb2.Timestamp
    retracted: bool
    def __init__(self, policy_id: _Optional[str] = ..., weight: _Optional[float] = ..., label: _Optional[str] = ..., entry_count: _Optional[int] = ..., submitted_at: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., retracted: _Optional[bool] = ...) -> None: ...

class ListPoliciesResponse(_message.Message):
    __slots__ = ("policies",)
    POLICIES_FIELD_NUMBER: _ClassVar[int]
    policies: _containers.RepeatedCompositeFieldContainer[PolicyInfo]
    def __init__(self, policies: _Optional[_Iterable[_Union[PolicyInfo, _Mapping]]] = ...) -> None: ...

class GetPriorsRequest(_message.Message):
    __slots__ = ("domain", "keys", "dirichlet_sample", "seed", "packed", "key_width", "packed_keys")
    DOMAIN_FIELD_NUMBER: _ClassVar[int]
    KEYS_FIELD_NUMBER: _ClassVar[int]
    DIRICHLET_SAMPLE_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    PACKED_FIELD_NUMBER: _ClassVar[int]
    KEY_WIDTH_FIELD_NUMBER: _ClassVar[int]
    PACKED_KEYS_FIELD_NUMBER: _ClassVar[int]
    domain: str
    keys: _containers.RepeatedCompositeFieldContainer[_types_pb2.Key]
    dirichlet_sample: bool
    seed: int
    packed: bool
    key_width: int
    packed_keys: bytes
    def __init__(self, domain: _Optional[str] = ..., keys: _Optional[_Iterable[_Union[_types_pb2.Key, _Mapping]]] = ..., dirichlet_sample: _Optional[bool] = ..., seed: _Optional[int] = ..., packed: _Optional[bool] = ..., key_width: _Optional[int] = ..., packed_keys: _Optional[bytes] = ...) -> None: ...

class GetPriorsResponse(_message.Message):
    __slots__ = ("domain_version", "priors", "packed")
    DOMAIN_VERSION_FIELD_NUMBER: _ClassVar[int]
    PRIORS_FIELD_NUMBER: _ClassVar[int]
    PACKED_FIELD_NUMBER: _ClassVar[int]
    domain_version: int
    priors: _containers.RepeatedCompositeFieldContainer[_types_pb2.Prior]
    packed: PackedPriors
    def __init__(self, domain_version: _Optional[int] = ..., priors: _Optional[_Iterable[_Union[_types_pb2.Prior, _Mapping]]] = ..., packed: _Optional[_Union[PackedPriors, _Mapping]] = ...) -> None: ...

class PackedPriors(_message.Message):
    __slots__ = ("domain_version", "n_actions", "key_width", "keys", "counts", "observed", "samples", "evidence")
    DOMAIN_VERSION_FIELD_NUMBER: _ClassVar[int]
    N_ACTIONS_FIELD_NUMBER: _ClassVar[int]
    KEY_WIDTH_FIELD_NUMBER: _ClassVar[int]
    KEYS_FIELD_NUMBER: _ClassVar[int]
    COUNTS_FIELD_NUMBER: _ClassVar[int]
    OBSERVED_FIELD_NUMBER: _ClassVar[int]
    SAMPLES_FIELD_NUMBER: _ClassVar[int]
    EVIDENCE_FIELD_NUMBER: _ClassVar[int]
    domain_version: int
    n_actions: int
    key_width: int
    keys: bytes
    counts: bytes
    observed: bytes
    samples: bytes
    evidence: bytes
    def __init__(self, domain_version: _Optional[int] = ..., n_actions: _Optional[int] = ..., key_width: _Optional[int] = ..., keys: _Optional[bytes] = ..., counts: _Optional[bytes] = ..., observed: _Optional[bytes] = ..., samples: _Optional[bytes] = ..., evidence: _Optional[bytes] = ...) -> None: ...

class ExploreRequest(_message.Message):
    __slots__ = ("domain", "key", "epsilon", "q_values", "dirichlet_sample", "seed")
    DOMAIN_FIELD_NUMBER: _ClassVar[int]
    KEY_FIELD_NUMBER: _ClassVar[int]
    EPSILON_FIELD_NUMBER: _ClassVar[int]
    Q_VALUES_FIELD_NUMBER: _ClassVar[int]
    DIRICHLET_SAMPLE_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    domain: str
    key: _types_pb2.Key
    epsilon: float
    q_values: _containers.RepeatedScalarFieldContainer[float]
    dirichlet_sample: bool
    seed: int
    def __init__(self, domain: _Optional[str] = ..., key: _Optional[_Union[_types_pb2.Key, _Mapping]] = ..., epsilon: _Optional[float] = ..., q_values: _Optional[_Iterable[float]] = ..., dirichlet_sample: _Optional[bool] = ..., seed: _Optional[int] = ...) -> None: ...

class ExploreResponse(_message.Message):
    __slots__ = ("pmf", "action", "probability", "domain_version")
    PMF_FIELD_NUMBER: _ClassVar[int]
    ACTION_FIELD_NUMBER: _ClassVar[int]
    PROBABILITY_FIELD_NUMBER: _ClassVar[int]
    DOMAIN_VERSION_FIELD_NUMBER: _ClassVar[int]
    pmf: _containers.RepeatedScalarFieldContainer[float]
    action: int
    probability: float
    domain_version: int
    def __init__(self, pmf: _Optional[_Iterable[float]] = ..., action: _Optional[int] = ..., probability: _Optional[float] = ..., domain_version: _Optional[int] = ...) -> None: ...

class ExportPriorsRequest(_message.Message):
    __slots__ = ("domain",)
    DOMAIN_FIELD_NUMBER: _ClassVar[int]
    domain: str
    def __init__(self, domain: _Optional[str] = ...) -> None: ...
