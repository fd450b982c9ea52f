"""Incremental exact k-nearest-neighbour index over a growing point set (pure numpy/scipy).

Design: a big tree, a tail tree and a buffer.

* Points are the rows [0, n) of a growable array owned by the caller (the sample database);
  a row never changes once written, so everything below may keep views into it.
* The newest rows [covered, n) form a small brute-force *buffer*.
* The older rows [0, covered) are covered by static `cKDTree`s over contiguous, disjoint
  insertion ranges: a *big* tree over [0, a) and a *tail* tree over [a, covered). When the
  buffer reaches `buffer_size`, a background job rebuilds the tail with it (a small merge);
  once the tail reaches 1/`fanout` of the big tree, the next job rebuilds everything covered
  into a new big tree (a big merge), and small merges scheduled meanwhile stay above its
  range. Each new tree is swapped in atomically (one reference assignment under a lock);
  queries meanwhile use the old trees plus the buffer, so there is never a rebuild-everything
  pause on the writer's thread: cKDTree construction releases the GIL. (One builder thread,
  not one per kind of merge: on 2 cores a second one doubled the writer's steps over 5 ms at
  1e6 samples, 5 -> 12-13 in two runs each. A lower priority for it did not help, 5 and 10
  against 12 and 3, and risks the writer waiting for a preempted builder that holds the GIL.)
  While a big merge runs, small merges queue behind it and the buffer grows past
  `buffer_size`.
* Why two trees and not a log-structured forest (one tree per size class, as before): every
  tree lookup has a fixed cost of ~4 us (all a 3000-point tree costs; 8-11 us in a 1e6 one),
  and with two searches per inverse query the forest's 3-4 trees at 1e6 samples cost more than
  rebuilding the big tree more often (bench_models at 1e6, median inverse query over the last
  tenth of the growth: 76-82 us -> 65-70 us, three runs each; building work
  n / (2 fanout buffer_size) + fanout points per sample, ~80 on average from 5e5 to 1e6
  against the forest's ~20).
* Because trees cover contiguous index ranges, `min_index` skips whole trees and over-queries
  only the one straddling it.

Exactness: results equal a brute-force scan ordered by (distance, index). cKDTree distances are
used only to *bound* which points can matter, with a relative margin `_REL`; the distances that
are compared and returned are recomputed with `distances()` (the formula the brute-force oracle
uses), and ties are resolved by index, including ties that straddle the k-th place (a
tie-certification check falls back to a radius query that returns all tied points).

Speed: a cKDTree k-NN query costs ~12-15 us of fixed Python overhead, a radius query ~4 us. For
queries without `accept`, the index therefore first tries radius queries on every tree with a
radius predicted from recent k-th neighbour distances (normalised by point density); if fewer
than k points come back inside the certified radius it falls back to the general path, which
k-NN-queries the largest tree and radius-queries the rest with the k-th distance found.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree

Accept = Callable[[np.ndarray], np.ndarray]  # indices (int64) -> bool mask of the same shape

_REL = 1e-9  # relative error allowed between cKDTree's distance and ours (real error ~1e-15)
_ABS = 1e-150  # absolute slack: distances whose squares underflow
# Gathers use ndarray.take(axis=0): for a few hundred rows it is ~7x cheaper than data[idx]
# (same values), and np.fromiter turns a ball query's list into indices in half the time of
# np.array; both matter at ~20 us per query.
_EMPTY_D = np.empty(0)
_EMPTY_I = np.empty(0, dtype=np.int64)
# balanced (median) splits: the sliding-midpoint build (balanced_tree=False) is faster but holds
# the GIL for most of its run (measured: 40+ ms main-thread stalls per 1e6 build); this one does not
_TREE_OPTS = dict(leafsize=32, compact_nodes=False, copy_data=False)


_COLUMNWISE_ROWS = 256  # from here on, one column at a time is faster (bench: 1.8x at 4000 rows)


def distances(pts: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Euclidean distances of the rows of pts (..., m, d) to p (d,) or (..., 1, d).

    The single formula used everywhere (index and brute-force oracle): the squared differences
    are summed column by column, left to right, so every row's value comes from the same IEEE
    operations whatever the batch shape and ties are decided identically everywhere. (For
    d < 8 this is bit-identical to np.linalg.norm(axis=-1), which sums sequentially there too.)
    Two ways to the same numbers: few rows, one broadcast subtraction (fewer numpy calls); many
    rows, one column at a time (a broadcast over rows of 2-3 values runs a tiny inner loop per
    row: 6 us for 1000 x 3).
    """
    if pts.size > _COLUMNWISE_ROWS * pts.shape[-1]:
        s = pts[..., 0] - p[..., 0]
        s *= s
        for j in range(1, pts.shape[-1]):
            c = pts[..., j] - p[..., j]
            c *= c
            s += c
        return np.sqrt(s, out=s)
    diff = pts - p
    diff *= diff
    s = diff[..., 0].copy() if diff.shape[-1] == 1 else diff[..., 0] + diff[..., 1]
    for j in range(2, diff.shape[-1]):
        s += diff[..., j]
    return np.sqrt(s, out=s)


