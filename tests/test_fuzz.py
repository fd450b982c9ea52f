"""Fuzzing every subscribed topic of every node with random and adversarial messages.

One in-process graph per test function (built by a fixture, kept across hypothesis examples:
every example is one *batch* of messages thrown at the live graph, never a graph rebuild). Where
a node's behaviour depends on a peer (the learner's lockstep replies, the evaluator's inverse
replies) the fuzzer plays that peer, so it can aim replies at the stamp the node is waiting for.

Every callback under test is wrapped by a thin test subclass that counts deliveries, so each
batch waits until the node has *processed* every message (never on sleeps) and then checks,
against an oracle written from the documented contract (not from the node's code):
  * nothing crashed (an exception in a callback makes RosHarness.spin_until raise);
  * the node still works (a valid message at the end of every batch gets its answer);
  * nothing invalid entered a database (learner: model database and SQLite store hold exactly the
    valid rows, all finite, right shapes; transfer node: only well-formed, finite clouds kept);
  * every rejection the node can detect is counted, in the right counter.

The message generators and the oracles live in kin_common.fuzz (shared with the endurance run,
bench/bench_fuzz.py); here hypothesis makes their choices (HypothesisChoices). Bugs this fuzzing
found (now fixed) are pinned by the regression tests at the end of the file; the generators keep
values within +-1e6 and field names ASCII, as the regressions cover the rest.

Deterministic by default (CI); KIN_FUZZ_RANDOM=1 explores new examples on every run.
"""

from __future__ import annotations

import math
import os
from collections import OrderedDict
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PointStamped, Pose, PoseArray
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState, PointCloud2, PointField
from std_msgs.msg import UInt64
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

import kin_learner.node as learner_module
from kin_common import fuzz, origins, qos
from kin_common.fuzz import (
    Tally,
    counting,
    decode_rows,
    delta,
    key,
    to_time,
    valid_cloud,
    well_formed,
)
from kin_common.lockstep import LockstepClient
from kin_eval.metrics import evaluate
from kin_eval.node import EvaluatorNode
from kin_learner.node import MAX_ABS, LearnerNode
from kin_learner.store import SampleStore
from kin_sim.arm import load_arm
from kin_sim.node import REPLY_CACHE, SimulatorNode
from kin_transfer.node import TransferNode

pytestmark = pytest.mark.ros

ARM = str(Path("configs/arms/two_link.yaml").resolve())
SRC = str(Path("configs/arms/three_link_source.yaml").resolve())
TGT = str(Path("configs/arms/three_link_target.yaml").resolve())
arm2 = load_arm(ARM)
WAIT = 10.0  # s; generous deadline for one batch (a batch normally takes milliseconds)


def fuzz_settings(n: int):
    # No shrinking: the graph lives across examples, so a shrunk replay would run against a graph
    # the failing batch left half-consumed, and report a later, derived failure instead.
    return settings(max_examples=n, deadline=None, database=None, phases=[Phase.explicit, Phase.generate],
                    report_multiple_bugs=False,
                    derandomize=os.environ.get("KIN_FUZZ_RANDOM") != "1", print_blob=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                           HealthCheck.data_too_large])


def P(**kw):
    return [Parameter(k, value=v) for k, v in kw.items()]


# -- strategies ------------------------------------------------------------------------------
SPECIAL = st.sampled_from(fuzz.SPECIAL)
IN_LIMITS = st.floats(-math.pi / 2, math.pi / 2)
ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True)
JOINT_VALUE = st.one_of(IN_LIMITS, IN_LIMITS, st.floats(-10, 10), SPECIAL, ANY_FLOAT)
# Task-space / cloud values: moderate finite values plus non-finite ones. Huge *finite* values
# (|v| > ~1e150, whose squares overflow) are excluded: see test_known_bug_huge_finite_goal.
MODERATE = st.floats(-1e6, 1e6)
ROW_VALUE = st.one_of(st.floats(-2, 2), st.floats(-2, 2), MODERATE,
                      st.sampled_from(fuzz.ROW_SPECIAL))  # +-1e6: the learner's MAX_ABS
# UTF-8 text without NUL (a NUL would be cut in transit and change the message's meaning).
CHARS = st.characters(codec="utf-8", exclude_characters="\x00")
TEXT = st.text(CHARS, max_size=8)
REALS = {"in_limits": IN_LIMITS, "joint": JOINT_VALUE, "moderate": MODERATE, "row": ROW_VALUE,
         "goal": st.one_of(st.floats(-2, 2), MODERATE, st.just(-0.0)), "any": ANY_FLOAT}
assert set(REALS) == set(fuzz.REAL_KINDS)


class HypothesisChoices:
    """kin_common.fuzz.Choices drawn from hypothesis: the generators' choices become part of the
    example (deterministic by default, replayable with the printed blob)."""

    def __init__(self, data):
        self.data = data

    def integer(self, lo, hi):
        return self.data.draw(st.integers(lo, hi))

    def boolean(self):
        return self.data.draw(st.booleans())

    def choice(self, seq):
        return self.data.draw(st.sampled_from(list(seq)))

    def real(self, kind):
        return self.data.draw(REALS[kind])

    def text(self, alphabet=None, max_size=8):
        return self.data.draw(TEXT if alphabet is None and max_size == 8 else st.text(alphabet or CHARS, max_size=max_size))

    def binary(self, min_size, max_size):
        return self.data.draw(st.binary(min_size=min_size, max_size=max_size))


