"""Benchmark of the sensorimotor database backends (figures are printed, never asserted).

    python bench/bench_models.py [--sizes 1e3,1e4,1e5,1e6] [--quick]

Workload: a 3-DOF planar arm (links 0.5, 0.25, 0.5; joints uniform in [-pi/2, pi/2] x
[0, pi/2] x [-pi/2, pi/2]), task space = the 2-D end-effector position from forward kinematics.
An inverse-style query is nearest_x(goal, k=1) followed by nearest_q(q of that hit, k=3).

Backends, in the same run:
  ours     SampleDatabase (forest index, background merges)
  brute    BruteForceDatabase (numpy scan per query)
  rebuild  scipy cKDTree (x and q) rebuilt from scratch after every insert (the naive way)

Columns: median / p99 single inverse query (us), batched inverse query for 100 goals (us per
goal), amortised insert (us), worst single insert+query while growing (ms), resident memory per
sample (bytes, RSS delta of a fresh subprocess that fills the backend, so C++ tree memory counts).
For ours, a second median is taken over the queries of the last tenth of the growth (merges
in flight, every layout the index passes through), and the steps over 5 ms while growing are
set beside a noise floor: the same query loop with no inserts, run as long, in the same
process. The process runs with a node's settings (gc.freeze() after start-up, malloc's mmap
threshold pinned and arenas capped; kin_common.runner), the memory children too.
Where a baseline is too slow to run on every insert or query at a size, it is measured on a
limited number of steps; the count is printed in brackets.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import subprocess
import sys
import time

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src"))
from kin_common.memory import node_allocator_settings, resident_bytes  # noqa: E402
from kin_learner.database import BruteForceDatabase, SampleDatabase  # noqa: E402

LINKS = np.array([0.5, 0.25, 0.5])
LO = np.array([-np.pi / 2, 0.0, -np.pi / 2])
HI = np.array([np.pi / 2, np.pi / 2, np.pi / 2])
BACKENDS = ("ours", "brute", "rebuild")


def fk(Q: np.ndarray) -> np.ndarray:
    a = np.cumsum(Q, axis=1)
    return np.stack([(LINKS * np.cos(a)).sum(1), (LINKS * np.sin(a)).sum(1)], axis=1)


def samples(n: int, seed: int):
    Q = LO + (HI - LO) * np.random.default_rng(seed).random((n, 3))
    return Q, fk(Q)


class Rebuild:
    """The naive baseline: one cKDTree per space, rebuilt from scratch after every insert."""

    def __init__(self):
        self.q, self.x = np.empty((0, 3)), np.empty((0, 2))
        self.tq = self.tx = None

    def add_batch(self, q, x):
        self.q, self.x = np.vstack([self.q, q]), np.vstack([self.x, x])
        self.tq, self.tx = cKDTree(self.q), cKDTree(self.x)

    def add(self, q, x):
        self.add_batch(np.asarray(q)[None], np.asarray(x)[None])

    def inverse(self, g):
        _, i = self.tx.query(g, 1)
        return self.tq.query(self.q[i], 3)

    def inverse_batch(self, G):
        _, i = self.tx.query(G, 1)
        return self.tq.query(self.q[i], 3)


def make(backend: str):
    if backend == "ours":
        return SampleDatabase(3, 2)
    if backend == "brute":
        return BruteForceDatabase(3, 2)
    return Rebuild()


def inverse(db, g):
    if isinstance(db, Rebuild):
        return db.inverse(g)
    _, i = db.nearest_x(g, 1)
    return db.nearest_q(db.q[i[0]], 3)


def inverse_batch(db, G):
    if isinstance(db, Rebuild):
        return db.inverse_batch(G)
    _, i = db.nearest_x_batch(G, 1)
    return db.nearest_q_batch(db.q[i[:, 0]], 3)


def fill(db, Q, X, chunk=1000):
    for s in range(0, len(Q), chunk):
        db.add_batch(Q[s : s + chunk], X[s : s + chunk])
    if hasattr(db, "wait_idle"):
        db.wait_idle()


SLOW_S = 5e-3  # the worst-case target


def noise_floor(db, goals, duration_s: float) -> tuple[float, int, int]:
    """Worst step and steps over SLOW_S of the same query loop with no inserts (so no merges,
    no growth) for as long as the growth loop ran: what the process and the machine alone
    cost. On a shared VM the main thread stalls for 5-50 ms a few times a minute whatever it
    runs (measured: a bare loop with its only other thread asleep), so the worst step of a
    long run is bounded below by this floor, not by the database."""
    worst, slow, j = 0.0, 0, 0
    end = time.perf_counter() + max(1.0, duration_s)
    while True:
        t0 = time.perf_counter()
        inverse(db, goals[j % 2000])
        t2 = time.perf_counter()
        worst = max(worst, t2 - t0)
        slow += t2 - t0 > SLOW_S
        j += 1
        if t2 > end:
            return worst * 1e3, slow, j


def measure(backend: str, n: int, quick: bool) -> dict:
    Q, X = samples(n, seed=1)
    goals = fk(samples(2000, seed=2)[0])
    out = {}
    # -- growth: amortised insert, and worst insert+query step --------------------------------
    db = make(backend)
    if backend == "ours":
        grow = n if not quick else min(n, 20000)
        fill(db, Q[: n - grow], X[: n - grow])
        worst, t_ins, slow = 0.0, 0.0, 0
        tq = np.empty(grow)  # the query part of each step
        t_grow = time.perf_counter()
        for j in range(n - grow, n):
            t0 = time.perf_counter()
            db.add(Q[j], X[j])
            t1 = time.perf_counter()
            inverse(db, goals[j % 2000])
            t2 = time.perf_counter()
            t_ins += t1 - t0
            tq[j - (n - grow)] = t2 - t1
            worst = max(worst, t2 - t0)
            slow += t2 - t0 > SLOW_S
        t_grow = time.perf_counter() - t_grow
        out["insert_us"] = t_ins / grow * 1e6
        # over the last tenth of the growth: every layout the index passes through near size n,
        # merges in flight included (the median below is taken on the settled database)
        out["grow_median_us"] = float(np.median(tq[-max(1, grow // 10):])) * 1e6
        out["worst_ms"], out["worst_n"], out["slow"] = worst * 1e3, grow, slow
        db.wait_idle()
        out["floor_ms"], out["floor_slow"], out["floor_n"] = noise_floor(db, goals, t_grow)
    else:
        t0 = time.perf_counter()
        if backend == "brute":
            for j in range(n):
                db.add(Q[j], X[j])
            out["insert_us"] = (time.perf_counter() - t0) / n * 1e6
            steps = min(200, n) if n <= 1e4 else (50 if n <= 1e5 else 5)
        else:  # rebuild: building tree by tree is quadratic; fill, then time a few inserts
            fill(db, Q[:-1], X[:-1], chunk=max(1, n))
            steps = min(200, n) if n <= 1e4 else (20 if n <= 1e5 else 3)
        worst, t_ins = 0.0, 0.0
        for j in range(steps):
            g = goals[j]
            t1 = time.perf_counter()
            db.add(Q[-1], X[-1])
            t2 = time.perf_counter()
            inverse(db, g)
            t_ins += t2 - t1
            worst = max(worst, time.perf_counter() - t1)
        if backend == "rebuild":
            out["insert_us"] = t_ins / steps * 1e6
        out["worst_ms"], out["worst_n"] = worst * 1e3, steps
    # -- single and batched queries on the grown database -------------------------------------
    nq = 2000 if backend != "brute" else (2000 if n <= 1e4 else (200 if n <= 1e5 else 30))
    if quick:
        nq = min(nq, 500)
    ts = np.empty(nq)
    for j in range(nq):
        t0 = time.perf_counter_ns()
        inverse(db, goals[j])
        ts[j] = time.perf_counter_ns() - t0
    out["median_us"], out["p99_us"], out["nq"] = np.median(ts) / 1e3, np.percentile(ts, 99) / 1e3, nq
    reps = 20 if backend != "brute" or n <= 1e4 else 1
    t0 = time.perf_counter()
    for r in range(reps):
        inverse_batch(db, goals[(r * 100) % 1900 : (r * 100) % 1900 + 100])
    out["batch_us"] = (time.perf_counter() - t0) / reps / 100 * 1e6
    if hasattr(db, "close"):
        db.close()
    return out


def memory(backend: str, n: int) -> float:
    """Bytes per sample: RSS growth of a fresh process while filling the backend."""
    cmd = [sys.executable, os.path.abspath(__file__), "--memory-child", backend, str(n)]
    res = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return float(res.stdout.strip().splitlines()[-1])


def _mem(backend: str, n: int) -> float:
    Q, X = samples(n, seed=1)
    gc.collect()
    before = resident_bytes()
    db = make(backend)
    fill(db, Q, X, chunk=1000 if backend != "rebuild" else n)
    gc.collect()
    return (resident_bytes() - before) / n


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default=None, help="comma-separated sizes, e.g. 1e3,1e4 (default 1e3..1e6)")
    ap.add_argument("--quick", action="store_true", help="small sizes and fewer steps (~30 s)")
    ap.add_argument("--json", action="store_true", help="also print the raw figures as JSON")
    ap.add_argument("--memory-child", nargs=2, metavar=("BACKEND", "N"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    # the process settings of a node (kin_common.runner.run_node): malloc's mmap threshold
    # pinned and its arenas capped, start-up objects frozen out of the collector
    node_allocator_settings()
    if a.memory_child:
        print(_mem(a.memory_child[0], int(a.memory_child[1])))
        return
    gc.collect()
    gc.freeze()
    sizes = [int(float(s)) for s in (a.sizes or ("1e3,1e4,1e5" if a.quick else "1e3,1e4,1e5,1e6")).split(",")]
    print(f"# kin_learner database bench  (python {sys.version.split()[0]}, numpy {np.__version__}, "
          f"{os.cpu_count()} cpus, load {os.getloadavg()[0]:.1f}){'  --quick' if a.quick else ''}")
    print("# inverse query = nearest_x(k=1) + nearest_q(k=3); [m] = measured on m steps/queries only")
    hdr = (f"{'size':>8} {'backend':>8} | {'median us':>9} {'p99 us':>9} [n] | {'batch us/goal':>13} | "
           f"{'insert us':>9} | {'worst ins+q ms':>14} [steps] | {'bytes/sample':>12}")
    print(hdr)
    print("-" * len(hdr))
    raw = {}
    t_start = time.perf_counter()
    for n in sizes:
        res = {}
        for b in BACKENDS:
            res[b] = measure(b, n, a.quick)
            res[b]["bytes"] = memory(b, n) if not (a.quick and n > 1e5) else float("nan")
            r = res[b]
            print(f"{n:>8} {b:>8} | {r['median_us']:>9.1f} {r['p99_us']:>9.1f} [{r['nq']}] | {r['batch_us']:>13.2f} | "
                  f"{r['insert_us']:>9.2f} | {r['worst_ms']:>14.2f} [{r['worst_n']}] | {r['bytes']:>12.0f}", flush=True)
            if "floor_ms" in r:
                print(f"{'':>8} {'':>8}   median query over the last tenth of the growth: {r['grow_median_us']:.1f} us")
                print(f"{'':>8} {'':>8}   steps over {SLOW_S * 1e3:.0f} ms while growing: {r['slow']} of {r['worst_n']}; "
                      f"noise floor (same queries, no inserts, as long): worst {r['floor_ms']:.2f} ms, "
                      f"{r['floor_slow']} of {r['floor_n']} over {SLOW_S * 1e3:.0f} ms", flush=True)
        o = res["ours"]
        for b in ("brute", "rebuild"):
            r = res[b]
            print(f"{'':>8} {'x ' + b:>8} | {r['median_us'] / o['median_us']:>8.1f}x {r['p99_us'] / o['p99_us']:>8.1f}x     | "
                  f"{r['batch_us'] / o['batch_us']:>12.1f}x | {r['insert_us'] / o['insert_us']:>8.1f}x | "
                  f"{r['worst_ms'] / o['worst_ms']:>13.1f}x          | {r['bytes'] / o['bytes']:>11.2f}x")
        raw[n] = res
    print(f"# ratios: baseline / ours (>1 means ours is faster or smaller). total {time.perf_counter() - t_start:.0f} s")
    print("# targets (ours): median <= 50 us, worst insert+query <= 5 ms up to 1e6, <= 200 bytes/sample")
    if a.json:
        print(json.dumps(raw))


if __name__ == "__main__":
    main()
