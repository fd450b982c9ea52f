"""In-process graph: simulator + learner + evaluator (and a test client) in one Context."""

import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import Pose, PoseArray
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2
from trajectory_msgs.msg import JointTrajectory

from kin_common import origins, qos
from kin_common.cloud import SampleBatch, from_cloud, to_cloud
from kin_eval.node import EvaluatorNode, evaluation_from_status
from kin_learner.babbling import GoalBabbler
from kin_learner.models import make_model
from kin_learner.node import LearnerNode
from kin_learner.store import SampleStore
from kin_learner.trust import TrustedAnswers
from kin_sim.arm import load_arm
from kin_sim.node import SimulatorNode

pytestmark = pytest.mark.ros
ARM = str(Path("configs/arms/two_link.yaml").resolve())


def params(**kw):
    return [Parameter(k, value=v) for k, v in kw.items()]


def graph(ros, tmp_path, evaluator=True, **learner):
    ros.add(SimulatorNode(context=ros.context, namespace="/arm", parameter_overrides=params(arm=ARM)))
    lp = dict(arm=ARM, model="wnn", samples=300, eval_every=100, store=str(tmp_path / "s.db"), run_id="t", seed=3)
    lp.update(learner)
    learner_node = ros.add(LearnerNode(context=ros.context, namespace="/arm", parameter_overrides=params(**lp)))
    ev = ros.add(EvaluatorNode(context=ros.context, namespace="/arm",
                               parameter_overrides=params(arm=ARM, model_label="wnn"))) if evaluator else None
    return learner_node, ev


def test_babbling_through_the_graph_equals_babbling_against_analytic_kinematics(ros, tmp_path):
    learner, _ = graph(ros, tmp_path, samples=300, autostart=True)
    evals = []
    client = ros.node("client")
    client.create_subscription(DiagnosticStatus, "/arm/evaluation", lambda m: evals.append(evaluation_from_status(m)), qos.EVENTS)
    assert ros.spin_until(lambda: len(evals) == 3, timeout=60)
    assert [e.samples for e in evals] == [100, 200, 300]  # evaluations at exact sample counts
    assert learner.state == "done" and learner.own_count == 300
    # The same seed babbling synchronously against the analytic arm gives the same database:
    # the graph (lockstep, evaluation pauses) changes nothing in what is learnt.
    arm = load_arm(ARM)
    ref = make_model("wnn", arm.dof, arm.limits)
    GoalBabbler.for_arm(ref, arm, seed=3, sigma=0.05, sigma_delta_ratio=0.1).run(arm.fk, 300)
    assert np.allclose(learner.model.database.q, ref.database.q, atol=1e-6)
    assert np.allclose(learner.model.database.x, ref.database.x, atol=1e-6)
    with SampleStore(tmp_path / "s.db", run="t", robot="arm") as s:
        rows = s.load()
    assert len(rows["idx"]) == 300 and rows["idx"].tolist() == list(range(300))
    assert np.array_equal(rows["q"], learner.model.database.q)


def test_frontier_goals_through_the_graph_equal_the_pure_babbler(ros, tmp_path):
    # the babbling.frontier_* parameters reach the babbler: the same database as in pure code
    learner, _ = graph(ros, tmp_path, evaluator=False, samples=120, eval_every=0, autostart=True,
                       **{"babbling.goals": "frontier", "babbling.frontier_candidates": 3,
                          "babbling.frontier_reach": 0.15})
    assert ros.spin_until(lambda: learner.state == "done", timeout=60)
    arm = load_arm(ARM)
    ref = make_model("wnn", arm.dof, arm.limits)
    GoalBabbler.for_arm(ref, arm, seed=3, sigma=0.05, sigma_delta_ratio=0.1, goals="frontier",
                        frontier_candidates=3, frontier_reach=0.15).run(arm.fk, 120)
    assert learner.babbler.goals == "frontier" and learner.babbler.frontier_reach == 0.15
    assert np.allclose(learner.model.database.q, ref.database.q, atol=1e-6)


def test_a_reader_that_matches_after_the_evaluations_still_gets_them(ros, tmp_path):
    # A short run can end before the orchestrator's reader and the evaluator's writer have
    # matched each other; its evaluations must still reach the orchestrator (qos.RESULTS).
    learner, ev = graph(ros, tmp_path, samples=300, autostart=True)
    assert ros.spin_until(lambda: len(ev.evaluations) == 3, timeout=60)
    late = []
    client = ros.node("late_client")
    client.create_subscription(DiagnosticStatus, "/arm/evaluation", lambda m: late.append(evaluation_from_status(m)),
                               qos.RESULTS)
    assert ros.spin_until(lambda: len(late) == 3, timeout=10)
    assert [e.samples for e in late] == [100, 200, 300]
    assert [e.reaching_rate for e in late] == [e.reaching_rate for e in ev.evaluations]


