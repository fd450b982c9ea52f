"""The shared-motor-space displacement field: known answers, arm pairs, spreads, faults."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.exceptions import NotFittedError

from kin_common.errors import ConfigError
from kin_sim.arm import load_arm
from kin_transfer.displacement import MotorDisplacement, _strided
from kin_transfer.lpa import LocalProcrustesAnalysis
from kin_transfer.mapping import make_mapper
from kin_transfer.procrustes import TransferFitError, join_joint

SRC, TGT = "configs/arms/three_link_source.yaml", "configs/arms/three_link_target.yaml"


def pairs(src, tgt, q):
    return join_joint(q, src.fk(q)), join_joint(q, tgt.fk(q))


def errors(tgt, q_hat, x_hat):
    return np.linalg.norm(tgt.fk(tgt.clip(q_hat)) - x_hat, axis=1)


def test_three_link_pair_maps_far_better_than_lpa_and_keeps_q():
    src, tgt = load_arm(SRC), load_arm(TGT)
    rng = np.random.default_rng(5)
    zs, zt = pairs(src, tgt, src.sample_q(rng, 300))
    q2 = src.sample_q(rng, 1000)
    q_hat, x_hat = MotorDisplacement().fit(zs, zt).transform_qx(q2, src.fk(q2))
    assert np.array_equal(q_hat, q2)  # the command is kept as it is
    e_disp = errors(tgt, q_hat, x_hat)
    q_l, x_l = LocalProcrustesAnalysis().fit(zs, zt).transform_qx(q2, src.fk(q2))
    e_lpa = errors(tgt, q_l, x_l)
    assert np.median(e_disp) < 1e-3 and np.mean(e_disp < 0.005) > 0.97
    assert np.median(e_disp) < np.median(e_lpa) / 5


def test_a_constant_offset_is_exact_and_training_pairs_are_reproduced():
    rng = np.random.default_rng(1)
    q = rng.uniform(-1, 1, (60, 2))
    xs = np.column_stack([np.sin(q[:, 0]), np.cos(q[:, 1])])
    zs, zt = join_joint(q, xs), join_joint(q, xs + [0.1, -0.2])
    m = MotorDisplacement().fit(zs, zt)
    assert m.train_rmse_ < 1e-6 and m.n_pairs_ == m.pairs_used_ == 60
    q2 = rng.uniform(-1, 1, (50, 2))
    x2 = rng.normal(size=(50, 2))
    np.testing.assert_allclose(m.transform(join_joint(q2, x2)), join_joint(q2, x2 + [0.1, -0.2]), atol=1e-5)


def test_predictive_spread_grows_away_from_the_pairs():
    src, tgt = load_arm(SRC), load_arm(TGT)
    rng = np.random.default_rng(2)
    q = src.sample_q(rng, 200)
    q = q[q[:, 0] < 0]  # pairs on one half of the first joint only
    m = MotorDisplacement().fit(*pairs(src, tgt, q))
    near, far = q[:20] + 0.01, q[:20].copy()
    far[:, 0] = 1.5  # the other half
    assert np.all(m.predict_std(far) > 10 * m.predict_std(near).max())
    assert m.predict_std(np.zeros((0, 3))).shape == (0,)


def test_noisy_pairs_fit_the_noise_and_restarts_are_deterministic():
    src, tgt = load_arm(SRC), load_arm(TGT)
    rng = np.random.default_rng(8)
    q = src.sample_q(rng, 200)
    zs, zt = pairs(src, tgt, q)
    zs[:, 3:] += rng.normal(0, 0.001, (200, 2))
    zt[:, 3:] += rng.normal(0, 0.001, (200, 2))
    a, b = MotorDisplacement(restarts=2).fit(zs, zt), MotorDisplacement(restarts=2).fit(zs, zt)
    assert a.kernel_ == b.kernel_
    q2 = src.sample_q(rng, 500)
    e = errors(tgt, *a.transform_qx(q2, src.fk(q2)))
    assert 2e-4 < np.median(e) < 3e-3  # the noise is fitted, not interpolated, and not exceeded much


def test_subsets_are_deterministic_and_capped():
    src, tgt = load_arm(SRC), load_arm(TGT)
    zs, zt = pairs(src, tgt, src.sample_q(np.random.default_rng(3), 250))
    a = MotorDisplacement(fit_pairs=50, max_pairs=120).fit(zs, zt)
    b = MotorDisplacement(fit_pairs=50, max_pairs=120).fit(zs, zt)
    assert a.pairs_used_ == 120 and a.n_pairs_ == 250
    np.testing.assert_array_equal(a.transform(zs), b.transform(zs))
    assert list(_strided(5, 10)) == [0, 1, 2, 3, 4] and list(_strided(10, 3)) == [0, 4, 9]


@pytest.mark.parametrize("kw, key", [({"fit_pairs": 1}, "fit_pairs"), ({"max_pairs": 1.5}, "max_pairs"),
                                     ({"noise_floor": 0.0}, "noise_floor"), ({"noise_floor": float("nan")}, "noise_floor"),
                                     ({"noise_floor": 1.0}, "noise_floor"), ({"random_state": 2**32}, "random_state"),
                                     ({"random_state": -1}, "random_state"), ({"task_dim": 0}, "task_dim"),
                                     ({"restarts": -1}, "restarts")])
def test_parameters_are_validated_on_construction(kw, key):
    with pytest.raises(ConfigError, match=key):
        MotorDisplacement(**kw)
    with pytest.raises(ConfigError, match=key):
        make_mapper("displacement", **kw)


def test_faults_raise_typed_errors():
    rng = np.random.default_rng(4)
    q = rng.uniform(-1, 1, (30, 3))
    x = rng.normal(size=(30, 2))
    with pytest.raises(NotFittedError):
        MotorDisplacement().transform(join_joint(q, x))
    with pytest.raises(TransferFitError, match="one motor space"):  # 3 source joints, 2 target joints
        MotorDisplacement().fit(join_joint(q, x), join_joint(q[:, :2], x))
    with pytest.raises(TransferFitError, match="commands differ"):
        MotorDisplacement().fit(join_joint(q, x), join_joint(q + 0.1, x))
    bad = join_joint(q, x)
    bad[3, 1] = np.nan
    with pytest.raises(TransferFitError):
        MotorDisplacement().fit(bad, join_joint(q, x))
    with pytest.raises(TransferFitError, match="too few"):
        MotorDisplacement().fit(join_joint(q[:1], x[:1]), join_joint(q[:1], x[:1]))
    m = MotorDisplacement(fit_pairs=100, max_pairs=10).fit(join_joint(q, x), join_joint(q, x + 0.01))
    assert m.pairs_used_ == 10 and m.train_rmse_ < 1e-6  # more fit pairs than pairs; fewer conditioned on
    with pytest.raises(ValueError, match="allowed: .n, 5. as in fit"):
        m.transform(np.zeros((2, 4)))  # wrong width
    assert m.transform(np.zeros((0, 5))).shape == (0, 5)
