"""Pure-code study: llm's answers with the damped step held back along poorly spanned directions.

A local fit's slopes along the joint directions its neighbours barely span rest on little data
(goal-babbling neighbourhoods lie along a few movement paths, most of all on the ten-link arm).
`spread_damping` (gamma, m/rad) adds gamma^2 ((s_1 / s_j)^2 - 1) to the damped step's cost along
the j-th principal direction of the fit's weighted neighbourhood (kin_learner.models). The robot
babbles with plain llm; at each checkpoint the same database is answered by a model with each
gamma (the learner's `answer.spread_damping`, an experiment's `answer_params`). The test grid is
only queried between babbling steps.

    .venv/bin/python bench/spread_damping_study.py --arm ten_link --sigma 0.05 --motor 0 \\
        --checkpoints 1000,3000,5000 --gamma 0,0.01,0.03,0.1,0.3
    .venv/bin/python bench/spread_damping_study.py --arm two_link --motor 1 --starts 3 \\
        --checkpoints 500,1000 --seeds 100-109
    ... --absolute        the ablation: gamma^2 / s_j^2 (not relative to the best-spanned direction)
    ... --babble          babble with the damped model too (one babbling per gamma)
    ... --variants "spread_damping=0.03;spread_damping=0.03,starts=3;spread_damping=0.03,k=16"
                          answer-model parameter sets instead of --gamma (the first is the baseline)
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from study import babbled_to, cells, reach, seed_range  # bench/, the script's own folder

from kin_eval.grid import test_grid
from kin_learner import models
from kin_learner.babbling import GoalBabbler
from kin_sim import load_arm

ROOT = Path(__file__).resolve().parents[1]


class AbsoluteSpreadLLM(models.LocalLinearModel):
    """The ablation: the penalty gamma^2 / s_j^2 on every direction, whatever the best one's spread."""

    def _spread_penalty(self, q_c, gamma):
        dist, idx = self._nearest_q(q_c, self._k)
        sw = models._fit_weights(dist)
        q_nb = self.database.q[idx]
        q_mean = (sw**2) @ q_nb / (sw**2).sum()
        _, sv, vt = np.linalg.svd((q_nb - q_mean) * sw[:, None], full_matrices=False)
        return (vt.T * (gamma**2 / np.maximum(sv, 1e-9) ** 2)) @ vt


def make(arm, variant: dict, absolute, starts, database=None):
    cls = AbsoluteSpreadLLM if absolute else models.LocalLinearModel
    return cls(arm.dof, arm.limits, database=database, **{"starts": starts, **variant})


def parse_variants(text: str) -> list[dict]:
    """'k=v,k=v;k=v' -> [{k: v, ...}, ...] (values as numbers where they parse)."""
    out = []
    for part in text.split(";"):
        variant = {}
        for item in filter(None, part.split(",")):
            key, _, value = item.partition("=")
            try:
                variant[key.strip()] = int(value) if value.strip().lstrip("-").isdigit() else float(value)
            except ValueError:
                variant[key.strip()] = value.strip()
        out.append(variant)
    return out


def one_seed(arm, goals, args, seed, variants, checkpoints):
    """(variants, checkpoints) reaching rates and mean errors for one seed."""
    rate, err = np.zeros((len(variants), len(checkpoints))), np.zeros((len(variants), len(checkpoints)))
    kw = dict(seed=seed, sigma=args.sigma, sigma_delta_ratio=1.0, n_subtargets=10, motor=args.motor)
    if args.babble:  # every variant babbles its own database
        for g, variant in enumerate(variants):
            model = make(arm, variant, args.absolute, args.starts)
            for c, _ in babbled_to(GoalBabbler.for_arm(model, arm, **kw), arm.fk, checkpoints):
                rate[g, c], err[g, c] = reach(model, arm, goals)
        return rate, err
    model = make(arm, {}, False, args.starts)
    answerers = [make(arm, variant, args.absolute, args.starts, model.database) for variant in variants]
    for c, _ in babbled_to(GoalBabbler.for_arm(model, arm, **kw), arm.fk, checkpoints):
        for g, answer in enumerate(answerers):
            rate[g, c], err[g, c] = reach(answer, arm, goals)
    return rate, err


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arm", default="ten_link")
    ap.add_argument("--sigma", type=float, default=0.05, help="babbling noise (ten_link.yaml: 0.05; the others 0.2)")
    ap.add_argument("--motor", type=float, default=0.0, help="share of motor-babbling movements")
    ap.add_argument("--starts", type=int, default=1, help="llm starts (two_link.yaml's best condition: 3)")
    ap.add_argument("--checkpoints", default="1000,3000,5000")
    ap.add_argument("--seeds", default="100-104", help="first-last, inclusive")
    ap.add_argument("--gamma", default="0,0.01,0.03,0.1", help="comma-separated; the first is the baseline")
    ap.add_argument("--absolute", action="store_true", help="the ablation gamma^2 / s_j^2")
    ap.add_argument("--babble", action="store_true", help="babble with the damped model too")
    ap.add_argument("--variants", help="';'-separated answer-model parameter sets, e.g. 'spread_damping=0.03;"
                    "spread_damping=0.03,starts=3' (instead of --gamma; the first is the baseline)")
    args = ap.parse_args()
    arm = load_arm(ROOT / f"configs/arms/{args.arm}.yaml")
    goals = test_grid(arm, 100)
    checkpoints = [int(c) for c in args.checkpoints.split(",")]
    variants = (parse_variants(args.variants) if args.variants
                else [{"spread_damping": float(g)} for g in args.gamma.split(",")])
    seeds = seed_range(args.seeds)
    t0 = time.process_time()
    runs = [one_seed(arm, goals, args, s, variants, checkpoints) for s in seeds]
    rate, err = np.array([r for r, _ in runs]), np.array([e for _, e in runs])  # (seeds, gammas, checkpoints)
    print(f"{arm.name}, sigma {args.sigma}, motor {args.motor}, starts {args.starts}, seeds {args.seeds}"
          f"{', absolute' if args.absolute else ''}{', babbling with it' if args.babble else ''}; "
          f"reaching rate at {checkpoints} ({time.process_time() - t0:.0f} s CPU)")
    for g, variant in enumerate(variants):
        name = ",".join(f"{k}={v}" for k, v in variant.items()) if args.variants else f"gamma {variant['spread_damping']:<6}"
        line = (f"{name} " + " ".join(f"{m:.3f}" for m in rate[:, g].mean(0))
                + "   error " + " ".join(f"{1000 * m:.1f}" for m in err[:, g].mean(0)) + " mm")
        if g:
            d = rate[:, g] - rate[:, 0]
            line += "   diff " + cells(d)
        print(line, flush=True)


if __name__ == "__main__":
    main()
