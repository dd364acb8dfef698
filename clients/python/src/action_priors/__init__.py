"""Python client of the action-priors gRPC service.

>>> from action_priors import Client
>>> with Client("127.0.0.1:50051") as client:
...     client.create_domain("grid", ["up", "down", "left", "right"])
...     client.submit_policy("grid", "task-1", best_actions={(0, 0): [1], (0, 1): [1, 3]})
...     client.get_priors("grid", [(0, 0)]).probabilities

Sessions (``Client.session``, ``Client.vector_session``, or ``learn`` over a
Gymnasium environment) learn against environments stepped here;
runs (``Client.start_run``, ``watch_run``, ...) learn the factory domains on
the server.
"""

from .client import Client
from .errors import (
    ActionPriorsError,
    AlreadyExists,
    Cancelled,
    DataLoss,
    FailedPrecondition,
    InvalidArgument,
    NotFound,
    OutOfRange,
    PermissionDenied,
    Resource,
    ResourceExhausted,
    Unauthenticated,
    Unavailable,
)
from .explorer import Explorer
from .models import (
    Constant,
    Domain,
    Exploration,
    ExplorationDraw,
    ExplorationStrategy,
    Exponential,
    FeatureAnalysis,
    FeatureScore,
    KeyKind,
    KeyLike,
    LearnerSettings,
    Linear,
    PolicyInfo,
    PriorArrays,
    Priors,
    Schedule,
    SubmitResult,
    TieBreak,
    TrajectoryNormalisation,
)
from .runs import CurvePoint, Run, RunEvent, RunState, TaskCurve
from .session import (
    Commit,
    CommitRule,
    Episode,
    Session,
    SessionClosedError,
    SessionSummary,
    VectorSession,
)

__all__ = [
    "ActionPriorsError",
    "AlreadyExists",
    "Cancelled",
    "Client",
    "Commit",
    "CommitRule",
    "Constant",
    "CurvePoint",
    "DataLoss",
    "Domain",
    "Episode",
    "Exploration",
    "ExplorationDraw",
    "ExplorationStrategy",
    "Explorer",
    "Exponential",
    "FailedPrecondition",
    "FeatureAnalysis",
    "FeatureScore",
    "InvalidArgument",
    "KeyKind",
    "KeyLike",
    "LearnerSettings",
    "Linear",
    "NotFound",
    "OutOfRange",
    "PermissionDenied",
    "PolicyInfo",
    "PriorArrays",
    "Priors",
    "Resource",
    "ResourceExhausted",
    "Run",
    "RunEvent",
    "RunState",
    "Schedule",
    "Session",
    "SessionClosedError",
    "SessionSummary",
    "SubmitResult",
    "TaskCurve",
    "TieBreak",
    "TrajectoryNormalisation",
    "Unauthenticated",
    "Unavailable",
    "VectorSession",
]
