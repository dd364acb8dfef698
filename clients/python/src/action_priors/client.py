"""The synchronous client of an action-priors server."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from types import TracebackType
from dataclasses import replace
from typing import Any, TypeVar

import grpc
import numpy as np
import numpy.typing as npt

from ._proto import (
    domains_pb2,
    domains_pb2_grpc,
    priors_pb2,
    priors_pb2_grpc,
    runs_pb2,
    runs_pb2_grpc,
    sessions_pb2,
    sessions_pb2_grpc,
)
from .errors import translated
from .models import (
    Domain,
    Exploration,
    FeatureAnalysis,
    KeyKind,
    KeyLike,
    LearnerSettings,
    PolicyInfo,
    PriorArrays,
    Priors,
    SubmitResult,
    TrajectoryNormalisation,
    key_rows,
    key_to_proto,
)
from .explorer import Explorer
from .gym import check_autoreset, learn_env, learn_vector
from .runs import Run, RunEvent, RunSpec
from .session import CommitRule, Session, VectorSession, _Opening

__all__ = ["Client"]

DEFAULT_TARGET = "127.0.0.1:50051"
"""Where ``Client()`` connects when neither an argument nor the environment says."""
SERVER_VARIABLE = "ACTION_PRIORS_SERVER"
"""The environment variable ``Client()`` reads its target from."""
TOKEN_VARIABLE = "ACTION_PRIORS_TOKEN"
"""The environment variable ``Client()`` reads its bearer token from."""

Response = TypeVar("Response")


class Client:
    """A connection to an action-priors server.

    >>> with Client("127.0.0.1:50051") as client:
    ...     client.create_domain("grid", ["up", "down", "left", "right"])

    Every method raises an ``ActionPriorsError`` subclass (``NotFound``,
    ``InvalidArgument``, ``AlreadyExists``, ...) when the server refuses a call.
    """

    def __init__(
        self,
        target: str | None = None,
        *,
        token: str | None = None,
        timeout: float | None = 30.0,
    ) -> None:
        """Connects (lazily: the first call connects) to an action-priors server.

        ``target`` is ``host:port`` or ``http://host:port``; None reads
        ``$ACTION_PRIORS_SERVER`` and, when that is unset or empty, takes
        ``127.0.0.1:50051`` (what ``action-priors serve`` listens on by default).
        ``token`` is sent as ``authorization: Bearer <token>`` on every call;
        None reads ``$ACTION_PRIORS_TOKEN`` (no token when unset or empty).
        ``timeout`` is the deadline in seconds of each unary call (None: none).
        The command line reads the same two variables.
        """
        self.target: str = _address(target or os.environ.get(SERVER_VARIABLE) or DEFAULT_TARGET)
        """The ``host:port`` this client calls."""
        token = token if token is not None else os.environ.get(TOKEN_VARIABLE) or None
        self._channel = grpc.insecure_channel(self.target)
        self._metadata = (("authorization", f"Bearer {token}"),) if token is not None else ()
        self._timeout = timeout
        self._domains = domains_pb2_grpc.DomainsStub(self._channel)
        self._priors = priors_pb2_grpc.PriorsStub(self._channel)
        self._runs = runs_pb2_grpc.RunsStub(self._channel)
        self._sessions = sessions_pb2_grpc.SessionsStub(self._channel)

    def close(self) -> None:
        """Closes the connection; calls in flight are cancelled."""
        self._channel.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def _call(self, method: Callable[..., Response], request: object) -> Response:
        with translated():
            return method(request, timeout=self._timeout, metadata=self._metadata)

    # Domains

    def create_domain(
        self,
        name: str,
        actions: Sequence[str],
        *,
        key_kind: KeyKind = KeyKind.STATE,
        feature_names: Sequence[str] = (),
        pseudocount: float | None = None,
        key_scheme: str = "",
        description: str = "",
        key_width: int | None = None,
    ) -> Domain:
        """Creates a domain, or returns it when it exists with the same definition.

        ``key_width`` fixes how many values every key holds; without it the
        feature count does, or else the first policy counted. A key of
        another width is then refused with ``InvalidArgument`` naming it.
        Raises ``AlreadyExists`` when a domain of that name has another
        definition (anything but the description differs).
        """
        domain = Domain(
            name=name,
            actions=tuple(actions),
            key_kind=key_kind,
            feature_names=tuple(feature_names),
            pseudocount=pseudocount,
            key_scheme=key_scheme,
            description=description,
            key_width=key_width,
        )
        request = domains_pb2.CreateDomainRequest(domain=domain._to_proto())
        return Domain._from_proto(self._call(self._domains.CreateDomain, request))

    def get_domain(self, name: str) -> Domain:
        """The domain called ``name``, with its current version and figures."""
        request = domains_pb2.GetDomainRequest(name=name)
        return Domain._from_proto(self._call(self._domains.GetDomain, request))

    def list_domains(self) -> list[Domain]:
        """Every domain."""
        response = self._call(self._domains.ListDomains, domains_pb2.ListDomainsRequest())
        return [Domain._from_proto(d) for d in response.domains]

    def delete_domain(self, name: str) -> None:
        """Deletes a domain with all its policies and counts."""
        self._call(self._domains.DeleteDomain, domains_pb2.DeleteDomainRequest(name=name))

    def analyze_features(self, domain: str, threshold: float | None = None) -> FeatureAnalysis:
        """Scores an observation-keyed domain's features by the entropy of its priors.

        ``threshold`` (nats, at least 0) keeps a feature when its delta reaches
        it; None uses the mean delta. Raises ``FailedPrecondition`` for a
        state-keyed domain, one without feature names or without evidence.
        """
        request = domains_pb2.AnalyzeFeaturesRequest(domain=domain, threshold=threshold)
        return FeatureAnalysis._from_proto(self._call(self._domains.AnalyzeFeatures, request))

    # Priors

    def submit_policy(
        self,
        domain: str,
        policy_id: str,
        *,
        best_actions: Mapping[KeyLike, Iterable[int]] | None = None,
        q_values: Mapping[KeyLike, Sequence[float]] | npt.ArrayLike | None = None,
        keys: Sequence[KeyLike] | None = None,
        weight: float | None = None,
        label: str = "",
        tie_tolerance: float | None = None,
    ) -> SubmitResult:
        """Counts a solved policy into the domain's priors, durably, wholly or not at all.

        Give the policy either as ``best_actions`` (key -> indices of its
        tied-best actions) or as ``q_values``: a mapping key -> one Q value per
        action, or an array of shape (len(keys), n_actions) with ``keys``.
        Actions within ``tie_tolerance`` (default 1e-9) of a key's maximum
        count as tied-best.

        ``policy_id`` makes the call idempotent: a retry with the same content
        returns the first result with ``duplicate=True``; other content under
        the same id raises ``AlreadyExists``.
        """
        if best_actions is not None and q_values is None:
            entries = [
                priors_pb2.PolicyEntry(key=key_to_proto(k), best_actions=[int(a) for a in actions])
                for k, actions in best_actions.items()
            ]
        elif q_values is not None and best_actions is None:
            entries = [
                priors_pb2.PolicyEntry(key=key_to_proto(k), q_values=row)
                for k, row in _q_rows(q_values, keys)
            ]
        else:
            raise ValueError("give exactly one of best_actions and q_values")
        request = priors_pb2.SubmitPolicyRequest(
            domain=domain,
            policy_id=policy_id,
            weight=weight,
            label=label,
            entries=entries,
            tie_tolerance=tie_tolerance,
        )
        response = self._call(self._priors.SubmitPolicy, request)
        return SubmitResult(response.domain_version, response.entries_applied, response.duplicate)

    def submit_policy_array(
        self,
        domain: str,
        policy_id: str,
        keys: npt.ArrayLike,
        best_actions: npt.ArrayLike,
        *,
        weight: float | None = None,
        label: str = "",
    ) -> SubmitResult:
        """``submit_policy`` in bulk: keys as an int array of shape (N, width), or
        (N,) for keys of one value, and ``best_actions`` a boolean array of shape
        (N, n_actions), True where an action is tied-best at row i's key; sent
        as packed columns, with no Python object per entry.

        The same policy as ``submit_policy`` with ``best_actions`` listing each
        row's True columns in ascending order: a retry may use either method.
        """
        rows = key_rows(keys)
        flags = np.ascontiguousarray(best_actions, dtype=np.bool_)
        if flags.ndim != 2 or flags.shape[0] != rows.shape[0]:
            raise ValueError(
                f"best_actions has shape {flags.shape}, expected ({rows.shape[0]}, n_actions)"
            )
        request = priors_pb2.SubmitPolicyRequest(
            domain=domain,
            policy_id=policy_id,
            weight=weight,
            label=label,
            key_width=rows.shape[1],
            packed_keys=rows.astype("<i8", copy=False).tobytes(),
            packed_best_actions=flags.view(np.uint8).tobytes(),
        )
        response = self._call(self._priors.SubmitPolicy, request)
        return SubmitResult(response.domain_version, response.entries_applied, response.duplicate)

    def submit_trajectory(
        self,
        domain: str,
        trajectory_id: str,
        keys: Sequence[KeyLike] | npt.NDArray[np.integer[Any]],
        actions: Sequence[int] | npt.ArrayLike,
        *,
        weight: float | None = None,
        label: str = "",
        normalisation: TrajectoryNormalisation = TrajectoryNormalisation.PER_OCCURRENCE,
    ) -> SubmitResult:
        """Counts a demonstration into the domain's priors, durably, wholly or not at all.

        Step i took ``actions[i]`` at ``keys[i]``: ``keys`` a sequence of keys
        or an array (one int per key, or one row per key), ``actions`` one
        action index per key. Each step adds ``weight`` (default 1) to its
        action's count at its key, or with ``TrajectoryNormalisation.SPREAD``
        weight / steps.

        The trajectory is kept as a policy of one entry per step:
        ``trajectory_id`` shares the policy ids' namespace (a retry with the
        same content returns the first result with ``duplicate=True``, other
        content raises ``AlreadyExists``), ``retract_policy`` removes it and
        ``list_policies`` lists it.
        """
        key_list: list[KeyLike] = keys.tolist() if isinstance(keys, np.ndarray) else list(keys)
        action_list = np.asarray(actions).reshape(-1).tolist()
        if len(key_list) != len(action_list):
            raise ValueError(f"{len(key_list)} keys but {len(action_list)} actions")
        steps = [
            priors_pb2.TrajectoryStep(key=key_to_proto(k), action=int(a))
            for k, a in zip(key_list, action_list)
        ]
        request = priors_pb2.SubmitTrajectoryRequest(
            domain=domain,
            trajectory_id=trajectory_id,
            weight=weight,
            label=label,
            steps=steps,
            normalisation=normalisation.value,
        )
        response = self._call(self._priors.SubmitTrajectory, request)
        return SubmitResult(response.domain_version, response.entries_applied, response.duplicate)

    def retract_policy(self, domain: str, policy_id: str) -> int:
        """Removes exactly one policy's contribution; returns the new domain version.

        The id stays reserved: submitting it again raises ``AlreadyExists``.
        """
        request = priors_pb2.RetractPolicyRequest(domain=domain, policy_id=policy_id)
        return int(self._call(self._priors.RetractPolicy, request).domain_version)

    def list_policies(self, domain: str) -> list[PolicyInfo]:
        """Every policy submitted to the domain, retracted ones included."""
        request = priors_pb2.ListPoliciesRequest(domain=domain)
        response = self._call(self._priors.ListPolicies, request)
        return [PolicyInfo._from_proto(p) for p in response.policies]

    def get_priors(
        self,
        domain: str,
        keys: Iterable[KeyLike],
        *,
        dirichlet_sample: bool = False,
        seed: int | None = None,
    ) -> Priors:
        """The priors at ``keys`` (one row each, in order), read at one domain version.

        With ``dirichlet_sample`` also draws theta ~ Dir(counts) per key,
        reproducibly when ``seed`` is given.
        """
        request = priors_pb2.GetPriorsRequest(
            domain=domain,
            keys=[key_to_proto(k) for k in keys],
            dirichlet_sample=dirichlet_sample,
            seed=seed,
        )
        return Priors._from_proto(self._call(self._priors.GetPriors, request))

    def get_priors_array(
        self,
        domain: str,
        keys: npt.ArrayLike,
        *,
        dirichlet_sample: bool = False,
        seed: int | None = None,
    ) -> PriorArrays:
        """``get_priors`` in bulk: keys as an int array of shape (N, width), or (N,)
        for keys of one value, sent and answered as packed columns.

        The answer's arrays are views of the reply's bytes, with no Python object
        per key; draws are those ``get_priors`` makes with the same seed.
        """
        rows = key_rows(keys)
        request = priors_pb2.GetPriorsRequest(
            domain=domain,
            packed=True,
            key_width=rows.shape[1],
            packed_keys=rows.astype("<i8", copy=False).tobytes(),
            dirichlet_sample=dirichlet_sample,
            seed=seed,
        )
        return PriorArrays._from_proto(self._call(self._priors.GetPriors, request).packed)

    def export_priors_arrays(self, domain: str) -> tuple[int, dict[int, PriorArrays]]:
        """Every key holding evidence, with its counts and evidence, read at one
        domain version (ExportPackedPriors): that version, and one ``PriorArrays``
        per key width, its keys in order (none for a domain without evidence).
        """
        request = priors_pb2.ExportPriorsRequest(domain=domain)
        version = 0
        by_width: dict[int, list[PriorArrays]] = {}
        with translated():
            for block in self._priors.ExportPackedPriors(request, metadata=self._metadata):
                version = block.domain_version
                if block.observed:
                    by_width.setdefault(block.key_width, []).append(PriorArrays._from_proto(block))
        return version, {w: PriorArrays.concatenate(b) for w, b in by_width.items()}

    def explore(
        self,
        domain: str,
        key: KeyLike,
        epsilon: float,
        q_values: npt.ArrayLike = (),
        *,
        dirichlet_sample: bool = False,
        seed: int | None = None,
    ) -> Exploration:
        """The epsilon-QSAP exploration distribution at ``key``, and an action drawn from it.

        pmf(a) = (1 - epsilon) [a in argmax Q] / |argmax Q| + epsilon theta(a),
        with theta the prior mean (or a Dirichlet draw with ``dirichlet_sample``);
        without ``q_values`` the pmf is theta itself.
        """
        request = priors_pb2.ExploreRequest(
            domain=domain,
            key=key_to_proto(key),
            epsilon=epsilon,
            q_values=np.asarray(q_values, dtype=np.float64).ravel().tolist(),
            dirichlet_sample=dirichlet_sample,
            seed=seed,
        )
        return Exploration._from_proto(self._call(self._priors.Explore, request))

    def explorer(self, domain: str) -> Explorer:
        """The domain's priors fetched once, to draw exploration locally; see ``Explorer``."""
        return Explorer(self, domain)

    # Runs (server-side learning on the factory domains)

    def start_run(self, spec: RunSpec | None = None, /, **fields: Any) -> Run:
        """Validates and queues a learning run; returns its record (queued or running).

        Give a ``RunSpec``, or its fields as keyword arguments, or both: the
        keyword arguments then replace the spec's fields:

            run = client.start_run(components=[1, 4], prior="expert", episodes=50, seed=1)
            again = client.start_run(run.spec, seed=2)  # the same run with another seed

        Raises ``InvalidArgument`` naming the field for a spec out of range,
        ``NotFound`` or ``FailedPrecondition`` for a stored prior's domain that
        is absent or unfit. A retry with the same ``request_id`` starts nothing
        and returns the first run.
        """
        if spec is None:
            spec = RunSpec(**fields)
        elif fields:
            spec = replace(spec, **fields)
        return Run._from_proto(self._call(self._runs.StartRun, spec._to_proto()))

    def get_run(self, run_id: str) -> Run:
        """A run's record: state, spec, curves."""
        return Run._from_proto(self._call(self._runs.GetRun, runs_pb2.GetRunRequest(id=run_id)))

    def list_runs(self) -> list[Run]:
        """Every run the server holds, oldest first."""
        response = self._call(self._runs.ListRuns, runs_pb2.ListRunsRequest())
        return [Run._from_proto(r) for r in response.runs]

    def cancel_run(self, run_id: str) -> Run:
        """Stops a queued or running run; one that has ended comes back unchanged."""
        request = runs_pb2.CancelRunRequest(id=run_id)
        return Run._from_proto(self._call(self._runs.CancelRun, request))

    def watch_run(self, run_id: str) -> Iterator[RunEvent]:
        """The run's progress events until it ends (the last is its final state).

        No deadline applies; stop early by closing the iterator (or breaking
        out of a for loop, which cancels the call when the generator is collected).
        """
        events = self._runs.WatchRun(runs_pb2.WatchRunRequest(id=run_id), metadata=self._metadata)
        try:
            with translated():
                for event in events:
                    yield RunEvent._from_proto(event)
        finally:
            events.cancel()

    # Sessions (client-stepped learning)

    def session(
        self,
        domain: str,
        *,
        settings: LearnerSettings | None = None,
        seed: int | None = None,
        commit: bool = False,
        policy_id: str = "",
        weight: float | None = None,
        label: str = "",
        commit_rule: CommitRule | None = None,
    ) -> Session:
        """Opens a learning session exploring with a snapshot of ``domain``'s prior.

        ``settings`` are epsilon-QSAP's (a session's defaults for those left
        None); ``seed`` makes the session's draws reproducible (None: the
        server picks one, reported as ``Session.seed``). With ``commit``,
        closing the session submits its greedy policy, keyed by observation,
        to the domain as ``policy_id`` (default ``session-<id>``) with
        ``weight`` and ``label``; ``commit_rule`` says which states it covers
        (default: every state acted in). Use it as a context manager; see
        ``Session``. Raises ``NotFound`` for an unknown domain and
        ``InvalidArgument`` for settings out of range.
        """
        opening = _opening(domain, 1, settings, seed, commit, policy_id, weight, label, commit_rule)
        return Session(_Opening(self._sessions, opening, self._metadata, self.submit_policy))

    def vector_session(
        self,
        domain: str,
        environments: int,
        *,
        settings: LearnerSettings | None = None,
        seed: int | None = None,
        commit: bool = False,
        policy_id: str = "",
        weight: float | None = None,
        label: str = "",
        commit_rule: CommitRule | None = None,
    ) -> VectorSession:
        """A session stepped by ``environments`` environments at once; see ``VectorSession``.

        The other arguments are ``session``'s.
        """
        opening = _opening(
            domain, environments, settings, seed, commit, policy_id, weight, label, commit_rule
        )
        return VectorSession(_Opening(self._sessions, opening, self._metadata, self.submit_policy))

    def learn(
        self,
        env: Any,
        domain: str,
        key_fn: Callable[[Any], Any],
        episodes: int,
        *,
        observation_fn: Callable[[Any], Any] | None = None,
        seed: int | None = None,
        progress: bool = False,
        **options: Any,
    ) -> Session | VectorSession:
        """Learns ``env``, a Gymnasium ``Env`` or ``VectorEnv``, for ``episodes`` episodes.

        ``key_fn`` maps an observation to the state key (for a ``VectorEnv``:
        the batch of observations to an int array of shape (N,) or (N,
        width)); ``observation_fn`` likewise to what the prior sees (default:
        the state key). Terminated and truncated steps are reported as such.
        A ``VectorEnv`` must reset on the step after an episode ends
        (Gymnasium's default autoreset; else ``ValueError``). ``seed`` seeds
        the session and the environment's first reset. ``progress`` draws a
        progress bar on stderr. The other options are ``session``'s
        (``settings``, ``commit``, ...).

        Returns the closed session: its ``episodes``, ``summary`` and ``policy``.
        """
        environments = getattr(env, "num_envs", None)
        if environments is None:
            with self.session(domain, seed=seed, **options) as session:
                learn_env(session, env, key_fn, episodes, observation_fn, seed, progress)
            return session
        check_autoreset(env)
        with self.vector_session(domain, environments, seed=seed, **options) as vector:
            learn_vector(vector, env, key_fn, episodes, observation_fn, seed, progress)
        return vector


