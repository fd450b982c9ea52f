"""The figures issue "Robust transfer" sets targets on, from a results folder's summary.json.

For every condition with a paired baseline (summary.json "paired"): the mean paired reaching-
rate difference 100 samples after the transfer, its minimum over every evaluation (and where),
the final difference with its 95 % interval, and the samples the condition needs to reach the
baseline's final mean reaching rate.

    .venv/bin/python bench/transfer_targets.py results/three_link_transfer [--at 900]
"""

from __future__ import annotations

import argparse
import sys

from kin_eval.results import load_summary


def targets(summary: dict, name: str, at: int) -> dict | None:
    c = summary["conditions"][name]
    p = c.get("paired")
    if not p:
        return None
    base = summary["conditions"][p["baseline"]]
    rr = p["reaching_rate"]
    samples = p.get("samples") or c["samples"]
    diffs = list(zip(samples, rr["mean_diff"], rr["ci_low"], rr["ci_high"], strict=True))
    after = [d for d in diffs if d[0] > at]
    at100 = next((d for d in diffs if d[0] == at + 100), None)
    worst = min(after, key=lambda d: d[1]) if after else None
    final = diffs[-1]
    goal = base["reaching_rate"]["mean"][-1]
    reach = next((n for n, m in zip(c["samples"], c["reaching_rate"]["mean"], strict=True) if m >= goal), None)
    return {"baseline": p["baseline"], "at+100": at100[1] if at100 else None, "worst": worst,
            "final": final, "baseline_final": goal, "samples_to_baseline_final": reach,
            "final_rate": c["reaching_rate"]["mean"][-1]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results")
    ap.add_argument("--at", type=int, default=900, help="T_guided: the transfer's sample count")
    a = ap.parse_args(argv)
    s = load_summary(a.results)
    print(f"{'condition':22} {'baseline':14} {'final':>6} {'d@T+100':>8} {'worst d (at)':>16} "
          f"{'final d [95% CI]':>24} {'to base final':>13}")
    for name in s["conditions"]:
        t = targets(s, name, a.at)
        if t is None:
            continue
        w = t["worst"]
        f = t["final"]
        ci = "" if f[2] is None else f"[{f[2]:+.3f}, {f[3]:+.3f}]"
        print(f"{name:22} {t['baseline']:14} {t['final_rate']:6.3f} "
              f"{'' if t['at+100'] is None else format(t['at+100'], '+.3f'):>8} "
              f"{'' if w is None else f'{w[1]:+.3f} ({w[0]})':>16} {f[1]:+.3f} {ci:>16} "
              f"{t['samples_to_baseline_final'] or 'never':>13}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
