"""Models: hand-computed arithmetic, degenerate cases, validation and hull/limit properties."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kin_common import origins
from kin_common.errors import ConfigError
from kin_learner.models import (
    MODEL_PARAMS,
    EmptyModelError,
    LocalLinearModel,
    NSWNNModel,
    WNNModel,
    age_kernel,
    make_model,
    thesis_log_weight,
)
from kin_sim import load_arm

ROOT = Path(__file__).resolve().parents[1]
WIDE = [[-20.0, 20.0]]  # 1-dof limits that never clip the hand-made cases


def model_1d(name, Q, X, **params):
    """A 1-dof, 1-d task model holding samples (Q[i], X[i]) in that order."""
    m = make_model(name, 1, WIDE, task_dim=1, **params)
    m.update_batch(np.reshape(Q, (-1, 1)), np.reshape(X, (-1, 1)))
    return m


# -- WNN arithmetic ---------------------------------------------------------------------------
def test_wnn_forward_inverse_distance_weights():
    m = model_1d("wnn", [0, 1, 3], [0, 10, 30])
    # distances 0.5, 0.5, 2.5 -> weights 2, 2, 0.4
    assert m.forward([0.5])[0] == pytest.approx((2 * 0 + 2 * 10 + 0.4 * 30) / 4.4)


def test_wnn_forward_exact_hit_returns_the_point_and_mean_of_several():
    assert model_1d("wnn", [0, 1, 3], [0, 10, 30]).forward([1.0])[0] == 10.0
    assert model_1d("wnn", [0, 1, 1, 3], [0, 10, 20, 30]).forward([1.0])[0] == 15.0


# Samples (q, x): two branches, q ~ 1 and q ~ 10-11.5, both with x near 0.96.
BRANCH_Q = [0, 1, 2, 10, 11, 11.5]
BRANCH_X = [0, 1, 4, 0.9, 0.97, 3]


def test_wnn_inverse_motor_neighbourhood_of_nearest_hit():
    m = model_1d("wnn", BRANCH_Q, BRANCH_X, k=2)
    # nearest x to 0.96 is idx4 (q=11); its 2 motor neighbours: idx4, idx5 (q=11.5, x=3)
    w4, w5 = 1 / 0.01, 1 / 2.04
    assert m.inverse([0.96])[0] == pytest.approx((w4 * 11 + w5 * 11.5) / (w4 + w5))


def test_wnn_inverse_direct_averages_across_branches():
    m = model_1d("wnn", BRANCH_Q, BRANCH_X, k=2, inverse_mode="direct")
    # 2 nearest in x: idx4 (q=11, d=.01), idx1 (q=1, d=.04): a mean of two branches
    w4, w1 = 1 / 0.01, 1 / 0.04
    assert m.inverse([0.96])[0] == pytest.approx((w4 * 11 + w1 * 1) / (w4 + w1))


def test_wnn_inverse_explauto_picks_most_consistent_neighbourhood():
    m = model_1d("wnn", BRANCH_Q, BRANCH_X, k=2, inverse_mode="explauto")
    # candidates idx4 (hood errors .01, 2.04: std 1.015) and idx1 (hood idx1, idx0 - the older
    # of the tied q=0 / q=2 - errors .04, .96: std .46) -> idx1's neighbourhood wins
    w1, w0 = 1 / 0.04, 1 / 0.96
    assert m.inverse([0.96])[0] == pytest.approx((w1 * 1 + w0 * 0) / (w1 + w0))


def test_inverse_exact_hits_mean():
    m = model_1d("wnn", [1.0, 1.2, 5.0], [1.0, 1.0, 2.0], k=3)
    assert m.inverse([1.0])[0] == pytest.approx(1.1)


def test_nn_inverse_and_forward_ties_take_the_older_sample():
    m = model_1d("nn", [0, 2, 4], [0, 2, 4])
    assert m.inverse([1.0])[0] == 0.0  # tie between x=0 and x=2
    assert m.forward([3.0])[0] == 2.0
    assert m.inverse([3.9])[0] == 4.0


# -- NSWNN --------------------------------------------------------------------------------
def test_age_kernel_values():
    assert age_kernel(0.0) == 1.0
    assert age_kernel(0.25) == pytest.approx(math.exp(0.5 - 0.5 * 4))  # a = l/2
    assert age_kernel(0.5) == 0.0 and age_kernel(0.9) == 0.0
    assert np.all(np.diff(age_kernel(np.linspace(0, 0.4, 50))) < 0)  # (underflows near l)
    assert age_kernel(0.1, c=1.0, l=0.2) == pytest.approx(math.exp(1 - 4))


def _age_case(**params):
    # 10 samples: rank ages (10-i)/10, live (a < 0.5) are i = 6..9. idx0 sits exactly at the
    # query with x=99 (dead: must be ignored); idx6 (a=.4) and idx9 (a=.1) are equidistant.
    Q = [0, 100, 101, 102, 103, 104, -1, 15, 18, 1]
    X = [99, 0, 0, 0, 0, 0, 0, 5, 6, 1]
    return model_1d("nswnn", Q, X, k=2, **{"age": "rank", **params})


def test_nswnn_newer_point_weighs_more_and_dead_points_are_ignored():
    pred = _age_case().forward([0.0])[0]
    k_new, k_old = age_kernel(0.1), age_kernel(0.4)
    assert pred == pytest.approx(k_new / (k_new + k_old))  # w = K(a)/d with equal d
    assert pred > 0.5  # the thesis's 1/(d K) would give k_old / (k_new + k_old) < 0.5
    assert model_1d("wnn", [0, 1], [99, 1]).forward([0.0])[0] == 99  # WNN takes the exact hit


def test_nswnn_inverse_uses_only_live_samples():
    m = _age_case()
    # WNN would answer q=0 (x=99 hit); NSWNN's nearest live x to 99 is idx8 (x=6, q=18, a=.2),
    # whose other motor neighbour is idx7 (q=15, x=5, a=.3)
    w8, w7 = age_kernel(0.2) / 93, age_kernel(0.3) / 94
    assert m.inverse([99.0])[0] == pytest.approx((w8 * 18 + w7 * 15) / (w8 + w7))


def test_nswnn_horizon_forgets_transferred_after_h_own_samples():
    m = make_model("nswnn", 1, WIDE, task_dim=1, k=1, age="horizon", horizon=4, apply_to="transferred")
    m.update([0.0], [5.0], origin=origins.TRANSFERRED)  # age (own_count - 0) / 4
    m.update([3.0], [7.0])
    assert m.forward([0.1])[0] == 5.0  # transferred age 1/4 < l: alive
    m.update([100.0], [0.0])
    assert m.forward([0.1])[0] == 7.0  # age 2/4 = l: forgotten
    assert m.database.own_count == 2


def test_nswnn_apply_to_transferred_keeps_own_samples_ageless():
    # rank mode: idx0 is the oldest (a = 1), but OWN, so it keeps weight 1 and stays a neighbour
    m = model_1d("nswnn", [0, 5, 6], [1, 2, 3], k=1, age="rank", apply_to="transferred")
    assert m.forward([0.0])[0] == 1.0
    assert model_1d("nswnn", [0, 5, 6], [1, 2, 3], k=1, age="rank").forward([0.0])[0] == 3.0  # apply_to=all


@pytest.mark.parametrize("age", ["rank", "horizon"])
def test_nswnn_fallback_when_no_sample_is_alive(age):
    one = model_1d("nswnn", [2.0], [3.0], age=age, horizon=1)  # rank a = 1 >= l: dead
    assert one.inverse([0.0])[0] == 2.0 and one.forward([0.0])[0] == 3.0
    two = model_1d("nswnn", [0.0, 1.0], [0.0, 10.0], age=age, horizon=1)  # both dead
    assert two.forward([0.5])[0] == pytest.approx(5.0)  # plain WNN over all samples


def test_nswnn_kernel_underflow_is_not_nan():
    # a/l = 0.999 for idx0 of 1000 live-ish points: K underflows to 0.0 in linear domain
    m = make_model("nswnn", 1, WIDE, task_dim=1, k=2, age="horizon", horizon=10**6)
    m.update_batch(np.array([[0.0], [1.0]]), np.array([[0.0], [1.0]]), origin=origins.TRANSFERRED)
    m.update_batch(np.full((499_000, 1), 15.0), np.full((499_000, 1), 15.0))
    assert age_kernel((m.database.own_count - 0) / 10**6) == 0.0
    assert m.forward([0.5])[0] == pytest.approx(0.5)


def test_thesis_kernel_as_printed():
    # K(t) = exp(c - c / (1 - t/l)^2), t = 1 newest; w = 1 / (d K): log w = -log d - log K
    assert thesis_log_weight(1) == 0.0  # (1 - 2)^2 = 1 with l = 0.5: K(1) = 1
    assert thesis_log_weight(2) == pytest.approx(-(0.5 - 0.5 / 9))
    w = np.exp(thesis_log_weight(np.arange(1, 10_000)))
    assert np.all(np.diff(w) < 0) and w[-1] == pytest.approx(math.exp(-0.5), rel=1e-4)  # bounded
    assert thesis_log_weight(3, c=1.0, l=0.8) == pytest.approx(-(1.0 - 1.0 / (1 - 3 / 0.8) ** 2))


def test_nswnn_default_is_the_thesis_kernel_a_bounded_discount():
    # two equidistant neighbours of q = 0: the newest (t = 1) at x = 1, the oldest (t = 10) at 0
    Q = [-1, 100, 101, 102, 103, 104, 105, 106, 107, 1]
    X = [0, 0, 0, 0, 0, 0, 0, 0, 0, 1]
    m = model_1d("nswnn", Q, X, k=2)
    assert m.params()["age"] == "thesis"
    w_new, w_old = 1.0, math.exp(thesis_log_weight(10))
    assert m.forward([0.0])[0] == pytest.approx(w_new / (w_new + w_old))
    assert 0.5 < m.forward([0.0])[0] < 1 / (1 + math.exp(-0.5)) + 1e-12  # never a window
    # the oldest sample stays a candidate: an exact hit on it is answered
    assert m.forward([-1.0])[0] == 0.0
    with pytest.raises(ConfigError, match=r"nswnn.l: got 1.0; allowed: a number in \(0, 1\) with age='thesis'"):
        make_model("nswnn", 1, WIDE, l=1.0)


# -- LLM ------------------------------------------------------------------------------------
def test_llm_inverts_a_linear_map_exactly():
    rng = np.random.default_rng(0)
    A = np.array([[1.0, 0.5, -0.2], [0.3, -1.0, 0.4]])
    Q = rng.uniform(-1, 1, (40, 3))
    m = make_model("llm", 3, [[-2, 2]] * 3, damping=0.0)
    m.update_batch(Q, Q @ A.T + 0.1)
    goal = np.array([0.3, -0.2])
    assert np.abs(A @ m.inverse(goal) + 0.1 - goal).max() < 1e-9
    assert m.forward(np.array([0.1, 0.2, 0.3])) == pytest.approx(A @ [0.1, 0.2, 0.3] + 0.1)


def test_llm_frees_the_other_joint_when_one_hits_its_limit():
    # x = 2 q0 + q1 on [0, 1]^2, data only for q1 <= 0.5; x* = 2.9 needs q0 at its limit and
    # q1 = 0.9. From the nearest sample (1, 0.5) the min-norm step pushes q0 outward; plain
    # clipping would give q1 a fifth of each step (residual 0.4 * 0.8^3 after 3 rounds).
    Q = np.stack(np.meshgrid(np.linspace(0, 1, 5), np.linspace(0, 0.5, 3)), -1).reshape(-1, 2)
    m = make_model("llm", 2, [[0, 1], [0, 1]], task_dim=1, damping=0.0, iterations=3, max_step=5.0)
    m.update_batch(Q, Q @ [[2.0], [1.0]])
    q = m.inverse([2.9])
    assert q == pytest.approx([1.0, 0.9], abs=1e-9)


def test_llm_spread_damping_holds_back_steps_along_what_the_neighbours_barely_span():
    # x = q0 + q1, all samples along q0 (q1 within 1e-3 of 0.1): the fit's slope along q1 rests
    # on millimetres of spread. Plain, the min-norm step splits a long move between both joints;
    # with spread_damping the q1 share is held back, while a neighbourhood spread evenly
    # (any direction as well spanned as the best) gets no penalty at all.
    rng = np.random.default_rng(4)
    Q = np.c_[rng.uniform(-1, 1, 200), 0.1 + rng.uniform(-1e-3, 1e-3, 200)]
    plain = make_model("llm", 2, [[-2, 2]] * 2, task_dim=1, iterations=1)
    plain.update_batch(Q, Q.sum(axis=1, keepdims=True))
    held = make_model("llm", 2, [[-2, 2]] * 2, task_dim=1, iterations=1, database=plain.database,
                      spread_damping=0.03)
    start = plain.database.q[plain.database.nearest_x([1.3], 1)[1][0]]  # x* beyond the data (x <= 1.1)
    dq_plain, dq_held = plain.inverse([1.3]) - start, held.inverse([1.3]) - start
    assert abs(dq_plain[1]) > 0.05 and abs(dq_held[1]) < 0.1 * abs(dq_plain[1])
    assert dq_held[0] > dq_plain[0]  # q0, well spanned, takes the move over
    P = held._spread_penalty(start, 0.03)
    assert np.all(np.linalg.eigvalsh(P) >= -1e-12) and P[1, 1] > 1e3 * abs(P[0, 0])
    even = make_model("llm", 2, [[-2, 2]] * 2, task_dim=1, spread_damping=0.03)
    ring = np.array([[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 4, endpoint=False)])
    even.update_batch(ring, ring.sum(axis=1, keepdims=True))  # 4 points, singular values equal
    assert np.abs(even._spread_penalty(np.zeros(2), 0.03)).max() < 1e-12


def test_llm_degenerate_databases_answer_like_nn():
    m = make_model("llm", 2, [[-1, 1], [-1, 1]])
    m.update([0.2, 0.3], [1.0, 1.0])
    assert m.inverse([0.0, 0.0]).tolist() == [0.2, 0.3]
    m.update([0.2, 0.3], [1.0, 1.0])
    m.update([0.2, 0.3], [1.0, 1.0])  # 3 identical samples: a fit exists but J = 0
    assert m.inverse([5.0, 5.0]) == pytest.approx([0.2, 0.3], abs=1e-9)
    assert m.forward([0.0, 0.0]) == pytest.approx([1.0, 1.0], abs=1e-9)  # not a leaked intercept


def test_llm_accurate_on_the_thesis_two_link_arm():
    arm = load_arm(ROOT / "configs/arms/two_link.yaml")
    rng = np.random.default_rng(1)
    q = arm.sample_q(rng, 1000)
    m = LocalLinearModel.for_arm(arm)
    m.update_batch(q, arm.fk(q))
    goals = arm.fk(arm.sample_q(rng, 100))
    err = np.linalg.norm(arm.fk(m.inverse_batch(goals)) - goals, axis=1)
    assert err.mean() < 0.005 and np.mean(err < 0.01) > 0.9



def test_llm_more_starts_answer_like_one_until_the_first_is_trusted():
    arm = load_arm(ROOT / "configs/arms/two_link.yaml")
    rng = np.random.default_rng(3)
    q = arm.sample_q(rng, 300)
    goals = arm.fk(arm.sample_q(rng, 200))
    answers = {}
    for key, params in {"one": {}, "trusting": {"starts": 5, "start_tolerance": 1e9}, "three": {"starts": 3}}.items():
        m = LocalLinearModel.for_arm(arm, **params)
        m.update_batch(q, arm.fk(q))
        answers[key] = m.inverse_batch(goals)
        # the stacked path (an evaluation) answers like one goal at a time, to rounding
        np.testing.assert_allclose(answers[key], np.stack([m.inverse(g) for g in goals]), rtol=0, atol=1e-9)
    # a first start whose predicted miss is below the tolerance ends the search: as starts = 1
    assert np.array_equal(answers["trusting"], answers["one"])
    err = {k: np.linalg.norm(arm.fk(a) - goals, axis=1) for k, a in answers.items()}
    changed = np.any(answers["three"] != answers["one"], axis=1)
    assert 0 < changed.sum() < len(goals)  # only goals the first start did not reach are retried
    assert (err["three"] < 0.01).sum() > (err["one"] < 0.01).sum()
    assert err["three"][changed].mean() < err["one"][changed].mean()


def _awkward_databases():
    """(name, dof, limits, Q, X): databases that make local fits degenerate."""
    rng = np.random.default_rng(11)
    lim = [[-1.0, 1.0]] * 3
    q = rng.uniform(-1, 1, (200, 3))
    fk = lambda q: np.c_[np.cos(q.sum(1)) + q[:, 0], np.sin(q[:, 1]) - 0.3 * q[:, 2]]  # noqa: E731
    clipped = q.copy()
    clipped[:120, 2] = 1.0  # transferred points clipped to a limit share that joint's value
    yield "smooth", 3, lim, q, fk(q)
    yield "clipped", 3, lim, clipped, fk(clipped)
    yield "duplicates", 3, lim, np.repeat(q[:20], 6, axis=0), np.repeat(fk(q[:20]), 6, axis=0)
    yield "collinear", 3, lim, np.outer(np.linspace(-1, 1, 50), [1.0, 0.5, -0.2]), np.outer(np.linspace(-1, 1, 50), [1.0, 2.0])
    yield "too few", 3, lim, q[:3], fk(q[:3])
    yield "tiny spread", 3, lim, 0.2 + 1e-7 * q, fk(0.2 + 1e-7 * q)
    # commands clipped to the limits, as babbling makes them: rounds start and end on a limit,
    # where rounding decides whether a joint is frozen (the stacked path defers to inverse())
    at_limits = np.clip(rng.uniform(-1.6, 1.6, (400, 3)), -1.0, 1.0)
    yield "at the limits", 3, lim, at_limits, fk(at_limits)


@pytest.mark.parametrize(("starts", "trim", "score", "degree"),
                         [(1, "off", "residual", 1), (3, "off", "residual", 1), (1, "transferred", "residual", 1),
                          (1, "transferred", "loo", 1), (1, "off", "residual", 2), (3, "off", "residual", 2)])
def test_llm_stacked_answers_and_predictions_equal_one_at_a_time_on_awkward_databases(starts, trim, score, degree):
    rng = np.random.default_rng(12)
    for name, dof, lim, Q, X in _awkward_databases():
        m = make_model("llm", dof, lim, starts=starts, trim=trim, trim_score=score, degree=degree)
        # every third row transferred (with trim: trimmed and plain fits side by side)
        m.update_batch(Q, X, origin=np.where(np.arange(len(Q)) % 3 == 1, origins.TRANSFERRED, origins.OWN))
        if name == "smooth":  # retired rows (contradicted transferred points) are not neighbours
            m.database.retire(np.arange(1, 200, 6))
        goals = np.r_[X[:5], rng.uniform(-2, 2, (30, 2))]  # hits, reachable and unreachable goals
        stacked = m.inverse_batch(goals)
        single = np.stack([m.inverse(g) for g in goals])
        assert np.isfinite(stacked).all(), name
        # to rounding, which rank-deficient fits amplify: a collinear neighbourhood's minimum-norm
        # solution to 1e-10, a 1e-7 spread (J ~1e7) to 1e-8 rad
        atol = {"collinear": 1e-9, "tiny spread": 1e-6}.get(name, 1e-12)
        np.testing.assert_allclose(stacked, single, rtol=0, atol=atol, err_msg=name)
        # forward predictions too (stacked fits from 8 postures on; the ones they cannot fit, as
        # forward() does them), at the answers and at the database's own postures
        P = np.r_[stacked, Q[:20]]
        fwd = m.forward_batch(P)
        assert np.isfinite(fwd).all(), name
        # a 1e-7 spread makes the slopes ~1e7, and rounding as much larger (6.5e-8 m measured)
        np.testing.assert_allclose(fwd, np.stack([m.forward(p) for p in P]), rtol=0,
                                   atol={"tiny spread": 1e-7}.get(name, 1e-12), err_msg=name)


def test_llm_stacked_predictions_fit_one_at_a_time_the_rows_the_stack_cannot():
    """forward_batch from 8 postures on: the rows _fit_batch marks not ok (an overflow, too few
    neighbours) are predicted one at a time, each in its own row, the others keep the stack's."""
    rng = np.random.default_rng(14)
    m = make_model("llm", 2, [[-1, 1]] * 2)
    q = rng.uniform(-1, 1, (200, 2))
    m.update_batch(q, np.c_[np.cos(q.sum(1)), np.sin(q[:, 0])])
    P = rng.uniform(-1, 1, (12, 2))
    single = np.stack([m.forward(p) for p in P])
    real = m._fit_batch

    def failing(Qc):  # rows 1, 5 and 11 fail in the stack, with garbage where they failed
        b, J, ok = real(Qc)
        b[[1, 5, 11]], ok[[1, 5, 11]] = np.nan, False
        return b, J, ok

    m._fit_batch = failing
    np.testing.assert_allclose(m.forward_batch(P), single, rtol=0, atol=1e-12)
    m._fit_batch = lambda Qc: (np.full((Qc.shape[0], 2), np.nan), None, np.zeros(Qc.shape[0], dtype=bool))
    np.testing.assert_array_equal(m.forward_batch(P), single)  # all failed: the one-at-a-time numbers


