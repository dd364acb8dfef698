"""Python client of the action-priors gRPC service.

>>> from action_priors import Client
>>> with Client("127.0.0.1:50051") as client:
...     client.create_domain("grid", ["up", "down", "left", "right"])
...     client.submit_policy("grid", "task-1", best_actions={(0, 0): [1], (0, 1): [1, 3]})
...     client.get_priors("grid", [(0, 0)]).probabilities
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
    ResourceExhausted,
    Unauthenticated,
    Unavailable,
)
from .models import (
    Constant,
    Domain,
    Exploration,
    ExplorationDraw,
    Exponential,
    KeyKind,
    KeyLike,
    LearnerSettings,
    Linear,
    PolicyInfo,
    Priors,
    Schedule,
    SubmitResult,
    TieBreak,
)

__all__ = [
    "ActionPriorsError",
    "AlreadyExists",
    "Cancelled",
    "Client",
    "Constant",
    "DataLoss",
    "Domain",
    "Exploration",
    "ExplorationDraw",
    "Exponential",
    "FailedPrecondition",
    "InvalidArgument",
    "KeyKind",
    "KeyLike",
    "LearnerSettings",
    "Linear",
    "NotFound",
    "OutOfRange",
    "PermissionDenied",
    "PolicyInfo",
    "Priors",
    "ResourceExhausted",
    "Schedule",
    "SubmitResult",
    "TieBreak",
    "Unauthenticated",
    "Unavailable",
]
