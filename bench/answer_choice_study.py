"""Pure-code study: which of llm's candidate answers to give, when several starts are solved.

llm solves from the postures of the `starts` nearest task-space samples and, by default,
stops at the first whose predicted miss is below start_tolerance (models.LocalLinearModel).
Here every start is solved, and the answer is chosen by
- plain:S      the smallest predicted miss of all S starts;
- score:S:W    predicted miss + W x (distance in joint space from the answer to its nearest
               own sample), W in m/rad: an answer far from the data is trusted less;
- filter:S:T   among the answers predicted within T metres, the one nearest the data (else
               the smallest predicted miss).
`library:S` is the library's own rule with S starts. None of these is in the library
(docs/results.md, "Exploration": none did better than one start). Paired differences against the
first variant, mean and 95 % t interval over the seeds.

    .venv/bin/python bench/answer_choice_study.py --arm three_link_target --sigma 0.2 --motor 0.5 \\
        --variants "library:1;library:3;plain:5;score:5:0.1;filter:5:0.005"
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from study import (  # bench/, the script's own folder
    THRESHOLD_M,
    babbled_to,
    print_paired,
    seed_range,
)

from kin_eval.grid import test_grid
from kin_learner.babbling import GoalBabbler
from kin_learner.models import make_model
from kin_sim import load_arm

ROOT = Path(__file__).resolve().parents[1]
RULES = ("library", "plain", "score", "filter")


def answer(model, goals: np.ndarray, variant: str) -> np.ndarray:
    rule, *values = variant.split(":")
    starts = int(values[0]) if values else 1
    if rule == "library":
        return make_model("llm", model.dof, model.limits, database=model.database, starts=starts).inverse_batch(goals)
    _, near = model._knn("x", goals, starts)
    out = np.empty((len(goals), model.dof))
    for r, goal in enumerate(goals):
        cands = [model._solve(goal, i0) for i0 in near[r]]  # (q, predicted miss) per start
        misses = np.array([c[1] for c in cands])
        if rule == "plain":
            k = int(np.argmin(misses))
        else:
            support = np.array([float(model._nearest_q(q, 1)[0][0]) for q, _ in cands])
            if rule == "score":
                k = int(np.argmin(misses + float(values[1]) * support))
            else:
                ok = np.flatnonzero(misses < float(values[1]))
                k = int(ok[np.argmin(support[ok])]) if ok.size else int(np.argmin(misses))
        out[r] = cands[k][0]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arm", default="three_link_target")
    ap.add_argument("--sigma", type=float, default=0.2)
    ap.add_argument("--motor", type=float, default=0.0)
    ap.add_argument("--checkpoints", default="1000,2000")
    ap.add_argument("--seeds", default="100-104", help="first-last, inclusive")
    ap.add_argument("--variants", default="library:1;library:3;plain:5;score:5:0.1;filter:5:0.005",
                    help="';'-separated: library:S, plain:S, score:S:W, filter:S:T; the first is the baseline")
    args = ap.parse_args()
    variants = args.variants.split(";")
    for v in variants:
        if v.split(":")[0] not in RULES:
            raise SystemExit(f"--variants: {v!r}; allowed rules: {', '.join(RULES)}")
    arm = load_arm(ROOT / f"configs/arms/{args.arm}.yaml")
    goals = test_grid(arm, 100)
    checkpoints = [int(c) for c in args.checkpoints.split(",")]
    seeds = seed_range(args.seeds)
    rates = np.zeros((len(variants), len(seeds), len(checkpoints)))
    for s, seed in enumerate(seeds):  # one babbling per seed; every rule answers from its database
        model = make_model("llm", arm.dof, arm.limits)
        babbler = GoalBabbler.for_arm(model, arm, seed=seed, sigma=args.sigma, sigma_delta_ratio=1.0,
                                      n_subtargets=10, motor=args.motor)
        for c, _ in babbled_to(babbler, arm.fk, checkpoints):
            for v, variant in enumerate(variants):
                err = np.linalg.norm(arm.fk(answer(model, goals, variant)) - goals, axis=1)
                rates[v, s, c] = np.mean(err < THRESHOLD_M)
    print(f"{args.arm}, sigma {args.sigma}, motor {args.motor}, seeds {args.seeds}; reaching rate at {checkpoints}")
    print_paired(variants, rates, 18)


if __name__ == "__main__":
    main()
