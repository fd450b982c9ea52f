"""The simulator as a real OS process, started by the orchestrator's code path, over DDS."""

import os
from pathlib import Path

import numpy as np
import pytest

from kin_bringup.process import start_node
from kin_common.lockstep import LockstepClient
from kin_sim.arm import load_arm

pytestmark = [pytest.mark.ros, pytest.mark.multiprocess]
ARM = str(Path("configs/arms/three_link_target.yaml").resolve())


def test_simulator_process_round_trip_and_clean_shutdown(graph_env, ros, tmp_path):
    sim = start_node("sim", env=graph_env, log_dir=tmp_path, namespace="/target", params={"arm": ARM})
    try:
        arm = load_arm(ARM)
        client = ros.node("client")
        done = []
        lock = LockstepClient(client, arm.dof, arm.joint_names, prefix="/target",
                              on_done=lambda tag, q, qr, x: done.append((q, x)))
        assert ros.spin_until(lock.ready, timeout=20.0), sim.tail()
        for q in arm.sample_q(np.random.default_rng(0), 25):
            lock.send(q)
        assert ros.spin_until(lambda: len(done) == 25, timeout=10.0), sim.tail()
        for q, x in done:
            assert np.allclose(x, arm.fk(q), atol=1e-6)
    finally:
        code = sim.stop(grace=5.0)
    assert code == 0, sim.tail()  # SIGINT is a clean shutdown, not a crash
    with pytest.raises(ProcessLookupError):
        os.kill(sim.pid, 0)


def test_bad_parameter_is_one_line_exit_2(graph_env, tmp_path):
    sim = start_node("sim", env=graph_env, log_dir=tmp_path, namespace="/x", params={"mode": "warp"})
    code = sim.proc.wait(timeout=30)
    log = sim.tail()
    assert code == 2, log
    assert "mode" in log and "kinematic" in log and "Traceback" not in log


def test_stop_escalates_when_sigint_is_ignored(graph_env, tmp_path):
    from kin_bringup.process import NodeProcess
    stubborn = NodeProcess("stubborn", "kin_bringup._ignore_sigint", [], graph_env, tmp_path / "s.log")
    # A child that ignores SIGINT must still be gone after stop(): SIGTERM follows the grace.
    (tmp_path / "ready").unlink(missing_ok=True)
    stubborn.env = dict(graph_env, KIN_READY_FILE=str(tmp_path / "ready"))
    stubborn.start()
    import time
    deadline = time.monotonic() + 20
    while not (tmp_path / "ready").exists():
        assert time.monotonic() < deadline and stubborn.alive(), stubborn.tail()
        time.sleep(0.02)  # polling a file the child writes; no ROS executor to spin here
    code = stubborn.stop(grace=0.5)
    assert code != 0 and not stubborn.alive()


def test_cpu_seconds_counts_the_node_process_cpu(tmp_path):
    import subprocess
    import sys
    import time

    from kin_bringup.process import NodeProcess
    busy = NodeProcess("busy", "unused", [], {}, tmp_path / "b.log")
    assert busy.cpu_seconds() is None  # not started
    busy.proc = subprocess.Popen([sys.executable, "-c", "while True: pass"], start_new_session=True)
    try:
        deadline = time.monotonic() + 30
        while (busy.cpu_seconds() or 0.0) < 0.3:  # a spinning child accumulates CPU
            assert time.monotonic() < deadline, busy.cpu_seconds()
            time.sleep(0.05)
        first = busy.cpu_seconds()
        while busy.cpu_seconds() <= first:  # and keeps doing so
            assert time.monotonic() < deadline
            time.sleep(0.05)
    finally:
        busy.stop(grace=0.5)
    assert busy.cpu_seconds() is None  # exited