_INTS = (int, np.integer)


def check_k(k) -> int:
    if type(k) is int and k >= 0:  # fast path
        return k
    if isinstance(k, bool) or not isinstance(k, _INTS) or k < 0:
        raise ValueError(f"k: got {k!r}; allowed: an int >= 0")
    return int(k)


def check_min_index(min_index) -> int:
    if type(min_index) is int:  # fast path
        return min_index if min_index > 0 else 0
    if isinstance(min_index, bool) or not isinstance(min_index, _INTS):
        raise ValueError(f"min_index: got {min_index!r}; allowed: an int (negative means 0)")
    return max(0, int(min_index))


def _up(r: float) -> float:
    """A radius certainly >= every cKDTree distance of a point whose exact distance is <= r."""
    return r * (1.0 + _REL) + _ABS


def _down(r: float) -> float:
    """A bound certainly <= the exact distance of a point whose cKDTree distance is >= r."""
    return r * (1.0 - _REL) - _ABS


def topk(d: np.ndarray, idx: np.ndarray, k: int):
    """The k smallest by (distance, index), ascending."""
    if d.size > k:
        # keep everything up to the k-th distance (ties included), then order exactly
        kth = np.partition(d, k - 1)[k - 1]
        keep = d <= kth
        d, idx = d[keep], idx[keep]
    order = np.lexsort((idx, d))[:k]
    return d[order], idx[order]


class Builder:
    """One background worker thread running index merge jobs in submission order.

    The thread lingers `linger_s` after its last job, then exits: a database that is growing
    keeps one thread (starting a thread costs ~0.3 ms on the writer's side, once per merge
    otherwise), an idle one owns none. After close(), jobs run synchronously in the submitting
    thread.
    """

    def __init__(self, background: bool = True, linger_s: float = 1.0):
        self._cv = threading.Condition(threading.Lock())
        self._jobs: deque[Callable[[], None]] = deque()
        self._thread: threading.Thread | None = None
        self._running = False  # a job has been taken and not finished
        self._closed = not background
        self._linger = linger_s
        self._error: BaseException | None = None

    def submit(self, job: Callable[[], None]) -> None:
        with self._cv:
            if not self._closed:
                self._jobs.append(job)
                if self._thread is None:
                    self._thread = threading.Thread(target=self._run, name="kin-index-builder", daemon=True)
                    self._thread.start()
                else:
                    self._cv.notify_all()
                return
        job()  # closed / synchronous mode

    def _run(self) -> None:
        while True:
            with self._cv:
                self._running = False
                while not self._jobs:
                    self._cv.notify_all()  # idle: wakes wait_idle()
                    if self._closed or not self._cv.wait(self._linger) and not self._jobs:
                        self._thread = None
                        self._cv.notify_all()
                        return
                job = self._jobs.popleft()
                self._running = True
            try:
                job()
            except BaseException as e:  # noqa: BLE001 - surfaced by wait_idle()
                self._error = e
            job = None  # a lingering thread must not keep the last job's arrays alive

    @property
    def background(self) -> bool:
        """Jobs run on the builder thread (not closed, not synchronous)."""
        return not self._closed

    @property
    def busy(self) -> bool:
        """A job is queued or running."""
        with self._cv:
            return self._running or bool(self._jobs)

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Block until no job is queued or running (follow-up jobs included). Re-raises a job's error."""
        with self._cv:
            done = self._cv.wait_for(lambda: not self._jobs and not self._running, timeout)
            err, self._error = self._error, None
        if err is not None:
            raise RuntimeError("index builder job failed") from err
        return done

    def close(self) -> None:
        """Finish queued work, stop the thread, then run future jobs synchronously. Idempotent.
        From a job itself it does not wait (that job is the running one): the thread finishes
        the queue and exits."""
        if threading.current_thread() is not self._thread:
            self.wait_idle()
        with self._cv:
            self._closed = True
            self._cv.notify_all()
            thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join()


