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
from transfer_study import BABBLING, arms, seeds_arg, source_data  # bench/

from kin_common import origins
from kin_learner.babbling import GoalBabbler
from kin_learner.models import make_model
from kin_transfer.correspondence import build_pairs, source_commands
from kin_transfer.corruption import true_errors
from kin_transfer.mapping import make_mapper
from kin_transfer.procrustes import join_joint
from kin_transfer.support import support_mask

ROWS = ("lpa", "lpa, support-filtered", "displacement")


def one(args):
    seed, at, noise, mapping = args
    src, arm = arms("three_link")
    model = make_model("llm", arm.dof, arm.limits, degree=2)
    GoalBabbler.for_arm(model, arm, seed=seed, motor=0.5, **BABBLING).run(arm.fk, at)
    rng = np.random.default_rng(seed + 5)
    db = model.database
    own = db.origin == origins.OWN
    q_t, x_t = db.q[own][:at], db.x[own][:at] + rng.normal(0, noise, (at, 2))
    q_s = source_commands(q_t, src.dof, lower=src.lower, upper=src.upper)
    zs, zt = build_pairs(q_t, x_t, src.fk(q_s) + rng.normal(0, noise, (at, 2)), q_source=q_s)
    qs_src, xs_src = source_data(src, seed)
    xs_src = xs_src + rng.normal(0, noise, xs_src.shape)
    out = {}
    for method in ("lpa", "displacement"):
        t0 = time.perf_counter()
        mapper = make_mapper("lpa", clustering="joint") if method == "lpa" else make_mapper(method, **mapping)
        mapper.fit(zs, zt)
        qm, xm = mapper.transform_qx(qs_src, xs_src)
        fit = time.perf_counter() - t0
        err = true_errors(qm, xm, arm)
        out[method] = (err, fit)
        if method == "lpa":
            out["lpa, support-filtered"] = (err[support_mask(mapper, zs, join_joint(qs_src, xs_src), 0.05)[0]], fit)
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
    mapping = {}
    for part in filter(None, a.mapping_params.split(",")):
        key, sep, value = part.partition("=")
        if not sep:
            raise SystemExit(f"--mapping-params: got {part!r}; allowed: key=value")
        mapping[key] = int(value) if value.lstrip("-").isdigit() else float(value)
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