def test_dense_search_helpers_equal_the_plain_formulas_to_the_bit():
    from kin_learner.index import distances
    from kin_learner.models import _distances, _k_smallest

    rng = np.random.default_rng(13)
    for dim in (1, 2, 3, 7, 8, 10):  # the database's per-query formula, every width
        for n_pts in (5, 300):
            P, pts = rng.normal(size=(20, dim)) * 50, rng.normal(size=(n_pts, dim))
            assert np.array_equal(_distances(P, pts), np.stack([distances(pts, p) for p in P])), dim
    idx = np.arange(100, 400)
    for d in (rng.integers(0, 5, (30, 300)).astype(float), rng.random((30, 300))):  # many ties, none
        for k in (1, 3, 5, 64, 65, 300):
            order = np.argsort(d, axis=1, kind="stable")[:, :k]  # stable: ties to the older sample
            dist, got = _k_smallest(d, k, idx)
            assert np.array_equal(got, idx[order]) and np.array_equal(dist, np.take_along_axis(d, order, 1)), k


def test_llm_stacked_path_defers_where_rounding_picks_the_branch():
    """Goal babbling on the three-link arm (1000 samples): for a few grid goals the stacked
    rounds, run on without deferring, can end far from inverse()'s answer (a joint on its limit
    is frozen in one and not in the other, by a 1e-16 step: 0.27 rad for seed 0 under one numpy
    build, 0.079 rad for seed 2 under numpy 2.4). Which goal flips depends on the BLAS build,
    so the invariant is checked over several seeds: inverse_batch defers the fragile goals and
    gives inverse()'s numbers, and the stacked numbers it keeps are inverse()'s too."""
    from kin_eval.grid import test_grid
    from kin_learner.babbling import GoalBabbler

    arm = load_arm(ROOT / "configs/arms/three_link_target.yaml")
    goals = test_grid(arm, 100)
    deferred = 0
    for seed in range(4):
        m = make_model("llm", arm.dof, arm.limits)
        GoalBabbler.for_arm(m, arm, seed=seed, sigma=0.2, sigma_delta_ratio=1.0, n_subtargets=10).run(arm.fk, 1000)
        single = np.stack([m.inverse(g) for g in goals])
        _, near = m._knn("x", goals, 1)
        raw, fragile = m._solve_from_batch(goals, near)
        assert fragile.sum() < len(goals) // 2, seed  # most goals keep the stacked numbers
        deferred += int(fragile.sum())
        np.testing.assert_allclose(raw[~fragile], single[~fragile], rtol=0, atol=1e-12, err_msg=str(seed))
        np.testing.assert_allclose(m.inverse_batch(goals), single, rtol=0, atol=1e-12, err_msg=str(seed))
    assert deferred > 0  # the rule is exercised (goals at a limit; 20-40 per seed here)


