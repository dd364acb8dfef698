"""The client's value types: plain dataclasses over the API's messages."""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime

import numpy as np
import numpy.typing as npt

from ._proto import domains_pb2, learning_pb2, priors_pb2, types_pb2

__all__ = [
    "Constant",
    "Domain",
    "ExplorationDraw",
    "ExplorationStrategy",
    "Exploration",
    "Exponential",
    "FeatureAnalysis",
    "FeatureScore",
    "KeyKind",
    "KeyLike",
    "LearnerSettings",
    "Linear",
    "PolicyInfo",
    "PriorArrays",
    "Priors",
    "Schedule",
    "SubmitResult",
    "TieBreak",
]

KeyLike = int | Sequence[int]
"""A key: a sequence of 1 to 64 integers (a bare int is a key of one value)."""

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


def key_to_proto(key: KeyLike) -> types_pb2.Key:
    """The Key message of a key given as an int or a sequence of ints (numpy ints too)."""
    values = [key] if isinstance(key, (int, np.integer)) else key
    return types_pb2.Key(values=[int(v) for v in values])


def key_from_proto(key: types_pb2.Key) -> tuple[int, ...]:
    return tuple(key.values)


class KeyKind(enum.IntEnum):
    """Whether a domain's keys identify states or observations of states."""

    STATE = types_pb2.KEY_KIND_STATE
    """A key names a state of one task (its layout's own numbering)."""
    OBSERVATION = types_pb2.KEY_KIND_OBSERVATION
    """A key is what an agent observes, shared across tasks: its values are features."""


@dataclass(frozen=True)
class Domain:
    """A domain: its action names and key space, and (output only) its figures."""

    name: str
    """Lowercase letters, digits, ``.``, ``_`` and ``-``; 1 to 64 characters."""
    actions: tuple[str, ...]
    """The action names, in the order of the action indices 0, 1, ..."""
    key_kind: KeyKind = KeyKind.STATE
    feature_names: tuple[str, ...] = ()
    """For an observation-keyed domain: the name of each value of a key."""
    pseudocount: float | None = None
    """alpha0 added to every count; None lets the server apply its default (1)."""
    key_scheme: str = ""
    """How keys are made from states: one of the factory's schemes, or
    ``custom`` (what an empty one becomes) for a domain of your own."""
    description: str = ""
    """Free text; the only part of the definition that a re-creation may change."""
    key_width: int | None = None
    """How many values every key holds: declared here, or the feature count, or
    (None) fixed by the first policy counted; a key of another width is refused."""
    version: int = 0
    """Output only: incremented by every change to the domain's counts."""
    policy_count: int = 0
    """Output only: the policies (and trajectories) counted now, retracted ones excluded."""
    key_count: int = 0
    """Output only: the keys holding evidence."""

    def _to_proto(self) -> domains_pb2.Domain:
        """The definition as a message (the output-only figures are left out)."""
        return domains_pb2.Domain(
            name=self.name,
            actions=self.actions,
            key_kind=self.key_kind.value,
            feature_names=self.feature_names,
            pseudocount=self.pseudocount,
            key_scheme=self.key_scheme,
            description=self.description,
            key_width=self.key_width,
        )

    @classmethod
    def _from_proto(cls, message: domains_pb2.Domain) -> Domain:
        return cls(
            name=message.name,
            actions=tuple(message.actions),
            key_kind=KeyKind(message.key_kind),
            feature_names=tuple(message.feature_names),
            pseudocount=message.pseudocount if message.HasField("pseudocount") else None,
            key_scheme=message.key_scheme,
            description=message.description,
            key_width=message.key_width if message.HasField("key_width") else None,
            version=message.version,
            policy_count=message.policy_count,
            key_count=message.key_count,
        )


@dataclass(frozen=True)
class FeatureScore:
    """One feature's score in a ``FeatureAnalysis``."""

    name: str
    entropy_without: float
    """The weighted prior entropy (nats) with the feature removed."""
    delta: float
    """``entropy_without`` minus the full set's entropy; never negative."""
    kept: bool
    """Whether ``delta`` reaches the threshold."""