def pick(data, seq, label: str):
    """An element of a list that grows between examples. Drawing from sampled_from(seq) would make
    the strategy depend on external state (hypothesis' FlakyStrategyDefinition); an index does not."""
    return seq[data.draw(st.integers(0, 2**16), label=label) % len(seq)]


def _limits_clip(q, arm):
    return np.clip(np.asarray(q, float), arm.lower, arm.upper)


# -- simulator ---------------------------------------------------------------------------------
FuzzSim = counting(SimulatorNode, _on_command="seen")


@pytest.fixture
def sim_graph(ros):
    sim = ros.add(FuzzSim(context=ros.context, namespace="/arm", parameter_overrides=P(arm=ARM)))
    _, pub, states, ees = ros.sim_client(name="fuzz")
    g = dict(ros=ros, sim=sim, pub=pub, states=states, ees=ees, sent=0, history=[(0, 0)], tally=Tally("simulator"),
             replies=OrderedDict())
    yield g
    print(g["tally"].line())


@fuzz_settings(40)
@given(data=st.data())
def test_fuzz_simulator_joint_command(sim_graph, data):
    g = sim_graph
    ros, sim, states, ees = g["ros"], g["sim"], g["states"], g["ees"]
    before = sim.counters.as_dict()
    n_states, n_ees = len(states), len(ees)
    expected_counts: dict[str, int] = {}
    expected_replies = []  # (stamp, q executed)
    # Draw the whole batch before publishing anything: an example hypothesis abandons while
    # drawing (e.g. an overrun) then leaves no message in flight to confuse the next one.
    batch = []
    for _ in range(data.draw(st.integers(1, 25), label="batch")):
        c = HypothesisChoices(data)
        names = fuzz.command_names(c, list(arm2.joint_names))
        positions = fuzz.command_positions(c, arm2.dof)
        old = pick(data, g["history"], "old_stamp")
        s = old if data.draw(st.booleans(), label="reuse_stamp") else fuzz.stamp(c)  # duplicate or new
        batch.append((names, positions, s, data.draw(st.lists(ANY_FLOAT, max_size=3), label="velocity")))
    # proof of life: a valid command ends every batch and must be answered
    batch.append(([], arm2.sample_q(np.random.default_rng(g["sent"]), 1)[0].tolist(), (7, g["sent"]), []))
    n = len(batch) - 1
    cache = g["replies"]  # the simulator's reply cache as the contract describes it
    repeats = 0
    for names, positions, s, velocity in batch:
        msg = JointState(name=names, position=positions, velocity=velocity)  # velocity: ignored by contract
        msg.header.stamp = to_time(s)
        g["pub"].publish(msg)
        g["sent"] += 1
        g["history"].append(s)
        k = (tuple(s), tuple(names), tuple(float(v) for v in positions)) if tuple(s) != (0, 0) else None
        if k is not None and k in cache:  # a resend: answered again from the cache, not executed
            repeats += 1
            expected_replies.append((s, cache[k]))
            continue
        verdict, q = fuzz.sim_oracle(arm2, names, positions)
        expected_counts[verdict] = expected_counts.get(verdict, 0) + 1
        if q is not None:
            expected_replies.append((s, q))
            if k is not None:
                cache[k] = q
                if len(cache) > REPLY_CACHE:
                    cache.popitem(last=False)
    assert ros.spin_until(lambda: sim.seen == g["sent"] and len(states) >= n_states + len(expected_replies)
                          and len(ees) >= n_ees + len(expected_replies), timeout=WAIT)
    ros.spin_for(0.01)  # a rejected command must not be answered: no reply beyond the expected ones
    new_states, new_ees = states[n_states:], ees[n_ees:]
    assert len(new_states) == len(new_ees) == len(expected_replies), (
        [key(e.header.stamp) for e in new_ees], [s for s, _ in expected_replies])
    for st_msg, ee, (s, q) in zip(new_states, new_ees, expected_replies, strict=True):
        assert key(st_msg.header.stamp) == key(ee.header.stamp) == s  # stamp echoed, even odd ones
        reached = np.array(st_msg.position)
        assert reached.shape == (2,) and np.all(np.isfinite(reached))
        assert np.allclose(reached, q, atol=1e-9)  # a clamped command is executed, clamped
        assert list(st_msg.name) == list(arm2.joint_names)
        assert np.allclose([ee.point.x, ee.point.y], arm2.fk(q), atol=1e-6)
    d = delta(sim.counters, before)
    executed = len(expected_replies) - repeats
    assert d["commands"] == executed and d["repeats_answered"] == repeats
    assert d["clamped"] == expected_counts.get("clamped", 0)
    for reason in ("rejected_wrong_size", "rejected_wrong_names", "rejected_non_finite"):
        assert d[reason] == expected_counts.get(reason, 0), reason
    t = g["tally"]
    t.messages += n + 1
    t.rejected += sum(v for k, v in expected_counts.items() if k.startswith("rejected"))
    t.clamped += expected_counts.get("clamped", 0)


