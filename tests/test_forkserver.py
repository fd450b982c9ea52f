"""Node processes forked from the pre-imported server (kin_bringup.forkserver): the same results
and stores as new interpreters, nothing of one run in another, and every way a fork can end
(its own exit, SIGKILL, the server's death, no server at all) reported like a Popen'd node's."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import time
from pathlib import Path

import pytest

from kin_bringup.experiment import experiment_from_dict
from kin_bringup.forkserver import ForkServer
from kin_bringup.orchestrator import Orchestrator, node_env
from kin_bringup.process import NodeProcess

pytestmark = [pytest.mark.ros, pytest.mark.multiprocess]

TINY = {
    "name": "forked",
    "target_arm": "configs/arms/makondo_target.yaml",
    "source_arm": "configs/arms/makondo_source.yaml",
    "samples": 200, "eval_every": 100, "runs": 2, "seed": 8, "parallel": 2,
    "grid": {"count": 25},
    "babbling": {"sigma": 0.2, "sigma_delta_ratio": 1.0},
    "source": {"samples": 300},
    "timeouts": {"startup_s": 60.0, "run_s": 120.0},
    "conditions": {
        "scratch": {"model": "llm"},
        "lpa": {"model": "wnn", "transfer": {"method": "lpa", "at": 60, "trust": {}}},
    },
}


def _rows(store: Path) -> list[tuple]:
    """A store's samples without their wall-clock column."""
    with sqlite3.connect(f"file:{store}?mode=ro", uri=True) as c:
        return c.execute("SELECT run, robot, idx, origin, q, x, added_at FROM samples ORDER BY robot, idx").fetchall()


def _sweep(tmp_path: Path, name: str, fork: bool):
    exp = experiment_from_dict(TINY, (tmp_path / "c.yaml").resolve())
    orch = Orchestrator(exp, tmp_path / name)
    orch.use_fork_server = fork
    results = orch.run()
    assert all(r.error is None for r in results), [r.error for r in results]
    return orch, {r.spec.tag: r for r in results}


def test_forked_nodes_give_the_results_and_stores_of_new_interpreters(graph_env, tmp_path):
    forked, a = _sweep(tmp_path, "forked", True)
    fresh, b = _sweep(tmp_path, "fresh", False)
    # every node of the forked sweep was a fork (source pre-training, source and target
    # robots, evaluator, transfer), none of the other
    assert forked.forked_nodes == 2 * 2 + 2 * 3 + 2 * 6 and fresh.forked_nodes == 0
    assert sorted(a) == sorted(b) == ["lpa_run00", "lpa_run01", "scratch_run00", "scratch_run01"]
    for tag in a:
        assert [e.to_dict() for e in a[tag].curve.evaluations] == [e.to_dict() for e in b[tag].curve.evaluations], tag
        assert _rows(a[tag].store) == _rows(b[tag].store), tag
        # nothing of another run: every row is this run's, and the own samples are exactly its count
        rows = _rows(a[tag].store)
        assert {r[0] for r in rows} == {tag}
        assert sum(1 for r in rows if r[1] == "target" and r[3] == 0) == TINY["samples"]
    for f in ("transfer/lpa_run00.json", "transfer/lpa_run01.json"):  # the same fit and mapped points
        reports = [json.loads((tmp_path / d / f).read_text()) for d in ("forked", "fresh")]
        for r in reports:
            for key in [k for k in r if k.endswith("_time_s")]:  # how long it took, not what it gave
                r.pop(key)
        assert reports[0] == reports[1], f
    assert forked.fork_server is None  # closed with the sweep
    # the evaluators' coverage cells came from the server's cache (the same cells: the
    # evaluations above carry their coverage)
    assert f"warmed {forked.exp.target_arm_path} in" in (tmp_path / "forked" / "logs" / "forkserver.log").read_text()
    for log in (tmp_path / "forked" / "logs").glob("*_*.log"):  # each node module ran once, as __main__
        assert "RuntimeWarning" not in log.read_text(), log


def _ready_node(server, tmp_path: Path, env: dict, name: str, keep_fds: tuple[int, ...] = ()) -> NodeProcess:
    ready = tmp_path / f"{name}.ready"
    node = NodeProcess(name, "kin_bringup._ignore_sigint", [], dict(env, KIN_READY_FILE=str(ready)),
                       tmp_path / f"{name}.log", keep_fds=keep_fds, server=server).start()
    deadline = time.monotonic() + 30
    while not ready.exists():
        assert time.monotonic() < deadline and node.alive(), node.tail()
        time.sleep(0.02)  # polling a file the child writes; no ROS executor to spin here
    return node


