"""Graph verbs of `kin` (the `ros2 topic/node` subset Kin needs, on rclpy's graph API), plus
two for poking a simulator by hand: `kin sim` and `kin command`.

Layers, kept apart as in ros2/demos topic_monitor: GraphSession (one hidden node in its own
Context), graph queries and QoS choice (plain functions over what the graph reports), and the
display (render(), rate.format_stats) which knows nothing of ROS.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

from kin_bringup.cli import Failed, command
from kin_bringup.msgtypes import import_type, normalize
from kin_common.errors import KinError

DEFAULT_SPIN_S = 3.0  # discovery time of `kin topics` / `kin nodes`


# ---------------------------------------------------------------- names


def _clean(e: Exception) -> str:
    # rcl messages end with ", at /project/src/rcl/....c:73" and carry a caret diagram.
    first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    first = re.sub(r"^topic name '.*' is invalid: ", "", first)
    return re.sub(r",? at \S+\.c:\d+$", "", first).rstrip(":")


def full_topic_name(name: str) -> str:
    """Expand (relative names are taken from '/') and validate a topic name; KinError if bad."""
    from rclpy.exceptions import InvalidTopicNameException
    from rclpy.expand_topic_name import expand_topic_name
    from rclpy.validate_full_topic_name import validate_full_topic_name

    try:
        full = expand_topic_name(name, "kin", "/")
        validate_full_topic_name(full)
    except (InvalidTopicNameException, ValueError) as e:
        raise KinError(f"invalid topic name {name!r}: {_clean(e)}") from None
    return full


def full_namespace(ns: str) -> str:
    from rclpy.exceptions import InvalidNamespaceException
    from rclpy.validate_namespace import validate_namespace

    ns = ns if ns.startswith("/") else f"/{ns}"
    ns = ns.rstrip("/") or "/"
    try:
        validate_namespace(ns)
    except (InvalidNamespaceException, ValueError) as e:
        raise KinError(f"invalid namespace {ns!r}: {_clean(e)}") from None
    return ns


# ---------------------------------------------------------------- session


class GraphSession:
    """One hidden node (`_kin_cli_<pid>`: hidden names start with '_') in its own Context.

    No rclpy signal handlers: Ctrl-C stays a plain KeyboardInterrupt, which the dispatcher
    turns into exit 130 after the `with` block has shut the Context down.
    """

    def __init__(self, name: str = "kin_cli"):
        import os

        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions

        self.context = Context()
        try:
            rclpy.init(args=[], context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        except Exception as e:  # e.g. a malformed ROS_DOMAIN_ID: rcl says RCLError
            raise KinError(f"cannot start ROS: {_clean(e)}") from None
        self.node = Node(f"_{name}_{os.getpid()}", context=self.context, enable_rosout=False,
                         start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def __enter__(self) -> GraphSession:
        return self

    def __exit__(self, *exc) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        if self.context.ok():
            self.context.try_shutdown()

    def spin_until(self, predicate: Callable[[], bool], timeout: float | None) -> bool:
        """Spin until predicate() holds; False if `timeout` s pass first (None: no deadline)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while not predicate():
            if deadline is not None and time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.05)
        return True

    def is_own(self, info) -> bool:
        return info.node_name == self.node.get_name() and info.node_namespace == self.node.get_namespace()

    def publishers(self, topic: str) -> list:
        return [i for i in self.node.get_publishers_info_by_topic(topic) if not self.is_own(i)]

    def subscribers(self, topic: str) -> list:
        return [i for i in self.node.get_subscriptions_info_by_topic(topic) if not self.is_own(i)]


# ---------------------------------------------------------------- graph queries


@dataclass(frozen=True)
class TopicInfo:
    name: str
    types: tuple[str, ...]
    publishers: int
    subscribers: int


