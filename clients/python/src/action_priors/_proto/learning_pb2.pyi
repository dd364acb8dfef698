from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class TieBreak(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    TIE_BREAK_UNSPECIFIED: _ClassVar[TieBreak]
    TIE_BREAK_UNIFORM: _ClassVar[TieBreak]
    TIE_BREAK_PRIOR: _ClassVar[TieBreak]

class ExplorationDraw(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    EXPLORATION_DRAW_UNSPECIFIED: _ClassVar[ExplorationDraw]
    EXPLORATION_DRAW_MEAN: _ClassVar[ExplorationDraw]
    EXPLORATION_DRAW_DIRICHLET: _ClassVar[ExplorationDraw]

class Exploration(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    EXPLORATION_UNSPECIFIED: _ClassVar[Exploration]
    EXPLORATION_PAPER: _ClassVar[Exploration]
    EXPLORATION_TRUST: _ClassVar[Exploration]
    EXPLORATION_POOLED: _ClassVar[Exploration]
    EXPLORATION_GUARDED: _ClassVar[Exploration]
    EXPLORATION_LAPSE: _ClassVar[Exploration]
    EXPLORATION_WATCHFUL: _ClassVar[Exploration]
    EXPLORATION_FADE: _ClassVar[Exploration]
    EXPLORATION_WARY: _ClassVar[Exploration]
    EXPLORATION_SHAPED: _ClassVar[Exploration]
    EXPLORATION_WARY_SHAPED: _ClassVar[Exploration]
    EXPLORATION_WARY_BACKED_SHAPED: _ClassVar[Exploration]
    EXPLORATION_BOLTZMANN: _ClassVar[Exploration]
TIE_BREAK_UNSPECIFIED: TieBreak
TIE_BREAK_UNIFORM: TieBreak
TIE_BREAK_PRIOR: TieBreak
EXPLORATION_DRAW_UNSPECIFIED: ExplorationDraw
EXPLORATION_DRAW_MEAN: ExplorationDraw
EXPLORATION_DRAW_DIRICHLET: ExplorationDraw
EXPLORATION_UNSPECIFIED: Exploration
EXPLORATION_PAPER: Exploration
EXPLORATION_TRUST: Exploration
EXPLORATION_POOLED: Exploration
EXPLORATION_GUARDED: Exploration
EXPLORATION_LAPSE: Exploration
EXPLORATION_WATCHFUL: Exploration
EXPLORATION_FADE: Exploration
EXPLORATION_WARY: Exploration
EXPLORATION_SHAPED: Exploration
EXPLORATION_WARY_SHAPED: Exploration
EXPLORATION_WARY_BACKED_SHAPED: Exploration
EXPLORATION_BOLTZMANN: Exploration

class LearnerSettings(_message.Message):
    __slots__ = ("epsilon", "learning_rate", "gamma", "initial_q", "tie_break", "draw", "exploration")
    EPSILON_FIELD_NUMBER: _ClassVar[int]
    LEARNING_RATE_FIELD_NUMBER: _ClassVar[int]
    GAMMA_FIELD_NUMBER: _ClassVar[int]
    INITIAL_Q_FIELD_NUMBER: _ClassVar[int]
    TIE_BREAK_FIELD_NUMBER: _ClassVar[int]
    DRAW_FIELD_NUMBER: _ClassVar[int]
    EXPLORATION_FIELD_NUMBER: _ClassVar[int]
    epsilon: Schedule
    learning_rate: Schedule
    gamma: float
    initial_q: float
    tie_break: TieBreak
    draw: ExplorationDraw
    exploration: Exploration
    def __init__(self, epsilon: _Optional[_Union[Schedule, _Mapping]] = ..., learning_rate: _Optional[_Union[Schedule, _Mapping]] = ..., gamma: _Optional[float] = ..., initial_q: _Optional[float] = ..., tie_break: _Optional[_Union[TieBreak, str]] = ..., draw: _Optional[_Union[ExplorationDraw, str]] = ..., exploration: _Optional[_Union[Exploration, str]] = ...) -> None: ...

class Schedule(_message.Message):
    __slots__ = ("constant", "exponential", "linear")
    CONSTANT_FIELD_NUMBER: _ClassVar[int]
    EXPONENTIAL_FIELD_NUMBER: _ClassVar[int]
    LINEAR_FIELD_NUMBER: _ClassVar[int]
    constant: float
    exponential: ExponentialSchedule
    linear: LinearSchedule
    def __init__(self, constant: _Optional[float] = ..., exponential: _Optional[_Union[ExponentialSchedule, _Mapping]] = ..., linear: _Optional[_Union[LinearSchedule, _Mapping]] = ...) -> None: ...

class ExponentialSchedule(_message.Message):
    __slots__ = ("start", "decay", "floor")
    START_FIELD_NUMBER: _ClassVar[int]
    DECAY_FIELD_NUMBER: _ClassVar[int]
    FLOOR_FIELD_NUMBER: _ClassVar[int]
    start: float
    decay: float
    floor: float
    def __init__(self, start: _Optional[float] = ..., decay: _Optional[float] = ..., floor: _Optional[float] = ...) -> None: ...

class LinearSchedule(_message.Message):
    __slots__ = ("start", "end", "episodes")
    START_FIELD_NUMBER: _ClassVar[int]
    END_FIELD_NUMBER: _ClassVar[int]
    EPISODES_FIELD_NUMBER: _ClassVar[int]
    start: float
    end: float
    episodes: int
    def __init__(self, start: _Optional[float] = ..., end: _Optional[float] = ..., episodes: _Optional[int] = ...) -> None: ...
