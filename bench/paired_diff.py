"""Paired differences for the study scripts, through the library's interval (kin_eval.paired,
the same t interval as summary.json), so every bench prints them one way.

    from paired_diff import paired_ci, print_paired   # bench/, the scripts' own folder
"""

from __future__ import annotations

import numpy as np

from kin_eval.paired import paired_point


def paired_ci(diffs) -> tuple[float, float, float]:
    """(mean, low, high) of per-seed differences, 95 % t interval; with no spread the interval
    is the mean itself (every seed the same difference), with one seed NaN (no interval)."""
    m, lo, hi, _ = paired_point(diffs)
    if np.isnan(lo) and np.asarray(diffs).size > 1:
        return m, m, m
    return m, lo, hi


def cells(d: np.ndarray) -> str:
    """'+m [lo, hi]' per column of d (seeds, checkpoints), space-separated."""
    return " ".join("{:+.3f} [{:+.3f}, {:+.3f}]".format(*paired_ci(col)) for col in np.asarray(d, float).T)


def print_paired(names: list[str], rates: np.ndarray, width: int) -> None:
    """One line per variant: mean rate per checkpoint, and for all but the first the paired
    difference to it over the seeds, mean [95 % t interval]; rates is (variants, seeds, checkpoints)."""
    for v, name in enumerate(names):
        line = f"{name:{width}s} " + " ".join(f"{r:.3f}" for r in rates[v].mean(axis=0))
        if v:
            line += "   diff " + cells(rates[v] - rates[0])
        print(line, flush=True)
