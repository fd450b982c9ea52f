"""Which mapped points lie inside the support of the correspondences (trust from the transfer
model itself; no ground truth).

LPA blends local Procrustes maps by the responsibilities of a Gaussian mixture fitted on the
correspondence pairs. Inside the mixture's support the maps interpolate what the pairs showed;
far outside it they extrapolate, and that is where most wrongly mapped points are (measured on
the three-link pair: the mixture's log-density ranks mapped points by their true error with a
ROC AUC of 0.83-0.92, docs/results.md). A mapped point is kept when its source point is at
least as typical of the mixture as the `quantile` least typical share of the pairs themselves:
log p(z) >= the quantile-th quantile of log p over the pairs. Pure numpy / scikit-learn.
"""

from __future__ import annotations

import numpy as np

from kin_common.errors import ConfigError

__all__ = ["support_mask"]


def support_mask(mapper, source_pairs, source_points, quantile: float) -> tuple[np.ndarray, float]:
    """(keep, threshold): keep[i] is True where source point i lies inside the fitted LPA
    mixture's support, judged against the pairs it was fitted on (module doc). quantile = 0
    keeps everything."""
    if isinstance(quantile, bool) or not isinstance(quantile, int | float) or not 0.0 <= quantile < 1.0:
        raise ConfigError("support_quantile", quantile, "a number in [0, 1)")
    pts = np.asarray(source_points, dtype=float)
    if quantile == 0.0 or pts.shape[0] == 0:
        return np.ones(pts.shape[0], dtype=bool), -np.inf
    gmm = getattr(mapper, "gmm_", None)
    if gmm is None:
        raise ConfigError("support_quantile", quantile, "0 for a mapping without a fitted mixture (any method but lpa)")
    ref = gmm.score_samples(mapper._features(np.asarray(source_pairs, dtype=float)))
    threshold = float(np.quantile(ref, quantile))
    return gmm.score_samples(mapper._features(pts)) >= threshold, threshold