# -- learner: transferred_samples ---------------------------------------------------------
FuzzLearner = counting(LearnerNode, _on_transferred="seen_transferred", _on_request="seen_requests")


def check_learner_database(learner, store_path: Path, robot: str = "arm", run: str = "fuzz"):
    """Every row of the model database and of the SQLite store is finite, well shaped, and the
    store holds exactly the database."""
    with SampleStore(store_path, run=run, robot=robot) as s:
        rows = s.load()
    problems = fuzz.store_problems(learner.model.database, rows, arm2.dof)
    assert not problems, problems


def trigger(ros, client) -> Trigger.Response:
    assert ros.spin_until(client.service_is_ready, timeout=WAIT)
    fut = client.call_async(Trigger.Request())
    assert ros.spin_until(fut.done, timeout=WAIT)
    return fut.result()


@pytest.fixture
def transferred_graph(ros, tmp_path):
    ros.add(SimulatorNode(context=ros.context, namespace="/arm", parameter_overrides=P(arm=ARM)))
    store = tmp_path / "fuzz.db"
    learner = ros.add(FuzzLearner(context=ros.context, namespace="/arm", parameter_overrides=P(
        arm=ARM, samples=0, store=str(store), run_id="fuzz", seed=5)))
    client = ros.node("fuzz")
    pub = client.create_publisher(PointCloud2, "/arm/transferred_samples", qos.LATCHED)
    start = client.create_client(Trigger, "/arm/learner/start")
    pause = client.create_client(Trigger, "/arm/learner/pause")
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    g = dict(ros=ros, learner=learner, pub=pub, store=store, start=start, pause=pause,
             tally=Tally("learner/transferred_samples", extra={"rows_inserted": 0, "rows_rejected": 0, "abandon_signals": 0}))
    yield g
    print(g["tally"].line())


@fuzz_settings(30)
@given(data=st.data())
def test_fuzz_learner_transferred_samples(transferred_graph, data):
    g = transferred_graph
    ros, learner = g["ros"], g["learner"]
    t = g["tally"]
    for _ in range(data.draw(st.integers(1, 8), label="batch")):
        msg = fuzz.cloud(HypothesisChoices(data), arm2.dof)
        before = learner.counters.as_dict()
        n_db = len(learner.model.database)
        own = learner.own_count
        # The learner applies one transferred batch per life (latched re-deliveries are ignored);
        # re-arm it so that every fuzzed cloud is judged as if it were the first.
        learner.transfer_applied = False
        seen = learner.seen_transferred
        g["pub"].publish(msg)
        assert ros.spin_until(lambda seen=seen: learner.seen_transferred == seen + 1, timeout=WAIT)
        d = delta(learner.counters, before)
        n = msg.width * msg.height
        db = learner.model.database
        t.messages += 1
        if n == 0 and well_formed(msg, arm2.dof):
            # The documented "abandoned" signal (a well-formed empty batch): nothing inserted or counted.
            assert learner.transfer_applied and len(db) == n_db + (learner.own_count - own)
            assert d["rejected_transfer_batches"] == 0 and d["transfer_batches"] == 0
            t.extra["abandon_signals"] += 1
        elif not well_formed(msg, arm2.dof):
            assert d["rejected_transfer_batches"] == 1, (msg.fields, msg.width, msg.height, msg.point_step, len(msg.data))
            assert d["transfer_batches"] == 0 and d["transferred_inserted"] == 0
            assert not learner.transfer_applied  # a broken batch does not use up the one transfer
            assert np.count_nonzero(db.origin[n_db:] == origins.TRANSFERRED) == 0
            t.rejected += 1
        elif not decode_rows(msg, arm2.dof, MAX_ABS)[2].any():
            # well-formed but not one valid row: rejected, and it does not use up the one transfer
            assert d["rejected_transfer_batches"] == 1 and d["transfer_batches"] == 0
            assert d["rejected_transferred_rows"] == n and not learner.transfer_applied
            t.rejected += n
            t.extra["rows_rejected"] += n
        else:
            q, x, ok = decode_rows(msg, arm2.dof, MAX_ABS)
            assert d["rejected_transfer_batches"] == 0 and d["transfer_batches"] == 1
            assert d["rejected_transferred_rows"] == int((~ok).sum())
            assert d["transferred_inserted"] == int(ok.sum())
            new = np.flatnonzero(db.origin[n_db:] == origins.TRANSFERRED) + n_db
            assert np.array_equal(db.q[new], q[ok]) and np.array_equal(db.x[new], x[ok])  # only the valid rows
            t.rejected += int((~ok).sum())
            t.extra["rows_inserted"] += int(ok.sum())
            t.extra["rows_rejected"] += int((~ok).sum())
        check_learner_database(learner, g["store"])
    # Still works: it babbles a few samples against its simulator, then pauses again.
    own = learner.own_count
    assert trigger(ros, g["start"]).success
    assert ros.spin_until(lambda: learner.own_count >= own + 3, timeout=WAIT)
    trigger(ros, g["pause"])
    ros.spin_for(0.02)  # the command in flight may still land
    check_learner_database(learner, g["store"])


