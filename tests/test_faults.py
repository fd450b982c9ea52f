"""Fault injection: processes that die, simulators that vanish and come back. Each test prints
its figure (samples lost, recovery time) for docs/reliability.md."""

import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter

from kin_bringup.experiment import experiment_from_dict
from kin_bringup.orchestrator import Orchestrator
from kin_common import qos
from kin_learner.node import LearnerNode
from kin_learner.store import SampleStore
from kin_sim.node import SimulatorNode

ARM = str(Path("configs/arms/two_link.yaml").resolve())


def P(**kw):
    return [Parameter(k, value=v) for k, v in kw.items()]


@pytest.mark.ros
def test_learner_notices_a_vanished_simulator_and_resumes_with_a_new_one(ros, tmp_path):
    sim = ros.add(SimulatorNode(context=ros.context, namespace="/arm", parameter_overrides=P(arm=ARM)))
    learner = ros.add(LearnerNode(context=ros.context, namespace="/arm", parameter_overrides=P(
        arm=ARM, samples=400, autostart=True, reply_timeout_s=0.2, retries=1, diagnostics_period=0.1)))
    diags = []
    ros.node("client").create_subscription(DiagnosticArray, "/diagnostics", diags.append, qos.EVENTS)
    assert ros.spin_until(lambda: learner.own_count >= 100, timeout=30)
    ros.executor.remove_node(sim)  # the simulator vanishes mid-babbling
    sim.close()
    sim.destroy_node()
    ros._nodes.remove(sim)
    t_kill, n_kill = time.monotonic(), learner.own_count
    assert ros.spin_until(lambda: learner.counters["sim_lost"] >= 1, timeout=10)
    noticed = time.monotonic() - t_kill

    def warned():
        return any(st.name == "/arm/learner" and st.level == b"\x01" for d in diags for st in d.status)
    assert ros.spin_until(warned, timeout=5)
    assert learner.own_count == n_kill  # nothing is invented while the simulator is away
    t_back = time.monotonic()
    ros.add(SimulatorNode(context=ros.context, namespace="/arm", parameter_overrides=P(arm=ARM)))
    assert ros.spin_until(lambda: learner.own_count > n_kill, timeout=10)
    resumed = time.monotonic() - t_back
    assert ros.spin_until(lambda: learner.state == "done", timeout=30)
    assert learner.own_count == 400 and np.all(np.isfinite(learner.model.database.x))
    print(f"\nsimulator lost at {n_kill} samples: noticed after {noticed:.2f} s "
          f"(bound: reply timeout 0.2 s x 2 tries + 0.05 s timer), resumed {resumed:.2f} s after a new one came up")
    assert noticed < 0.2 * 2 + 0.5


TINY = {
    "name": "faults", "target_arm": "configs/arms/two_link.yaml", "samples": 600, "eval_every": 100,
    "runs": 1, "seed": 2, "grid": {"count": 25}, "babbling": {"sigma": 0.2, "sigma_delta_ratio": 1.0},
    "timeouts": {"startup_s": 60.0, "run_s": 180.0, "reply_s": 0.5},
    "conditions": {"wnn": {"model": "wnn"}},
}


def run_tiny(tmp_path, **changes):
    exp = experiment_from_dict(dict(TINY, **changes), (tmp_path / "f.yaml").resolve())
    logs = []
    (res,) = Orchestrator(exp, tmp_path / "out", log=logs.append).run()
    return res, logs


def stored_rows(res):
    with SampleStore(res.store, run=res.spec.tag, robot="target") as s:
        return s.load()


