"""Durable SQLite store of sensorimotor samples (one row per sample), so a learner that is killed
can restore its database: the learner node reloads `SampleStore.load()` into its model
(`SampleDatabase.from_store` does the same for a bare database).

Schema (table `samples`, primary key (run, robot, idx), WITHOUT ROWID):
  run TEXT, robot TEXT    which learning run and robot the sample belongs to
  idx INTEGER             insertion index in the robot's database (0-based)
  origin INTEGER          kin_common.origins code
  q BLOB, x BLOB          little-endian float64 vectors ('<f8' bytes), so any dof / task
                          dimension round-trips bit-exactly; the length gives the dimension
  added_at INTEGER        the database's own-sample count when the sample was added
  wall REAL               unix time (s) when the row was appended

Appends use INSERT OR IGNORE on the primary key, so replaying samples after a restart never
duplicates them. Every append/append_batch is one transaction: a batch is visible entirely or
not at all.

Table `notes` (run, robot, key) -> value holds run events a restarted learner needs besides the
samples, e.g. that its transfer is over without any transferred sample (given up or abandoned).
"""

from __future__ import annotations

import sqlite3
import time

import numpy as np

from kin_common import origins

_SCHEMA = """
CREATE TABLE IF NOT EXISTS samples (
    run TEXT NOT NULL,
    robot TEXT NOT NULL,
    idx INTEGER NOT NULL CHECK (idx >= 0),
    origin INTEGER NOT NULL,
    q BLOB NOT NULL,
    x BLOB NOT NULL,
    added_at INTEGER NOT NULL CHECK (added_at >= 0),
    wall REAL NOT NULL,
    PRIMARY KEY (run, robot, idx)
) WITHOUT ROWID
"""
# Run events a restarted learner must know besides its samples (e.g. "the transfer is over").
_NOTES = """
CREATE TABLE IF NOT EXISTS notes (
    run TEXT NOT NULL,
    robot TEXT NOT NULL,
    key TEXT NOT NULL,
    value TEXT NOT NULL,
    PRIMARY KEY (run, robot, key)
) WITHOUT ROWID
"""
_INSERT = ("INSERT OR IGNORE INTO samples (run, robot, idx, origin, q, x, added_at, wall) "
           "VALUES (?, ?, ?, ?, ?, ?, ?, ?)")
_SYNC_MODES = ("NORMAL", "FULL")
_NOTE = "INSERT OR REPLACE INTO notes (run, robot, key, value) VALUES (?, ?, ?, ?)"


def _ints(name: str, v, m: int, lo: int, hi: int = 2**62) -> np.ndarray:
    a = np.asarray(v)
    if a.ndim == 0:
        a = np.broadcast_to(a, (m,))
    if a.shape != (m,):
        raise ValueError(f"{name}: got shape {a.shape}; allowed: a scalar or shape ({m},)")
    if a.dtype.kind == "f" and np.all(np.isfinite(a)) and np.all(a == np.round(a)):
        a = a.astype(np.int64)
    if a.dtype.kind not in "iu":
        raise ValueError(f"{name}: got {v!r}; allowed: integers in [{lo}, {hi}]")
    a = a.astype(np.int64)
    out = (a < lo) | (a > hi)
    if out.any():
        raise ValueError(f"{name}: got {int(a[out][0])}; allowed: integers in [{lo}, {hi}]")
    return a


def _floats(name: str, v, m: int) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.ndim == 1 and m == 1:
        a = a[None]
    if a.ndim != 2 or a.shape[0] != m or a.shape[1] < 1:
        raise ValueError(f"{name}: got shape {a.shape}; allowed: ({m}, dim) with dim >= 1")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: got non-finite values (NaN or inf); allowed: finite numbers")
    return np.ascontiguousarray(a, dtype="<f8")