# -- learner: inverse/request --------------------------------------------------------------
@pytest.fixture
def request_graph(ros, tmp_path):
    ros.add(SimulatorNode(context=ros.context, namespace="/arm", parameter_overrides=P(arm=ARM)))
    learner = ros.add(FuzzLearner(context=ros.context, namespace="/arm", parameter_overrides=P(
        arm=ARM, samples=40, autostart=True, store=str(tmp_path / "r.db"), run_id="fuzz", seed=2)))
    assert ros.spin_until(lambda: learner.state == "done", timeout=30)
    client = ros.node("fuzz")
    replies = []
    client.create_subscription(JointTrajectory, "/arm/inverse/reply", replies.append, qos.EVENTS)
    pub = client.create_publisher(PoseArray, "/arm/inverse/request", qos.EVENTS)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    g = dict(ros=ros, learner=learner, pub=pub, replies=replies, store=tmp_path / "r.db",
             tally=Tally("learner/inverse_request", extra={"answered": 0}))
    yield g
    print(g["tally"].line())


@fuzz_settings(30)
@given(data=st.data())
def test_fuzz_learner_inverse_request(request_graph, data):
    g = request_graph
    ros, learner, replies = g["ros"], g["learner"], g["replies"]
    before = learner.counters.as_dict()
    n_replies, seen = len(replies), learner.seen_requests
    expected = []  # (stamp, goals) of the requests that must be answered
    rejected = 0
    c = HypothesisChoices(data)
    batch = [fuzz.pose_array(c) for _ in range(data.draw(st.integers(1, 15), label="batch"))]
    n = len(batch)  # < EVENTS depth (50): none dropped
    goals = np.array([[0.8, 0.3], [0.5, -0.6]])  # proof of life
    msg = PoseArray(poses=[Pose() for _ in goals])
    for p, (gx, gy) in zip(msg.poses, goals, strict=True):
        p.position.x, p.position.y = gx, gy
    msg.header.stamp = to_time((99, n))
    batch.append((msg, goals))
    for msg, goals in batch:
        g["pub"].publish(msg)
        if fuzz.request_rejected(goals):
            rejected += 1
        else:
            expected.append((key(msg.header.stamp), goals))
    assert ros.spin_until(lambda: learner.seen_requests == seen + n + 1 and len(replies) >= n_replies + len(expected),
                          timeout=WAIT)
    ros.spin_for(0.01)  # no reply to a rejected request
    new = replies[n_replies:]
    assert len(new) == len(expected)
    for r, (s, goals) in zip(new, expected, strict=True):
        assert key(r.header.stamp) == s and r.header.frame_id == str(learner.own_count)
        q = np.array([p.positions for p in r.points], dtype=float).reshape(len(r.points), -1)
        assert q.shape == (len(goals), arm2.dof)
        assert np.all(np.isfinite(q))
        assert np.all(q >= arm2.lower) and np.all(q <= arm2.upper)
        assert np.allclose(q, learner.model.inverse_batch(goals))
    d = delta(learner.counters, before)
    assert d["rejected_requests"] == rejected and d["inverse_requests"] == len(expected)
    assert len(learner.model.database) == 40  # a request never writes the database
    check_learner_database(learner, g["store"])
    g["tally"].messages += n + 1
    g["tally"].rejected += rejected
    g["tally"].extra["answered"] += len(expected)


# -- learner: simulator replies (the fuzzer plays the simulator) -----------------------------
CountingLockstep = counting(LockstepClient, _on_state="seen", _on_ee="seen")


@pytest.fixture
def lockstep_graph(ros, tmp_path, monkeypatch):
    monkeypatch.setattr(learner_module, "LockstepClient", CountingLockstep)
    client = ros.node("fuzz_sim")
    commands = []
    client.create_subscription(JointState, "/arm/joint_command", commands.append, qos.COMMAND)
    state_pub = client.create_publisher(JointState, "/arm/joint_states", qos.COMMAND)
    ee_pub = client.create_publisher(PointStamped, "/arm/end_effector", qos.COMMAND)
    store = tmp_path / "l.db"
    learner = ros.add(LearnerNode(context=ros.context, namespace="/arm", parameter_overrides=P(
        arm=ARM, samples=0, autostart=True, store=str(store), run_id="fuzz", seed=4, reply_timeout_s=120.0)))
    assert isinstance(learner.lock, CountingLockstep)
    assert ros.spin_until(lambda: commands and state_pub.get_subscription_count() and ee_pub.get_subscription_count())
    g = dict(ros=ros, learner=learner, commands=commands, state_pub=state_pub, ee_pub=ee_pub, store=store,
             done=[], answered=0, tally=Tally("learner/sim_replies", extra={"unmatched": 0, "samples": 0}))
    yield g
    print(g["tally"].line())


