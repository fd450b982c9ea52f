"""Learner node: goal babbling against the robot's simulator in lockstep, a memory-based model
updated with every sample, durable storage, and inverse answers for the evaluator.

Topics (relative to the robot namespace <r>):
  joint_command / joint_states / end_effector   lockstep with the simulator (kin_common.lockstep)
  pub samples              PointCloud2   new rows as they are added (batched)
  pub database             PointCloud2   full snapshot, latched
  pub checkpoint           std_msgs/UInt64  own-sample count at which babbling paused for an
                                         evaluation (latched); babbling resumes after the next
                                         inverse reply (or checkpoint_timeout_s)
  sub transferred_samples  PointCloud2   a mapped batch to insert (latched; applied once)
  sub inverse/request      PoseArray     goals; pub inverse/reply JointTrajectory, same stamp
                                         (answered by the model with the answer.<key> parameters
                                         set, over the same database; by default the model itself)
  services ~/start ~/pause std_srvs/Trigger
"""

from __future__ import annotations

import dataclasses
import json
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseArray
from rclpy.context import Context
from rclpy.node import Node
from rclpy.timer import Timer
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import UInt64
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from kin_common import origins, qos
from kin_common.cloud import CloudError, SampleBatch, from_cloud, to_cloud
from kin_common.diagnostics import Counters, DiagnosticsPublisher
from kin_common.lockstep import MAX_ABS, LockstepClient
from kin_common.params import declare
from kin_common.runner import run_node
from kin_learner.babbling import GOALS, MOTOR_PATHS, GoalBabbler
from kin_learner.models import MODEL_PARAMS, make_model
from kin_learner.store import SampleStore
from kin_learner.trust import TRUST_PARAMS, TrustedModel
from kin_sim.arm import load_arm
from kin_sim.node import frame_for

# Babbling states.
IDLE, BABBLING, CHECKPOINT, AWAIT_TRANSFER, PAUSED, DONE = "idle", "babbling", "checkpoint", "await_transfer", "paused", "done"


