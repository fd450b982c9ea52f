"""Sensorimotor database: (q, x) samples with insertion index, origin and the sample count at
which each was added, plus k-nearest-neighbour search in motor space (q) and task space (x).

`SampleDatabase` answers queries with an incremental index (kin_learner.index.ForestIndex: a
brute-force buffer of the newest samples plus a few cKDTrees over older index ranges, merged in a
background thread), so queries stay fast and inserts never pause for a full rebuild.
`BruteForceDatabase` is the reference implementation with the same API (the test oracle and the
benchmark baseline). Both return exactly the same results: distances ascending, ties broken
towards the older (smaller) index, fewer than k when fewer samples qualify.

Threading: one writer thread adds and queries; the background builder builds trees, copies the
arrays ahead of their growth and pre-faults their pages (it never writes a row the writer owns). Call
wait_idle() to let pending merges finish (tests, benchmarks) and close() when done (later merges
then run synchronously); the builder thread only exists while it has work.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable

import numpy as np

from kin_common import origins
from kin_common.memory import populate
from kin_learner.index import Builder, ForestIndex, check_k, check_min_index, distances, topk

Accept = Callable[[np.ndarray], np.ndarray]  # indices (int64) -> bool mask of the same shape


class _Samples:
    """Growable sample arrays (amortised doubling) and the database API except the search."""

    def __init__(self, dof: int, task_dim: int = 2, capacity: int = 1024):
        if isinstance(dof, bool) or not isinstance(dof, int) or dof < 1:
            raise ValueError(f"dof: got {dof!r}; allowed: an int >= 1")
        if isinstance(task_dim, bool) or not isinstance(task_dim, int) or task_dim < 1:
            raise ValueError(f"task_dim: got {task_dim!r}; allowed: an int >= 1")
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 0:
            raise ValueError(f"capacity: got {capacity!r}; allowed: an int >= 0")
        self.dof, self.task_dim = dof, task_dim
        cap = max(16, capacity)
        self._q = np.empty((cap, dof))
        self._x = np.empty((cap, task_dim))
        self._origin = np.empty(cap, dtype=np.int8)
        self._added_at = np.empty(cap, dtype=np.int64)
        self._n = 0
        self._own = 0
        self._retired: np.ndarray | None = None  # bool per row once any row is retired
        self._n_retired = 0
        self._prefetched: dict[tuple, tuple] = {}  # (space, point bytes, k) -> (n, min_index, d, i)
        # prefetched answers used by a query / found but unusable (min_index moved past a full
        # top-k, or too many rows added since); queries with no prefetched answer count in neither
        self.prefetch_hits = self.prefetch_misses = 0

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

    @property
    def retired(self) -> np.ndarray:
        """Per row: retired (kept, but no longer answered by any search). See retire()."""
        if self._retired is None:
            return np.zeros(self._n, dtype=bool)
        return self._size_retired()[: self._n]

    @property
    def retired_count(self) -> int:
        return self._n_retired

    @property
    def live_count(self) -> int:
        """Rows a search can return (all but the retired)."""
        return self._n - self._n_retired

    def retire(self, indices) -> int:
        """Take rows out of every later search (nearest_*, prefetch, the models' dense scans)
        without deleting them: indices stay stable and the row stays in q, x, origin. Retiring
        is final. Returns how many rows were newly retired."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= self._n):
            raise ValueError(f"indices: got values in [{idx.min()}, {idx.max()}]; allowed: 0..{self._n - 1}")
        if self._retired is None and idx.size == 0:
            return 0
        self._size_retired()
        new = int(np.count_nonzero(~self._retired[idx]))
        self._retired[idx] = True
        self._n_retired = int(np.count_nonzero(self._retired[: self._n]))
        self._prefetched.clear()  # answers found before may hold rows retired now
        return new

    def _size_retired(self) -> np.ndarray:
        # the flags cover the capacity (rows added after a retire() are live: False), and are
        # grown here rather than with the sample arrays, which grow on several paths
        cap = self._q.shape[0]
        if self._retired is None or self._retired.shape[0] < cap:
            flags = np.zeros(cap, dtype=bool)
            if self._retired is not None:
                flags[: self._retired.shape[0]] = self._retired
            self._retired = flags
        return self._retired

    def _live(self, accept: Accept | None) -> Accept | None:
        """accept narrowed to the rows not retired (the search filter every query uses)."""
        if not self._n_retired:
            return accept
        dead = self._size_retired()
        if accept is None:
            return lambda idx: ~dead[idx]
        return lambda idx: ~dead[idx] & np.asarray(accept(idx), dtype=bool)

    # -- insertion --------------------------------------------------------------------------
    def add(self, q, x, origin: int = origins.OWN) -> int:
        """Add one sample; returns its index. Same checks and effect as add_batch of one row."""
        q = np.asarray(q, dtype=float)
        x = np.asarray(x, dtype=float)
        if q.size != self.dof or x.size != self.task_dim or type(origin) is not int or not -128 <= origin <= 127:
            return int(self.add_batch(q[None], x[None], origin)[0])  # the general path names what is wrong
        # q @ q + x @ x is finite for finite values (a cheap test), except on overflow: check exactly
        if not math.isfinite(q.ravel() @ q.ravel() + x.ravel() @ x.ravel()) and not (
                np.isfinite(q).all() and np.isfinite(x).all()):
            raise ValueError("q, x: got non-finite values; allowed: finite numbers only")
        i = self._n
        self._reserve(i + 1)
        self._q[i], self._x[i], self._origin[i] = q.ravel(), x.ravel(), origin
        self._added_at[i] = self._own
        if origin == origins.OWN:
            self._own += 1
        self._n = i + 1
        self._appended()
        return i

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
        is_own = org == origins.OWN
        self._added_at[s] = self._own + np.cumsum(is_own) - is_own  # own count before each one
        self._own += int(np.count_nonzero(is_own))
        self._n += m
        self._appended()
        return np.arange(s.start, s.stop, dtype=np.int64)

    def _appended(self) -> None:
        """Hook: rows [old n, n) were just written."""

    _GROWN = ("_q", "_x", "_origin", "_added_at")

    def _reserve(self, need: int) -> None:
        cap = self._q.shape[0]
        if need <= cap:
            return
        new = max(need, cap * 2)
        for name in self._GROWN:
            old = getattr(self, name)
            arr = np.empty((new,) + old.shape[1:], dtype=old.dtype)
            arr[: self._n] = old[: self._n]
            setattr(self, name, arr)

    # -- neighbour search ---------------------------------------------------------------------
    def nearest_x(self, x, k: int, min_index: int = 0, accept: Accept | None = None):
        """k nearest samples to task-space point x: (distances, indices), ascending.

        Only samples with index >= min_index and (if given) accept(index) True are considered;
        fewer than k are returned when fewer qualify (possibly none). accept must be elementwise:
        mask[j] may depend only on indices[j] (it is called on candidate subsets).
        """
        return self._cached_or_nearest("x", self._point(x, self.task_dim, "x"), check_k(k),
                                       check_min_index(min_index), accept)

    def nearest_q(self, q, k: int, min_index: int = 0, accept: Accept | None = None):
        """k nearest samples to motor-space point q: (distances, indices), ascending."""
        return self._cached_or_nearest("q", self._point(q, self.dof, "q"), check_k(k),
                                       check_min_index(min_index), accept)

    # -- prefetch: a query answered ahead of time ------------------------------------------------
    # A learner knows its next query before the sample it waits for arrives (the next sub-target
    # of a movement). prefetch_x/q answer it over the rows there are now and keep the answer;
    # the real query later merges it with the rows added since. Exact: rows only ever append,
    # and a row left out of a full top-k (ordered by distance, then index) stays beaten by the
    # k rows kept, whatever comes later. Queries with accept are never served from it.
    _PREFETCH_SLOTS = 4
    _PREFETCH_MAX_NEW = 64  # more rows added since: the merge would cost a query; ask afresh

    def prefetch_x(self, x, k: int, min_index: int = 0):
        """nearest_x(x, k, min_index) now, kept for a later identical query; returns it."""
        return self._prefetch("x", self._point(x, self.task_dim, "x"), check_k(k), check_min_index(min_index))

    def prefetch_q(self, q, k: int, min_index: int = 0):
        """nearest_q(q, k, min_index) now, kept for a later identical query; returns it."""
        return self._prefetch("q", self._point(q, self.dof, "q"), check_k(k), check_min_index(min_index))

    def _prefetch(self, space, p, k, min_index):
        # Retired rows are filtered here too; retire() drops every kept answer, and rows added
        # later are never retired at insertion, so the merge needs no filter.
        d, i = self._nearest(space, p, k, min_index, self._live(None))
        if k == 0:
            return d, i
        slots, key = self._prefetched, (space, p.tobytes(), k)
        slots.pop(key, None)  # a refreshed entry becomes the newest
        slots[key] = (self._n, min_index, d.copy(), i.copy())  # the caller may change its own
        if len(slots) > self._PREFETCH_SLOTS:
            del slots[next(iter(slots))]  # the oldest
        return d, i

    def _cached_or_nearest(self, space, p, k, min_index, accept):
        if accept is None and self._prefetched:
            hit = self._prefetched.pop((space, p.tobytes(), k), None)
            if hit is not None:
                res = self._merge_prefetched(space, p, k, min_index, *hit)
                if res is not None:
                    self.prefetch_hits += 1
                    return res
                self.prefetch_misses += 1
        return self._nearest(space, p, k, min_index, self._live(accept))

    def _merge_prefetched(self, space, p, k, min_index, n_at, m_at, d, i):
        n = self._n
        if min_index < m_at or n - n_at > self._PREFETCH_MAX_NEW:
            return None
        if min_index > m_at:
            keep = i >= min_index
            if not keep.all():
                if i.size == k:  # a full top-k lost rows: what replaces them was never looked at
                    return None
                d, i = d[keep], i[keep]  # fewer than k: every qualifying row was in it
        lo = max(n_at, min_index)
        if lo >= n:
            return d.copy(), i.copy()
        pts = (self._x if space == "x" else self._q)[lo:n]
        return topk(np.concatenate((d, distances(pts, p))),
                    np.concatenate((i, np.arange(lo, n, dtype=np.int64))), k)

    def nearest_x_batch(self, X, k: int, min_index: int = 0):
        """nearest_x for each row of X (n, task_dim): (n, k) distances and int64 indices,
        padded with inf and -1 where fewer than k samples qualify."""
        return self._nearest_batch("x", self._points(X, self.task_dim, "X"), check_k(k),
                                   check_min_index(min_index))

    def nearest_q_batch(self, Q, k: int, min_index: int = 0):
        """nearest_q for each row of Q (n, dof); see nearest_x_batch."""
        return self._nearest_batch("q", self._points(Q, self.dof, "Q"), check_k(k),
                                   check_min_index(min_index))

    @staticmethod
    def _point(p, dim: int, name: str) -> np.ndarray:
        if type(p) is not np.ndarray or p.dtype != np.float64 or p.shape != (dim,):
            p = np.asarray(p, dtype=float).reshape(dim)
        # p @ p is finite for finite p (a cheap test), except on overflow: then check exactly
        if not math.isfinite(p @ p) and not np.isfinite(p).all():
            raise ValueError(f"{name}: got {p!r}; allowed: finite numbers only")
        return p

    @staticmethod
    def _points(P, dim: int, name: str) -> np.ndarray:
        P = np.ascontiguousarray(P, dtype=float).reshape(-1, dim)
        if not np.all(np.isfinite(P)):
            raise ValueError(f"{name}: got non-finite values; allowed: finite numbers only")
        return P

    def _nearest(self, space, p, k, min_index, accept):
        raise NotImplementedError

    def _nearest_batch(self, space, P, k, min_index):
        D = np.full((P.shape[0], k), np.inf)
        ix = np.full((P.shape[0], k), -1, dtype=np.int64)
        live = self._live(None)
        for r, p in enumerate(P):
            d, i = self._nearest(space, p, k, min_index, live)
            D[r, : d.size], ix[r, : d.size] = d, i
        return D, ix

    # -- lifecycle ----------------------------------------------------------------------------
    def wait_idle(self, timeout: float | None = None) -> bool:
        """Block until background index work is done; True unless the timeout expired."""
        return True

    def close(self) -> None:
        """Stop background work (the database stays usable; merges then run synchronously)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- persistence --------------------------------------------------------------------------
    @classmethod
    def from_store(cls, store, run: str | None = None, robot: str | None = None, **kwargs):
        """A database holding every sample of (run, robot) in `store` (a kin_learner.store
        SampleStore; defaults: the store's own run/robot), in insertion order.

        Raises ValueError if the stored indices are not 0..n-1 or the stored added_at values
        disagree with the origin sequence (the database recomputes them)."""
        s = store.load(run, robot)
        n = s["idx"].size
        if n and not np.array_equal(s["idx"], np.arange(n)):
            first = int(np.flatnonzero(s["idx"] != np.arange(n))[0])
            raise ValueError(f"store: index {first} is missing; allowed: contiguous indices 0..n-1")
        dof = s["q"].shape[1] if n else kwargs.pop("dof")
        task_dim = s["x"].shape[1] if n else kwargs.pop("task_dim", 2)
        kwargs.pop("dof", None)
        kwargs.pop("task_dim", None)
        db = cls(dof, task_dim, max(1024, n), **kwargs)
        if n:
            db.add_batch(s["q"], s["x"], s["origin"])
            if not np.array_equal(db.added_at, s["added_at"]):
                db.close()
                raise ValueError("store: added_at disagrees with the origin sequence; allowed: "
                                 "own-sample counts as recorded by SampleDatabase")
        return db


class BruteForceDatabase(_Samples):
    """Reference implementation: a full scan per query (exact; the test oracle and bench baseline)."""

    def _nearest(self, space, p, k, min_index, accept):
        pts = self.x if space == "x" else self.q
        idx = np.arange(min_index, self._n, dtype=np.int64)
        if accept is not None and idx.size:
            idx = idx[np.asarray(accept(idx), dtype=bool)]
        if idx.size == 0 or k <= 0:
            return np.empty(0), np.empty(0, dtype=np.int64)
        return topk(distances(pts[idx], p), idx, k)


class SampleDatabase(_Samples):
    """Growable store of samples. Index i is the i-th inserted sample (0-based, never reused).

    Keyword-only tuning (defaults are what the benchmark measured): background=False builds
    index trees synchronously on the writer's thread (deterministic, for tests); buffer_size is
    how many newest samples are scanned by brute force before a merge; the big tree is rebuilt
    once the tail tree reaches 1/fanout of it (less rebuilding vs. a cheaper tail).
    """

    def __init__(self, dof: int, task_dim: int = 2, capacity: int = 1024, *,
                 background: bool = True, buffer_size: int = 256, fanout: int = 32):
        self._pregrow: dict | None = None
        self._populated = 0  # rows [0, this) of the arrays are pre-faulted or written
        self.grown_ahead = 0  # growths that swapped in arrays copied ahead (diagnostics, tests)
        super().__init__(dof, task_dim, capacity)
        self._builder = Builder(background)
        self._xi, self._qi = (ForestIndex(dim, self._builder, buffer_size=buffer_size, fanout=fanout)
                              for dim in (task_dim, dof))

    def _appended(self) -> None:
        self._xi.sync(self._x, self._n)
        self._qi.sync(self._q, self._n)

    # -- growth without a pause ----------------------------------------------------------------
    # Doubling 1e6 rows copies ~50 MB into fresh pages: ~17 ms on the writer's thread. Instead,
    # from 3/4 of the capacity on, the builder copies the rows into the next arrays in chunks
    # (rows never change once written, so copying them while the writer appends is safe), and
    # catches up whenever a chunk's worth has been added; the writer then copies only the last
    # few rows and swaps.
    #
    # Page faults: the writer's first write to each fresh page of the arrays costs a fault, and
    # on this project's VMs a few of them per 1e5 rows stalled it ~5 ms. The builder therefore
    # pre-faults the pages ahead of the writer (madvise POPULATE_WRITE: contents untouched, so
    # it is safe beside the writer), _AHEAD rows at a time; memory stays what the rows use.
    _PREGROW_MIN = 1 << 17  # smaller arrays double in about a millisecond: inline
    _CHUNK = 1 << 14
    _AHEAD = 1 << 14

    def _reserve(self, need: int) -> None:
        cap = self._q.shape[0]
        box = self._pregrow
        if need <= cap:
            # both only for a growing database with a builder thread: a bulk load (from_store)
            # fills its capacity at once, and a synchronous copy would not save anything
            growing = cap >= self._PREGROW_MIN and need - self._n <= self._CHUNK and self._builder.background
            if growing and need + (self._AHEAD >> 1) > self._populated and self._populated < cap:
                start, self._populated = self._populated, min(cap, max(need, self._populated) + self._AHEAD)
                self._builder.submit(self._populate_job(start, self._populated))
            if box is None:
                if growing and need * 4 >= cap * 3:
                    self._pregrow = {"arrays": None, "copied": 0, "running": True, "cancel": False,
                                     "lock": threading.Lock()}
                    self._builder.submit(self._pregrow_job(self._pregrow, cap * 2))
            elif not box["running"] and self._n - box["copied"] >= self._CHUNK:
                box["running"] = True
                self._builder.submit(self._pregrow_job(box, cap * 2))
            return
        self._pregrow = None
        if box is not None:
            with box["lock"]:  # waits for at most one chunk; the job then sees cancel and stops
                box["cancel"] = True  # also when it is dropped: its copies refer to these arrays
                arrays, start = box["arrays"], box["copied"]
            if arrays is not None and arrays[0].shape[0] >= need:
                n = self._n
                for name, new in zip(self._GROWN, arrays, strict=True):
                    new[start:n] = getattr(self, name)[start:n]
                    setattr(self, name, new)
                self.grown_ahead += 1
                self._populated = n
                return
        super()._reserve(need)
        self._populated = self._n

    def _populate_job(self, start: int, stop: int):
        arrays = [getattr(self, name) for name in self._GROWN]  # the arrays of this capacity

        def job():
            if arrays[0] is not self._q:  # grown since: these arrays get no more rows
                return
            for a in arrays:
                if not populate(a, start, stop):
                    return

        return job

    def _pregrow_job(self, box: dict, new_cap: int):
        olds = [getattr(self, name) for name in self._GROWN]

        def job():
            if box["cancel"]:
                return
            if box["arrays"] is None:
                box["arrays"] = [np.empty((new_cap,) + a.shape[1:], dtype=a.dtype) for a in olds]
            arrays, done = box["arrays"], box["copied"]
            while True:
                with box["lock"]:  # n read and chunk copied before the writer can swap arrays
                    n = self._n  # rows below n are final
                    if box["cancel"] or done >= n:
                        break
                    stop = min(n, done + self._CHUNK)
                    for a, new in zip(olds, arrays, strict=True):
                        new[done:stop] = a[done:stop]
                    done = box["copied"] = stop  # one chunk at a time: the GIL is free in between
            box["running"] = False

        return job

    def _nearest(self, space, p, k, min_index, accept):
        return (self._xi if space == "x" else self._qi).query(p, k, min_index, accept)

    def _nearest_batch(self, space, P, k, min_index):
        if self._n_retired:  # the batched tree query takes no filter: one filtered query per row
            return super()._nearest_batch(space, P, k, min_index)
        return (self._xi if space == "x" else self._qi).query_batch(P, k, min_index)

    def wait_idle(self, timeout: float | None = None) -> bool:
        return self._builder.wait_idle(timeout)

    def close(self) -> None:
        self._builder.close()

    @property
    def index_layout(self) -> dict[str, list[tuple[int, int]]]:
        """Tree index ranges, oldest first, then the buffer range, per space (diagnostics)."""
        return {"x": self._xi.layout, "q": self._qi.layout}
