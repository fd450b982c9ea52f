"""The `kin` command line: introspection verbs against a simulator in another OS process,
and the error policy (one line on stderr, exit 2 for the user's errors, never a traceback)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import yaml

from kin_bringup.cli import main

ARM = str(Path("configs/arms/two_link.yaml").resolve())
RATE_HZ = 20.0
# Commands the driver cycles through (inside the two-link joint limits).
QS = [np.array([0.1 * k, 0.5 - 0.1 * k]) for k in range(5)]


@dataclass
class Graph:
    env: dict
    sim: object
    ros: object
    tmp: Path
    sent: list = field(default_factory=list)


def _driver(ros, sent: list):
    """A timer-driven command publisher: the simulator answers every tick, so topics flow
    while a test spins the harness (and only then)."""
    from sensor_msgs.msg import JointState

    from kin_common import qos

    node = ros.node("driver")
    pub = node.create_publisher(JointState, "/arm/joint_command", qos.COMMAND)

    def tick():
        q = QS[len(sent) % len(QS)]
        msg = JointState(name=["joint0", "joint1"], position=q.tolist())
        msg.header.stamp = node.get_clock().now().to_msg()
        pub.publish(msg)
        sent.append(q)

    node.create_timer(1.0 / RATE_HZ, tick)
    return pub


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    """One simulator process for the whole module (starting PyBullet per test costs seconds),
    on a private domain with LOCALHOST discovery, like conftest's graph_env."""
    from kin_bringup.process import start_node
    from kin_common.domains import claim_domain
    from kin_common.testing import RosHarness

    claim = claim_domain(int(os.environ.get("ROS_DOMAIN_ID", "1")))
    mp = pytest.MonkeyPatch()
    mp.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    mp.setenv("ROS_DOMAIN_ID", str(claim.domain_id))
    tmp = tmp_path_factory.mktemp("cli")
    env = dict(os.environ)
    sim = start_node("sim", env=env, log_dir=tmp, namespace="/arm", params={"arm": ARM})
    ros = RosHarness(claim.domain_id)
    g = Graph(env=env, sim=sim, ros=ros, tmp=tmp)
    try:
        pub = _driver(ros, g.sent)
        assert ros.spin_until(lambda: pub.get_subscription_count() > 0, timeout=20.0), sim.tail()
        yield g
    finally:
        ros.shutdown()
        sim.stop(grace=5.0)
        mp.undo()
        claim.release()


def kin(g: Graph, *args: str, timeout: float = 20.0) -> tuple[int, str, str]:
    """Run `kin ARGS` as its own process while the harness spins (so the driver keeps the
    simulator busy); kill it if it overruns the deadline."""
    out, err = g.tmp / "out.txt", g.tmp / "err.txt"
    with open(out, "wb") as fo, open(err, "wb") as fe:
        proc = subprocess.Popen([sys.executable, "-m", "kin_bringup.cli", *args], env=g.env,
                                stdin=subprocess.DEVNULL, stdout=fo, stderr=fe)
        try:
            finished = g.ros.spin_until(lambda: proc.poll() is not None, timeout=timeout)
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
    assert finished, f"kin {' '.join(args)} did not finish in {timeout} s: {err.read_text()}"
    return proc.returncode, out.read_text(), err.read_text()


@pytest.mark.ros
@pytest.mark.multiprocess
def test_topics_lists_names_types_and_counts(graph):
    code, out, err = kin(graph, "topics", "--spin-time", "4")
    assert code == 0, err
    lines = out.splitlines()
    assert lines[0].split() == ["TOPIC", "TYPE", "PUB", "SUB"]
    rows = {r.split()[0]: r.split()[1:] for r in lines[1:]}
    assert rows["/arm/joint_command"] == ["sensor_msgs/msg/JointState", "1", "1"]  # driver -> sim
    assert rows["/arm/end_effector"][0] == "geometry_msgs/msg/PointStamped"
    assert rows["/arm/joint_states"][1] == "1"
    # Aligned columns: every type starts under the TYPE heading.
    col = lines[0].index("TYPE")
    assert all(line[col - 2:col] == "  " and line[col] != " " for line in lines[1:]), out