def _address(target: str) -> str:
    """``host:port`` from ``host:port`` or ``http://host:port`` (a trailing slash allowed)."""
    scheme, separator, rest = target.partition("://")
    if not separator:
        return target
    if scheme != "http":
        raise ValueError(
            f"{target!r}: this client speaks plaintext gRPC; give host:port or http://host:port"
        )
    return rest.rstrip("/")


def _opening(
    domain: str,
    environments: int,
    settings: LearnerSettings | None,
    seed: int | None,
    commit: bool,
    policy_id: str,
    weight: float | None,
    label: str,
    commit_rule: CommitRule | None,
) -> sessions_pb2.SessionOpen:
    """The open message of a session; the arguments are ``Client.session``'s."""
    return sessions_pb2.SessionOpen(
        domain=domain,
        settings=None if settings is None else settings._to_proto(),
        seed=seed,
        commit=commit,
        policy_id=policy_id,
        weight=weight,
        label=label,
        environments=environments,
        commit_rule=None if commit_rule is None else commit_rule._to_proto(),
    )


def _q_rows(
    q_values: Mapping[KeyLike, Sequence[float]] | npt.ArrayLike,
    keys: Sequence[KeyLike] | None,
) -> Iterable[tuple[KeyLike, list[float]]]:
    """(key, Q row) pairs from a mapping, or from an array with one row per key."""
    if isinstance(q_values, Mapping):
        if keys is not None:
            raise ValueError("keys go with an array of Q values, not a mapping")
        return [(k, [float(q) for q in row]) for k, row in q_values.items()]
    if keys is None:
        raise ValueError("an array of Q values needs keys, one per row")
    array = np.asarray(q_values, dtype=np.float64)
    if array.ndim != 2 or array.shape[0] != len(keys):
        raise ValueError(f"Q values have shape {array.shape}, expected ({len(keys)}, n_actions)")
    return zip(keys, array.tolist())
