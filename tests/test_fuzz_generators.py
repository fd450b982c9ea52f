"""kin_common.fuzz on its own (no graph): the seeded generator the endurance run uses is
reproducible and reaches every verdict the oracles know, and the oracles agree with the
contract on hand-made inputs."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from kin_common import fuzz, origins
from kin_sim.arm import load_arm

ARM = load_arm(Path("configs/arms/two_link.yaml"))


@dataclass
class Database:  # the columns of kin_learner.database.Database that store_problems reads
    q: np.ndarray
    x: np.ndarray
    origin: np.ndarray
    added_at: np.ndarray

    def __len__(self) -> int:
        return len(self.q)


def commands(seed: int, n: int):
    c = fuzz.RandomChoices(seed)
    return [(fuzz.command_names(c, list(ARM.joint_names)), fuzz.command_positions(c, ARM.dof)) for _ in range(n)]


def same(a, b) -> bool:  # NaN-aware equality of nested lists
    return repr(a) == repr(b)


def test_the_same_seed_gives_the_same_messages():
    assert same(commands(3, 200), commands(3, 200)) and not same(commands(3, 200), commands(4, 200))
    a, b = fuzz.RandomChoices(5), fuzz.RandomChoices(5)
    for _ in range(50):
        x, y = fuzz.cloud(a, 2), fuzz.cloud(b, 2)
        assert bytes(x.data) == bytes(y.data) and x.fields == y.fields and (x.width, x.height) == (y.width, y.height)


def test_commands_reach_every_verdict_of_the_simulator_oracle():
    verdicts = {fuzz.sim_oracle(ARM, n, p)[0] for n, p in commands(0, 2000)}
    assert verdicts == {"ok", "clamped", "rejected_wrong_size", "rejected_wrong_names", "rejected_non_finite"}


def test_simulator_oracle_on_hand_made_commands():
    assert fuzz.sim_oracle(ARM, [], [0.1])[0] == "rejected_wrong_size"
    assert fuzz.sim_oracle(ARM, ["joint0", "joint0"], [0.1, 0.2])[0] == "rejected_wrong_names"
    assert fuzz.sim_oracle(ARM, [], [math.nan, 0.2])[0] == "rejected_non_finite"
    verdict, q = fuzz.sim_oracle(ARM, ["joint1", "joint0"], [0.2, 9.0])  # reordered by name, then clamped
    assert verdict == "clamped" and np.allclose(q, [ARM.upper[0], 0.2])


def test_clouds_are_sometimes_valid_and_broken_in_every_way():
    c = fuzz.RandomChoices(1)
    kinds = {"well-formed": 0, "broken": 0, "some rows invalid": 0}
    for _ in range(600):
        msg = fuzz.cloud(c, 2)
        if not fuzz.well_formed(msg, 2):
            kinds["broken"] += 1
            continue
        kinds["well-formed"] += 1
        if msg.width * msg.height and not fuzz.decode_rows(msg, 2)[2].all():
            kinds["some rows invalid"] += 1
    assert all(v > 20 for v in kinds.values()), kinds
    assert fuzz.well_formed(fuzz.valid_cloud(ARM, 5, 0), 2) and fuzz.decode_rows(fuzz.valid_cloud(ARM, 5, 0), 2)[2].all()


def test_replies_aimed_at_a_pending_command_are_always_rejectable():
    c = fuzz.RandomChoices(2)
    for _ in range(500):
        q = fuzz.bad_state_positions(c, ARM.dof)
        assert len(q) != ARM.dof or not np.all(np.isfinite(q))
        assert not np.all(np.isfinite(fuzz.bad_ee_xy(c)))
        rows = fuzz.bad_reply_rows(c, 16, ARM.dof)
        assert len(rows) != 16 or any(len(r) != ARM.dof for r in rows)


@pytest.mark.parametrize("kind", fuzz.REAL_KINDS)
def test_real_kinds_keep_their_ranges(kind):
    c = fuzz.RandomChoices(7)
    v = np.array([c.real(kind) for _ in range(2000)])
    finite = v[np.isfinite(v)]
    if kind == "in_limits":
        assert np.all((v >= -math.pi / 2) & (v <= math.pi / 2))
    elif kind in ("moderate", "goal"):
        assert finite.size == v.size and np.all(np.abs(v) <= 1e6)
    elif kind == "row":
        assert np.all(np.abs(finite) <= 1e6) and finite.size < v.size  # the specials include NaN and inf
    else:  # joint, any: non-finite values among them
        assert finite.size < v.size


def test_store_problems_finds_a_store_that_differs_from_the_database():
    q, x = np.zeros((3, 2)), np.ones((3, 2))
    db = Database(q=q, x=x, origin=np.array([origins.OWN] * 3), added_at=np.arange(3))
    rows = {"idx": np.arange(3), "q": q.copy(), "x": x.copy(), "origin": db.origin.copy(), "added_at": db.added_at.copy()}
    assert fuzz.store_problems(db, rows, 2) == []
    rows["x"][1, 0] = 2.0
    assert fuzz.store_problems(db, rows, 2) == ["store column x differs from the database"]
    assert fuzz.store_problems(db, {**rows, "idx": np.arange(2)}, 2) == ["store holds 2 rows, database 3"]
