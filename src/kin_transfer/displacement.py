"""A shared-motor-space transfer: the command kept, the position moved by a smooth displacement field.

The correspondences already assume that the two robots share their motor space (the source
executes the target's own commands, kin_transfer.correspondence). Under that assumption a
source sample (q, x_s) maps to (q, x_s + d(q)) with d(q) = fk_target(q) - fk_source(q): the
command stays what it was, and only where it puts the hand differs. Every pair measures d at
its command (x_t - x_s), and d is as smooth as the two arms' kinematics, so a Gaussian process
regression over q (scikit-learn: an anisotropic RBF kernel, its scale and length scales and a
white-noise level fitted by marginal likelihood on the pairs) predicts it between them. On the
three-link pair (tuning seeds 100-102) this maps the source's 5000 samples with a median error
below 0.01 mm from 300 pairs, where LPA's local affine maps of (q, x) leave 45-66 % of them off
by 5 mm or more (docs/results.md section 8). What it needs that LPA does not: equal dof and the
same joint convention on both robots; what it does not do: map a source whose commands mean
something else on the target (LPA's q map can).

`predict_std` gives the process's own predictive spread of d at a command: far from every pair
it grows to the prior's scale, so it can say which mapped points are extrapolations.
Pure numpy / scikit-learn.
"""

from __future__ import annotations

import time
import warnings

import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as Constant
from threadpoolctl import threadpool_limits  # scikit-learn's own dependency

from kin_common.errors import ConfigError
from kin_sim.arm import TASK_DIM
from kin_transfer.procrustes import (
    TransferFitError,
    _check_points,
    _int_param,
    _TransferBase,
    check_dof,
    check_pairs,
    check_task_dim,
    rms_error,
    split_joint,
)


def _fraction(name: str, value) -> float:
    ok = not isinstance(value, bool) and isinstance(value, int | float) and np.isfinite(value) and 0 < value < 1
    if not ok:
        raise ConfigError(name, value, "a float in (0, 1)")
    return float(value)


