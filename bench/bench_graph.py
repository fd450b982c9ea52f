"""Lockstep throughput through the ROS 2 graph (rclpy + Fast DDS), one run, one private domain.

  (a)  bare rclpy ping-pong: bench process (PingClient) <-> echo process (kin_bringup._pingpong),
       simulator message pattern (JointState command -> PointStamped + JointState reply, same stamp),
       kin_common.qos.COMMAND, SingleThreadedExecutor on both ends, one message in flight
  (b)  LockstepClient in the bench process <-> Kin simulator process (kinematic, three-link target)
  (c)  babbling: learner process (wnn, autostart, SQLite store) <-> simulator process; samples/s
       from the store's per-sample wall times, cross-checked against the latched `checkpoint`
  Extra rows (--variants, on by default, off with --quick) separate where the time goes:
  (a-ev) like (a) with rclpy's EventsExecutor (C++) at both ends
  (b-lc) LockstepClient in the bench process <-> the bare echo (client cost without the simulator)
  (c-np) like (c) with the learner's prefetch off (it searches ahead while the simulator works)

Every process gets ROS_DOMAIN_ID=<claimed>, ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST,
FASTDDS_BUILTIN_TRANSPORTS=UDPv4 (ROS_LOCALHOST_ONLY removed). Figures are printed, never asserted.
CPU: utime+stime from /proc/<pid>/stat over the measured window (bench process: os.times()).

    .venv/bin/python bench/bench_graph.py [--n 2000] [--samples 3000] [--quick] [--no-variants] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import sqlite3
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

ARM = ROOT / "configs/arms/three_link_target.yaml"
TICK = os.sysconf("SC_CLK_TCK")


# -- environment (set before rclpy is imported anywhere in this process) ------------------------
def graph_env(domain_id: int) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["FASTDDS_BUILTIN_TRANSPORTS"] = "UDPv4"
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["PYTHONUNBUFFERED"] = "1"
    src = str(ROOT / "src")
    env["PYTHONPATH"] = src + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def proc_cpu(pid: int | None) -> float:
    """utime + stime of a process (s); nan once it is gone."""
    if pid is None:
        return float("nan")
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / TICK  # fields 14, 15 of stat(5)
    except (OSError, IndexError, ValueError):
        return float("nan")


def self_cpu() -> float:
    t = os.times()
    return t.user + t.system


class CpuWindow:
    def __init__(self, procs: dict[str, int | None]):
        self.procs = procs
        self.t0 = {k: proc_cpu(p) for k, p in procs.items()}
        self.b0 = self_cpu()

    def stop(self) -> dict[str, float]:
        out = {"bench": self_cpu() - self.b0}
        out.update({k: proc_cpu(p) - self.t0[k] for k, p in self.procs.items()})
        return out


def _spin_until(executor, cond, timeout: float, what: str, procs=()) -> None:
    end = time.monotonic() + timeout
    next_check = 0.0
    while not cond():
        now = time.monotonic()
        if now >= next_check:  # waitpid every 0.5 s, not per message (it would cost the loop)
            next_check = now + 0.5
            for p in procs:
                p.check()
        if now > end:
            raise TimeoutError(f"{what}: not within {timeout:.0f} s")
        executor.spin_once(timeout_sec=0.05)


def _lat_stats(lat: list[float]) -> dict:
    s = sorted(lat)
    q = lambda f: s[min(len(s) - 1, int(f * len(s)))]  # noqa: E731
    return {"mean_us": statistics.fmean(s) * 1e6, "p50_us": q(0.5) * 1e6, "p99_us": q(0.99) * 1e6}


class Bench:
    def __init__(self, args, domain_id: int, workdir: Path):
        self.args, self.domain_id, self.workdir = args, domain_id, workdir
        self.env = graph_env(domain_id)
        self.procs: list = []
        self.rows: list[dict] = []
        self.notes: list[str] = []
        os.environ.update({k: self.env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE",
                                                    "FASTDDS_BUILTIN_TRANSPORTS")})
        os.environ.pop("ROS_LOCALHOST_ONLY", None)
        import rclpy
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions
        self.rclpy = rclpy
        self.context = Context()
        # Ctrl-C stays a plain KeyboardInterrupt in this process, so `finally` clean-up runs.
        rclpy.init(args=[], context=self.context, signal_handler_options=SignalHandlerOptions.NO)

    # -- processes -------------------------------------------------------------------------------
    def start_echo(self, executor: str = "single"):
        from kin_bringup.process import NodeProcess, ros_args
        p = NodeProcess(f"echo_{executor}", "kin_bringup._pingpong", ["--executor", executor, *ros_args()],
                        self.env, self.workdir / f"echo_{executor}.log").start()
        self.procs.append(p)
        return p

    def start(self, kind: str, **kw):
        from kin_bringup.process import start_node
        p = start_node(kind, env=self.env, log_dir=self.workdir, **kw)
        self.procs.append(p)
        return p

    def stop(self, p) -> None:
        p.stop(grace=3.0)
        if p in self.procs:
            self.procs.remove(p)

    def stop_all(self) -> None:
        from kin_bringup.process import stop_all
        stop_all(self.procs, grace=3.0)
        self.procs.clear()

    def executor(self, kind: str = "single"):
        from kin_bringup._pingpong import make_executor
        return make_executor(kind, self.context)

    # -- (a) bare ping-pong ------------------------------------------------------------------------
    def pingpong(self, label: str, executor_kind: str = "single") -> dict:
        from kin_bringup._pingpong import PingClient
        echo = self.start_echo(executor_kind)
        node = PingClient(context=self.context, name=f"ping_{executor_kind}")
        ex = self.executor(executor_kind)
        ex.add_node(node)
        try:
            _spin_until(ex, node.ready, 30.0, f"{label}: echo discovery", [echo])
            node.run(ex, self.args.warmup)
            cpu = CpuWindow({"peer": echo.pid})
            t0 = time.perf_counter()
            lat = node.run(ex, self.args.n)
            wall = time.perf_counter() - t0
            c = cpu.stop()
            return self._row(label, "round trips", self.args.n, wall, lat, c, resends=node.resends)
        finally:
            ex.remove_node(node)
            ex.shutdown()
            node.destroy_node()
            self.stop(echo)

    # -- (b) LockstepClient <-> simulator (or echo) ---------------------------------------------------
    def lockstep(self, label: str, peer: str) -> dict:
        import numpy as np
        from rclpy.node import Node

        from kin_common.lockstep import LockstepClient
        from kin_sim.arm import load_arm
        arm = load_arm(ARM)
        ns = f"/{peer}_b"
        if peer == "sim":
            proc = self.start("sim", name="sim_b", namespace=ns,
                              params={"arm": str(ARM), "mode": "kinematic"})
            node = Node("lockstep_bench", namespace=ns, context=self.context)
        else:
            from kin_bringup.process import NodeProcess, ros_args
            proc = NodeProcess("echo_lc", "kin_bringup._pingpong", ["--executor", "single", *ros_args(namespace=ns)],
                               self.env, self.workdir / "echo_lc.log").start()
            self.procs.append(proc)
            node = Node("lockstep_bench", namespace=ns, context=self.context)
        rng = np.random.default_rng(0)
        qs = arm.sample_q(rng, 4096)
        state = {"left": 0, "sent": 0.0, "lat": [], "i": 0, "failed": 0}

        def send():
            state["i"] += 1
            state["sent"] = time.perf_counter()
            client.send(qs[state["i"] % len(qs)])

        def done(tag, q, qr, x):
            state["lat"].append(time.perf_counter() - state["sent"])
            state["left"] -= 1
            if state["left"] > 0:
                send()

        def failed(tag, q):
            state["failed"] += 1
            if state["left"] > 0:
                send()

        client = LockstepClient(node, arm.dof, arm.joint_names, on_done=done, on_failed=failed,
                                timeout_s=0.5, retries=2)
        ex = self.executor("single")
        ex.add_node(node)

        def run(n):
            state["left"], state["lat"] = n, []
            send()
            _spin_until(ex, lambda: state["left"] <= 0, 120.0, f"{label}: {n} round trips", [proc])
            return state["lat"]
        try:
            _spin_until(ex, lambda: client.ready() and node.count_publishers(f"{ns}/joint_states") > 0
                        and node.count_publishers(f"{ns}/end_effector") > 0, 60.0, f"{label}: discovery", [proc])
            run(self.args.warmup)
            cpu = CpuWindow({"peer": proc.pid})
            t0 = time.perf_counter()
            lat = run(self.args.n)
            wall = time.perf_counter() - t0
            c = cpu.stop()
            return self._row(label, "round trips", self.args.n, wall, lat, c,
                             resends=client.counters["retries"], failed=state["failed"])
        finally:
            ex.remove_node(node)
            ex.shutdown()
            node.destroy_node()
            self.stop(proc)

    # -- (c) babbling through the graph -----------------------------------------------------------------
    def babbling(self, label: str, prefetch: bool = True) -> dict | None:
        from rclpy.node import Node
        from std_msgs.msg import UInt64

        from kin_common import qos
        tag = "c" if prefetch else "c_np"
        db = self.workdir / f"babble_{tag}.sqlite"  # its own store: a reused one would be resumed
        ns = f"/babble_{tag}"
        n = self.args.samples
        try:
            sim = self.start("sim", name=f"sim_{tag}", namespace=ns, params={"arm": str(ARM), "mode": "kinematic"})
            learner = self.start("learner", name=f"learner_{tag}", namespace=ns, params={
                "arm": str(ARM), "model": "wnn", "samples": n, "autostart": True, "store": str(db),
                "prefetch": prefetch})
        except Exception as e:  # noqa: BLE001 - report, do not crash the table
            self.notes.append(f"{label}: could not start the learner: {e}")
            return None
        node = Node("babble_watch", namespace=ns, context=self.context)
        got: list[tuple[float, int]] = []
        node.create_subscription(UInt64, "checkpoint", lambda m: got.append((time.time(), m.data)), qos.LATCHED)
        ex = self.executor("single")
        ex.add_node(node)
        cpu = None
        count_at_cpu0 = 0
        t_cpu0 = 0.0
        conn = None
        try:
            end = time.monotonic() + self.args.babble_timeout
            while not got:
                sim.check()
                learner.check()
                if time.monotonic() > end:
                    raise TimeoutError(f"no checkpoint within {self.args.babble_timeout:.0f} s")
                ex.spin_once(timeout_sec=0.05)
                if cpu is None and db.exists():
                    try:
                        conn = conn or sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1.0)
                        k = conn.execute("SELECT COUNT(*) FROM samples").fetchone()[0]
                    except sqlite3.Error:
                        k = 0
                    if k > 0:  # babbling has started: CPU from here (imports, discovery excluded)
                        cpu, count_at_cpu0, t_cpu0 = CpuWindow({"sim": sim.pid, "learner": learner.pid}), k, time.time()
            t_ck, ck = got[0]
            c = cpu.stop() if cpu else {}
            if conn is None:
                conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5.0)
            walls = [r[0] for r in conn.execute("SELECT wall FROM samples WHERE origin=0 ORDER BY idx")] or \
                    [r[0] for r in conn.execute("SELECT wall FROM samples ORDER BY idx")]
            conn.close()
            conn = None
        except (TimeoutError, Exception) as e:  # noqa: BLE001 - degrade gracefully
            tails = "\n".join(f"--- {p.name} ({p.log_path}):\n{p.tail(8)}" for p in (sim, learner))
            self.notes.append(f"{label}: babbling did not complete ({type(e).__name__}: {e}).\n{tails}")
            return None
        finally:
            if conn is not None:
                conn.close()
            ex.remove_node(node)
            ex.shutdown()
            node.destroy_node()
            self.stop(learner)
            self.stop(sim)
        m = len(walls)
        if m < 3:
            self.notes.append(f"{label}: only {m} samples in the store")
            return None
        skip = min(100, m // 10)  # first samples include the learner's first-command/discovery wait
        wall = walls[-1] - walls[skip]
        lat = [b - a for a, b in zip(walls[skip:-1], walls[skip + 1:], strict=True)]
        done = m - 1 - skip
        n_cpu = max(1, ck - count_at_cpu0)
        cpu_per = {k: v / n_cpu for k, v in c.items()}
        row = self._row(label, "samples", done, wall, lat, None, checkpoint=ck)
        row["cpu_ms_per"] = {k: v * 1e3 for k, v in cpu_per.items()}
        third = max(1, (m - skip) // 3)
        seg = lambda a, b: (b - a) / (walls[b] - walls[a]) if walls[b] > walls[a] else float("nan")  # noqa: E731
        row["rate_first_third"] = seg(skip, skip + third)
        row["rate_last_third"] = seg(m - 1 - third, m - 1)
        row["checkpoint_rate"] = (ck - count_at_cpu0) / (t_ck - t_cpu0) if cpu and t_ck > t_cpu0 else float("nan")
        return row

    def _row(self, label, unit, n, wall, lat, cpu, **extra) -> dict:
        row = {"case": label, "unit": unit, "n": n, "wall_s": wall, "rate": n / wall, **_lat_stats(lat), **extra}
        if cpu is not None:
            row["cpu_ms_per"] = {k: v / n * 1e3 for k, v in cpu.items()}
        self.rows.append(row)
        return row

    def close(self) -> None:
        try:
            self.stop_all()
        finally:
            if self.context.ok():
                self.context.try_shutdown()


def print_table(rows: list[dict], ref: float | None) -> None:
    print()
    hdr = f"{'case':<48} {'n':>6} {'rate/s':>9} {'÷(a)':>6} {'mean µs':>8} {'p50 µs':>8} {'p99 µs':>8}  CPU ms per item"
    print(hdr)
    print("-" * (len(hdr) + 20))
    for r in rows:
        ratio = f"{r['rate'] / ref:6.2f}" if ref else "     -"
        cpu = "  ".join(f"{k} {v:.3f}" for k, v in r.get("cpu_ms_per", {}).items())
        print(f"{r['case']:<48} {r['n']:>6} {r['rate']:>9.0f} {ratio} {r['mean_us']:>8.0f} {r['p50_us']:>8.0f} "
              f"{r['p99_us']:>8.0f}  {cpu}")
        if "rate_first_third" in r:
            print(f"{'':<48} {'':>6} first third {r['rate_first_third']:.0f}/s, last third {r['rate_last_third']:.0f}/s,"
                  f" checkpoint {r['checkpoint']} ({r['checkpoint_rate']:.0f}/s incl. start-up of the count)")


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="measured round trips for (a)/(b) (default 2000)")
    ap.add_argument("--warmup", type=int, default=None, help="warm-up round trips (default n/10, >= 50)")
    ap.add_argument("--samples", type=int, default=3000, help="learner samples for (c) (default 3000)")
    ap.add_argument("--quick", action="store_true", help="n=300, samples=600, no variant rows")
    ap.add_argument("--no-variants", action="store_true", help="skip the (a-ev)/(b-lc) rows")
    ap.add_argument("--babble-timeout", type=float, default=90.0, help="give (c) up after (s)")
    ap.add_argument("--json", type=Path, help="also write the rows as JSON")
    ap.add_argument("--keep-logs", action="store_true", help="keep the node logs (path printed)")
    args = ap.parse_args(argv)
    if args.quick:
        args.n, args.samples, args.no_variants = min(args.n, 300), min(args.samples, 600), True
    args.warmup = args.warmup if args.warmup is not None else max(50, args.n // 10)

    from kin_common.domains import claim_domain
    # SIGTERM -> KeyboardInterrupt, so a killed bench still stops its nodes and frees the domain.
    signal.signal(signal.SIGTERM, _raise_interrupt)
    signal.signal(signal.SIGINT, signal.default_int_handler)  # also when started with SIGINT ignored (`cmd &`)
    claim = claim_domain(int(os.environ.get("KIN_BENCH_DOMAIN", "60")))
    workdir = Path(tempfile.mkdtemp(prefix="kin-bench-graph-"))
    bench = None
    t_start = time.monotonic()
    ok = False
    try:
        print(f"domain {claim.domain_id}, discovery LOCALHOST, transport UDPv4, logs in {workdir}", flush=True)
        bench = Bench(args, claim.domain_id, workdir)
        plan = [("(a)  bare rclpy ping-pong, SingleThreadedExecutor", lambda lb: bench.pingpong(lb, "single")),
                ("(b)  LockstepClient <-> kin_sim (kinematic)", lambda lb: bench.lockstep(lb, "sim"))]
        if not args.no_variants:
            plan += [("(b-lc) LockstepClient <-> bare echo", lambda lb: bench.lockstep(lb, "echo")),
                     ("(a-ev) bare ping-pong, EventsExecutor both ends", lambda lb: bench.pingpong(lb, "events"))]
        plan.append(("(c)  babbling: learner <-> sim (wnn)", bench.babbling))
        if not args.no_variants:
            plan.append(("(c-np) babbling, learner prefetch off", lambda lb: bench.babbling(lb, prefetch=False)))
        # (a) again at the end: the spread of the two (a) rows is the machine's noise during the run.
        plan.append(("(a') bare rclpy ping-pong, repeated", lambda lb: bench.pingpong(lb, "single")))
        for label, fn in plan:
            print(f"  {label} ...", flush=True)
            try:
                fn(label)
            except KeyboardInterrupt:
                raise
            except Exception as e:  # noqa: BLE001 - one failed case does not lose the others
                bench.notes.append(f"{label}: failed: {type(e).__name__}: {e}")
        refs = [r["rate"] for r in bench.rows if r["case"].startswith(("(a) ", "(a')"))]
        ref = statistics.fmean(refs) if refs else None  # ÷(a) is relative to the mean of (a) and (a')
        print_table(bench.rows, ref)
        if not any(r["case"].startswith("(c)") for r in bench.rows):
            print("\n(c) not measured: the learner did not complete babbling (see note below).")
        for n in bench.notes:
            print(f"\nnote: {n}")
        print(f"\n÷(a) = rate / mean rate of (a) and (a'); items: round trips or samples"
              f"\ntotal {time.monotonic() - t_start:.0f} s; CPU per item: bench = this process, peer/sim/learner ="
              " node process (utime+stime over the measured window)")
        if args.json:
            args.json.write_text(json.dumps({"domain": claim.domain_id, "rows": bench.rows, "notes": bench.notes}, indent=2))
        ok = True
        return 0
    except KeyboardInterrupt:
        print("\ninterrupted; stopping nodes", file=sys.stderr)
        return 130
    finally:
        if bench is not None:
            bench.close()
        claim.release()
        if args.keep_logs or not ok:
            print(f"logs kept in {workdir}", file=sys.stderr)
        else:
            shutil.rmtree(workdir, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())
