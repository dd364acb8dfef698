from . import types_pb2 as _types_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Domain(_message.Message):
    __slots__ = ("name", "actions", "key_kind", "feature_names", "pseudocount", "key_scheme", "description", "version", "policy_count", "key_count", "key_width")
    NAME_FIELD_NUMBER: _ClassVar[int]
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    KEY_KIND_FIELD_NUMBER: _ClassVar[int]
    FEATURE_NAMES_FIELD_NUMBER: _ClassVar[int]
    PSEUDOCOUNT_FIELD_NUMBER: _ClassVar[int]
    KEY_SCHEME_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTION_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    POLICY_COUNT_FIELD_NUMBER: _ClassVar[int]
    KEY_COUNT_FIELD_NUMBER: _ClassVar[int]
    KEY_WIDTH_FIELD_NUMBER: _ClassVar[int]
    name: str
    actions: _containers.RepeatedScalarFieldContainer[str]
    key_kind: _types_pb2.KeyKind
    feature_names: _containers.RepeatedScalarFieldContainer[str]
    pseudocount: float
    key_scheme: str
    description: str
    version: int
    policy_count: int
    key_count: int
    key_width: int
    def __init__(self, name: _Optional[str] = ..., actions: _Optional[_Iterable[str]] = ..., key_kind: _Optional[_Union[_types_pb2.KeyKind, str]] = ..., feature_names: _Optional[_Iterable[str]] = ..., pseudocount: _Optional[float] = ..., key_scheme: _Optional[str] = ..., description: _Optional[str] = ..., version: _Optional[int] = ..., policy_count: _Optional[int] = ..., key_count: _Optional[int] = ..., key_width: _Optional[int] = ...) -> None: ...

class CreateDomainRequest(_message.Message):
    __slots__ = ("domain",)
    DOMAIN_FIELD_NUMBER: _ClassVar[int]
    domain: Domain
    def __init__(self, domain: _Optional[_Union[Domain, _Mapping]] = ...) -> None: ...

class GetDomainRequest(_message.Message):
    __slots__ = ("name",)
    NAME_FIELD_NUMBER: _ClassVar[int]
    name: str
    def __init__(self, name: _Optional[str] = ...) -> None: ...

class ListDomainsRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ListDomainsResponse(_message.Message):
    __slots__ = ("domains",)
    DOMAINS_FIELD_NUMBER: _ClassVar[int]
    domains: _containers.RepeatedCompositeFieldContainer[Domain]
    def __init__(self, domains: _Optional[_Iterable[_Union[Domain, _Mapping]]] = ...) -> None: ...

class DeleteDomainRequest(_message.Message):
    __slots__ = ("name",)
    NAME_FIELD_NUMBER: _ClassVar[int]
    name: str
    def __init__(self, name: _Optional[str] = ...) -> None: ...

class DeleteDomainResponse(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class AnalyzeFeaturesRequest(_message.Message):
    __slots__ = ("domain", "threshold")
    DOMAIN_FIELD_NUMBER: _ClassVar[int]
    THRESHOLD_FIELD_NUMBER: _ClassVar[int]
    domain: str
    threshold: float
    def __init__(self, domain: _Optional[str] = ..., threshold: _Optional[float] = ...) -> None: ...

class FeatureScore(_message.Message):
    __slots__ = ("name", "entropy_without", "delta", "kept")
    NAME_FIELD_NUMBER: _ClassVar[int]
    ENTROPY_WITHOUT_FIELD_NUMBER: _ClassVar[int]
    DELTA_FIELD_NUMBER: _ClassVar[int]
    KEPT_FIELD_NUMBER: _ClassVar[int]
    name: str
    entropy_without: float
    delta: float
    kept: bool
    def __init__(self, name: _Optional[str] = ..., entropy_without: _Optional[float] = ..., delta: _Optional[float] = ..., kept: _Optional[bool] = ...) -> None: ...

class AnalyzeFeaturesResponse(_message.Message):
    __slots__ = ("version", "entropy", "features", "threshold")
    VERSION_FIELD_NUMBER: _ClassVar[int]
    ENTROPY_FIELD_NUMBER: _ClassVar[int]
    FEATURES_FIELD_NUMBER: _ClassVar[int]
    THRESHOLD_FIELD_NUMBER: _ClassVar[int]
    version: int
    entropy: float
    features: _containers.RepeatedCompositeFieldContainer[FeatureScore]
    threshold: float
    def __init__(self, version: _Optional[int] = ..., entropy: _Optional[float] = ..., features: _Optional[_Iterable[_Union[FeatureScore, _Mapping]]] = ..., threshold: _Optional[float] = ...) -> None: ...