class MotorDisplacement(_TransferBase):
    """Displacement-field estimator: fit(source_pairs, target_pairs) then transform(source_points).

    Parameters (validated here; ConfigError, a ValueError, "name: got X; allowed: Y")
    ----------
    fit_pairs : the kernel's hyper-parameters are fitted on at most this many pairs (evenly
        strided, deterministic): the marginal-likelihood gradient costs O(n^2) memory and more
        per step, and a few hundred pairs fix the dof + 2 numbers well.
    max_pairs : the process is then conditioned on at most this many pairs (strided): O(n^3) once.
    noise_floor : lower bound of the white-noise level, in (0, 1) (normalised units of d); the
        simulator's measurements are exact, so the fit sits at this bound. With the optimum on
        a bound L-BFGS-B often ends "abnormally" in its line search; the optimiser's warnings
        are kept in fit_warnings_ rather than raised on every transfer, and train_rmse_ says
        whether the fit is good.
    restarts : further kernel fits from random starting points (scikit-learn's
        n_restarts_optimizer; the best marginal likelihood wins). With 1 mm measurement noise
        one of eight tuning seeds' fits at 300 pairs ended in a local optimum (length scales of
        0.04-0.3 rad, median error 53 mm against 1.5-1.8 mm); two restarts found the right one
        (bench/mapping_error_study.py --noise 0.001). Noise-free pairs needed none.
    source_dof, target_dof, task_dim : as LPA's; source and target dof must be equal.
    random_state : seed of the restarts' starting points.

    Attributes after fit: gp_ (GaussianProcessRegressor), kernel_ (fitted), n_pairs_,
    pairs_used_, fit_warnings_, source_dof_, target_dof_, n_features_in_, n_features_out_,
    train_rmse_, fit_time_s_.
    """

    method = "displacement"

    def __init__(self, *, fit_pairs: int = 400, max_pairs: int = 3000, noise_floor: float = 1e-10,
                 restarts: int = 2, source_dof: int | None = None, target_dof: int | None = None,
                 task_dim: int = TASK_DIM, random_state: int | None = 0):
        self.fit_pairs = _int_param("fit_pairs", fit_pairs, 2, "an int >= 2")
        self.max_pairs = _int_param("max_pairs", max_pairs, 2, "an int >= 2")
        self.noise_floor = _fraction("noise_floor", noise_floor)  # the noise level's upper bound is 1
        self.restarts = _int_param("restarts", restarts, 0, "an int >= 0")
        self.source_dof = check_dof(source_dof, "source_dof")
        self.target_dof = check_dof(target_dof, "target_dof")
        self.task_dim = check_task_dim(task_dim)
        seeds = "None or an int in [0, 2**32)"
        self.random_state = _int_param("random_state", random_state, 0, seeds, allow_none=True)
        if self.random_state is not None and self.random_state >= 2**32:
            raise ConfigError("random_state", random_state, seeds)

    def fit(self, source_pairs, target_pairs) -> MotorDisplacement:
        t0 = time.perf_counter()
        self.__dict__.pop("n_features_in_", None)  # a failed refit must not look fitted
        zs, zt = check_pairs(source_pairs, target_pairs, min_pairs=2)
        self._resolve_dofs(zs, zt)
        d = self.source_dof_
        if d is None or self.target_dof_ != d or zs.shape[1] != zt.shape[1]:
            raise TransferFitError(
                f"displacement needs one motor space for both robots: got source z {zs.shape[1]} columns "
                f"({self.source_dof_} joints), target z {zt.shape[1]} ({self.target_dof_} joints); use lpa")
        q_s, x_s = split_joint(zs, d)
        q_t, x_t = split_joint(zt, d)
        if not np.allclose(q_s, q_t, rtol=0.0, atol=1e-9):
            raise TransferFitError("displacement: the pairs' commands differ between source and target "
                                   "(clipped to the source's limits?); it needs the same command on both; use lpa")
        disp = x_t - x_s
        hyper = _strided(len(q_t), self.fit_pairs)
        kernel = (Constant(1.0, (1e-6, 1e6)) * RBF(np.ones(d), (1e-2, 1e2))
                  + WhiteKernel(max(1e-6, self.noise_floor), (self.noise_floor, 1.0)))
        # One BLAS thread: on 2 shared cores it was faster (1.5-1.8 s against 2.6-3.0 s for 300
        # pairs), and a fixed thread count keeps the fitted numbers independent of the core count.
        with warnings.catch_warnings(record=True) as caught, threadpool_limits(1):
            warnings.simplefilter("always", ConvergenceWarning)
            gp = GaussianProcessRegressor(kernel, normalize_y=True, n_restarts_optimizer=self.restarts,
                                          random_state=self.random_state).fit(q_t[hyper], disp[hyper])
        self.fit_warnings_ = [str(w.message) for w in caught if issubclass(w.category, ConvergenceWarning)]
        for w in caught:
            if not issubclass(w.category, ConvergenceWarning):
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        used = _strided(len(q_t), self.max_pairs)
        if len(used) != len(hyper) or np.any(used != hyper):
            try:
                with threadpool_limits(1):
                    gp = GaussianProcessRegressor(gp.kernel_, normalize_y=True, optimizer=None).fit(q_t[used], disp[used])
            except np.linalg.LinAlgError as e:  # the denser set's kernel matrix not positive definite
                raise TransferFitError(f"displacement: conditioning on {len(used)} pairs failed ({e}); "
                                       "raise noise_floor or lower max_pairs") from None
        self.gp_, self.kernel_ = gp, gp.kernel_
        self.n_pairs_, self.pairs_used_ = len(q_t), len(used)
        self.n_features_in_, self.n_features_out_ = zs.shape[1], zt.shape[1]
        self.train_rmse_ = rms_error(self._map(zs), zt)
        self.fit_time_s_ = time.perf_counter() - t0
        return self

    def _map(self, zs: np.ndarray) -> np.ndarray:
        q, x = split_joint(zs, self.source_dof_)
        with threadpool_limits(1):
            d = self.gp_.predict(q)
        return np.hstack([q, x + d.reshape(len(q), -1)])

    def transform(self, source_points) -> np.ndarray:
        self._check_fitted()
        zs = _check_points(source_points, self.n_features_in_)
        if zs.shape[0] == 0:
            return np.zeros((0, self.n_features_out_))
        return self._map(zs)

    def predict_std(self, q) -> np.ndarray:
        """The process's predictive spread at each command (n,), in metres (the norm over x's
        columns of their standard deviations; it includes the fitted white-noise level, so it
        is the spread of a measured displacement, not of d alone)."""
        self._check_fitted()
        q = _check_points(q, self.source_dof_, "q")
        if q.shape[0] == 0:
            return np.zeros(0)
        with threadpool_limits(1):
            _, std = self.gp_.predict(q, return_std=True)
        return np.linalg.norm(np.asarray(std).reshape(len(q), -1), axis=1)


def _strided(n: int, cap: int) -> np.ndarray:
    """At most `cap` of range(n), evenly spread and always the same for the same n."""
    if n <= cap:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, cap).round().astype(int))
