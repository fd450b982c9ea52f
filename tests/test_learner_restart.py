"""Durability: a learner killed with SIGKILL and restarted on the same store resumes with every
committed sample, none twice, and answers as the model rebuilt from those samples does."""

from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import Pose, PoseArray
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import UInt64
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from kin_bringup.orchestrator import write_params
from kin_bringup.process import start_node
from kin_common import qos
from kin_common.cloud import from_cloud
from kin_learner.models import make_model
from kin_learner.store import SampleStore
from kin_sim.arm import load_arm

pytestmark = [pytest.mark.ros, pytest.mark.multiprocess]
ARM = str(Path("configs/arms/three_link_target.yaml").resolve())


def stored(path):
    with SampleStore(path, run="r", robot="arm") as s:
        return s.load()


def test_sigkill_and_restart_loses_nothing(graph_env, ros, tmp_path):
    db = tmp_path / "store.db"
    lp = {"arm": ARM, "model": "wnn", "samples": 600, "store": str(db), "run_id": "r", "seed": 4}
    sim = start_node("sim", env=graph_env, log_dir=tmp_path, namespace="/arm", params={"arm": ARM})
    procs = [sim]
    try:
        # The learner publishes rows on `samples` only after committing them: every row seen there
        # before the kill is a sample the learner had committed, and must survive it.
        announced = []
        watcher = ros.node("watcher")
        sub = watcher.create_subscription(
            PointCloud2, "/arm/samples", lambda m: announced.extend(from_cloud(m, dof=3).index.tolist()), qos.SAMPLES)
        first = start_node("learner", env=graph_env, log_dir=tmp_path, name="learner1", namespace="/arm",
                           params_file=write_params(tmp_path / "l1.yaml", dict(lp, autostart=False, samples_batch=10)))
        procs.append(first)
        # Babbling starts once the watcher is matched: 600 samples take under a second, which a
        # learner started at once could finish before discovery let the watcher see any of them.
        assert ros.spin_until(lambda: sub.get_publisher_count() > 0, timeout=30), first.tail()
        go = watcher.create_client(Trigger, "/arm/learner/start")
        assert ros.spin_until(go.service_is_ready, timeout=10), first.tail()
        started = go.call_async(Trigger.Request())
        assert ros.spin_until(started.done, timeout=10) and started.result().success
        assert ros.spin_until(lambda: len(announced) >= 250, timeout=60), first.tail()
        first.kill()  # SIGKILL in the middle of babbling
        before_kill = set(announced)  # (the watcher goes on collecting the second learner's rows)
        rows = stored(db)
        n1 = len(rows["idx"])
        assert n1 < 600
        assert before_kill <= set(rows["idx"].tolist())  # nothing committed was lost
        assert rows["idx"].tolist() == list(range(n1))  # in order, once

        second = start_node("learner", env=graph_env, log_dir=tmp_path, name="learner2", namespace="/arm",
                            params_file=write_params(tmp_path / "l2.yaml", dict(lp, autostart=False)))
        procs.append(second)
        client = ros.node("client")
        replies, checkpoints = [], []
        client.create_subscription(JointTrajectory, "/arm/inverse/reply", replies.append, qos.EVENTS)
        client.create_subscription(UInt64, "/arm/checkpoint", lambda m: checkpoints.append(m.data), qos.LATCHED)
        pub = client.create_publisher(PoseArray, "/arm/inverse/request", qos.EVENTS)
        assert ros.spin_until(lambda: pub.get_subscription_count() > 0, timeout=30), second.tail()
        arm = load_arm(ARM)
        goals = np.array([[0.9, 0.2], [0.3, 0.8], [0.6, -0.5]])
        req = PoseArray(poses=[Pose() for _ in goals])
        for p, g in zip(req.poses, goals, strict=True):
            p.position.x, p.position.y = g
        # The killed learner's endpoints stay in the graph until its DDS lease runs out, so a match
        # does not prove the new learner is listening yet: ask again until it answers (as the
        # evaluator does).
        for _ in range(20):
            pub.publish(req)
            if ros.spin_until(lambda: replies, timeout=1.0):
                break
        assert replies, second.tail()
        assert replies[0].header.frame_id == str(n1)  # resumed at the same sample count
        ref = make_model("wnn", arm.dof, arm.limits)
        ref.update_batch(rows["q"], rows["x"], origin=rows["origin"])
        answered = np.array([p.positions for p in replies[0].points])
        assert np.allclose(answered, ref.inverse_batch(goals), atol=1e-12)  # the same model answers

        start = client.create_client(Trigger, "/arm/learner/start")
        assert ros.spin_until(start.service_is_ready, timeout=10)
        fut = start.call_async(Trigger.Request())
        assert ros.spin_until(fut.done, timeout=10) and fut.result().success
        assert ros.spin_until(lambda: 600 in checkpoints, timeout=60), second.tail()
        final = stored(db)
        assert final["idx"].tolist() == list(range(600))  # none lost, none twice
        assert np.array_equal(final["q"][:n1], rows["q"])
        print(f"\nSIGKILL after {len(before_kill)} announced samples: all {len(before_kill)} kept "
              f"({n1} in the store), 0 duplicated; run completed at 600")
    finally:
        for p in procs:
            p.stop()