def test_llm_stacked_starts_defer_when_a_miss_ties_the_tolerance():
    """start_tolerance exactly at a goal's first predicted miss: whether a second start is
    tried is then decided by rounding, and the stacked path defers that goal to inverse()."""
    arm = load_arm(ROOT / "configs/arms/two_link.yaml")
    rng = np.random.default_rng(3)
    q = arm.sample_q(rng, 300)
    goals = arm.fk(arm.sample_q(rng, 200))[:20]
    probe = LocalLinearModel.for_arm(arm)
    probe.update_batch(q, arm.fk(q))
    _, near = probe.database.nearest_x(goals[1], 1)
    # goal 1's first-start miss as inverse() computes it; the stacked rounds get it 3e-16 lower
    # (below the tolerance: they would stop, inverse() tries the next start)
    tol = probe._solve(goals[1], near[0])[1]
    m = LocalLinearModel.for_arm(arm, starts=3, start_tolerance=float(tol))
    m.update_batch(q, arm.fk(q))
    np.testing.assert_allclose(m.inverse_batch(goals), np.stack([m.inverse(g) for g in goals]), rtol=0, atol=1e-12)

# -- API, validation, degenerate inputs -----------------------------------------------------
def test_unknown_model_and_param_errors_list_the_allowed_values():
    with pytest.raises(ConfigError, match="model: got 'knn'; allowed: one of 'nn', 'wnn', 'nswnn', 'llm'"):
        make_model("knn", 2, [[0, 1]] * 2)
    with pytest.raises(ValueError, match=r"wnn.K: got 3; allowed: a parameter of 'wnn': k, inverse_mode"):
        make_model("wnn", 2, [[0, 1]] * 2, K=3)
    with pytest.raises(ValueError, match=r"wnn.k: got 0; allowed: an int in \[1, inf\)"):
        make_model("wnn", 2, [[0, 1]] * 2, k=0)
    with pytest.raises(ValueError, match="nswnn.age: got 'old'; allowed: one of 'thesis', 'rank', 'horizon'"):
        make_model("nswnn", 2, [[0, 1]] * 2, age="old")
    with pytest.raises(ValueError, match=r"nswnn.l: got 0.0; allowed: a number in \(0.0, inf\)"):
        make_model("nswnn", 2, [[0, 1]] * 2, l=0.0)
    with pytest.raises(ValueError, match="limits"):
        make_model("nn", 2, [[0, 1]])
    with pytest.raises(ValueError, match="origin"):
        make_model("nn", 1, WIDE).update([0.0], [0.0, 0.0], origin=7)


