"""Global Procrustes Analysis: known answers (similarity transforms, ratio-matched arms) and faults."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.exceptions import NotFittedError

from kin_sim.arm import Arm, load_arm
from kin_transfer.procrustes import (
    ProcrustesAnalysis,
    TransferFitError,
    join_joint,
    split_joint,
    whitening,
)


def random_rotation(rng: np.random.Generator, d: int) -> np.ndarray:
    Q, R = np.linalg.qr(rng.normal(size=(d, d)))
    Q = Q * np.sign(np.diag(R))
    if np.linalg.det(Q) < 0:
        Q[:, 0] = -Q[:, 0]
    return Q


def test_recovers_exact_similarity_transform():
    rng = np.random.default_rng(1)
    zs = rng.normal(size=(200, 5)) * [1.0, 0.3, 2.0, 0.05, 0.7]  # anisotropic on purpose
    R, c, b = random_rotation(rng, 5), 1.7, rng.normal(size=5)
    zt = c * zs @ R.T + b
    pa = ProcrustesAnalysis().fit(zs, zt)
    np.testing.assert_allclose(pa.map_.matrix, c * R, atol=1e-9)
    fresh = rng.normal(size=(50, 5)) * 3  # outside the training cloud too: the map is global
    np.testing.assert_allclose(pa.transform(fresh), c * fresh @ R.T + b, atol=1e-9)
    assert pa.train_rmse_ < 1e-9 and pa.n_pairs_ == 200


@settings(max_examples=25, deadline=None)
@given(ds=st.integers(2, 6), dt=st.integers(1, 6), seed=st.integers(0, 2**31 - 1))
def test_property_recovers_any_affine_map_between_different_dims(ds, dt, seed):
    rng = np.random.default_rng(seed)
    zs = rng.normal(size=(3 * ds + 10, ds))
    M, b = rng.normal(size=(dt, ds)), rng.normal(size=dt)
    zt = zs @ M.T + b
    pa = ProcrustesAnalysis().fit(zs, zt)
    probe = rng.normal(size=(20, ds))
    scale = 1 + np.abs(probe @ M.T + b).max()
    assert np.abs(pa.transform(probe) - (probe @ M.T + b)).max() < 1e-8 * scale


def test_rank_deficient_source_uses_pseudo_inverse():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(100, 2))
    zs = np.column_stack([a, a[:, 0] + a[:, 1], np.zeros(100) + 3.0])  # rank 2 in 4 columns
    zt = np.column_stack([2 * a[:, 0] - a[:, 1], a[:, 1] + 1])
    assert whitening(zs).rank == 2
    pa = ProcrustesAnalysis().fit(zs, zt)
    assert pa.map_.source_rank == 2 and pa.map_.target_rank == 2
    assert np.all(np.isfinite(pa.map_.matrix))
    b = rng.normal(size=(10, 2))
    probe = np.column_stack([b, b.sum(axis=1), np.full(10, 3.0)])
    np.testing.assert_allclose(pa.transform(probe), np.column_stack([2 * b[:, 0] - b[:, 1], b[:, 1] + 1]), atol=1e-9)


def test_rank_deficient_target_is_reproduced():
    rng = np.random.default_rng(3)
    zs = rng.normal(size=(80, 3))
    zt = np.column_stack([zs[:, 0], 2 * zs[:, 0], np.full(80, -1.0)])  # rank 1
    pa = ProcrustesAnalysis().fit(zs, zt)
    assert pa.map_.target_rank == 1
    np.testing.assert_allclose(pa.transform(zs), zt, atol=1e-9)


def test_two_link_matched_ratios_are_mapped_exactly():
    src = load_arm("configs/arms/makondo_source.yaml")  # L = (0.5, 0.5)
    tgt = Arm("tgt", np.array([0.7, 0.7]), src.limits, ("a", "b"))  # x_t = 1.4 x_s for the same q
    rng = np.random.default_rng(4)
    q = src.sample_q(rng, 300)
    pa = ProcrustesAnalysis().fit(join_joint(q, src.fk(q)), join_joint(q, tgt.fk(q)))
    q2 = src.sample_q(rng, 1000)
    q_hat, x_hat = pa.transform_qx(q2, src.fk(q2))
    assert pa.source_dof_ == 2 and pa.target_dof_ == 2
    assert np.abs(q_hat - q2).max() < 1e-9
    assert np.linalg.norm(x_hat - tgt.fk(q2), axis=1).max() < 1e-9
    assert np.linalg.norm(tgt.fk(tgt.clip(q_hat)) - x_hat, axis=1).max() < 1e-9


def test_three_to_two_joint_map_with_different_dimensions():
    # A 3-joint source and a 2-joint target (5 vs 4 columns): the map is still well defined.
    rng = np.random.default_rng(5)
    zs = rng.normal(size=(100, 5))
    M = rng.normal(size=(4, 5))
    pa = ProcrustesAnalysis(source_dof=3, target_dof=2).fit(zs, zs @ M.T)
    q, x = pa.transform_qx(zs[:, :3], zs[:, 3:])
    assert q.shape == (100, 2) and x.shape == (100, 2)
    np.testing.assert_allclose(np.hstack([q, x]), zs @ M.T, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(n=st.integers(1, 20), d=st.integers(0, 5), m=st.integers(0, 3))
def test_property_split_join_roundtrip(n, d, m):
    z = np.arange(n * (d + m), dtype=float).reshape(n, d + m)
    q, x = split_joint(z, d)
    assert q.shape == (n, d) and x.shape == (n, m)
    np.testing.assert_array_equal(join_joint(q, x), z)


def test_faults_raise_typed_errors():
    rng = np.random.default_rng(6)
    zs, zt = rng.normal(size=(20, 4)), rng.normal(size=(20, 4))
    with pytest.raises(NotFittedError):
        ProcrustesAnalysis().transform(zs)
    bad = zs.copy()
    bad[3, 1] = np.nan
    with pytest.raises(TransferFitError, match="NaN"):
        ProcrustesAnalysis().fit(bad, zt)
    with pytest.raises(TransferFitError, match="20 and 19 rows"):
        ProcrustesAnalysis().fit(zs, zt[:19])
    with pytest.raises(TransferFitError, match="too few"):
        ProcrustesAnalysis().fit(zs[:1], zt[:1])
    with pytest.raises(TransferFitError, match="constant"):
        ProcrustesAnalysis().fit(np.ones((20, 4)), zt)
    with pytest.raises(TransferFitError, match="shape"):
        ProcrustesAnalysis().fit(zs[:, 0], zt[:, 0])
    with pytest.raises(ValueError, match=r"^eig_rtol: got 0; allowed: "):
        ProcrustesAnalysis(eig_rtol=0)
    with pytest.raises(ValueError, match=r"^source_dof: got 4; allowed: "):
        ProcrustesAnalysis(source_dof=4).fit(zs, zt)
    pa = ProcrustesAnalysis().fit(zs, zt)
    with pytest.raises(ValueError, match="shape"):
        pa.transform(zs[:, :3])
    with pytest.raises(ValueError, match="NaN"):
        pa.transform(bad)