def test_topic_table_columns():
    from kin_bringup.introspect import TopicInfo, format_topics

    topics = [TopicInfo("/a", ("std_msgs/msg/String",), 1, 2), TopicInfo("/long/name", ("x/msg/Y", "x/msg/Z"), 0, 1)]
    assert format_topics(topics).splitlines() == [
        "TOPIC       TYPE                 PUB  SUB",
        "/a          std_msgs/msg/String  1    2",
        "/long/name  x/msg/Y,x/msg/Z      0    1"]
    assert format_topics(topics, counts=False).splitlines()[0].split() == ["TOPIC", "TYPE"]
    assert format_topics(topics, types=False).splitlines()[1].split() == ["/a", "1", "2"]
    assert format_topics(topics, types=False, counts=False) == "/a\n/long/name"
    assert format_topics([]) == ""


@pytest.mark.ros
@pytest.mark.multiprocess
def test_nodes_lists_fully_qualified_names(graph):
    code, out, err = kin(graph, "nodes", "--spin-time", "4")
    assert code == 0, err
    names = out.split()
    assert "/arm/sim" in names and "/driver" in names
    assert not any(n.rsplit("/", 1)[-1].startswith("_") for n in names)  # hidden CLI nodes left out


@pytest.mark.ros
@pytest.mark.multiprocess
def test_echo_prints_a_yaml_like_message(graph):
    code, out, err = kin(graph, "echo", "/arm/end_effector", "--count", "1")
    assert code == 0, err
    doc, rest = out.split("\n---\n", 1)
    assert rest == ""
    msg = yaml.safe_load(doc)
    assert msg["header"]["frame_id"] == "arm/base"
    x = np.array([msg["point"]["x"], msg["point"]["y"]])
    from kin_sim.arm import load_arm
    arm = load_arm(ARM)
    assert any(np.allclose(x, arm.fk(q), atol=1e-6) for q in QS)


@pytest.mark.ros
@pytest.mark.multiprocess
def test_echo_receives_a_latched_topic_with_big_data_truncated(graph):
    from sensor_msgs.msg import PointCloud2, PointField

    from kin_common import qos

    node = graph.ros.node("learner_stub", namespace="/arm")
    pub = node.create_publisher(PointCloud2, "database", qos.LATCHED)
    n = 200
    fields = [PointField(name=c, offset=8 * i, datatype=PointField.FLOAT64, count=1) for i, c in enumerate("xyz")]
    pub.publish(PointCloud2(height=1, width=n, fields=fields, point_step=24, row_step=24 * n,
                            data=np.ones((n, 3)).tobytes(), is_dense=True))
    # Published once, before `kin echo` exists: only a transient-local subscription gets it.
    code, out, err = kin(graph, "echo", "/arm/database", "--count", "1", "--truncate", "8")
    assert code == 0, err
    assert re.search(r"^width: 200$", out, re.M)
    assert re.search(r"^data: \[(\d+, ){8}'\.\.\.'\]  # \d+ items$", out, re.M), out
    assert "- name: x" in out  # PointField sequence as a block list


@pytest.mark.ros
@pytest.mark.multiprocess
def test_hz_reports_the_command_rate(graph):
    code, out, err = kin(graph, "hz", "/arm/joint_states", "--count", "40", "--window", "20")
    assert code == 0, err
    reports = re.findall(r"average rate: ([\d.]+)\n\tmin: ([\d.]+)s max: ([\d.]+)s "
                         r"std dev: ([\d.]+)s window: (\d+)", out)
    assert reports, out
    rate, lo, hi, _, window = reports[-1]
    assert 0.6 * RATE_HZ < float(rate) < 1.4 * RATE_HZ
    half_ms = 0.0005  # min/max are printed to the millisecond, the rate to 1e-3 Hz
    assert float(lo) - half_ms <= 1 / float(rate) <= float(hi) + half_ms
    assert int(window) <= 21


@pytest.mark.ros
@pytest.mark.multiprocess
def test_command_prints_the_simulators_reply(graph):
    code, out, err = kin(graph, "command", "--namespace", "/arm", "0.3", "-0.2")
    assert code == 0, err
    reply = yaml.safe_load(out)
    from kin_sim.arm import load_arm
    assert np.allclose(reply["end_effector"], load_arm(ARM).fk(np.array([0.3, -0.2])), atol=1e-5)
    assert np.allclose(reply["joint_states"], [0.3, -0.2])


