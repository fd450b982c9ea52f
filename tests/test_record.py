"""`kin record`: raw CDR into MCAP with ROS 2 msg schemas, read back by mcap_ros2 (the decoder
Foxglove's is compatible with), and message type lookup from type strings."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message

from kin_bringup.msgtypes import (
    UnknownType,
    dependencies,
    import_type,
    message_definition,
    normalize,
    split_type,
    type_name,
)
from kin_bringup.record import McapSink, select_topics
from kin_common.errors import KinError

ARM = str(Path("configs/arms/two_link.yaml").resolve())


def read_back(path):
    """(channel, message record, decoded ROS message) of every message, in log-time order."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(c, m, d) for _, c, m, d in reader.iter_decoded_messages()]


def run_kin(ros, env, tmp_path, *args, timeout=25.0) -> int:
    """`kin ARGS` as its own process while the harness spins the test's driver."""
    err_path = tmp_path / "err.txt"
    with open(err_path, "wb") as err:
        proc = subprocess.Popen([sys.executable, "-m", "kin_bringup.cli", *args], env=env,
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err)
        try:
            assert ros.spin_until(lambda: proc.poll() is not None, timeout=timeout), err_path.read_text()
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
    assert proc.returncode == 0, err_path.read_text()
    return proc.returncode


def _samples():
    from builtin_interfaces.msg import Duration
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import PointStamped, Pose, PoseArray
    from sensor_msgs.msg import JointState, PointCloud2, PointField
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    js = JointState(name=["joint0", "joint1"], position=[0.1, -0.2])
    js.header.stamp.sec, js.header.frame_id = 7, "arm/base"
    ps = PointStamped()
    ps.point.x, ps.point.y = 1.5, -0.25
    pc = PointCloud2(height=1, width=2, point_step=8, row_step=16, is_dense=True,
                     fields=[PointField(name="x", offset=0, datatype=PointField.FLOAT64, count=1)],
                     data=np.array([1.0, 2.0]).tobytes())
    jt = JointTrajectory(joint_names=["joint0"], points=[
        JointTrajectoryPoint(positions=[0.5], time_from_start=Duration(sec=1, nanosec=5))])
    pa = PoseArray(poses=[Pose(), Pose()])
    pa.poses[1].position.x = 0.75
    da = DiagnosticArray(status=[DiagnosticStatus(level=b"\x02", name="/arm/sim",
                                                  values=[KeyValue(key="commands", value="3")])])
    return {"/js": js, "/ps": ps, "/pc": pc, "/jt": jt, "/pa": pa, "/da": da}


