"""Which model should answer a goal after a transfer? Rules for choosing, per goal, between the
answer of all live samples and that of the robot's own samples alone, on the same runs.

A checked transfer with the own-model fallback (kin_learner.trust, `fallback: own`) is babbled
as transfer_study.py does it (same pair, source, LPA, support filter and seeds), and at each
checkpoint both models answer every goal of the test grid. Printed per rule: the reaching rate
if that rule chose. "best of both" needs the ground truth (an answer is counted if either model's
reaches) and bounds what any rule can get; the others use only the two models:

* votes: fallback: own's choice (leave-one-out judgements of own samples near the goal);
* own if its predicted miss < 5 mm: the own model's answer where it says it reaches;
* smaller own-predicted miss: both answers predicted by the own model, the nearer taken;
* agreement: both answers predicted by both models, the answer whose worse predicted miss is
  smaller (fallback: agree);
* the sum of the two predicted misses instead of the worse;
* the own model's answer where it predicts it reaches within 5 mm, elsewhere agreement;
* discounted agreement: agreement with each model's predicted misses reduced by that model's
  typical error, the median leave-one-out forward error over the robot's last 100 own samples
  (a model is believed only beyond what it usually gets wrong; a screening of an idea, not in
  kin_learner.trust);
* agreement where the own model has evidence: the own model's predicted miss of an answer counts
  only where its k-th nearest own sample (k = dof + 2, trust's k) lies within r of the answer's
  posture (r = 0.1 rad, trust's `radius`, and 0.2); elsewhere its guess is an extrapolation
  and the all-samples model's prediction alone scores the answer (a screening too).
The babbling follows fallback: own's choices, so a rule's own data would differ if it chose
during babbling too; the figures compare the answers on one database.

The grid is only read to count; nothing of it reaches the learner. docs/results.md section 8.

    .venv/bin/python bench/answer_arbitration_study.py --at 300 --checkpoints 300,400,600,800,1000 \\
        --seeds 100-107 [--degree 1] [--corrupt 0.3,gaussian_x,0.05] [--trust probe_region=on] [--jobs 2]
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from scipy.spatial import cKDTree
from study import (  # bench/, the script's own folder
    THRESHOLD_M,
    babbled_to,
    checked_mapping,
    key_values,
    seed_range,
)
from transfer_study import BABBLING, arms, lpa_transfer

from kin_common import origins
from kin_common.errors import ConfigError
from kin_eval.grid import test_grid
from kin_learner.babbling import GoalBabbler
from kin_learner.models import make_model
from kin_learner.trust import TrustedModel, validate_params

RULES = ("all samples", "own samples", "best of both (ground truth)", "votes (fallback: own)",
         "own if its predicted miss < 5 mm", "smaller own-predicted miss", "agreement (fallback: agree)",
         "smaller sum of the two predicted misses", "own if its predicted miss < 5 mm, else agreement",
         "discounted agreement (each model's miss less its typical error)",
         "agreement where own evidence (k-th own neighbour within 0.1 rad)",
         "agreement where own evidence (0.2 rad)")
RECENT = 100  # own samples whose leave-one-out error sets a model's typical error


def typical_error(model, rows) -> float:
    """Median leave-one-out forward error of `model` over its database rows `rows`."""
    db = model.database
    return float(np.median([np.linalg.norm(model.forward_leaving_out(db.q[i], int(i)) - db.x[i]) for i in rows]))


def evaluate(m: TrustedModel, arm, grid) -> np.ndarray:
    """The rules' reaching rates for the model as it stands."""
    own_m = m.own_model
    q_all, q_own = m.model.inverse_batch(grid), own_m.inverse_batch(grid)
    ok_all = np.linalg.norm(arm.fk(q_all) - grid, axis=1) < THRESHOLD_M
    ok_own = np.linalg.norm(arm.fk(q_own) - grid, axis=1) < THRESHOLD_M

    def miss(model, Q):
        return np.linalg.norm(model.forward_batch(Q) - grid, axis=1)

    own_of_own, own_of_all = miss(own_m, q_own), miss(own_m, q_all)
    all_of_own, all_of_all = miss(m.model, q_own), miss(m.model, q_all)
    agree_own, agree_all = np.maximum(own_of_own, all_of_own), np.maximum(own_of_all, all_of_all)
    own_rows = np.flatnonzero(m.database.origin == origins.OWN)[-RECENT:]
    e_all, e_own = typical_error(m.model, own_rows), typical_error(own_m, np.arange(len(own_m))[-RECENT:])
    d_own = np.maximum(own_of_own - e_own, all_of_own - e_all)
    d_all = np.maximum(own_of_all - e_own, all_of_all - e_all)
    k = own_m.dof + 2
    own_tree = cKDTree(own_m.database.q)  # own evidence around each answer
    h_own, h_all = own_tree.query(q_own, k)[0][:, -1], own_tree.query(q_all, k)[0][:, -1]

    def evidenced(r):
        s_own = np.maximum(np.where(h_own <= r, own_of_own, 0.0), all_of_own)
        s_all = np.maximum(np.where(h_all <= r, own_of_all, 0.0), all_of_all)
        return np.where(s_own <= s_all, ok_own, ok_all)
    picks = [ok_all, ok_own, ok_all | ok_own, np.where(m._own_answers(grid), ok_own, ok_all),
             np.where(own_of_own < 0.005, ok_own, ok_all), np.where(own_of_own <= own_of_all, ok_own, ok_all),
             np.where(agree_own <= agree_all, ok_own, ok_all),
             np.where(own_of_own + all_of_own <= own_of_all + all_of_all, ok_own, ok_all),
             np.where((own_of_own < 0.005) | (agree_own <= agree_all), ok_own, ok_all),
             np.where(d_own <= d_all, ok_own, ok_all), evidenced(0.1), evidenced(0.2)]
    return np.array([p.mean() for p in picks])