@dataclass(frozen=True)
class FeatureAnalysis:
    """A domain's observation features scored by the entropy of its priors
    (``analyze_features``), from the evidence at one domain version."""

    domain_version: int
    entropy: float
    """The count-weighted entropy (nats) of the priors over every feature."""
    features: tuple[FeatureScore, ...]
    """One per feature, in key order."""
    threshold: float
    """The threshold used: the one given, or the mean delta."""

    @property
    def kept(self) -> tuple[str, ...]:
        """The names of the features the rule keeps."""
        return tuple(f.name for f in self.features if f.kept)

    @classmethod
    def _from_proto(cls, message: domains_pb2.AnalyzeFeaturesResponse) -> FeatureAnalysis:
        return cls(
            domain_version=message.version,
            entropy=message.entropy,
            features=tuple(
                FeatureScore(
                    name=f.name,
                    entropy_without=f.entropy_without,
                    delta=f.delta,
                    kept=f.kept,
                )
                for f in message.features
            ),
            threshold=message.threshold,
        )


@dataclass(frozen=True)
class SubmitResult:
    """The outcome of ``submit_policy`` or ``submit_trajectory``."""

    domain_version: int
    """The domain's version after the call."""
    entries_applied: int
    """The keys (or trajectory steps) counted."""
    duplicate: bool
    """The policy id had been submitted with this content before: nothing was counted."""


@dataclass(frozen=True)
class PolicyInfo:
    """A submitted policy as ``list_policies`` reports it."""

    policy_id: str
    weight: float
    """How many policies this one counts as."""
    label: str
    entry_count: int
    """The keys (or trajectory steps) it counted."""
    submitted_at: datetime
    retracted: bool
    """Removed by ``retract_policy``: it counts no more, and its id stays taken."""

    @classmethod
    def _from_proto(cls, message: priors_pb2.PolicyInfo) -> PolicyInfo:
        return cls(
            policy_id=message.policy_id,
            weight=message.weight,
            label=message.label,
            entry_count=message.entry_count,
            submitted_at=message.submitted_at.ToDatetime(),
            retracted=message.retracted,
        )


@dataclass(frozen=True, eq=False)
class Priors:
    """The Dirichlet priors at some keys, one row per key, read at one domain version."""

    domain_version: int
    """The domain version every row was read at."""
    keys: list[tuple[int, ...]]
    """The keys asked for, in order."""
    counts: FloatArray
    """alpha: shape (len(keys), n_actions)."""
    probabilities: FloatArray
    """The prior means, counts / counts.sum(axis=1): shape (len(keys), n_actions)."""
    observed: npt.NDArray[np.bool_]
    """Shape (len(keys),): False where no policy has counted (counts are the hyperprior)."""
    samples: FloatArray | None = None
    """Draws theta ~ Dir(counts), one row per key, when asked for."""

    @classmethod
    def _from_proto(cls, message: priors_pb2.GetPriorsResponse) -> Priors:
        rows = message.priors
        n_actions = len(rows[0].counts) if rows else 0
        return cls(
            domain_version=message.domain_version,
            keys=[key_from_proto(p.key) for p in rows],
            counts=_matrix([p.counts for p in rows], n_actions),
            probabilities=_matrix([p.probabilities for p in rows], n_actions),
            observed=np.array([p.observed for p in rows], dtype=np.bool_),
            samples=_matrix([p.sample for p in rows], n_actions) if rows and rows[0].sample else None,
        )


@dataclass(frozen=True, eq=False)
class PriorArrays:
    """Priors at keys of one width read in bulk (packed), one row per key.

    The arrays are read-only views of the message's bytes (``np.frombuffer``):
    copy one to change it.
    """

    domain_version: int
    keys: IntArray
    """Shape (N, key width)."""
    counts: FloatArray
    """alpha: shape (N, n_actions)."""
    observed: npt.NDArray[np.bool_]
    """Shape (N,): False where no policy has counted (counts are the hyperprior)."""
    samples: FloatArray | None = None
    """Draws theta ~ Dir(counts), one row per key, when asked for."""
    evidence: FloatArray | None = None
    """counts minus the pseudocount, exactly as stored: set by the export only."""

    @property
    def probabilities(self) -> FloatArray:
        """The prior means, counts / counts.sum(axis=1)."""
        means: FloatArray = self.counts / self.counts.sum(axis=1, keepdims=True)
        return means

    @classmethod
    def _from_proto(cls, block: priors_pb2.PackedPriors) -> PriorArrays:
        n, n_actions = len(block.observed), block.n_actions

        def floats(column: bytes) -> FloatArray:
            return np.frombuffer(column, dtype="<f8").reshape(n, n_actions)

        return cls(
            domain_version=block.domain_version,
            keys=np.frombuffer(block.keys, dtype="<i8").reshape(n, block.key_width),
            counts=floats(block.counts),
            observed=np.frombuffer(block.observed, dtype=np.bool_),
            samples=floats(block.samples) if block.samples else None,
            evidence=floats(block.evidence) if block.evidence else None,
        )

    @classmethod
    def concatenate(cls, blocks: Sequence[PriorArrays]) -> PriorArrays:
        """Blocks of keys of one width as one (their rows in order)."""

        def stacked(columns: list[FloatArray | None]) -> FloatArray | None:
            present = [c for c in columns if c is not None]
            return np.concatenate(present) if len(present) == len(columns) else None

        return cls(
            domain_version=blocks[0].domain_version,
            keys=np.concatenate([b.keys for b in blocks]),
            counts=np.concatenate([b.counts for b in blocks]),
            observed=np.concatenate([b.observed for b in blocks]),
            samples=stacked([b.samples for b in blocks]),
            evidence=stacked([b.evidence for b in blocks]),
        )