def state_msg(s, positions):
    return fuzz.state_msg(s, arm2.joint_names, positions)


ee_msg = fuzz.ee_msg


@fuzz_settings(40)
@given(data=st.data())
def test_fuzz_learner_simulator_replies(lockstep_graph, data):
    g = lockstep_graph
    ros, learner, lock = g["ros"], g["learner"], g["learner"].lock
    assert ros.spin_until(lambda: len(g["commands"]) > g["answered"], timeout=WAIT)
    assert len(g["commands"]) == g["answered"] + 1  # lockstep: one command at a time
    cmd = g["commands"][-1]
    pending = key(cmd.header.stamp)
    assert set(lock._pending) == {pending}
    before = learner.counters.as_dict()
    own, seen = learner.own_count, lock.seen
    unmatched = matched_bad = 0
    batch = []  # (topic, stamp, content, counted as); drawn in full before anything is published
    c = HypothesisChoices(data)
    for _ in range(data.draw(st.integers(0, 12), label="batch")):
        kind = data.draw(st.sampled_from(["unmatched", "stale", "bad_state", "bad_ee"]), label="kind")
        if kind in ("unmatched", "stale"):
            old = pick(data, g["done"] or [(0, 0)], "old_stamp")
            s = fuzz.stamp(c) if kind == "unmatched" else old
            if data.draw(st.booleans(), label="topic"):
                batch.append(("state", s, data.draw(st.lists(JOINT_VALUE, max_size=4), label="q"), "unmatched"))
            else:
                batch.append(("ee", s, data.draw(st.tuples(ANY_FLOAT, ANY_FLOAT, ANY_FLOAT), label="x"), "unmatched"))
        elif kind == "bad_state":  # the awaited stamp, but wrong size or non-finite
            batch.append(("state", pending, fuzz.bad_state_positions(c, arm2.dof), "rejected"))
        else:
            batch.append(("ee", pending, (*fuzz.bad_ee_xy(c), 0.0), "rejected"))
    z = data.draw(ANY_FLOAT, label="z")
    for topic, s, content, verdict in batch:
        if verdict == "unmatched" and s == pending:
            continue  # a random stamp that happens to be the awaited one is not unmatched
        if topic == "state":
            g["state_pub"].publish(state_msg(s, content))
        else:
            g["ee_pub"].publish(ee_msg(s, content))
        unmatched += verdict == "unmatched"
        matched_bad += verdict == "rejected"
    sent = unmatched + matched_bad
    assert ros.spin_until(lambda: lock.seen == seen + sent, timeout=WAIT)
    d = delta(learner.counters, before)
    assert d["replies_unmatched"] == unmatched and d["replies_rejected"] == matched_bad
    assert learner.own_count == own  # nothing stored from a bad reply
    # The real reply (end effector first, like the simulator; z is not part of the sample).
    q = _limits_clip(np.array(cmd.position), arm2)
    x = arm2.fk(q)
    g["ee_pub"].publish(ee_msg(pending, (float(x[0]), float(x[1]), z)))
    g["state_pub"].publish(state_msg(pending, q))
    assert ros.spin_until(lambda: learner.own_count == own + 1, timeout=WAIT)
    g["answered"] += 1
    g["done"].append(pending)
    db = learner.model.database
    assert np.array_equal(db.q[-1], q) and np.array_equal(db.x[-1], x)
    check_learner_database(learner, g["store"])
    t = g["tally"]
    t.messages += sent + 2
    t.rejected += matched_bad
    t.extra["unmatched"] += unmatched
    t.extra["samples"] += 1


# -- evaluator (the fuzzer plays the learner) ------------------------------------------------
FuzzEvaluator = counting(EvaluatorNode, _on_checkpoint="seen_checkpoints", _on_reply="seen_replies")


@pytest.fixture
def eval_graph(ros):
    ev = ros.add(FuzzEvaluator(context=ros.context, namespace="/arm", parameter_overrides=P(
        arm=ARM, grid_count=16, reply_timeout_s=120.0, model_label="fuzz")))
    client = ros.node("fuzz_learner")
    requests, evals = [], []
    client.create_subscription(PoseArray, "/arm/inverse/request", requests.append, qos.EVENTS)
    client.create_subscription(DiagnosticStatus, "/arm/evaluation", evals.append, qos.EVENTS)
    cp_pub = client.create_publisher(UInt64, "/arm/checkpoint", qos.LATCHED)
    reply_pub = client.create_publisher(JointTrajectory, "/arm/inverse/reply", qos.EVENTS)
    assert ros.spin_until(lambda: cp_pub.get_subscription_count() > 0 and reply_pub.get_subscription_count() > 0)
    g = dict(ros=ros, ev=ev, requests=requests, evals=evals, cp_pub=cp_pub, reply_pub=reply_pub, known=set(),
             served=0, old_stamps=[(0, 0)], evaluated=set(), tally=Tally("evaluator", extra={"checkpoints": 0, "evaluations": 0, "unmatched": 0}))
    yield g
    print(g["tally"].line())


