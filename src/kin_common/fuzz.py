"""Malformed and adversarial messages for every subscribed topic of a Kin graph, and the oracles
that say what a node must make of them, written from the documented contract (contract.md), not
from the nodes' code.

Shared by the fuzz tests (tests/test_fuzz.py: hypothesis makes every choice, so its examples are
deterministic and replayable) and the endurance run (bench/bench_fuzz.py: a seeded
`random.Random` makes them, 1e5 messages and more). Generators take a `Choices`, the one
interface both provide; oracles are plain functions of the messages.

The generators keep task-space values within +-1e6 and field names ASCII: the huge-finite and
Unicode-digit inputs that once crashed nodes are pinned by regression tests instead.
"""

from __future__ import annotations

import math
import random
import re
import struct
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped, Pose, PoseArray
from sensor_msgs.msg import JointState, PointCloud2, PointField
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from kin_common import origins
from kin_common.cloud import SampleBatch, to_cloud

NAN, INF = math.nan, math.inf
SPECIAL = (NAN, INF, -INF, 1e308, -1e308, -0.0, 0.0, 5e-324, math.pi / 2, -math.pi / 2,
           math.nextafter(math.pi / 2, 4.0), 1e-300)
ROW_SPECIAL = (NAN, INF, -INF, -0.0, 5e-324, 1e6, -1e6)  # +-1e6: the learner's MAX_ABS
NON_FINITE = (NAN, INF, -INF)
# Kinds of float a generator asks for (Choices.real):
#   in_limits  within the two-link arm's joint limits [-pi/2, pi/2]
#   joint      joint values: in limits, near them, special values, any float at all
#   moderate   finite within +-1e6
#   row        task-space / cloud values: mostly small, some moderate, specials incl. +-1e6
#   goal       a finite goal coordinate (small, moderate, or -0.0)
#   any        any float, NaN and infinities included
REAL_KINDS = ("in_limits", "joint", "moderate", "row", "goal", "any")
FIELD_TYPES = tuple(range(10))
CLOUD_DAMAGE = ("drop_field", "rename_field", "retype_field", "move_field", "recount_field", "extra_field",
                "extra_joint", "duplicate_field", "truncate", "extend", "random_data", "width", "height",
                "huge_width", "swap_wh", "point_step", "row_step", "bigendian", "dense", "random_fields")
BAD_REPLY_KINDS = ("no_points", "few", "many", "narrow", "wide")


class Choices(Protocol):
    """Where a generator's choices come from (hypothesis in the tests, a seeded RNG in the bench)."""

    def integer(self, lo: int, hi: int) -> int: ...  # lo..hi inclusive
    def boolean(self) -> bool: ...
    def choice(self, seq): ...
    def real(self, kind: str) -> float: ...  # one of REAL_KINDS
    def text(self, alphabet: str | None = None, max_size: int = 8) -> str: ...  # None: any UTF-8 but NUL
    def binary(self, min_size: int, max_size: int) -> bytes: ...


class RandomChoices:
    """Choices from a seeded random.Random: the same seed, the same messages. Python ints, so
    ranges up to 2**64 need no care."""

    def __init__(self, seed: int):
        self.rng = random.Random(seed)

    def integer(self, lo: int, hi: int) -> int:
        return self.rng.randint(lo, hi)

    def boolean(self) -> bool:
        return self.rng.random() < 0.5

    def choice(self, seq):
        return seq[self.rng.randrange(len(seq))]

    def _any(self) -> float:
        r = self.rng.random()
        if r < 0.3:
            return self.choice(SPECIAL)
        if r < 0.6:  # every bit pattern: subnormals, NaN payloads, the whole exponent range
            return struct.unpack("<d", self.rng.getrandbits(64).to_bytes(8, "little"))[0]
        return self.rng.uniform(-1e3, 1e3)

    def real(self, kind: str) -> float:
        u = self.rng.uniform
        if kind == "in_limits":
            return u(-math.pi / 2, math.pi / 2)
        if kind == "joint":
            return self.choice((lambda: u(-math.pi / 2, math.pi / 2), lambda: u(-math.pi / 2, math.pi / 2),
                                lambda: u(-10, 10), lambda: self.choice(SPECIAL), self._any))()
        if kind == "moderate":
            return u(-1e6, 1e6)
        if kind == "row":
            return self.choice((lambda: u(-2, 2), lambda: u(-2, 2), lambda: u(-1e6, 1e6),
                                lambda: self.choice(ROW_SPECIAL)))()
        if kind == "goal":
            return self.choice((lambda: u(-2, 2), lambda: u(-1e6, 1e6), lambda: -0.0))()
        if kind == "any":
            return self._any()
        raise ValueError(f"real kind: got {kind!r}; allowed: {', '.join(REAL_KINDS)}")

    def text(self, alphabet: str | None = None, max_size: int = 8) -> str:
        n = self.rng.randint(0, max_size)
        if alphabet is not None:
            return "".join(self.choice(alphabet) for _ in range(n))
        out = []
        for _ in range(n):  # ASCII mostly, some of the rest of Unicode (no NUL, no surrogates)
            c = self.rng.randint(1, 127) if self.rng.random() < 0.7 else self.rng.randint(128, 0x10FFFF)
            out.append(chr(c if not 0xD800 <= c <= 0xDFFF else 0xFFFD))
        return "".join(out)

    def binary(self, min_size: int, max_size: int) -> bytes:
        return self.rng.randbytes(self.rng.randint(min_size, max_size))


