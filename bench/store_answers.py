"""Answer a results folder's test grid again from the runs' final databases, in pure code.

Each run's SQLite store holds every sample its target learner collected or received, and the
store note 'retired' the transferred rows its checks had retired at the end. This rebuilds each
run's final database as the learner left it and answers the folder's grid:
- `design`: the condition's own model and checks (its config.yaml), retirements as stored;
- `own`: the robot's own samples alone, in a fresh model of the same kind and parameters;
- with --answer-params, both again with those model parameters (e.g. starts=3).

It tells where a deficit at the end of a run sits: in the transferred points (the design below
its own samples alone), or in the own samples the robot collected (both low). Nothing here
reaches a learner; the grid only scores answers.

    .venv/bin/python bench/store_answers.py results/corrupt_transfer_field \\
        --conditions llm_quad_scratch_motor,llm_quad_field_vote_agree_50 [--answer-params starts=3]

A resumed condition whose learner restarted is rebuilt as its final store stands, which is what
a restarted learner loads too (kin_learner.trust.TrustedModel.load).
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import yaml
from study import key_values  # bench/, the script's own folder

from kin_common import origins
from kin_eval.grid import load_grid
from kin_eval.metrics import DEFAULT_THRESHOLD_M
from kin_learner.models import make_model
from kin_learner.store import SampleStore
from kin_learner.trust import TRUST_PARAMS, TrustedModel
from kin_sim.arm import load_arm


def _rate(answerer, arm, goals, threshold: float) -> float:
    q = answerer.inverse_batch(goals)
    return float(np.mean(np.linalg.norm(arm.fk(q) - goals, axis=1) < threshold))


def answer_run(args) -> dict:
    path, tag, cond, arm_path, goals, threshold, extra = args
    arm = load_arm(arm_path)
    with SampleStore(path, run=tag, robot="target") as store:
        rows = store.load()
        retired = json.loads(store.note("retired") or "[]")
    params = cond.get("params") or {}
    trust = ((cond.get("transfer") or {}).get("trust"))
    own = rows["origin"] == origins.OWN
    out = {"own_samples": int(own.sum()), "transferred": int((~own).sum())}
    for suffix, p in (("", params), ("+answer", {**params, **extra})) if extra else (("", params),):
        own_model = make_model(cond["model"], arm.dof, arm.limits, **p)
        own_model.update_batch(rows["q"][own], rows["x"][own])
        out["own" + suffix] = _rate(own_model, arm, goals, threshold)
        model = make_model(cond["model"], arm.dof, arm.limits, **p)
        if trust:
            model = TrustedModel(model, **{k: v for k, v in trust.items() if k in TRUST_PARAMS})
            model.load(rows["q"], rows["x"], rows["origin"], retired)
        else:
            model.update_batch(rows["q"], rows["x"], rows["origin"])
        out["design" + suffix] = _rate(model, arm, goals, threshold)
    if trust:
        t = rows["origin"] == origins.TRANSFERRED
        out["live_transferred"] = int(t.sum()) - len(set(retired) & set(np.flatnonzero(t).tolist()))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", help="a results folder of kin run")
    ap.add_argument("--conditions", required=True, help="comma-separated condition names")
    ap.add_argument("--answer-params", default="", help="key=value,...: also answer with these model parameters")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args(argv)
    folder = Path(a.results)
    try:
        config = yaml.safe_load((folder / "config.yaml").read_text())
        _, goals = load_grid(folder / "grid.csv")
    except OSError as e:
        raise SystemExit(f"{folder}: not a results folder ({e.strerror}: {e.filename})") from None
    extra = key_values(a.answer_params, "--answer-params")
    threshold = config.get("threshold_m") or DEFAULT_THRESHOLD_M
    jobs, names = [], a.conditions.split(",")
    for name in names:
        cond = config["conditions"].get(name)
        if cond is None:
            raise SystemExit(f"--conditions: {name!r} is not a condition of {folder} (it has: "
                             f"{', '.join(config['conditions'])})")
        stores = sorted((folder / "samples").glob(f"{name}_run[0-9]*.db"))
        if not stores:
            raise SystemExit(f"{folder}/samples: no stores of {name}")
        jobs += [(str(p), p.stem, cond, config["target_arm"], goals, threshold, extra) for p in stores]
    with ProcessPoolExecutor(a.jobs) as ex:
        res = list(ex.map(answer_run, jobs))
    print(f"{folder}: the final databases answered again; reaching rate, mean [per run]")
    i = 0
    for name in names:
        n = sum(1 for j in jobs if j[1].rsplit("_run", 1)[0] == name)
        rows, i = res[i:i + n], i + n
        for key in [k for k in rows[0] if k in ("design", "own", "design+answer", "own+answer")]:
            v = np.array([r[key] for r in rows])
            print(f"  {name:36s} {key:14s} {v.mean():.4f} {np.round(v, 3).tolist()}")
        if "live_transferred" in rows[0]:
            print(f"  {name:36s} {'live transferred':14s} {np.mean([r['live_transferred'] for r in rows]):.0f} "
                  f"of {np.mean([r['transferred'] for r in rows]):.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
