"""Lockstep command/reply over a simulator's topics: send a JointState command with a unique
stamp, match the simulator's stamped joint_states + end_effector replies to it, retry on a
timeout, give up after the retries. Used by the learner (babbling) and the transfer node
(replaying commands on the source robot).

Callback-driven so it lives inside an executor; no thread blocks waiting for a reply.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState

from kin_common import qos
from kin_common.diagnostics import Counters

MAX_ABS = 1e6  # no joint angle (rad) or position (m) of a real arm is this large: garbage, not a reading

Done = Callable[[int, np.ndarray, np.ndarray, np.ndarray], None]  # (tag, q_cmd, q_reached, x)
Failed = Callable[[int, np.ndarray], None]  # (tag, q_cmd) after the last retry timed out


def _sane(values) -> bool:
    """Every value finite and within MAX_ABS (NaN fails both comparisons). A plain loop: for
    the 2-10 values of a reply it is several times cheaper than the numpy calls."""
    for v in values:
        if not -MAX_ABS <= v <= MAX_ABS:
            return False
    return True


@dataclass
class _Pending:
    tag: int
    q: np.ndarray
    stamp: Time
    sent: float
    tries: int = 1
    state: np.ndarray | None = None
    ee: np.ndarray | None = None


class LockstepClient:
    """Talks to one simulator under `prefix` (e.g. '/source' or '' for the node's namespace)."""

    def __init__(self, node: Node, dof: int, joint_names: tuple[str, ...], prefix: str = "",
                 on_done: Done | None = None, on_failed: Failed | None = None, timeout_s: float = 2.0,
                 retries: int = 2, counters: Counters | None = None):
        self.node, self.dof, self.joint_names = node, dof, list(joint_names)
        self.on_done, self.on_failed = on_done, on_failed
        self.timeout_s, self.retries = timeout_s, retries
        self.counters = counters if counters is not None else Counters()
        for name in ("replies_unmatched", "replies_rejected", "timeouts", "retries", "gave_up"):
            self.counters.inc(name, 0)
        p = prefix.rstrip("/")
        topic = (lambda t: f"{p}/{t}") if p else (lambda t: t)
        self._pub = node.create_publisher(JointState, topic("joint_command"), qos.COMMAND)
        self._subs = (node.create_subscription(JointState, topic("joint_states"), self._on_state, qos.COMMAND),
                      node.create_subscription(PointStamped, topic("end_effector"), self._on_ee, qos.COMMAND))
        self._pending: dict[tuple[int, int], _Pending] = {}
        self._last_ns = 0
        self._tag = 0
        self._timer = node.create_timer(min(0.1, timeout_s / 4), self._check_timeouts)

    @property
    def busy(self) -> int:
        return len(self._pending)

    def ready(self) -> bool:
        """True once the simulator's command subscription is matched."""
        return self._pub.get_subscription_count() > 0

    def linked(self) -> bool:
        """True once all three endpoints of the link are matched, as this node sees them: the
        simulator's command reader and both its reply writers. A command sent before that can be
        lost and then waits for a resend (timeout_s): a run that starts right after discovery
        lost ~2 s that way, in 1 of 6 runs."""
        return self.ready() and all(s.get_publisher_count() > 0 for s in self._subs)

    def _stamp(self) -> Time:
        # Strictly increasing stamps make every command's key unique, even within one clock tick.
        ns = max(self.node.get_clock().now().nanoseconds, self._last_ns + 1)
        self._last_ns = ns
        return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def send(self, q: np.ndarray) -> int:
        """Send command q; returns its tag (passed back to on_done / on_failed)."""
        self._tag += 1
        p = _Pending(tag=self._tag, q=np.asarray(q, dtype=float).copy(), stamp=self._stamp(), sent=time.monotonic())
        self._pending[(p.stamp.sec, p.stamp.nanosec)] = p
        self._publish(p)
        return p.tag

    def _publish(self, p: _Pending) -> None:
        # A resend keeps the stamp: the simulator answers a repeated (stamp, command) from its
        # reply cache instead of executing it again, so a retry never changes what is learnt.
        msg = JointState(name=self.joint_names, position=p.q.tolist())
        msg.header.stamp = p.stamp
        self._pub.publish(msg)

    def _take(self, stamp) -> _Pending | None:
        p = self._pending.get((stamp.sec, stamp.nanosec))
        if p is None:
            self.counters.inc("replies_unmatched")
        return p

    def _on_state(self, msg: JointState) -> None:
        p = self._take(msg.header.stamp)
        if p is None:
            return
        pos = msg.position
        if len(pos) != self.dof or not _sane(pos):
            self.counters.inc("replies_rejected")
            return
        p.state = np.array(pos, dtype=float)
        self._maybe_done(p)

    def _on_ee(self, msg: PointStamped) -> None:
        p = self._take(msg.header.stamp)
        if p is None:
            return
        xy = (msg.point.x, msg.point.y)
        if not _sane(xy):
            self.counters.inc("replies_rejected")
            return
        p.ee = np.array(xy)
        self._maybe_done(p)

    def _maybe_done(self, p: _Pending) -> None:
        if p.state is None or p.ee is None:
            return
        self._pending.pop((p.stamp.sec, p.stamp.nanosec), None)  # a late duplicate is now unmatched
        if self.on_done is not None:
            self.on_done(p.tag, p.q, p.state, p.ee)

    def _check_timeouts(self) -> None:
        now = time.monotonic()
        for key, p in list(self._pending.items()):
            if self._pending.get(key) is not p:
                continue  # completed or cancelled by a callback earlier in this sweep
            if now - p.sent < self.timeout_s:
                continue
            self.counters.inc("timeouts")
            if p.tries <= self.retries:
                self.counters.inc("retries")
                p.tries += 1
                p.sent = now
                self._publish(p)
            else:
                self.counters.inc("gave_up")
                del self._pending[key]
                if self.on_failed is not None:
                    self.on_failed(p.tag, p.q)

    def cancel_all(self) -> None:
        self._pending.clear()
