"""In-process graph: a simulator node and a test client in one Context."""

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from kin_common import qos
from kin_common.lockstep import LockstepClient
from kin_sim.arm import load_arm
from kin_sim.node import SimulatorNode

pytestmark = pytest.mark.ros
ARM = "configs/arms/two_link.yaml"


def make_sim(ros, **params):
    overrides = [Parameter("arm", value=ARM), Parameter("diagnostics_period", value=0.1)]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    return ros.add(SimulatorNode(context=ros.context, namespace="/arm", parameter_overrides=overrides))


def test_replies_carry_the_command_stamp_and_match_fk(ros):
    sim = make_sim(ros)
    _, pub, states, ees = ros.sim_client()
    arm = load_arm(ARM)
    cmds = arm.sample_q(np.random.default_rng(1), 20)
    for i, q in enumerate(cmds):
        msg = JointState(position=q.tolist())
        msg.header.stamp.sec, msg.header.stamp.nanosec = 100, i
        pub.publish(msg)
    assert ros.spin_until(lambda: len(states) == 20 and len(ees) == 20)
    for i, (s, e, q) in enumerate(zip(states, ees, cmds, strict=True)):
        assert (s.header.stamp.sec, s.header.stamp.nanosec) == (100, i)
        assert (e.header.stamp.sec, e.header.stamp.nanosec) == (100, i)
        assert e.header.frame_id == "arm/base"
        assert np.allclose([e.point.x, e.point.y], arm.fk(q), atol=1e-6)
        assert list(s.name) == ["joint0", "joint1"]
    assert sim.counters["commands"] == 20


def test_clamps_rejects_and_reports_counts(ros):
    sim = make_sim(ros)
    client, pub, _, ees = ros.sim_client()
    diags = []
    client.create_subscription(DiagnosticArray, "/diagnostics", diags.append, qos.EVENTS)
    bad = [[np.nan, 0.0], [0.0], [0.1, 0.2, 0.3], [np.inf, 1.0]]
    for q in bad:
        pub.publish(JointState(position=q))
    pub.publish(JointState(name=["x", "y"], position=[0.0, 0.0]))
    pub.publish(JointState(position=[5.0, -5.0]))  # clamped to the limits, then executed
    assert ros.spin_until(lambda: len(ees) == 1)
    ros.spin_for(0.2)  # nothing else may arrive: rejected commands are answered by nothing
    assert len(ees) == 1
    assert np.allclose([ees[0].point.x, ees[0].point.y], load_arm(ARM).fk([np.pi / 2, -np.pi / 2]), atol=1e-6)
    c = sim.counters
    assert (c["rejected_non_finite"], c["rejected_wrong_size"], c["rejected_wrong_names"], c["clamped"]) == (2, 2, 1, 1)

    def reported():
        for d in diags:
            for st in d.status:
                vals = {kv.key: kv.value for kv in st.values}
                if st.name == "/arm/sim" and vals.get("rejected_non_finite") == "2" and vals.get("clamped") == "1":
                    return True
        return False
    assert ros.spin_until(reported, timeout=3.0)


def test_lockstep_client_round_trips(ros):
    make_sim(ros)
    client = ros.node("client")
    arm = load_arm(ARM)
    done = []
    lock = LockstepClient(client, arm.dof, arm.joint_names, prefix="/arm",
                          on_done=lambda tag, q, qr, x: done.append((tag, q, x)))
    assert ros.spin_until(lock.ready)
    tags = [lock.send(q) for q in arm.sample_q(np.random.default_rng(2), 10)]
    assert ros.spin_until(lambda: len(done) == 10)
    assert [d[0] for d in done] == tags
    for _, q, x in done:
        assert np.allclose(x, arm.fk(q), atol=1e-6)
    assert lock.counters["replies_unmatched"] == 0 and lock.busy == 0


def test_lockstep_client_gives_up_without_a_simulator(ros):
    client = ros.node("client")
    failed = []
    lock = LockstepClient(client, 2, ("joint0", "joint1"), prefix="/nobody", timeout_s=0.2, retries=1,
                          on_failed=lambda tag, q: failed.append(tag))
    tag = lock.send(np.zeros(2))
    assert ros.spin_until(lambda: failed == [tag], timeout=3.0)
    assert lock.counters["retries"] == 1 and lock.counters["gave_up"] == 1


def test_a_resent_command_is_answered_again_without_executing_twice(ros):
    sim = make_sim(ros, noise_std=0.01, seed=4)
    _, pub, _, ees = ros.sim_client()
    msg = JointState(position=[0.2, 0.1])
    msg.header.stamp.sec, msg.header.stamp.nanosec = 7, 1
    pub.publish(msg)
    pub.publish(msg)  # a lockstep retry: same stamp, same command
    other = JointState(position=[0.3, 0.1])
    other.header.stamp = msg.header.stamp  # same stamp, another command: executed
    pub.publish(other)
    assert ros.spin_until(lambda: len(ees) == 3)
    assert (ees[0].point.x, ees[0].point.y) == (ees[1].point.x, ees[1].point.y)  # the same noisy reading
    assert sim.counters["commands"] == 2 and sim.counters["repeats_answered"] == 1
