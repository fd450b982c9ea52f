"""Simulator node: one arm in its own PyBullet world, answering each joint command with the
reached joint state and end-effector position, stamped with the command's stamp (lockstep).

Topics (relative, so `-r __ns:=/target` puts them under the robot's namespace):
  sub joint_command  sensor_msgs/JointState      positions in rad
  pub joint_states   sensor_msgs/JointState      reached positions, header.stamp = command's
  pub end_effector   geometry_msgs/PointStamped  reached (x, y, 0) in frame <ns>/<base_frame>
  pub /diagnostics   counts of commands, clamped, rejected_* inputs
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
from geometry_msgs.msg import PointStamped
from rclpy.context import Context
from rclpy.node import Node
from sensor_msgs.msg import JointState

from kin_common import qos
from kin_common.diagnostics import Counters, DiagnosticsPublisher
from kin_common.params import declare
from kin_common.runner import run_node
from kin_sim.arm import load_arm
from kin_sim.world import MODES, ArmWorld

REPLY_CACHE = 256  # recent replies kept for resent commands


def frame_for(namespace: str, base_frame: str) -> str:
    ns = namespace.strip("/")
    return f"{ns}/{base_frame}" if ns else base_frame


class CommandCheck:
    """Validation of one incoming command, kept apart from the node so it is unit-testable.

    Returns (q or None, reason): a rejected command has q None and reason the counter name.
    """

    def __init__(self, joint_names: tuple[str, ...], lower: np.ndarray, upper: np.ndarray):
        self.names, self.lower, self.upper = joint_names, lower, upper

    def __call__(self, names: list[str], positions) -> tuple[np.ndarray | None, str]:
        d = len(self.names)
        if len(positions) != d:
            return None, "rejected_wrong_size"
        q = np.asarray(positions, dtype=float)
        if names:
            if len(names) != d or set(names) != set(self.names):
                return None, "rejected_wrong_names"
            order = [list(names).index(n) for n in self.names]
            q = q[order]
        if not np.all(np.isfinite(q)):
            return None, "rejected_non_finite"
        clipped = np.clip(q, self.lower, self.upper)
        return clipped, ("clamped" if np.any(clipped != q) else "ok")


class SimulatorNode(Node):
    def __init__(self, context: Context | None = None, name: str = "sim", namespace: str | None = None,
                 **node_kwargs):
        super().__init__(name, context=context, namespace=namespace, **node_kwargs)
        arm_path = declare(self, "arm", "configs/arms/two_link.yaml", "arm description YAML")
        mode = declare(self, "mode", "kinematic", "kinematic: set joints exactly; dynamic: position control", choices=MODES)
        noise = declare(self, "noise_std", 0.0, "Gaussian end-effector sensor noise (m)", lo=0.0, hi=1.0)
        seed = declare(self, "seed", 0, "seed of the sensor-noise generator", lo=0, hi=2**31 - 1)
        time_step = declare(self, "time_step", 1.0 / 240.0, "physics step (s), dynamic mode", lo=1e-4, hi=0.1)
        max_steps = declare(self, "max_steps", 2000, "step cap per command, dynamic mode", lo=1, hi=1_000_000)
        period = declare(self, "diagnostics_period", 1.0, "seconds between /diagnostics", lo=0.05, hi=3600.0)
        self.arm = load_arm(arm_path)
        self.world = ArmWorld(self.arm, mode=mode, noise_std=noise, seed=seed, time_step=time_step, max_steps=max_steps)
        self.check = CommandCheck(self.arm.joint_names, self.arm.lower, self.arm.upper)
        self.frame_id = frame_for(self.get_namespace(), self.arm.base_frame)
        self.counters = Counters("commands", "clamped", "rejected_wrong_size", "rejected_wrong_names",
                                 "rejected_non_finite", "unsettled", "repeats_answered")
        # (stamp, command) -> replies: a client's resend of a command is answered again without
        # executing it twice (sensor noise and dynamic state would otherwise depend on retries).
        self._replies: OrderedDict[tuple, tuple[JointState, PointStamped]] = OrderedDict()
        self._state_pub = self.create_publisher(JointState, "joint_states", qos.COMMAND)
        self._ee_pub = self.create_publisher(PointStamped, "end_effector", qos.COMMAND)
        self.create_subscription(JointState, "joint_command", self._on_command, qos.COMMAND)
        self.diagnostics = DiagnosticsPublisher(self, self.counters, period, self._status)
        self.get_logger().info(f"{self.arm.name} ({self.arm.dof} joints, {mode}) on {self.get_namespace()}")

    def _status(self):
        rejected = sum(v for k, v in self.counters.as_dict().items() if k.startswith("rejected"))
        level = b"\x01" if rejected else b"\x00"
        return level, f"{rejected} rejected commands" if rejected else "ok", {"arm": self.arm.name, "mode": self.world.mode}

    def _on_command(self, msg: JointState) -> None:
        stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        key = (stamp, tuple(msg.name), tuple(msg.position)) if stamp != (0, 0) else None  # unstamped: never a repeat
        cached = self._replies.get(key) if key is not None else None
        if cached is not None:
            self.counters.inc("repeats_answered")
            self._ee_pub.publish(cached[1])
            self._state_pub.publish(cached[0])
            return
        q, verdict = self.check(list(msg.name), msg.position)
        if q is None:
            self.counters.inc(verdict)
            self.get_logger().warn(f"joint_command {verdict.replace('_', ' ')}: {len(msg.position)} positions"
                                   f" (expected {self.arm.dof}: {', '.join(self.arm.joint_names)})",
                                   throttle_duration_sec=1.0)
            return
        if verdict == "clamped":
            self.counters.inc("clamped")
        reading = self.world.execute(q)
        if not reading.settled:
            self.counters.inc("unsettled")
        self.counters.inc("commands")
        state = JointState(name=list(self.arm.joint_names), position=reading.q.tolist())
        state.header.stamp = msg.header.stamp
        state.header.frame_id = self.frame_id
        ee = PointStamped()
        ee.header = state.header
        ee.point.x, ee.point.y, ee.point.z = float(reading.x[0]), float(reading.x[1]), 0.0
        if key is not None:
            self._replies[key] = (state, ee)
            if len(self._replies) > REPLY_CACHE:
                self._replies.popitem(last=False)
        self._ee_pub.publish(ee)
        self._state_pub.publish(state)

    def close(self) -> None:
        self.world.close()


def main(argv: list[str] | None = None) -> int:
    return run_node(lambda ctx: SimulatorNode(context=ctx), argv)


if __name__ == "__main__":
    raise SystemExit(main())


