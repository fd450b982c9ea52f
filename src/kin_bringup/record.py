"""`kin record`: topics of the graph into an MCAP file (ROS 2 profile), like `ros2 bag record -s mcap`.

Messages are taken raw (the CDR bytes as they came off the wire) and written unchanged, so
nothing is re-serialised; each channel's schema is the type's .msg text with its nested
dependencies (msgtypes.message_definition), which is what rosbag2, Foxglove and mcap_ros2
decode. McapSink and select_topics know nothing of rclpy; Recorder is the thin node side.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable
from pathlib import Path

from kin_bringup.cli import command
from kin_bringup.msgtypes import UnknownType, import_type, message_definition, normalize
from kin_common.errors import KinError

# New topics are picked up this often; faster at first, while discovery is still filling in
# the graph of a freshly started recorder.
RESCAN_S, RESCAN_START_S, START_S = 1.0, 0.1, 3.0
RECORD_DEPTH = 1000  # a recorder must absorb bursts, not drop them


class McapSink:
    """Writes raw CDR messages to an MCAP file, one channel per topic, one schema per type."""

    def __init__(self, path: str | Path):
        from mcap.well_known import MessageEncoding, Profile, SchemaEncoding
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self._schema_encoding, self._message_encoding = SchemaEncoding.ROS2, MessageEncoding.CDR
        self._file = open(self.path, "wb")
        # mcap_ros2.writer.Writer serialises message objects; the raw bytes we hold go through
        # the plain MCAP writer it wraps, with the same ros2 profile.
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile=Profile.ROS2, library="kin record (mcap python)")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self.types: dict[str, str] = {}
        self._closed = False

    def add_topic(self, topic: str, type_str: str, metadata: dict[str, str] | None = None) -> int:
        type_str = normalize(type_str)
        if type_str not in self._schemas:
            text = message_definition(type_str)
            self._schemas[type_str] = self._writer.register_schema(type_str, self._schema_encoding, text.encode())
        if topic not in self._channels:
            self._channels[topic] = self._writer.register_channel(
                topic, self._message_encoding, self._schemas[type_str], metadata or {})
            self.counts[topic], self.types[topic] = 0, type_str
        return self._channels[topic]

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        self._writer.add_message(channel_id=self._channels[topic], log_time=log_time_ns,
                                 publish_time=publish_time_ns or log_time_ns,
                                 sequence=self.counts[topic], data=data)
        self.counts[topic] += 1

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            try:
                self._writer.finish()  # summary + footer: without it readers must scan the file
            finally:
                self._file.close()


def select_topics(graph: Iterable[tuple[str, list[str]]], wanted: set[str] | None,
                  taken: set[str], definable=None) -> tuple[list[tuple[str, str]], dict[str, str]]:
    """Which (topic, type) to subscribe now, and why others are skipped ({topic: reason}).

    graph: (name, types) of topics that have publishers; wanted: explicit names or None (all);
    taken: topics already recorded; definable(type) -> bool: a schema can be written for it.
    """
    new, skipped = [], {}
    for name, types in sorted(graph):
        if name in taken or (wanted is not None and name not in wanted):
            continue
        if len(types) != 1:
            skipped[name] = f"several types ({', '.join(types)})"
        elif definable is not None and not definable(types[0]):
            skipped[name] = f"no message definition for {types[0]} installed here"
        else:
            new.append((name, types[0]))
    return new, skipped


def _definable(type_str: str) -> bool:
    try:
        message_definition(type_str)
        return True
    except UnknownType:
        return False


class Recorder:
    """Subscribes (raw) to the selected topics as they appear and feeds the sink."""

    def __init__(self, session, sink: McapSink, wanted: set[str] | None, max_count: int = 0):
        self.s, self.sink, self.wanted, self.max_count = session, sink, wanted, max_count
        self._subs: dict[str, object] = {}
        self._warned: set[str] = set()

    @property
    def done(self) -> bool:
        return bool(self.max_count) and self.sink.total >= self.max_count

    def scan(self) -> None:
        from kin_bringup.introspect import choose_qos, describe_qos

        graph = []
        for name, _ in self.s.node.get_topic_names_and_types():
            pubs = self.s.publishers(name)
            if pubs:
                graph.append((name, sorted({p.topic_type for p in pubs})))
        new, skipped = select_topics(graph, self.wanted, set(self._subs), _definable)
        for topic, reason in skipped.items():
            if topic not in self._warned:
                self._warned.add(topic)
                print(f"kin: not recording {topic}: {reason}", file=sys.stderr)
        for topic, type_str in new:
            qos = choose_qos([p.qos_profile for p in self.s.publishers(topic)], RECORD_DEPTH)
            self.sink.add_topic(topic, type_str)
            self._subs[topic] = self.s.node.create_subscription(
                import_type(type_str), topic, self._callback(topic), qos, raw=True)
            print(f"kin: recording {topic} ({type_str}, {describe_qos(qos)})", file=sys.stderr)

    def _callback(self, topic: str):
        def on_msg(data: bytes, info) -> None:
            if self.done:
                return
            received = info.get("received_timestamp") or time.time_ns()
            self.sink.write(topic, data, received, info.get("source_timestamp") or received)
        return on_msg


def run_record(args) -> int:
    from kin_bringup.introspect import GraphSession, full_topic_name

    out = Path(args.out)
    wanted = {full_topic_name(t) for t in args.topics} if args.topics else None
    if out.exists() and not args.force:
        raise KinError(f"{out} exists (use --force to overwrite)")
    if not out.parent.is_dir():
        raise KinError(f"{out}: no directory {out.parent}")
    end = None if args.duration is None else time.monotonic() + args.duration
    sink = McapSink(out)
    try:
        with GraphSession("kin_record") as s:
            rec = Recorder(s, sink, wanted, args.count)
            start = next_scan = time.monotonic()
            while not rec.done and (end is None or time.monotonic() < end):
                now = time.monotonic()
                if now >= next_scan:
                    rec.scan()
                    next_scan = now + (RESCAN_START_S if now - start < START_S else RESCAN_S)
                s.executor.spin_once(timeout_sec=0.05)
    finally:
        sink.close()  # also on Ctrl-C: a finished file opens everywhere
    print(f"{sink.total} messages on {len(sink.counts)} topics in {out}")
    for topic in sorted(sink.counts):
        print(f"  {topic}  {sink.types[topic]}  {sink.counts[topic]}")
    return 0


def add_parsers(sub) -> None:
    p = command(sub, "record", run_record, "record topics to an MCAP file (ROS 2 profile; opens in Foxglove)",
                graph=True)
    p.add_argument("out", metavar="OUT.mcap", help="output file")
    p.add_argument("--topics", nargs="+", metavar="T",
                   help="topics to record (default: every topic of a known type, new ones included)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--count", type=int, default=0, metavar="N", help="stop after N messages in total")
    p.add_argument("-f", "--force", action="store_true", help="overwrite OUT if it exists")
