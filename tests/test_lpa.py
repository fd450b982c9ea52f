"""Local Procrustes Analysis: piecewise-linear known answers, arm pairs, determinism, faults."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kin_sim.arm import load_arm
from kin_transfer.lpa import LocalProcrustesAnalysis
from kin_transfer.procrustes import (
    ProcrustesAnalysis,
    TransferFitError,
    TransferWarning,
    join_joint,
)

A1 = np.array([[1.0, 0.2, 0.0], [0.0, 1.0, 0.5], [0.3, -0.4, 1.0]])
A2 = np.array([[0.6, -0.5, 0.2], [0.8, 0.1, -0.3], [0.0, 0.9, 0.4]])
B1, B2 = np.array([0.1, 0.0, -0.2]), np.array([-0.4, 0.3, 0.5])


def piecewise(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """z_s = (q1, q2, x) in two separated slabs of q1; a different affine map on each."""
    zs = rng.uniform(-1, 1, size=(n, 3))
    zs[:, 0] = np.where(zs[:, 0] < 0, zs[:, 0] - 0.5, zs[:, 0] + 0.5)
    left = zs[:, 0] < 0
    zt = np.where(left[:, None], zs @ A1.T + B1, zs @ A2.T + B2)
    return zs, zt


def curved(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A smooth nonlinear map: every cluster keeps some error, so splitting goes on."""
    zs = rng.uniform(-1, 1, size=(n, 3))
    return zs, np.column_stack([np.sin(2 * zs[:, 0]) + zs[:, 2], zs[:, 1] ** 2, np.cos(zs[:, 0] + zs[:, 1])])


def lpa(**kw) -> LocalProcrustesAnalysis:
    kw.setdefault("source_dof", 2)
    kw.setdefault("task_dim", 1)
    return LocalProcrustesAnalysis(**kw)


def test_piecewise_linear_map_beats_pa_and_reaches_c_min():
    rng = np.random.default_rng(0)
    zs, zt = piecewise(rng, 400)
    pa = ProcrustesAnalysis().fit(zs, zt)
    m = lpa(c_min=0.003).fit(zs, zt)
    assert m.n_components_ == 2  # one split explains the data; no further splits
    assert max(m.init_errors_) <= 0.003 and max(m.component_errors_) <= 0.003
    assert m.train_rmse_ <= 0.003 < pa.train_rmse_ / 10
    test_s, test_t = piecewise(rng, 200)
    assert np.sqrt(np.mean(np.sum((m.transform(test_s) - test_t) ** 2, axis=1))) < 0.003


@pytest.mark.parametrize("clustering", ["motor", "joint", "pca"])
def test_every_clustering_space_solves_the_piecewise_map(clustering):
    zs, zt = piecewise(np.random.default_rng(1), 300)
    m = lpa(clustering=clustering, n_pca_components=2).fit(zs, zt)
    assert m.train_rmse_ < 0.003
    assert (m.pca_ is not None) == (clustering == "pca")


def test_same_seed_same_map_and_blend_weights():
    zs, zt = curved(np.random.default_rng(2), 300)
    probe = np.random.default_rng(3).uniform(-1.5, 1.5, size=(100, 3))
    a = lpa(c_min=1e-3, random_state=7).fit(zs, zt)
    b = lpa(c_min=1e-3, random_state=7).fit(zs, zt)
    assert a.n_components_ == b.n_components_ > 2
    np.testing.assert_array_equal(a.transform(probe), b.transform(probe))
    g = a.responsibilities(probe)
    np.testing.assert_allclose(g.sum(axis=1), 1.0)


def test_top_n_prediction_renormalises():
    zs, zt = curved(np.random.default_rng(4), 300)
    m = lpa(c_min=1e-3, n_pred_components=2).fit(zs, zt)
    g = m.responsibilities(zs)
    assert np.all(np.count_nonzero(g, axis=1) <= 2)
    np.testing.assert_allclose(g.sum(axis=1), 1.0)
    one = lpa(c_min=1e-3, n_pred_components=1).fit(zs, zt)
    assert set(np.unique(one.responsibilities(zs))) <= {0.0, 1.0}


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_property_single_component_equals_global_pa(seed):
    rng = np.random.default_rng(seed)
    zs, zt = rng.normal(size=(60, 4)), rng.normal(size=(60, 3))
    m = LocalProcrustesAnalysis(c_min=1e6).fit(zs, zt)  # nothing to split
    assert m.n_components_ == 1
    np.testing.assert_allclose(m.transform(zs), ProcrustesAnalysis().fit(zs, zt).transform(zs), atol=1e-9)