def reals(c: Choices, kind: str, n: int) -> list[float]:
    return [c.real(kind) for _ in range(n)]


def stamp(c: Choices) -> tuple[int, int]:
    """Any stamp a builtin_interfaces/Time can hold."""
    return c.integer(-2**31, 2**31 - 1), c.integer(0, 2**32 - 1)


def to_time(s: tuple[int, int]) -> Time:
    return Time(sec=s[0], nanosec=s[1])


def key(t: Time) -> tuple[int, int]:
    return (t.sec, t.nanosec)


# -- simulator: joint_command ----------------------------------------------------------------
def command_names(c: Choices, joints: list[str]) -> list[str]:
    kind = c.integer(0, 5)
    if kind <= 1:
        return []
    if kind == 2:
        return list(joints)
    if kind == 3:  # a permutation
        pool = list(joints)
        return [pool.pop(c.integer(0, len(pool) - 1)) for _ in range(len(joints))]
    if kind == 4:  # wrong names, duplicates
        return [c.choice(list(joints) + ["joint2", "", "Joint0", "joint0 "]) for _ in range(c.integer(0, 4))]
    return [c.text() for _ in range(c.integer(0, 3))]


def command_positions(c: Choices, dof: int) -> list[float]:
    kind = c.integer(0, 4)
    if kind <= 1:
        return reals(c, "joint", dof)
    if kind == 2:
        return reals(c, "joint", c.integer(0, 5))
    if kind == 3:
        return []
    return [0.1] * c.integer(dof + 1, 3000)  # oversized


def sim_oracle(arm, names: list[str], positions: list[float]):
    """(verdict, q executed or None) per the simulator's contract: size, then names, then
    finiteness; out-of-limit commands are clamped *and executed*."""
    d, joints = arm.dof, list(arm.joint_names)
    if len(positions) != d:
        return "rejected_wrong_size", None
    q = np.array(positions, dtype=float)
    if names:
        if len(names) != d or sorted(names) != sorted(joints):
            return "rejected_wrong_names", None
        q = q[[names.index(n) for n in joints]]
    if not np.all(np.isfinite(q)):
        return "rejected_non_finite", None
    clipped = np.clip(q, arm.lower, arm.upper)
    return ("clamped" if np.any(clipped != q) else "ok"), clipped


# -- simulator replies, as the learner's lockstep client receives them -----------------------
def state_msg(s: tuple[int, int], names: list[str], positions) -> JointState:
    m = JointState(name=list(names), position=[float(v) for v in positions])
    m.header.stamp = to_time(s)
    return m


def ee_msg(s: tuple[int, int], xyz) -> PointStamped:
    m = PointStamped()
    m.header.stamp = to_time(s)
    m.point.x, m.point.y, m.point.z = (float(v) for v in xyz)
    return m


