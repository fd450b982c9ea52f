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


def test_cpu_seconds_counts_the_node_process_cpu_and_only_the_node(graph_env, tmp_path):
    import os
    import subprocess
    import sys
    import time

    from kin_bringup.process import NodeProcess, cpu_of_stat
    tick = 1 / os.sysconf("SC_CLK_TCK")
    # the parsing: fields 14 and 15, after a command name holding spaces and parentheses
    assert cpu_of_stat("42 (a b) (c)) S 1 2 3 4 5 6 7 8 9 10 250 50 0 0 20 0 1 0") == pytest.approx(300 * tick)
    with open("/proc/self/stat") as f:  # and it counts CPU: this process spins a little
        before = cpu_of_stat(f.read())
    t0 = time.process_time()
    while time.process_time() - t0 < 0.2:
        pass
    with open("/proc/self/stat") as f:
        assert cpu_of_stat(f.read()) >= before + 0.1

    node = NodeProcess("sleeper", "kin_bringup._ignore_sigint", [], dict(graph_env, KIN_READY_FILE=str(tmp_path / "ready")),
                       tmp_path / "s.log")
    assert node.cpu_seconds() is None  # not started
    node.start()
    try:
        deadline = time.monotonic() + 20
        while not (tmp_path / "ready").exists():
            assert time.monotonic() < deadline and node.alive(), node.tail()
            time.sleep(0.02)  # polling a file the child writes; no ROS executor to spin here
        cpu = node.cpu_seconds()
        assert cpu is not None and 0 <= cpu < 30  # the interpreter's start-up, then asleep
    finally:
        node.stop(grace=0.5)
    assert node.cpu_seconds() is None  # exited
    # a pid that is not the node (a host prefix that forks instead of exec'ing): unknown, not 0
    other = NodeProcess("wrapped", "kin_bringup._ignore_sigint", [], {}, tmp_path / "w.log")
    other.proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"], start_new_session=True)
    try:
        assert other.alive() and other.cpu_seconds() is None
    finally:
        other.stop(grace=0.5)
