"""Workspace coverage: reachable 5 mm cells from the arm, the share the own samples visited, and
the evaluator reporting it at every evaluation."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.parameter import Parameter

from kin_common import qos
from kin_eval.coverage import COVERAGE_CELL_M, coverage, coverage_cells
from kin_eval.grid import is_reachable
from kin_eval.metrics import Evaluation
from kin_eval.node import EvaluatorNode, evaluation_from_status
from kin_learner.babbling import GoalBabbler
from kin_learner.models import make_model
from kin_learner.node import LearnerNode
from kin_sim.arm import load_arm
from kin_sim.node import SimulatorNode

ROOT = Path(__file__).resolve().parents[1]
ARM = load_arm(ROOT / "configs/arms/two_link.yaml")


def test_reachable_cells_match_the_arm():
    cells = coverage_cells(ARM)
    assert cells.cell_m == COVERAGE_CELL_M
    # The workspace of the two-link arm (links 0.7, 0.5, both joints in [-pi/2, pi/2]) is the
    # half disc of radius 1.2 minus the part closer than the elbow sweep allows: its area by
    # a dense sample of the joint space, against the cells' area.
    x = ARM.fk(ARM.sample_q(np.random.default_rng(0), 400_000))
    filled = len(np.unique(np.floor(x / 0.005), axis=0)) * 0.005**2
    assert cells.reachable * 0.005**2 == pytest.approx(filled, rel=0.05)
    # every posture's end effector lies in a reachable cell
    assert np.all(cells.mask.reshape(-1)[cells.cell_ids(x[:20_000])])
    # the centres of a random set of cells agree with the IK check
    ny, nx = cells.mask.shape
    rng = np.random.default_rng(1)
    i, j = rng.integers(0, ny, 400), rng.integers(0, nx, 400)
    centres = np.column_stack([cells.x0 + (j + 0.5) * cells.cell_m, cells.y0 + (i + 0.5) * cells.cell_m])
    agree = cells.mask[i, j] == is_reachable(ARM, centres, tol=cells.cell_m * np.sqrt(0.5))
    assert agree.mean() > 0.99


def test_coverage_counts_reachable_cells_near_the_samples():
    cells = coverage_cells(ARM)
    assert coverage(cells, np.empty((0, 2))) == 0.0
    p = ARM.fk(ARM.home)
    one = coverage(cells, p[None], radius_m=0.0)
    assert one == pytest.approx(1 / cells.reachable)
    # the same cell twice, a point outside the raster and a NaN add nothing
    assert coverage(cells, np.array([p, p + 1e-4, [-5.0, 0.0], [np.nan, 0.0]]), radius_m=0.0) == one
    # with the 2 cm radius: a disc of cells (4 cells of 5 mm across its radius), all reachable
    # around a point well inside the workspace
    inner = ARM.fk(np.array([0.3, 0.8]))
    assert coverage(cells, inner[None]) * cells.reachable == np.count_nonzero(
        np.add.outer(np.arange(-4, 5) ** 2, np.arange(-4, 5) ** 2) <= 16)
    x = ARM.fk(ARM.sample_q(np.random.default_rng(2), 2000))
    c = coverage(cells, x)
    assert 0 < c < 1 and c > coverage(cells, x, radius_m=0.01)
    assert coverage(cells, np.vstack([x, x[::-1]])) == c
    assert coverage(cells, x[:500]) < c
    assert coverage(cells, ARM.fk(ARM.sample_q(np.random.default_rng(3), 50_000))) > 0.99


def test_coverage_marks_disks_exactly_as_a_dilation_would():
    """coverage_of_cells marks each visited cell's disk directly when they are few, and dilates
    the raster when they are many: both against scipy's binary_dilation (zero border), with
    cells on the raster's edges and corners."""
    from scipy.ndimage import binary_dilation

    from kin_eval.coverage import CoverageCells, coverage_of_cells

    rng = np.random.default_rng(4)
    mask = rng.random((23, 31)) < 0.7
    cells = CoverageCells(mask=mask, x0=0.0, y0=0.0, cell_m=0.005)
    ny, nx = mask.shape
    corners = [0, nx - 1, (ny - 1) * nx, ny * nx - 1, nx, 2 * nx - 1]
    for n in (1, 3, 12, 40, 400):  # from a few disks to more marks than cells (the dilation)
        for radius_m in (0.0, 0.005, 0.02, 0.03):
            ids = np.r_[corners[: min(n, 6)], rng.integers(-1, mask.size, n)]
            visited = np.zeros(mask.size, dtype=bool)
            visited[ids[ids >= 0]] = True
            r = round(radius_m / 0.005)
            di, dj = np.mgrid[-r : r + 1, -r : r + 1]
            want = binary_dilation(visited.reshape(mask.shape), structure=di**2 + dj**2 <= r * r)
            assert coverage_of_cells(cells, ids, radius_m) == np.count_nonzero(want & mask) / mask.sum(), (n, radius_m)