def test_model_params_defaults_and_params_dict():
    for name, spec in MODEL_PARAMS.items():
        m = make_model(name, 2, [[0, 1]] * 2)
        expected = {"model": name, "dof": 2, "task_dim": 2, **{k: p.default for k, p in spec.items()}}
        if name == "llm":
            expected["k_effective"] = 4  # dof + 2
        assert m.params() == expected
    assert WNNModel.for_arm(load_arm(ROOT / "configs/arms/two_link.yaml")).params()["k"] == 3


@pytest.mark.parametrize("name", list(MODEL_PARAMS))
def test_empty_model_and_bad_shapes(name):
    m = make_model(name, 2, [[0, 1]] * 2)
    with pytest.raises(EmptyModelError):
        m.inverse([0.0, 0.0])
    m.update([0.5, 0.5], [1.0, 1.0])
    with pytest.raises(ValueError, match="shape"):
        m.inverse([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="non-finite"):
        m.forward([np.nan, 0.0])
    assert m.inverse_batch(np.empty((0, 2))).shape == (0, 2)
    assert len(m) == 1 and m.inverse([3.0, -3.0]).tolist() == [0.5, 0.5]  # one sample: it


@pytest.mark.parametrize("name", list(MODEL_PARAMS))
def test_transferred_points_outside_limits_are_clipped(name):
    m = make_model(name, 2, [[0, 1]] * 2)
    m.update_batch([[1.5, -0.5]] * 4, [[1.0, 1.0]] * 4, origin=origins.TRANSFERRED)
    assert m.inverse([1.0, 1.0]).tolist() == [1.0, 0.0]


MODES = [("nn", {}), ("llm", {})] + [
    (n, {"inverse_mode": mode}) for n in ("wnn", "nswnn") for mode in ("motor_neighbourhood", "explauto", "direct")
] + [("nswnn", {"age": "horizon", "horizon": 50, "apply_to": "transferred"})]


@pytest.mark.parametrize(("name", "params"), MODES)
def test_batch_paths_match_single_queries(name, params):
    rng = np.random.default_rng(3)
    m = make_model(name, 3, [[-1, 1]] * 3, **params)
    q = rng.uniform(-1, 1, (120, 3))
    m.update_batch(q, np.c_[np.cos(q.sum(1)), np.sin(q[:, 0])], origin=rng.integers(0, 3, 120))
    X, Q = rng.uniform(-1, 1, (15, 2)), rng.uniform(-1, 1, (15, 3))
    assert np.allclose(m.inverse_batch(X), [m.inverse(x) for x in X], rtol=0, atol=1e-12)
    assert np.allclose(m.forward_batch(Q), [m.forward(p) for p in Q], rtol=0, atol=1e-12)


@pytest.mark.parametrize(("name", "params"), MODES)
def test_single_goal_path_equals_the_batch_path_to_the_bit(name, params):
    """inverse(x) takes a leaner path than inverse_batch; it must give the very same numbers
    (babbling runs are compared bit for bit across code versions). Goals include exact hits."""
    rng = np.random.default_rng(5)
    m = make_model(name, 3, [[-1, 1]] * 3, **params)
    q = rng.uniform(-1, 1, (600, 3))
    x = np.c_[np.cos(q.sum(1)), np.sin(q[:, 0])]
    m.update_batch(q, x, origin=rng.integers(0, 3, 600))
    goals = np.r_[rng.uniform(-1, 1, (40, 2)), x[:10]]
    for g in goals:
        assert np.array_equal(m.inverse(g), m.inverse_batch(g[None])[0])


# -- properties -------------------------------------------------------------------------------
coords = st.integers(-4, 4).map(lambda v: v / 4)  # coarse values: duplicates and ties happen
samples = st.lists(st.tuples(coords, coords, coords, coords), min_size=1, max_size=25)


def _hood(model, x):
    """Indices of the samples a motor-neighbourhood inverse of x averages (test oracle)."""
    cand = model._candidates() if isinstance(model, NSWNNModel) else None
    kw = {} if cand is None else {"min_index": cand.min_index, "accept": cand.accept()}
    db, k = model.database, model.params()["k"]
    near = db.nearest_x(x, 1, **kw)[1][0]
    return db.nearest_q(db.q[near], k, **kw)[1]


@settings(max_examples=60, deadline=None)
@given(rows=samples, goal=st.tuples(coords, coords), name=st.sampled_from(["wnn", "nswnn"]), k=st.integers(1, 4))
def test_prediction_lies_in_the_hull_of_the_neighbours_used(rows, goal, name, k):
    data = np.array(rows)
    m = make_model(name, 2, [[-1, 1]] * 2, k=k)
    m.update_batch(data[:, :2], data[:, 2:])
    q = m.inverse(np.array(goal))
    used = m.database.q[_hood(m, np.array(goal))]
    assert np.all(q >= used.min(0) - 1e-12) and np.all(q <= used.max(0) + 1e-12)
    x = m.forward(np.array(goal))
    assert np.all(np.isfinite(x)) and np.all(x >= data[:, 2:].min(0) - 1e-12) and np.all(x <= data[:, 2:].max(0) + 1e-12)


@settings(max_examples=40, deadline=None)
@given(rows=samples, goal=st.tuples(coords, coords), mode=st.sampled_from(MODES), scale=st.sampled_from([1.0, 3.0]))
def test_predictions_are_finite_and_inside_the_joint_limits(rows, goal, mode, scale):
    name, params = mode
    data = np.array(rows) * scale  # scale 3: samples (e.g. transferred) beyond the limits
    m = make_model(name, 2, [[-0.5, 1.0], [-1.0, 0.25]], **params)
    m.update_batch(data[:, :2], data[:, 2:], origin=np.arange(len(data)) % 2)
    q = m.inverse_batch(np.array([goal, (9.0, -9.0)]))
    assert np.all(np.isfinite(q))
    assert np.all(q >= [-0.5, -1.0]) and np.all(q <= [1.0, 0.25])
    assert np.all(np.isfinite(m.forward_batch(np.array([goal]))))


def _llm_database(trim: str, wrong: float = 0.0, transferred: bool = True, **params):
    """llm on the two-link arm: 300 own samples, then 300 more (transferred, or own if not
    `transferred`), one of them moved `wrong` m."""
    from kin_sim import load_arm

    arm = load_arm("configs/arms/two_link.yaml")
    rng = np.random.default_rng(21)
    q = rng.uniform(arm.limits[:, 0], arm.limits[:, 1], (600, arm.dof))
    x = arm.fk(q)
    x[450] += wrong
    m = LocalLinearModel.for_arm(arm, trim=trim, **params)
    m.update_batch(q[:300], x[:300])
    m.update_batch(q[300:], x[300:], origin=origins.TRANSFERRED if transferred else origins.OWN)
    return arm, m, q


def test_llm_trimmed_fit_is_the_plain_one_without_transferred_neighbours():
    arm, plain, q = _llm_database("off", transferred=False)
    _, trimmed, _ = _llm_database("transferred", transferred=False)
    goals = arm.fk(np.random.default_rng(22).uniform(arm.limits[:, 0], arm.limits[:, 1], (40, arm.dof)))
    assert np.array_equal(plain.inverse_batch(goals), trimmed.inverse_batch(goals))  # to the bit
    assert np.array_equal(plain.forward_batch(q[:40]), trimmed.forward_batch(q[:40]))


@pytest.mark.parametrize("score", ["residual", "loo"])
def test_llm_trimmed_fit_drops_the_wrong_transferred_neighbour(score):
    arm, plain, q = _llm_database("off", wrong=0.03)
    _, trimmed, _ = _llm_database("transferred", wrong=0.03, trim_score=score)
    at = q[450] + 1e-3  # beside the wrong point: it is among the k + 1 nearest
    truth = arm.fk(at[None])[0]
    err_plain = np.linalg.norm(plain.forward(at) - truth)
    err_trimmed = np.linalg.norm(trimmed.forward(at) - truth)
    assert err_plain > 0.005 and err_trimmed < err_plain / 5, (err_plain, err_trimmed)
    # answers stacked and one by one agree with trim too, transferred points in every neighbourhood
    goals = arm.fk(q[300:340] + 0.01)
    np.testing.assert_allclose(trimmed.inverse_batch(goals), np.stack([trimmed.inverse(g) for g in goals]),
                               rtol=0, atol=1e-9)


def _neighbourhood(rng, dof: int, spread: float = 0.05):
    """k + 1 = dof + 3 transferred neighbours of q_c = 0 on a random linear map, q_c first."""
    q = np.r_[np.zeros((1, dof)), rng.uniform(-spread, spread, (dof + 2, dof))]
    A, c = rng.normal(size=(2, dof)), rng.normal(size=2)
    return q, q @ A.T + c, A


def test_llm_trim_loo_drops_the_moved_point_where_the_largest_residual_often_does_not():
    # a linear map is fitted exactly by the k + 1 points but the moved one; with 6 points for 4
    # coefficients a point's own residual is shrunk by its leverage, so the largest residual is
    # often a correct point, while the point whose removal leaves the best fit is the moved one
    rng = np.random.default_rng(31)
    lim = np.array([[-1.0, 1.0]] * 3)
    hits = {"residual": 0, "loo": 0}
    trials = 200
    for _ in range(trials):
        q, x, A = _neighbourhood(rng, 3)
        moved = int(rng.integers(q.shape[0]))
        x[moved] += 0.01 * np.array([np.cos(a := rng.uniform(0, 2 * np.pi)), np.sin(a)])  # 1 cm
        for score in hits:
            m = make_model("llm", 3, lim, trim="transferred", trim_score=score)
            m.update_batch(q, x, origin=origins.TRANSFERRED)
            _, J = m._fit(np.zeros(3))
            hits[score] += bool(np.allclose(J, A, atol=1e-9))  # the fit without the moved point
    assert hits["loo"] == trials, hits
    assert hits["residual"] < 0.8 * trials, hits


def test_llm_trim_loo_never_drops_a_point_no_other_neighbour_checks():
    # five neighbours on a plane of q and one off it: the off-plane point alone fixes J's third
    # column (leverage 1), so its leave-one-out miss is 0 / 0; the fit keeps it and drops the
    # moved in-plane point instead
    rng = np.random.default_rng(32)
    lim = np.array([[-1.0, 1.0]] * 3)
    q = np.r_[np.zeros((1, 3)), np.c_[rng.uniform(-0.05, 0.05, (4, 2)), np.zeros(4)], [[0.01, 0.01, 0.04]]]
    A = rng.normal(size=(2, 3))
    x = q @ A.T
    x[2] += [0.01, -0.01]
    m = make_model("llm", 3, lim, trim="transferred", trim_score="loo")
    m.update_batch(q, x, origin=origins.TRANSFERRED)
    _, J = m._fit(np.zeros(3))
    np.testing.assert_allclose(J, A, atol=1e-9)


def test_llm_refuses_a_neighbourhood_too_small_for_a_fit():
    # k < dof + 1 would make every local fit fail, and llm answer like NN without a word
    with pytest.raises(ConfigError, match=r"llm.k: got 3; allowed: an integer >= dof \+ 1 = 4"):
        make_model("llm", 3, np.array([[-1.0, 1.0]] * 3), k=3)
    assert make_model("llm", 3, np.array([[-1.0, 1.0]] * 3), k=4).params()["k_effective"] == 4


def test_llm_degree_2_fits_a_quadratic_map_exactly_and_a_linear_fit_does_not():
    # x = A q + (q^T B_i q)_i: the quadratic fit's b and J at any q_c are the map's own value and
    # Jacobian, so its inverse is exact; a linear fit of the same neighbours bends off
    rng = np.random.default_rng(2)
    A = np.array([[1.0, 0.5, -0.2], [0.3, -1.0, 0.4]])
    B = 0.3 * rng.normal(size=(2, 3, 3))  # curved, but one posture branch over the goals
    f = lambda q: q @ A.T + np.einsum("nd,mde,ne->nm", q, B, q)  # noqa: E731
    Q = rng.uniform(-1, 1, (400, 3))
    quad = make_model("llm", 3, [[-2, 2]] * 3, damping=0.0, degree=2, iterations=10)
    lin = make_model("llm", 3, [[-2, 2]] * 3, damping=0.0, iterations=10)
    for m in (quad, lin):
        m.update_batch(Q, f(Q))
    assert quad.params()["k_effective"] == 12 and lin.params()["k_effective"] == 5
    q = np.array([[0.1, 0.2, 0.3], [-0.4, 0.5, 0.0]])
    np.testing.assert_allclose(quad.forward_batch(q), f(q), rtol=0, atol=1e-9)
    assert np.abs(lin.forward_batch(q) - f(q)).max() > 1e-3
    goals = f(rng.uniform(-0.5, 0.5, (10, 3)))
    miss = lambda m: np.linalg.norm(f(m.inverse_batch(goals)) - goals, axis=1)  # noqa: E731
    assert miss(quad).max() < 1e-7 and miss(lin).max() > 1e-4
    # stacked from 8 goals on, as degree 1: inverse() row for row, to rounding
    np.testing.assert_allclose(quad.inverse_batch(goals), np.stack([quad.inverse(g) for g in goals]), rtol=0, atol=1e-12)


def test_llm_degree_2_on_the_thesis_arms_and_its_checks():
    arm = load_arm(ROOT / "configs/arms/three_link_target.yaml")
    rng = np.random.default_rng(1)
    q = arm.sample_q(rng, 1500)
    goals = arm.fk(arm.sample_q(rng, 100))
    rates = {}
    for degree in (1, 2):
        m = make_model("llm", arm.dof, arm.limits, degree=degree)
        m.update_batch(q, arm.fk(q))
        rates[degree] = np.mean(np.linalg.norm(arm.fk(m.inverse_batch(goals)) - goals, axis=1) < 0.01)
    assert rates[2] > 0.95 and rates[2] > rates[1] + 0.1, rates  # the curvature is what the linear fit misses
    # too few samples for a quadratic (no more than its 10 coefficients): the linear fit, as degree 1
    few = q[:10]
    a, b = (make_model("llm", 3, arm.limits, degree=d, k=12) for d in (2, 1))
    for m in (a, b):
        m.update_batch(few, arm.fk(few))
    assert np.array_equal(a.inverse(goals[0]), b.inverse(goals[0]))
    with pytest.raises(ConfigError, match=r"llm.k: got 10; allowed: an integer >= \(dof \+ 1\)\(dof \+ 2\) / 2 \+ 1 = 11"):
        make_model("llm", 3, arm.limits, degree=2, k=10)  # 10 coefficients: an exact interpolation
    with pytest.raises(ConfigError, match="llm.trim.*off with degree 2"):
        make_model("llm", 3, arm.limits, degree=2, trim="transferred")
    with pytest.raises(ConfigError, match="llm.degree"):
        make_model("llm", 3, arm.limits, degree=3)


def test_llm_degree_2_leaves_directions_its_neighbours_do_not_span_at_zero():
    # neighbours all clipped to one joint limit (q3 = 1), the query off it: the fit is centred on
    # the neighbours' mean, so that joint gets slope 0 and b is the fit at the projection, as with
    # degree 1 (centred on q_c, the intercept leaked into the q3 terms: b off by 0.18 here)
    rng = np.random.default_rng(0)
    Q = rng.uniform(-1, 1, (300, 3))
    Q[:, 2] = 1.0
    f = lambda q: np.c_[np.cos(q.sum(1)) + q[:, 0], np.sin(q[:, 1]) - 0.3 * q[:, 2]]  # noqa: E731
    fits = {}
    for degree in (1, 2):
        m = make_model("llm", 3, [[-2, 2]] * 3, degree=degree)
        m.update_batch(Q, f(Q))
        qc = np.array([[0.1, 0.2, 0.7], [0.3, -0.2, 0.6]] * 5)
        b, J, ok = m._fit_batch(qc)  # stacked, and one at a time
        single = [m._fit(q) for q in qc]
        np.testing.assert_allclose(b, [s[0] for s in single], rtol=0, atol=1e-12)
        np.testing.assert_allclose(J, [s[1] for s in single], rtol=0, atol=1e-12)
        assert ok.all() and np.abs(J[:, :, 2]).max() < 1e-9
        fits[degree] = b
    on_plane = f(np.array([[0.1, 0.2, 1.0]]))[0]
    assert np.abs(fits[2][0] - on_plane).max() < 2e-3 and np.abs(fits[2] - fits[1]).max() < 5e-3
    with pytest.raises(ValueError, match="linear fit"):  # trim's residuals are the linear fit's
        m._local_fit(qc[0], *m._nearest_q(qc[0], 12), residuals=True)
