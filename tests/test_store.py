"""SampleStore: durable SQLite sample store (round trip, replay, atomic batches, SIGKILL)."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from kin_common import origins
from kin_learner.store import SampleStore


def test_round_trip_and_reopen(tmp_path):
    path = tmp_path / "s.db"
    rng = np.random.default_rng(0)
    q, x = rng.normal(size=(50, 7)), rng.normal(size=(50, 2))  # any dof round-trips bit-exactly
    org = rng.integers(0, 3, 50)
    with SampleStore(path, run="run1", robot="arm") as s:
        s.append(0, q[0], x[0], int(org[0]), 0)
        assert s.append_batch(np.arange(1, 50), q[1:], x[1:], org[1:], np.arange(1, 50)) == 49
        assert s.count() == 50 and s.next_index() == 50
    with SampleStore(path, run="run1", robot="arm") as s:  # reopen after close
        out = s.load()
        assert s.count("run1", "other") == 0 and s.load(robot="other")["q"].shape == (0, 0)
    np.testing.assert_array_equal(out["idx"], np.arange(50))
    np.testing.assert_array_equal(out["q"], q)
    np.testing.assert_array_equal(out["x"], x)
    np.testing.assert_array_equal(out["origin"], org)
    np.testing.assert_array_equal(out["added_at"], np.arange(50))
    assert out["wall"].shape == (50,) and (out["wall"] > 1e9).all()
    mode = sqlite3.connect(path).execute("PRAGMA journal_mode").fetchone()[0]
    assert mode == "wal"


def test_replay_never_duplicates_and_load_is_in_idx_order(tmp_path):
    with SampleStore(tmp_path / "s.db", robot="b") as s:
        s.append_batch([3, 1, 2], np.ones((3, 2)) * [[3], [1], [2]], np.zeros((3, 2)), origins.OWN, [0, 0, 0])
        assert s.append_batch([1, 2, 3, 0], np.zeros((4, 2)), np.zeros((4, 2))) == 1  # only idx 0 is new
        out = s.load()
    assert out["idx"].tolist() == [0, 1, 2, 3] and out["q"][:, 0].tolist() == [0, 1, 2, 3]


@pytest.mark.parametrize("field", ["q", "x"])
def test_nan_rejected_naming_the_field(tmp_path, field):
    with SampleStore(tmp_path / "s.db") as s:
        vals = {"q": [0.0, 0.0, 0.0], "x": [0.0, 0.0]}
        vals[field] = [np.nan] + vals[field][1:]
        with pytest.raises(ValueError, match=f"^{field}: got non-finite"):
            s.append(0, vals["q"], vals["x"])
        assert s.count() == 0


def test_other_validation(tmp_path):
    with SampleStore(tmp_path / "s.db") as s:
        with pytest.raises(ValueError, match=r"idx: got -1; allowed: integers in \[0, "):
            s.append(-1, [0.0], [0.0])
        with pytest.raises(ValueError, match="origin: got 300"):
            s.append(0, [0.0], [0.0], origin=300)
        with pytest.raises(ValueError, match="q: got shape"):
            s.append_batch([0, 1], np.zeros((3, 2)), np.zeros((2, 2)))
        with pytest.raises(ValueError, match="idx: got 0.5"):
            s.append_batch(0.5, [0.0], [0.0])
    with pytest.raises(ValueError, match="synchronous: got 'OFF'"):
        SampleStore(tmp_path / "t.db", synchronous="OFF")


def test_batch_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "s.db"
    with SampleStore(path) as s:
        s.append_batch([0, 1], np.zeros((2, 2)), np.zeros((2, 2)))
        real_rows = s._rows

        def failing_rows(*args):
            for j, row in enumerate(real_rows(*args)):
                if j == 3:
                    raise RuntimeError("disk on fire")  # fails mid-batch, after 3 rows were inserted
                yield row

        monkeypatch.setattr(s, "_rows", failing_rows)
        with pytest.raises(RuntimeError, match="disk on fire"):
            s.append_batch(np.arange(2, 10), np.ones((8, 2)), np.ones((8, 2)))
        assert s.count() == 2
        monkeypatch.undo()
        assert s.append_batch(np.arange(2, 10), np.ones((8, 2)), np.ones((8, 2))) == 8
    with SampleStore(path) as s:
        assert s.count() == 10


_WRITER = textwrap.dedent(
    """
    import sys
    import numpy as np
    from kin_learner.store import SampleStore
    s = SampleStore(sys.argv[1], run="kill", robot="r")
    i = 0
    while True:
        if i % 3 == 2:  # mix of single appends and batches
            s.append_batch([i, i + 1], np.full((2, 3), i), np.full((2, 2), i), 0, [i, i + 1])
            last = i + 1
        else:
            s.append(i, np.full(3, i), np.full(2, i), 0, i)
            last = i
        print(last, flush=True)  # confirmed: committed up to `last`
        i = last + 1
    """
)


def test_sigkill_keeps_every_committed_sample(tmp_path):
    path = tmp_path / "kill.db"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(path)], stdout=subprocess.PIPE, text=True, env=env)
    try:
        confirmed = -1
        for line in proc.stdout:
            confirmed = int(line)
            if confirmed >= 200:
                break
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL and confirmed >= 200
    with SampleStore(path, run="kill", robot="r") as s:
        out = s.load()
        n = s.count()
    # every confirmed sample is there exactly once (more may have been committed after the last line)
    assert n == out["idx"].size >= confirmed + 1
    np.testing.assert_array_equal(out["idx"], np.arange(n))
    np.testing.assert_array_equal(out["q"], np.repeat(out["q"][:, :1], 3, axis=1))
    assert (out["added_at"] == out["idx"]).all()
    # restarting and replaying the confirmed samples adds nothing
    with SampleStore(path, run="kill", robot="r") as s:
        ids = np.arange(confirmed + 1)
        assert s.append_batch(ids, np.zeros((ids.size, 3)), np.zeros((ids.size, 2)), 0, ids) == 0
        assert s.count() == n


def test_single_append_accepts_and_rejects_what_a_batch_of_one_does(tmp_path):
    """append() has its own fast path for the learner's per-sample writes; it must agree with
    append_batch() of one row on every input, valid or not."""
    cases = [
        (0, [0.1, 0.2], [1.0, 2.0], 0, 0),          # ordinary
        (1, 0.5, 0.25, 1, 3),                        # scalars: dimension 1
        (2, [[0.1, 0.2]], [1.0, 2.0], 0, 0),         # a (1, dim) q: rejected by both
        (2**62 + 1, [0.1], [1.0], 0, 0),             # idx out of range
        (-1, [0.1], [1.0], 0, 0),
        (3, [float("nan")], [1.0], 0, 0),
        (4, [0.1], [1.0], 200, 0),                   # origin out of range
        (5, [0.1], [1.0], 0, -2),
        (True, [0.1], [1.0], 0, 0),                  # a bool is not an index
    ]
    for n, (idx, q, x, org, add) in enumerate(cases):
        outcomes = []
        for way in ("single", "batch"):
            with SampleStore(tmp_path / f"{n}_{way}.db", run="r", robot="a") as s:
                try:
                    if way == "single":
                        s.append(idx, q, x, org, add)
                    else:
                        s.append_batch([idx], np.asarray(q, dtype=float)[None], np.asarray(x, dtype=float)[None], [org], [add])
                    rows = s.load()
                    outcomes.append(("ok", rows["idx"].tolist(), rows["q"].tolist(), rows["x"].tolist(),
                                     rows["origin"].tolist(), rows["added_at"].tolist()))
                except ValueError as e:
                    outcomes.append(("ValueError", str(e)))
        assert outcomes[0] == outcomes[1], (cases[n], outcomes)