def _open_fds(pid: int) -> dict[int, str]:
    return {int(fd): os.readlink(f"/proc/{pid}/fd/{fd}") for fd in os.listdir(f"/proc/{pid}/fd")}


_SETTLE_PROBE = """
import gc, inspect, os, sys
import kin_learner.node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from kin_bringup import forkserver
if sys.argv[1] == "settle":
    forkserver._settle()
calls = []
real = os.path.realpath
os.path.realpath = lambda p, **kw: calls.append(p) or real(p, **kw)
inspect.getmodule(sys._getframe())  # what rclpy's logger does at a node's first log line
os.path.realpath = real
print(len(calls), type(JointState)._TYPE_SUPPORT is not None, type(Trigger)._TYPE_SUPPORT is not None,
      gc.get_freeze_count() > 0)
"""


@pytest.mark.parametrize("settle", [False, True])
def test_the_server_does_once_what_every_fork_would_do_first(settle):
    # Without it every node maps each loaded module's file at its first log line, loads its
    # message types' C support and collects every inherited object (0.34 s -> 0.08 s a learner).
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _SETTLE_PROBE, "settle" if settle else "no"], capture_output=True,
                         text=True, timeout=120, check=True).stdout.split()
    realpaths, joint_state, trigger, frozen = int(out[0]), *(w == "True" for w in out[1:])
    if settle:
        assert realpaths < 5 and joint_state and trigger and frozen, out
    else:
        assert realpaths > 100 and not (joint_state or trigger or frozen), out


def test_a_fork_ends_like_a_process_and_the_server_goes_on(graph_env, tmp_path):
    env = node_env(int(graph_env["ROS_DOMAIN_ID"]))
    server = ForkServer(env, tmp_path / "server.log")
    claim = os.open(tmp_path / "claim.lock", os.O_CREAT | os.O_RDWR)
    try:
        a = _ready_node(server, tmp_path, env, "a", keep_fds=(claim,))
        assert a.forked and a.proc.pid != server.proc.pid
        assert a.cpu_seconds() is not None
        # it holds its stdio, the lifeline (stdin) and its claim; nothing of the server's
        fds = _open_fds(a.proc.pid)
        assert fds[1] == fds[2] == str(tmp_path / "a.log") and fds[0].startswith("pipe:"), fds
        assert sorted(v for k, v in fds.items() if k > 2) == [str(tmp_path / "claim.lock")], fds
        # not kept by the server (under any descriptor number: a received one gets a new one)
        assert str(tmp_path / "claim.lock") not in _open_fds(server.proc.pid).values()
        a.kill()  # SIGKILL of its group, as fault injection does
        assert a.proc.returncode == -signal.SIGKILL and not a.alive()
        b = _ready_node(server, tmp_path, env, "b")  # the server forks on
        assert b.stop(grace=0.5) == -signal.SIGTERM  # ignores SIGINT: SIGTERM follows the grace
        # a node that needs another value of what a library reads at start: a new interpreter
        other = _ready_node(server, tmp_path, dict(env, OMP_NUM_THREADS="3"), "other")
        assert not other.forked
        other.stop(grace=0.5)
        c = _ready_node(server, tmp_path, env, "c")
    finally:
        os.close(claim)
        server.close()
    assert server.proc.returncode == 0
    deadline = time.monotonic() + 20  # c's lifeline ended with the server's: it stops
    while c.alive():
        assert time.monotonic() < deadline, "a forked node outlived close()"
        time.sleep(0.05)  # polling another process's state with a deadline
    c.stop(grace=0.5)


def test_nodes_of_a_dead_server_stop_and_a_node_without_one_starts_as_a_new_interpreter(graph_env, tmp_path):
    server = ForkServer(node_env(int(graph_env["ROS_DOMAIN_ID"])), tmp_path / "server.log")
    try:
        node = _ready_node(server, tmp_path, graph_env, "orphan")
        os.kill(server.proc.pid, signal.SIGKILL)  # its parent-death signal (SIGTERM) stops the node
        deadline = time.monotonic() + 20
        while node.alive():
            assert time.monotonic() < deadline, "the node outlived its server"
            time.sleep(0.05)  # polling another process's state with a deadline
        assert node.proc.returncode == -signal.SIGKILL  # its code is unknown without the server
        late = _ready_node(server, tmp_path, graph_env, "late")  # the server is gone: a new interpreter
        assert not late.forked and "kin_common.lifeline" in " ".join(late.proc.args)
        assert "fork server unavailable" in (tmp_path / "late.log").read_text()
        late.stop(grace=0.5)
    finally:
        server.close()
