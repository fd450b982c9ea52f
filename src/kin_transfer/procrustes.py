"""Global Procrustes Analysis (PA) between two robots' joint spaces z = (q, x) (pure numpy).

Procrustes step (algorithms.md 4; Bocsi et al. 2013, Makondo et al. 2015) for corresponding rows
z_s[i] <-> z_t[i]:

    s = B_s (z_s - w_s),  t = B_t (z_t - w_t)       whitening, B = Lambda^{-1/2} V^T
    A = Sigma_ts Sigma_ss^{-1}                      least squares for t = A s
    z_t_hat = B_t^+ A B_s (z_s - w_s) + w_t

Near-zero covariance eigenvalues are dropped (B then has fewer rows than z has columns and B^+
is its Moore-Penrose inverse), so the two sides may have different dimensions (different numbers
of joints) and either side may be rank deficient. The composite is one affine map
z_t_hat = M (z_s - w_s) + w_t with M = B_t^+ A B_s, which is what is stored and applied.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from sklearn.exceptions import NotFittedError

from kin_common.errors import ConfigError, KinError
from kin_common.validate import finite_rows
from kin_sim.arm import TASK_DIM

DEFAULT_EIG_RTOL = 1e-9  # eigenvalues below rtol * largest are treated as zero (rank deficiency)


class TransferFitError(KinError, ValueError):
    """The correspondence pairs cannot be used to fit a map (too few, NaN, mismatched, degenerate)."""


class TransferWarning(UserWarning):
    """A fit completed but something is worth knowing (e.g. EM stopped before converging)."""


# -- small helpers shared by the kin_transfer modules --------------------------------------------
def split_joint(z: np.ndarray, dof: int) -> tuple[np.ndarray, np.ndarray]:
    """Split joint rows z = (q, x) of shape (n, dof + m) into q (n, dof) and x (n, m) (copies)."""
    z = np.asarray(z, dtype=float)
    if z.ndim not in (1, 2):
        raise ValueError(f"z: got an array of shape {z.shape}; allowed: (n, dof + m) or (dof + m,)")
    if not isinstance(dof, int | np.integer) or isinstance(dof, bool) or not 0 <= dof <= z.shape[-1]:
        raise ConfigError("dof", dof, f"an int in [0, {z.shape[-1]}] (columns of z)")
    return z[..., :dof].copy(), z[..., dof:].copy()


def join_joint(q: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Stack commands q (n, d) and positions x (n, m) into joint rows z = (q, x) of shape (n, d + m)."""
    q, x = np.asarray(q, dtype=float), np.asarray(x, dtype=float)
    if q.ndim != x.ndim or q.ndim not in (1, 2) or q.shape[:-1] != x.shape[:-1]:
        raise ValueError(f"q, x: got shapes {q.shape} and {x.shape}; allowed: (n, d) and (n, m)")
    return np.concatenate([q, x], axis=-1)


