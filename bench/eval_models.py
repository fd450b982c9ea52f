"""Interim model benchmark: goal babbling from scratch, then reaching on a fixed test grid.

For every model (nn, wnn, nswnn, llm) and seed: collect N samples on the analytic arm with that
model as the learner, then reach every goal of an evenly spaced reachable grid with the inverse
model (no noise): error = |fk(inverse(goal)) - goal|. Prints mean error, reaching rate (< 0.01 m)
and wall time per run (data collection + evaluation), mean +- std over seeds.

Three ways of collecting the data, to separate the model from the exploration:
  rolf      GoalBabbler defaults (Rolf 2011: T = 10 sub-targets, sigma = 0.05 linear noise);
  explauto  Explauto-style random goal babbling: a fresh uniform goal every sample, command
            inverse(goal) + N(0, (0.1 * joint range)^2) (what the published Explauto numbers
            of algorithms.md 6 used);
  motor     uniform random commands (the model's accuracy on evenly spread data).

    .venv/bin/python bench/eval_models.py [--seeds 5] [--models nn,wnn,nswnn,llm] [--data rolf,motor]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from kin_learner.babbling import GoalBabbler
from kin_learner.models import MODEL_PARAMS, make_model
from kin_sim import load_arm

ROOT = Path(__file__).resolve().parents[1]
THRESHOLD_M = 0.01


def reachable_grid(arm, n_goals: int = 100, tol: float = 0.005, per_joint: int | None = None) -> np.ndarray:
    """The coarsest regular grid over arm.task_bounds() with >= n_goals reachable points.

    Reachable: within `tol` of the end effector over a dense joint-space grid (its spacing,
    per_joint points per joint, keeps the workspace gaps well below tol).
    """
    per_joint = per_joint or {1: 20000, 2: 1500, 3: 160}.get(arm.dof, 40)
    axes = [np.linspace(lo, hi, per_joint) for lo, hi in arm.limits]
    qs = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, arm.dof)
    tree = cKDTree(arm.fk(qs))
    box = arm.task_bounds()
    for side in range(4, 200):
        gx, gy = (np.linspace(lo, hi, side) for lo, hi in box)
        pts = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1).reshape(-1, 2)
        dist, _ = tree.query(pts)
        goals = pts[dist < tol]
        if len(goals) >= n_goals:
            return goals
    raise RuntimeError("no grid reaches n_goals reachable points")


def collect(arm, model, data: str, n_samples: int, seed: int) -> None:
    if data == "rolf":
        GoalBabbler.for_arm(model, arm, seed=seed).run(arm.fk, n_samples)
        return
    rng = np.random.default_rng(seed)
    if data == "motor":
        q = arm.sample_q(rng, n_samples)
        model.update_batch(q, arm.fk(q))
        return
    box, noise = arm.task_bounds(), 0.1 * (arm.upper - arm.lower)
    model.update(arm.home, arm.fk(arm.home))
    for _ in range(n_samples - 1):
        q = arm.clip(model.inverse(rng.uniform(box[:, 0], box[:, 1])) + noise * rng.standard_normal(arm.dof))
        model.update(q, arm.fk(q))


def one_run(arm, model_name: str, data: str, n_samples: int, seed: int, goals: np.ndarray):
    t0 = time.perf_counter()
    model = make_model(model_name, arm.dof, arm.limits)
    collect(arm, model, data, n_samples, seed)
    err = np.linalg.norm(arm.fk(model.inverse_batch(goals)) - goals, axis=1)
    return float(err.mean()), float(np.mean(err < THRESHOLD_M)), time.perf_counter() - t0


def table(arm_path: str, n_samples: int, seeds: int, models: list[str], datas: list[str]) -> None:
    arm = load_arm(ROOT / arm_path)
    goals = reachable_grid(arm)
    print(f"\n{arm.name}: {n_samples} samples, {len(goals)} test goals, {seeds} seeds (mean +- std)")
    print(f"{'data':<9} {'model':<6} {'mean error (m)':>20} {'reaching rate':>16} {'time/run (s)':>15}")
    for data in datas:
        for name in models:
            rows = np.array([one_run(arm, name, data, n_samples, s, goals) for s in range(seeds)])
            m, sd = rows.mean(axis=0), rows.std(axis=0)
            print(f"{data:<9} {name:<6} {m[0]:>9.4f} +- {sd[0]:<7.4f} {m[1]:>6.3f} +- {sd[1]:<5.3f}"
                  f" {m[2]:>6.3f} +- {sd[2]:<5.3f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--models", default=",".join(MODEL_PARAMS))
    ap.add_argument("--data", default="rolf,explauto,motor", help="comma list of rolf, explauto, motor")
    args = ap.parse_args()
    models, datas = args.models.split(","), args.data.split(",")
    table("configs/arms/two_link.yaml", 1000, args.seeds, models, datas)
    table("configs/arms/three_link_target.yaml", 2000, args.seeds, models, datas)


if __name__ == "__main__":
    main()