def trajectory(s, rows) -> JointTrajectory:
    return fuzz.trajectory(s, rows, arm2.joint_names)


@fuzz_settings(30)
@given(data=st.data())
def test_fuzz_evaluator_checkpoint_and_replies(eval_graph, data):
    """The evaluator's contract: every checkpoint that is not already queued or being evaluated
    gets an inverse request (repeats of evaluated counts too: a restarted learner waits for one);
    a reply is matched by stamp (else replies_unmatched), must be (goals x dof) (else
    rejected_replies, the request stays pending); a reply whose frame_id is another sample count
    than the one asked is dropped and counted stale; otherwise the evaluation is at the asked
    count, published only if that count was not evaluated yet."""
    g = eval_graph
    ros, ev, t = g["ros"], g["ev"], g["tally"]
    n_goals = len(ev.goals)
    before = ev.counters.as_dict()
    seen_r = ev.seen_replies
    # Everything is drawn up front, whatever the graph's state, so the draws never depend on it.
    c = HypothesisChoices(data)
    stray = []  # replies nobody asked for (nothing is pending between batches): unmatched
    for _ in range(data.draw(st.integers(0, 4), label="unmatched")):
        old = pick(data, g["old_stamps"], "old_stamp")
        stray.append(old if data.draw(st.booleans(), label="reuse_stamp") else fuzz.stamp(c))
    plan = []  # checkpoints: 0, huge, new, repeated (already evaluated, or repeated within this batch)
    for _ in range(data.draw(st.integers(1, 4), label="checkpoints")):
        reuse = pick(data, sorted(g["known"]) or [0], "old_checkpoint")
        n = data.draw(st.one_of(st.sampled_from([0, 1, 2**64 - 1, 2**63]), st.integers(0, 2**64 - 1)), label="checkpoint")
        n = reuse if data.draw(st.booleans(), label="repeat") else n
        bad = [fuzz.bad_reply_rows(c, n_goals, arm2.dof)  # matched but malformed replies
               for _ in range(data.draw(st.integers(0, 4), label="bad"))]
        # The answer: right shape, values anywhere (a non-finite answer is a goal not reached).
        answer = np.array(data.draw(st.lists(st.lists(JOINT_VALUE, min_size=2, max_size=2), min_size=n_goals,
                                             max_size=n_goals), label="answer"), dtype=float)
        # frame_id: the learner's count (as the learner sends it), none, another count, not a number.
        # Non-ASCII digits and > 4300 digits are excluded: test_known_bug_reply_frame_id_crashes...
        frame = data.draw(st.one_of(st.just("count"), st.just(""), st.integers(0, 10**30).map(str),
                                    st.text("abc -+.0123456789", max_size=6)), label="frame_id")
        plan.append((n, bad, answer, str(n) if frame == "count" else frame))
    for s in stray:
        g["reply_pub"].publish(trajectory(s, [[0.0, 0.0]] * n_goals))
    assert ros.spin_until(lambda: ev.seen_replies == seen_r + len(stray), timeout=WAIT)
    assert ev._pending is None
    outstanding = []  # the requests the evaluator owes, in order
    for n, bad, answer, frame in plan:
        seen_c = ev.seen_checkpoints
        g["cp_pub"].publish(UInt64(data=n))  # latched, depth 1: one at a time
        assert ros.spin_until(lambda seen_c=seen_c: ev.seen_checkpoints == seen_c + 1, timeout=WAIT)
        if n not in [o[0] for o in outstanding]:
            outstanding.append((n, bad, answer, frame))
        g["known"].add(n)
        t.messages += 1
        t.extra["checkpoints"] += 1
    rejected = evaluated = stale = 0
    for n, bad, q, frame in outstanding:  # one request per owed checkpoint, in arrival order
        assert ros.spin_until(lambda: len(g["requests"]) > g["served"], timeout=WAIT)
        req = g["requests"][g["served"]]
        g["served"] += 1
        s = key(req.header.stamp)
        goals = np.array([[p.position.x, p.position.y] for p in req.poses])
        assert goals.shape == (n_goals, 2) and np.all(np.isfinite(goals))
        want = ev.seen_replies + len(bad)
        for rows in bad:  # counted, and the request stays pending
            g["reply_pub"].publish(trajectory(s, rows))
        assert ros.spin_until(lambda want=want: ev.seen_replies == want, timeout=WAIT)
        assert ev._pending is not None and ev._pending[0] == s
        rejected += len(bad)
        n_evals, seen_r = len(ev.evaluations), ev.seen_replies
        reply = trajectory(s, q)
        reply.header.frame_id = frame
        g["reply_pub"].publish(reply)
        assert ros.spin_until(lambda want=seen_r + 1: ev.seen_replies == want, timeout=WAIT)
        counted = frame.isascii() and frame.isdigit() and len(frame) <= 18
        samples = n
        if counted and int(frame) != n:  # answered from another sample count: dropped, counted stale
            assert len(ev.evaluations) == n_evals
            stale += 1
        elif samples in g["evaluated"]:  # a repeat: answered, not published again
            assert len(ev.evaluations) == n_evals
        else:
            assert ros.spin_until(lambda want=n_evals + 1: len(g["evals"]) == len(ev.evaluations) == want, timeout=WAIT)
            g["evaluated"].add(samples)
            evaluated += 1
            e = ev.evaluations[-1]
            finite = np.all(np.isfinite(q), axis=1)
            reached = np.full((n_goals, 2), np.nan)
            reached[finite] = arm2.fk(_limits_clip(q[finite], arm2))
            ref = evaluate(ev.goals, reached, samples=samples, model="fuzz", threshold_m=ev.threshold)
            assert e.samples == samples and e.goals == n_goals and e.invalid == int((~finite).sum())
            assert 0.0 <= e.reaching_rate <= 1.0 and abs(e.reaching_rate - ref.reaching_rate) <= 1.0 / n_goals
        g["old_stamps"].append(s)
        t.messages += len(bad) + 1
    ros.spin_for(0.01)
    assert ev._pending is None and not ev._queue and len(g["requests"]) == g["served"]  # nothing left over
    d = delta(ev.counters, before)
    assert d["replies_unmatched"] == len(stray) and d["rejected_replies"] == rejected
    assert d["evaluations"] == evaluated and d["stale_replies"] == stale
    t.messages += len(stray)
    t.rejected += rejected
    t.extra["unmatched"] += len(stray)
    t.extra["evaluations"] += evaluated


