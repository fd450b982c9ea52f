"""SampleDatabase (forest index) must return exactly what BruteForceDatabase (the oracle) returns."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kin_common import origins
from kin_learner import database as database_module
from kin_learner.database import BruteForceDatabase, SampleDatabase
from kin_learner.index import ForestIndex, distances, topk


def _pair(dof=3, task_dim=2, **kw):
    kw.setdefault("background", False)
    return SampleDatabase(dof, task_dim, **kw), BruteForceDatabase(dof, task_dim)


def _same(a, b):
    np.testing.assert_array_equal(a[1], b[1])
    np.testing.assert_array_equal(a[0], b[0])  # bit-identical distances
    assert a[1].dtype == np.int64


def _check_all(db, ref, rng, n_queries=20, accept_mod=None, scale=1.0):
    n = len(db)
    for _ in range(n_queries):
        k = int(rng.integers(0, 8))
        m = int(rng.integers(-2, n + 3))
        acc = None
        if accept_mod is not None:
            acc = lambda idx, r=accept_mod: idx % r == 1  # noqa: E731
        px = rng.random(db.task_dim) * scale
        pq = rng.random(db.dof) * scale
        _same(db.nearest_x(px, k, m, acc), ref.nearest_x(px, k, m, acc))
        _same(db.nearest_q(pq, k, m, acc), ref.nearest_q(pq, k, m, acc))


# -- API and edge cases ------------------------------------------------------------------------
def test_empty_and_k_edge_cases():
    db, ref = _pair()
    for d in (db, ref):
        for res in (d.nearest_x([0, 0], 3), d.nearest_q([0, 0, 0], 0)):
            assert res[0].shape == (0,) and res[1].shape == (0,) and res[1].dtype == np.int64
    db.add([0, 0, 0], [1, 1])
    ref.add([0, 0, 0], [1, 1])
    _same(db.nearest_x([0, 0], 5), ref.nearest_x([0, 0], 5))  # k > n
    assert db.nearest_x([0, 0], 5, min_index=1)[1].size == 0  # min_index beyond n
    assert db.nearest_x([0, 0], 5, min_index=10**9)[1].size == 0
    assert db.nearest_x([0, 0], 2, accept=lambda i: np.zeros(i.shape, bool))[1].size == 0
    D, ix = db.nearest_x_batch([[0, 0], [1, 1]], 3)
    assert D.shape == (2, 3) and ix[0].tolist() == [0, -1, -1] and np.isinf(D[:, 1:]).all()


@pytest.mark.parametrize("bad, msg", [(-1, "k: got -1; allowed: an int >= 0"), (1.5, "k: got 1.5"), (True, "k: got True")])
def test_k_validation(bad, msg):
    db = SampleDatabase(3)
    with pytest.raises(ValueError, match=msg.replace("(", r"\(")):
        db.nearest_x([0, 0], bad)


def test_other_validation():
    db = SampleDatabase(3)
    with pytest.raises(ValueError, match="dof: got 0"):
        SampleDatabase(0)
    with pytest.raises(ValueError, match="min_index: got 1.0"):
        db.nearest_q([0, 0, 0], 1, min_index=1.0)
    with pytest.raises(ValueError, match="x: got"):
        db.nearest_x([np.nan, 0], 1)
    with pytest.raises(ValueError, match="non-finite"):
        db.add([0, 0, np.inf], [0, 0])
    with pytest.raises(ValueError):
        db.nearest_x([0, 0, 0], 1)  # wrong dimension


def test_views_origin_and_added_at():
    db = SampleDatabase(2, 2, capacity=0)
    org = [origins.OWN, origins.TRANSFERRED, origins.OWN, origins.CORRESPONDENCE, origins.OWN]
    ids = db.add_batch(np.arange(10.0).reshape(5, 2), np.ones((5, 2)), org)
    assert ids.tolist() == [0, 1, 2, 3, 4] and db.add([9, 9], [9, 9]) == 5
    assert db.own_count == 4 and db.added_at.tolist() == [0, 1, 1, 2, 2, 3]
    assert db.origin.tolist() == org + [origins.OWN] and db.q.shape == (6, 2)


def test_growth_is_amortised_doubling():
    db = SampleDatabase(3, capacity=16, background=False)
    caps = set()
    for i in range(5000):
        db.add([i, 0, 0], [i, 0])
        caps.add(db._q.shape[0])
    assert sorted(caps) == [16 * 2**j for j in range(len(caps))] and max(caps) < 2 * 5000


@pytest.mark.parametrize("settle", [True, False])
def test_growth_copied_ahead_by_the_builder_keeps_every_row(settle, monkeypatch):
    """From 3/4 of the capacity the builder copies rows into the next arrays in chunks while
    rows keep coming (single adds and batches, some straddling the swap); nothing is lost or
    changed, and the index stays exact. settle: the builder catches up after every step, so
    every growth swaps in copied-ahead arrays; else whatever the race gives."""
    monkeypatch.setattr(SampleDatabase, "_PREGROW_MIN", 64)
    monkeypatch.setattr(SampleDatabase, "_CHUNK", 8)
    rng = np.random.default_rng(4)
    db, ref = _pair(background=True, buffer_size=16, fanout=4)
    caps = set()
    for step in range(400):
        # batches up to ~cap/4 too: some outrun the copy (the pregrown arrays are dropped)
        m = 1 if step % 3 else int(rng.integers(1, 40 if step % 7 else 300))
        q, x, org = rng.random((m, 3)), rng.random((m, 2)), rng.integers(0, 3, m)
        if m == 1:
            db.add(q[0], x[0], int(org[0]))
        else:
            db.add_batch(q, x, org)
        ref.add_batch(q, x, org)
        caps.add(db._q.shape[0])
        if settle:
            db.wait_idle()
        if step % 40 == 0:
            _check_all(db, ref, rng, n_queries=3)
    db.wait_idle()
    assert max(caps) >= 8 * 64  # several growths happened
    if settle:
        assert db.grown_ahead >= 3
    for name in ("q", "x", "origin", "added_at"):
        assert np.array_equal(getattr(db, name), getattr(ref, name)), name
    _check_all(db, ref, rng, n_queries=20)
    db.close()


def test_pages_are_faulted_in_ahead_of_the_writer(monkeypatch):
    """The builder pre-faults the rows ahead of the writer (without writing them) through
    every growth; every row stays what was added and the index exact."""
    monkeypatch.setattr(SampleDatabase, "_PREGROW_MIN", 1024)
    monkeypatch.setattr(SampleDatabase, "_AHEAD", 512)  # 12 KiB of q rows: whole pages
    calls, jobs = [], []

    def spy(a, start, stop):
        calls.append((a.shape[0], db._q.shape[0], len(db), start, stop))
        return real_populate(a, start, stop)

    def job_spy(self, start, stop):  # what is scheduled, and when
        jobs.append((len(self), start, stop))
        return real_job(self, start, stop)

    real_populate = database_module.populate
    real_job = SampleDatabase._populate_job
    monkeypatch.setattr(database_module, "populate", spy)
    monkeypatch.setattr(SampleDatabase, "_populate_job", job_spy)
    rng = np.random.default_rng(8)
    db, ref = _pair(background=True, capacity=1024, buffer_size=64, fanout=4)
    ahead = 0
    for step in range(9000):
        q, x = rng.random(3), rng.random(2)
        db.add(q, x)
        ref.add(q, x)
        if step % 1000 == 999:
            db.wait_idle()
            ahead += db._populated > len(db)
    db.wait_idle()
    assert db._q.shape[0] >= 8192 and ahead >= 7  # growths happened; pages were ahead of the writer
    assert len(calls) >= 4 * 12  # four arrays per job, a job every ~256 rows from 1024 rows on
    for rows, cap, _, start, stop in calls:
        assert rows == cap and start < stop <= cap  # the current arrays only, within their capacity
    # scheduled ahead of the writer (when a job runs depends on the machine: not checked)
    assert len(jobs) >= 12 and all(stop > n_at_submit for n_at_submit, _, stop in jobs)
    assert {(start, stop) for *_, start, stop in calls} <= {(start, stop) for _, start, stop in jobs}
    for name in ("q", "x", "origin", "added_at"):
        assert np.array_equal(getattr(db, name), getattr(ref, name)), name
    _check_all(db, ref, rng, n_queries=20)
    db.close()


def test_growth_copy_that_starts_too_late_is_dropped(monkeypatch):
    """The builder is busy (here: blocked) until the arrays have already grown the plain way;
    the queued copy must then do nothing (it once copied past the old arrays' end)."""
    monkeypatch.setattr(SampleDatabase, "_PREGROW_MIN", 64)
    monkeypatch.setattr(SampleDatabase, "_CHUNK", 8)
    db, ref = _pair(background=True, capacity=64, buffer_size=1000, fanout=4)
    release = threading.Event()
    db._builder.submit(release.wait)
    rng = np.random.default_rng(6)
    for m in (40, 20, 100, 300):  # past 3/4 of 64 (copy queued), then past 64 and 128 at once
        q, x = rng.random((m, 3)), rng.random((m, 2))
        db.add_batch(q, x)
        ref.add_batch(q, x)
    release.set()
    assert db.wait_idle(timeout=10)  # re-raises a failed job
    assert np.array_equal(db.q, ref.q) and np.array_equal(db.x, ref.x)
    db.close()


# -- exactness against the oracle -------------------------------------------------------------------
@pytest.mark.parametrize("background", [False, True])
def test_matches_oracle_while_growing(background):
    rng = np.random.default_rng(1)
    db, ref = _pair(background=background, buffer_size=32, fanout=4)
    for step in range(60):
        m = int(rng.integers(1, 80))
        q, x = rng.random((m, 3)), rng.random((m, 2))
        org = rng.integers(0, 3, m)
        db.add_batch(q, x, org)
        ref.add_batch(q, x, org)
        _check_all(db, ref, rng, n_queries=4, accept_mod=3 if step % 5 == 0 else None)
    db.wait_idle()
    assert len(db.index_layout["x"]) >= 2  # several trees + buffer were exercised
    _check_all(db, ref, rng, n_queries=30)
    db.close()


def _trees(layout):
    """(trees, buffer) of an index layout; checks that the ranges tile [0, n) in order."""
    assert layout[0][0] == 0 and all(a[1] == b[0] for a, b in zip(layout, layout[1:], strict=False))
    return layout[:-1], layout[-1]


@pytest.mark.parametrize("fanout", [1, 4, 32])
def test_layout_is_a_big_tree_a_tail_tree_and_the_buffer(fanout):
    """Synchronous merges: after every insert at most two trees, the tail smaller than
    1/fanout of the big one, the buffer shorter than buffer_size, and queries exact."""
    rng = np.random.default_rng(11)
    db, ref = _pair(buffer_size=16, fanout=fanout)
    big_rebuilds, big = 0, None
    for step in range(300):
        m = 1 if step % 4 else int(rng.integers(2, 60))
        q, x = rng.random((m, 3)), rng.random((m, 2))
        db.add_batch(q, x)
        ref.add_batch(q, x)
        for space in ("x", "q"):
            trees, (lo, hi) = _trees(db.index_layout[space])
            assert len(trees) <= 2 and hi - lo < 16 and hi == len(db)
            if len(trees) == 2:
                assert fanout * (trees[1][1] - trees[1][0]) < trees[0][1] - trees[0][0]
        if trees and trees[0] != big:
            big, big_rebuilds = trees[0], big_rebuilds + 1
        if step % 25 == 0:
            _check_all(db, ref, rng, n_queries=3)
    assert big_rebuilds >= 3  # the big tree was rebuilt several times
    _check_all(db, ref, rng, n_queries=20)


class _ShuffledBuilder:
    """A builder whose jobs run only when the test says, in the order it picks."""

    background = True

    def __init__(self):
        self.jobs = []

    def submit(self, job):
        self.jobs.append(job)

    def run_one(self, rng):
        self.jobs.pop(int(rng.integers(len(self.jobs))))()


@pytest.mark.parametrize("seed", range(6))
def test_merges_finishing_in_any_order_keep_the_index_exact(seed):
    """Big and small merges in flight together, finishing in random order and late: every
    query meanwhile equals the oracle's, and the layout settles to two trees and a buffer."""
    rng = np.random.default_rng(seed)
    builder = _ShuffledBuilder()
    idx = ForestIndex(2, builder, buffer_size=8, fanout=8)
    data = np.empty((4000, 2))
    n, most_trees = 0, 0
    for _step in range(400):
        m = int(rng.integers(1, 12))
        data[n : n + m] = rng.integers(0, 6, (m, 2)) / 5  # a coarse grid: many exact ties
        n += m
        idx.sync(data, n)
        while builder.jobs and rng.random() < 0.3:
            builder.run_one(rng)
        most_trees = max(most_trees, len(idx.layout) - 1)
        for _ in range(2):
            p, k, lo = rng.random(2), int(rng.integers(1, 6)), int(rng.integers(0, n))
            ids = np.arange(lo, n)
            want = topk(distances(data[lo:n], p), ids, k)
            _same(idx.query(p, k, lo), want)
    assert most_trees == 3  # a big merge was in flight beside a newer tail
    while builder.jobs:
        builder.run_one(rng)
    trees, (lo, hi) = _trees(idx.layout)
    assert len(trees) <= 2 and hi - lo < 8 and hi == n


def test_duplicates_and_ties_older_first():
    rng = np.random.default_rng(2)
    db, ref = _pair(buffer_size=16)
    grid = rng.integers(0, 3, (3000, 3)).astype(float)  # 27 distinct points, ~110 copies each
    db.add_batch(grid, grid[:, :2])
    ref.add_batch(grid, grid[:, :2])
    for p in ([1, 1, 1], [0.5, 0.5, 0.5], [1.0, 0.5, 2.0]):
        for k in (1, 3, 50, 200):
            for m in (0, 7, 1500, 2995):
                _same(db.nearest_q(p, k, m), ref.nearest_q(p, k, m))
                _same(db.nearest_x(p[:2], k, m), ref.nearest_x(p[:2], k, m))
    d, i = db.nearest_q([1, 1, 1], 5)
    assert (d == 0).all() and (np.diff(i) > 0).all()  # exact hits, oldest first
    _check_all(db, ref, rng, n_queries=40, scale=2.0)


def test_accept_fallbacks():
    rng = np.random.default_rng(3)
    db, ref = _pair(buffer_size=64)
    q = rng.random((5000, 3))
    db.add_batch(q, q[:, :2])
    ref.add_batch(q, q[:, :2])
    rare = lambda idx: idx % 997 == 5  # noqa: E731  (forces over-query, then brute force)
    none = lambda idx: np.zeros(idx.shape, dtype=bool)  # noqa: E731
    old = lambda idx: idx < 100  # noqa: E731
    for acc in (rare, none, old):
        for k in (1, 3, 10):
            for m in (0, 50, 4000):
                p = rng.random(3)
                _same(db.nearest_q(p, k, m, acc), ref.nearest_q(p, k, m, acc))
                _same(db.nearest_x(p[:2], k, m, acc), ref.nearest_x(p[:2], k, m, acc))


def test_batch_queries_match_single():
    rng = np.random.default_rng(4)
    db, ref = _pair(buffer_size=32)
    q = np.round(rng.random((4000, 3)), 1)  # many ties
    db.add_batch(q, q[:, 1:])
    ref.add_batch(q, q[:, 1:])
    X, Q = rng.random((60, 2)), rng.random((60, 3))
    for k in (1, 3, 7):
        for m in (0, 10, 3990, 5000):
            for a, b in ((db.nearest_x_batch(X, k, m), ref.nearest_x_batch(X, k, m)),
                         (db.nearest_q_batch(Q, k, m), ref.nearest_q_batch(Q, k, m))):
                np.testing.assert_array_equal(a[1], b[1])
                np.testing.assert_array_equal(a[0], b[0])


def test_far_queries_and_radius_prediction_misses():
    rng = np.random.default_rng(5)
    db, ref = _pair(buffer_size=64)
    q = rng.random((3000, 3))
    db.add_batch(q, q[:, :2] * 1e-3)  # a tiny dense cloud, queried from near and far
    ref.add_batch(q, q[:, :2] * 1e-3)
    for scale in (1e-3, 1.0, 1e3, 1e-3, 1e6, 1e-3):
        for _ in range(10):
            p = rng.random(2) * scale
            _same(db.nearest_x(p, 3), ref.nearest_x(p, 3))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n=st.integers(0, 700),
    dof=st.integers(1, 9),
    levels=st.integers(1, 6),
    buffer_size=st.sampled_from([1, 4, 16, 64]),
    fanout=st.integers(1, 8),
    seed=st.integers(0, 2**31 - 1),
    k=st.integers(0, 12),
    min_index=st.integers(-3, 750),
    accept_mod=st.sampled_from([None, 2, 7, 1000]),
)
def test_property_matches_oracle(n, dof, levels, buffer_size, fanout, seed, k, min_index, accept_mod):
    """Random sizes, dimensions, coarse grids (duplicates and exact ties), tree layouts."""
    rng = np.random.default_rng(seed)
    q = rng.integers(0, levels, (n, dof)).astype(float) / levels
    db, ref = _pair(dof, 2, buffer_size=buffer_size, fanout=fanout)
    done = 0
    while done < n:  # batches of random sizes
        m = int(rng.integers(1, 50))
        db.add_batch(q[done : done + m], q[done : done + m, :1].repeat(2, 1) + q[done : done + m, -1:])
        ref.add_batch(q[done : done + m], q[done : done + m, :1].repeat(2, 1) + q[done : done + m, -1:])
        done += m
    acc = None if accept_mod is None else (lambda idx: idx % accept_mod == 0)
    for _ in range(3):
        pq = rng.integers(0, levels, dof) / levels if rng.random() < 0.5 else rng.random(dof)
        px = rng.random(2) * 2
        _same(db.nearest_q(pq, k, min_index, acc), ref.nearest_q(pq, k, min_index, acc))
        _same(db.nearest_x(px, k, min_index, acc), ref.nearest_x(px, k, min_index, acc))
    P = rng.random((5, dof))
    a, b = db.nearest_q_batch(P, k, min_index), ref.nearest_q_batch(P, k, min_index)
    np.testing.assert_array_equal(a[1], b[1])
    np.testing.assert_array_equal(a[0], b[0])


