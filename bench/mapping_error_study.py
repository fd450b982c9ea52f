"""How far off each mapping puts the source's samples on the target (pure code, no graph).

For tuning seeds and transfer times T: the target babbles T samples (llm, degree 2, half motor
babbling, as three_link_transfer_quad / _field), the source replays the commands, and each
mapping, fitted on those T pairs, maps the source's pre-trained database. The error of a mapped
point is |fk_target(q) - x| (kin_transfer.corruption.true_errors); the table gives the share
within 5 mm (the oracle filter's threshold) and 1 cm, the median and the 90th percentile, and
the time to fit and map. LPA's support filter (the default of checked LPA transfers) is shown on its own row.
With --noise S every measured position (the target's pairs, the source's replies and its
database) gets Gaussian noise of S metres per axis; the error stays against the noise-free truth.

    .venv/bin/python bench/mapping_error_study.py [--seeds 100-107] [--at 200,300,900] [--noise 0.001]
        [--mapping-params restarts=0] [--jobs 2]
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from study import checked_mapping, key_values  # bench/
from transfer_study import BABBLING, arms, lpa_transfer, seeds_arg, source_data

from kin_learner.babbling import GoalBabbler
from kin_learner.models import make_model
from kin_transfer.corruption import true_errors

ROWS = ("lpa", "lpa, support-filtered", "displacement")


def one(args):
    seed, at, noise, mapping = args
    src, arm = arms("three_link")
    model = make_model("llm", arm.dof, arm.limits, degree=2)
    GoalBabbler.for_arm(model, arm, seed=seed, motor=0.5, **BABBLING).run(arm.fk, at)
    out = {}
    for method in ("lpa", "displacement"):
        t0 = time.perf_counter()
        t = lpa_transfer(model.database, src, seed, at, method=method, noise=noise,
                         mapping_params=mapping if method == "displacement" else None)
        fit = time.perf_counter() - t0
        err = true_errors(t.qm, t.xm, arm)
        out[method] = (err, fit)
        if method == "lpa":
            out["lpa, support-filtered"] = (err[t.support(0.05)], fit)
    return seed, at, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="100-107")
    ap.add_argument("--at", default="200,300,900")
    ap.add_argument("--noise", type=float, default=0.0, help="measurement noise (m, per axis)")
    ap.add_argument("--mapping-params", default="", help="key=value,...: the displacement field's parameters (restarts=0)")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args(argv)
    seeds, ats = seeds_arg(a.seeds), [int(v) for v in a.at.split(",")]
    mapping = checked_mapping("displacement", key_values(a.mapping_params, "--mapping-params"))
    src, _ = arms("three_link")
    for s in seeds:  # pre-train (or load) each source once, before the pool
        source_data(src, s)
    with ProcessPoolExecutor(a.jobs) as ex:
        res = list(ex.map(one, [(s, t, a.noise, mapping) for t in ats for s in seeds]))
    print(f"three-link pair, seeds {a.seeds}, measurement noise {a.noise:g} m: mapped source samples' error on the target (means over seeds)")
    print(f"{'T':>5} {'mapping':24} {'points':>7} {'< 5 mm':>7} {'< 1 cm':>7} {'median mm':>10} {'p90 mm':>8} {'fit+map s':>9}")
    for t in ats:
        for row in ROWS:
            per = [out[row] for _, at, out in res if at == t]
            e = [p[0] for p in per]
            print(f"{t:5d} {row:24} {np.mean([len(x) for x in e]):7.0f} {np.mean([np.mean(x < 0.005) for x in e]):7.3f} "
                  f"{np.mean([np.mean(x < 0.01) for x in e]):7.3f} {np.mean([np.median(x) for x in e]) * 1e3:10.3f} "
                  f"{np.mean([np.quantile(x, 0.9) for x in e]) * 1e3:8.3f} {np.mean([p[1] for p in per]):9.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