def bad_state_positions(c: Choices, dof: int) -> list[float]:
    """Joint positions a reply to the awaited command must be rejected for: wrong size, or
    right-sized with a non-finite value."""
    kind = c.integer(0, 2)
    if kind == 0:
        return reals(c, "joint", c.integer(0, dof - 1))
    if kind == 1:
        return [0.1] * c.integer(dof + 1, 3000)
    q = [c.real("in_limits") if c.boolean() else c.choice(NON_FINITE) for _ in range(dof)]
    q[c.integer(0, dof - 1)] = c.choice(NON_FINITE)
    return q


def bad_ee_xy(c: Choices) -> tuple[float, float]:
    """An end-effector reading (x, y) with at least one non-finite value."""
    xy = [c.real("row"), c.real("row")]
    xy[c.integer(0, 1)] = c.choice(NON_FINITE)
    return xy[0], xy[1]


# -- sample clouds (learner transferred_samples, transfer node source/target databases) -------
def cloud_layout(dof: int) -> dict[str, tuple[int, int, int]]:
    """The documented sample-cloud layout: name -> (offset, datatype, count)."""
    out, off = {}, 0
    for name in ["x", "y", "z"] + [f"q{i}" for i in range(dof)]:
        out[name] = (off, PointField.FLOAT64, 1)
        off += 8
    out["index"] = (off, PointField.UINT32, 1)
    out["origin"] = (off + 4, PointField.UINT8, 1)
    return out


def cloud_itemsize(dof: int) -> int:
    return 8 * (3 + dof) + 5


def well_formed(msg: PointCloud2, dof: int) -> bool:
    """Independent oracle: is `msg` a well-formed sample cloud of `dof` joints?"""
    names = [f.name for f in msg.fields]
    joint_fields = sorted((n for n in names if re.fullmatch(r"q[0-9]+", n)), key=lambda n: int(n[1:]))
    if joint_fields != [f"q{i}" for i in range(dof)]:
        return False
    got = {f.name: (f.offset, f.datatype, f.count) for f in msg.fields}  # the last field of a name counts
    if any(got.get(n) != want for n, want in cloud_layout(dof).items()):
        return False
    n = msg.width * msg.height
    return not msg.is_bigendian and msg.point_step == cloud_itemsize(dof) and len(msg.data) == n * cloud_itemsize(dof)


def decode_rows(msg: PointCloud2, dof: int, max_abs: float = math.inf):
    """(q, x, valid mask) of a well-formed cloud, decoded independently with struct. Valid: every
    value of q and x finite and below max_abs in magnitude (the learner's rule is MAX_ABS, and
    the "row" values reach +-1e6 exactly: an oracle that only checked finiteness disagreed with
    it there; the transfer node checks finiteness only)."""
    n, size = msg.width * msg.height, cloud_itemsize(dof)
    raw = bytes(msg.data)
    rows = [struct.unpack_from(f"<{3 + dof}d", raw, i * size) for i in range(n)]
    a = np.array(rows, dtype=float).reshape(n, 3 + dof)
    q, x = a[:, 3:], a[:, :2]

    def valid(v):
        return np.all(np.isfinite(v) & (np.abs(v) < max_abs), axis=1)
    return q, x, valid(q) & valid(x)  # z is not part of a sample


def cloud_origins(msg: PointCloud2, dof: int) -> np.ndarray:
    """The origin byte of every row of a well-formed cloud."""
    if not len(msg.data):
        return np.zeros(0, np.uint8)
    return np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(-1, cloud_itemsize(dof))[:, -1]


def valid_cloud(arm, n: int, seed: int, origin: int = origins.OWN) -> PointCloud2:
    q = arm.sample_q(np.random.default_rng(seed), n)
    return to_cloud(SampleBatch(q, arm.fk(q), np.arange(n), np.full(n, origin)))