def test_the_first_command_waits_for_the_simulator_instead_of_its_resend(ros, tmp_path):
    # Started before its simulator exists, the learner sends nothing into the void: babbling
    # begins once the link is matched, not a reply timeout (here 20 s) later after a resend.
    learner = ros.add(LearnerNode(context=ros.context, namespace="/arm", parameter_overrides=params(
        arm=ARM, model="wnn", samples=30, autostart=True, reply_timeout_s=20.0, seed=1)))
    ros.spin_for(0.3)  # the learner is babbling, with no simulator to answer
    assert learner.state == "babbling" and learner.own_count == 0
    t0 = time.monotonic()
    ros.add(SimulatorNode(context=ros.context, namespace="/arm", parameter_overrides=params(arm=ARM)))
    assert ros.spin_until(lambda: learner.state == "done", timeout=10.0)
    assert time.monotonic() - t0 < 5.0  # far below the resend
    assert learner.counters["timeouts"] == 0 and learner.own_count == 30


def test_a_pause_during_the_link_wait_waits_afresh_when_babbling_resumes(ros, tmp_path):
    from std_srvs.srv import Trigger

    learner = ros.add(LearnerNode(context=ros.context, namespace="/arm", parameter_overrides=params(
        arm=ARM, model="wnn", samples=30, autostart=True, reply_timeout_s=20.0, seed=1)))
    assert ros.spin_until(lambda: learner._link_wait is not None, timeout=5.0)  # waiting for a simulator
    learner._srv_pause(Trigger.Request(), Trigger.Response())
    assert ros.spin_until(lambda: learner._link_wait is None, timeout=5.0)  # the wait and its timer dropped
    assert learner.state == "paused" and not learner._linked and learner.own_count == 0
    ros.add(SimulatorNode(context=ros.context, namespace="/arm", parameter_overrides=params(arm=ARM)))
    learner.start()  # a new wait, which the simulator's link ends
    assert ros.spin_until(lambda: learner.state == "done", timeout=10.0)
    assert learner.counters["timeouts"] == 0 and learner.own_count == 30


def test_an_evaluation_request_waits_for_a_learner_to_read_it(ros):
    # The checkpoint is latched and can reach the evaluator before its request writer has
    # matched the learner's reader; the request then waits for the reader instead of being lost
    # (and sent again a reply timeout later).
    from std_msgs.msg import UInt64

    # Held for most of its reply timeout (here 2 s), it gets the whole timeout once it is sent.
    ev = ros.add(EvaluatorNode(context=ros.context, namespace="/arm", parameter_overrides=params(
        arm=ARM, grid_count=16, reply_timeout_s=2.0)))
    fake = ros.node("fake_learner")
    fake.create_publisher(UInt64, "/arm/checkpoint", qos.LATCHED).publish(UInt64(data=10))
    assert ros.spin_until(lambda: ev._pending is not None, timeout=5)
    held_since = ev._pending[2]
    ros.spin_for(1.4)  # held, with no reader to send it to
    assert ev._unsent is not None and ev.counters["request_timeouts"] == 0
    requests = []
    fake.create_subscription(PoseArray, "/arm/inverse/request", requests.append, qos.EVENTS)
    assert ros.spin_until(lambda: requests, timeout=5)
    ros.spin_for(0.9)  # past 2 s from the first try, but within 2 s of the send: not sent again
    assert len(requests) == 1 and len(requests[0].poses) == len(ev.goals)
    assert ev.counters["request_timeouts"] == 0 and ev._pending[2] > held_since + 1.0