def key_rows(keys: npt.ArrayLike) -> IntArray:
    """Keys as an int64 array of shape (N, width): a 1-d array is N keys of one value."""
    array = np.ascontiguousarray(keys, dtype=np.int64)
    return array.reshape(-1, 1) if array.ndim == 1 else array


def _matrix(rows: Sequence[Sequence[float]], n_columns: int) -> FloatArray:
    """The rows as a (len(rows), n_columns) array."""
    return np.array([list(row) for row in rows], dtype=np.float64).reshape(len(rows), n_columns)


@dataclass(frozen=True, eq=False)
class Exploration:
    """The epsilon-QSAP exploration distribution at a key, and an action drawn from it."""

    pmf: FloatArray
    """One probability per action."""
    action: int
    """An action drawn from ``pmf``."""
    probability: float
    """pmf[action]."""
    domain_version: int
    """The domain version the prior was read at."""

    @classmethod
    def _from_proto(cls, message: priors_pb2.ExploreResponse) -> Exploration:
        return cls(
            pmf=np.array(message.pmf, dtype=np.float64),
            action=message.action,
            probability=message.probability,
            domain_version=message.domain_version,
        )


@dataclass(frozen=True)
class Constant:
    """The same value every episode."""

    value: float


@dataclass(frozen=True)
class Exponential:
    """start * decay**episode, never below floor."""

    start: float
    decay: float
    floor: float = 0.0


@dataclass(frozen=True)
class Linear:
    """From start to end over ``episodes`` episodes, then end."""

    start: float
    end: float
    episodes: int


Schedule = Constant | Exponential | Linear | float
"""A value per episode; a bare float is a constant."""


def _schedule_to_proto(schedule: Schedule) -> learning_pb2.Schedule:
    match schedule:
        case Exponential(start, decay, floor):
            return learning_pb2.Schedule(
                exponential=learning_pb2.ExponentialSchedule(start=start, decay=decay, floor=floor)
            )
        case Linear(start, end, episodes):
            return learning_pb2.Schedule(
                linear=learning_pb2.LinearSchedule(start=start, end=end, episodes=episodes)
            )
        case Constant(value):
            return learning_pb2.Schedule(constant=value)
        case _:
            return learning_pb2.Schedule(constant=float(schedule))


def _schedule_from_proto(message: learning_pb2.Schedule) -> Schedule | None:
    match message.WhichOneof("kind"):
        case "exponential":
            e = message.exponential
            return Exponential(e.start, e.decay, e.floor)
        case "linear":
            return Linear(message.linear.start, message.linear.end, message.linear.episodes)
        case "constant":
            return Constant(message.constant)
        case _:
            return None


class TrajectoryNormalisation(enum.IntEnum):
    """How ``submit_trajectory`` shares a trajectory's weight among its steps."""

    PER_OCCURRENCE = priors_pb2.TRAJECTORY_NORMALISATION_PER_OCCURRENCE
    """Each step counts the whole weight (the default)."""
    SPREAD = priors_pb2.TRAJECTORY_NORMALISATION_SPREAD
    """Each step counts weight / steps: the trajectory counts weight in all."""


class TieBreak(enum.IntEnum):
    """How the greedy step picks among actions tied for the highest Q value."""

    UNIFORM = learning_pb2.TIE_BREAK_UNIFORM
    """Uniformly at random: the paper's argmax (the default)."""
    PRIOR = learning_pb2.TIE_BREAK_PRIOR
    """In proportion to the prior mean: an extension beyond the paper."""


class ExplorationDraw(enum.IntEnum):
    """How an exploratory action is drawn from the prior."""

    MEAN = learning_pb2.EXPLORATION_DRAW_MEAN
    """a ~ Cat(alpha / sum alpha), the prior mean (the default)."""
    DIRICHLET = learning_pb2.EXPLORATION_DRAW_DIRICHLET
    """theta ~ Dir(alpha), then a ~ Cat(theta), at every exploratory step (the same marginal)."""