def test_distance_formula_matches_numpy_norm():
    rng = np.random.default_rng(6)
    for d in range(1, 8):
        for m in (1, 100, 257, 3000):  # both ways of computing it (few rows / many rows)
            pts, p = rng.normal(size=(m, d)) * 10.0 ** rng.integers(-3, 4, size=(m, 1)), rng.normal(size=d)
            np.testing.assert_array_equal(distances(pts, p), np.linalg.norm(pts - p, axis=1))


def test_distance_formula_is_the_same_whatever_the_batch_shape():
    rng = np.random.default_rng(16)
    for d in (2, 3):
        pts, P = rng.normal(size=(400, d)), rng.normal(size=(7, d))
        batch = distances(pts[None], P[:, None, :])  # all (7, 400) at once, column-wise
        for r in range(7):
            row = distances(pts, P[r])  # 400 rows: column-wise; 50-row slices: broadcast
            np.testing.assert_array_equal(batch[r], row)
            np.testing.assert_array_equal(np.concatenate([distances(pts[i : i + 50], P[r]) for i in range(0, 400, 50)]), row)


# -- background builder ----------------------------------------------------------------------------
def test_background_merges_and_wait_idle_leave_no_threads():
    rng = np.random.default_rng(7)
    db = SampleDatabase(3, buffer_size=128)
    ref = BruteForceDatabase(3)
    for _ in range(40):
        q = rng.random((500, 3))
        db.add_batch(q, q[:, :2])
        ref.add_batch(q, q[:, :2])
        p = rng.random(3)
        _same(db.nearest_q(p, 3), ref.nearest_q(p, 3))  # while merges are in flight
    assert db.wait_idle(timeout=30) and not db._builder.busy
    layout = db.index_layout["q"]
    assert layout[-1][1] == len(db) and layout[-1][1] - layout[-1][0] < 128
    assert [r[0] for r in layout[1:]] == [r[1] for r in layout[:-1]]  # contiguous ranges
    thread = db._builder._thread  # lingering after the last merge (other tests' may linger too)
    db.close()  # stops it
    assert db._builder._thread is None and (thread is None or not thread.is_alive())
    q = rng.random((3000, 3))
    db.add_batch(q, q[:, :2])  # after close: merges run inline, on this thread
    ref.add_batch(q, q[:, :2])
    assert db._builder._thread is None
    _same(db.nearest_q(p, 3), ref.nearest_q(p, 3))
    with SampleDatabase(2) as db2:
        db2.add([0, 0], [0, 0])