def test_answer_parameters_change_the_answers_and_not_the_babbling(ros, tmp_path):
    # answer.<key>: the evaluator's answers come from a model with those parameters over the
    # same database; babbling (which asks the learner's own model) is the same sample for sample.
    learners = []
    for name, extra in (("plain", {}), ("held", {"answer.spread_damping": 0.5}),
                        ("checked", {"answer.spread_damping": 0.5, "trust.enabled": True, "trust.fallback": "own"})):
        ros.add(SimulatorNode(context=ros.context, namespace=f"/{name}", parameter_overrides=params(arm=ARM)))
        learners.append(ros.add(LearnerNode(context=ros.context, namespace=f"/{name}", parameter_overrides=params(
            arm=ARM, model="llm", samples=200, autostart=True, seed=5, **extra))))
    plain, held, checked = learners
    assert ros.spin_until(lambda: plain.state == held.state == checked.state == "done", timeout=60)
    # with trust: the checks' answers (TrustedModel.answering), over the checked model's database
    assert isinstance(checked.answer_model, TrustedAnswers) and checked.answer_model.database is checked.model.database
    assert checked.answer_model.params()["spread_damping"] == 0.5 and checked.model.params()["spread_damping"] == 0.0
    assert np.array_equal(checked.model.database.q, plain.model.database.q)
    assert plain.answer_model is plain.model and held.answer_model is not held.model
    assert held.answer_model.database is held.model.database
    assert held.answer_model.params()["spread_damping"] == 0.5 and held.model.params()["spread_damping"] == 0.0
    assert np.array_equal(plain.model.database.q, held.model.database.q)
    replies = {}
    client = ros.node("client")
    goals = np.array([[0.9, 0.4], [0.2, -0.8], [1.1, 0.0]])
    for name in ("plain", "held", "checked"):
        client.create_subscription(JointTrajectory, f"/{name}/inverse/reply", lambda m, n=name: replies.setdefault(n, m),
                                   qos.EVENTS)
        pub = client.create_publisher(PoseArray, f"/{name}/inverse/request", qos.EVENTS)
        assert ros.spin_until(lambda p=pub: p.get_subscription_count() > 0)
        req = PoseArray(poses=[Pose() for _ in goals])
        for p, g in zip(req.poses, goals, strict=True):
            p.position.x, p.position.y = g
        pub.publish(req)
    assert ros.spin_until(lambda: len(replies) == 3, timeout=10)
    got = {n: np.array([p.positions for p in m.points]) for n, m in replies.items()}
    assert np.array_equal(got["plain"], plain.model.inverse_batch(goals))
    assert np.array_equal(got["held"], held.answer_model.inverse_batch(goals))
    assert np.array_equal(got["checked"], got["held"])  # no transfer: the checks change nothing
    assert not np.allclose(got["plain"], got["held"], atol=1e-6)


def test_inverse_request_reply_and_bad_requests(ros, tmp_path):
    learner, _ = graph(ros, tmp_path, evaluator=False, samples=50, eval_every=0, autostart=True)
    assert ros.spin_until(lambda: learner.state == "done", timeout=30)
    replies = []
    client = ros.node("client")
    client.create_subscription(JointTrajectory, "/arm/inverse/reply", replies.append, qos.EVENTS)
    pub = client.create_publisher(PoseArray, "/arm/inverse/request", qos.EVENTS)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    goals = np.array([[0.8, 0.3], [0.5, -0.6]])
    req = PoseArray(poses=[Pose() for _ in goals])
    for p, g in zip(req.poses, goals, strict=True):
        p.position.x, p.position.y = g
    req.header.stamp.sec, req.header.stamp.nanosec = 42, 7
    pub.publish(req)
    bad = PoseArray(poses=[Pose()])
    bad.poses[0].position.x = float("nan")
    pub.publish(bad)
    pub.publish(PoseArray())
    assert ros.spin_until(lambda: learner.counters["rejected_requests"] == 2 and replies, timeout=10)
    r = replies[0]
    assert (r.header.stamp.sec, r.header.stamp.nanosec) == (42, 7) and r.header.frame_id == "50"
    q = np.array([p.positions for p in r.points])
    assert np.allclose(q, learner.model.inverse_batch(goals))
    assert len(replies) == 1


