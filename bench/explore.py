"""Exploration benchmark: goal babbling with `llm` from scratch on the analytic arm, reaching rate
on the evaluator's reachable test grid (kin_eval.grid.test_grid, 100 goals) and coverage of the
reachable workspace (kin_eval.coverage: 5 mm cells within 2 cm of a sample) at checkpoints.

Every condition babbles with the same seeds; the first condition is the baseline and the others
get paired differences against it (same seed, same arm; mean and a t 95% CI over seeds). The
grid is only queried between babbling steps (inverse_batch, pure), never fed to the babbler.

A condition is `name=key:value,key:value`; keys are GoalBabbler arguments (goals, sigma,
sigma_delta_ratio, n_subtargets, p_home, regions, window, uniform_share, motor, motor_path) or
`llm.<param>` for the model. Every condition starts from the configs' babbling (sigma 0.2, walk 1.0, T 10).

    nice -n 10 .venv/bin/python bench/explore.py --arm two_link --seeds 100-104 \\
        --checkpoints 250,500,1000,2000 --cond uniform=goals:uniform --cond interest=goals:interest
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from study import THRESHOLD_M, paired_ci, reach, seed_range  # bench/, the script's own folder

from kin_eval.coverage import coverage, coverage_cells
from kin_eval.grid import test_grid
from kin_learner.babbling import GoalBabbler
from kin_learner.models import make_model
from kin_sim import load_arm

ROOT = Path(__file__).resolve().parents[1]
BASE = {"sigma": 0.2, "sigma_delta_ratio": 1.0, "n_subtargets": 10}


def parse_value(text: str):
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def parse_condition(text: str) -> tuple[str, dict, dict]:
    name, _, body = text.partition("=")
    babbling, model = dict(BASE), {}
    for item in filter(None, body.split(",")):
        key, sep, value = item.partition(":")
        if not sep:
            raise SystemExit(f"--cond {text!r}: items are key:value")
        if key.startswith("llm."):
            model[key[4:]] = parse_value(value)
        else:
            babbling[key] = parse_value(value)
    return name, babbling, model


def one_run(arm, goals, cells, checkpoints, babbling: dict, model_params: dict, seed: int):
    """(reaching rate, mean error, coverage) at every checkpoint, and the babbling CPU time (s)."""
    model = make_model("llm", arm.dof, arm.limits, **model_params)
    babbler = GoalBabbler.for_arm(model, arm, seed=seed, **babbling)
    rates, errors, covered, cpu, done = [], [], [], 0.0, 0
    for n in checkpoints:
        t0 = time.process_time()
        babbler.run(arm.fk, n - done)
        cpu += time.process_time() - t0
        done = n
        rate, error = reach(model, arm, goals)
        rates.append(rate)
        errors.append(error)
        covered.append(coverage(cells, model.database.x))
    return np.array(rates), np.array(errors), np.array(covered), cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arm", default="two_link", help="arm name under configs/arms")
    ap.add_argument("--seeds", default="100-104", help="first-last, inclusive")
    ap.add_argument("--checkpoints", default="250,500,1000,2000")
    ap.add_argument("--cond", action="append", required=True, help="name=key:value,... (first: baseline)")
    args = ap.parse_args()
    arm = load_arm(ROOT / f"configs/arms/{args.arm}.yaml")
    goals = test_grid(arm, 100)
    cells = coverage_cells(arm)
    checkpoints = [int(c) for c in args.checkpoints.split(",")]
    seeds = seed_range(args.seeds)
    conds = [parse_condition(c) for c in args.cond]
    print(f"{arm.name}: llm, {len(goals)} grid goals, seeds {args.seeds}, threshold {THRESHOLD_M} m")
    results = {}
    for name, babbling, model_params in conds:
        runs = [one_run(arm, goals, cells, checkpoints, babbling, model_params, s) for s in seeds]
        rate = np.array([r[0] for r in runs])
        err = np.array([r[1] for r in runs])
        cov = np.array([r[2] for r in runs])
        cpu = np.array([r[3] for r in runs])
        results[name] = rate
        text = "  ".join(f"{n}: {m:.3f}+-{sd:.3f}" for n, m, sd in zip(checkpoints, rate.mean(0), rate.std(0, ddof=1), strict=True))
        print(f"{name:<14} rate {text}   err@{checkpoints[-1]} {1000 * err[:, -1].mean():.1f} mm"
              f"   cpu {cpu.mean():.2f} s", flush=True)
        cells_text = "  ".join(f"{n}: {m:.3f}" for n, m in zip(checkpoints, cov.mean(0), strict=True))
        print(f"{'':<14} coverage {cells_text}", flush=True)
        err_text = "  ".join(f"{n}: {1000 * m:.1f}" for n, m in zip(checkpoints, err.mean(0), strict=True))
        print(f"{'':<14} mean error (mm) {err_text}", flush=True)
        if name != conds[0][0]:
            diff = rate - results[conds[0][0]]
            text = "  ".join("{}: {:+.3f} [{:+.3f}, {:+.3f}]".format(n, *paired_ci(diff[:, i]))
                              for i, n in enumerate(checkpoints))
            print(f"{'  - ' + conds[0][0]:<14} diff {text}", flush=True)


if __name__ == "__main__":
    main()
