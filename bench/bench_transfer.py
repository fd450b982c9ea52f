"""Transfer quality of PA and LPA on the thesis three-link pair and the Makondo two-link pair.

Reproduces the Makondo & Rosman 2019 measurement "share of transferred points within 0.01 m of
the target's truth" (92.75% for LPA, three-link pair). Stand-in for goal-babbling data: the
correspondence commands and the mapped source database are drawn UNIFORMLY in the joint limits
(not a babbling trajectory), 900 pairs (q, fk_s(q)) / (q, fk_t(q)) and 5000 mapped source points
per seed. The error of a mapped point is ||fk_t(clip(q_hat)) - x_hat||.

    .venv/bin/python bench/bench_transfer.py [--seeds 5] [--pairs 900] [--points 5000] [--json out.json]

Fit times are wall-clock after one warm-up fit (the very first sklearn KMeans call pays a
one-off threadpool start-up of about 1-3 s).
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np

from kin_sim.arm import load_arm
from kin_transfer.corruption import oracle_filter
from kin_transfer.lpa import LocalProcrustesAnalysis
from kin_transfer.procrustes import ProcrustesAnalysis, TransferWarning, join_joint
from kin_transfer.quality import transfer_report

ROOT = Path(__file__).resolve().parents[1]
PAIRS = {
    "three_link": ("three_link_source", "three_link_target"),
    "makondo_two_link": ("makondo_source", "makondo_target"),
}
METHODS = {
    "PA": lambda s: ProcrustesAnalysis(),
    "LPA c_min=0.003 (default: motor, EM)": lambda s: LocalProcrustesAnalysis(random_state=s),
    "LPA c_min=0.001": lambda s: LocalProcrustesAnalysis(c_min=0.001, random_state=s),
    "LPA c_min=0.005 N_min=15": lambda s: LocalProcrustesAnalysis(c_min=0.005, n_min=15, random_state=s),
    "LPA c_min=0.003 N_min=7": lambda s: LocalProcrustesAnalysis(n_min=7, random_state=s),
    "LPA motor, no EM (em_max_iter=0)": lambda s: LocalProcrustesAnalysis(em_max_iter=0, random_state=s),
    "LPA joint clustering": lambda s: LocalProcrustesAnalysis(clustering="joint", random_state=s),
    "LPA joint, top-3 blend": lambda s: LocalProcrustesAnalysis(clustering="joint", n_pred_components=3, random_state=s),
}


def run(pair: str, seeds: int, n_pairs: int, n_points: int) -> list[dict]:
    src = load_arm(ROOT / "configs/arms" / f"{PAIRS[pair][0]}.yaml")
    tgt = load_arm(ROOT / "configs/arms" / f"{PAIRS[pair][1]}.yaml")
    rows = []
    for name, make in METHODS.items():
        reps = []
        for seed in range(seeds):
            rng = np.random.default_rng(seed)
            q = src.sample_q(rng, n_pairs)  # shared motor space: both robots run the same q
            zs, zt = join_joint(q, src.fk(q)), join_joint(q, tgt.fk(q))
            q_db = src.sample_q(rng, n_points)  # the source database to transfer
            model = make(seed)
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", TransferWarning)
                t0 = time.perf_counter()
                model.fit(zs, zt)
                fit_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            q_hat, x_hat = model.transform_qx(q_db, src.fk(q_db))
            map_s = time.perf_counter() - t0
            rep = transfer_report(q_hat, x_hat, tgt, method=name, pairs=n_pairs, fit_time_s=fit_s,
                                  map_time_s=map_s, model=model,
                                  extra={"em_warnings": len(caught),
                                         "oracle_kept_0_005": oracle_filter(q_hat, x_hat, tgt).share_kept})
            reps.append(rep)
        share = np.array([r["share_within_0_01_m"] for r in reps])
        rows.append({
            "pair": pair, "method": name, "seeds": seeds,
            "share_within_0_01_m_mean": float(share.mean()), "share_within_0_01_m_sd": float(share.std()),
            "mean_error_m": float(np.mean([r["errors"]["mean"] for r in reps])),
            "median_error_m": float(np.mean([r["errors"]["median"] for r in reps])),
            "p90_error_m": float(np.mean([r["errors"]["p90"] for r in reps])),
            "max_error_m": float(np.max([r["errors"]["max"] for r in reps])),
            "oracle_kept_0_005": float(np.mean([r["oracle_kept_0_005"] for r in reps])),
            "n_components": float(np.mean([r["n_components"] for r in reps])),
            "fit_time_s": float(np.median([r["fit_time_s"] for r in reps])),
            "map_time_s": float(np.median([r["map_time_s"] for r in reps])),
            "em_not_converged": int(sum(r["em_warnings"] for r in reps)),
        })
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--pairs", type=int, default=900)
    ap.add_argument("--points", type=int, default=5000)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    # Warm-up: the first KMeans call starts sklearn's threadpool (seconds); keep it out of fit times.
    LocalProcrustesAnalysis(task_dim=1, source_dof=1).fit(np.random.default_rng(0).normal(size=(40, 2)),
                                                          np.random.default_rng(1).normal(size=(40, 2)))
    print(f"uniform random commands in the joint limits; {args.pairs} pairs, {args.points} mapped points, "
          f"{args.seeds} seeds (mean +- sd over seeds). Makondo & Rosman 2019: LPA 92.75% within 0.01 m (three-link).")
    hdr = f"{'pair':17} {'method':38} {'<0.01 m':>15} {'mean':>7} {'median':>7} {'p90':>7} {'max':>7} {'kept@5mm':>8} {'K':>5} {'fit s':>6} {'map s':>6}"
    print(hdr)
    print("-" * len(hdr))
    rows = []
    for pair in PAIRS:
        for r in run(pair, args.seeds, args.pairs, args.points):
            rows.append(r)
            share = f"{100 * r['share_within_0_01_m_mean']:6.2f}+-{100 * r['share_within_0_01_m_sd']:4.2f}%"
            print(f"{r['pair']:17} {r['method']:38} {share:>15} {r['mean_error_m']:7.4f} {r['median_error_m']:7.4f} "
                  f"{r['p90_error_m']:7.4f} {r['max_error_m']:7.4f} {100 * r['oracle_kept_0_005']:7.1f}% "
                  f"{r['n_components']:5.1f} {r['fit_time_s']:6.3f} {r['map_time_s']:6.3f}"
                  + (f"  (EM not converged x{r['em_not_converged']})" if r["em_not_converged"] else ""))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