def topic_infos(s: GraphSession) -> list[TopicInfo]:
    """Topics of other nodes; endpoints of our own node are not counted."""
    out = []
    for name, types in sorted(s.node.get_topic_names_and_types()):
        pubs, subs = s.publishers(name), s.subscribers(name)
        if pubs or subs:
            out.append(TopicInfo(name, tuple(sorted(types)), len(pubs), len(subs)))
    return out


def node_names(s: GraphSession, hidden: bool = False) -> list[str]:
    own = s.node.get_fully_qualified_name()
    names = set()
    for name, ns in s.node.get_node_names_and_namespaces():
        fq = f"{ns.rstrip('/')}/{name}"
        if fq != own and (hidden or not name.startswith("_")):
            names.add(fq)
    return sorted(names)


def discover(s: GraphSession, spin_time: float) -> tuple[list[TopicInfo], list[str]]:
    """Spin for `spin_time` s, then read the graph. With no daemon caching the graph, a fresh
    participant learns it from discovery traffic, and Fast DDS may take a participant
    announcement period (~2.5 s measured on localhost) to answer; there is no sign that the
    graph is complete, so like `ros2 ... --no-daemon --spin-time` this waits the full time."""
    deadline = time.monotonic() + spin_time
    while time.monotonic() < deadline:
        s.executor.spin_once(timeout_sec=min(0.1, max(0.0, deadline - time.monotonic())))
    return topic_infos(s), node_names(s, hidden=True)


def wait_for_publishers(s: GraphSession, topic: str, timeout: float) -> list:
    pubs: list = []

    def found() -> bool:
        pubs[:] = s.publishers(topic)
        return bool(pubs)

    s.spin_until(found, timeout)
    return pubs


def topic_type(topic: str, pubs: list, requested: str | None) -> type:
    """The message class to subscribe with: --type if given (checked against the graph), else
    the publishers' one type."""
    types = sorted({p.topic_type for p in pubs})
    if requested is not None:
        want = normalize(requested)
        if types and want not in types:
            raise KinError(f"topic {topic} has type {', '.join(types)}, not {want}")
        return import_type(want)
    if len(types) > 1:
        raise KinError(f"topic {topic} has several types ({', '.join(types)}): choose one with --type")
    return import_type(types[0])


def choose_qos(pub_profiles: list, depth: int, reliability: str | None = None,
               transient_local: bool | None = None):
    """A subscription QoS compatible with every publisher (what ros2cli and rosbag2 do):
    reliable only if all publishers are, transient local (latched history) only if all are.
    Explicit choices win; no publishers yet -> reliable, volatile."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    if reliability is None:
        rel = (ReliabilityPolicy.BEST_EFFORT
               if any(p.reliability == ReliabilityPolicy.BEST_EFFORT for p in pub_profiles)
               else ReliabilityPolicy.RELIABLE)
    else:
        rel = ReliabilityPolicy.RELIABLE if reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT
    if transient_local is None:
        transient_local = bool(pub_profiles) and all(
            p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in pub_profiles)
    dur = DurabilityPolicy.TRANSIENT_LOCAL if transient_local else DurabilityPolicy.VOLATILE
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=rel, durability=dur)


def describe_qos(q) -> str:
    return f"{q.reliability.name.lower()}, {q.durability.name.lower()}"


# ---------------------------------------------------------------- display


_PLAIN = re.compile(r"^[A-Za-z_/][A-Za-z0-9_./\-]*$")
_YAML_WORDS = {"true", "false", "yes", "no", "on", "off", "null", "~", "y", "n"}


def _scalar(v) -> str:
    if hasattr(v, "item") and not isinstance(v, (bytes, str)):  # numpy scalars
        v = v.item()
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return ".nan" if math.isnan(v) else (".inf" if v > 0 else "-.inf") if math.isinf(v) else repr(v)
    if isinstance(v, bytes):  # 'byte' fields are 1-byte bytes objects
        return str(v[0]) if len(v) == 1 else json.dumps(list(v))
    s = str(v)
    if _PLAIN.match(s) and s.lower() not in _YAML_WORDS:
        return s
    return json.dumps(s)  # a double-quoted JSON string is a valid YAML scalar


def _is_msg(v) -> bool:
    return hasattr(v, "get_fields_and_field_types")


def _items(v) -> list | None:
    """A sequence field's items (numpy arrays, array.array, lists), or None for a scalar."""
    if isinstance(v, (str, bytes)) or _is_msg(v):
        return None
    if hasattr(v, "tolist"):
        return v.tolist()
    return list(v) if isinstance(v, (list, tuple)) else None


