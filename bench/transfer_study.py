"""Transfer study in pure code: the three_link_transfer pipeline without the node graph.

Mirrors what the orchestrator runs (source pre-trained by goal babbling, target babbles to
T_guided, the source replays the target's commands, LPA fitted on the pairs maps the source's
database, the mapped points go into the target's model, the target babbles on) with the same
seeds, so conditions can be explored quickly. The published figures come through the graph
(`kin run`); this is for exploring designs. Evaluation: the fixed test grid, every --every
samples; the grid never reaches the learner.

    .venv/bin/python bench/transfer_study.py --seeds 0-3 --samples 3000 \\
        --conditions llm_scratch,llm_lpa,llm_lpa_oracle,llm_lpa_trust [--corrupt 0.3] [--jobs 2]

A condition is `<model>_<transfer>[_<filter>]` with transfer in scratch|lpa, filter in
oracle|support[=quantile]|trust|trust:<key>=<value>:... (kin_learner.trust parameters)|verify=<share>
(babbling visits untested transferred postures, with trust)|interest (interest-driven goals)|motor=<share>
(that share of the goal movements motor babbling: random postures, motor_path jump)|frontier (frontier
goals)|resid=<share> (after the support filter, drop the points mapped by LPA components whose pair
residual is worse than all but that share of the pairs'; measured no gain), joined with
+ (support=0.05+trust+verify=0.3); a scratch condition takes them too (llm_scratch_interest). Prints per-condition means
and the mean paired difference to the first condition with a 95 % t interval.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from study import (  # bench/, the script's own folder
    check_model_params,
    checked_mapping,
    key_values,
    paired_ci,
    reach,
)

from kin_common import origins
from kin_eval.grid import test_grid
from kin_learner.babbling import GoalBabbler
from kin_learner.models import make_model
from kin_sim import load_arm
from kin_transfer.correspondence import build_pairs, source_commands
from kin_transfer.corruption import corrupt, true_errors
from kin_transfer.mapping import make_mapper
from kin_transfer.procrustes import join_joint
from kin_transfer.support import support_mask

ROOT = Path(__file__).resolve().parents[1]
CACHE = Path(os.environ.get("KIN_STUDY_CACHE", "/tmp/kin_transfer_study"))
BABBLING = {"n_subtargets": 10, "sigma": 0.2, "sigma_delta_ratio": 1.0}


def arms(pair: str):
    if pair == "three_link":
        return load_arm(ROOT / "configs/arms/three_link_source.yaml"), load_arm(ROOT / "configs/arms/three_link_target.yaml")
    if pair == "ten_link":
        return load_arm(ROOT / "configs/arms/ten_link_source.yaml"), load_arm(ROOT / "configs/arms/ten_link.yaml")
    raise SystemExit(f"--pair: got {pair!r}; allowed: three_link, ten_link")


def source_data(src_arm, seed: int, n: int = 5000, model: str = "wnn", sigma: float = BABBLING["sigma"]):
    """The source's own database after n samples of goal babbling with `model` (orchestrator's
    seed; the source babbles with the experiment's babbling, as the orchestrator's does)."""
    tag = "" if (model, sigma) == ("wnn", BABBLING["sigma"]) else f"_{model}_s{sigma:g}"
    path = CACHE / f"source_{src_arm.name}_{seed}_{n}{tag}.npz"
    if path.exists():
        d = np.load(path)
        return d["q"], d["x"]
    m = make_model(model, src_arm.dof, src_arm.limits)
    GoalBabbler.for_arm(m, src_arm, seed=seed + 1_000_003, **{**BABBLING, "sigma": sigma}).run(src_arm.fk, n)
    CACHE.mkdir(parents=True, exist_ok=True)
    np.savez(path, q=m.database.q, x=m.database.x)
    return m.database.q.copy(), m.database.x.copy()


@dataclass
class Transfer:
    """One transfer as the orchestrator makes it (lpa_transfer; LPA or the displacement field)."""

    mapper: object
    zs: np.ndarray  # the pairs' source side, as the mapper was fitted on them
    qs_src: np.ndarray  # the source's database
    xs_src: np.ndarray
    qm: np.ndarray  # the mapped points (corrupted where `corrupted`)
    xm: np.ndarray
    corrupted: np.ndarray

    def support(self, quantile: float = 0.05) -> np.ndarray:
        """The transfer node's support filter (kin_transfer.support): which mapped points go."""
        return support_mask(self.mapper, self.zs, join_joint(self.qs_src, self.xs_src), quantile)[0]

    def residual(self, share: float) -> np.ndarray:
        """Exploration: keep a mapped point if the LPA components it is mapped by fitted their
        pairs as well as those of all but `share` of the pairs (responsibility-weighted RMS)."""
        errs = np.asarray(self.mapper.component_errors_)
        score = self.mapper.responsibilities(join_joint(self.qs_src, self.xs_src)) @ errs
        pairs = self.mapper.responsibilities(self.zs) @ errs
        return score <= np.quantile(pairs, 1.0 - share)