class LearnerNode(Node):
    def __init__(self, context: Context | None = None, name: str = "learner", namespace: str | None = None,
                 **node_kwargs):
        super().__init__(name, context=context, namespace=namespace, **node_kwargs)
        self.arm = load_arm(declare(self, "arm", "configs/arms/two_link.yaml", "arm description YAML"))
        model_name = declare(self, "model", "wnn", "sensorimotor model", choices=tuple(MODEL_PARAMS))
        model_params = self._declare_model_params(model_name)
        self.target_samples = declare(self, "samples", 1000, "own samples to collect (0: no limit)", lo=0, hi=10**9)
        self.eval_every = declare(self, "eval_every", 0, "pause for an evaluation every N own samples (0: never)", lo=0, hi=10**9)
        self.transfer_at = declare(self, "transfer_at", 0, "pause at N own samples until a transferred batch arrives (0: never)", lo=0, hi=10**9)
        self.transfer_timeout = declare(self, "transfer_timeout_s", 300.0, "give up waiting for a transfer after (s)", lo=0.1, hi=1e6)
        self.checkpoint_timeout = declare(self, "checkpoint_timeout_s", 60.0, "resume without an evaluation after (s)", lo=0.1, hi=1e6)
        autostart = declare(self, "autostart", False, "start babbling at once (else wait for ~/start)")
        seed = declare(self, "seed", 0, "seed of goal and noise generators", lo=0, hi=2**31 - 1)
        n_sub = declare(self, "babbling.T", 10, "sub-targets per goal", lo=1, hi=10_000)
        sigma = declare(self, "babbling.sigma", 0.05, "exploration noise std", lo=0.0, hi=10.0)
        ratio = declare(self, "babbling.sigma_delta_ratio", 0.1, "noise walk step / sigma", lo=0.0, hi=10.0)
        p_home = declare(self, "babbling.p_home", 0.0, "probability of a return home per movement", lo=0.0, hi=1.0)
        goals = declare(self, "babbling.goals", "uniform", "goal selection", choices=GOALS)
        regions = declare(self, "babbling.regions", 6, "interest goals: regions per task axis", lo=1, hi=1000)
        window = declare(self, "babbling.window", 12, "interest goals: competences kept per region", lo=2, hi=100_000)
        uniform_share = declare(self, "babbling.uniform_share", 0.2, "interest goals: share of uniform goals", lo=0.0, hi=1.0)
        frontier_candidates = declare(self, "babbling.frontier_candidates", 8, "frontier goals: candidates per movement",
                                      lo=1, hi=10_000)
        frontier_reach = declare(self, "babbling.frontier_reach", 0.2, "frontier goals: distance from the own "
                                 "samples that scores best (m)", lo=1e-6, hi=100.0)
        verify = declare(self, "babbling.verify", 0.0, "share of movements that visit a transferred sample "
                         "no own one has tested yet (needs trust.enabled)", lo=0.0, hi=1.0)
        motor = declare(self, "babbling.motor", 0.0, "share of goal movements replaced by motor "
                        "babbling (uniformly random postures)", lo=0.0, hi=1.0)
        motor_path = declare(self, "babbling.motor_path", "jump", "motor movements: T random postures, or a "
                             "joint line to one", choices=MOTOR_PATHS)
        reply_timeout = declare(self, "reply_timeout_s", 2.0, "simulator reply timeout (s)", lo=0.01, hi=600.0)
        retries = declare(self, "retries", 2, "resends of a command before it counts as lost", lo=0, hi=1000)
        store_path = declare(self, "store", "", "SQLite sample store ('' for none); reopened on restart")
        run_id = declare(self, "run_id", "", "run label stored with every sample")
        self.publish_every = declare(self, "samples_batch", 50, "own samples per samples message", lo=1, hi=10**6)
        self.snapshot_every = declare(self, "snapshot_every", 0, "database snapshot every N own samples (0: at pauses only)", lo=0, hi=10**9)
        period = declare(self, "diagnostics_period", 1.0, "seconds between /diagnostics", lo=0.05, hi=3600.0)
        self.prefetch = declare(self, "prefetch", True, "search ahead for the next command while the simulator "
                                "executes (same results either way)")

        self.robot = self.get_namespace().strip("/") or "arm"
        self.frame_id = frame_for(self.get_namespace(), self.arm.base_frame)
        self.model = make_model(model_name, self.arm.dof, self.arm.limits, **model_params)
        # answer.<key>: the model parameters of the answers to inverse requests (the evaluation),
        # each the same as <model>.<key> unless set; babbling keeps the model's own.
        answer_params = self._declare_params("answer", {k: dataclasses.replace(spec, default=model_params[k])
                                                        for k, spec in MODEL_PARAMS[model_name].items()})
        trusted = declare(self, "trust.enabled", False, "check transferred samples against the robot's own "
                          "(kin_learner.trust): retire the contradicted, inconsistent and superseded")
        if trusted:
            self.model = TrustedModel(self.model, **self._declare_params("trust", TRUST_PARAMS))
        self.answer_model = self.model
        if answer_params != model_params:
            # same database: the answers see every sample (and, with trust, every retirement and
            # the fallback's choice of model) the babbling model has
            self.answer_model = (self.model.answering(**answer_params) if trusted else
                                 make_model(model_name, self.arm.dof, self.arm.limits,
                                            database=self.model.database, **answer_params))
        self.model_name = model_name
        self.counters = Counters("samples", "transferred_inserted", "transfer_batches", "rejected_transferred_rows",
                                 "rejected_transfer_batches", "rejected_requests", "inverse_requests",
                                 "checkpoint_timeouts", "transfer_timeouts", "transfer_batches_ignored", "sim_lost")
        self.store = SampleStore(store_path, run=run_id, robot=self.robot) if store_path else None
        restored = self._restore()
        self._stored_retired = self.model.database.retired_count
        # A resumed learner gets a fresh exploration stream; the data and the model are what persist.
        self.babbler = GoalBabbler.for_arm(self.model, self.arm, seed=seed + restored, n_subtargets=n_sub,
                                           sigma=sigma, sigma_delta_ratio=ratio, p_home=p_home, goals=goals,
                                           regions=regions, window=window, uniform_share=uniform_share,
                                           frontier_candidates=frontier_candidates, frontier_reach=frontier_reach,
                                           verify=verify, motor=motor, motor_path=motor_path)
        if restored:  # the arm is where the last own sample left it, not at a transferred point
            last_own = int(np.flatnonzero(self.model.database.origin == origins.OWN)[-1])
            self.babbler.resume_from(self.model.database.q[last_own], self.model.database.x[last_own],
                                     n_observed=restored)
        self.transfer_applied = self._transfer_already_applied()

        self.lock = LockstepClient(self, self.arm.dof, self.arm.joint_names, on_done=self._on_reply,
                                   on_failed=self._on_lost, timeout_s=reply_timeout, retries=retries,
                                   counters=self.counters)
        self._samples_pub = self.create_publisher(PointCloud2, "samples", qos.SAMPLES)
        self._db_pub = self.create_publisher(PointCloud2, "database", qos.LATCHED)
        self._checkpoint_pub = self.create_publisher(UInt64, "checkpoint", qos.LATCHED)
        self._reply_pub = self.create_publisher(JointTrajectory, "inverse/reply", qos.EVENTS)
        self.create_subscription(PointCloud2, "transferred_samples", self._on_transferred, qos.LATCHED)
        self._request_sub = self.create_subscription(PoseArray, "inverse/request", self._on_request, qos.EVENTS)
        self.create_service(Trigger, "~/start", self._srv_start)
        self.create_service(Trigger, "~/pause", self._srv_pause)
        self.diagnostics = DiagnosticsPublisher(self, self.counters, period, self._status)
        # Rows [this, n) are not on `samples` yet. A restarted learner announces its restored rows
        # again: the dead one may have committed some it never announced, and the evaluator's
        # coverage needs every own row (readers keep each index once). They wait for a reader:
        # `samples` is volatile, and a restarted learner can reach a checkpoint before the
        # evaluator has matched it.
        self._unpublished_from = 0 if restored else len(self.model.database)
        self._restored_unsent = bool(restored)
        self._published_own = self.own_count
        self._checkpoint_done: int | None = None  # the count whose evaluation pause is over
        self._held_transfer: PointCloud2 | None = None
        self._pause_started = 0.0
        self._in_flight = False
        # The first command waits until the simulator link is matched (LockstepClient.linked)
        # and, when evaluations are due, the evaluator's endpoints too (_peers_matched), for at
        # most one reply timeout: then it goes anyway, and the resends and timeouts report a
        # node that is not there as before.
        self._link_wait: tuple[float, Timer] | None = None  # since, retry timer
        self._linked = False
        self.state = IDLE
        self._watchdog = self.create_timer(0.2, self._check_pauses)
        self._publish_snapshot()
        if self.own_count and self._at_checkpoint():
            self._checkpoint_pub.publish(UInt64(data=self.own_count))
        self.get_logger().info(f"{model_name} learner for {self.arm.name}: {len(self.model)} samples"
                               f"{' restored' if restored else ''}, target {self.target_samples}")
        if autostart:
            self.start()

    # -- parameters ---------------------------------------------------------------------------
    def _declare_model_params(self, model_name: str) -> dict:
        return self._declare_params(model_name, MODEL_PARAMS[model_name])

    def _declare_params(self, prefix: str, specs: dict) -> dict:
        """ROS parameters <prefix>.<key> for kin_learner.models.Param specs; their values."""
        out = {}
        for key, spec in specs.items():
            default = spec.default
            if default is None:  # "derive from dof": ROS parameters cannot be None, 0 stands for it
                default = 0
            kw = {}
            if spec.choices:
                kw["choices"] = spec.choices
            elif spec.low is not None or spec.high is not None:
                lo = spec.low if spec.low is not None else -1e300
                hi = spec.high if spec.high is not None else (10**9 if spec.kind is int else 1e300)
                kw.update(lo=0 if spec.nullable else lo, hi=hi)
            value = declare(self, f"{prefix}.{key}", spec.kind(default), spec.doc, **kw)
            out[key] = None if (spec.nullable and value == 0) else value
        return out

    # -- persistence -------------------------------------------------------------------------
    def _restore(self) -> int:
        """Reload every committed sample of this run and robot; returns the own-sample count."""
        if self.store is None:
            return 0
        rows = self.store.load()
        if len(rows["idx"]) == 0:
            return 0
        if isinstance(self.model, TrustedModel):  # the stored decisions, not new checks
            ignored = self.model.load(rows["q"], rows["x"], rows["origin"], json.loads(self.store.note("retired") or "[]"))
            if ignored:
                self.get_logger().warn(f"store note 'retired': {ignored} indices are not transferred rows; ignored")
        else:
            self.model.update_batch(rows["q"], rows["x"], origin=rows["origin"])
        return int(np.count_nonzero(rows["origin"] == origins.OWN))

    def _retired_note(self) -> tuple[str, str] | None:
        """The store note of retired samples, if it changed since last stored: written in the
        same transaction as the rows that changed it, so a restart restores the samples and
        the decisions together."""
        db = self.model.database
        if db.retired_count == self._stored_retired:
            return None
        self._stored_retired = db.retired_count
        return "retired", json.dumps(np.flatnonzero(db.retired).tolist())

    def _transfer_already_applied(self) -> bool:
        """Over already (after a restart): transferred samples are stored, or the store notes
        that the transfer was given up or abandoned without any."""
        if self.store is not None and self.store.note("transfer") is not None:
            return True
        return bool(np.any(self.model.database.origin == origins.TRANSFERRED)) if len(self.model.database) else False

    def _transfer_over(self, why: str) -> None:
        """No transfer will be applied in this run; remembered across restarts."""
        self.transfer_applied = True
        if self.store is not None:
            self.store.set_note("transfer", f"{why} at {self.own_count} own samples")

    @property
    def own_count(self) -> int:
        return self.model.database.own_count

    # -- babbling loop ---------------------------------------------------------------------------
    def start(self) -> None:
        if self.state in (IDLE, PAUSED):
            self._continue()

    def _finished(self) -> bool:
        return bool(self.target_samples) and self.own_count >= self.target_samples

    def _must_stop(self) -> bool:
        return (self._at_checkpoint() and self._checkpoint_done != self.own_count) or self._at_transfer() \
            or self._finished()

    def _continue(self) -> None:
        """Babble on from the current sample count, stopping where it asks to: first the
        evaluation (also after a restart or a pause right there: the evaluator answers repeats),
        then the transfer, then the end."""
        self.state = BABBLING
        if self._at_checkpoint() and self._checkpoint_done != self.own_count:
            self._enter_checkpoint()
        elif self._at_transfer():
            self._enter_transfer_wait()
        elif self._finished():
            self._finish()
        else:
            self._next()

    def _next(self) -> None:
        """Send the next command (one in flight at a time)."""
        if self.state != BABBLING or self._in_flight:
            return
        if self._finished():
            self._finish()
            return
        if not self._linked and not self._link_ready():
            return
        self._in_flight = True
        self.lock.send(self.babbler.next_command())

    def _link_ready(self) -> bool:
        """Whether the first command may go; if not, _next is called again shortly."""
        if self._link_wait is None:
            self._link_wait = (time.monotonic(), self.create_timer(0.005, self._link_tick))
        since, timer = self._link_wait
        if (self.lock.linked() and self._peers_matched()) or time.monotonic() - since > self.lock.timeout_s:
            self._linked = True
            timer.cancel()  # not destroyed: this may be its own callback
        return self._linked

    def _link_tick(self) -> None:
        if self._link_wait is None:  # a tick queued before its timer was cancelled
            return
        if self.state == BABBLING:
            self._next()
        else:  # paused while waiting: wait afresh (a new deadline) when babbling resumes
            self._link_wait[1].cancel()
            self._link_wait = None

    def _peers_matched(self) -> bool:
        """With evaluations due, the evaluator's readers of `samples`, `checkpoint` and
        `inverse/reply` and its writer of `inverse/request` are matched. All are volatile but
        the checkpoint: rows or a reply sent before a reader matched were lost (an evaluation
        without coverage, or one waiting 10 s for its request to be sent again). A learner with
        evaluations due and no evaluator starts one reply timeout late (and then waits at its
        first checkpoint for checkpoint_timeout_s, as before)."""
        if not self.eval_every:
            return True
        return (self._samples_pub.get_subscription_count() > 0 and self._checkpoint_pub.get_subscription_count() > 0
                and self._reply_pub.get_subscription_count() > 0 and self._request_sub.get_publisher_count() > 0)

    def _on_reply(self, tag: int, q_cmd: np.ndarray, q_reached: np.ndarray, x: np.ndarray) -> None:
        self._in_flight = False
        added_at = self.own_count
        index = self.babbler.observe(q_reached, x)
        self.counters.inc("samples")
        # Keep the simulator busy while this sample is stored and published (unless babbling
        # must stop here): the next command only needs the model, which is already updated.
        pipelined = self.state == BABBLING and not self._must_stop()
        if pipelined:
            self._next()
        if self.store is not None:
            note = self._retired_note()
            if note is None:
                self.store.append(index, q_reached, x, origins.OWN, added_at)
            else:
                self.store.append_batch([index], q_reached[None], x[None], origins.OWN, added_at, note=note)
        n = self.own_count
        if n - self._published_own >= self.publish_every:
            self._publish_new_rows()
        if self.snapshot_every and n % self.snapshot_every == 0:
            self._publish_snapshot()
        if self.state == BABBLING and not pipelined:
            self._continue()
        elif pipelined and self.prefetch:  # the simulator is busy: search ahead for the command after this one
            self.babbler.prefetch()

    def _at_checkpoint(self) -> bool:
        """An evaluation point: every eval_every own samples, and the last sample."""
        n = self.own_count
        if not self.eval_every or n == 0:
            return False
        return n % self.eval_every == 0 or bool(self.target_samples and n >= self.target_samples)

    def _at_transfer(self) -> bool:
        return bool(self.transfer_at) and self.own_count == self.transfer_at and not self.transfer_applied

    def _enter_checkpoint(self) -> None:
        self.state = CHECKPOINT
        self._pause_started = time.monotonic()
        self._publish_new_rows()
        self._publish_snapshot()
        self._checkpoint_pub.publish(UInt64(data=self.own_count))

    def _enter_transfer_wait(self) -> None:
        self.state = AWAIT_TRANSFER
        self._pause_started = time.monotonic()
        self._publish_new_rows()
        self._publish_snapshot()
        self.get_logger().info(f"paused at {self.own_count} samples for the transfer")
        held, self._held_transfer = self._held_transfer, None
        if held is not None:  # it came early (e.g. during the evaluation here): apply it now
            self._apply_transfer(held)

    def _resume(self) -> None:
        """Leave a pause (evaluation answered or timed out, transfer applied or given up)."""
        if self.state == CHECKPOINT:
            self._checkpoint_done = self.own_count
        self._continue()

    def _finish(self) -> None:
        if self.state != DONE:
            self.state = DONE
            self._publish_new_rows()
            self._publish_snapshot()
            if not self._at_checkpoint():  # without evaluations the count still says "done"
                self._checkpoint_pub.publish(UInt64(data=self.own_count))
            self.get_logger().info(f"done: {self.own_count} own samples, {len(self.model)} in all")

    def _check_pauses(self) -> None:
        waited = time.monotonic() - self._pause_started
        if self.state == CHECKPOINT and waited > self.checkpoint_timeout:
            self.counters.inc("checkpoint_timeouts")
            self.get_logger().warn(f"no evaluation within {self.checkpoint_timeout:.0f} s at {self.own_count} samples; resuming")
            self._resume()
        elif self.state == AWAIT_TRANSFER and waited > self.transfer_timeout:
            self.counters.inc("transfer_timeouts")
            self.get_logger().warn(f"no transfer within {self.transfer_timeout:.0f} s; learning on alone")
            self._transfer_over("given up")  # do not wait again, nor apply a late batch
            self._resume()

    def _on_lost(self, tag: int, q: np.ndarray) -> None:
        # The simulator did not answer after the retries: report it, keep asking (it may restart).
        self.counters.inc("sim_lost")
        self.get_logger().warn("simulator not answering; will keep retrying", throttle_duration_sec=5.0)
        self._in_flight = False
        if self.state == BABBLING:
            self._next()

    # -- publication ---------------------------------------------------------------------------
    def _batch(self, start: int = 0) -> SampleBatch:
        db = self.model.database
        return SampleBatch(q=db.q[start:], x=db.x[start:], index=np.arange(start, len(db)), origin=db.origin[start:])

    def _publish_new_rows(self) -> None:
        if self._restored_unsent:
            if self._samples_pub.get_subscription_count() == 0:
                return
            self._restored_unsent = False
        if self._unpublished_from < len(self.model.database):
            self._samples_pub.publish(to_cloud(self._batch(self._unpublished_from), self.frame_id,
                                               self.get_clock().now().to_msg()))
            self._unpublished_from = len(self.model.database)
            self._published_own = self.own_count

    def _publish_snapshot(self) -> None:
        self._db_pub.publish(to_cloud(self._batch(0), self.frame_id, self.get_clock().now().to_msg()))

    # -- inputs ----------------------------------------------------------------------------------
    def _on_transferred(self, msg: PointCloud2) -> None:
        if self.transfer_applied:
            self.counters.inc("transfer_batches_ignored")
            return  # latched batches are re-delivered on reconnect; apply once
        if self.transfer_at and self.state != AWAIT_TRANSFER:
            # Early (the transfer node can finish while the evaluation at T_guided is running):
            # held and applied exactly when babbling reaches its transfer pause.
            self._held_transfer = msg
            return
        self._apply_transfer(msg)

    def _apply_transfer(self, msg: PointCloud2) -> None:
        try:
            batch = from_cloud(msg, dof=self.arm.dof)
        except CloudError as e:
            self.counters.inc("rejected_transfer_batches")
            self.get_logger().warn(f"transferred batch rejected: {e}", throttle_duration_sec=1.0)
            return
        if len(batch) == 0:  # a well-formed empty batch is the transfer node's "abandoned" signal
            self.get_logger().warn(f"transfer abandoned by the transfer node ({msg.header.frame_id})")
            self._transfer_over("abandoned")
            if self.state == AWAIT_TRANSFER:
                self._resume()
            return
        ok = np.all(np.isfinite(batch.q) & (np.abs(batch.q) < MAX_ABS), axis=1) \
            & np.all(np.isfinite(batch.x) & (np.abs(batch.x) < MAX_ABS), axis=1)
        self.counters.inc("rejected_transferred_rows", int(np.count_nonzero(~ok)))
        if not np.any(ok):  # nothing usable: not a transfer, keep waiting for a real one
            self.counters.inc("rejected_transfer_batches")
            self.get_logger().warn("transferred batch rejected: no valid rows", throttle_duration_sec=1.0)
            return
        q, x = batch.q[ok], batch.x[ok]
        added_at = self.own_count
        idx = self.model.update_batch(q, x, origin=origins.TRANSFERRED)
        if self.store is not None and len(idx):
            self.store.append_batch(idx, q, x, np.full(len(idx), origins.TRANSFERRED), np.full(len(idx), added_at),
                                    note=self._retired_note())
        self.transfer_applied = True
        self.counters.inc("transferred_inserted", len(idx))
        self.counters.inc("transfer_batches")
        self.get_logger().info(f"inserted {len(idx)} transferred samples at {self.own_count} own samples"
                               f" ({self.model.database.retired_count} retired on arrival)")
        self._publish_new_rows()
        self._publish_snapshot()
        if self.state == AWAIT_TRANSFER:
            self._resume()

    def _on_request(self, msg: PoseArray) -> None:
        goals = np.array([[p.position.x, p.position.y] for p in msg.poses], dtype=float).reshape(-1, 2)
        # Finite but absurd goals (|x| ~ 1e308) would overflow every distance to inf.
        if goals.shape[0] == 0 or not np.all(np.isfinite(goals)) or np.any(np.abs(goals) > MAX_ABS):
            self.counters.inc("rejected_requests")
            self.get_logger().warn("inverse request with no goals or non-finite goals rejected", throttle_duration_sec=1.0)
            return
        self.counters.inc("inverse_requests")
        if self.model.database.live_count == 0:  # not seeded yet: the babbler's first answer is home too
            q = np.tile(self.arm.home, (goals.shape[0], 1))
        else:
            q = self.answer_model.inverse_batch(goals)
        reply = JointTrajectory(joint_names=list(self.arm.joint_names),
                                points=[JointTrajectoryPoint(positions=row.tolist()) for row in q])
        reply.header.stamp = msg.header.stamp
        reply.header.frame_id = str(self.own_count)  # the sample count the answers stand at
        self._reply_pub.publish(reply)
        if self.state == CHECKPOINT:
            self._resume()

    def _srv_start(self, request, response):
        # Idempotent, done included: a caller whose first reply was lost asks again, and by
        # then the learner may have finished the run that first call started.
        if self.state != DONE:
            self.start()
        response.success, response.message = True, f"{self.state} at {self.own_count} samples"
        return response

    def _srv_pause(self, request, response):
        if self.state in (BABBLING, IDLE):
            self.state = PAUSED
        response.success, response.message = True, f"{self.state} at {self.own_count} samples"
        return response

    def _status(self):
        level = DiagnosticStatus.WARN if self.counters["sim_lost"] else DiagnosticStatus.OK
        db = self.model.database
        values = {"own_samples": self.own_count, "samples_total": len(self.model),
                  "retired_samples": db.retired_count,
                  "model": self.model_name, "state": self.state,
                  "prefetch_hits": db.prefetch_hits, "prefetch_misses": db.prefetch_misses}
        if isinstance(self.model, TrustedModel) and self.model.own_model is not None:
            values["goals_answered_own"] = self.model.answered_own  # trust.fallback: own; babbling and evaluation goals
        return level, self.state, values

    def close(self) -> None:
        if self.store is not None:
            self.store.close()
        own = getattr(self.model, "own_model", None)  # trust.fallback: own keeps a second database
        for db in (self.model.database, None if own is None else own.database):
            if db is not None and hasattr(db, "close"):
                db.close()


def main(argv: list[str] | None = None) -> int:
    return run_node(lambda ctx: LearnerNode(context=ctx), argv)


if __name__ == "__main__":
    raise SystemExit(main())

