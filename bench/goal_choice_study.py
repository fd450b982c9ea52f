"""Pure-code study: goal choices for goal babbling that use the robot's own data, against
uniform goals in the task box (docs/results.md, "Exploration").

- frontier:K:D  the library's `goals="frontier"` (kin_learner.babbling): K candidate goals
  drawn uniformly in the box, and the one whose nearest own sample is farthest away, up to D
  metres, is taken; beyond D the score falls again (D - (d - D)), so goals far beyond the data,
  likely unreachable, lose. Goals at the edge of what is known.
- reachable:TOL:P  (not in the library: it did worse) draw goals uniformly in the box until the
  model predicts that it reaches one, |f(inverse(g)) - g| < TOL (at most 20 tries); a goal it
  does not expect to reach is kept anyway with probability P. Goals inside the reachable part
  of the box, as the model knows it.

Only the robot's own samples and the task box go in; the test grid is queried between
babbling steps (inverse_batch, pure). Paired differences against the first variant, mean and
95 % t interval over the seeds.

    .venv/bin/python bench/goal_choice_study.py --arm three_link_target --sigma 0.2 --motor 0.5 \\
        --checkpoints 1000,2000 --variants "uniform;frontier:8:0.05;frontier:2:0.2;reachable:0.05:0.2"
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from study import babbled_to, print_paired, reach, seed_range  # bench/, the script's own folder

from kin_eval.grid import test_grid
from kin_learner.babbling import GoalBabbler
from kin_learner.models import make_model
from kin_sim import load_arm

ROOT = Path(__file__).resolve().parents[1]


class _ReachableGoals:
    """Stands in for the babbler's goal generator: its box draws (size None) go through
    uniform() below; everything else is the wrapped numpy Generator's."""

    def __init__(self, rng: np.random.Generator, model, tol: float, keep: float):
        self.rng, self.model, self.tol, self.keep = rng, model, tol, keep

    def __getattr__(self, name):
        return getattr(self.rng, name)

    def uniform(self, lo, hi, size=None):
        if size is not None or len(self.model.database) < 20:
            return self.rng.uniform(lo, hi, size)
        tol, keep = self.tol, self.keep
        for _ in range(20):
            g = self.rng.uniform(lo, hi)
            if np.linalg.norm(self.model.forward(self.model.inverse(g)) - g) < tol or self.rng.random() < keep:
                return g
        return g


def one_seed(arm, goals, args, variant: str, seed: int, checkpoints) -> list[float]:
    kind, *values = variant.split(":")
    model = make_model("llm", arm.dof, arm.limits)
    goal_kw = {}
    if kind == "frontier":
        goal_kw = dict(goals="frontier", frontier_candidates=int(values[0]), frontier_reach=float(values[1]))
    babbler = GoalBabbler.for_arm(model, arm, seed=seed, sigma=args.sigma, sigma_delta_ratio=1.0,
                                  n_subtargets=10, motor=args.motor, **goal_kw)
    if kind == "reachable":
        babbler._goal_rng = _ReachableGoals(babbler._goal_rng, model, *map(float, values))
    answers = model
    if args.spread_damping:
        answers = make_model("llm", arm.dof, arm.limits, database=model.database, spread_damping=args.spread_damping)
    return [reach(answers, arm, goals)[0] for _ in babbled_to(babbler, arm.fk, checkpoints)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arm", default="three_link_target")
    ap.add_argument("--sigma", type=float, default=0.2)
    ap.add_argument("--motor", type=float, default=0.0)
    ap.add_argument("--spread-damping", type=float, default=0.0, help="llm spread_damping of the answers")
    ap.add_argument("--checkpoints", default="1000,2000")
    ap.add_argument("--seeds", default="100-104", help="first-last, inclusive")
    ap.add_argument("--variants", default="uniform;frontier:8:0.2;reachable:0.05:0.2",
                    help="';'-separated: uniform, frontier:K:D, reachable:TOL:P; the first is the baseline")
    args = ap.parse_args()
    arm = load_arm(ROOT / f"configs/arms/{args.arm}.yaml")
    goals = test_grid(arm, 100)
    checkpoints = [int(c) for c in args.checkpoints.split(",")]
    seeds = seed_range(args.seeds)
    variants = args.variants.split(";")
    for v in variants:
        if v.split(":")[0] not in ("uniform", "frontier", "reachable"):
            raise SystemExit(f"--variants: {v!r}; allowed: uniform, frontier:K:D, reachable:TOL:P")
    rates = np.array([[one_seed(arm, goals, args, v, s, checkpoints) for s in seeds] for v in variants])
    print(f"{args.arm}, sigma {args.sigma}, motor {args.motor}, seeds {args.seeds}; reaching rate at {checkpoints}")
    print_paired(variants, rates, 22)


if __name__ == "__main__":
    main()
