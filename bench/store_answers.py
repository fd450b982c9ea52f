"""Answer a results folder's test grid again from the runs' final databases, in pure code.

Each run's SQLite store holds every sample its target learner collected or received, and the
store note 'retired' the transferred rows its checks had retired at the end. This rebuilds each
run's final database as the learner left it and answers the folder's grid:
- `design`: the condition's model, answer parameters and checks (its config.yaml), with the
  retirements as stored (TrustedModel.load, as a restarted learner does);
- `own`: every sample but the transferred ones, in a fresh model of the same kind and answer
  parameters;
- with --answer-params, both again with those model parameters on top (e.g. starts=3);
- for `trust.agree_where` other than everywhere, the share of the grid inside the zone where
  agreement decides (TrustedModel.agreement_zone).

What a store does not hold is made again, as on a restart: the judgements of `fallback: own`
from the database as it stands, and none of the misses `agree_where: missed` recorded, so those
designs can answer differently from the learner (the script says so for such conditions).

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
from study import check_model_params, key_values  # bench/, the script's own folder

from kin_common import origins
from kin_eval.grid import load_grid
from kin_eval.metrics import DEFAULT_THRESHOLD_M
from kin_learner.models import make_model
from kin_learner.store import SampleStore
from kin_learner.trust import TRUST_PARAMS, TrustedModel
from kin_sim.arm import arm_from_dict, load_arm


def _rate(answerer, arm, goals, threshold: float) -> float:
    q = answerer.inverse_batch(goals)
    return float(np.mean(np.linalg.norm(arm.fk(q) - goals, axis=1) < threshold))


def _arm(config: dict):
    """The target arm the folder ran with (config.yaml records it), else its file."""
    recorded = (config.get("arms") or {}).get("target")
    return arm_from_dict(recorded, "config.yaml arms.target") if recorded else load_arm(config["target_arm"])


def _trust(cond: dict) -> dict | None:
    trust = (cond.get("transfer") or {}).get("trust")
    return None if trust is None else {k: v for k, v in trust.items() if k in TRUST_PARAMS}


def answer_run(args) -> dict:
    path, tag, cond, config, goals, threshold, extra = args
    arm = _arm(config)
    with SampleStore(path, run=tag, robot="target") as store:
        rows = store.load()
        retired = json.loads(store.note("retired") or "[]")
    params, trust = cond.get("params") or {}, _trust(cond)
    answer = {**params, **(cond.get("answer_params") or {})}  # what the learner answered the evaluator with
    own = rows["origin"] != origins.TRANSFERRED  # as TrustedModel's own-only model
    out = {"own_samples": int(np.count_nonzero(rows["origin"] == origins.OWN)), "transferred": int((~own).sum())}
    for suffix, extra_p in (("", {}), ("+answer", extra)) if extra else (("", {}),):
        own_model = make_model(cond["model"], arm.dof, arm.limits, **answer, **extra_p)
        own_model.update_batch(rows["q"][own], rows["x"][own], rows["origin"][own])
        out["own" + suffix] = _rate(own_model, arm, goals, threshold)
        model = make_model(cond["model"], arm.dof, arm.limits, **params)
        if trust is not None:
            model = TrustedModel(model, **trust)
            model.load(rows["q"], rows["x"], rows["origin"], retired)
            answerer = model.answering(**answer, **extra_p) if answer != params or extra_p else model
            if suffix == "" and trust.get("agree_where", "everywhere") != "everywhere":
                out["zone"] = float(model.agreement_zone(goals).mean())
        else:
            model.update_batch(rows["q"], rows["x"], rows["origin"])
            answerer = (make_model(cond["model"], arm.dof, arm.limits, database=model.database, **answer, **extra_p)
                        if answer != params or extra_p else model)
        out["design" + suffix] = _rate(answerer, arm, goals, threshold)
    if trust is not None:
        t = np.flatnonzero(rows["origin"] == origins.TRANSFERRED)
        out["live_transferred"] = int(t.size) - len(set(retired) & set(t.tolist()))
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
    arm = _arm(config)
    for name in names:
        cond = config["conditions"].get(name)
        if cond is None:
            raise SystemExit(f"--conditions: {name!r} is not a condition of {folder} (it has: "
                             f"{', '.join(config['conditions'])})")
        stores = sorted((folder / "samples").glob(f"{name}_run[0-9]*.db"))
        if not stores:
            raise SystemExit(f"{folder}/samples: no stores of {name}")
        check_model_params(cond["model"], arm, {**(cond.get("params") or {}), **(cond.get("answer_params") or {}),
                                                **extra}, f"--answer-params for {name}")
        trust = _trust(cond) or {}
        if trust.get("fallback") == "own" or trust.get("agree_where") == "missed":
            print(f"note: {name}: its store does not hold the judgements of fallback: own or the misses of "
                  "agree_where: missed; they are made again as on a restart, so its answers can differ")
        jobs += [(str(p), p.stem, cond, config, goals, threshold, extra) for p in stores]
    with ProcessPoolExecutor(a.jobs) as ex:
        res = list(ex.map(answer_run, jobs))
    print(f"{folder}: the final databases answered again; reaching rate, mean [per run]")
    i = 0
    for name in names:
        n = sum(1 for j in jobs if j[1].rsplit("_run", 1)[0] == name)
        rows, i = res[i:i + n], i + n
        for key in [k for k in rows[0] if k in ("design", "own", "design+answer", "own+answer", "zone")]:
            v = np.array([r[key] for r in rows])
            print(f"  {name:36s} {key:14s} {v.mean():.4f} {np.round(v, 3).tolist()}")
        if "live_transferred" in rows[0]:
            print(f"  {name:36s} {'live transferred':14s} {np.mean([r['live_transferred'] for r in rows]):.0f} "
                  f"of {np.mean([r['transferred'] for r in rows]):.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
