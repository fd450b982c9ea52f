"""Local Procrustes Analysis (Makondo, Rosman & Hasegawa 2015): a Gaussian-mixture blend of
local Procrustes maps from the source robot's z_s = (q, x_s) to the target's z_t = (q, x_t).

Fit (algorithms.md 4):
1. Hierarchical initialisation. Start with one cluster of all pairs. Repeatedly take the cluster
   with the largest local-PA error c_k = sqrt(mean |map_k(z_s) - z_t|^2) (units of z, i.e.
   metres when the motor space is shared and q maps exactly); if c_k > c_min, split it in two
   with k-means in the clustering space and keep the split only if both halves have >= N_min
   pairs. Stop when no cluster can be split or max_components is reached.
2. Initialise a GaussianMixture with those clusters (weights, means, precisions) and refine
   with EM in the clustering space ("motor": the q columns of z_s; "joint": all of z_s; "pca":
   a PCA projection of z_s; the clustering space is used for nothing else).
3. Refit each local PA on the final hard (argmax) assignments. A component left with fewer than
   N_min pairs is fitted on the N_min pairs it is most responsible for, so every component has a
   well-posed map.

Prediction: z_t_hat = sum_k gamma_k(z_s) map_k(z_s), gamma the mixture responsibilities, optionally
only the n_pred_components most responsible components (renormalised).

EM failing to converge (sklearn ConvergenceWarning) is, by default, turned into a
TransferWarning and the fit is kept: the mixture is only a soft partition for blending and its
local maps are refitted afterwards, so an un-converged EM still gives a valid map (and the
hierarchical init is already a good partition). Set on_em_failure="error" to get a
TransferFitError instead.
"""

from __future__ import annotations

import heapq
import time
import warnings

import numpy as np
from sklearn.cluster import KMeans
from sklearn.decomposition import PCA
from sklearn.exceptions import ConvergenceWarning
from sklearn.mixture import GaussianMixture

from kin_common.errors import ConfigError
from kin_sim.arm import TASK_DIM
from kin_transfer.procrustes import (
    DEFAULT_EIG_RTOL,
    AffineMap,
    TransferFitError,
    TransferWarning,
    _check_points,
    _float_param,
    _int_param,
    _TransferBase,
    check_dof,
    check_eig_rtol,
    check_pairs,
    check_task_dim,
    procrustes_step,
    rms_error,
)

CLUSTERING_SPACES = ("motor", "joint", "pca")
EM_FAILURE_POLICIES = ("warn", "error")