def test_sink_round_trip_decodes_nested_types(tmp_path):
    out = tmp_path / "t.mcap"
    msgs = _samples()
    sink = McapSink(out)
    for k, (topic, msg) in enumerate(msgs.items()):
        sink.add_topic(topic, type_name(type(msg)))
        sink.write(topic, serialize_message(msg), log_time_ns=1000 + k)
    sink.close()

    with open(out, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        assert summary.statistics.message_count == len(msgs)
    got = read_back(out)
    assert [m.log_time for _, m, _ in got] == [1000 + k for k in range(len(msgs))]
    d = {c.topic: ros_msg for c, _, ros_msg in got}
    assert list(d["/js"].name) == ["joint0", "joint1"] and list(d["/js"].position) == [0.1, -0.2]
    assert d["/js"].header.stamp.sec == 7 and d["/js"].header.frame_id == "arm/base"
    assert (d["/ps"].point.x, d["/ps"].point.y) == (1.5, -0.25)
    assert d["/pc"].fields[0].name == "x" and bytes(d["/pc"].data) == np.array([1.0, 2.0]).tobytes()
    assert d["/jt"].points[0].time_from_start.nanosec == 5 and list(d["/jt"].points[0].positions) == [0.5]
    assert d["/pa"].poses[1].position.x == 0.75
    assert d["/da"].status[0].values[0].value == "3"


def test_definition_has_every_dependency_once_in_gendeps_format():
    text = message_definition("trajectory_msgs/JointTrajectory")
    for dep in ("std_msgs/Header", "builtin_interfaces/Time", "trajectory_msgs/JointTrajectoryPoint",
                "builtin_interfaces/Duration"):
        assert text.count(f"{'=' * 80}\nMSG: {dep}\n") == 1
    assert dependencies(import_type("sensor_msgs/msg/PointCloud2")) == [
        "std_msgs/msg/Header", "builtin_interfaces/msg/Time", "sensor_msgs/msg/PointField"]


@pytest.mark.parametrize("text, full", [("sensor_msgs/msg/JointState", "sensor_msgs/msg/JointState"),
                                        ("sensor_msgs/JointState", "sensor_msgs/msg/JointState"),
                                        (" std_msgs/String ", "std_msgs/msg/String")])
def test_type_strings(text, full):
    assert normalize(text) == full
    assert import_type(text).__name__ == split_type(full)[2]


@pytest.mark.parametrize("text", ["JointState", "a/b/c/d", "sensor_msgs/foo/JointState", "no_pkg_msgs/msg/X",
                                  "sensor_msgs/msg/NoSuch", "std_srvs/srv/Trigger", "sensor_msgs/msg/Joint-State"])
def test_unknown_types_are_user_errors(text):
    with pytest.raises(UnknownType) as e:
        import_type(text) if "srv" in text else message_definition(text)
    assert isinstance(e.value, KinError)


def test_select_topics():
    graph = [("/a", ["std_msgs/msg/String"]), ("/b", ["x/msg/Y"]), ("/c", ["std_msgs/msg/String", "x/msg/Z"]),
             ("/d", ["std_msgs/msg/Int32"])]
    ok = {"std_msgs/msg/String", "std_msgs/msg/Int32"}.__contains__
    new, skipped = select_topics(graph, None, {"/d"}, ok)
    assert new == [("/a", "std_msgs/msg/String")]
    assert set(skipped) == {"/b", "/c"} and "several types" in skipped["/c"]
    new, skipped = select_topics(graph, {"/d", "/zz"}, set(), ok)
    assert new == [("/d", "std_msgs/msg/Int32")] and skipped == {}


@pytest.mark.ros
@pytest.mark.multiprocess
def test_record_sim_topics_and_read_back(graph_env, ros, tmp_path):
    from sensor_msgs.msg import JointState

    from kin_bringup.process import start_node
    from kin_common import qos
    from kin_sim.arm import load_arm

    sim = start_node("sim", env=graph_env, log_dir=tmp_path, namespace="/arm", params={"arm": ARM})
    try:
        node = ros.node("driver")
        pub = node.create_publisher(JointState, "/arm/joint_command", qos.COMMAND)
        sent = []

        def tick():
            q = [0.05 * (len(sent) % 10), 0.3]
            msg = JointState(name=["joint0", "joint1"], position=q)
            msg.header.stamp = node.get_clock().now().to_msg()
            pub.publish(msg)
            sent.append(q)

        node.create_timer(0.05, tick)
        assert ros.spin_until(lambda: pub.get_subscription_count() > 0, timeout=20.0), sim.tail()
        out, everything = tmp_path / "rec.mcap", tmp_path / "all.mcap"
        run_kin(ros, graph_env, tmp_path, "record", str(out), "--topics", "/arm/joint_states",
                "/arm/end_effector", "--count", "12")
        # Default: every topic of a known type, found by rescanning the graph. A fresh
        # participant may need ~2.5 s to discover the others (see introspect.discover).
        run_kin(ros, graph_env, tmp_path, "record", str(everything), "--duration", "5")
    finally:
        sim.stop(grace=5.0)

    topics = {c.topic for c, _, _ in read_back(everything)}
    assert {"/arm/joint_command", "/arm/joint_states", "/arm/end_effector", "/diagnostics"} <= topics

    msgs = read_back(out)
    assert len(msgs) == 12
    assert {c.topic for c, _, _ in msgs} == {"/arm/joint_states", "/arm/end_effector"}
    states = {(d.header.stamp.sec, d.header.stamp.nanosec): d for c, _, d in msgs if c.topic == "/arm/joint_states"}
    ees = [d for c, _, d in msgs if c.topic == "/arm/end_effector"]
    assert states and ees
    arm = load_arm(ARM)
    for s in states.values():
        assert list(s.name) == ["joint0", "joint1"] and list(s.position) in sent
    for e in ees:  # each end effector matches the joint state with its stamp, where both were kept
        s = states.get((e.header.stamp.sec, e.header.stamp.nanosec))
        if s is not None:
            assert np.allclose([e.point.x, e.point.y], arm.fk(np.array(s.position)), atol=1e-6)
    # log time = reception, publish time = the publisher's source stamp
    assert all(m.log_time >= m.publish_time > 0 for _, m, _ in msgs)


def test_record_refuses_to_overwrite(tmp_path, capsys):
    from kin_bringup.cli import main

    out = tmp_path / "x.mcap"
    out.write_bytes(b"keep")
    assert main(["record", str(out), "--duration", "0"]) == 2
    assert "--force" in capsys.readouterr().err and out.read_bytes() == b"keep"