def _damage(c: Choices, msg: PointCloud2, dof: int, kind: str) -> None:
    fields = list(msg.fields)
    if kind in ("drop_field", "rename_field", "retype_field", "move_field", "recount_field") and fields:
        i = c.integer(0, len(fields) - 1)
        f = fields[i]
        if kind == "drop_field":
            del fields[i]
        elif kind == "rename_field":
            name = c.text() if c.boolean() else c.choice(["Q0", "q", "q00", "x ", "q01"])
            fields[i] = PointField(name=name, offset=f.offset, datatype=f.datatype, count=f.count)
        elif kind == "retype_field":
            fields[i] = PointField(name=f.name, offset=f.offset, datatype=c.choice(FIELD_TYPES), count=f.count)
        elif kind == "move_field":
            fields[i] = PointField(name=f.name, offset=c.integer(0, 2**32 - 1), datatype=f.datatype, count=f.count)
        else:
            fields[i] = PointField(name=f.name, offset=f.offset, datatype=f.datatype, count=c.integer(0, 2**32 - 1))
    elif kind == "extra_field":  # harmless unless it shadows a sample field
        fields.append(PointField(name=c.text("abcdefghijklmnopqrstuvwxyz_0123456789", 6), offset=c.integer(0, 64),
                                 datatype=c.choice(FIELD_TYPES), count=c.integer(0, 3)))
    elif kind == "extra_joint":
        fields.append(PointField(name=f"q{c.integer(0, 12)}", offset=8 * (3 + dof), datatype=PointField.FLOAT64, count=1))
    elif kind == "duplicate_field" and fields:
        f = c.choice(fields)
        fields.append(PointField(name=f.name, offset=c.choice([f.offset, f.offset + 1]), datatype=f.datatype, count=f.count))
    elif kind == "truncate":
        msg.data = bytes(msg.data)[: c.integer(0, max(0, len(msg.data) - 1))]
    elif kind == "extend":
        msg.data = bytes(msg.data) + c.binary(1, 64)
    elif kind == "random_data":
        msg.data = c.binary(0, 200)
    elif kind == "width":
        msg.width = c.integer(0, 40)
    elif kind == "height":
        msg.height = c.integer(0, 5)
    elif kind == "huge_width":
        msg.width = c.choice([2**32 - 1, 2**31, 10**9])
        msg.height = c.choice([1, 2**32 - 1])
    elif kind == "swap_wh":
        msg.width, msg.height = msg.height, msg.width
    elif kind == "point_step":
        msg.point_step = c.integer(0, 2**32 - 1)
    elif kind == "row_step":  # not part of the layout check; must not matter
        msg.row_step = c.integer(0, 2**32 - 1)
    elif kind == "bigendian":
        msg.is_bigendian = True
    elif kind == "dense":  # informational only
        msg.is_dense = c.boolean()
    elif kind == "random_fields":
        names = ["x", "y", "z", "q0", "q1", "q2", "index", "origin"]
        fields = [PointField(name=c.choice(names) if c.boolean() else c.text("xyzqindexorg0123456789", 6),
                             offset=c.integer(0, 80), datatype=c.choice(FIELD_TYPES), count=c.integer(0, 2))
                  for _ in range(c.integer(0, 8))]
    msg.fields = fields


def cloud(c: Choices, dof: int, max_rows: int = 12) -> PointCloud2:
    """A sample cloud, valid or broken in one or more ways (values, layout, sizes, bytes)."""
    n = c.integer(0, max_rows)
    q = np.array([reals(c, "row", dof) for _ in range(n)], float).reshape(n, dof)
    x = np.array([reals(c, "row", 2) for _ in range(n)], float).reshape(n, 2)
    index = np.array([c.integer(0, 2**32 - 1) for _ in range(n)], dtype=np.uint32)
    origin = np.array([c.integer(0, 255) for _ in range(n)], dtype=np.uint8)
    msg = to_cloud(SampleBatch(q, x, index, origin), frame_id=c.text())
    if c.boolean():  # a non-finite or huge z: not part of a sample, must not matter
        data = bytearray(msg.data)
        for i in range(n):
            struct.pack_into("<d", data, i * cloud_itemsize(dof) + 16, c.real("any"))
        msg.data = bytes(data)
    for _ in range(c.integer(0, 3)):
        _damage(c, msg, dof, c.choice(CLOUD_DAMAGE))
    return msg


# -- learner: inverse/request ------------------------------------------------------------------
def pose_array(c: Choices, max_many: int = 2000) -> tuple[PoseArray, np.ndarray]:
    """(request, its goals as an (n, 2) array): mostly valid, some empty, non-finite or long."""
    kind = c.choice(["ok", "ok", "ok", "empty", "bad", "many"])
    if kind == "empty":
        goals = []
    elif kind == "many":
        goals = [[0.5, 0.1]] * c.integer(min(100, max_many), max_many)
    else:
        value = "row" if kind == "bad" else "goal"
        goals = [reals(c, value, 2) for _ in range(c.integer(1, 12))]
    msg = PoseArray(poses=[Pose() for _ in goals])
    for p, (gx, gy) in zip(msg.poses, goals, strict=True):
        p.position.x, p.position.y = gx, gy
        p.position.z = 0.0 if c.boolean() else c.real("any")  # not part of a planar goal
        p.orientation.w = 1.0 if c.boolean() else c.real("any")
    msg.header.stamp = to_time(stamp(c))
    msg.header.frame_id = c.text()
    return msg, np.array(goals, dtype=float).reshape(-1, 2)