def test_transferred_batch_inserted_once_and_bad_rows_rejected(ros, tmp_path):
    learner, _ = graph(ros, tmp_path, evaluator=False, samples=40, eval_every=0, transfer_at=20,
                       autostart=True, transfer_timeout_s=30.0)
    assert ros.spin_until(lambda: learner.state == "await_transfer", timeout=30)
    assert learner.own_count == 20
    client = ros.node("client")
    pub = client.create_publisher(PointCloud2, "/arm/transferred_samples", qos.LATCHED)
    arm = load_arm(ARM)
    q = arm.sample_q(np.random.default_rng(0), 10)
    x = arm.fk(q)
    x[3] = np.nan  # a corrupt row: rejected and counted, the rest inserted
    pub.publish(to_cloud(SampleBatch(q, x, np.arange(10), np.full(10, origins.TRANSFERRED))))
    assert ros.spin_until(lambda: learner.state == "done", timeout=30)
    db = learner.model.database
    assert np.count_nonzero(db.origin == origins.TRANSFERRED) == 9
    assert learner.counters["rejected_transferred_rows"] == 1 and learner.own_count == 40
    # the latched batch again (a reconnect): not inserted twice
    pub.publish(to_cloud(SampleBatch(q, arm.fk(q), np.arange(10), np.full(10, origins.TRANSFERRED))))
    ros.spin_for(0.3)
    assert np.count_nonzero(db.origin == origins.TRANSFERRED) == 9
    with SampleStore(tmp_path / "s.db", run="t", robot="arm") as s:
        rows = s.load()
    assert np.count_nonzero(rows["origin"] == origins.TRANSFERRED) == 9 and len(rows["idx"]) == 49
    # the latched snapshot holds everything
    snaps = []
    client.create_subscription(PointCloud2, "/arm/database", snaps.append, qos.LATCHED)
    assert ros.spin_until(lambda: snaps, timeout=5)
    assert len(from_cloud(snaps[-1], dof=2)) == 49


def test_transfer_wait_times_out_and_learning_goes_on(ros, tmp_path):
    learner, _ = graph(ros, tmp_path, evaluator=False, samples=30, eval_every=0, transfer_at=10,
                       autostart=True, transfer_timeout_s=0.3)
    assert ros.spin_until(lambda: learner.state == "done", timeout=30)
    assert learner.counters["transfer_timeouts"] == 1 and learner.own_count == 30


def test_transfer_given_up_stays_given_up_after_a_restart(ros, tmp_path):
    """The store notes that the transfer is over; a learner restarted on it neither waits
    again nor inserts a (latched) batch that arrives late."""
    learner, _ = graph(ros, tmp_path, evaluator=False, samples=30, eval_every=0, transfer_at=10,
                       autostart=True, transfer_timeout_s=0.3)
    assert ros.spin_until(lambda: learner.state == "done", timeout=30)
    ros.executor.remove_node(learner)
    learner.close()
    learner.destroy_node()
    ros._nodes.remove(learner)
    with SampleStore(tmp_path / "s.db", run="t", robot="arm") as s:
        assert s.note("transfer") == "given up at 10 own samples"
    # transfer_at=0: a learner that never gave up would insert any batch at once
    again = ros.add(LearnerNode(context=ros.context, namespace="/arm", parameter_overrides=params(
        arm=ARM, model="wnn", samples=30, eval_every=0, store=str(tmp_path / "s.db"), run_id="t", seed=3)))
    assert again.transfer_applied and again.own_count == 30
    arm = load_arm(ARM)
    q = arm.sample_q(np.random.default_rng(0), 5)
    pub = ros.node("client").create_publisher(PointCloud2, "/arm/transferred_samples", qos.LATCHED)
    pub.publish(to_cloud(SampleBatch(q, arm.fk(q), np.arange(5), np.full(5, origins.TRANSFERRED))))
    assert ros.spin_until(lambda: again.counters["transfer_batches_ignored"] == 1, timeout=10)
    assert not np.any(again.model.database.origin == origins.TRANSFERRED)


def test_bad_model_parameter_is_a_config_error(ros, tmp_path):
    from rclpy.exceptions import InvalidParameterValueException

    from kin_common.errors import ConfigError
    with pytest.raises((ConfigError, InvalidParameterValueException)):
        LearnerNode(context=ros.context, namespace="/arm", parameter_overrides=params(arm=ARM, model="knn"))


def test_start_is_idempotent_even_after_the_run_is_done(ros, tmp_path):
    """A caller whose first start reply was lost asks again; by then the learner may be done,
    and that second answer must not read as a failure (it failed a CI run once)."""
    from std_srvs.srv import Trigger

    learner, _ = graph(ros, tmp_path, evaluator=False, samples=40, eval_every=0)
    client = ros.node("client").create_client(Trigger, "/arm/learner/start")
    assert ros.spin_until(client.service_is_ready, timeout=10)
    replies = []
    for _ in range(2):
        fut = client.call_async(Trigger.Request())
        assert ros.spin_until(fut.done, timeout=10)
        replies.append(fut.result())
    assert ros.spin_until(lambda: learner.state == "done", timeout=30)
    fut = client.call_async(Trigger.Request())
    assert ros.spin_until(fut.done, timeout=10)
    replies.append(fut.result())
    assert all(r.success for r in replies), [r.message for r in replies]
    assert replies[-1].message == "done at 40 samples" and learner.own_count == 40
