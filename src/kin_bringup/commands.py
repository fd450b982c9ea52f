"""Verbs that run things: `kin run`, `kin plot`, `kin report`, `kin learn`, `kin bench`."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from kin_bringup.cli import Failed, command
from kin_common.errors import ConfigError

BENCHES = {"models": "bench_models.py", "graph": "bench_graph.py", "transfer": "bench_transfer.py",
           "accuracy": "eval_models.py", "fuzz": "bench_fuzz.py", "overhead": "run_overhead.py"}


def add_parsers(sub) -> None:
    p = command(sub, "run", _run, "run an experiment config through the node graph and write its results folder")
    p.add_argument("config", help="experiment YAML (configs/experiments/)")
    p.add_argument("--runs", type=int, help="runs per condition (overrides the config)")
    p.add_argument("--seed", type=int, help="seed of run 0 (run k uses seed + k)")
    p.add_argument("--samples", type=int, help="own samples per run (overrides the config)")
    p.add_argument("--parallel", type=int, help="runs side by side, each on its own ROS domain "
                   "(default: the config's `parallel`, else one per core, at most 16)")
    p.add_argument("--out", help="results folder (default results/<experiment name>)")
    p.add_argument("--resume", action="store_true",
                   help="keep the finished runs of the results folder (same config) and run only the rest")
    p.add_argument("--force", action="store_true", help="delete the results folder's contents and start afresh")

    p = command(sub, "plot", _plot, "redraw the plots of a results folder")
    p.add_argument("results", help="a results folder written by `kin run`")

    p = command(sub, "report", _report, "write RESULTS/report.html: one self-contained page (plots embedded)")
    p.add_argument("results", help="a results folder written by `kin run`")

    p = command(sub, "learn", _learn, "babble one arm through the node graph (simulator + learner processes)")
    p.add_argument("--arm", required=True, help="arm YAML")
    p.add_argument("--model", default="wnn", help="nn, wnn, nswnn or llm")
    p.add_argument("--samples", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--store", default=None, help="SQLite sample store (default results/learn/<arm>_<model>.db)")
    p.add_argument("--sigma", type=float, default=0.2, help="exploration noise std")
    p.add_argument("--sigma-delta-ratio", type=float, default=1.0, help="noise walk step / sigma")
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE", help="model parameter, e.g. k=5")

    p = command(sub, "bench", _bench, "run the benchmarks (printed figures)")
    p.add_argument("which", nargs="*", choices=[*BENCHES, []], default=[], help="which (default: models graph transfer)")
    p.add_argument("--quick", action="store_true", help="smaller sizes")


def _run(args) -> int:
    from kin_bringup.run import run_experiment

    return run_experiment(args.config, runs=args.runs, seed=args.seed, out=args.out, samples=args.samples,
                          parallel=args.parallel, resume=args.resume, force=args.force)


def _plot(args) -> int:
    from kin_eval.plots import plot_results

    d = Path(args.results)
    if not (d / "summary.json").is_file():
        raise ConfigError("results", str(d), "a results folder with a summary.json (written by kin run)")
    try:
        written = plot_results(d)
    except ValueError as e:  # a damaged summary.json or workspace.json: one line naming it
        raise ConfigError("results", str(d), f"a readable results folder ({e})") from None
    for p in written:
        print(p)
    return 0


def _report(args) -> int:
    from kin_eval.report import write_report

    d = Path(args.results)
    if not (d / "summary.json").is_file():
        raise ConfigError("results", str(d), "a results folder with a summary.json (written by kin run)")
    try:
        print(write_report(d))
    except ValueError as e:  # a damaged summary.json, config.yaml or transfer.json: one line naming it
        raise ConfigError("results", str(d), f"a readable results folder ({e})") from None
    return 0


def _parse_param(text: str):
    import yaml

    if "=" not in text:
        raise ConfigError("--param", text, "KEY=VALUE, e.g. k=5")
    k, v = text.split("=", 1)
    return k.strip(), yaml.safe_load(v)


def _learn(args) -> int:
    import numpy as np

    from kin_bringup.orchestrator import node_env, write_params
    from kin_bringup.process import start_node, stop_all
    from kin_common.domains import private_domain
    from kin_eval.grid import test_grid
    from kin_eval.metrics import evaluate
    from kin_learner.models import make_model
    from kin_learner.store import SampleStore
    from kin_sim.arm import load_arm

    arm_path = Path(args.arm).resolve()
    arm = load_arm(arm_path)
    params = dict(_parse_param(t) for t in args.param)
    # validated against the arm too (e.g. llm's k >= dof + 1), each value as its parameter's
    # type: rclpy's parameters are typed
    checked = make_model(args.model, arm.dof, arm.limits, **params).params()
    params = {k: checked[k] for k in params}
    if args.samples < 1:
        raise ConfigError("--samples", args.samples, "an int >= 1")
    store = Path(args.store or f"results/learn/{arm.name}_{args.model}.db").resolve()
    store.parent.mkdir(parents=True, exist_ok=True)
    for suffix in ("", "-wal", "-shm"):
        Path(f"{store}{suffix}").unlink(missing_ok=True)
    logs = store.parent / "logs"
    run_id = f"learn_{arm.name}_{args.model}"
    lp = {"arm": str(arm_path), "model": args.model, "samples": args.samples, "seed": args.seed,
          "store": str(store), "run_id": run_id, "autostart": True, "eval_every": 0,
          "babbling.sigma": args.sigma,
          "babbling.sigma_delta_ratio": args.sigma_delta_ratio}
    lp.update({f"{args.model}.{k}": v for k, v in params.items()})
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from std_msgs.msg import UInt64

    from kin_common import qos

    with private_domain() as claim:
        dom = claim.domain_id
        env = node_env(dom)
        procs = []
        ctx = Context()
        rclpy.init(context=ctx, domain_id=dom)
        node = Node("kin_learn", context=ctx)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        got: list[int] = []
        node.create_subscription(UInt64, "/arm/checkpoint", lambda m: got.append(int(m.data)), qos.LATCHED)
        t0 = time.monotonic()
        try:
            procs.append(start_node("sim", env=env, log_dir=logs, name="arm_sim", namespace="/arm",
                                    params={"arm": str(arm_path), "seed": args.seed}, keep_fds=(claim.fd,)))
            procs.append(start_node("learner", env=env, log_dir=logs, name="arm_learner", namespace="/arm",
                                    params_file=write_params(logs / "arm_learner.yaml", lp), keep_fds=(claim.fd,)))
            while not (got and got[-1] >= args.samples):
                for p in procs:
                    try:
                        p.check()
                    except Exception as e:
                        raise Failed(str(e)) from None
                executor.spin_once(timeout_sec=0.1)
            wall = time.monotonic() - t0
        finally:
            stop_all(procs)
            executor.shutdown()
            node.destroy_node()
            ctx.try_shutdown()
    with SampleStore(store, run=run_id, robot="arm") as s:
        rows = s.load()
    model = make_model(args.model, arm.dof, arm.limits, **params)
    model.update_batch(rows["q"], rows["x"], origin=rows["origin"])
    goals = test_grid(arm)
    ev = evaluate(goals, arm.fk(model.inverse_batch(goals)), len(rows["idx"]), args.model)
    span = rows["wall"][-1] - rows["wall"][0] if len(rows["wall"]) > 1 else float("nan")
    print(f"{arm.name}, {args.model}: {len(rows['idx'])} samples in {wall:.1f} s "
          f"({(len(rows['wall']) - 1) / span:.0f} samples/s while babbling); store {store}")
    print(f"test grid ({len(goals)} goals, analytic kinematics): mean error {ev.mean_error_m:.4f} m, "
          f"reaching rate {ev.reaching_rate:.3f} (< {ev.threshold_m} m)")
    return 0 if np.isfinite(ev.mean_error_m) else 1


def _bench(args) -> int:
    root = Path(__file__).resolve().parents[2] / "bench"
    if not root.is_dir():
        raise ConfigError("bench", str(root), "the bench/ folder of a Kin checkout (kin bench runs its scripts)")
    which = args.which or ["models", "graph", "transfer"]
    code = 0
    for name in which:
        script = root / BENCHES[name]
        print(f"== {name}: {script.name}", flush=True)
        cmd = [sys.executable, str(script)] + (["--quick"] if args.quick else [])
        code = max(code, subprocess.call(cmd))
    return code