def request_rejected(goals: np.ndarray) -> bool:
    """The learner's contract: a request with no goal or a non-finite goal is rejected."""
    return goals.shape[0] == 0 or not bool(np.all(np.isfinite(goals)))


# -- evaluator: inverse/reply ------------------------------------------------------------------
def trajectory(s: tuple[int, int], rows, joint_names) -> JointTrajectory:
    m = JointTrajectory(joint_names=list(joint_names),
                        points=[JointTrajectoryPoint(positions=[float(v) for v in r]) for r in rows])
    m.header.stamp = to_time(s)
    return m


def bad_reply_rows(c: Choices, n_goals: int, dof: int) -> list[list[float]]:
    """Rows of a reply the evaluator must reject: no points, too few or too many, too narrow or
    too wide."""
    kind = c.choice(BAD_REPLY_KINDS)
    size = c.integer(1, 3 * n_goals)
    if kind == "no_points":
        return []
    if kind == "few":
        return [[0.0] * dof] * (1 + size % (n_goals - 1))
    if kind == "many":
        return [[0.0] * dof] * (n_goals + size)
    if kind == "narrow":
        return [[0.1] * (size % dof)] * n_goals
    return [[0.1] * (dof + 1 + size)] * n_goals


# -- checks -------------------------------------------------------------------------------------
def store_problems(db, rows: dict, dof: int, task_dims: int = 2) -> list[str]:
    """What is wrong with a learner's model database `db` and the rows of its SQLite store
    (SampleStore.load()): every row finite and well shaped, origins known, and the store holding
    exactly the database. Empty: nothing wrong."""
    out = []
    if db.q.shape != (len(db), dof) or db.x.shape != (len(db), task_dims):
        out.append(f"database shapes q {db.q.shape} x {db.x.shape} for {len(db)} rows")
    if not (np.all(np.isfinite(db.q)) and np.all(np.isfinite(db.x))):
        out.append("non-finite values in the database")
    if not set(np.unique(db.origin).tolist()) <= {origins.OWN, origins.TRANSFERRED}:
        out.append(f"unknown origins {sorted(set(np.unique(db.origin).tolist()))}")
    if rows["idx"].tolist() != list(range(len(db))):
        out.append(f"store holds {len(rows['idx'])} rows, database {len(db)}")
    elif len(db):  # an empty store loads as (0, 0) arrays
        for name in ("q", "x", "origin", "added_at"):
            mine = getattr(db, name)
            if rows[name].shape != mine.shape or not np.array_equal(rows[name], mine):
                out.append(f"store column {name} differs from the database")
    return out


def delta(counters, before: dict) -> dict:
    now = counters.as_dict()
    return {k: now.get(k, 0) - before.get(k, 0) for k in now}


def counting(cls, **counters):
    """A subclass of cls whose callbacks count their calls before running: counters maps a method
    name to the attribute that counts it (callers wait on these to know a message was handled)."""
    def wrap(name, attr):
        def method(self, *args, **kwargs):
            setattr(self, attr, getattr(self, attr) + 1)
            return getattr(super(sub, self), name)(*args, **kwargs)
        return method
    body = {attr: 0 for attr in counters.values()}
    body.update({name: wrap(name, attr) for name, attr in counters.items()})
    sub = type(f"Fuzz{cls.__name__}", (cls,), body)
    return sub


@dataclass
class Tally:
    node: str
    messages: int = 0
    rejected: int = 0
    clamped: int = 0
    extra: dict = field(default_factory=dict)

    def line(self) -> str:
        more = "".join(f", {k} {v}" for k, v in self.extra.items())
        return (f"fuzz: {self.node} {self.messages} messages, 0 crashes, rejected {self.rejected}, "
                f"clamped {self.clamped}{more}")
