"""Reaching errors on the test grid (thesis 4.1): error = |reached - goal|; a goal is reached
if its error is strictly below the threshold (0.01 m by default).

A reached position that is not finite (NaN: the learner gave no answer, the simulator timed
out) is a failure: the goal counts as not reached, and the error is left out of the mean,
median and max (an arbitrary stand-in value would bias them) and counted in `invalid`, so a
low mean error with many invalid goals stays visible.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

DEFAULT_THRESHOLD_M = 0.01


def reaching_errors(goals: np.ndarray, reached: np.ndarray) -> np.ndarray:
    """(n,) distance from each goal to the reached position, m; NaN where reached is not finite."""
    goals = np.atleast_2d(np.asarray(goals, dtype=float))
    reached = np.atleast_2d(np.asarray(reached, dtype=float))
    if goals.shape != reached.shape:
        raise ValueError(f"reached: got shape {reached.shape}; allowed: the goals' shape {goals.shape}")
    err = np.linalg.norm(reached - goals, axis=1)
    err[~np.all(np.isfinite(reached), axis=1)] = np.nan
    return err


@dataclass(frozen=True)
class Evaluation:
    """One evaluation of an inverse model on the test grid."""

    samples: int  # database size (own samples) when evaluated
    reaching_rate: float  # share of goals with error < threshold_m, in [0, 1]
    mean_error_m: float  # over goals with a valid reached position; NaN if there is none
    threshold_m: float
    model: str
    median_error_m: float = math.nan
    max_error_m: float = math.nan
    goals: int = 0
    invalid: int = 0  # goals without a finite reached position (counted as not reached)
    coverage: float = math.nan  # share of the reachable workspace the own samples visited (kin_eval.coverage)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict; NaN becomes None (JSON has no NaN)."""
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Evaluation:
        """Inverse of to_dict. Also accepts string values (DiagnosticStatus key/values), and
        None or 'nan' for NaN; unknown keys are ignored, the first five are required."""
        kwargs: dict[str, Any] = {}
        for f in fields(cls):
            if f.name not in data:
                if f.name in _REQUIRED:
                    raise ValueError(f"{f.name}: missing; allowed: an Evaluation dict with keys {', '.join(_REQUIRED)}")
                continue
            v = data[f.name]
            if f.type == "int":
                kwargs[f.name] = int(v)
            elif f.type == "float":
                kwargs[f.name] = math.nan if v is None or v == "None" else float(v)  # "None": str(None) in a status
            else:
                kwargs[f.name] = str(v)
        return cls(**kwargs)


_REQUIRED = ("samples", "reaching_rate", "mean_error_m", "threshold_m", "model")


def evaluate(goals: np.ndarray, reached: np.ndarray, samples: int, model: str, threshold_m: float = DEFAULT_THRESHOLD_M) -> Evaluation:
    """Evaluation of reached positions against goals (see the module docstring for NaN)."""
    if not (threshold_m > 0 and math.isfinite(threshold_m)):
        raise ValueError(f"threshold_m: got {threshold_m!r}; allowed: a positive distance in m")
    err = reaching_errors(goals, reached)
    return evaluation_from_errors(err, samples, model, threshold_m)


def evaluation_from_errors(errors: np.ndarray, samples: int, model: str, threshold_m: float = DEFAULT_THRESHOLD_M) -> Evaluation:
    """Evaluation from per-goal errors (NaN = no valid reached position)."""
    err = np.asarray(errors, dtype=float).reshape(-1)
    valid = err[np.isfinite(err)]
    n = err.size
    return Evaluation(
        samples=int(samples),
        reaching_rate=float(np.count_nonzero(valid < threshold_m) / n) if n else math.nan,
        mean_error_m=float(valid.mean()) if valid.size else math.nan,
        threshold_m=float(threshold_m),
        model=str(model),
        median_error_m=float(np.median(valid)) if valid.size else math.nan,
        max_error_m=float(valid.max()) if valid.size else math.nan,
        goals=int(n),
        invalid=int(n - valid.size),
    )