def lpa_transfer(db, src_arm, seed: int, at: int, corruption=None, source=("wnn", BABBLING["sigma"]),
                 method: str = "lpa", mapping_params: dict | None = None, noise: float = 0.0) -> Transfer:
    """The transfer at T_guided = `at`: the source replays the target's first `at` own commands,
    LPA with joint clustering (or `method`: displacement, kin_transfer.displacement) fitted on
    the pairs maps the source's database (source_data), and
    with corruption = (fraction, kind, size) that share of the mapped points is perturbed
    (seed + 17, kin_transfer.corruption). With noise > 0 every measured position (the target's
    pairs, the source's replies, then its database) gets Gaussian noise of that std per axis
    (seed + 5); the database's true kinematics stay the truth the errors are measured against."""
    qs_src, xs_src = source_data(src_arm, seed, model=source[0], sigma=source[1])
    own = db.origin == origins.OWN
    q_t, x_t = db.q[own][:at], db.x[own][:at]
    q_s = source_commands(q_t, src_arm.dof, lower=src_arm.lower, upper=src_arm.upper)
    x_s = src_arm.fk(q_s)
    if noise > 0:
        rng = np.random.default_rng(seed + 5)
        x_t = x_t + rng.normal(0, noise, x_t.shape)
        x_s = x_s + rng.normal(0, noise, x_s.shape)
        xs_src = xs_src + rng.normal(0, noise, xs_src.shape)
    zs, zt = build_pairs(q_t, x_t, x_s, q_source=q_s)
    mapper = make_mapper(method, **({"clustering": "joint"} if method == "lpa" else {}), **(mapping_params or {}))
    mapper.fit(zs, zt)
    qm, xm = mapper.transform_qx(qs_src, xs_src)
    corrupted = np.zeros(len(qm), dtype=bool)
    if corruption:
        frac, kind, size = corruption
        c = corrupt(qm, xm, frac, seed + 17, kind=kind, size=size)
        qm, xm, corrupted = c.q, c.x, c.mask
    return Transfer(mapper, zs, qs_src, xs_src, qm, xm, corrupted)


def parse(cond: str):
    parts = cond.split("_", 2)
    model, transfer = parts[0], parts[1]
    filt = parts[2] if len(parts) > 2 else ""
    return model, transfer, filt


def check_condition(cond: str) -> None:
    """Refuse filter tokens that cannot be combined, before anything runs."""
    filt = parse(cond)[2]
    tokens = filt.replace(":", "+").split("+")
    if "oracle" in filt.split("+") and any(t.startswith(("support", "resid=")) for t in tokens):
        raise SystemExit(f"{cond}: the oracle filter replaces the support and residual filters; use one")
    if any(t.startswith("resid=") for t in tokens) and not any(t.startswith("support") for t in tokens):
        raise SystemExit(f"{cond}: resid=<share> comes after the support filter: add support")


