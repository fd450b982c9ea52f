"""Where a checked transfer's deficit comes from, in pure code.

The pipeline is bench/transfer_study.py's: same seeds, source, correspondences, LPA, support
filter and checks.

At the end of each run the target's model is evaluated on the test grid three ways: as it is;
with the live transferred points whose true error is >= 5 mm retired (an oracle, simulation
only); and with every transferred point retired (the robot's own data alone, collected with
the transfer). Beside them: scratch `llm` on the same seed, and where the live wrong points are
(how many come from the corruption, their distance to the nearest own sample and to the
nearest retired transferred point, in joint space).

    .venv/bin/python bench/transfer_diagnosis.py --seeds 100-107 --samples 3000 \\
        --corrupt 0.3,region_offset,0.03 [--trust radius=0.2,tolerance_m=0.01]
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parent))
import transfer_study as ts  # noqa: E402

from kin_common import origins  # noqa: E402
from kin_common.errors import ConfigError  # noqa: E402
from kin_eval.grid import test_grid  # noqa: E402
from kin_learner.babbling import GoalBabbler  # noqa: E402
from kin_learner.models import make_model  # noqa: E402
from kin_learner.trust import TrustedModel, validate_params  # noqa: E402
from kin_transfer.corruption import true_errors  # noqa: E402

AT = 900  # T_guided, as in the experiment configs
BAD_M = 0.005  # Makondo & Rosman's oracle threshold


def rate(model, arm, grid) -> float:
    q = model.inverse_batch(grid)
    return float(np.mean(np.linalg.norm(arm.fk(q) - grid, axis=1) < 0.01))


def one(args) -> dict:
    seed, samples, trust, corruption = args
    src, arm = ts.arms("three_link")
    grid = test_grid(arm, 100)
    model = TrustedModel(make_model("llm", arm.dof, arm.limits), **trust)
    babbler = GoalBabbler.for_arm(model, arm, seed=seed, **ts.BABBLING)
    babbler.run(arm.fk, AT)
    db = model.database
    t = ts.lpa_transfer(db, src, seed, AT, corruption)
    keep = t.support(0.05)
    qm, xm = t.qm, t.xm
    rows = model.insert_transferred(qm[keep], xm[keep])
    err, corrupted = true_errors(qm[keep], xm[keep], arm), t.corrupted[keep]
    babbler.run(arm.fk, samples - AT)

    out = {"checked": rate(model, arm, grid)}
    live = ~db.retired[rows]
    bad, good = live & (err >= BAD_M), live & (err < BAD_M)
    own = np.flatnonzero(db.origin != origins.TRANSFERRED)
    own_tree = cKDTree(db.q[own])
    out["live wrong points"] = int(bad.sum())
    out["  of them corrupted"] = int((bad & corrupted).sum())
    out["  median error (mm)"] = float(np.median(err[bad]) * 1000) if bad.any() else float("nan")
    out["  median rad to own"] = float(np.median(own_tree.query(db.q[rows[bad]])[0])) if bad.any() else float("nan")
    retired = rows[~live]
    out["  median rad to retired"] = (float(np.median(cKDTree(db.q[retired]).query(db.q[rows[bad]])[0]))
                                      if bad.any() and retired.size else float("nan"))
    out["live good points"] = int(good.sum())
    out["  median rad to own (good)"] = float(np.median(own_tree.query(db.q[rows[good]])[0])) if good.any() else float("nan")
    db.retire(rows[err >= BAD_M])
    out["checked, wrong retired (oracle)"] = rate(model, arm, grid)
    db.retire(rows)
    out["own data only"] = rate(model, arm, grid)
    scratch = make_model("llm", arm.dof, arm.limits)
    GoalBabbler.for_arm(scratch, arm, seed=seed, **ts.BABBLING).run(arm.fk, samples)
    out["scratch"] = rate(scratch, arm, grid)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="100-107")
    ap.add_argument("--samples", type=int, default=3000)
    ap.add_argument("--corrupt", default="", help="fraction[,kind[,size]] e.g. 0.3,region_offset,0.03")
    ap.add_argument("--trust", default="", help="kin_learner.trust parameters, key=value,key=value")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args(argv)
    corruption = None
    if a.corrupt:
        p = a.corrupt.split(",")
        corruption = (float(p[0]), p[1] if len(p) > 1 else "gaussian_x", float(p[2]) if len(p) > 2 else 0.05)
    trust = {}
    for kv in filter(None, a.trust.split(",")):
        k, _, v = kv.partition("=")
        trust[k] = yaml.safe_load(v)  # numbers as numbers, on/off/own as in a config
    try:
        validate_params(trust)  # here, not in the pool's workers after the sources are trained
    except ConfigError as e:
        raise SystemExit(f"--trust: {e}") from None
    seeds = ts.seeds_arg(a.seeds)
    src, _ = ts.arms("three_link")
    for s in seeds:  # pre-train the sources once, before the pool
        ts.source_data(src, s)
    with ProcessPoolExecutor(a.jobs) as ex:
        res = list(ex.map(one, [(s, a.samples, trust, corruption) for s in seeds]))
    print(f"seeds {a.seeds}, {a.samples} samples, corruption {a.corrupt or 'none'}, trust {trust or 'defaults'}: "
          "mean over seeds [per seed]")
    for key in res[0]:
        v = np.array([r[key] for r in res], dtype=float)
        print(f"{key:34s} {np.nanmean(v):8.3f}  {np.round(v, 3).tolist()}")
    for key in ("checked", "checked, wrong retired (oracle)", "own data only"):
        d = np.array([r[key] - r["scratch"] for r in res])
        print(f"{key + ' - scratch':34s} {d.mean():+8.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
