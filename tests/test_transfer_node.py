"""In-process graph of a source robot, a target robot and the transfer node."""

import json
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter

from kin_common import origins, qos
from kin_learner.node import LearnerNode
from kin_sim.node import SimulatorNode
from kin_transfer.node import TransferNode

pytestmark = pytest.mark.ros
SRC = str(Path("configs/arms/makondo_source.yaml").resolve())
TGT = str(Path("configs/arms/makondo_target.yaml").resolve())


def P(**kw):
    return [Parameter(k, value=v) for k, v in kw.items()]


def robots(ros, tmp_path, source_samples=400, at=60, with_source_sim=True):
    if with_source_sim:
        ros.add(SimulatorNode(context=ros.context, namespace="/source", parameter_overrides=P(arm=SRC)))
    src = ros.add(LearnerNode(context=ros.context, namespace="/source", parameter_overrides=P(
        arm=SRC, model="wnn", samples=source_samples, autostart=True, seed=1, **{"babbling.sigma": 0.2})))
    ros.add(SimulatorNode(context=ros.context, namespace="/target", parameter_overrides=P(arm=TGT)))
    tgt = ros.add(LearnerNode(context=ros.context, namespace="/target", parameter_overrides=P(
        arm=TGT, model="wnn", samples=at + 40, transfer_at=at, seed=2, transfer_timeout_s=60.0,
        store=str(tmp_path / "t.db"), run_id="r")))
    return src, tgt


def test_lpa_transfer_through_the_graph(ros, tmp_path):
    src, tgt = robots(ros, tmp_path)
    assert ros.spin_until(lambda: src.state == "done", timeout=60)
    source_before = src.model.database.q.copy()
    report = tmp_path / "transfer.json"
    tr = ros.add(TransferNode(context=ros.context, parameter_overrides=P(
        source_arm=SRC, target_arm=TGT, at=60, report=str(report), method="lpa")))
    tgt.start()
    assert ros.spin_until(lambda: tgt.state == "done", timeout=90), (tr.state, tr.reason, tgt.state)
    db = tgt.model.database
    transferred = np.count_nonzero(db.origin == origins.TRANSFERRED)
    assert tr.state == "done" and transferred == 400
    assert tgt.own_count == 100
    # the transferred points were inserted after the first 60 own samples
    assert np.all(db.added_at[db.origin == origins.TRANSFERRED] == 60)
    rep = json.loads(report.read_text())
    assert rep["method"] == "lpa" and rep["pairs"] == 60 and rep["mapped_points"] == 400
    # 60 guided pairs from early babbling cover little of the workspace; still a good share maps well
    assert rep["share_within_0_01_m"] > 0.3 and rep["errors"]["median"] < 0.02
    # replaying the commands on the source robot did not alter the source database
    assert np.array_equal(src.model.database.q, source_before) and len(src.model) == 400


def test_displacement_transfer_through_the_graph(ros, tmp_path):
    """method displacement: the commands arrive as the source executed them, the positions
    moved by the field fitted on the same 60 pairs, and more of them within 1 cm than LPA's
    bound above."""
    src, tgt = robots(ros, tmp_path)
    assert ros.spin_until(lambda: src.state == "done", timeout=60)
    report = tmp_path / "transfer.json"
    tr = ros.add(TransferNode(context=ros.context, parameter_overrides=P(
        source_arm=SRC, target_arm=TGT, at=60, report=str(report), method="displacement",
        mapping_params="{fit_pairs: 60}")))
    tgt.start()
    assert ros.spin_until(lambda: tgt.state == "done", timeout=90), (tr.state, tr.reason, tgt.state)
    db = tgt.model.database
    moved = db.origin == origins.TRANSFERRED
    assert tr.state == "done" and np.count_nonzero(moved) == 400
    def rows(a):  # the same rows, in any order
        return a[np.lexsort(a.T[::-1])]
    np.testing.assert_array_equal(rows(db.q[moved]), rows(src.model.database.q))
    rep = json.loads(report.read_text())
    assert rep["method"] == "displacement" and rep["pairs"] == 60 and rep["mapped_points"] == 400
    assert rep["share_within_0_01_m"] > 0.6


