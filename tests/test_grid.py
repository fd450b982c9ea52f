"""The fixed test grid: reachability decided from kinematics, checked against independent IK."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.distance import pdist

from kin_eval import grid as G
from kin_sim.arm import Arm, load_arm

ARMS_DIR = Path(__file__).resolve().parents[1] / "configs" / "arms"
ARM_FILES = sorted(ARMS_DIR.glob("*.yaml"))
TWO_LINK_FILES = [p for p in ARM_FILES if load_arm(p).dof == 2]


def arm_named(name: str) -> Arm:
    return load_arm(ARMS_DIR / f"{name}.yaml")


def analytic_two_link(arm: Arm, p: np.ndarray) -> tuple[bool, bool]:
    """(reachable, ambiguous) for a two-link arm from the closed-form IK: both elbow solutions,
    each joint angle taken modulo 2 pi into its limits. Ambiguous = within 1e-7 of deciding
    the other way (on the boundary), so the numerical answer may differ."""
    l1, l2 = arm.links
    c2 = (p @ p - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    if abs(c2) > 1:
        return False, abs(c2) - 1 < 1e-7
    worst = []
    for q2 in (math.acos(c2), -math.acos(c2)):
        q1 = math.atan2(p[1], p[0]) - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
        out = 0.0
        for q, (lo, hi) in ((q1, arm.limits[0]), (q2, arm.limits[1])):
            # smallest distance outside [lo, hi] over the angle's 2 pi equivalents
            k = (q - lo) % (2 * math.pi)
            out = max(out, 0.0 if k <= hi - lo else min(k - (hi - lo), 2 * math.pi - k))
        worst.append(out)
    return min(worst) == 0.0, 0 < min(worst) < 1e-7 or abs(abs(c2) - 1) < 1e-9


def independent_ik_distance(arm: Arm, p: np.ndarray, starts: int = 100, seed: int = 0) -> float:
    """Bounded least squares from random starts (not the module's lattice or solver); the
    Jacobian column of joint j is the end effector's offset from joint j turned by 90 deg."""

    def jac(q: np.ndarray) -> np.ndarray:
        joints = arm.joint_positions(q)
        r = joints[-1] - joints[:-1]
        return np.stack([-r[:, 1], r[:, 0]])

    rng = np.random.default_rng(seed)
    best = math.inf
    for q0 in arm.sample_q(rng, starts):
        res = least_squares(lambda q: arm.fk(q) - p, q0, jac=jac, bounds=(arm.lower, arm.upper), xtol=1e-10, ftol=1e-10, gtol=1e-10)
        best = min(best, float(np.linalg.norm(arm.fk(np.clip(res.x, arm.lower, arm.upper)) - p)))
        if best < 1e-7:
            break
    return best


def test_thesis_two_link_hand_checked_points():
    # L = (0.7, 0.5), both joints in [-pi/2, pi/2]: the elbow has x >= 0, so x >= -0.5 always;
    # (-0.5, 0) is 0.86 m from every elbow position, more than the 0.5 m forearm.
    # (0.9, 0.3): cos q2 = (0.9^2 + 0.3^2 - 0.74) / 0.7 = 0.229, q2 = 76.8 deg, q1 = -12.5 deg.
    arm = arm_named("two_link")
    pts = np.array([[-0.5, 0.0], [0.9, 0.3], [1.2, 0.0], [1.2 + 1e-4, 0.0], [0.0, 0.0], [-0.5, 0.7], [-0.52, 0.7]])
    expected = [False, True, True, False, False, True, False]  # (1.2, 0) stretched; (-0.5, 0.7) at both limits
    assert G.is_reachable(arm, pts).tolist() == expected


def test_solve_ik_returns_configurations_inside_the_limits_that_reach():
    arm = arm_named("three_link_source")
    rng = np.random.default_rng(3)
    goals = arm.fk(arm.sample_q(rng, 200))
    q, dist = G.solve_ik(arm, goals)
    assert np.all(q >= arm.lower) and np.all(q <= arm.upper)
    assert np.all(dist < G.REACH_TOL_M)
    np.testing.assert_allclose(np.linalg.norm(arm.fk(q) - goals, axis=1), dist, atol=1e-12)


@pytest.mark.parametrize("path", ARM_FILES, ids=lambda p: p.stem)
def test_grid_count_spread_and_reachability(path):
    arm = load_arm(path)
    g = G.build_test_grid(arm)
    pts = g.points
    assert abs(len(pts) - G.DEFAULT_COUNT) <= 5
    # Evenly spread: the points are nodes of one square lattice (spacing h), so no two are
    # closer than h, and nearest neighbours are exactly h apart for most points.
    d = pdist(pts)
    assert d.min() >= g.spacing_m * (1 - 1e-9)
    nearest = np.sort(np.linalg.norm(pts[:, None] - pts[None], axis=2), axis=1)[:, 1]
    assert np.mean(np.isclose(nearest, g.spacing_m)) > 0.9
    # Every kept point is reachable, by an independent check.
    for p in pts:
        if arm.dof == 2:
            assert analytic_two_link(arm, p)[0], p
        else:
            assert independent_ik_distance(arm, p) < 1e-6, p


@pytest.mark.parametrize("path", TWO_LINK_FILES, ids=lambda p: p.stem)
def test_grid_keeps_exactly_the_reachable_lattice_nodes_of_two_link_arms(path):
    arm = load_arm(path)
    g = G.build_test_grid(arm)
    nodes = G.regular_grid(G._bounds(arm), g.spacing_m)
    kept = {tuple(np.round(p / g.spacing_m, 6)) for p in g.points}
    checked = 0
    for p in nodes:
        reachable, ambiguous = analytic_two_link(arm, p)
        if not ambiguous:
            assert (tuple(np.round(p / g.spacing_m, 6)) in kept) == reachable, p
            checked += 1
    assert checked >= len(nodes) - 2
    assert len(nodes) > len(g.points) * 1.3  # the box holds unreachable nodes that were dropped


def test_reachable_region_matches_the_analytic_two_link_set():
    arm = arm_named("two_link")
    r = G.reachable_region(arm)
    gx, gy = np.meshgrid(r.xs, r.ys)
    truth = np.array([analytic_two_link(arm, p)[0] for p in np.column_stack([gx.ravel(), gy.ravel()])]).reshape(gx.shape)
    # The raster marks cells within half a cell of the set, so it may only add boundary cells.
    assert not np.any(truth & ~r.mask)
    assert np.count_nonzero(r.mask & ~truth) < 0.08 * truth.sum()
    lo, hi = r.extent[0], r.extent[1]
    assert lo < -0.5 < 1.2 < hi  # the whole set is inside the raster


def test_reachable_region_contains_every_forward_kinematics_point():
    arm = arm_named("ten_link")
    r = G.reachable_region(arm)
    x = arm.fk(arm.sample_q(np.random.default_rng(5), 20000))
    ix = np.floor((x[:, 0] - r.extent[0]) / r.cell_m).astype(int)
    iy = np.floor((x[:, 1] - r.extent[2]) / r.cell_m).astype(int)
    grown = G._dilate(r.mask, 1)  # a point in a cell's corner may be > cell/2 from its centre
    assert np.all(grown[iy, ix])


def test_grid_is_deterministic_across_caches():
    arm = arm_named("three_link_target")
    first = G.test_grid(arm).copy()
    G.clear_caches()
    again = G.test_grid(arm)
    np.testing.assert_array_equal(first, again)


def test_other_counts_and_bad_count():
    arm = arm_named("makondo_target")
    for count in (30, 200):
        assert abs(len(G.test_grid(arm, count)) - count) <= max(2, 0.05 * count)
    with pytest.raises(ValueError, match="count"):
        G.test_grid(arm, 0)


def test_save_and_load_grid_round_trip(tmp_path):
    arm = arm_named("two_link")
    pts = G.test_grid(arm)
    path = G.save_grid(tmp_path / "grid.csv", pts, arm.name)
    assert path.read_text().splitlines()[0] == "arm,index,x,y"
    name, back = G.load_grid(path)
    assert name == "two_link"
    np.testing.assert_array_equal(back, pts)