def _lines(msg, pad: str, truncate: int) -> list[str]:
    out = []
    for field in msg.get_fields_and_field_types():
        v = getattr(msg, field)
        items = _items(v)
        if _is_msg(v):
            sub = _lines(v, pad + "  ", truncate)
            out += [f"{pad}{field}:", *sub] if sub else [f"{pad}{field}: {{}}"]
        elif items is None:
            out.append(f"{pad}{field}: {_scalar(v)}")
        elif not items:
            out.append(f"{pad}{field}: []")
        elif _is_msg(items[0]):
            out.append(f"{pad}{field}:")
            for item in items[:truncate]:
                sub = _lines(item, pad + "  ", truncate)
                out += [f"{pad}- " + sub[0][len(pad) + 2:], *sub[1:]] if sub else [f"{pad}- {{}}"]
            if len(items) > truncate:
                out.append(f"{pad}# ... {len(items) - truncate} more of {len(items)}")
        else:
            # Plain values on one line; big blobs (uint8[] data of a cloud) cut to `truncate`.
            shown = ", ".join(_scalar(x) for x in items[:truncate])
            more = f", '...']  # {len(items)} items" if len(items) > truncate else "]"
            out.append(f"{pad}{field}: [{shown}{more}")
    return out


def render(msg, truncate: int = 32) -> str:
    """YAML-like text of a message, like `ros2 topic echo` (sequences of values in flow style)."""
    return "\n".join(_lines(msg, "", truncate))


def _table(rows: list[tuple[str, ...]]) -> str:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows)


# ---------------------------------------------------------------- verbs


def format_topics(topics: list[TopicInfo], types: bool = True, counts: bool = True) -> str:
    if not topics:
        return ""
    if not (types or counts):
        return "\n".join(t.name for t in topics)
    rows = [("TOPIC",) + (("TYPE",) if types else ()) + (("PUB", "SUB") if counts else ())]
    for t in topics:
        rows.append((t.name,) + ((",".join(t.types),) if types else ())
                    + ((str(t.publishers), str(t.subscribers)) if counts else ()))
    return _table(rows)


def run_topics(args) -> int:
    with GraphSession() as s:
        topics, _ = discover(s, args.spin_time)
    both = not (args.types or args.counts)  # no flag: every column
    text = format_topics(topics, types=args.types or both, counts=args.counts or both)
    if text:
        print(text)
    return 0


def run_nodes(args) -> int:
    with GraphSession() as s:
        discover(s, args.spin_time)
        names = node_names(s, hidden=args.all)
    if names:
        print("\n".join(names))
    return 0


def _subscribe_setup(s: GraphSession, args, depth: int):
    topic = full_topic_name(args.topic)
    pubs = wait_for_publishers(s, topic, args.timeout)
    if not pubs and args.type is None:
        raise Failed(f"no publisher on {topic} within {args.timeout:g} s (see 'kin topics'; --timeout to wait longer)")
    msg_type = topic_type(topic, pubs, args.type)
    qos = choose_qos([p.qos_profile for p in pubs], depth, args.qos, True if args.transient_local else None)
    if not pubs:
        print(f"kin: no publisher on {topic} yet; subscribing {describe_qos(qos)}", file=sys.stderr)
    return topic, msg_type, qos