def run(args) -> dict:
    (cond, seed, samples, every, at, corruption, pair, sigma, source_model, answer_params, model_params, method, mapping,
     also_params) = args
    src_arm, arm = arms(pair)
    model_name, transfer, filt = parse(cond)
    grid = test_grid(arm, 100)
    model = make_model(model_name, arm.dof, arm.limits, **model_params)
    trusted = None
    if "trust" in filt:
        from kin_learner.trust import TrustedModel

        kw = {}
        if "trust:" in filt:
            for kv in filt.split("trust:", 1)[1].split("+")[0].split(":"):  # trust:key=value:key=value
                k, v = kv.split("=")
                kw[k] = v if not v.replace(".", "").replace("e-", "").isdigit() else (int(v) if v.isdigit() else float(v))
        model = trusted = TrustedModel(model, **kw)
    # verify=<share>: babbling visits untested transferred points; motor=<share>: that share of
    # the goal movements are motor babbling
    shares = {"verify": 0.0, "motor": 0.0}
    for part in filt.split("+"):
        key, sep, value = part.partition("=")
        if sep and key in shares:
            shares[key] = float(value)
    parts = filt.split("+")  # goals: interest (kin_learner.interest) or frontier (K 8, D 0.2)
    goals = "interest" if "interest" in parts else "frontier" if "frontier" in parts else "uniform"
    bab = GoalBabbler.for_arm(model, arm, seed=seed, goals=goals, **shares, **{**BABBLING, "sigma": sigma})
    # the answers to the evaluation: a second model over the same database (its retirements
    # included), as the learner's answer.<key> parameters make it
    def answering(params: dict):
        if not params:
            return model
        if trusted is not None:  # the checks' answers, with the fallback's choice (as the learner node)
            return trusted.answering(**params)
        return make_model(model_name, arm.dof, arm.limits, database=model.database, **{**model_params, **params})

    answerer = answering(answer_params)
    # --also-answer-params: a second set of answers on the same runs (babbling never sees either)
    also = answering({**answer_params, **also_params}) if also_params else None
    out = {"cond": cond, "seed": seed, "samples": [], "rate": [], "err": []}
    t0 = time.process_time()

    def evaluate(n):
        q = answerer.inverse_batch(grid)
        e = np.linalg.norm(arm.fk(q) - grid, axis=1)
        out["samples"].append(n)
        out["rate"].append(float(np.mean(e < 0.01)))
        out["err"].append(float(np.mean(e)))
        if also is not None:
            out.setdefault("rate_also", []).append(reach(also, arm, grid)[0])
        own = trusted.own_model if trusted is not None else None
        if own is not None and len(own):  # with a fallback: how the robot's own samples alone answer
            out.setdefault("rate_own", []).append(reach(own, arm, grid)[0])

    done = 0
    if transfer == "lpa":
        bab.run(arm.fk, at)
        done = at
        evaluate(done)  # the "before" point, T_guided, without the transfer
        t = lpa_transfer(model.database, src_arm, seed, at, corruption, (source_model, sigma), method, mapping)
        qm, xm = t.qm, t.xm
        err_true = true_errors(qm, xm, arm)
        keep = np.ones(len(qm), bool)
        if "oracle" in filt.split("+"):
            keep = err_true < 0.005
        elif filt == "onlyown":
            keep[:] = False
        if "support" in filt:  # support[=quantile]
            qv = 0.05
            for part in filt.replace(":", "+").split("+"):
                if part.startswith("support="):
                    qv = float(part.split("=")[1])
            keep = t.support(qv)
            for part in filt.split("+"):
                if part.startswith("resid="):
                    keep &= t.residual(float(part.split("=")[1]))
            out["support_kept"] = float(keep.mean())
            out["support_bad_kept"] = float((err_true[keep] >= 0.005).mean())
        out["share_bad"] = float(np.mean(err_true >= 0.005))  # among all mapped points
        if trusted is not None:
            trusted.insert_transferred(qm[keep], xm[keep])
            err_true = err_true[keep]
            retired = trusted.retired_transferred_mask()
            out["vet"] = _vet_stats(retired, err_true)
        else:
            model.update_batch(qm[keep], xm[keep], origin=origins.TRANSFERRED)
        evaluate(done)
    else:
        bab.run(arm.fk, 1)
        done = 1
    nxt = (done // every + 1) * every
    while nxt <= samples:
        bab.run(arm.fk, nxt - done)
        done = nxt
        evaluate(done)
        nxt += every
    if trusted is not None:
        out["vet_final"] = _vet_stats(trusted.retired_transferred_mask(), err_true)
    out["cpu_s"] = time.process_time() - t0
    return out


def _source(args) -> None:
    pair, seed, model, sigma = args
    source_data(arms(pair)[0], seed, model=model, sigma=sigma)


def _vet_stats(retired, err_true):
    bad = err_true >= 0.005
    return {"retired": int(retired.sum()), "bad": int(bad.sum()),
            "bad_retired": int((retired & bad).sum()), "good_retired": int((retired & ~bad).sum())}


def seeds_arg(s: str) -> list[int]:
    out = []
    for part in s.split(","):
        if "-" in part:
            a, b = part.split("-")
            out += list(range(int(a), int(b) + 1))
        else:
            out.append(int(part))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0-3")
    ap.add_argument("--samples", type=int, default=3000)
    ap.add_argument("--every", type=int, default=500)
    ap.add_argument("--at", type=int, default=900)
    ap.add_argument("--conditions", default="llm_scratch,llm_lpa,llm_lpa_oracle")
    ap.add_argument("--corrupt", default="", help="fraction[,kind[,size]] e.g. 0.3 or 0.3,gaussian_x,0.05")
    ap.add_argument("--pair", default="three_link")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", default="", help="append raw per-run results to this file")
    ap.add_argument("--sigma", type=float, default=BABBLING["sigma"], help="babbling noise of target and source")
    ap.add_argument("--source-model", default="wnn", help="the source's model (ten_link.yaml: llm)")
    ap.add_argument("--answer-params", default="", help="key=value,...: the answers' model parameters (answer_params)")
    ap.add_argument("--also-answer-params", default="",
                    help="key=value,...: also evaluate answers with these parameters on top of --answer-params, "
                    "on the same runs (a second table; cpu_s then includes both sets of answers)")
    ap.add_argument("--method", default="lpa", choices=("lpa", "displacement"),
                    help="the mapping of the transfer conditions (support filters need lpa)")
    ap.add_argument("--mapping-params", default="", help="key=value,...: the mapping's parameters (e.g. restarts=0)")
    ap.add_argument("--params", default="", help="key=value,...: the target model's parameters (e.g. degree=2)")
    a = ap.parse_args(argv)
    corruption = None
    if a.corrupt:
        p = a.corrupt.split(",")
        corruption = (float(p[0]), p[1] if len(p) > 1 else "gaussian_x", float(p[2]) if len(p) > 2 else 0.05)
    seeds = seeds_arg(a.seeds)
    conds = a.conditions.split(",")
    for c in conds:
        check_condition(c)
    src_arm, target_arm = arms(a.pair)
    answer, params = key_values(a.answer_params, "--answer-params"), key_values(a.params, "--params")
    also = key_values(a.also_answer_params, "--also-answer-params")
    for c in conds:  # here, in one line, not as a broken worker pool after the sources are trained
        for flag, extra in (("--answer-params", answer), ("--also-answer-params", {**answer, **also})):
            check_model_params(parse(c)[0], target_arm, {**params, **extra}, f"{flag} for {c}")
    mapping = checked_mapping(a.method, key_values(a.mapping_params, "--mapping-params"))
    if a.method != "lpa":
        for c in conds:
            if any(t.startswith(("support", "resid=")) for t in parse(c)[2].replace(":", "+").split("+")):
                raise SystemExit(f"{c}: the support and residual filters need --method lpa")
    with ProcessPoolExecutor(a.jobs) as ex:  # pre-train sources once, before the runs
        list(ex.map(_source, [(a.pair, s, a.source_model, a.sigma) for s in seeds]))
    jobs = [(c, s, a.samples, a.every, a.at, corruption, a.pair, a.sigma, a.source_model, answer, params, a.method, mapping,
             also) for c in conds for s in seeds]
    with ProcessPoolExecutor(a.jobs) as ex:
        res = list(ex.map(run, jobs))
    if a.json:
        with open(a.json, "a") as f:
            for r in res:
                f.write(json.dumps({**r, "corrupt": a.corrupt}) + "\n")
    _table(a, conds, res, "rate")
    if also:
        print(f"the same runs, answered with {a.also_answer_params} as well:")
        _table(a, conds, res, "rate_also")
    return 0


def _table(a, conds, res, key: str) -> None:
    by = {c: [r for r in res if r["cond"] == c] for c in conds}
    base = by[conds[0]]
    samples = base[0]["samples"]
    print(f"pair {a.pair}, mapping {a.method}, seeds {a.seeds}, corruption {a.corrupt or 'none'}; reaching rate (mean; paired diff to {conds[0]} [95% CI])")
    print("condition".ljust(34) + "".join(f"{n:>22}" for n in samples))
    for c in conds:
        rows = by[c]
        line = c.ljust(34)
        for n in samples:
            vals = []
            for r in rows:
                if n in r["samples"]:
                    # the last evaluation at n (transfer rows have two at T_guided: before/after)
                    vals.append(r[key][len(r["samples"]) - 1 - r["samples"][::-1].index(n)])
            m = np.mean(vals)
            bv = []
            for r, b in zip(rows, base, strict=True):
                if n in r["samples"] and n in b["samples"]:
                    i = len(r["samples"]) - 1 - r["samples"][::-1].index(n)
                    ib = len(b["samples"]) - 1 - b["samples"][::-1].index(n)
                    bv.append(r[key][i] - b[key][ib])
            if c != conds[0] and len(bv) > 1 and np.std(bv) > 0:
                _, lo, hi = paired_ci(bv)
                line += f"{m:7.3f} {np.mean(bv):+.3f}[{lo:+.2f},{hi:+.2f}]"
            elif c != conds[0] and bv:
                line += f"{m:7.3f} {np.mean(bv):+.3f}{'':12}"
            else:
                line += f"{m:22.3f}"
        print(line)
        if "vet" in rows[0]:
            v = {k: int(np.sum([r['vet'][k] for r in rows])) for k in rows[0]["vet"]}
            vf = {k: int(np.sum([r['vet_final'][k] for r in rows])) for k in rows[0]["vet_final"]}
            print(f"{'':34}vetting at transfer: {v}; at the end: {vf}")
        if "support_kept" in rows[0]:
            print(f"{'':34}support kept {np.mean([r['support_kept'] for r in rows]):.3f}, bad among kept "
                  f"{np.mean([r['support_bad_kept'] for r in rows]):.3f} (all: {np.mean([r['share_bad'] for r in rows]):.3f})")
        if "rate_own" in rows[0]:  # the same runs' own samples alone (evaluated after the transfer)
            first = 1 if parse(c)[1] == "lpa" else 0  # a transfer's first evaluation is before it
            own = np.array([r["rate_own"][first:] for r in rows]).mean(axis=0)
            print(f"{'':34}own samples alone{', from T on' if first else ''}: " + " ".join(f"{v:.3f}" for v in own))
        print(f"{'':34}cpu {np.mean([r['cpu_s'] for r in rows]):.1f} s/run")


if __name__ == "__main__":
    sys.exit(main())
