"""Transfer-quality report (`transfer.json`): how close mapped points are to the target's truth.

For every mapped source point (q_hat, x_hat) the error is ||fk_target(clip(q_hat)) - x_hat||: the
mapped position against where the target really ends up when it executes the mapped command
(Makondo & Rosman 2019 report the share of these within 0.01 m: 92.75% for LPA, three-link pair).
"""

from __future__ import annotations

import math

import numpy as np

from kin_sim.arm import Arm
from kin_transfer.corruption import _points, true_errors

REPORT_VERSION = 1


def _f(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None  # json has no NaN/inf


def error_summary(errors) -> dict:
    """{mean, median, p90, max, rmse} in metres (None entries for no points)."""
    e = np.asarray(errors, dtype=float).reshape(-1)
    if e.size == 0:
        return {"mean": None, "median": None, "p90": None, "max": None, "rmse": None}
    return {
        "mean": _f(e.mean()),
        "median": _f(np.median(e)),
        "p90": _f(np.percentile(e, 90)),
        "max": _f(e.max()),
        "rmse": _f(math.sqrt(float(np.mean(e**2)))),
    }


def transfer_report(q_mapped, x_mapped, target_arm: Arm, *, method: str, pairs: int,
                    fit_time_s: float, map_time_s: float | None = None,
                    model=None, extra: dict | None = None) -> dict:
    """A json-ready dict describing one transfer.

    Keys: version, method, pairs, mapped_points, target_arm, share_within_0_01_m,
    share_within_0_005_m (the oracle-filter threshold), errors {mean, median, p90, max, rmse} (m),
    out_of_limits_share (mapped commands outside the target's joint limits, which were clipped
    before the error was measured), fit_time_s, map_time_s; with `model` (a fitted mapping)
    also n_components and train_rmse; `extra` is merged last (caller's own fields).
    """
    q, x = _points(q_mapped, x_mapped)
    err = true_errors(q, x, target_arm, clip=True)
    n = int(err.size)
    outside = np.any((q < target_arm.lower) | (q > target_arm.upper), axis=1) if n else np.zeros(0, bool)
    rep = {
        "version": REPORT_VERSION,
        "method": str(method),
        "pairs": int(pairs),
        "mapped_points": n,
        "target_arm": target_arm.name,
        "share_within_0_01_m": _f(np.mean(err < 0.01)) if n else None,
        "share_within_0_005_m": _f(np.mean(err < 0.005)) if n else None,
        "errors": error_summary(err),
        "out_of_limits_share": _f(np.mean(outside)) if n else None,
        "fit_time_s": _f(fit_time_s),
        "map_time_s": None if map_time_s is None else _f(map_time_s),
    }
    if model is not None:
        rep["n_components"] = int(getattr(model, "n_components_", 1))
        tr = getattr(model, "train_rmse_", None)
        rep["train_rmse"] = None if tr is None else _f(tr)
    if extra:
        rep.update(extra)
    return rep
