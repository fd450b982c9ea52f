"""Health counters and their /diagnostics publication.

`Counters` is plain Python (unit-testable); `DiagnosticsPublisher` turns it into a periodic
diagnostic_msgs/DiagnosticArray, the standard place where ROS tools look for node health.
"""

from __future__ import annotations

from collections import Counter

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from kin_common.qos import EVENTS


class Counters:
    """Named event counts (rejected inputs, clamped commands, timeouts, ...)."""

    def __init__(self, *names: str):
        self._c: Counter[str] = Counter({n: 0 for n in names})

    def inc(self, name: str, by: int = 1) -> None:
        self._c[name] += by

    def __getitem__(self, name: str) -> int:
        return self._c[name]

    def as_dict(self) -> dict[str, int]:
        return dict(self._c)


def make_status(name: str, hardware_id: str, counters: Counters, level: bytes = DiagnosticStatus.OK,
                message: str = "", extra: dict[str, object] | None = None) -> DiagnosticStatus:
    values = [KeyValue(key=k, value=str(v)) for k, v in sorted(counters.as_dict().items())]
    values += [KeyValue(key=k, value=str(v)) for k, v in (extra or {}).items()]
    return DiagnosticStatus(level=level, name=name, message=message, hardware_id=hardware_id, values=values)


class DiagnosticsPublisher:
    """Publishes one DiagnosticStatus for `node` every `period_s`, and on demand.

    `status_fn` returns (level, message, extra key/values); counts come from `counters`.
    """

    def __init__(self, node: Node, counters: Counters, period_s: float = 1.0, status_fn=None):
        self._node, self._counters, self._status_fn = node, counters, status_fn
        self._pub = node.create_publisher(DiagnosticArray, "/diagnostics", EVENTS)
        self._timer = node.create_timer(period_s, self.publish)

    def publish(self) -> None:
        level, message, extra = DiagnosticStatus.OK, "ok", {}
        if self._status_fn is not None:
            level, message, extra = self._status_fn()
        st = make_status(self._node.get_fully_qualified_name(), self._node.get_name(),
                         self._counters, level, message, extra)
        msg = DiagnosticArray(status=[st])
        msg.header.stamp = self._node.get_clock().now().to_msg()
        self._pub.publish(msg)