def run_echo(args) -> int:
    if args.type is not None:
        import_type(args.type)  # unknown type: exit 2 before any ROS start-up
    full_topic_name(args.topic)
    received = 0

    def on_msg(msg) -> None:
        nonlocal received
        if args.count and received >= args.count:
            return
        received += 1
        sys.stdout.write(render(msg, args.truncate) + "\n---\n")
        sys.stdout.flush()  # one message at a time through pipes too

    with GraphSession() as s:
        topic, msg_type, qos = _subscribe_setup(s, args, depth=10)
        s.node.create_subscription(msg_type, topic, on_msg, qos)
        s.spin_until(lambda: bool(args.count) and received >= args.count, None)
    return 0


def run_hz(args) -> int:
    from kin_bringup.rate import RateMonitor, format_stats

    if args.type is not None:
        import_type(args.type)
    full_topic_name(args.topic)
    if args.window < 1:
        raise KinError(f"--window: got {args.window}; allowed: an integer >= 1")
    monitor = RateMonitor(args.window)

    def on_msg(_data: bytes, info) -> None:
        # The middleware's reception stamp, not the callback's: executor latency is not rate.
        stamp = info.get("received_timestamp") if isinstance(info, dict) else None
        monitor.tick(stamp * 1e-9 if stamp else time.monotonic())

    def report() -> None:
        st = monitor.new_stats()
        if st is not None:
            print(format_stats(st), flush=True)

    with GraphSession() as s:
        topic, msg_type, qos = _subscribe_setup(s, args, depth=100)
        # raw: only arrival times matter, so no deserialisation cost skews fast topics.
        s.node.create_subscription(msg_type, topic, on_msg, qos, raw=True)
        end = None if args.duration is None else time.monotonic() + args.duration
        next_report = time.monotonic() + 1.0
        while not (args.count and monitor.count >= args.count):
            now = time.monotonic()
            if end is not None and now >= end:
                break
            if now >= next_report:
                report()
                next_report += 1.0
            s.executor.spin_once(timeout_sec=0.05)
        report()
    return 0


def run_command(args) -> int:
    import numpy as np

    from kin_common.lockstep import LockstepClient

    ns = full_namespace(args.namespace)
    q = np.asarray(args.positions, dtype=float)
    if not np.all(np.isfinite(q)):
        raise KinError("joint positions must be finite numbers")
    result: dict = {}
    with GraphSession() as s:
        prefix = "" if ns == "/" else ns
        client = LockstepClient(
            s.node, len(q), (), prefix=prefix, timeout_s=max(0.2, args.timeout / 3), retries=2,
            on_done=lambda tag, qc, qr, x: result.update(q=qr, x=x),
            on_failed=lambda tag, qc: result.update(failed=True))
        # Both directions must be matched: a reply published before our subscriptions are
        # matched is lost (volatile), so wait for the simulator's publishers too.
        subs = list(s.node.subscriptions)
        matched = lambda: client.ready() and all(sub.get_publisher_count() > 0 for sub in subs)  # noqa: E731
        if not s.spin_until(matched, args.timeout):
            raise Failed(f"no simulator on {prefix}/joint_command within {args.timeout:g} s (start one with 'kin sim')")
        client.send(q)
        s.spin_until(lambda: bool(result), None)
    if result.get("failed"):
        raise Failed(f"no reply from the simulator on {prefix} within {args.timeout:g} s "
                     f"(a command of the wrong size is rejected: see its log or /diagnostics)")
    fmt = lambda a: "[" + ", ".join(f"{float(v):.6g}" for v in a) + "]"  # noqa: E731
    print(f"command: {fmt(q)}\njoint_states: {fmt(result['q'])}\nend_effector: {fmt(result['x'])}")
    return 0


def run_sim(args) -> int:
    from kin_sim.arm import load_arm

    load_arm(args.arm)  # a missing or invalid arm file: one line, exit 2, before ROS starts

    from kin_bringup.process import ros_args
    from kin_common.runner import run_node
    from kin_sim.node import SimulatorNode

    params = {"arm": args.arm, "mode": args.mode, "noise_std": float(args.noise_std), "seed": args.seed}
    argv = ["kin sim", *ros_args(namespace=full_namespace(args.namespace), params=params)]
    if args.ros_args:
        argv += ["--ros-args", *args.ros_args]
    return run_node(lambda ctx: SimulatorNode(context=ctx), argv)