class _Tree:
    __slots__ = ("start", "stop", "kd")

    def __init__(self, start: int, stop: int, kd: cKDTree):
        self.start, self.stop, self.kd = start, stop, kd

    @property
    def size(self) -> int:
        return self.stop - self.start


class ForestIndex:
    """Exact k-NN over rows [0, n) of a caller-owned array, with background merges.

    Layout (module docstring): a big tree, a tail tree and the buffer (three trees if a small
    merge finishes before a big one in flight, which a Builder never does but the index allows).
    Building work per sample: about n / (2 fanout buffer_size) + fanout points.

    Thread model: one writer calls sync(); queries may come from any thread (they read one
    consistent snapshot); merge jobs run on `builder`, in any order (a builder runs them in
    submission order; the index does not depend on it).
    """

    def __init__(self, dim: int, builder: Builder | None = None, *, buffer_size: int = 256,
                 fanout: int = 32):
        if not isinstance(buffer_size, int) or buffer_size < 1:
            raise ValueError(f"buffer_size: got {buffer_size!r}; allowed: an int >= 1")
        if not isinstance(fanout, int) or fanout < 1:
            raise ValueError(f"fanout: got {fanout!r}; allowed: an int >= 1")
        self.dim = dim
        self.buffer_size, self.fanout = buffer_size, fanout
        self._builder = builder if builder is not None else Builder()
        self._lock = threading.RLock()
        self._data = np.empty((0, dim))
        self._n = 0
        self._trees: tuple[_Tree, ...] = ()
        self._covered = 0
        self._view = (self._trees, 0, self._data, 0)
        self._pending = False  # a small merge is queued or running
        self._big_stop: int | None = None  # the range [0, this) of a big merge queued or running
        # radius prediction: log(k-th distance) - log(k / n_candidates) / dim, smoothed
        # predicted radius: aim at about 16 + 4k points inside it (k expected at the typical
        # k-th distance), so a miss (fewer than k inside) is rare even where density varies
        self._log_safety = [0.0] + [math.log((16 + 4 * k) / k) / dim for k in range(1, 65)]
        self._guess: dict[int, float] = {}
        self.misses = 0  # queries whose predicted radius did not certify k points
        self._hits = 0  # queries it did certify (every 8th one updates the guess)
        self.merges = 0

    # -- writer side ---------------------------------------------------------------------------
    def sync(self, data: np.ndarray, n: int) -> None:
        """Rows [0, n) of `data` (C-contiguous float64, rows never modified) are the points."""
        with self._lock:
            self._data, self._n = data, n
            self._view = (self._trees, self._covered, data, n)
            self._maybe_schedule()

    def _maybe_schedule(self) -> None:
        # lock held
        trees, covered = self._trees, self._covered
        # a big merge starts only between small merges, so its range [0, covered) never
        # overlaps one in flight; small merges scheduled after it stay above its stop
        if (self._big_stop is None and not self._pending and len(trees) >= 2
                and self.fanout * (covered - trees[0].stop) >= trees[0].size):
            self._big_stop = covered
            view = self._data[:covered]
            self._builder.submit(lambda s=covered, v=view: self._merge(0, s, v, big=True))
        # (a synchronous builder has run that merge, and what it scheduled, by now: re-read)
        trees, covered, n = self._trees, self._covered, self._n
        if self._pending or n - covered < self.buffer_size:
            return
        # the buffer and every tail tree above the big tree (or the big merge's range) become one
        barrier = self._big_stop if self._big_stop is not None else trees[0].stop if trees else 0
        start = min([t.start for t in trees if t.start >= barrier], default=covered)
        view = self._data[start:n]
        self._pending = True
        self._builder.submit(lambda a=start, b=n, v=view: self._merge(a, b, v, big=False))

    def _merge(self, start: int, stop: int, view: np.ndarray, big: bool) -> None:
        try:
            kd = cKDTree(view, **_TREE_OPTS)  # releases the GIL while building
        except BaseException:
            with self._lock:
                if big:
                    self._big_stop = None
                else:
                    self._pending = False
            raise
        with self._lock:
            new = _Tree(start, stop, kd)
            if big:  # replaces the trees below stop; the tail above it stays
                self._trees = (new,) + tuple(t for t in self._trees if t.start >= stop)
                self._big_stop = None
            else:  # replaces the trees above start
                self._trees = tuple(t for t in self._trees if t.stop <= start) + (new,)
                self._pending = False
            self._covered = self._trees[-1].stop
            self._view = (self._trees, self._covered, self._data, self._n)
            self.merges += 1
            self._maybe_schedule()

    @property
    def layout(self) -> list[tuple[int, int]]:
        """Index ranges of the trees, oldest first, then the buffer range (for tests/diagnostics)."""
        with self._lock:
            return [(t.start, t.stop) for t in self._trees] + [(self._covered, self._n)]

    def _snapshot(self):
        # One consistent (trees, covered, data, n), replaced whole under the lock by the writer
        # and by merges; reading one attribute is atomic, so queries need not take the lock.
        return self._view

    # -- single queries -------------------------------------------------------------------------
    def query(self, p: np.ndarray, k: int, min_index: int = 0, accept: Accept | None = None):
        """k nearest rows to p among indices >= min_index with accept(index) True (if given)."""
        trees, covered, data, n = self._snapshot()
        m = min_index
        if k <= 0 or m >= n:
            return _EMPTY_D, _EMPTY_I
        if m:
            trees = tuple(t for t in trees if t.stop > m)
        if accept is None and trees:
            g = self._guess.get(k)
            if g is not None and k < len(self._log_safety):
                res = self._query_guess(p, k, m, trees, covered, data, n, g)
                if res is not None:
                    return res
                self.misses += 1
        d, i = self._query_general(p, k, m, accept, trees, covered, data, n)
        if accept is None and trees and d.size == k:
            self._learn(k, n - m, float(d[-1]))
        return d, i

    def _learn(self, k: int, n_cand: int, dk: float) -> None:
        if dk <= 0.0 or not math.isfinite(dk):
            return
        obs = math.log(dk) - math.log(k / n_cand) / self.dim
        g = self._guess.get(k)
        if g is None:
            self._guess[k] = obs
        else:  # smoothed, and one outlier (e.g. an unreachable goal) moves it by at most 0.5
            self._guess[k] = g + 0.25 * max(-2.0, min(2.0, obs - g))

    def _query_guess(self, p, k, m, trees, covered, data, n, g):
        """Radius queries with a predicted radius; None if it did not certify k points.

        Hot path (most queries): one cKDTree radius query per tree (~4 us each) plus one scan
        of the buffer, with as few numpy calls as possible. Trees return their hits sorted
        and cover ascending disjoint ranges, and the buffer comes last, so the candidates are
        in index order: the first minimum (argmin) and a stable sort then break distance ties
        towards the smaller index, as the oracle does, with no tie check of their own."""
        rb = math.exp(g + self._log_safety[k] + math.log(k / (n - m)) / self.dim)
        parts = []
        for t in trees:
            loc = t.kd.query_ball_point(p, rb, return_sorted=True)
            if loc:
                ids = np.fromiter(loc, np.int64, len(loc))
                if t.start:
                    ids += t.start
                parts.append(ids)
        lo = max(covered, m)
        if lo < n:
            parts.append(np.arange(lo, n, dtype=np.int64))
        if not parts:
            return None
        gi = np.concatenate(parts) if len(parts) > 1 else parts[0]
        if trees[0].start < m:
            gi = gi[gi >= m]
            if gi.size == 0:  # the radius found only rows older than min_index
                return None
        d = distances(data.take(gi, axis=0), p)
        rc = _down(rb)  # every point with exact distance <= rc is certainly found
        if k == 1:
            j = d.argmin()
            if not d[j] <= rc:
                return None
            res = d[j : j + 1], gi[j : j + 1]
        else:
            sel = (d <= rc).nonzero()[0]
            if sel.size < k:
                return None
            d = d[sel]
            order = d.argsort(kind="stable")[:k]
            res = d[order], gi[sel[order]]
        self._hits += 1
        if not self._hits & 7:  # the guess tracks density, which changes slowly: sample it
            self._learn(k, n - m, float(res[0][-1]))
        return res

    def _query_general(self, p, k, m, accept, trees, covered, data, n):
        # sources: trees (largest qualifying count first), then the buffer
        trees = sorted(trees, key=lambda t: t.stop - max(t.start, m), reverse=True)
        parts_d, parts_i = [], []
        have, r = 0, math.inf  # r: an upper bound of the k-th distance once `have` >= k
        for t in trees:
            if r == math.inf:
                d, i = _tree_topk(t, p, k, m, accept, data)
            else:
                d, i = _tree_within(t, p, r, m, accept, data)
            if d.size:
                parts_d.append(d)
                parts_i.append(i)
                have += d.size
                if r == math.inf and have >= k:
                    r = float(np.partition(np.concatenate(parts_d), k - 1)[k - 1])
        lo = max(covered, m)
        if lo < n:
            d = distances(data[lo:n], p)
            i = np.arange(lo, n, dtype=np.int64)
            if r < math.inf:
                keep = d <= r
                d, i = d[keep], i[keep]
            if accept is not None and i.size:
                ok = _accepted(accept, i)
                d, i = d[ok], i[ok]
            parts_d.append(d)
            parts_i.append(i)
        if not parts_d:
            return _EMPTY_D, _EMPTY_I
        return topk(np.concatenate(parts_d), np.concatenate(parts_i), k)

    # -- batched queries --------------------------------------------------------------------------
    def query_batch(self, P: np.ndarray, k: int, min_index: int = 0):
        """Row-wise query() for P (nq, dim): (nq, k) distances and indices, padded with inf / -1."""
        trees, covered, data, n = self._snapshot()
        nq, m = P.shape[0], min_index
        D = np.full((nq, k), np.inf)
        Ix = np.full((nq, k), -1, dtype=np.int64)
        if k == 0 or nq == 0 or m >= n:
            return D, Ix
        cols_d, cols_i = [], []
        bad = np.zeros(nq, dtype=bool)  # rows whose tree candidates are not certified
        for t in (t for t in trees if t.stop > m):
            lo = max(t.start, m)
            kk = min(t.size, math.ceil((k + 1) * t.size / (t.stop - lo) * 1.25) + 1)
            if kk > 256:  # few qualifying points in a straddling tree: scan them, or go row by row
                if t.stop - lo > 4096:
                    bad[:] = True
                    continue
                cols_d.append(distances(data[None, lo : t.stop, :], P[:, None, :]))
                cols_i.append(np.broadcast_to(np.arange(lo, t.stop, dtype=np.int64), (nq, t.stop - lo)))
                continue
            td, ti = t.kd.query(P, kk)
            td, ti = td.reshape(nq, kk), ti.reshape(nq, kk)
            gi = ti + t.start
            d = distances(data.take(gi, axis=0), P[:, None, :])
            ok = gi >= m
            d = np.where(ok, d, np.inf)
            if kk < t.size:  # certify: k-th qualifying distance below the tree's last distance
                nok = ok.sum(axis=1)
                kth = np.partition(d, k - 1, axis=1)[:, k - 1] if kk >= k else np.full(nq, np.inf)
                bad |= (nok < k) | ~(kth < td[:, -1] * (1.0 - _REL) - _ABS)
            cols_d.append(d)
            cols_i.append(np.where(ok, gi, np.iinfo(np.int64).max))
        lo = max(covered, m)
        if lo < n:
            cols_d.append(distances(data[None, lo:n, :], P[:, None, :]))
            cols_i.append(np.broadcast_to(np.arange(lo, n, dtype=np.int64), (nq, n - lo)))
        Dall = np.concatenate(cols_d, axis=1)
        Iall = np.concatenate(cols_i, axis=1)
        order = np.lexsort((Iall, Dall), axis=1)[:, :k]
        kk = order.shape[1]
        D[:, :kk] = np.take_along_axis(Dall, order, axis=1)
        Ix[:, :kk] = np.take_along_axis(Iall, order, axis=1)
        Ix[np.isinf(D)] = -1
        for r in np.flatnonzero(bad):
            d, i = self.query(P[r], k, m)
            D[r], Ix[r] = np.inf, -1
            D[r, : d.size], Ix[r, : d.size] = d, i
        return D, Ix