# -- transfer node -------------------------------------------------------------------------------
FuzzTransfer = counting(TransferNode, _on_source_db="seen", _on_target_db="seen")


@pytest.fixture
def transfer_graph(ros):
    tr = ros.add(FuzzTransfer(context=ros.context, parameter_overrides=P(
        source_arm=SRC, target_arm=TGT, at=10**6, method="pa")))  # never enough target samples: stays waiting
    client = ros.node("fuzz")
    pubs = {"/source/database": client.create_publisher(PointCloud2, "/source/database", qos.LATCHED),
            "/target/database": client.create_publisher(PointCloud2, "/target/database", qos.LATCHED)}
    assert ros.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()))
    g = dict(ros=ros, tr=tr, pubs=pubs, tally=Tally("transfer", extra={"accepted": 0}))
    yield g
    print(g["tally"].line())


@fuzz_settings(30)
@given(data=st.data())
def test_fuzz_transfer_databases(transfer_graph, data):
    g = transfer_graph
    ros, tr, t = g["ros"], g["tr"], g["tally"]
    dof = 3
    for i in range(data.draw(st.integers(1, 6), label="batch") + 1):
        topic = data.draw(st.sampled_from(sorted(g["pubs"])), label="topic")
        if i == 0:  # proof of life first, then garbage: a valid source database is taken
            topic, msg = "/source/database", valid_cloud(tr.source_arm, data.draw(st.integers(1, 20)), i)
        else:
            msg = fuzz.cloud(HypothesisChoices(data), dof)
        before = tr.counters.as_dict()
        prev_source = tr.source_db
        seen = tr.seen
        g["pubs"][topic].publish(msg)
        assert ros.spin_until(lambda seen=seen: tr.seen == seen + 1, timeout=WAIT)
        d = delta(tr.counters, before)
        assert tr.state == "waiting" and tr.guided is None  # never enough target samples
        ok = False
        if well_formed(msg, dof):
            q, x, finite = decode_rows(msg, dof)
            ok = bool(np.all(finite))
        t.messages += 1
        if not ok:
            assert d["rejected_clouds"] == 1, (topic, msg.fields, msg.width, msg.height, len(msg.data))
            assert tr.source_db is prev_source  # a rejected cloud changes nothing
            t.rejected += 1
            continue
        assert d["rejected_clouds"] == 0
        t.extra["accepted"] += 1
        if topic == "/source/database":
            own = fuzz.cloud_origins(msg, dof) == origins.OWN
            assert np.array_equal(tr.source_db.q, q[own]) and np.array_equal(tr.source_db.x, x[own])
            assert np.all(np.isfinite(tr.source_db.q)) and np.all(np.isfinite(tr.source_db.x))
        else:
            assert tr.source_db is prev_source


# -- regressions: bugs this fuzzing found, fixed; each test reproduces the original input ----
@pytest.mark.parametrize("node", ["learner", "transfer"])
def test_regression_cloud_field_with_unicode_digit_crashes_the_node(ros, tmp_path, node):
    if node == "learner":
        n = ros.add(LearnerNode(context=ros.context, namespace="/arm", parameter_overrides=P(arm=ARM)))
        topic, arm = "/arm/transferred_samples", arm2
        accepted = lambda: n.counters["transferred_inserted"] == 4  # noqa: E731
    else:
        n = ros.add(TransferNode(context=ros.context, parameter_overrides=P(source_arm=SRC, target_arm=TGT, at=10**6)))
        topic, arm = "/source/database", load_arm(SRC)
        accepted = lambda: n.source_db is not None and len(n.source_db) == 4  # noqa: E731
    pub = ros.node("fuzz").create_publisher(PointCloud2, topic, qos.LATCHED)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    msg = valid_cloud(arm, 4, 0)
    msg.fields = list(msg.fields) + [PointField(name="q\u00b2", offset=0, datatype=PointField.FLOAT64, count=1)]
    pub.publish(msg)
    # was: int('²') raised ValueError in the callback and killed the node; now the stray field
    # is just an extra field (like any other unknown name) and the cloud is used
    assert ros.spin_until(accepted, timeout=5)