def test_three_link_pair_lpa_beats_pa_and_keeps_q():
    src, tgt = load_arm("configs/arms/three_link_source.yaml"), load_arm("configs/arms/three_link_target.yaml")
    rng = np.random.default_rng(5)
    q = src.sample_q(rng, 500)
    zs, zt = join_joint(q, src.fk(q)), join_joint(q, tgt.fk(q))
    q2 = src.sample_q(rng, 1000)
    shares = {}
    for name, model in (("pa", ProcrustesAnalysis()), ("lpa", LocalProcrustesAnalysis())):
        q_hat, x_hat = model.fit(zs, zt).transform_qx(q2, src.fk(q2))
        assert np.abs(q_hat - q2).max() < 1e-9  # shared motor space: q maps onto itself
        shares[name] = np.mean(np.linalg.norm(tgt.fk(tgt.clip(q_hat)) - x_hat, axis=1) < 0.01)
    assert shares["pa"] < 0.2 and shares["lpa"] > 0.6


def test_makondo_two_link_pair_is_nearly_exact_with_lpa():
    src, tgt = load_arm("configs/arms/makondo_source.yaml"), load_arm("configs/arms/makondo_target.yaml")
    rng = np.random.default_rng(6)
    q = src.sample_q(rng, 300)
    m = LocalProcrustesAnalysis(c_min=0.003).fit(join_joint(q, src.fk(q)), join_joint(q, tgt.fk(q)))
    q2 = src.sample_q(rng, 1000)
    q_hat, x_hat = m.transform_qx(q2, src.fk(q2))
    assert np.mean(np.linalg.norm(tgt.fk(tgt.clip(q_hat)) - x_hat, axis=1) < 0.01) > 0.97


def test_em_non_convergence_warns_or_raises():
    zs, zt = curved(np.random.default_rng(7), 300)
    with pytest.warns(TransferWarning, match="EM did not converge"):
        m = lpa(c_min=1e-3, em_max_iter=1, em_tol=1e-12).fit(zs, zt)
    assert not m.em_converged_ and np.all(np.isfinite(m.transform(zs)))
    with pytest.raises(TransferFitError, match="EM did not converge"):
        lpa(c_min=1e-3, em_max_iter=1, em_tol=1e-12, on_em_failure="error").fit(zs, zt)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m0 = lpa(c_min=1e-3, em_max_iter=0).fit(zs, zt)  # no EM requested: no warning
    assert m0.n_components_ == m0.init_n_components_ and m0.em_converged_


def test_init_only_mixture_is_a_proper_gaussian_mixture():
    from scipy.stats import multivariate_normal

    zs, zt = curved(np.random.default_rng(10), 300)
    g = lpa(c_min=1e-3, em_max_iter=0).fit(zs, zt).gmm_
    assert g.n_components > 2
    f = zs[:, :2]
    dens = np.column_stack([w * multivariate_normal(mu, c).pdf(f) for w, mu, c in zip(g.weights_, g.means_, g.covariances_, strict=True)])
    np.testing.assert_allclose(g.predict_proba(f), dens / dens.sum(axis=1, keepdims=True), atol=1e-9)


def test_max_components_caps_splitting():
    zs, zt = curved(np.random.default_rng(8), 300)
    assert lpa(c_min=1e-9, max_components=3).fit(zs, zt).n_components_ == 3
    assert lpa(c_min=1e-9, max_components=1).fit(zs, zt).n_components_ == 1


@pytest.mark.parametrize(
    ("kw", "pattern"),
    [
        ({"c_min": -0.1}, r"^c_min: got -0.1; allowed: "),
        ({"c_min": float("nan")}, r"^c_min: got nan; allowed: "),
        ({"n_min": 1}, r"^n_min: got 1; allowed: "),
        ({"clustering": "task"}, r"^clustering: got 'task'; allowed: motor \| joint \| pca$"),
        ({"max_components": 0}, r"^max_components: got 0; allowed: "),
        ({"n_pred_components": 0}, r"^n_pred_components: got 0; allowed: "),
        ({"on_em_failure": "ignore"}, r"^on_em_failure: got 'ignore'; allowed: warn \| error$"),
        ({"random_state": "x"}, r"^random_state: got 'x'; allowed: "),
        ({"em_max_iter": -1}, r"^em_max_iter: got -1; allowed: "),
    ],
)
def test_hyper_parameters_are_validated_on_construction(kw, pattern):
    with pytest.raises(ValueError, match=pattern):
        LocalProcrustesAnalysis(**kw)


def test_fit_faults_raise_typed_errors():
    zs, zt = piecewise(np.random.default_rng(9), 100)
    with pytest.raises(TransferFitError, match="need at least n_min = 10"):
        lpa().fit(zs[:9], zt[:9])
    with pytest.raises(TransferFitError, match="100 and 99 rows"):
        lpa().fit(zs, zt[:99])
    bad = zt.copy()
    bad[0, 0] = np.inf
    with pytest.raises(TransferFitError, match="NaN or inf"):
        lpa().fit(zs, bad)
    with pytest.raises(ValueError, match=r"^source_dof: got None; allowed: "):
        LocalProcrustesAnalysis(clustering="motor").fit(zs[:, :2], zt)  # 2 columns - task_dim 2 = 0 joints
    with pytest.raises(ValueError, match=r"^n_pca_components: got 5; allowed: "):
        lpa(clustering="pca", n_pca_components=5).fit(zs, zt)