def check_pairs(source_pairs, target_pairs, min_pairs: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Validate correspondence arrays: 2-D, finite, same number of rows, at least min_pairs rows."""
    zs = _as_2d(source_pairs, "source_pairs")
    zt = _as_2d(target_pairs, "target_pairs")
    if zs.shape[0] != zt.shape[0]:
        raise TransferFitError(
            f"source_pairs and target_pairs must correspond row by row: got {zs.shape[0]} and "
            f"{zt.shape[0]} rows"
        )
    if zs.shape[0] < min_pairs:
        raise TransferFitError(f"too few correspondence pairs: got {zs.shape[0]}; need at least {min_pairs}")
    return zs, zt


def _as_2d(a, name: str) -> np.ndarray:
    try:
        arr = np.asarray(a, dtype=float)
    except (TypeError, ValueError) as e:
        raise TransferFitError(f"{name}: not a numeric array ({e})") from None
    if arr.ndim != 2 or arr.shape[1] < 1:
        raise TransferFitError(f"{name}: got an array of shape {arr.shape}; need (n_pairs, dof + m)")
    if not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.all(np.isfinite(arr), axis=1)))
        raise TransferFitError(f"{name}: {bad} row(s) contain NaN or inf")
    return arr


def _check_points(z, n_features: int, name: str = "source_points") -> np.ndarray:
    arr = np.asarray(z, dtype=float)
    if arr.shape == (n_features,):  # one point
        arr = arr[None]
    return finite_rows(arr, n_features, name, hint=" as in fit")


def check_eig_rtol(eig_rtol) -> float:
    if isinstance(eig_rtol, bool) or not isinstance(eig_rtol, int | float) or not 0 < eig_rtol < 1:
        raise ConfigError("eig_rtol", eig_rtol, "a float in (0, 1), e.g. 1e-9")
    return float(eig_rtol)


def check_task_dim(value) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ConfigError("task_dim", value, "an int >= 1 (columns of x; planar arms: 2)")
    return int(value)


def _int_param(name: str, value, lo: int, allowed: str, allow_none: bool = False):
    """An int >= lo (or None with allow_none), else ConfigError(name, value, allowed): the
    mappings' hyper-parameter checks."""
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < lo:
        raise ConfigError(name, value, allowed)
    return int(value)


def _float_param(name: str, value, allowed: str, lo: float = 0.0, strict: bool = True) -> float:
    """A finite float > lo (>= lo with strict=False), else ConfigError(name, value, allowed)."""
    ok = not isinstance(value, bool) and isinstance(value, int | float) and np.isfinite(value)
    if not ok or (value <= lo if strict else value < lo):
        raise ConfigError(name, value, allowed)
    return float(value)


def check_dof(value, name: str):
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ConfigError(name, value, "None or an int >= 1 (joints of that robot)")
    return int(value)


# -- the Procrustes step ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Whitening:
    """Mean w, whitening B (r, D) and its pseudo-inverse B^+ (D, r) of one side; r = numerical rank."""

    mean: np.ndarray
    B: np.ndarray
    B_pinv: np.ndarray

    @property
    def rank(self) -> int:
        return int(self.B.shape[0])


def whitening(z: np.ndarray, eig_rtol: float = DEFAULT_EIG_RTOL) -> Whitening:
    """B = Lambda^{-1/2} V^T of the (biased) covariance of z, keeping eigenvalues > rtol * max."""
    w = z.mean(axis=0)
    zc = z - w
    cov = zc.T @ zc / z.shape[0]
    lam, V = np.linalg.eigh(cov)
    top = float(lam[-1]) if lam.size else 0.0
    # Why absolute floor too: a constant side has top == 0 (or ~1e-33 from rounding) -> no directions.
    keep = lam > max(eig_rtol * top, 1e-300) if top > 1e-24 else np.zeros_like(lam, dtype=bool)
    if not np.any(keep):
        raise TransferFitError("a side of the correspondence pairs is constant (zero covariance): nothing to map")
    lam, V = lam[keep], V[:, keep]
    B = (V / np.sqrt(lam)).T
    B_pinv = V * np.sqrt(lam)  # exact Moore-Penrose inverse of B since V has orthonormal columns
    return Whitening(w, B, B_pinv)


@dataclass(frozen=True)
class AffineMap:
    """z_t_hat = M (z_s - source_mean) + target_mean; one fitted Procrustes step."""

    source_mean: np.ndarray  # (D_s,)
    target_mean: np.ndarray  # (D_t,)
    matrix: np.ndarray  # (D_t, D_s) = B_t^+ A B_s
    source_rank: int
    target_rank: int

    def apply(self, zs: np.ndarray) -> np.ndarray:
        return (zs - self.source_mean) @ self.matrix.T + self.target_mean


def procrustes_step(zs: np.ndarray, zt: np.ndarray, eig_rtol: float = DEFAULT_EIG_RTOL) -> AffineMap:
    """Fit one Procrustes step on already-validated pairs (n, D_s) <-> (n, D_t)."""
    ws, wt = whitening(zs, eig_rtol), whitening(zt, eig_rtol)
    s = (zs - ws.mean) @ ws.B.T  # (n, r_s), Sigma_ss = I up to rounding
    t = (zt - wt.mean) @ wt.B.T  # (n, r_t)
    # Why lstsq rather than Sigma_ts alone: it is A = Sigma_ts Sigma_ss^{-1} without assuming the
    # whitening is exact, and stays well defined if s is still (numerically) rank deficient.
    At, *_ = np.linalg.lstsq(s, t, rcond=None)  # (r_s, r_t) = A^T
    M = wt.B_pinv @ At.T @ ws.B
    return AffineMap(ws.mean, wt.mean, M, ws.rank, wt.rank)


def rms_error(pred: np.ndarray, true: np.ndarray) -> float:
    """c = sqrt(mean_i |pred_i - true_i|^2) (the LPA cluster error, in the units of z)."""
    return float(math.sqrt(np.mean(np.sum((pred - true) ** 2, axis=1)))) if len(pred) else 0.0


class _TransferBase:
    """Shared API: fit(source_pairs, target_pairs) -> self; transform(source_points) -> z_t_hat."""

    method = "base"

    def _check_fitted(self) -> None:
        if not hasattr(self, "n_features_in_"):
            raise NotFittedError(f"this {type(self).__name__} is not fitted yet: call fit(source_pairs, target_pairs) first")

    def fit_transform(self, source_pairs, target_pairs) -> np.ndarray:
        return self.fit(source_pairs, target_pairs).transform(source_pairs)

    def transform_qx(self, q_source, x_source) -> tuple[np.ndarray, np.ndarray]:
        """Map source commands (n, d_s) and positions (n, m_s); returns (q_target, x_target)."""
        self._check_fitted()
        if self.target_dof_ is None:
            raise ConfigError("target_dof", None, "an int >= 1 to split the mapped rows into (q, x)")
        return split_joint(self.transform(join_joint(q_source, x_source)), self.target_dof_)

    def _resolve_dofs(self, zs: np.ndarray, zt: np.ndarray) -> None:
        """source_dof_ / target_dof_: given, or columns minus task_dim (planar arms: m = 2)."""
        for name, dof, z, label in (("source_dof", self.source_dof, zs, "source_pairs"),
                                    ("target_dof", self.target_dof, zt, "target_pairs")):
            d = z.shape[1] - self.task_dim if dof is None else dof
            if not 1 <= d < z.shape[1]:
                if dof is not None:
                    raise ConfigError(name, dof, f"an int in [1, {z.shape[1] - 1}] (q columns of {label})")
                d = None  # generic data without a (q, x) split: only transform_qx needs it
            setattr(self, name + "_", d)


class ProcrustesAnalysis(_TransferBase):
    """Global PA: one Procrustes step on all pairs.

    Parameters
    ----------
    source_dof, target_dof : number of joints (the q columns come first in z); None -> columns
        minus task_dim. Used by `transform_qx`. Sides may differ in dimension.
    task_dim : columns of x (2 for the planar arms).
    eig_rtol : relative tolerance for dropping near-zero covariance eigenvalues.

    Attributes after fit: map_ (AffineMap), source_dof_, target_dof_, n_features_in_, n_features_out_, n_pairs_,
    train_rmse_ (RMS error on the training pairs, units of z), fit_time_s_.
    """

    method = "pa"

    def __init__(self, *, source_dof: int | None = None, target_dof: int | None = None,
                 task_dim: int = TASK_DIM, eig_rtol: float = DEFAULT_EIG_RTOL):
        self.source_dof = check_dof(source_dof, "source_dof")
        self.target_dof = check_dof(target_dof, "target_dof")
        self.task_dim = check_task_dim(task_dim)
        self.eig_rtol = check_eig_rtol(eig_rtol)

    def fit(self, source_pairs, target_pairs) -> ProcrustesAnalysis:
        t0 = time.perf_counter()
        self.__dict__.pop("n_features_in_", None)  # a failed refit must not look fitted
        zs, zt = check_pairs(source_pairs, target_pairs, min_pairs=2)
        self._resolve_dofs(zs, zt)
        self.map_ = procrustes_step(zs, zt, self.eig_rtol)
        self.n_pairs_ = zs.shape[0]
        self.n_features_in_, self.n_features_out_ = zs.shape[1], zt.shape[1]
        self.train_rmse_ = rms_error(self.map_.apply(zs), zt)
        self.fit_time_s_ = time.perf_counter() - t0
        return self

    def transform(self, source_points) -> np.ndarray:
        self._check_fitted()
        return self.map_.apply(_check_points(source_points, self.n_features_in_))