class SampleStore:
    """Append-only sample store for one (run, robot) at a time; load() can read any.

    synchronous: WAL mode with synchronous=NORMAL (default) makes every committed transaction
    survive a crash or SIGKILL of the process: COMMIT returns only after the WAL frames are
    written to the OS, which keeps them when the process dies. Only an OS crash or power loss can
    lose the last few commits (never corrupting the file). "FULL" also fsyncs the WAL on every
    commit (survives power loss) at the cost of a disk flush (~ms) per append; batch appends
    then. We default to NORMAL because the failure that matters here is a killed learner.
    """

    def __init__(self, path, run: str = "", robot: str = "", *, synchronous: str = "NORMAL"):
        if not isinstance(run, str):
            raise ValueError(f"run: got {run!r}; allowed: a str")
        if not isinstance(robot, str):
            raise ValueError(f"robot: got {robot!r}; allowed: a str")
        if synchronous not in _SYNC_MODES:
            raise ValueError(f"synchronous: got {synchronous!r}; allowed: one of {_SYNC_MODES}")
        self.path, self.run, self.robot = str(path), run, robot
        # isolation_level=None: autocommit; transactions are explicit BEGIN/COMMIT below
        self._conn = sqlite3.connect(self.path, isolation_level=None, timeout=30.0, check_same_thread=False)
        self._conn.execute("PRAGMA journal_mode=WAL")
        self._conn.execute(f"PRAGMA synchronous={synchronous}")
        self._conn.execute(_SCHEMA)
        self._conn.execute(_NOTES)

    # -- writing -------------------------------------------------------------------------------
    def append(self, idx: int, q, x, origin: int = origins.OWN, added_at: int = 0) -> None:
        """Append (and commit) one sample; a sample with an already stored idx is ignored."""
        ints = (idx, origin, added_at)
        if not all(type(v) is int for v in ints) or not 0 <= idx <= 2**62 or not 0 <= origin <= 127 \
                or not 0 <= added_at <= 2**62:
            self.append_batch([idx], np.asarray(q, dtype=float)[None], np.asarray(x, dtype=float)[None],
                              [origin], [added_at])  # the general path names what is wrong
            return
        # The learner's per-sample path: one autocommitted INSERT is one transaction, so the
        # BEGIN/COMMIT round trips of append_batch are not needed for a single row; the shape
        # checks are append_batch's own.
        q_a, x_a = _floats("q", np.asarray(q, dtype=float)[None], 1), _floats("x", np.asarray(x, dtype=float)[None], 1)
        self._conn.execute(_INSERT, (self.run, self.robot, idx, origin, q_a.tobytes(), x_a.tobytes(), added_at, time.time()))

    def append_batch(self, idx, q, x, origin=origins.OWN, added_at=0, note: tuple[str, str] | None = None) -> int:
        """Append m samples in one transaction (all visible or none), with note = (key, value)
        recorded in the same transaction if given. Returns rows inserted (already stored
        indices are ignored, so a replay inserts 0)."""
        if note is not None and not (isinstance(note, tuple) and len(note) == 2 and all(isinstance(v, str) for v in note)):
            raise ValueError(f"note: got {note!r}; allowed: None or a (key, value) pair of str")
        idx_a = np.asarray(idx)
        m = int(idx_a.size) if idx_a.ndim else 1
        idx_a = _ints("idx", idx, m, 0)
        q_a, x_a = _floats("q", q, m), _floats("x", x, m)
        org = _ints("origin", origin, m, 0, 127)
        add = _ints("added_at", added_at, m, 0)
        if m == 0:
            if note is not None:
                self.set_note(*note)
            return 0
        wall = time.time()
        rows = self._rows(idx_a, q_a, x_a, org, add, wall)
        cur = self._conn.cursor()
        before = self._conn.total_changes
        cur.execute("BEGIN IMMEDIATE")
        try:
            cur.executemany(_INSERT, rows)
            if note is not None:
                cur.execute(_NOTE, (self.run, self.robot, *note))
            cur.execute("COMMIT")
        except BaseException:
            cur.execute("ROLLBACK")
            raise
        return self._conn.total_changes - before

    def _rows(self, idx, q, x, org, add, wall):
        run, robot = self.run, self.robot
        for i in range(idx.size):
            yield (run, robot, int(idx[i]), int(org[i]), q[i].tobytes(), x[i].tobytes(), int(add[i]), wall)

    def extend_from(self, db) -> int:
        """Append the samples of a SampleDatabase not stored yet (indices above the largest stored)."""
        start = self.next_index()
        if start >= len(db):
            return 0
        s = slice(start, len(db))
        return self.append_batch(np.arange(s.start, s.stop), db.q[s], db.x[s], db.origin[s], db.added_at[s])

    def set_note(self, key: str, value: str) -> None:
        """Record (and commit) a run event for this (run, robot); a later one replaces it."""
        if not isinstance(key, str) or not isinstance(value, str):
            raise ValueError(f"key, value: got {key!r}, {value!r}; allowed: str")
        self._conn.execute(_NOTE, (self.run, self.robot, key, value))

    def note(self, key: str) -> str | None:
        """The value recorded with set_note for this (run, robot), or None."""
        row = self._conn.execute("SELECT value FROM notes WHERE run=? AND robot=? AND key=?",
                                 (self.run, self.robot, key)).fetchone()
        return None if row is None else row[0]

    # -- reading -------------------------------------------------------------------------------
    def count(self, run: str | None = None, robot: str | None = None) -> int:
        run, robot = self._key(run, robot)
        return self._conn.execute("SELECT COUNT(*) FROM samples WHERE run=? AND robot=?", (run, robot)).fetchone()[0]

    def next_index(self, run: str | None = None, robot: str | None = None) -> int:
        """1 + the largest stored idx (0 when empty)."""
        run, robot = self._key(run, robot)
        v = self._conn.execute("SELECT MAX(idx) FROM samples WHERE run=? AND robot=?", (run, robot)).fetchone()[0]
        return 0 if v is None else int(v) + 1

    def load(self, run: str | None = None, robot: str | None = None) -> dict[str, np.ndarray]:
        """All samples of (run, robot) (default: this store's) in idx order, as arrays:
        idx (n,), q (n, dof), x (n, task_dim), origin (n,) int8, added_at (n,), wall (n,)."""
        run, robot = self._key(run, robot)
        rows = self._conn.execute(
            "SELECT idx, origin, q, x, added_at, wall FROM samples WHERE run=? AND robot=? ORDER BY idx",
            (run, robot)).fetchall()
        n = len(rows)
        out = {"idx": np.array([r[0] for r in rows], dtype=np.int64),
               "origin": np.array([r[1] for r in rows], dtype=np.int8),
               "added_at": np.array([r[4] for r in rows], dtype=np.int64),
               "wall": np.array([r[5] for r in rows], dtype=float)}
        for col, name in ((2, "q"), (3, "x")):
            sizes = {len(r[col]) for r in rows}
            if len(sizes) > 1:
                raise ValueError(f"store: {name} vectors of different lengths {sorted(sizes)} for run={run!r} robot={robot!r}")
            dim = sizes.pop() // 8 if sizes else 0
            out[name] = np.frombuffer(b"".join(r[col] for r in rows), dtype="<f8").astype(float).reshape(n, dim)
        return out

    def _key(self, run, robot):
        return (self.run if run is None else run), (self.robot if robot is None else robot)

    # -- lifecycle -----------------------------------------------------------------------------
    def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