def test_builder_thread_lingers_then_exits():
    from kin_learner.index import Builder
    b = Builder(linger_s=1.0)
    done = []
    b.submit(lambda: done.append(1))
    first = b._thread
    assert b.wait_idle(timeout=5) and done == [1]
    b.submit(lambda: done.append(2))  # within the linger time: the same thread takes it
    assert b.wait_idle(timeout=5) and done == [1, 2] and b._thread is first
    first.join(timeout=5)  # idle for linger_s: it exits by itself
    assert not first.is_alive() and b._thread is None
    b.submit(lambda: done.append(3))  # and a new one starts on demand
    assert b.wait_idle(timeout=5) and done == [1, 2, 3]
    b.close()
    assert b._thread is None


def test_queries_from_another_thread_while_writing():
    rng = np.random.default_rng(8)
    db = SampleDatabase(3, buffer_size=64)
    q = rng.random((20000, 3))
    errors = []

    def reader():
        try:
            for _ in range(300):
                n = len(db)
                if n:
                    d, i = db.nearest_q(rng.random(3), 3)
                    assert (i < len(db)).all() and (np.diff(d) >= 0).all()
        except Exception as e:  # pragma: no cover - reported below
            errors.append(e)

    t = threading.Thread(target=reader)
    t.start()
    for s in range(0, 20000, 100):
        db.add_batch(q[s : s + 100], q[s : s + 100, :2])
    t.join()
    db.wait_idle()
    assert not errors


