"""Evaluator node: at every learner checkpoint, asks the learner for its inverse answers on the
fixed test grid, executes each answer in its own PyBullet world of the same arm (the reached
position is measured, never taken from the model) and publishes the result.

Topics (relative to the robot namespace <r>):
  sub checkpoint        std_msgs/UInt64     the learner paused at this own-sample count (latched)
  pub inverse/request   PoseArray           the grid goals; sub inverse/reply JointTrajectory
  sub samples           PointCloud2         the learner's new rows; the own ones (origin 0) give coverage
  pub evaluation        DiagnosticStatus    samples, reaching_rate, mean_error_m, threshold_m, model,
                                            coverage (share of the reachable 5 mm cells within 2 cm of
                                            the first `samples` own samples; nan if some were missed)
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose, PoseArray
from rclpy.context import Context
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import UInt64
from trajectory_msgs.msg import JointTrajectory

from kin_common import origins, qos
from kin_common.cloud import CloudError, from_cloud
from kin_common.diagnostics import Counters, DiagnosticsPublisher
from kin_common.errors import ConfigError
from kin_common.params import declare
from kin_common.runner import run_node
from kin_eval.coverage import coverage_cells, coverage_of_cells
from kin_eval.grid import load_grid, test_grid
from kin_eval.metrics import Evaluation, evaluate
from kin_sim.arm import load_arm
from kin_sim.node import frame_for
from kin_sim.world import ArmWorld


def evaluation_status(ev: Evaluation, name: str) -> DiagnosticStatus:
    values = [KeyValue(key=k, value=repr(v) if isinstance(v, float) else str(v)) for k, v in ev.to_dict().items()]
    return DiagnosticStatus(level=DiagnosticStatus.OK, name=name, hardware_id=ev.model,
                            message=f"{ev.reaching_rate:.3f} reached at {ev.samples} samples", values=values)


def evaluation_from_status(st: DiagnosticStatus) -> Evaluation:
    return Evaluation.from_dict({kv.key: kv.value for kv in st.values})


class EvaluatorNode(Node):
    def __init__(self, context: Context | None = None, name: str = "evaluator", namespace: str | None = None,
                 **node_kwargs):
        super().__init__(name, context=context, namespace=namespace, **node_kwargs)
        self.arm = load_arm(declare(self, "arm", "configs/arms/two_link.yaml", "arm description YAML"))
        grid_file = declare(self, "grid_file", "", "test grid CSV (kin_eval.grid.save_grid); '' builds one")
        count = declare(self, "grid_count", 100, "goals in a built grid", lo=4, hi=10_000)
        self.threshold = declare(self, "threshold_m", 0.01, "reaching threshold (m)", lo=1e-6, hi=1.0)
        self.label = declare(self, "model_label", "", "model name reported with each evaluation")
        self.reply_timeout = declare(self, "reply_timeout_s", 10.0, "inverse reply timeout (s)", lo=0.01, hi=600.0)
        self.retries = declare(self, "retries", 3, "request resends before giving up", lo=0, hi=1000)
        period = declare(self, "diagnostics_period", 1.0, "seconds between /diagnostics", lo=0.05, hi=3600.0)
        self.samples_wait = declare(self, "samples_wait_s", 5.0, "hold an evaluation this long for own samples still "
                                    "in transit (then its coverage is nan)", lo=0.0, hi=600.0)
        if grid_file:
            try:
                arm_name, self.goals = load_grid(grid_file)
            except (OSError, ValueError, KeyError) as e:
                raise ConfigError("grid_file", grid_file, f"a readable grid CSV ({e})") from None
            if arm_name != self.arm.name:
                raise ConfigError("grid_file", grid_file, f"a grid of arm {self.arm.name!r}, not {arm_name!r}")
        else:
            self.goals = test_grid(self.arm, count)
        self.cells = coverage_cells(self.arm)  # from the arm, not from the test grid
        self._own_index: list[np.ndarray] = []  # own samples received: database index ...
        self._own_cell: list[np.ndarray] = []  # ... and coverage cell (-1: off the raster)
        self._own_fresh = False  # rows arrived since the lists were last put in index order
        self.world = ArmWorld(self.arm, mode="kinematic")
        self.frame_id = frame_for(self.get_namespace(), self.arm.base_frame)
        self.counters = Counters("evaluations", "rejected_replies", "replies_unmatched", "request_timeouts", "gave_up",
                                 "stale_replies", "rejected_sample_clouds", "coverage_incomplete")
        self.evaluations: list[Evaluation] = []
        self._request_pub = self.create_publisher(PoseArray, "inverse/request", qos.EVENTS)
        self._eval_pub = self.create_publisher(DiagnosticStatus, "evaluation", qos.RESULTS)
        self.create_subscription(JointTrajectory, "inverse/reply", self._on_reply, qos.EVENTS)
        # samples before checkpoint: the orchestrator starts babbling once checkpoint has a reader
        self.create_subscription(PointCloud2, "samples", self._on_samples, qos.SAMPLES)
        self.create_subscription(UInt64, "checkpoint", self._on_checkpoint, qos.LATCHED)
        self._held: list[tuple[Evaluation, float]] = []  # evaluations waiting for own samples, deadline
        self.diagnostics = DiagnosticsPublisher(self, self.counters, period)
        self._done_counts: set[int] = set()
        self._pending: tuple[tuple[int, int], int, float, int] | None = None  # stamp, samples, sent, tries
        self._unsent: PoseArray | None = None  # the pending request, held until a learner is matched
        self._queue: list[int] = []
        self._last_ns = 0
        self.create_timer(0.1, self._check_timeout)
        self.get_logger().info(f"{len(self.goals)} test goals for {self.arm.name}")

    def _on_samples(self, msg: PointCloud2) -> None:
        try:
            batch = from_cloud(msg, self.arm.dof)
        except CloudError as e:
            self.counters.inc("rejected_sample_clouds")
            self.get_logger().warn(f"samples cloud rejected: {e}", throttle_duration_sec=1.0)
            return
        own = batch.origin == origins.OWN
        self._own_index.append(batch.index[own])
        self._own_cell.append(self.cells.cell_ids(batch.x[own]))
        self._own_fresh = True
        self._release_held()

    def _own_cells(self) -> np.ndarray:
        """Cells of the own samples received, in index order, each sample once (a restarted
        learner may send rows again)."""
        if self._own_fresh:
            index, first = np.unique(np.concatenate(self._own_index), return_index=True)
            self._own_index, self._own_cell = [index], [np.concatenate(self._own_cell)[first]]
            self._own_fresh = False
        return self._own_cell[0] if self._own_cell else np.empty(0, dtype=np.int64)

    def coverage_at(self, samples: int) -> float:
        """Coverage of the first `samples` own samples (by database index); NaN if fewer arrived."""
        cell = self._own_cells()
        if len(cell) < samples:
            self.counters.inc("coverage_incomplete")
            self.get_logger().warn(f"coverage at {samples} samples: only {len(cell)} own samples received; nan")
            return float("nan")
        return coverage_of_cells(self.cells, cell[:samples])

    def _on_checkpoint(self, msg: UInt64) -> None:
        # Every checkpoint gets a request, even one already evaluated: a learner restarted at an
        # evaluation point waits for it. Only new sample counts are published as evaluations.
        n = int(msg.data)
        if n in self._queue or (self._pending and self._pending[1] == n):
            return
        self._queue.append(n)
        self._send_next()

    def _send_next(self) -> None:
        if self._pending is None and self._queue:
            self._request(self._queue.pop(0), tries=1)

    def _request(self, samples: int, tries: int, stamp: tuple[int, int] | None = None) -> None:
        """Ask for the answers at `samples`; a retry keeps the stamp of the first try, so that a
        late reply to it (a loaded machine) still counts instead of being dropped as unmatched."""
        if stamp is None:
            ns = max(self.get_clock().now().nanoseconds, self._last_ns + 1)
            self._last_ns = ns
            stamp = (ns // 1_000_000_000, ns % 1_000_000_000)
        msg = PoseArray(poses=[Pose() for _ in range(len(self.goals))])
        for pose, (x, y) in zip(msg.poses, self.goals, strict=True):
            pose.position.x, pose.position.y = float(x), float(y)
            pose.orientation.w = 1.0
        msg.header.stamp = Time(sec=stamp[0], nanosec=stamp[1])
        msg.header.frame_id = self.frame_id
        self._pending = ((msg.header.stamp.sec, msg.header.stamp.nanosec), samples, time.monotonic(), tries)
        if self._request_pub.get_subscription_count() == 0:
            # No learner matched yet (a checkpoint is latched and can arrive first): a request
            # published now is lost and waits a whole reply timeout. _check_timeout sends it
            # as soon as the learner's reader is matched.
            self._unsent = msg
            return
        self._unsent = None
        self._request_pub.publish(msg)

    def _on_reply(self, msg: JointTrajectory) -> None:
        if self._pending is None or (msg.header.stamp.sec, msg.header.stamp.nanosec) != self._pending[0]:
            self.counters.inc("replies_unmatched")
            return
        if len(msg.points) != len(self.goals) or any(len(p.positions) != self.arm.dof for p in msg.points):
            q = np.empty((len(msg.points), 0))  # ragged or wrong-sized: rejected below, never stacked
        else:
            q = np.array([p.positions for p in msg.points], dtype=float).reshape(len(self.goals), self.arm.dof)
        if q.shape != (len(self.goals), self.arm.dof):
            self.counters.inc("rejected_replies")
            self.get_logger().warn(f"inverse reply of shape {q.shape} rejected (expected {(len(self.goals), self.arm.dof)})",
                                   throttle_duration_sec=1.0)
            return
        fid = msg.header.frame_id
        asked = self._pending[1]
        self._pending = None
        if fid.isascii() and fid.isdigit() and len(fid) <= 18 and int(fid) != asked:
            # The learner answered from another sample count (it had resumed without us): not an
            # evaluation at the checkpoint, so none is published rather than one mislabelled.
            self.counters.inc("stale_replies")
            self.get_logger().warn(f"inverse reply from {fid} samples for the checkpoint at {asked}; dropped")
            self._send_next()
            return
        samples = asked
        if samples in self._done_counts:  # a repeat for a restarted learner: answered, not re-published
            self._send_next()
            return
        reached = np.full((len(self.goals), 2), np.nan)
        for i, qi in enumerate(q):
            if np.all(np.isfinite(qi)):  # a non-finite answer counts as a goal not reached
                reached[i] = self.world.execute(self.arm.clip(qi)).x
        ev = evaluate(self.goals, reached, samples=samples, model=self.label or "model", threshold_m=self.threshold)
        self._done_counts.add(samples)
        # The rows up to the checkpoint were published before it, but on another topic: they may
        # still be in transit (a big cloud after a transfer). Evaluations leave in order.
        # Nobody publishing samples (an evaluator on its own): nothing to wait for.
        wait = self.samples_wait if self.count_publishers("samples") else 0.0
        self._held.append((ev, time.monotonic() + wait))
        self._release_held()
        self._send_next()

    def _release_held(self) -> None:
        while self._held:
            ev, deadline = self._held[0]
            if len(self._own_cells()) < ev.samples and time.monotonic() < deadline:
                return
            self._held.pop(0)
            ev = dataclasses.replace(ev, coverage=self.coverage_at(ev.samples))
            self.evaluations.append(ev)
            self.counters.inc("evaluations")
            self._eval_pub.publish(evaluation_status(ev, self.get_fully_qualified_name()))

    def _check_timeout(self) -> None:
        self._release_held()
        if self._unsent is not None and self._pending is not None and self._request_pub.get_subscription_count():
            msg, self._unsent = self._unsent, None
            stamp, samples, _, tries = self._pending
            self._pending = (stamp, samples, time.monotonic(), tries)  # its reply timeout starts now
            self._request_pub.publish(msg)
            return
        if self._pending is None or time.monotonic() - self._pending[2] < self.reply_timeout:
            return
        self.counters.inc("request_timeouts")
        stamp, samples, _, tries = self._pending
        if tries <= self.retries:
            self._request(samples, tries + 1, stamp)
        else:
            self.counters.inc("gave_up")
            self.get_logger().warn(f"no inverse reply for the evaluation at {samples} samples; skipped")
            self._pending = self._unsent = None
            self._send_next()

    def close(self) -> None:
        self.world.close()


def main(argv: list[str] | None = None) -> int:
    return run_node(lambda ctx: EvaluatorNode(context=ctx), argv)


if __name__ == "__main__":
    raise SystemExit(main())