def _accepted(accept: Accept, idx: np.ndarray) -> np.ndarray:
    ok = np.asarray(accept(idx), dtype=bool)
    if ok.shape != idx.shape:
        raise ValueError(f"accept: returned shape {ok.shape}; allowed: a bool mask of shape {idx.shape}")
    return ok


def _brute_range(lo, hi, p, k, accept, data):
    i = np.arange(lo, hi, dtype=np.int64)
    if accept is not None:
        i = i[_accepted(accept, i)]
    if i.size == 0:
        return _EMPTY_D, _EMPTY_I
    d = distances(data.take(i, axis=0), p)
    if d.size > k:
        keep = d <= np.partition(d, k - 1)[k - 1]  # the k best plus ties
        d, i = d[keep], i[keep]
    return d, i


def _tree_within(t: _Tree, p, r, m, accept, data):
    """All qualifying points of tree t with exact distance <= r."""
    loc = t.kd.query_ball_point(p, _up(r), return_sorted=False)
    if not loc:
        return _EMPTY_D, _EMPTY_I
    gi = np.fromiter(loc, np.int64, len(loc)) + t.start
    if t.start < m:
        gi = gi[gi >= m]
    d = distances(data.take(gi, axis=0), p)
    keep = d <= r
    d, gi = d[keep], gi[keep]
    if accept is not None and gi.size:
        ok = _accepted(accept, gi)
        d, gi = d[ok], gi[ok]
    return d, gi


def _tree_topk(t: _Tree, p, k, m, accept, data):
    """The k best qualifying points of tree t plus everything tied with the k-th."""
    lo = max(t.start, m)
    qual = t.stop - lo
    if qual <= 0:
        return _EMPTY_D, _EMPTY_I
    # over-query for the fraction of the tree below min_index (and, with accept, more)
    kk = math.ceil((k + 1) * t.size / qual * (2.0 if accept is not None else 1.25)) + 1
    while True:
        if kk * 4 >= t.size or qual <= 4 * kk:  # cheaper (and certain) to scan the range
            return _brute_range(lo, t.stop, p, k, accept, data)
        td, ti = t.kd.query(p, kk)
        gi = ti + t.start
        if lo > t.start:
            gi = gi[gi >= m]
        if accept is not None and gi.size:
            gi = gi[_accepted(accept, gi)]
        if gi.size >= k:
            d = distances(data.take(gi, axis=0), p)
            rk = float(np.partition(d, k - 1)[k - 1])
            if rk < _down(float(td[-1])):  # no unreturned point can reach the k-th distance
                keep = d <= rk
                return d[keep], gi[keep]
            return _tree_within(t, p, rk, m, accept, data)  # tie at the boundary: take them all
        kk *= 4
