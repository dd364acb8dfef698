"""Python client of the action-priors gRPC service.

Action priors are Dirichlet distributions over a domain's actions at each
state (or observation) key, counted from the policies of tasks solved
before; exploring with them (epsilon-QSAP) makes a new task of the same
domain cheaper to learn:

    from action_priors import Client

    with Client() as client:  # $ACTION_PRIORS_SERVER, else 127.0.0.1:50051
        client.create_domain("grid", ["up", "down", "left", "right"])
        client.submit_policy("grid", "task-1", best_actions={(0, 0): [1], (0, 1): [1, 3]})
        print(client.get_priors("grid", [(0, 0)]).probabilities)

- Domains and priors: ``Client.create_domain``, ``Client.submit_policy``,
  ``Client.submit_trajectory``, ``Client.get_priors``, ``Client.explore``;
  ``Explorer`` draws exploration locally from a snapshot.
- Sessions learn with the server's epsilon-QSAP against environments
  stepped here: ``Client.session``, ``Client.vector_session``, or
  ``Client.learn`` over a Gymnasium environment.
- Runs learn the paper's factory domains on the server: ``Client.start_run``
  with a ``RunSpec``'s fields, then ``Client.watch_run``.
- Every call the server refuses raises an ``ActionPriorsError`` subclass
  named after its gRPC code (``NotFound``, ``InvalidArgument``, ...).
- ``action_priors.local.local_server`` starts a server binary on this
  machine, for tests and notebooks.

The type aliases: ``KeyLike`` is a key, an int or a sequence of 1 to 64 ints;
``Schedule`` a value per episode, ``Constant``, ``Exponential``, ``Linear``
or a bare float; ``Environment`` (``"fixed"``, ``"modified"``), ``HandPrior``
(``"uniform"``, ``"expert"``, ``"incorrect"``) and ``Accumulate``
(``"solved"``, ``"learned"``) are the string choices of a ``RunSpec``.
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
from .explorer import Explorer, PriorSource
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
from .runs import (
    Accumulate,
    CurvePoint,
    Environment,
    HandPrior,
    Run,
    RunEvent,
    RunSpec,
    RunState,
    StoredPrior,
    TaskCurve,
)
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
    "Accumulate",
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
    "Environment",
    "Episode",
    "Exploration",
    "ExplorationDraw",
    "ExplorationStrategy",
    "Explorer",
    "Exponential",
    "FailedPrecondition",
    "FeatureAnalysis",
    "FeatureScore",
    "HandPrior",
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
    "PriorSource",
    "Resource",
    "ResourceExhausted",
    "Run",
    "RunEvent",
    "RunSpec",
    "RunState",
    "Schedule",
    "Session",
    "SessionClosedError",
    "SessionSummary",
    "StoredPrior",
    "SubmitResult",
    "TaskCurve",
    "TieBreak",
    "TrajectoryNormalisation",
    "Unauthenticated",
    "Unavailable",
    "VectorSession",
]
