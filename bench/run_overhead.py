"""Per-run overhead of an experiment run through the node graph (issue "Throughput": <= 0.5 s).

A sweep of tiny runs, one at a time (10 samples, one evaluation), through the real
orchestrator, fork server and node processes: what a run costs beyond its learning. Prints
each phase's median wall time (kin_bringup.orchestrator.RunPhases) and the overhead, i.e. a
run's wall time minus its "learning" phase (the babbling and the evaluation). The first run
is left out of the medians: it waits for the fork server's imports.

    .venv/bin/python bench/run_overhead.py [--arm two_link] [--runs 9] [--model wnn] [--sweeps 2] [--quick]
    kin bench overhead

Figures are printed, never asserted. The run's graph on a fresh ROS domain (discovery), the
node constructions and the start and stop handshakes are what the overhead holds.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from kin_bringup.experiment import experiment_from_dict  # noqa: E402
from kin_bringup.orchestrator import Orchestrator  # noqa: E402


def sweep(arm: str, runs: int, model: str, out: Path) -> tuple[list, Orchestrator]:
    exp = experiment_from_dict({
        "name": "run_overhead", "target_arm": str(ROOT / "configs/arms" / f"{arm}.yaml"), "samples": 10,
        "eval_every": 10, "runs": runs, "seed": 0, "parallel": 1, "grid": {"count": 100},
        "conditions": {model: {"model": model}},
    }, out / "run_overhead.yaml")
    orch = Orchestrator(exp, out, log=lambda *_: None)
    return orch.run(), orch


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arm", default="two_link", help="an arm of configs/arms (default two_link)")
    ap.add_argument("--runs", type=int, default=9, help="runs per sweep, the first left out (default 9)")
    ap.add_argument("--model", default="wnn")
    ap.add_argument("--sweeps", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="one sweep of 4 runs")
    args = ap.parse_args(argv)
    if args.quick:
        args.runs, args.sweeps = 4, 1
    if args.runs < 2:
        ap.error("--runs: at least 2 (the first run is left out)")
    if not (ROOT / "configs/arms" / f"{args.arm}.yaml").exists():
        ap.error(f"--arm: no configs/arms/{args.arm}.yaml")
    print(f"{args.sweeps} sweep(s) of {args.runs} runs of 10 samples, {args.model} on {args.arm}, one at a time; "
          f"fork server {'off' if os.environ.get('KIN_FORK_SERVER') == '0' else 'on'}")
    for k in range(args.sweeps):
        with tempfile.TemporaryDirectory(prefix="kin-overhead-") as tmp:
            t0 = time.monotonic()
            results, orch = sweep(args.arm, args.runs, args.model, Path(tmp))
            wall = time.monotonic() - t0
        failed = [r.error for r in results if r.error]
        if failed or len(results) < args.runs:
            why = failed[0] if failed else ("a DDS teardown hung" if orch.dds_hung else "the sweep was cut short")
            print(f"sweep {k + 1}: {len(results) - len(failed)} of {args.runs} runs finished: {why}")
            return 1
        kept = results[1:]
        names = list(kept[0].phases)
        med = {n: statistics.median(r.phases.get(n, 0.0) for r in kept) for n in names}
        overhead = statistics.median(r.wall_time_s - r.phases.get("learning", 0.0) for r in kept)
        print(f"sweep {k + 1} ({wall:.1f} s; first run {results[0].wall_time_s:.2f} s, left out): "
              f"run wall median {statistics.median(r.wall_time_s for r in kept):.3f} s, "
              f"overhead (wall - learning) median {overhead:.3f} s")
        print("  " + ", ".join(f"{n} {v:.3f}" for n, v in med.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