def test_babbling_coverage_grows_with_samples():
    model = make_model("llm", ARM.dof, ARM.limits)
    b = GoalBabbler.for_arm(model, ARM, seed=0, sigma=0.2, sigma_delta_ratio=1.0)
    cells = coverage_cells(ARM)
    values = []
    for _ in range(3):
        b.run(ARM.fk, 300)
        values.append(coverage(cells, model.database.x))
    assert values[0] < values[1] < values[2]


# -- through the graph ------------------------------------------------------------------------


def params(**kw):
    return [Parameter(k, value=v) for k, v in kw.items()]


@pytest.mark.ros
def test_evaluator_reports_the_coverage_of_the_first_own_samples(ros, tmp_path):
    arm = str(ROOT / "configs/arms/two_link.yaml")
    ros.add(SimulatorNode(context=ros.context, namespace="/arm", parameter_overrides=params(arm=arm)))
    learner = ros.add(LearnerNode(context=ros.context, namespace="/arm", parameter_overrides=params(
        arm=arm, model="wnn", samples=300, eval_every=100, seed=3, autostart=True, samples_batch=70)))
    ros.add(EvaluatorNode(context=ros.context, namespace="/arm", parameter_overrides=params(arm=arm, model_label="wnn")))
    evals: list[Evaluation] = []
    client = ros.node("client")
    client.create_subscription(DiagnosticStatus, "/arm/evaluation", lambda m: evals.append(evaluation_from_status(m)),
                               qos.EVENTS)
    assert ros.spin_until(lambda: len(evals) == 3, timeout=60)
    cells = coverage_cells(ARM)
    x = learner.model.database.x
    for ev in evals:
        assert not math.isnan(ev.coverage)
        assert ev.coverage == pytest.approx(coverage(cells, x[: ev.samples]), abs=1e-12)
    assert evals[0].coverage < evals[2].coverage


@pytest.mark.ros
def test_an_evaluation_waits_for_own_samples_still_in_transit(ros):
    """The learner's rows reach the evaluator on another topic than its inverse reply: an
    evaluation is held until they are in (or samples_wait_s passes: coverage nan), in order."""
    from geometry_msgs.msg import PoseArray
    from sensor_msgs.msg import PointCloud2
    from std_msgs.msg import UInt64
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from kin_common.cloud import SampleBatch, to_cloud

    arm = str(ROOT / "configs/arms/two_link.yaml")
    ev_node = ros.add(EvaluatorNode(context=ros.context, namespace="/arm",
                                    parameter_overrides=params(arm=arm, samples_wait_s=1.0)))
    client = ros.node("fake_learner")
    evals: list[Evaluation] = []
    client.create_subscription(DiagnosticStatus, "/arm/evaluation", lambda m: evals.append(evaluation_from_status(m)),
                               qos.EVENTS)
    samples_pub = client.create_publisher(PointCloud2, "/arm/samples", qos.SAMPLES)
    checkpoint_pub = client.create_publisher(UInt64, "/arm/checkpoint", qos.LATCHED)
    reply_pub = client.create_publisher(JointTrajectory, "/arm/inverse/reply", qos.EVENTS)
    requests = []

    def answer(msg):
        requests.append(msg)
        reply = JointTrajectory(header=msg.header)
        reply.points = [JointTrajectoryPoint(positions=[0.0, 0.0]) for _ in msg.poses]
        reply_pub.publish(reply)

    client.create_subscription(PoseArray, "/arm/inverse/request", answer, qos.EVENTS)
    q = ARM.sample_q(np.random.default_rng(4), 100)
    x = ARM.fk(q)
    assert ros.spin_until(lambda: samples_pub.get_subscription_count() and checkpoint_pub.get_subscription_count()
                          and reply_pub.get_subscription_count(), timeout=20)
    checkpoint_pub.publish(UInt64(data=100))
    assert ros.spin_until(lambda: len(requests) == 1, timeout=20)
    assert not ros.spin_until(lambda: evals, timeout=0.3)  # held: no own samples yet
    origin = np.array([0] * 60 + [1] * 40)  # 40 transferred rows do not count
    samples_pub.publish(to_cloud(SampleBatch(q=q[:50], x=x[:50], index=np.arange(50), origin=origin[:50])))
    samples_pub.publish(to_cloud(SampleBatch(q=q, x=x, index=np.arange(100), origin=origin)))  # a repeat too
    checkpoint_pub.publish(UInt64(data=60))  # a second evaluation, at the 60 own samples that are in
    assert ros.spin_until(lambda: len(evals) == 2, timeout=20)
    cells = coverage_cells(ARM)
    assert [e.samples for e in evals] == [100, 60]
    assert math.isnan(evals[0].coverage) and ev_node.counters["coverage_incomplete"] == 1  # only 60 own
    assert evals[1].coverage == pytest.approx(coverage(cells, x[:60]), abs=1e-12)


