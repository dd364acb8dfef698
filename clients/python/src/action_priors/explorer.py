"""A local snapshot of a domain's priors, for agents that keep their own learner.

Explore draws an epsilon-QSAP action at the server, a round trip per step; an
``Explorer`` fetches the domain's priors once (ExportPackedPriors, in bulk)
into numpy arrays and draws the same distribution locally, for a batch of keys at
once. It is tagged with the domain version it was read at; ``refresh``
re-reads it when the domain has moved on.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from .models import Domain, FloatArray, IntArray, PriorArrays, key_rows

__all__ = ["Explorer", "PriorSource"]


class PriorSource(Protocol):
    """What an ``Explorer`` reads a domain's priors from: a ``Client`` is one."""

    def get_domain(self, name: str) -> Domain:
        """The domain's definition (its actions and pseudocount)."""
        ...

    def export_priors_arrays(self, domain: str) -> tuple[int, dict[int, PriorArrays]]:
        """The domain version and its evidence by key width, as ``Client``'s."""
        ...


@dataclass(frozen=True)
class _Table:
    """The observed keys of one width, sorted as raw rows, and their counts."""

    keys: npt.NDArray[np.void]
    counts: FloatArray


def _as_void(rows: IntArray) -> npt.NDArray[np.void]:
    """Each row as one opaque value, so that rows sort and search as wholes."""
    rows = np.ascontiguousarray(rows)
    return rows.view(np.dtype((np.void, rows.dtype.itemsize * rows.shape[1]))).ravel()


class Explorer:
    """The priors of one domain at one version, drawn from locally.

    Use ``Client.explorer(domain)``. Keys are given as an int array of shape
    (N,) or (N, width); keys no policy counted at take the pseudocount.
    """

    def __init__(self, source: PriorSource, domain: str) -> None:
        """Reads ``domain``'s priors from ``source`` (a ``Client``) once."""
        self.domain = domain
        """The domain's name."""
        self._source = source
        self._load()

    def _load(self) -> None:
        domain = self._source.get_domain(self.domain)
        version, tables = self._source.export_priors_arrays(self.domain)
        self.version: int = version
        """The domain version the snapshot was read at."""
        self._tables: dict[int, _Table] = {}
        for width, priors in tables.items():
            void = _as_void(priors.keys)
            order = np.argsort(void)
            self._tables[width] = _Table(void[order], priors.counts[order])
        self.pseudocount = np.full(len(domain.actions), domain.pseudocount or 1.0)

    def refresh(self) -> bool:
        """Re-reads the priors if the domain's version moved; returns whether it did."""
        if self._source.get_domain(self.domain).version == self.version:
            return False
        self._load()
        return True

    def counts(self, keys: npt.ArrayLike) -> FloatArray:
        """alpha at each key: one row per key."""
        rows = key_rows(keys)
        result = np.tile(self.pseudocount, (rows.shape[0], 1))
        table = self._tables.get(rows.shape[1])
        if table is not None and len(table.keys):
            void = _as_void(rows)
            at = np.minimum(np.searchsorted(table.keys, void), len(table.keys) - 1)
            found = table.keys[at] == void
            result[found] = table.counts[at[found]]
        return result

    def pmf(
        self,
        keys: npt.ArrayLike,
        epsilon: float,
        q_values: npt.ArrayLike | None = None,
        *,
        dirichlet_sample: bool = False,
        rng: np.random.Generator | None = None,
    ) -> FloatArray:
        """Explore's distribution at each key, one row per key.

        (1 - epsilon) spread over each row's argmax of ``q_values`` (shape (N,
        n_actions)) plus epsilon times theta, the prior mean, or a draw
        theta ~ Dir(alpha) with ``dirichlet_sample``; theta itself without
        ``q_values``.
        """
        if not 0.0 <= epsilon <= 1.0:
            raise ValueError(f"epsilon must lie in [0, 1], got {epsilon}")
        alpha = self.counts(keys)
        if dirichlet_sample:
            theta = _generator(rng).standard_gamma(alpha)
            theta /= theta.sum(axis=1, keepdims=True)
        else:
            theta = alpha / alpha.sum(axis=1, keepdims=True)
        if q_values is None:
            return theta
        q = np.asarray(q_values, dtype=np.float64).reshape(theta.shape)
        greedy = q == q.max(axis=1, keepdims=True)
        mixed: FloatArray = epsilon * theta + (1.0 - epsilon) * greedy / greedy.sum(
            axis=1, keepdims=True
        )
        return mixed

    def explore(
        self,
        keys: npt.ArrayLike,
        epsilon: float,
        q_values: npt.ArrayLike | None = None,
        *,
        dirichlet_sample: bool = False,
        rng: np.random.Generator | None = None,
    ) -> tuple[IntArray, FloatArray]:
        """An action drawn at each key from ``pmf``, and the pmfs (one row per key)."""
        generator = _generator(rng)
        pmf = self.pmf(keys, epsilon, q_values, dirichlet_sample=dirichlet_sample, rng=generator)
        cumulative = np.cumsum(pmf, axis=1)
        u = generator.random((pmf.shape[0], 1)) * cumulative[:, -1:]
        actions = np.minimum((u >= cumulative).sum(axis=1), pmf.shape[1] - 1)
        return actions.astype(np.int64), pmf


def _generator(rng: np.random.Generator | None) -> np.random.Generator:
    return rng if rng is not None else np.random.default_rng()