# ---------------------------------------------------------------- parsers


def _nonneg(v: str) -> float:
    x = float(v)
    if not x >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    return x


def _subscribe_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("topic", help="topic name, e.g. /arm/end_effector")
    p.add_argument("--type", metavar="T", help="message type (pkg/msg/Name); default: from the graph")
    p.add_argument("--timeout", type=_nonneg, default=10.0, metavar="S",
                   help="seconds to wait for a publisher before giving up with exit 1 (default 10)")
    p.add_argument("--qos", choices=("reliable", "best_effort"),
                   help="reliability (default: compatible with the publishers)")
    p.add_argument("--transient-local", action="store_true",
                   help="transient-local durability (default: if all publishers are)")


def add_parsers(sub) -> None:
    p = command(sub, "topics", run_topics, "list topics with their types and publisher/subscriber counts", graph=True)
    p.add_argument("-t", "--types", action="store_true", help="show types (alone: names and types only)")
    p.add_argument("-c", "--counts", action="store_true", help="show publisher/subscriber counts")
    p.add_argument("--spin-time", type=_nonneg, default=DEFAULT_SPIN_S, metavar="S",
                   help=f"seconds to listen for discovery before listing (default {DEFAULT_SPIN_S:g})")

    p = command(sub, "nodes", run_nodes, "list nodes (fully qualified names)", graph=True)
    p.add_argument("-a", "--all", action="store_true", help="include hidden nodes (names starting with '_')")
    p.add_argument("--spin-time", type=_nonneg, default=DEFAULT_SPIN_S, metavar="S",
                   help=f"seconds to listen for discovery before listing (default {DEFAULT_SPIN_S:g})")

    p = command(sub, "echo", run_echo, "print messages of a topic", graph=True)
    _subscribe_options(p)
    p.add_argument("--count", type=int, default=0, metavar="N", help="exit after N messages (default: run until Ctrl-C)")
    p.add_argument("--truncate", type=int, default=32, metavar="N",
                   help="show at most N items of a sequence (default 32)")

    p = command(sub, "hz", run_hz, "print the rate of a topic, once a second", graph=True)
    _subscribe_options(p)
    p.add_argument("--window", type=int, default=100, metavar="N", help="periods in the statistics window (default 100)")
    stop = p.add_mutually_exclusive_group()
    stop.add_argument("--count", type=int, default=0, metavar="N", help="exit after N messages")
    stop.add_argument("--duration", type=_nonneg, metavar="S", help="exit after S seconds")

    p = command(sub, "sim", run_sim, "run a simulator node in the foreground (Ctrl-C stops it, exit 0)", graph=True)
    p.add_argument("--arm", required=True, metavar="YAML", help="arm description, e.g. configs/arms/two_link.yaml")
    p.add_argument("--namespace", default="/arm", metavar="NS", help="robot namespace (default /arm)")
    p.add_argument("--mode", choices=("kinematic", "dynamic"), default="kinematic")
    p.add_argument("--noise-std", type=_nonneg, default=0.0, metavar="S", help="end-effector noise std dev (m)")
    p.add_argument("--seed", type=int, default=0, metavar="N")
    p.add_argument("--ros-args", nargs=argparse.REMAINDER, default=[], metavar="...",
                   help="further ROS arguments for the node (the rest of the line)")

    p = command(sub, "command", run_command, "send one joint command to a simulator and print its reply", graph=True)
    p.add_argument("positions", nargs="+", type=float, metavar="Q", help="joint positions (rad), in joint order")
    p.add_argument("--namespace", default="/arm", metavar="NS", help="robot namespace (default /arm)")
    p.add_argument("--timeout", type=_nonneg, default=10.0, metavar="S", help="seconds to wait for the simulator (default 10)")
