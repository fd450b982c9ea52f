"""How low does a condition's worst paired difference fall by chance alone?

Issue "Robust transfer" asks that the mean paired difference to scratch never falls below
-0.01 at any evaluation. With 10 seeds and 100 test goals each evaluation's mean difference has
a standard error of about 0.01, and there are dozens of evaluations, so the worst of them is
biased low. For each condition this prints its worst mean difference (from 1000 samples on)
with the t interval there, and a null: the same per-seed difference curves from `--from`
samples on, centred on their mean (a true difference of 0 with the same noise), with each
seed's sign flipped at random (a paired permutation, the curves' correlation over time kept):
the median of the worst mean, and how often it falls below -0.01.

    .venv/bin/python bench/dip_noise.py results/corrupt_transfer llm_trust_30 llm_trust_region_fallback
"""

from __future__ import annotations

import argparse
import csv
from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy import stats


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("conditions", nargs="+")
    ap.add_argument("--baseline", default="llm_scratch")
    ap.add_argument("--from", dest="start", type=int, default=2000, help="first evaluation of the null (samples)")
    ap.add_argument("--draws", type=int, default=4000)
    a = ap.parse_args(argv)
    rate: dict[tuple[str, int], dict[int, float]] = defaultdict(dict)
    with open(a.folder / "curves.csv") as f:
        for r in csv.DictReader(f):
            rate[(r["condition"], int(r["seed"]))][int(r["samples"])] = float(r["reaching_rate"])
    rng = np.random.default_rng(0)
    for c in a.conditions:
        seeds = sorted(s for (name, s) in rate if name == c and (a.baseline, s) in rate)
        if len(seeds) < 2:
            raise SystemExit(f"{c}: fewer than 2 runs paired with {a.baseline} in {a.folder}")
        ns = [n for n in sorted(rate[(c, seeds[0])]) if n >= 1000 and all(n in rate[(c, s)] for s in seeds)]
        D = np.array([[rate[(c, s)][n] - rate[(a.baseline, s)][n] for n in ns] for s in seeds])
        m, se = D.mean(0), D.std(0, ddof=1) / np.sqrt(len(seeds))
        w = int(np.argmin(m))
        lo, hi = stats.t.interval(0.95, len(seeds) - 1, loc=m[w], scale=se[w])
        late = np.array(ns) >= a.start
        null = D[:, late] - D[:, late].mean(0)
        worst = np.array([(null * rng.choice([-1.0, 1.0], size=(len(seeds), 1))).mean(0).min() for _ in range(a.draws)])
        print(f"{c:28s} worst {m[w]:+.3f} at {ns[w]} [{lo:+.3f}, {hi:+.3f}]; standard error from {a.start}: "
              f"median {np.median(se[late]):.4f}; null worst median {np.median(worst):+.3f}, "
              f"P(below -0.01) {np.mean(worst < -0.01):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
