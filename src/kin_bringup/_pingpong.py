"""Bare rclpy ping-pong with the simulator's message pattern, for bench/bench_graph.py.

Echo (run as a process): `python -m kin_bringup._pingpong [--executor single|events] [--ros-args ...]`
  sub joint_command  sensor_msgs/JointState      (kin_common.qos.COMMAND)
  pub end_effector   geometry_msgs/PointStamped  header copied from the command, published first
  pub joint_states   sensor_msgs/JointState      names/positions/header copied from the command
No PyBullet, no validation: it answers each command at once, so a round trip through it is the
floor a lockstep simulator can reach with rclpy + Fast DDS on this machine.

PingClient (used in-process by the bench): publishes a stamped 3-position JointState, waits for
the joint_states + end_effector replies carrying the same stamp, then sends the next one (one
message in flight). It is callback-driven, so it is spun by whichever executor the caller picks.
"""

from __future__ import annotations

import argparse
import sys
import time

import rclpy
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from sensor_msgs.msg import JointState

from kin_common import qos, runner


def make_executor(kind: str, context: Context):
    """The node processes' executor choice (kin_common.runner), under this bench's short names."""
    return runner.make_executor(context, {"single": "single_threaded"}.get(kind, kind))


class Echo(Node):
    def __init__(self, context: Context | None = None, name: str = "pingpong_echo"):
        super().__init__(name, context=context)
        self._state_pub = self.create_publisher(JointState, "joint_states", qos.COMMAND)
        self._ee_pub = self.create_publisher(PointStamped, "end_effector", qos.COMMAND)
        self.create_subscription(JointState, "joint_command", self._on_command, qos.COMMAND)
        self.count = 0

    def _on_command(self, msg: JointState) -> None:
        self.count += 1
        state = JointState(name=list(msg.name), position=msg.position)
        state.header.stamp = msg.header.stamp
        state.header.frame_id = "base"
        ee = PointStamped()
        ee.header = state.header
        p = msg.position
        ee.point.x, ee.point.y, ee.point.z = float(p[0]), float(p[1]), 0.0
        self._ee_pub.publish(ee)  # same order as kin_sim.node
        self._state_pub.publish(state)


class PingClient(Node):
    """One command in flight; `run(executor, n)` returns per-round-trip latencies (s)."""

    def __init__(self, context: Context | None = None, name: str = "pingpong_client",
                 joint_names: tuple[str, ...] = ("joint0", "joint1", "joint2"), timeout_s: float = 0.5):
        super().__init__(name, context=context)
        self._pub = self.create_publisher(JointState, "joint_command", qos.COMMAND)
        self.create_subscription(JointState, "joint_states", self._on_state, qos.COMMAND)
        self.create_subscription(PointStamped, "end_effector", self._on_ee, qos.COMMAND)
        self.joint_names = list(joint_names)
        self.timeout_s = timeout_s
        self._want: tuple[int, int] | None = None
        self._got = 0
        self._sent = 0.0
        self._last_ns = 0
        self._left = 0
        self.latencies: list[float] = []
        self.resends = 0

    def ready(self) -> bool:
        return (self._pub.get_subscription_count() > 0 and self.count_publishers("joint_states") > 0
                and self.count_publishers("end_effector") > 0)

    def _send(self) -> None:
        ns = max(time.time_ns(), self._last_ns + 1)
        self._last_ns = ns
        stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        self._want, self._got = (stamp.sec, stamp.nanosec), 0
        msg = JointState(name=self.joint_names, position=[0.1, 0.2, 0.3])
        msg.header.stamp = stamp
        self._sent = time.perf_counter()
        self._pub.publish(msg)

    def _reply(self, stamp, bit: int) -> None:
        if (stamp.sec, stamp.nanosec) != self._want:
            return
        self._got |= bit
        if self._got == 3:
            self.latencies.append(time.perf_counter() - self._sent)
            self._want = None
            self._left -= 1
            if self._left > 0:
                self._send()

    def _on_state(self, msg: JointState) -> None:
        self._reply(msg.header.stamp, 1)

    def _on_ee(self, msg: PointStamped) -> None:
        self._reply(msg.header.stamp, 2)

    def run(self, executor, n: int, deadline_s: float = 60.0) -> list[float]:
        self.latencies, self._left = [], n
        self._send()
        end = time.monotonic() + deadline_s
        while self._left > 0:
            if time.monotonic() > end:
                raise TimeoutError(f"ping-pong: {n - self._left}/{n} round trips within {deadline_s} s")
            executor.spin_once(timeout_sec=0.05)
            if self._want is not None and time.perf_counter() - self._sent > self.timeout_s:
                self.resends += 1  # lost before discovery completed: send afresh
                self._send()
        return self.latencies


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    ap = argparse.ArgumentParser(prog="kin_bringup._pingpong")
    ap.add_argument("--executor", choices=("single", "events"), default="single")
    opts = ap.parse_args(rclpy.utilities.remove_ros_args(argv)[1:])
    context = Context()
    rclpy.init(args=argv, context=context)
    node = Echo(context=context)
    executor = make_executor(opts.executor, context)
    executor.add_node(node)
    try:
        # EventsExecutor.spin() in rclpy 7.1.6 never ran a callback here; spin_once in a loop works.
        while context.ok():
            executor.spin_once(timeout_sec=0.2)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        if context.ok():
            context.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