class LocalProcrustesAnalysis(_TransferBase):
    """LPA estimator: fit(source_pairs, target_pairs) then transform(source_points).

    Parameters (validated here; ConfigError, a ValueError, "name: got X; allowed: Y")
    ----------
    c_min : split clusters whose local RMS error exceeds this (units of z; paper 0.001-0.005 m).
    n_min : minimum pairs per cluster; None -> max(10, D_s + 1), D_s = columns of z_s (d_s + m_s).
    clustering : "motor" (the first source_dof_ columns of z_s), "joint" or "pca".
    n_pca_components : dimensions of the "pca" clustering space (<= D_s).
    max_components : cap on the number of mixture components.
    n_pred_components : blend only the top-n components per point (None: all).
    source_dof, target_dof : joints of each robot (q columns first in z); None -> columns minus
        task_dim. "motor" clustering uses the first source_dof_ columns of z_s.
    task_dim : columns of x (2 for the planar arms).
    em_max_iter, em_tol, reg_covar : GaussianMixture EM settings (full covariances);
        em_max_iter=0 skips EM and blends with the hierarchical-init mixture as is.
    on_em_failure : "warn" (keep the fit, emit TransferWarning) or "error" (TransferFitError).
    random_state : int seed (k-means, EM); same seed + same data -> same map.
    eig_rtol : relative eigenvalue tolerance of the local whitenings.

    Attributes after fit: maps_ (list of AffineMap), n_components_, gmm_ (GaussianMixture),
    pca_ (PCA or None), init_n_components_, init_errors_ (c_k after the hierarchical init),
    component_sizes_ (hard-assigned pairs per component), component_errors_ (local c_k after the
    refit), em_converged_, source_dof_, target_dof_, n_min_, n_pairs_, n_features_in_, n_features_out_, train_rmse_
    (blended map on the training pairs), fit_time_s_.
    """

    method = "lpa"

    def __init__(
        self,
        *,
        c_min: float = 0.003,
        n_min: int | None = None,
        clustering: str = "motor",
        n_pca_components: int = 2,
        max_components: int = 64,
        n_pred_components: int | None = None,
        source_dof: int | None = None,
        target_dof: int | None = None,
        task_dim: int = TASK_DIM,
        em_max_iter: int = 100,
        em_tol: float = 1e-3,
        reg_covar: float = 1e-6,
        on_em_failure: str = "warn",
        random_state: int | None = 0,
        eig_rtol: float = DEFAULT_EIG_RTOL,
    ):
        self.c_min = _float_param("c_min", c_min, "a finite float > 0 (paper: 0.001-0.005 m)")
        self.n_min = _int_param("n_min", n_min, 2, "None or an int >= 2", allow_none=True)
        if clustering not in CLUSTERING_SPACES:
            raise ConfigError("clustering", clustering, " | ".join(CLUSTERING_SPACES))
        self.clustering = clustering
        self.n_pca_components = _int_param("n_pca_components", n_pca_components, 1, "an int >= 1")
        self.max_components = _int_param("max_components", max_components, 1, "an int >= 1")
        self.n_pred_components = _int_param(
            "n_pred_components", n_pred_components, 1, "None or an int >= 1", allow_none=True)
        self.source_dof = check_dof(source_dof, "source_dof")
        self.target_dof = check_dof(target_dof, "target_dof")
        self.task_dim = check_task_dim(task_dim)
        self.em_max_iter = _int_param("em_max_iter", em_max_iter, 0, "an int >= 0 (0: no EM refinement)")
        self.em_tol = _float_param("em_tol", em_tol, "a finite float > 0")
        self.reg_covar = _float_param("reg_covar", reg_covar, "a finite float >= 0", strict=False)
        if on_em_failure not in EM_FAILURE_POLICIES:
            raise ConfigError("on_em_failure", on_em_failure, " | ".join(EM_FAILURE_POLICIES))
        self.on_em_failure = on_em_failure
        self.random_state = _int_param("random_state", random_state, 0, "None or an int >= 0", allow_none=True)
        self.eig_rtol = check_eig_rtol(eig_rtol)

    # -- fit ---------------------------------------------------------------------------------
    def fit(self, source_pairs, target_pairs) -> LocalProcrustesAnalysis:
        t0 = time.perf_counter()
        self.__dict__.pop("n_features_in_", None)  # a failed refit must not look fitted
        zs, zt = check_pairs(source_pairs, target_pairs, min_pairs=2)
        self._resolve_dofs(zs, zt)
        n, D_s = zs.shape
        if self.clustering == "motor" and self.source_dof_ is None:
            raise ConfigError("source_dof", None, f"an int in [1, {D_s - 1}] for clustering='motor' (q columns of z_s)")
        n_min = self.n_min if self.n_min is not None else max(10, D_s + 1)
        if n < n_min:
            raise TransferFitError(f"too few correspondence pairs for LPA: got {n}; need at least n_min = {n_min}")
        if self.clustering == "pca" and self.n_pca_components > D_s:
            raise ConfigError("n_pca_components", self.n_pca_components, f"an int in [1, {D_s}] (columns of source_pairs)")

        self.pca_ = None
        if self.clustering == "pca":
            self.pca_ = PCA(n_components=self.n_pca_components, random_state=self.random_state).fit(zs)
        feats = self._features(zs)

        clusters, init_err = self._hierarchical_init(zs, zt, feats, n_min)
        self.init_n_components_ = len(clusters)
        self.init_errors_ = init_err
        self.gmm_, self.em_converged_ = self._refine_em(feats, clusters)
        self.n_components_ = self.gmm_.n_components

        # Refit local maps on the final hard assignments (fall back to the most-responsible pairs).
        resp = self.gmm_.predict_proba(feats)
        labels = resp.argmax(axis=1)
        maps, sizes, errs = [], [], []
        for k in range(self.n_components_):
            idx = np.flatnonzero(labels == k)
            sizes.append(int(idx.size))
            if idx.size < n_min:
                idx = np.argsort(-resp[:, k], kind="stable")[:n_min]
            m = procrustes_step(zs[idx], zt[idx], self.eig_rtol)
            maps.append(m)
            errs.append(rms_error(m.apply(zs[idx]), zt[idx]))
        self.maps_: list[AffineMap] = maps
        self._stack_maps()
        self.component_sizes_ = sizes
        self.component_errors_ = errs
        self.n_min_ = n_min
        self.n_pairs_ = n
        self.n_features_in_, self.n_features_out_ = D_s, zt.shape[1]
        self.train_rmse_ = rms_error(self._blend(zs), zt)
        self.fit_time_s_ = time.perf_counter() - t0
        return self

    def _features(self, zs: np.ndarray) -> np.ndarray:
        if self.clustering == "motor":
            return zs[:, : self.source_dof_]
        if self.clustering == "pca":
            return self.pca_.transform(zs)
        return zs

    def _hierarchical_init(self, zs, zt, feats, n_min) -> tuple[list[np.ndarray], list[float]]:
        def err(idx):
            return rms_error(procrustes_step(zs[idx], zt[idx], self.eig_rtol).apply(zs[idx]), zt[idx])

        all_idx = np.arange(zs.shape[0])
        # Max-heap on error so that, under the max_components cap, the worst clusters split first.
        # The counter breaks ties deterministically.
        heap = [(-err(all_idx), 0, all_idx)]
        done: list[tuple[float, np.ndarray]] = []
        counter = 1
        while heap:
            neg_c, _, idx = heapq.heappop(heap)
            c = -neg_c
            room = len(heap) + len(done) + 2 <= self.max_components
            if c <= self.c_min or idx.size < 2 * n_min or not room:
                done.append((c, idx))
                continue
            km = KMeans(n_clusters=2, n_init=4, random_state=self.random_state).fit(feats[idx])
            halves = [idx[km.labels_ == j] for j in (0, 1)]
            if min(h.size for h in halves) < n_min:
                done.append((c, idx))  # split rejected: this cluster is final
                continue
            for h in halves:
                heapq.heappush(heap, (-err(h), counter, h))
                counter += 1
        done.sort(key=lambda ci: int(ci[1][0]))  # order components by their first pair: reproducible
        return [idx for _, idx in done], [c for c, _ in done]

    def _refine_em(self, feats, clusters) -> tuple[GaussianMixture, bool]:
        K, n, f = len(clusters), feats.shape[0], feats.shape[1]
        weights = np.array([c.size / n for c in clusters])
        means = np.stack([feats[c].mean(axis=0) for c in clusters])
        # Why the extra ridge: a cluster can be flat in the clustering space (e.g. one joint nearly
        # constant); precisions_init needs an invertible covariance.
        ridge = max(self.reg_covar, 1e-9 * float(np.var(feats, axis=0).max() or 1.0))
        precisions = np.stack([
            np.linalg.inv(np.atleast_2d(np.cov(feats[c].T, bias=True)) + ridge * np.eye(f)) for c in clusters
        ])
        if self.em_max_iter == 0:
            return self._init_only_mixture(weights, means, precisions), True
        gmm = GaussianMixture(
            n_components=K,
            covariance_type="full",
            weights_init=weights,
            means_init=means,
            precisions_init=precisions,
            max_iter=self.em_max_iter,
            tol=self.em_tol,
            reg_covar=self.reg_covar,
            random_state=self.random_state,
        )
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ConvergenceWarning)
            try:
                gmm.fit(feats)
            except ValueError as e:  # ill-defined covariance even with reg_covar
                raise TransferFitError(f"LPA: EM refinement of the {K}-component mixture failed: {e}") from None
        for w in caught:
            if not issubclass(w.category, ConvergenceWarning):
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        converged = bool(gmm.converged_)
        if not converged:
            msg = (f"LPA: EM did not converge in em_max_iter={self.em_max_iter} iterations "
                   f"({K} components, tol={self.em_tol})")
            if self.on_em_failure == "error":
                raise TransferFitError(msg)
            warnings.warn(msg + "; keeping the last EM state (local maps are refitted on it)",
                          TransferWarning, stacklevel=3)
        return gmm, converged

    def _init_only_mixture(self, weights, means, precisions) -> GaussianMixture:
        """The hierarchical-init mixture without EM (em_max_iter=0), as a fitted GaussianMixture.

        Why set the fitted attributes directly: GaussianMixture.fit always runs >= 1 EM step.
        precisions_cholesky_ follows sklearn's convention for "full": precision = P P^T.
        """
        gmm = GaussianMixture(n_components=len(weights), covariance_type="full", reg_covar=self.reg_covar,
                              random_state=self.random_state)
        gmm.weights_, gmm.means_, gmm.precisions_ = weights, means, precisions
        gmm.covariances_ = np.linalg.inv(precisions)
        gmm.precisions_cholesky_ = np.linalg.cholesky(precisions)
        gmm.converged_, gmm.n_iter_, gmm.lower_bound_ = True, 0, -np.inf
        gmm.n_features_in_ = means.shape[1]
        return gmm

    def _stack_maps(self) -> None:
        self._M = np.stack([m.matrix for m in self.maps_])  # (K, D_t, D_s)
        self._ws = np.stack([m.source_mean for m in self.maps_])
        self._wt = np.stack([m.target_mean for m in self.maps_])

    # -- predict -----------------------------------------------------------------------------
    def responsibilities(self, source_points) -> np.ndarray:
        """gamma (n, K) actually used for blending (top-n renormalised if n_pred_components)."""
        self._check_fitted()
        zs = _check_points(source_points, self.n_features_in_)
        return self._gamma(zs)

    def _gamma(self, zs: np.ndarray) -> np.ndarray:
        g = self.gmm_.predict_proba(self._features(zs))
        top = self.n_pred_components
        if top is not None and top < g.shape[1]:
            cut = np.argpartition(-g, top - 1, axis=1)[:, :top]
            mask = np.zeros_like(g, dtype=bool)
            np.put_along_axis(mask, cut, True, axis=1)
            g = np.where(mask, g, 0.0)
            # Rows of predict_proba sum to 1, so the kept top entry is >= 1/K: no division by zero.
            g = g / g.sum(axis=1, keepdims=True)
        return g

    def _blend(self, zs: np.ndarray) -> np.ndarray:
        g = self._gamma(zs)
        out = np.zeros((zs.shape[0], self._M.shape[1]))
        for k in range(self._M.shape[0]):  # loop over K keeps memory at O(n D) for big databases
            gk = g[:, k]
            active = gk > 0
            if np.any(active):
                zk = zs[active]
                out[active] += gk[active, None] * ((zk - self._ws[k]) @ self._M[k].T + self._wt[k])
        return out

    def transform(self, source_points) -> np.ndarray:
        self._check_fitted()
        return self._blend(_check_points(source_points, self.n_features_in_))
