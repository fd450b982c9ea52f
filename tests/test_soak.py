"""Soak: one learner to 1e5 samples through the graph (simulator and learner processes), with
the learner's resident memory sampled along the way. Memory must grow no faster than the
sample database itself. KIN_SOAK_SAMPLES overrides the count (e.g. for a quick local run)."""

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from kin_bringup.orchestrator import write_params
from kin_bringup.process import start_node
from kin_common.memory import resident_bytes
from kin_learner.store import SampleStore

pytestmark = [pytest.mark.multiprocess, pytest.mark.slow]
ARM = str(Path("configs/arms/three_link_target.yaml").resolve())
SAMPLES = int(os.environ.get("KIN_SOAK_SAMPLES", "100000"))
# The issue asks that the learner grow no faster than its database. glibc's dynamic mmap
# threshold used to make it grow 2-4x faster (310-360 vs 90-160 B/sample): freed large buffers
# stayed resident as heap fragments; node processes now pin the threshold (kin_common.memory)
# and it grows like the bare database (84-117 vs 92-117 B/sample). The slack allows for an
# index merge in flight at one end of the window (a 1e5-point tree being built holds ~5 MB,
# ~100 B/sample over the window); the fixed bound catches any per-message leak.
SLACK_BYTES_PER_SAMPLE = 150
LEARNER_BYTES_PER_SAMPLE_MAX = 500


def count(db: Path) -> int:
    if not db.exists():
        return 0
    with SampleStore(db, run="soak", robot="arm") as s:
        return s.count()


def test_learner_memory_grows_no_faster_than_its_database(graph_env, tmp_path):
    db = tmp_path / "soak.db"
    sim = start_node("sim", env=graph_env, log_dir=tmp_path, namespace="/arm", params={"arm": ARM})
    learner = start_node("learner", env=graph_env, log_dir=tmp_path, namespace="/arm", params_file=write_params(
        tmp_path / "l.yaml", {"arm": ARM, "model": "wnn", "samples": SAMPLES, "store": str(db), "run_id": "soak",
                              "autostart": True, "babbling.sigma": 0.2, "babbling.sigma_delta_ratio": 1.0}))
    # The reference: the same database and store filled in a bare interpreter (no ROS), its RSS
    # sampled the same way; "the database itself" is whatever that grows by. It runs beside the
    # graph (which keeps about one of the two cores busy), not after it: RSS does not depend on
    # the speed, and it takes the soak from ~350 s to ~250 s.
    probe = None
    points = []  # (samples, rss bytes, seconds)
    t0 = time.monotonic()
    try:
        probe = subprocess.Popen([sys.executable, "-m", "kin_learner._memprobe", ARM, str(SAMPLES),
                                  str(max(1, SAMPLES // 50))], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = t0 + max(600.0, SAMPLES / 100)
        n = 0
        while n < SAMPLES:
            assert time.monotonic() < deadline, f"stalled at {n} samples\n{learner.tail()}"
            learner.check()
            sim.check()
            rss = resident_bytes(learner.pid)  # before the count: a point with n < SAMPLES is one taken
            n = count(db)                      # before the end-of-run snapshot (see growth below)
            points.append((n, rss, time.monotonic() - t0))
            time.sleep(0.5)  # sampling period of the memory probe, not a synchronisation
        rss = resident_bytes(learner.pid)
        points.append((count(db), rss, time.monotonic() - t0))
        learner.stop()  # measured: free the core for the reference
        sim.stop()
        out, err = probe.communicate(timeout=1200)
        assert probe.returncode == 0, err
    finally:
        learner.stop()
        sim.stop()
        if probe is not None and probe.poll() is None:
            probe.kill()
            probe.communicate()
    s, r, t = (np.array(v, dtype=float) for v in zip(*points, strict=True))
    ref = np.array([[float(v) for v in line.split()] for line in out.split("\n") if line.strip()])

    def growth(samples, rss):  # bytes per sample over the second half (past start-up and early doublings)
        half = samples >= samples[-1] / 2
        return (rss[-1] - rss[half][0]) / max(1.0, samples[-1] - samples[half][0])

    # While babbling: on reaching SAMPLES the learner publishes its whole database once on the
    # latched `database` topic, and the DDS writer keeps that serialized copy for late joiners
    # (~53 B per sample held: a one-off step that the slope over the second half would read as
    # another ~100 B/sample). The bare database publishes nothing, so it is left out here.
    babbling = s < SAMPLES
    learner_bps, db_bps = growth(s[babbling], r[babbling]), growth(ref[:, 0], ref[:, 1])
    print(f"\nsoak: {int(s[-1])} samples through the graph in {t[-1]:.0f} s ({s[-1] / t[-1]:.0f}/s); learner RSS "
          f"{r[0] / 2**20:.0f} -> {r[-1] / 2**20:.0f} MiB; second half: learner {learner_bps:.0f} B/sample, "
          f"bare database + store {db_bps:.0f} B/sample")
    assert s[-1] == SAMPLES
    assert learner_bps <= LEARNER_BYTES_PER_SAMPLE_MAX, (learner_bps, db_bps)
    assert learner_bps <= db_bps + SLACK_BYTES_PER_SAMPLE, (learner_bps, db_bps)
