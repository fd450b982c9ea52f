"""Sensorimotor database: (q, x) samples with insertion index, origin and the sample count at
which each was added, plus k-nearest-neighbour search in motor space (q) and task space (x).

REFERENCE IMPLEMENTATION (brute force). The public API below is the contract the models use;
the internals are to be replaced by an incremental index that stays fast as the database grows.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from kin_common import origins

Accept = Callable[[np.ndarray], np.ndarray]  # indices (int64) -> bool mask of the same shape


class SampleDatabase:
    """Growable store of samples. Index i is the i-th inserted sample (0-based, never reused)."""

    def __init__(self, dof: int, task_dim: int = 2, capacity: int = 1024):
        if not isinstance(dof, int) or dof < 1:
            raise ValueError(f"dof: got {dof!r}; allowed: an int >= 1")
        if not isinstance(task_dim, int) or task_dim < 1:
            raise ValueError(f"task_dim: got {task_dim!r}; allowed: an int >= 1")
        self.dof, self.task_dim = dof, task_dim
        cap = max(16, int(capacity))
        self._q = np.empty((cap, dof))
        self._x = np.empty((cap, task_dim))
        self._origin = np.empty(cap, dtype=np.int8)
        self._added_at = np.empty(cap, dtype=np.int64)
        self._n = 0
        self._own = 0

    # -- size and views -------------------------------------------------------------------
    def __len__(self) -> int:
        return self._n

    @property
    def own_count(self) -> int:
        """How many samples of origin OWN have been added (the robot's own sample clock)."""
        return self._own

    @property
    def q(self) -> np.ndarray:
        return self._q[: self._n]

    @property
    def x(self) -> np.ndarray:
        return self._x[: self._n]

    @property
    def origin(self) -> np.ndarray:
        return self._origin[: self._n]

    @property
    def added_at(self) -> np.ndarray:
        """own_count at the moment each sample was added (before counting it)."""
        return self._added_at[: self._n]

    # -- insertion --------------------------------------------------------------------------
    def add(self, q, x, origin: int = origins.OWN) -> int:
        return int(self.add_batch(np.asarray(q, float)[None], np.asarray(x, float)[None], origin)[0])

    def add_batch(self, q, x, origin: int | np.ndarray = origins.OWN) -> np.ndarray:
        q = np.asarray(q, dtype=float).reshape(-1, self.dof)
        x = np.asarray(x, dtype=float).reshape(-1, self.task_dim)
        if q.shape[0] != x.shape[0]:
            raise ValueError(f"q and x: got {q.shape[0]} and {x.shape[0]} rows; allowed: equal counts")
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(x))):
            raise ValueError("q, x: got non-finite values; allowed: finite numbers only")
        m = q.shape[0]
        org = np.broadcast_to(np.asarray(origin, dtype=np.int8), (m,))
        self._reserve(self._n + m)
        s = slice(self._n, self._n + m)
        self._q[s], self._x[s], self._origin[s] = q, x, org
        own_before = self._own + np.concatenate([[0], np.cumsum(org == origins.OWN)[:-1]])
        self._added_at[s] = own_before
        self._own += int(np.count_nonzero(org == origins.OWN))
        self._n += m
        return np.arange(s.start, s.stop, dtype=np.int64)

    def _reserve(self, need: int) -> None:
        cap = self._q.shape[0]
        if need <= cap:
            return
        new = max(need, cap * 2)
        for name in ("_q", "_x", "_origin", "_added_at"):
            old = getattr(self, name)
            arr = np.empty((new,) + old.shape[1:], dtype=old.dtype)
            arr[: self._n] = old[: self._n]
            setattr(self, name, arr)

    # -- neighbour search ---------------------------------------------------------------------
    def nearest_x(self, x, k: int, min_index: int = 0, accept: Accept | None = None):
        """k nearest samples to task-space point x: (distances, indices), ascending.

        Only samples with index >= min_index and (if given) accept(index) True are considered;
        fewer than k are returned when fewer qualify (possibly none).
        """
        return self._nearest(self.x, np.asarray(x, float).reshape(self.task_dim), k, min_index, accept)

    def nearest_q(self, q, k: int, min_index: int = 0, accept: Accept | None = None):
        """k nearest samples to motor-space point q: (distances, indices), ascending."""
        return self._nearest(self.q, np.asarray(q, float).reshape(self.dof), k, min_index, accept)

    def _nearest(self, pts, p, k, min_index, accept):
        idx = np.arange(max(0, min_index), self._n, dtype=np.int64)
        if accept is not None and idx.size:
            idx = idx[accept(idx)]
        if idx.size == 0 or k <= 0:
            return np.empty(0), np.empty(0, dtype=np.int64)
        d = np.linalg.norm(pts[idx] - p, axis=1)
        k = min(k, idx.size)
        part = np.argpartition(d, k - 1)[:k] if k < idx.size else np.arange(idx.size)
        order = part[np.lexsort((idx[part], d[part]))]  # ties: older sample first
        return d[order], idx[order]