def test_coverage_goes_into_summary_and_curves(tmp_path):
    from kin_eval.results import RunCurve, load_curves, load_summary, write_results

    curves = [RunCurve("llm", r, r, [Evaluation(n, 0.5, 0.01, 0.01, "llm", coverage=c)
                                     for n, c in ((100, 0.1 + r / 100), (200, 0.2 + r / 100))]) for r in range(2)]
    summary = write_results(tmp_path, "demo", curves, wall_time_s=1.0)
    cov = summary["conditions"]["llm"]["coverage"]
    assert cov["mean"] == pytest.approx([0.105, 0.205]) and cov["per_run"][1] == pytest.approx([0.11, 0.21])
    assert load_summary(tmp_path)["conditions"]["llm"]["coverage"]["mean"] == pytest.approx([0.105, 0.205])
    assert [e.coverage for e in load_curves(tmp_path)[1].evaluations] == [0.1 + 1 / 100, 0.2 + 1 / 100]
    # evaluations without coverage (older results) leave the key out rather than a column of nulls
    old = [RunCurve("wnn", 0, 0, [Evaluation(100, 0.5, 0.01, 0.01, "wnn")])]
    assert "coverage" not in write_results(tmp_path / "old", "demo", old, wall_time_s=1.0)["conditions"]["wnn"]


def test_coverage_curve_and_own_samples_coloured_by_order(tmp_path):
    from kin_eval.plots import COVERAGE_PNG, plot_curves, plot_results, plot_workspace
    from kin_eval.results import RunCurve, write_results

    curves = [RunCurve("llm", 0, 0, [Evaluation(n, 0.5, 0.01, 0.01, "llm", coverage=n / 1000) for n in (100, 200)])]
    summary = write_results(tmp_path, "demo", curves, wall_time_s=1.0)
    assert tmp_path / COVERAGE_PNG in plot_results(tmp_path)
    ax = plot_curves(summary, "coverage").axes[0]
    assert ax.lines[0].get_ydata().tolist() == [0.1, 0.2] and ax.get_ylim() == (-0.02, 1.02)
    old = [RunCurve("wnn", 0, 0, [Evaluation(100, 0.5, 0.01, 0.01, "wnn")])]
    write_results(tmp_path / "old", "demo", old, wall_time_s=1.0)
    assert tmp_path / "old" / COVERAGE_PNG not in plot_results(tmp_path / "old")
    x = ARM.fk(ARM.sample_q(np.random.default_rng(0), 30))
    origin = np.array([0] * 20 + [1] * 10)
    fig = plot_workspace(ARM, x[:3], x, origin)
    own = [c for c in fig.axes[0].collections if c.get_label().startswith("own")][0]
    assert own.get_array().tolist() == list(range(20))
    assert len(fig.axes) == 2  # the colour bar of the order