# -- restore from the durable store -------------------------------------------------------------------
def test_from_store_round_trip(tmp_path):
    from kin_learner.store import SampleStore

    rng = np.random.default_rng(9)
    db = SampleDatabase(3, background=False)
    db.add_batch(rng.random((300, 3)), rng.random((300, 2)), rng.integers(0, 3, 300))
    with SampleStore(tmp_path / "s.db", run="r", robot="a") as store:
        assert store.extend_from(db) == 300 and store.extend_from(db) == 0
        back = SampleDatabase.from_store(store)
    for name in ("q", "x", "origin", "added_at"):
        np.testing.assert_array_equal(getattr(back, name), getattr(db, name))
    assert back.own_count == db.own_count
    _same(back.nearest_x([0.5, 0.5], 3), db.nearest_x([0.5, 0.5], 3))
    with SampleStore(tmp_path / "s.db", run="other") as store:
        empty = SampleDatabase.from_store(store, dof=3)
    assert len(empty) == 0 and empty.dof == 3
    back.close()


def test_guessed_radius_that_finds_only_rows_below_min_index():
    """Regression (a crashed NSWNN learner in three_link_transfer): the radius learnt from earlier
    queries finds only old rows near the query, all below min_index; the query must fall back
    to the general search instead of taking argmin of nothing."""
    rng = np.random.default_rng(0)
    db = SampleDatabase(dof=1, task_dim=2)
    near = rng.normal(0.0, 0.01, size=(4000, 2))
    far = rng.normal(0.0, 0.01, size=(1000, 2)) + 100.0
    db.add_batch(np.zeros((4000, 1)), near)
    db.add_batch(np.zeros((1000, 1)), far)
    db.wait_idle()
    oracle = BruteForceDatabase(dof=1, task_dim=2)
    oracle.add_batch(np.zeros((5000, 1)), np.vstack([near, far]))
    for _ in range(20):  # teach the index a small radius for k = 1 and k = 3
        db.nearest_x([0.0, 0.0], 1)
        db.nearest_x([0.0, 0.0], 3)
    for k in (1, 3):
        d, i = db.nearest_x([0.0, 0.0], k, min_index=4000)
        d_ref, i_ref = oracle.nearest_x([0.0, 0.0], k, min_index=4000)
        assert i.tolist() == i_ref.tolist() and np.array_equal(d, d_ref)
    db.close()