def test_regression_ragged_inverse_reply_crashes_the_evaluator(ros):
    ev = ros.add(EvaluatorNode(context=ros.context, namespace="/arm", parameter_overrides=P(arm=ARM, grid_count=16)))
    client = ros.node("fuzz")
    requests = []
    client.create_subscription(PoseArray, "/arm/inverse/request", requests.append, qos.EVENTS)
    cp = client.create_publisher(UInt64, "/arm/checkpoint", qos.LATCHED)
    reply = client.create_publisher(JointTrajectory, "/arm/inverse/reply", qos.EVENTS)
    assert ros.spin_until(lambda: cp.get_subscription_count() > 0 and reply.get_subscription_count() > 0)
    cp.publish(UInt64(data=5))
    assert ros.spin_until(lambda: requests, timeout=5)
    rows = [[0.1, 0.2]] * (len(ev.goals) - 1) + [[0.3]]
    reply.publish(trajectory(key(requests[0].header.stamp), rows))
    assert ros.spin_until(lambda: ev.counters["rejected_replies"] == 1, timeout=5)


@pytest.mark.parametrize("frame_id", ["\u00b2", "9" * 5000])
def test_regression_reply_frame_id_crashes_the_evaluator(ros, frame_id):
    ev = ros.add(EvaluatorNode(context=ros.context, namespace="/arm", parameter_overrides=P(arm=ARM, grid_count=16)))
    client = ros.node("fuzz")
    requests = []
    client.create_subscription(PoseArray, "/arm/inverse/request", requests.append, qos.EVENTS)
    cp = client.create_publisher(UInt64, "/arm/checkpoint", qos.LATCHED)
    reply = client.create_publisher(JointTrajectory, "/arm/inverse/reply", qos.EVENTS)
    assert ros.spin_until(lambda: cp.get_subscription_count() > 0 and reply.get_subscription_count() > 0)
    cp.publish(UInt64(data=5))
    assert ros.spin_until(lambda: requests, timeout=5)
    msg = trajectory(key(requests[0].header.stamp), [[0.1, 0.2]] * len(ev.goals))
    msg.header.frame_id = frame_id
    reply.publish(msg)
    assert ros.spin_until(lambda: ev.evaluations, timeout=5)
    assert ev.evaluations[0].samples == 5  # not a count: the checkpoint's


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the overflow itself is the point
@pytest.mark.parametrize("model", [
    "wnn",  # was: every distance inf, NaN weights, NaN joint positions published
    "llm",  # was: ValueError inside _on_request, which killed the learner
])
def test_regression_huge_finite_goal(ros, model):
    learner = ros.add(LearnerNode(context=ros.context, namespace="/arm", parameter_overrides=P(arm=ARM, model=model)))
    client = ros.node("fuzz")
    replies = []
    client.create_subscription(JointTrajectory, "/arm/inverse/reply", replies.append, qos.EVENTS)
    seed = client.create_publisher(PointCloud2, "/arm/transferred_samples", qos.LATCHED)
    pub = client.create_publisher(PoseArray, "/arm/inverse/request", qos.EVENTS)
    assert ros.spin_until(lambda: seed.get_subscription_count() > 0 and pub.get_subscription_count() > 0)
    seed.publish(valid_cloud(arm2, 50, 1, origins.TRANSFERRED))  # give the model samples
    assert ros.spin_until(lambda: len(learner.model) == 50, timeout=5)
    req = PoseArray(poses=[Pose(), Pose()])
    req.poses[0].position.x = 1e308
    req.poses[1].position.x, req.poses[1].position.y = 0.8, 0.3
    pub.publish(req)
    assert ros.spin_until(lambda: replies or learner.counters["rejected_requests"] == 1, timeout=5)
    if replies:  # answered: then every answer must be a finite posture within the joint limits
        q = np.array([p.positions for p in replies[0].points])
        assert np.all(np.isfinite(q)) and np.all(q >= arm2.lower) and np.all(q <= arm2.upper)


def test_regression_malformed_empty_cloud_is_taken_as_abandon(ros):
    learner = ros.add(LearnerNode(context=ros.context, namespace="/arm", parameter_overrides=P(arm=ARM)))
    pub = ros.node("fuzz").create_publisher(PointCloud2, "/arm/transferred_samples", qos.LATCHED)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    garbage = PointCloud2(height=0, width=7, point_step=3, fields=[PointField(name="rgb", offset=0, datatype=7, count=1)])
    garbage.data = b"\x01" * 64
    pub.publish(garbage)
    assert ros.spin_until(lambda: learner.transfer_applied or learner.counters["rejected_transfer_batches"], timeout=5)
    assert learner.counters["rejected_transfer_batches"] == 1 and not learner.transfer_applied