@pytest.mark.multiprocess
@pytest.mark.slow
def test_sigkill_learner_mid_run_is_restarted_and_loses_nothing(graph_env, tmp_path):
    t0 = time.monotonic()
    n = 1200  # margin for the kill to land mid-run (see the simulator test below)
    res, logs = run_tiny(tmp_path, samples=n, on_node_death="restart",
                         faults=[{"kill": "learner", "robot": "target", "at_samples": 250}])
    assert res.error is None, res.error
    # A restart that never came up is killed and restarted again (the test below); any other
    # extra restart is a failure.
    wedged = sum("not in the graph within" in line for line in logs)
    assert res.restarts == ["/target/learner"] * (1 + wedged), logs
    assert [e.samples for e in res.curve.evaluations] == list(range(100, n + 1, 100))
    # The restarted learner announces the rows it restored, so coverage counts all of them.
    assert all(np.isfinite(e.coverage) for e in res.curve.evaluations), [e.coverage for e in res.curve.evaluations]
    rows = stored_rows(res)
    assert rows["idx"].tolist() == list(range(n))  # every sample once: none lost, none twice
    killed_at = next(line.split(" at ")[-1] for line in logs if "fault injection" in line)
    print(f"\nlearner SIGKILLed at {killed_at} (fault injection): restarted once; samples lost 0, "
          f"duplicated 0; curve complete ({n // 100}/{n // 100} points); run {time.monotonic() - t0:.1f} s")


@pytest.mark.multiprocess
@pytest.mark.slow
def test_a_restarted_node_that_never_comes_up_is_killed_and_restarted_again(graph_env, tmp_path, monkeypatch):
    # The first restart of the learner gives a process that lives but never becomes a node (as a
    # start wedged before its node exists would): `sh -c 'sleep 600'` in front of the command.
    from kin_bringup import orchestrator
    real, learner_starts = orchestrator.start_node, [0]

    def start_node(kind, **kw):
        if kind == "learner" and kw.get("namespace") == "/target":
            learner_starts[0] += 1
            if learner_starts[0] == 2:
                kw = dict(kw, prefix=["sh", "-c", "sleep 600", "--"])
        return real(kind, **kw)
    monkeypatch.setattr(orchestrator, "start_node", start_node)
    t0 = time.monotonic()
    n, startup = 800, 15.0
    res, logs = run_tiny(tmp_path, samples=n, on_node_death="restart",
                         timeouts=dict(TINY["timeouts"], startup_s=startup),
                         faults=[{"kill": "learner", "robot": "target", "at_samples": 250}])
    assert res.error is None, res.error
    assert res.restarts == ["/target/learner", "/target/learner"], logs
    assert any(f"not in the graph within {startup:.0f} s" in line for line in logs), logs
    assert [e.samples for e in res.curve.evaluations] == list(range(100, n + 1, 100))
    assert all(np.isfinite(e.coverage) for e in res.curve.evaluations), [e.coverage for e in res.curve.evaluations]
    assert stored_rows(res)["idx"].tolist() == list(range(n))
    print(f"\nrestarted learner wedged before its node existed: killed after {startup:.0f} s, restarted again; "
          f"{n} samples, none lost; run {time.monotonic() - t0:.1f} s")


@pytest.mark.multiprocess
@pytest.mark.slow
def test_sigkill_simulator_restarted_or_failing_per_config(graph_env, tmp_path):
    # 1500 samples: the kill at 200 must land well before the learner could finish on its own
    # (the orchestrator acts on evaluations it receives, up to a few hundred samples late).
    n, kill = 1500, [{"kill": "sim", "robot": "target", "at_samples": 200}]
    res, logs = run_tiny(tmp_path, samples=n, on_node_death="restart", faults=kill)
    assert res.error is None, res.error
    assert res.restarts == ["/target/sim"]
    assert [e.samples for e in res.curve.evaluations][-1] == n
    assert stored_rows(res)["idx"].tolist() == list(range(n))
    res2, _ = run_tiny(tmp_path / "b", samples=n, faults=kill)
    assert res2.error is not None and "target_sim" in res2.error and "exited with code -9" in res2.error
    print(f"\nsimulator SIGKILLed at 200 samples: with on_node_death=restart the run completes "
          f"({n} samples, none lost); with fail it fails naming the node")


def test_fault_config_is_validated(tmp_path):
    from kin_common.errors import ConfigError
    with pytest.raises(ConfigError) as e:
        experiment_from_dict(dict(TINY, faults=[{"kill": "everything", "at_samples": 3}]), tmp_path / "x.yaml")
    assert e.value.key == "faults[0].kill"
    with pytest.raises(ConfigError) as e:
        experiment_from_dict(dict(TINY, on_node_death="pray"), tmp_path / "x.yaml")
    assert e.value.key == "on_node_death"
