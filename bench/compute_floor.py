"""The compute floor of a sweep: how fast an experiment config could run if the node graph
cost nothing.

For every condition of the config, one run's learning is done in pure code, in this process:
goal babbling of the target arm with the condition's model and babbling (`GoalBabbler` +
`make_model`), and the evaluator's answers (`inverse_batch` on the config's test grid) at every
`eval_every` samples. Its CPU time (time.process_time) times the config's runs, summed over the
conditions and divided by the cores, is a lower bound on the sweep's wall time: no messages,
stores, node start-up, source pre-training or transfer (a transfer condition is measured as
its model from scratch; its extra data, its checks and the LPA fit only add). Conditions with
the same model, parameters and babbling are measured once.

    .venv/bin/python bench/compute_floor.py configs/experiments/three_link_transfer.yaml --target 360
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from kin_bringup.experiment import load_experiment
from kin_eval.grid import test_grid
from kin_learner.babbling import GoalBabbler
from kin_learner.models import make_model

ROOT = Path(__file__).resolve().parents[1]
# experiment babbling keys -> GoalBabbler arguments (the learner node's mapping)
RENAME = {"T": "n_subtargets"}


def one_run(exp, cond, goals, seed: int) -> tuple[float, float]:
    """CPU seconds of babbling and of evaluating, for one run of `cond`."""
    arm = exp.target_arm
    model = make_model(cond.model, arm.dof, arm.limits, **cond.params)
    answers = model
    if cond.answer_params:
        answers = make_model(cond.model, arm.dof, arm.limits, database=model.database,
                             **{**cond.params, **cond.answer_params})
    babbling = {RENAME.get(k, k): v for k, v in {**exp.babbling, **(cond.babbling or {})}.items()}
    babbler = GoalBabbler.for_arm(model, arm, seed=seed, **babbling)
    t_babble = t_eval = 0.0
    done = 0
    while done < exp.samples:
        n = min(exp.eval_every, exp.samples - done)
        t0 = time.process_time()
        babbler.run(arm.fk, n)
        t1 = time.process_time()
        answers.inverse_batch(goals)
        t_babble, t_eval = t_babble + t1 - t0, t_eval + time.process_time() - t1
        done += n
    return t_babble, t_eval


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("--cores", type=int, default=len(os.sched_getaffinity(0)), help="default: the cores this process may use")
    ap.add_argument("--target", type=float, help="the sweep's wall-time target (s), printed beside the floor")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    exp = load_experiment(args.config)
    goals = test_grid(exp.target_arm, exp.grid["count"])
    measured: dict[str, tuple[float, float]] = {}
    total = 0.0
    print(f"{exp.name}: {len(exp.conditions)} conditions x {exp.runs} runs, {exp.samples} samples, "
          f"an evaluation of {len(goals)} goals every {exp.eval_every}")
    for name, cond in exp.conditions.items():
        key = json.dumps([cond.model, cond.params, cond.answer_params, cond.babbling], sort_keys=True, default=str)
        if key not in measured:
            measured[key] = one_run(exp, cond, goals, args.seed)
        babble, evaluate = measured[key]
        total += exp.runs * (babble + evaluate)
        note = " (as from scratch: a lower bound)" if cond.uses_transfer else ""
        print(f"  {name:28s} babbling {babble:6.2f} s + evaluations {evaluate:5.2f} s per run{note}")
    floor = total / args.cores
    line = f"compute floor: {total:.0f} s of CPU, {floor:.0f} s wall on {args.cores} cores"
    if args.target:
        line += f"; target {args.target:.0f} s ({floor / args.target:.2f}x the target)"
    print(line)


if __name__ == "__main__":
    main()
