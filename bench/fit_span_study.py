"""Pure-code study: llm local fits cut to the directions their neighbours span well.

Half of llm's misses on the three-link arm at 2000 samples (half motor babbling) are answers that
the model's own forward prediction there (a local fit at the answer) puts within 5 mm of the goal
while the arm misses by 10-27 mm (`--diagnose`). One reading: neighbourhoods lie along a few
movement paths, the slopes along the
directions they barely span are fitted to little, and the damped step moves along them. This
prototype fits J only along the principal directions of the weighted neighbourhood whose
singular value is above `tau` times the largest (tau 0 is the library's fit), so the step cannot
move along the others. Evaluation answers goal by goal (the library's stacked path does not call
`_local_fit`); the test grid is only queried between babbling steps.

    .venv/bin/python bench/fit_span_study.py --arm three_link_target --motor 0.5 \\
        --checkpoints 1000,2000 --seeds 100-104 --tau 0,0.05,0.1,0.2,0.4
    .venv/bin/python bench/fit_span_study.py --diagnose      # the misses of the library's llm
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


class SpanCutLLM(models.LocalLinearModel):
    def __init__(self, *args, tau: float = 0.0, **kw):
        super().__init__(*args, **kw)
        self.tau = tau

    def _local_fit(self, q_c, dist, idx, residuals=False, leverage=False):
        if self.tau <= 0 or residuals or leverage:
            return super()._local_fit(q_c, dist, idx, residuals, leverage)
        db = self.database
        h = dist[-1] if dist[-1] > 0 else 1.0
        sw = np.exp(-0.25 * (dist / h) ** 2)  # as the library's fit
        q_nb = db.q[idx]
        q_mean = (sw**2) @ q_nb / (sw**2).sum()
        D = (q_nb - q_mean) * sw[:, None]
        _, s, vt = np.linalg.svd(D, full_matrices=False)
        if s.size == 0 or s[0] <= 0:
            return super()._local_fit(q_c, dist, idx)
        V = vt[s > self.tau * s[0]].T  # the well-spanned directions (d, r)
        coef, *_ = np.linalg.lstsq(np.hstack([sw[:, None], D @ V]), db.x[idx] * sw[:, None], rcond=models._RCOND)
        J = (V @ coef[1:]).T
        b = coef[0] + J @ (q_c - q_mean)
        if not (np.isfinite(b).all() and np.isfinite(J).all()):
            return None
        return b, J

    def inverse_batch(self, X):
        return np.array([self.inverse(x) for x in np.asarray(X, dtype=float)])


def one_run(arm, goals, checkpoints, seed, motor, tau):
    model = SpanCutLLM(arm.dof, arm.limits, tau=tau)
    babbler = GoalBabbler.for_arm(model, arm, seed=seed, sigma=0.2, sigma_delta_ratio=1.0, n_subtargets=10, motor=motor)
    return np.array([reach(model, arm, goals)[0] for _ in babbled_to(babbler, arm.fk, checkpoints)])


def diagnose(arm, goals, n: int, seeds, motor: float) -> None:
    """The library's llm after n samples: each missed goal split by the model's forward
    prediction at its answer (a local fit there: within 5 mm of the goal, or not), and how far
    the answer is from the own data."""
    known = wrong = at_limit = total = known_1cm = 0
    for seed in seeds:
        model = SpanCutLLM(arm.dof, arm.limits)
        GoalBabbler.for_arm(model, arm, seed=seed, sigma=0.2, sigma_delta_ratio=1.0, n_subtargets=10,
                            motor=motor).run(arm.fk, n)
        Q = model.inverse_batch(goals)
        err = np.linalg.norm(arm.fk(Q) - goals, axis=1)
        predicted = np.linalg.norm(model.forward_batch(Q) - goals, axis=1)
        gap = np.array([model.database.nearest_q(q, 1)[0][0] for q in Q])  # rad to the nearest own sample
        limit = np.any((Q <= arm.limits[:, 0] + 1e-9) | (Q >= arm.limits[:, 1] - 1e-9), axis=1)
        miss = err >= 0.01
        fooled = miss & (predicted < 0.005)
        total += miss.sum()
        wrong += fooled.sum()
        known += (miss & ~fooled).sum()
        at_limit += (miss & ~fooled & limit).sum()
        known_1cm += (miss & (predicted >= 0.01)).sum()
        print(f"seed {seed}: {miss.sum()} misses; predicted within 5 mm: {fooled.sum()} (arm missed by "
              f"{', '.join(f'{1000 * e:.0f}' for e in err[fooled])} mm); not: {(miss & ~fooled).sum()} "
              f"({(miss & ~fooled & limit).sum()} at a joint limit); nearest own sample, median: misses "
              f"{np.median(gap[miss]) if miss.any() else float('nan'):.3f} rad, hits {np.median(gap[~miss]):.3f} rad")
    print(f"all: {total} misses in {len(goals) * len(seeds)} goals; {wrong} predicted within 5 mm, {known} not "
          f"({known_1cm} predicted to miss by 1 cm or more; {at_limit} at a limit)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arm", default="three_link_target")
    ap.add_argument("--motor", type=float, default=0.5, help="share of motor-babbling movements")
    ap.add_argument("--checkpoints", default="1000,2000")
    ap.add_argument("--seeds", default="100-104", help="first-last, inclusive")
    ap.add_argument("--tau", default="0,0.05,0.1,0.2", help="comma-separated; the first is the baseline")
    ap.add_argument("--diagnose", action="store_true", help="only split the library llm's misses at the last checkpoint")
    args = ap.parse_args()
    arm = load_arm(ROOT / f"configs/arms/{args.arm}.yaml")
    goals = test_grid(arm, 100)
    checkpoints = [int(c) for c in args.checkpoints.split(",")]
    seeds = seed_range(args.seeds)
    if args.diagnose:
        diagnose(arm, goals, checkpoints[-1], seeds, args.motor)
        return
    base = None
    print(f"{arm.name}, motor {args.motor}, seeds {args.seeds}; reaching rate at {checkpoints}")
    for tau in (float(t) for t in args.tau.split(",")):
        t0 = time.process_time()
        r = np.array([one_run(arm, goals, checkpoints, s, args.motor, tau) for s in seeds])
        line = f"tau {tau:<5} " + " ".join(f"{m:.3f}" for m in r.mean(0)) + f"   cpu {time.process_time() - t0:.0f} s"
        if base is None:
            base = r
        else:
            d = r - base
            line += "   diff " + cells(d)
        print(line, flush=True)


if __name__ == "__main__":
    main()
