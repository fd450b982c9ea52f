"""Test harness for in-process ROS graphs: an explicit Context per test, an executor, and
`spin_until(predicate, timeout)` so tests wait on conditions with deadlines, never on sleeps."""

from __future__ import annotations

import time
from collections.abc import Callable

import rclpy
from geometry_msgs.msg import PointStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState

from kin_common import qos
from kin_common.runner import shut_down


class RosHarness:
    def __init__(self, domain_id: int):
        self.domain_id = domain_id
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.executor = SingleThreadedExecutor(context=self.context)
        self._nodes: list[Node] = []

    def node(self, name: str, namespace: str = "", **kwargs) -> Node:
        """A plain node in this harness' context (for test clients)."""
        return self.add(Node(name, namespace=namespace, context=self.context, **kwargs))

    def add(self, node: Node) -> Node:
        self._nodes.append(node)
        self.executor.add_node(node)
        return node

    def sim_client(self, namespace: str = "/arm", name: str = "client"):
        """A client of the simulator in `namespace` that records its replies: (node, command
        publisher, joint_states list, end_effector list), once the simulator listens."""
        node = self.node(name)
        states, ees = [], []
        node.create_subscription(JointState, f"{namespace}/joint_states", states.append, qos.COMMAND)
        node.create_subscription(PointStamped, f"{namespace}/end_effector", ees.append, qos.COMMAND)
        pub = node.create_publisher(JointState, f"{namespace}/joint_command", qos.COMMAND)
        if not self.spin_until(lambda: pub.get_subscription_count() > 0):
            raise TimeoutError(f"no simulator listens on {namespace}/joint_command")
        return node, pub, states, ees

    def spin_until(self, predicate: Callable[[], bool], timeout: float = 5.0) -> bool:
        """Spin until predicate() is true; return False if the deadline passes first."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.01)
        return True

    def spin_for(self, seconds: float) -> None:
        """Spin for a fixed time: only for checking that something does NOT happen."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def shutdown(self) -> None:
        shut_down(self.context, self.executor, self._nodes)