def run_seed(args) -> np.ndarray:
    """(checkpoints, rules) reaching rates of one seed: babbling on to each checkpoint."""
    seed, at, checkpoints, degree, motor, corruption, method, mapping, trust = args
    src, arm = arms("three_link")
    grid = test_grid(arm, 100)
    m = TrustedModel(make_model("llm", arm.dof, arm.limits, degree=degree), **{**trust, "fallback": "own"})
    bab = GoalBabbler.for_arm(m, arm, seed=seed, motor=motor, **BABBLING)
    bab.run(arm.fk, at)
    t = lpa_transfer(m.database, src, seed, at, corruption, method=method, mapping_params=mapping)
    keep = t.support(0.05) if method == "lpa" else np.ones(len(t.qm), bool)
    m.insert_transferred(t.qm[keep], t.xm[keep])
    out = np.zeros((len(checkpoints), len(RULES)))
    for c, _ in babbled_to(bab, arm.fk, [n - at for n in checkpoints]):
        out[c] = evaluate(m, arm, grid)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--at", type=int, default=300, help="T_guided: own samples before the transfer")
    ap.add_argument("--checkpoints", default="300,400,600,800,1000", help="own-sample counts, each >= --at")
    ap.add_argument("--seeds", default="100-107")
    ap.add_argument("--degree", type=int, default=2, choices=(1, 2), help="llm's fit degree")
    ap.add_argument("--motor", type=float, default=0.5, help="share of motor babbling")
    ap.add_argument("--corrupt", default="", help="fraction,kind,size of mapped points corrupted, e.g. 0.3,gaussian_x,0.05")
    ap.add_argument("--method", default="lpa", choices=("lpa", "displacement"), help="the transfer's mapping")
    ap.add_argument("--mapping-params", default="", help="key=value,...: the displacement field's parameters (restarts=0)")
    ap.add_argument("--trust", default="", help="key=value,...: more checks of the babbled learner "
                    "(kin_learner.trust, e.g. probe_region=on); its fallback stays own")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args(argv)
    checkpoints = [int(v) for v in a.checkpoints.split(",")]
    if any(n < a.at for n in checkpoints) or checkpoints != sorted(checkpoints):
        raise SystemExit(f"--checkpoints: got {a.checkpoints!r}; allowed: increasing counts, each >= --at ({a.at})")
    seeds = list(seed_range(a.seeds))
    mapping = checked_mapping(a.method, key_values(a.mapping_params, "--mapping-params"))
    trust = key_values(a.trust, "--trust")
    if "fallback" in trust:
        raise SystemExit("--trust: fallback is own here (the rules need the own model and its votes)")
    try:
        validate_params({**trust, "fallback": "own"})
    except ConfigError as e:
        raise SystemExit(f"--trust: {e}") from None
    corruption = None
    if a.corrupt:
        try:
            frac, kind, size = a.corrupt.split(",")
            corruption = (float(frac), kind, float(size))
        except ValueError:
            raise SystemExit(f"--corrupt: got {a.corrupt!r}; allowed: fraction,kind,size (0.3,gaussian_x,0.05)") from None
    with ProcessPoolExecutor(a.jobs) as ex:
        res = np.array(list(ex.map(run_seed, [(s, a.at, checkpoints, a.degree, a.motor, corruption, a.method, mapping,
                                               trust) for s in seeds])))
    print(f"three-link pair, {a.method} mapping, llm degree {a.degree}, motor {a.motor}, transfer at {a.at}, corruption "
          f"{a.corrupt or 'none'}, trust {a.trust or 'the checks'}, seeds {a.seeds}: "
          "reaching rate if the rule chose (mean over seeds)")
    width = max(map(len, RULES))
    print(" " * width + "".join(f"{n:>8}" for n in checkpoints))
    for r, name in enumerate(RULES):
        print(f"{name:{width}s}" + "".join(f"{v:8.3f}" for v in res[:, :, r].mean(axis=0)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