class ExplorationStrategy(enum.IntEnum):
    """How an exploratory step uses the prior (docs/results.md, "A prior that cannot trap")."""

    PAPER = learning_pb2.EXPLORATION_PAPER
    """epsilon-QSAP: the paper's Algorithm 1."""
    TRUST = learning_pb2.EXPLORATION_TRUST
    """The prior mixed with uniform as far as the learner's Q values at the state contradict it."""
    POOLED = learning_pb2.EXPLORATION_POOLED
    """Unseen fixed-factory state keys read by their (cell, flag) key; in sessions as PAPER."""
    GUARDED = learning_pb2.EXPLORATION_GUARDED
    """TRUST and POOLED together."""
    LAPSE = learning_pb2.EXPLORATION_LAPSE
    """The prior mixed with uniform as the steps since the last terminal state grow."""
    WATCHFUL = learning_pb2.EXPLORATION_WATCHFUL
    """LAPSE and POOLED together."""
    FADE = learning_pb2.EXPLORATION_FADE
    """LAPSE faded exponentially: the prior's weight exp(-steps / 3,000) since the last terminal state."""
    WARY = learning_pb2.EXPLORATION_WARY
    """FADE and POOLED together, and greedy ties drawn by the prior (TieBreak.PRIOR)."""
    SHAPED = learning_pb2.EXPLORATION_SHAPED
    """PAPER with each state's initial Q shaped by its prior: initial_q + 3 ln(theta / max theta)."""
    WARY_SHAPED = learning_pb2.EXPLORATION_WARY_SHAPED
    """WARY and SHAPED together."""
    WARY_BACKED_SHAPED = learning_pb2.EXPLORATION_WARY_BACKED_SHAPED
    """WARY_SHAPED with each state's lapse 3,000 (1 + e / 100) steps, e its prior's counts beyond the smallest."""
    BOLTZMANN = learning_pb2.EXPLORATION_BOLTZMANN
    """POOLED and SHAPED, the exploratory draw theta(a) exp((Q(a) - Q0(a)) / 3): a softmax of Q / 3 (mean draw); uniform's too."""


@dataclass(frozen=True)
class LearnerSettings:
    """epsilon-QSAP's hyperparameters; None leaves the server's default.

    A schedule gives a value per episode (``Constant``, ``Exponential``,
    ``Linear``, or a bare float for a constant), each in [0, 1]. The
    defaults differ between sessions and runs, which know their length.
    """

    epsilon: Schedule | None = None
    """The chance of an exploratory step. Sessions: from 0.9, times 0.999 per
    episode; runs: from 0.9, reaching 1% of it halfway through."""
    learning_rate: Schedule | None = None
    """Sessions: 0.5; runs: from 0.5, reaching 10% of it at the end."""
    gamma: float | None = None
    """The discount, in [0, 1); default 0.99."""
    initial_q: float | None = None
    """Q(s, a) before learning, finite; default 0."""
    tie_break: TieBreak | None = None
    """Default ``TieBreak.UNIFORM``."""
    draw: ExplorationDraw | None = None
    """Default ``ExplorationDraw.MEAN``."""
    exploration: ExplorationStrategy | None = None
    """Default ``ExplorationStrategy.PAPER``."""

    def _to_proto(self) -> learning_pb2.LearnerSettings:
        message = learning_pb2.LearnerSettings(gamma=self.gamma, initial_q=self.initial_q)
        if self.epsilon is not None:
            message.epsilon.CopyFrom(_schedule_to_proto(self.epsilon))
        if self.learning_rate is not None:
            message.learning_rate.CopyFrom(_schedule_to_proto(self.learning_rate))
        if self.tie_break is not None:
            message.tie_break = self.tie_break.value
        if self.draw is not None:
            message.draw = self.draw.value
        if self.exploration is not None:
            message.exploration = self.exploration.value
        return message

    @staticmethod
    def _from_proto(message: learning_pb2.LearnerSettings) -> LearnerSettings:
        return LearnerSettings(
            epsilon=_schedule_from_proto(message.epsilon),
            learning_rate=_schedule_from_proto(message.learning_rate),
            gamma=message.gamma if message.HasField("gamma") else None,
            initial_q=message.initial_q if message.HasField("initial_q") else None,
            # 0, unspecified, is the server's default: left None.
            tie_break=TieBreak(message.tie_break) if message.tie_break else None,
            draw=ExplorationDraw(message.draw) if message.draw else None,
            exploration=ExplorationStrategy(message.exploration) if message.exploration else None,
        )