def test_empty_source_database_abandons_and_target_learns_on(ros, tmp_path):
    # no source simulator: the source learner never collects a sample, its database stays empty
    src, tgt = robots(ros, tmp_path, source_samples=1, with_source_sim=False)
    statuses = []
    ros.node("client").create_subscription(DiagnosticArray, "/diagnostics", statuses.append, qos.EVENTS)
    tr = ros.add(TransferNode(context=ros.context, parameter_overrides=P(
        source_arm=SRC, target_arm=TGT, at=60, reply_timeout_s=0.2, diagnostics_period=0.2)))
    tgt.start()
    assert ros.spin_until(lambda: tgt.state == "done", timeout=60), (tr.state, tgt.state)
    assert tr.state == "abandoned" and tr.reason == "the source database is empty"
    assert np.count_nonzero(tgt.model.database.origin == origins.TRANSFERRED) == 0  # nothing half-inserted
    assert tgt.own_count == 100 and tgt.counters["transfer_timeouts"] == 0  # told, not timed out

    def reported():
        return any(st.level == b"\x02" and "abandoned" in st.message for a in statuses for st in a.status)
    assert ros.spin_until(reported, timeout=5)


def test_bad_mapping_params_are_config_errors(ros):
    from kin_common.errors import ConfigError
    with pytest.raises(ConfigError, match="support_quantile.*displacement"):
        TransferNode(context=ros.context, parameter_overrides=P(
            source_arm=SRC, target_arm=TGT, method="displacement", support_quantile=0.05))
    with pytest.raises(ConfigError, match="c_min"):
        TransferNode(context=ros.context, parameter_overrides=P(
            source_arm=SRC, target_arm=TGT, mapping_params="{c_min: -1}"))
    with pytest.raises(ConfigError, match="mapping_params"):
        TransferNode(context=ros.context, parameter_overrides=P(
            source_arm=SRC, target_arm=TGT, mapping_params="[1, 2]"))


def test_source_vanishing_during_correspondence_collection_abandons_cleanly(ros, tmp_path):
    src, tgt = robots(ros, tmp_path, source_samples=200, at=60)
    assert ros.spin_until(lambda: src.state == "done", timeout=60)
    source_sim = next(n for n in ros._nodes if isinstance(n, SimulatorNode) and n.get_namespace() == "/source")
    tr = ros.add(TransferNode(context=ros.context, parameter_overrides=P(
        source_arm=SRC, target_arm=TGT, at=60, reply_timeout_s=0.2)))
    # Slow the replay down so the simulator can vanish in the middle of it.
    import kin_transfer.node as tn
    tn.WINDOW, old_window = 1, tn.WINDOW
    try:
        tgt.start()
        assert ros.spin_until(lambda: tr.state == "collecting" and 5 <= len(tr._x_source), timeout=30)
        ros.executor.remove_node(source_sim)
        ros._nodes.remove(source_sim)
        source_sim.close()
        source_sim.destroy_node()
        collected = len(tr._x_source)
        assert ros.spin_until(lambda: tgt.state == "done", timeout=60), (tr.state, tgt.state)
    finally:
        tn.WINDOW = old_window
    assert tr.state == "abandoned" and "stopped answering" in tr.reason
    assert collected < 60
    assert np.count_nonzero(tgt.model.database.origin == origins.TRANSFERRED) == 0  # nothing half-inserted
    assert tgt.own_count == 100
    print(f"\nsource simulator vanished after {collected} of 60 correspondence commands: transfer abandoned, "
          f"target inserted 0 transferred samples and completed its 100 own samples")


def test_replay_is_retried_when_the_source_comes_back(ros, tmp_path):
    src, tgt = robots(ros, tmp_path, source_samples=200, at=60)
    assert ros.spin_until(lambda: src.state == "done", timeout=60)
    source_sim = next(n for n in ros._nodes if isinstance(n, SimulatorNode) and n.get_namespace() == "/source")
    tr = ros.add(TransferNode(context=ros.context, parameter_overrides=P(
        source_arm=SRC, target_arm=TGT, at=60, reply_timeout_s=0.2, collection_retries=1, retry_delay_s=0.5)))
    import kin_transfer.node as tn
    tn.WINDOW, old_window = 1, tn.WINDOW
    try:
        tgt.start()
        assert ros.spin_until(lambda: tr.state == "collecting" and len(tr._x_source) >= 5, timeout=30)
        ros.executor.remove_node(source_sim)
        ros._nodes.remove(source_sim)
        source_sim.close()
        source_sim.destroy_node()
        assert ros.spin_until(lambda: tr.counters["collection_retries"] == 1, timeout=10)
        ros.add(SimulatorNode(context=ros.context, namespace="/source", parameter_overrides=P(arm=SRC)))
        assert ros.spin_until(lambda: tgt.state == "done", timeout=60), (tr.state, tr.reason)
    finally:
        tn.WINDOW = old_window
    assert tr.state == "done" and tr.report["pairs"] == 60
    assert np.count_nonzero(tgt.model.database.origin == origins.TRANSFERRED) == 200
