"""Corruption injector, oracle filter, transfer.json report and correspondence pairs."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kin_sim.arm import load_arm
from kin_transfer.correspondence import build_pairs, source_commands
from kin_transfer.corruption import corrupt, oracle_filter, true_errors
from kin_transfer.lpa import LocalProcrustesAnalysis
from kin_transfer.procrustes import ProcrustesAnalysis, TransferFitError, join_joint
from kin_transfer.quality import error_summary, transfer_report

SRC = load_arm("configs/arms/makondo_source.yaml")
TGT = load_arm("configs/arms/makondo_target.yaml")


def exact_points(n: int, seed: int = 0):
    q = TGT.sample_q(np.random.default_rng(seed), n)
    return q, TGT.fk(q)


# -- corruption ---------------------------------------------------------------------------------
@settings(max_examples=30, deadline=None)
@given(n=st.integers(2, 60), fraction=st.floats(0, 1), kind=st.sampled_from(["gaussian_q", "gaussian_x", "swap"]),
       seed=st.integers(0, 1000))
def test_property_corruption_touches_exactly_the_masked_rows(n, fraction, kind, seed):
    q, x = exact_points(n, seed)
    q0, x0 = q.copy(), x.copy()
    out = corrupt(q, x, fraction, seed, kind=kind, size=0.05)
    np.testing.assert_array_equal(q, q0)  # inputs untouched
    expected = int(round(fraction * n))
    assert out.mask.sum() == (2 if kind == "swap" and expected == 1 else expected)
    keep = ~out.mask
    np.testing.assert_array_equal(out.q[keep], q0[keep])
    np.testing.assert_array_equal(out.x[keep], x0[keep])
    changed = np.any(out.q != q0, axis=1) | np.any(out.x != x0, axis=1)
    np.testing.assert_array_equal(changed, out.mask)  # every flagged row really changed
    if kind == "swap":  # a re-pairing: the same set of positions, q untouched
        np.testing.assert_array_equal(out.q, q0)
        assert sorted(map(tuple, out.x[out.mask])) == sorted(map(tuple, x0[out.mask]))


def test_corruption_is_seeded_and_noise_has_the_requested_size():
    q, x = exact_points(4000)
    a = corrupt(q, x, 0.5, np.random.default_rng(3), kind="gaussian_x", size=0.02)
    b = corrupt(q, x, 0.5, np.random.default_rng(3), kind="gaussian_x", size=0.02)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.mask, b.mask)
    noise = (a.x - x)[a.mask]
    assert abs(noise.std() - 0.02) < 0.001 and np.all(a.q == q)
    g = corrupt(q, x, 0.25, 4, kind="gaussian_q", size=0.1)
    assert g.mask.sum() == 1000 and abs((g.q - q)[g.mask].std() - 0.1) < 0.005 and np.all(g.x == x)


def test_corruption_rejects_bad_arguments():
    q, x = exact_points(10)
    with pytest.raises(ValueError, match=r"^fraction: got 1.5; allowed: "):
        corrupt(q, x, 1.5, 0)
    with pytest.raises(ValueError, match=r"^kind: got 'flip'; allowed: gaussian_q \| gaussian_x \| swap \| region_offset \| region_rotation$"):
        corrupt(q, x, 0.1, 0, kind="flip")
    with pytest.raises(ValueError, match=r"^size: got -1; allowed: "):
        corrupt(q, x, 0.1, 0, size=-1)
    with pytest.raises(ValueError, match=r"^rng: got "):
        corrupt(q, x, 0.1, rng="seed")
    with pytest.raises(ValueError, match="shapes"):
        corrupt(q, x[:5], 0.1, 0)


# -- oracle filter ------------------------------------------------------------------------------
def test_oracle_filter_keeps_only_the_accurate_points():
    q, x = exact_points(1000, 1)
    c = corrupt(q, x, 0.3, 2, kind="gaussian_x", size=0.05)
    f = oracle_filter(c.q, c.x, TGT, threshold=0.005)
    assert np.all(f.kept[~c.mask])  # exact points always pass
    assert np.all(f.errors[f.kept] < 0.005) and np.all(f.errors[~f.kept] >= 0.005)
    assert f.share_kept == pytest.approx(f.kept.mean())
    # N(0, 0.05^2) in 2-D almost never lands within 5 mm: about 0.5% of the corrupted points.
    assert 0.69 < f.share_kept < 0.72


def test_errors_use_the_clipped_command():
    q = np.array([[-2.0, 1.0]])  # joint 0 below its limit -pi/2
    x = TGT.fk(TGT.clip(q))
    assert true_errors(q, x, TGT)[0] < 1e-12
    assert true_errors(q, x, TGT, clip=False)[0] > 0.1


# -- report -------------------------------------------------------------------------------------
def test_report_is_json_ready_and_correct():
    q, x = exact_points(100, 3)
    x = x.copy()
    x[:10] += [0.02, 0.0]  # 10 points 2 cm off; the rest exact
    q[0, 0] = -2.0  # outside the limits: measured at the clipped command
    x[0] = TGT.fk(TGT.clip(q[:1]))[0]
    model = ProcrustesAnalysis().fit(np.eye(3), np.eye(3))
    rep = transfer_report(q, x, TGT, method="lpa", pairs=900, fit_time_s=0.25, model=model, extra={"seed": 4})
    rep2 = json.loads(json.dumps(rep, allow_nan=False))
    assert rep2 == rep
    for key in ("method", "pairs", "mapped_points", "share_within_0_01_m", "errors", "fit_time_s"):
        assert key in rep
    assert rep["mapped_points"] == 100 and rep["pairs"] == 900 and rep["method"] == "lpa"
    assert rep["share_within_0_01_m"] == pytest.approx(0.91)
    assert rep["out_of_limits_share"] == pytest.approx(0.01)
    assert rep["errors"]["max"] == pytest.approx(0.02) and rep["errors"]["median"] < 1e-12
    assert rep["errors"]["mean"] == pytest.approx(9 * 0.02 / 100)
    assert rep["n_components"] == 1 and rep["seed"] == 4 and rep["target_arm"] == "makondo_target"


def test_report_of_nothing_has_nulls_not_nans():
    rep = transfer_report(np.zeros((0, 2)), np.zeros((0, 2)), TGT, method="pa", pairs=0, fit_time_s=0.0)
    json.dumps(rep, allow_nan=False)
    assert rep["mapped_points"] == 0 and rep["share_within_0_01_m"] is None
    assert error_summary([]) == {"mean": None, "median": None, "p90": None, "max": None, "rmse": None}


# -- correspondence -----------------------------------------------------------------------------
def test_pairs_share_the_motor_space_and_feed_lpa():
    rng = np.random.default_rng(5)
    q = TGT.sample_q(rng, 200)  # the target's guided babbling commands
    qs = source_commands(q, SRC.dof, lower=SRC.lower, upper=SRC.upper)
    zs, zt = build_pairs(q, TGT.fk(q), SRC.fk(qs), q_source=qs, t_guided=150)
    assert zs.shape == zt.shape == (150, 4)
    np.testing.assert_array_equal(zs[:, :2], zt[:, :2])
    np.testing.assert_allclose(zs[:, 2:], SRC.fk(q[:150]))
    m = LocalProcrustesAnalysis().fit(zs, zt)
    q_hat, x_hat = m.transform_qx(q, SRC.fk(q))
    assert np.mean(true_errors(q_hat, x_hat, TGT) < 0.01) > 0.9


def test_dof_mismatch_is_an_error_unless_asked_for():
    q = np.zeros((5, 3)) + [0.1, 0.2, 0.3]
    with pytest.raises(TransferFitError, match="equal dof"):
        source_commands(q, 2)
    np.testing.assert_array_equal(source_commands(q, 2, dof_mismatch="truncate_pad"), q[:, :2])
    padded = source_commands(q, 4, dof_mismatch="truncate_pad", pad_value=0.5)
    np.testing.assert_array_equal(padded, np.column_stack([q, np.full(5, 0.5)]))
    zs, zt = build_pairs(q, np.ones((5, 2)), np.ones((5, 2)), q_source=padded)
    assert zs.shape == (5, 6) and zt.shape == (5, 5)
    with pytest.raises(ValueError, match=r"^dof_mismatch: got 'pad'; allowed: "):
        source_commands(q, 2, dof_mismatch="pad")


def test_pair_faults():
    q = np.zeros((5, 2))
    with pytest.raises(TransferFitError, match="one row per command"):
        build_pairs(q, np.zeros((4, 2)), np.zeros((5, 2)))
    with pytest.raises(TransferFitError, match="NaN"):
        build_pairs(q, np.full((5, 2), np.nan), np.zeros((5, 2)))
    with pytest.raises(TransferFitError, match="only 5 guided"):
        build_pairs(q, np.zeros((5, 2)), np.zeros((5, 2)), t_guided=6)
    assert join_joint(q, q).shape == (5, 4)
