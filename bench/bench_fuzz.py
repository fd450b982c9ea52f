"""Fuzz endurance: a live graph babbles while malformed and adversarial messages hit every topic it subscribes to.

    .venv/bin/python bench/bench_fuzz.py [--messages 100000] [--max-seconds 1800] [--seed 0] [--json out.json]
    kin bench fuzz [--quick]

One in-process graph on a private ROS domain: simulator, learner (babbling without end, SQLite
store), evaluator (two-link arm), and a transfer node (three-link pair, waiting for target
samples that never come, so only its inputs are exercised). A fuzzer node publishes, round after
round, generated messages (kin_common.fuzz, the generators of tests/test_fuzz.py, here drawn
from a seeded random.Random) on:
  /arm/joint_command                 the simulator (the learner's commands go there too)
  /arm/joint_states, /arm/end_effector  the learner's lockstep client: stray stamps, and broken
                                     replies aimed at the command it is waiting for
  /arm/inverse/request               the learner (the evaluator's requests go there too)
  /arm/transferred_samples           the learner (re-armed before every cloud, so each is judged)
  /arm/checkpoint, /arm/inverse/reply  the evaluator (the learner answers its requests)
  /source/database, /target/database the transfer node
Every round ends with a marked valid command and a marked valid request; the round is over when
their answers are back and every other message has been handled (the counting subclasses of the
fuzz tests), never after a sleep. The live learner's stamps (wall-clock time) are kept apart
from the fuzzer's, so the fuzzer never answers a real command with well-formed data.

Checks, as in the fuzz tests (exact where the contract fixes the outcome, a conservation law
where the live graph races the fuzzer for the same stamp):
  * 0 crashes (an exception out of any callback);
  * the simulator's rejected_* counters and the learner's rejected_requests /
    rejected_transfer_batches / rejected_transferred_rows / transferred_inserted, and the transfer
    node's rejected_clouds, equal the oracles' counts;
  * the learner's lockstep saw every reply: unmatched + rejected + 2 x samples = seen, and it
    rejected no more than the broken replies aimed at it; likewise the evaluator;
  * the model database and the SQLite store hold exactly the valid rows: every own sample
    finite, within the joint limits, x = fk(q); the transferred rows exactly the valid rows of
    the accepted clouds; the store equal to the database; none lost.
Exit 0 when every check holds, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import traceback
from collections import Counter
from pathlib import Path

import numpy as np
from geometry_msgs.msg import PointStamped, Pose, PoseArray
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import UInt64
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

import kin_learner.node as learner_module
from kin_common import fuzz, origins, qos
from kin_common.domains import private_domain
from kin_common.lockstep import LockstepClient
from kin_common.testing import RosHarness
from kin_eval.node import EvaluatorNode
from kin_learner.node import MAX_ABS, LearnerNode
from kin_learner.store import SampleStore
from kin_sim.arm import load_arm
from kin_sim.node import SimulatorNode
from kin_transfer.node import TransferNode

ROOT = Path(__file__).resolve().parents[1]
ARM = str(ROOT / "configs/arms/two_link.yaml")
SRC, TGT = str(ROOT / "configs/arms/three_link_source.yaml"), str(ROOT / "configs/arms/three_link_target.yaml")
GRID = 25  # evaluator goals
WAIT = 30.0  # s; deadline for one round (normally tens of milliseconds)
MARK_CMD, MARK_REQ = -7, -8  # stamp seconds of the round markers (the fuzzer's random stamps avoid them)

FuzzSim = fuzz.counting(SimulatorNode, _on_command="seen")
FuzzLearner = fuzz.counting(LearnerNode, _on_transferred="seen_transferred", _on_request="seen_requests")
CountingLockstep = fuzz.counting(LockstepClient, _on_state="seen", _on_ee="seen")
FuzzEvaluator = fuzz.counting(EvaluatorNode, _on_checkpoint="seen_checkpoints", _on_reply="seen_replies")
FuzzTransfer = fuzz.counting(TransferNode, _on_source_db="seen", _on_target_db="seen")


def P(**kw):
    return [Parameter(k, value=v) for k, v in kw.items()]


class Endurance:
    def __init__(self, ros: RosHarness, store: Path, seed: int):
        self.ros, self.store = ros, store
        self.arm, self.src_arm = load_arm(ARM), load_arm(SRC)
        self.c = fuzz.RandomChoices(seed)
        ctx = ros.context
        self.sim = ros.add(FuzzSim(context=ctx, namespace="/arm", parameter_overrides=P(arm=ARM)))
        learner_module.LockstepClient = CountingLockstep  # count every reply the learner's lockstep receives
        try:
            self.learner = ros.add(FuzzLearner(context=ctx, namespace="/arm", parameter_overrides=P(
                arm=ARM, samples=0, eval_every=0, autostart=True, store=str(store), run_id="fuzz", seed=seed,
                reply_timeout_s=600.0, **{"babbling.sigma": 0.2, "babbling.sigma_delta_ratio": 1.0})))
        finally:
            learner_module.LockstepClient = LockstepClient
        self.lock = self.learner.lock
        self.ev = ros.add(FuzzEvaluator(context=ctx, namespace="/arm", parameter_overrides=P(
            arm=ARM, grid_count=GRID, reply_timeout_s=600.0, model_label="fuzz")))
        self.tr = ros.add(FuzzTransfer(context=ctx, parameter_overrides=P(source_arm=SRC, target_arm=TGT, at=10**6, method="pa")))
        node = ros.node("fuzzer")
        self.pub = {
            "joint_command": node.create_publisher(JointState, "/arm/joint_command", qos.COMMAND),
            "joint_states": node.create_publisher(JointState, "/arm/joint_states", qos.COMMAND),
            "end_effector": node.create_publisher(PointStamped, "/arm/end_effector", qos.COMMAND),
            "inverse/request": node.create_publisher(PoseArray, "/arm/inverse/request", qos.EVENTS),
            "transferred_samples": node.create_publisher(PointCloud2, "/arm/transferred_samples", qos.LATCHED),
            "checkpoint": node.create_publisher(UInt64, "/arm/checkpoint", qos.LATCHED),
            "inverse/reply": node.create_publisher(JointTrajectory, "/arm/inverse/reply", qos.EVENTS),
            "/source/database": node.create_publisher(PointCloud2, "/source/database", qos.LATCHED),
            "/target/database": node.create_publisher(PointCloud2, "/target/database", qos.LATCHED),
        }
        self.marks_cmd: set[int] = set()
        self.marks_req: set[int] = set()
        node.create_subscription(JointState, "/arm/joint_states", self._on_state, qos.COMMAND)
        node.create_subscription(JointTrajectory, "/arm/inverse/reply", self._on_reply, qos.EVENTS)
        self.crashes: list[str] = []
        self.sent: Counter = Counter()  # (topic, kind) -> messages
        self.expect: Counter = Counter()  # oracle counts, named like the nodes' counters
        self.history = [(0, 0)]  # the fuzzer's own stamps, for duplicates
        self.transferred_q: list[np.ndarray] = []  # the valid rows of every accepted transferred cloud
        self.transferred_x: list[np.ndarray] = []
        self.lock_sent = self.eval_sent = 0  # fuzzer messages on the lockstep and evaluator reply topics
        self.source_db = None  # (q, x) the transfer node must hold
        self.stalls = 0
        if not self.spin_until(lambda: all(p.get_subscription_count() > 0 for p in self.pub.values()), 30.0):
            raise RuntimeError("the graph did not come up: a fuzzed topic has no subscriber")

    # -- spinning -------------------------------------------------------------------------------
    def spin_until(self, predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                return False
            try:
                self.ros.executor.spin_once(timeout_sec=0.01)
            except Exception:  # a callback raised: a crash; the executor goes on with the rest
                self.crashes.append(traceback.format_exc())
        return True

    def _on_state(self, msg: JointState) -> None:
        if msg.header.stamp.sec == MARK_CMD:
            self.marks_cmd.add(msg.header.stamp.nanosec)

    def _on_reply(self, msg: JointTrajectory) -> None:
        if msg.header.stamp.sec == MARK_REQ:
            self.marks_req.add(msg.header.stamp.nanosec)

    def stamp(self) -> tuple[int, int]:
        """A fuzzer stamp: any value but the live nodes' (wall-clock seconds) and the markers'."""
        if self.c.integer(0, 3) == 0:
            return self.c.choice(self.history)
        sec, ns = fuzz.stamp(self.c)
        if abs(sec - time.time()) < 10**7 or sec in (MARK_CMD, MARK_REQ):
            sec = -(10**8) - sec % 10**6
        self.history = self.history[-99:] + [(sec, ns)]
        return sec, ns

    def send(self, topic: str, kind: str, msg) -> None:
        self.pub[topic].publish(msg)
        self.sent[(topic, kind)] += 1

    # -- one round ------------------------------------------------------------------------------
    def round(self, r: int) -> None:
        c, arm = self.c, self.arm
        # simulator: commands judged by the contract's oracle, then a marked valid one
        for _ in range(c.integer(1, 40)):  # + their replies: within the lockstep's queue (COMMAND, depth 200)
            names, positions = fuzz.command_names(c, list(arm.joint_names)), fuzz.command_positions(c, arm.dof)
            msg = JointState(name=names, position=positions, velocity=fuzz.reals(c, "any", c.integer(0, 3)))
            msg.header.stamp = fuzz.to_time(self.stamp())
            verdict, _ = fuzz.sim_oracle(arm, names, positions)
            if verdict.startswith("rejected"):
                self.expect[verdict] += 1
            self.send("joint_command", verdict, msg)
        mark = JointState(name=list(arm.joint_names), position=arm.sample_q(np.random.default_rng(r), 1)[0].tolist())
        mark.header.stamp = fuzz.to_time((MARK_CMD, r))
        self.send("joint_command", "marker", mark)
        # the learner's lockstep: stray replies, and broken replies to the command it awaits
        for _ in range(c.integer(0, 40)):  # with the simulator's replies: within COMMAND's depth 200
            pending = list(self.lock._pending)
            aimed = bool(pending) and c.boolean()
            if c.boolean():
                content = fuzz.bad_state_positions(c, arm.dof) if aimed else fuzz.reals(c, "joint", c.integer(0, 4))
                msg = fuzz.state_msg(pending[0] if aimed else self.stamp(), arm.joint_names, content)
                topic = "joint_states"
            else:
                xyz = (*fuzz.bad_ee_xy(c), c.real("any")) if aimed else tuple(fuzz.reals(c, "any", 3))
                msg = fuzz.ee_msg(pending[0] if aimed else self.stamp(), xyz)
                topic = "end_effector"
            self.expect["lockstep_aimed"] += aimed
            self.lock_sent += 1
            self.send(topic, "broken, awaited stamp" if aimed else "stray stamp", msg)
        # the learner's inverse/request, then a marked valid request
        for _ in range(c.integer(1, 20)):  # their replies, the fuzzer's and the evaluator's: within EVENTS' depth 50
            msg, goals = fuzz.pose_array(c, max_many=200)
            bad = fuzz.request_rejected(goals)
            self.expect["rejected_requests"] += bad
            self.send("inverse/request", "rejected" if bad else "valid", msg)
        req = PoseArray(poses=[Pose() for _ in range(2)])
        req.poses[0].position.x, req.poses[0].position.y = 0.8, 0.3
        req.poses[1].position.x, req.poses[1].position.y = 0.5, -0.6
        req.header.stamp = fuzz.to_time((MARK_REQ, r))
        self.send("inverse/request", "marker", req)
        # the evaluator: one checkpoint, stray replies, broken replies to the request it awaits
        n = c.choice([0, 1, 2**64 - 1, 2**63, c.integer(0, 2**64 - 1), self.learner.own_count])
        self.send("checkpoint", "checkpoint", UInt64(data=n))
        # the evaluator's request out, the learner's answer not yet in: a window to aim at
        self.spin_until(lambda: self.ev.seen_checkpoints == self.ck_want(), WAIT)
        for _ in range(c.integer(0, 20)):  # with the learner's replies: within EVENTS' depth 50
            pending = self.ev._pending
            if pending is not None and c.boolean():
                rows, s, kind = fuzz.bad_reply_rows(c, GRID, arm.dof), pending[0], "broken, awaited stamp"
                self.expect["eval_aimed"] += 1
            else:
                rows, s, kind = [fuzz.reals(c, "joint", arm.dof) for _ in range(GRID)], self.stamp(), "stray stamp"
            msg = fuzz.trajectory(s, rows, arm.joint_names)
            msg.header.frame_id = c.choice(["", str(self.learner.own_count), c.text("0123456789 -+.", 6)])
            self.eval_sent += 1
            self.send("inverse/reply", kind, msg)
        # one transferred cloud and one transfer-node cloud (latched topics: one at a time)
        cloud = fuzz.cloud(c, arm.dof)
        self.learner.transfer_applied = False  # one transfer per life: re-armed so every cloud is judged
        self.send("transferred_samples", self._judge_transferred(cloud), cloud)
        topic = c.choice(["/source/database", "/target/database"])
        tcloud = fuzz.valid_cloud(self.src_arm, c.integer(1, 20), r) if r == 0 else fuzz.cloud(c, 3)
        topic = "/source/database" if r == 0 else topic
        self.send(topic, self._judge_transfer_node(topic, tcloud), tcloud)
        # the round is over when everything sent was handled
        want_tr, want_lt, want_ck = self.tr_seen_want(), self.learner_seen_want(), self.ck_want()
        done = self.spin_until(lambda: (
            r in self.marks_cmd and r in self.marks_req and self.tr.seen == want_tr
            and self.learner.seen_transferred == want_lt and self.ev.seen_checkpoints == want_ck
            and self.lock.seen == self.lock_sent + 2 * (self.sim.counters["commands"] + self.sim.counters["repeats_answered"])
            and self.ev.seen_replies == self.eval_sent + self.learner.counters["inverse_requests"]), WAIT)
        if not done:
            self.stalls += 1

    def tr_seen_want(self) -> int:
        return sum(v for (t, _), v in self.sent.items() if t in ("/source/database", "/target/database"))

    def learner_seen_want(self) -> int:
        return sum(v for (t, _), v in self.sent.items() if t == "transferred_samples")

    def ck_want(self) -> int:
        return sum(v for (t, _), v in self.sent.items() if t == "checkpoint")

    def _judge_transferred(self, msg: PointCloud2) -> str:
        dof, n = self.arm.dof, msg.width * msg.height
        if not fuzz.well_formed(msg, dof):
            self.expect["rejected_transfer_batches"] += 1
            return "rejected"
        if n == 0:
            return "abandon signal"  # well-formed and empty: "transfer abandoned", nothing counted
        q, x, ok = fuzz.decode_rows(msg, dof, MAX_ABS)
        if not ok.any():
            self.expect["rejected_transfer_batches"] += 1
            self.expect["rejected_transferred_rows"] += n
            return "rejected"
        self.expect["rejected_transferred_rows"] += int((~ok).sum())
        self.expect["transferred_inserted"] += int(ok.sum())
        self.transferred_q.append(q[ok])
        self.transferred_x.append(x[ok])
        return "accepted" if ok.all() else "accepted, some rows rejected"

    def _judge_transfer_node(self, topic: str, msg: PointCloud2) -> str:
        dof = self.src_arm.dof
        ok = fuzz.well_formed(msg, dof) and bool(np.all(fuzz.decode_rows(msg, dof)[2]))
        if not ok:
            self.expect["rejected_clouds"] += 1
            return "rejected"
        if topic == "/source/database":
            q, x, _ = fuzz.decode_rows(msg, dof)
            own = fuzz.cloud_origins(msg, dof) == origins.OWN
            self.source_db = (q[own], x[own])
        return "accepted"

    # -- the end --------------------------------------------------------------------------------
    def settle(self) -> None:
        """Pause the learner, let its last command and every reply land."""
        self.learner._srv_pause(Trigger.Request(), Trigger.Response())
        self.spin_until(lambda: self.lock.busy == 0 and not self.learner._in_flight, WAIT)
        self.spin_until(lambda: (
            self.lock.seen == self.lock_sent + 2 * (self.sim.counters["commands"] + self.sim.counters["repeats_answered"])
            and self.ev.seen_replies == self.eval_sent + self.learner.counters["inverse_requests"]
            and self.ev._pending is None and not self.ev._queue), WAIT)

    def checks(self) -> tuple[list[tuple[str, object, object, bool]], dict]:
        """(name, expected, got, ok) rows, and the row figures."""
        out = []

        def check(name, expected, got, ok=None):
            out.append((name, expected, got, bool(expected == got) if ok is None else bool(ok)))

        check("crashes", 0, len(self.crashes))
        check("stalled rounds", 0, self.stalls)
        sc, lc, ec, tc = (self.sim.counters.as_dict(), self.learner.counters.as_dict(), self.ev.counters.as_dict(),
                          self.tr.counters.as_dict())
        commands = sum(v for (t, _), v in self.sent.items() if t == "joint_command")
        check("simulator saw every command (fuzzer's + learner's + resends)", commands + self.lock._tag + lc["retries"],
              self.sim.seen)
        for k in ("rejected_wrong_size", "rejected_wrong_names", "rejected_non_finite"):
            check(f"simulator {k}", self.expect[k], sc[k])
        for k in ("rejected_requests", "rejected_transfer_batches", "rejected_transferred_rows", "transferred_inserted"):
            check(f"learner {k}", self.expect[k], lc[k])
        check("transfer node rejected_clouds", self.expect["rejected_clouds"], tc["rejected_clouds"])
        seen = self.lock.seen
        check("lockstep unmatched + rejected + 2 x samples = seen", seen,
              lc["replies_unmatched"] + lc["replies_rejected"] + 2 * lc["samples"])
        check("lockstep rejected <= broken replies aimed at it", f"<= {self.expect['lockstep_aimed']}",
              lc["replies_rejected"], lc["replies_rejected"] <= self.expect["lockstep_aimed"])
        check("lockstep timeouts", 0, lc["timeouts"])
        classified = ec["replies_unmatched"] + ec["rejected_replies"] + ec["stale_replies"] + ec["evaluations"]
        check("evaluator unmatched + rejected + stale + evaluations <= seen", f"<= {self.ev.seen_replies}", classified,
              classified <= self.ev.seen_replies)
        check("evaluator rejected <= broken replies aimed at it", f"<= {self.expect['eval_aimed']}",
              ec["rejected_replies"], ec["rejected_replies"] <= self.expect["eval_aimed"])
        check("evaluator request timeouts", 0, ec["request_timeouts"])
        # databases
        db = self.learner.model.database
        with SampleStore(self.store, run="fuzz", robot="arm") as s:
            rows = s.load()
        problems = fuzz.store_problems(db, rows, self.arm.dof)
        check("store = database, rows finite and well shaped", [], problems)
        own = db.origin == origins.OWN
        q, x = db.q[own], db.x[own]
        bad_own = int(np.count_nonzero(~(np.all(np.isfinite(q), axis=1) & np.all(q >= self.arm.lower, axis=1)
                                         & np.all(q <= self.arm.upper, axis=1)
                                         & np.all(np.abs(x - self.arm.fk(q)) <= 1e-6, axis=1))))
        tq = np.concatenate(self.transferred_q) if self.transferred_q else np.zeros((0, self.arm.dof))
        tx = np.concatenate(self.transferred_x) if self.transferred_x else np.zeros((0, 2))
        tmask = db.origin == origins.TRANSFERRED
        same_transferred = np.array_equal(db.q[tmask], tq) and np.array_equal(db.x[tmask], tx)
        check("own rows: finite, within limits, x = fk(q)", 0, bad_own)
        check("transferred rows = the valid rows of the accepted clouds, in order", True, same_transferred)
        if self.source_db is not None:
            got = self.tr.source_db
            check("transfer node source database = the last accepted source cloud", True,
                  got is not None and np.array_equal(got.q, self.source_db[0]) and np.array_equal(got.x, self.source_db[1]))
        valid = int(lc["samples"]) + len(tq)
        stored = len(rows["idx"])
        invalid = bad_own + (0 if same_transferred else int(np.count_nonzero(tmask)))
        figures = {"valid": valid, "stored": stored, "lost": valid - stored, "invalid": invalid,
                   "own_samples": int(lc["samples"]), "transferred_rows": len(tq)}
        check("rows lost (valid - stored)", 0, valid - stored)
        return out, figures


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=100_000, help="stop after this many fuzzed messages (default 1e5)")
    ap.add_argument("--max-seconds", type=float, default=1800.0, help="... or after this long (default 1800)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="5000 messages")
    ap.add_argument("--json", type=Path, help="also write the figures as JSON")
    args = ap.parse_args(argv)
    target = 5000 if args.quick else args.messages
    tmp = Path(tempfile.mkdtemp(prefix="kin-fuzz-"))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF")  # one process: nothing to discover outside
    with private_domain() as claim:
        ros = RosHarness(claim.domain_id)
        try:
            e = Endurance(ros, tmp / "fuzz.db", args.seed)
            own0 = e.learner.own_count
            t0 = time.monotonic()
            r = 0
            while sum(e.sent.values()) < target and time.monotonic() - t0 < args.max_seconds and e.stalls < 3:
                e.round(r)
                r += 1
                if r % 200 == 0:
                    print(f"  {sum(e.sent.values())} messages, {time.monotonic() - t0:.0f} s, "
                          f"{e.learner.own_count} samples babbled", flush=True)
            wall = time.monotonic() - t0
            babbled = e.learner.own_count - own0
            e.settle()
            rows, figures = e.checks()
        finally:
            ros.shutdown()
    total = sum(e.sent.values())
    print(f"fuzz endurance: {total} messages in {r} rounds, {wall:.1f} s wall ({total / wall:.0f} messages/s); "
          f"the learner babbled {babbled} samples meanwhile ({babbled / wall:.0f}/s)")
    print("messages per topic and kind:")
    for topic in e.pub:
        kinds = {k: v for (t, k), v in sorted(e.sent.items()) if t == topic}
        print(f"  {topic:22s} {sum(kinds.values()):7d}  " + ", ".join(f"{k} {v}" for k, v in kinds.items()))
    print(f"rows: valid {figures['valid']} ({figures['own_samples']} own + {figures['transferred_rows']} transferred), "
          f"stored {figures['stored']}, lost {figures['lost']}, invalid {figures['invalid']}")
    print("checks:")
    for name, expected, got, ok in rows:
        print(f"  {'ok  ' if ok else 'FAIL'} {name}: expected {expected}, got {got}")
    if e.crashes:
        print("first crash:\n" + e.crashes[0], file=sys.stderr)
    if args.json:
        args.json.write_text(json.dumps({
            "messages": total, "rounds": r, "wall_s": wall, "rate": total / wall, "babbled": babbled,
            "sent": {f"{t} {k}": v for (t, k), v in e.sent.items()}, "rows": figures,
            "checks": [{"name": n, "expected": str(x), "got": str(g), "ok": ok} for n, x, g, ok in rows]}, indent=2) + "\n")
    return 0 if all(ok for *_, ok in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