def test_builder_closed_from_one_of_its_jobs_does_not_hang():
    from kin_learner.index import Builder
    b = Builder()
    done = threading.Event()
    b.submit(lambda: (b.close(), done.set()))
    assert done.wait(timeout=5) and b.wait_idle(timeout=5)
    ran = []
    b.submit(lambda: ran.append(threading.current_thread()))  # closed: runs right here
    assert ran == [threading.current_thread()]


@pytest.mark.parametrize("background", [False, True])
def test_prefetched_queries_equal_fresh_ones(background):
    """prefetch now, add rows, query later: exactly the oracle's answer, through min_index
    moving up (rows dropped from a full or a short top-k), duplicate points (ties across old
    and new rows), k above the count, and more new rows than the merge takes."""
    rng = np.random.default_rng(9)
    db, ref = _pair(background=background, buffer_size=32, fanout=4)
    grid = rng.integers(0, 4, (400, 5)) / 4.0  # few distinct points: many exact ties
    for j in range(20):
        db.add(grid[j, :3], grid[j, 3:])
        ref.add(grid[j, :3], grid[j, 3:])
    outcomes = set()
    for step in range(300):
        k = int(rng.integers(1, 6)) if step % 9 else 50
        m0 = int(rng.integers(0, len(db) // 2 + 1))
        px, pq = grid[int(rng.integers(0, 400)), 3:].copy(), rng.random(3)
        db.prefetch_x(px, k, m0)
        db.prefetch_q(pq, k, m0)
        for _ in range(int(rng.integers(0, 4)) if step % 50 else 70):  # now and then > _PREFETCH_MAX_NEW
            j = int(rng.integers(0, 400))
            db.add(grid[j, :3], grid[j, 3:])
            ref.add(grid[j, :3], grid[j, 3:])
        m = m0 + int(rng.integers(-2, 3)) * int(rng.integers(0, 12))  # down, same, up, past the new rows
        hits = db.prefetch_hits
        _same(db.nearest_x(px, k, m), ref.nearest_x(px, k, m))
        _same(db.nearest_q(pq, k, m), ref.nearest_q(pq, k, m))
        outcomes.add(db.prefetch_hits - hits)
        _same(db.nearest_x(px, k, m), ref.nearest_x(px, k, m))  # a prefetch serves one query only
    assert db.prefetch_hits > 250 and db.prefetch_misses > 30 and outcomes == {0, 1, 2}
    assert db.nearest_x(px, 2, accept=lambda i: i % 2 == 0)[1].tolist() == \
        ref.nearest_x(px, 2, accept=lambda i: i % 2 == 0)[1].tolist()
    db.close()