@pytest.mark.ros
@pytest.mark.multiprocess
def test_topic_that_never_appears_is_one_line_exit_1(graph):
    code, out, err = kin(graph, "echo", "/arm/nothing_here", "--timeout", "0.5")
    assert code == 1 and out == ""
    assert err.count("\n") == 1 and err.startswith("kin: error: no publisher on /arm/nothing_here")


@pytest.mark.ros
@pytest.mark.multiprocess
def test_console_script_usage_error_has_no_traceback(graph):
    code, out, err = kin(graph, "echo", "/arm/end_effector", "--type", "nope_msgs/msg/Nothing")
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and "Traceback" not in err and "nope_msgs" in err


# In-process: these fail before any ROS start-up, so main(argv) is enough.
@pytest.mark.parametrize("argv, words", [
    (["echo", "bad name"], "invalid topic name"),
    (["hz", "/a//b"], "invalid topic name"),
    (["record", "x.mcap", "--topics", "/ok", "9lives"], "invalid topic name"),
    (["echo", "/x", "--type", "std_msgs/msg/NoSuchType"], "NoSuchType"),
    (["echo", "/x", "--type", "not a type"], "message type"),
    (["hz", "/x", "--type", "std_srvs/srv/Trigger"], "Trigger"),
    (["sim", "--arm", "configs/arms/no_such_arm.yaml"], "no_such_arm.yaml"),
    (["command", "--namespace", "/a b", "0.1"], "invalid namespace"),
    (["--domain", "500", "nodes"], "--domain"),
    (["topics", "--no-such-option"], "unrecognized"),
    (["hz", "/x", "--count", "3", "--duration", "1"], "not allowed with"),
    (["no-such-verb"], "invalid choice"),
])
def test_user_errors_are_one_line_exit_2(argv, words, capsys):
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.count("\n") == 1 and err.startswith("kin: error: ") and words in err, err
    assert "Traceback" not in err


def test_help_and_missing_verb(capsys):
    assert main(["--help"]) == 0
    assert "record" in capsys.readouterr().out
    assert main([]) == 2


def test_environment_is_restored_after_a_command(monkeypatch, capsys):
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF")
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    assert main(["--domain", "7", "echo", "bad name"]) == 2
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "OFF" and "ROS_DOMAIN_ID" not in os.environ


def test_render_is_yaml_for_nested_and_sequence_fields():
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from sensor_msgs.msg import JointState

    from kin_bringup.introspect import render

    js = JointState(name=["joint0", "joint1"], position=[0.25, float("nan")])
    assert yaml.safe_load(render(js))["name"] == ["joint0", "joint1"]
    assert "position: [0.25, .nan]" in render(js)
    da = DiagnosticArray(status=[DiagnosticStatus(name="/arm/sim", level=b"\x01", message="3: rejected",
                                                  values=[KeyValue(key="mode", value="true")])])
    doc = yaml.safe_load(render(da))
    assert doc["status"][0]["level"] == 1 and doc["status"][0]["message"] == "3: rejected"
    assert doc["status"][0]["values"] == [{"key": "mode", "value": "true"}]  # stays a string


def test_choose_qos_is_compatible_with_every_publisher():
    from rclpy.qos import DurabilityPolicy as D
    from rclpy.qos import QoSProfile
    from rclpy.qos import ReliabilityPolicy as R

    from kin_bringup.introspect import choose_qos

    def pub(r, d):
        return QoSProfile(depth=1, reliability=r, durability=d)

    latched = pub(R.RELIABLE, D.TRANSIENT_LOCAL)
    q = choose_qos([latched], depth=10)
    assert (q.reliability, q.durability, q.depth) == (R.RELIABLE, D.TRANSIENT_LOCAL, 10)
    q = choose_qos([latched, pub(R.BEST_EFFORT, D.VOLATILE)], depth=10)
    assert (q.reliability, q.durability) == (R.BEST_EFFORT, D.VOLATILE)  # the weakest publisher decides
    q = choose_qos([], depth=5)
    assert (q.reliability, q.durability) == (R.RELIABLE, D.VOLATILE)
    q = choose_qos([latched], depth=5, reliability="best_effort", transient_local=False)
    assert (q.reliability, q.durability) == (R.BEST_EFFORT, D.VOLATILE)
