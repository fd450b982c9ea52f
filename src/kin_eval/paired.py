"""Paired differences between a condition and its baseline condition, seed by seed.

Run k of every condition has the same seed (the orchestrator's paired design): with the same
seed two conditions babble the same first T_guided samples and differ only in what they
compare. So a difference is taken within a seed, d_s = value(condition, s) - value(baseline, s),
and the statistics are those of the d_s: at every sample count both conditions have, the mean
paired difference, a 95 % t interval (scipy.stats.t, n - 1 degrees of freedom), the number of
pairs n and the two-sided paired t-test p-value (scipy.stats.ttest_rel).

Where the interval is undefined the bounds and p are NaN (null in JSON), never an error: with
no pair the mean is NaN too; with one pair (n = 1) and when every pair has the same difference
(zero variance, e.g. before the transfer, where both conditions learn the same samples) the
mean is the difference itself.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

CONFIDENCE = 0.95
TEST = "t interval (scipy.stats.t), p of a two-sided paired t-test (scipy.stats.ttest_rel)"

# per-run values of one metric: {seed: {samples: value}}
PerSeed = Mapping[int, Mapping[int, float]]


@dataclass(frozen=True)
class PairedSeries:
    """The paired difference (condition minus baseline) of one metric at each sample count."""

    samples: list[int]
    mean_diff: list[float]
    ci_low: list[float]
    ci_high: list[float]
    n: list[int]
    p: list[float]

    def to_dict(self) -> dict[str, list]:
        """JSON-ready (NaN as None); samples are kept by the caller once per condition."""
        def clean(v: Sequence[float]) -> list[float | None]:
            return [float(x) if math.isfinite(x) else None for x in v]

        return {"mean_diff": clean(self.mean_diff), "ci_low": clean(self.ci_low), "ci_high": clean(self.ci_high),
                "n": [int(k) for k in self.n], "p": clean(self.p)}


def paired_point(diffs: Sequence[float], confidence: float = CONFIDENCE) -> tuple[float, float, float, float]:
    """(mean, ci_low, ci_high, p) of paired differences; NaN where undefined (see module doc)."""
    d = np.asarray(diffs, dtype=float).reshape(-1)
    n = d.size
    if n == 0:
        return math.nan, math.nan, math.nan, math.nan
    mean = float(d.mean())
    if n == 1:
        return mean, math.nan, math.nan, math.nan
    sem = float(d.std(ddof=1)) / math.sqrt(n)
    # Equal differences can leave a rounding residue in std (1e-17): zero variance, not a
    # tiny interval with p ~ 0.
    if sem <= 1e-12 * max(1.0, abs(mean)):
        return mean, math.nan, math.nan, math.nan
    lo, hi = stats.t.interval(confidence, df=n - 1, loc=mean, scale=sem)
    p = float(stats.ttest_rel(d, np.zeros(n)).pvalue)
    return mean, float(lo), float(hi), p


def paired_series(condition: PerSeed, baseline: PerSeed, confidence: float = CONFIDENCE) -> PairedSeries:
    """The paired difference condition - baseline at every sample count that both conditions
    have; at each point only the seeds with a finite value in both are paired."""
    def counts(runs: PerSeed) -> set[int]:
        return {int(s) for per in runs.values() for s in per}

    samples = sorted(counts(condition) & counts(baseline))
    seeds = sorted(set(condition) & set(baseline))
    out = PairedSeries(samples, [], [], [], [], [])
    for s in samples:
        diffs = []
        for seed in seeds:
            a, b = condition[seed].get(s), baseline[seed].get(s)
            if a is not None and b is not None and math.isfinite(a) and math.isfinite(b):
                diffs.append(float(a) - float(b))
        mean, lo, hi, p = paired_point(diffs, confidence)
        out.mean_diff.append(mean)
        out.ci_low.append(lo)
        out.ci_high.append(hi)
        out.n.append(len(diffs))
        out.p.append(p)
    return out


def per_seed(samples: Sequence[int], per_run: Sequence[Sequence[float | None]], seeds: Sequence[int], where: str = "") -> dict[int, dict[int, float]]:
    """{seed: {samples: value}} from a condition's summary lists (per_run rows in seed order);
    None (a run without that evaluation) becomes NaN, which paired_series leaves unpaired."""
    if len(per_run) != len(seeds):
        raise ValueError(f"{where}per_run: got {len(per_run)} rows; allowed: one per seed ({len(seeds)})")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"{where}seeds: got {list(seeds)}; allowed: each seed once (runs are paired by seed)")
    out: dict[int, dict[int, float]] = {}
    for seed, row in zip(seeds, per_run, strict=True):
        if len(row) != len(samples):
            raise ValueError(f"{where}per_run: got a row of {len(row)}; allowed: one value per sample count ({len(samples)})")
        out[int(seed)] = {int(s): math.nan if v is None else float(v) for s, v in zip(samples, row, strict=True)}
    return out


def paired_section(condition: Mapping, baseline: Mapping, baseline_name: str, metrics: Sequence[str],
                   confidence: float = CONFIDENCE) -> dict:
    """The "paired" entry of a condition in summary.json from two condition summaries (each
    with samples, seeds and <metric>.per_run): baseline name, the sample counts both have, the
    seeds both have, and per metric mean_diff, ci_low, ci_high, n, p (lists over samples).
    Metrics that either condition lacks are left out."""
    section: dict = {"baseline": str(baseline_name), "confidence": confidence, "test": TEST}
    samples = sorted(set(map(int, condition["samples"])) & set(map(int, baseline["samples"])))
    section["samples"] = samples
    section["seeds"] = sorted(set(map(int, condition["seeds"])) & set(map(int, baseline["seeds"])))
    for m in metrics:
        if m not in condition or m not in baseline or "per_run" not in condition[m] or "per_run" not in baseline[m]:
            continue
        a = per_seed(condition["samples"], condition[m]["per_run"], condition["seeds"], f"{m}: ")
        b = per_seed(baseline["samples"], baseline[m]["per_run"], baseline["seeds"], f"baseline {m}: ")
        section[m] = paired_series(a, b, confidence).to_dict()
    return section


__all__ = ["CONFIDENCE", "PairedSeries", "paired_point", "paired_section", "paired_series", "per_seed"]
