"""Tiny experiments end to end: one with every node in this process, one through processes."""

import csv
import json
import os
import re

import pytest
import yaml

from kin_bringup.experiment import experiment_from_dict
from kin_bringup.orchestrator import Orchestrator
from kin_bringup.run import run_experiment
from kin_eval.results import load_summary

pytestmark = [pytest.mark.ros, pytest.mark.multiprocess]

TINY = {
    "name": "tiny",
    "target_arm": "configs/arms/makondo_target.yaml",
    "source_arm": "configs/arms/makondo_source.yaml",
    "samples": 200, "eval_every": 100, "runs": 1, "seed": 5, "parallel": 2,
    "grid": {"count": 25},
    "babbling": {"sigma": 0.2, "sigma_delta_ratio": 1.0},
    "source": {"samples": 300},
    "timeouts": {"startup_s": 60.0, "run_s": 120.0},
    "conditions": {
        "scratch": {"model": "wnn"},
        "lpa": {"model": "nswnn", "transfer": {"method": "lpa", "at": 60,
                                               "corruption": {"fraction": 0.2, "kind": "swap"}}},
    },
}


def test_tiny_experiment_in_process(graph_env, tmp_path):
    exp = experiment_from_dict(TINY, (tmp_path / "tiny.yaml").resolve())
    results = Orchestrator(exp, tmp_path / "out", in_process=True).run()
    assert sorted(r.spec.condition.name for r in results) == ["lpa", "scratch"]
    for r in results:
        assert r.error is None, r.error
        assert [e.samples for e in r.curve.evaluations] == [100, 200]
        assert 0.0 <= r.curve.evaluations[-1].reaching_rate <= 1.0
        # where the run's time went, phase by phase, adding up to its wall time
        assert list(r.phases) == ["own node", "start nodes", "graph up", "start call", "learning", "stop nodes"]
        assert all(v >= 0 for v in r.phases.values()) and 0 <= r.wall_time_s - sum(r.phases.values()) < 0.5
    rep = json.loads((tmp_path / "out" / "transfer" / "lpa_run00.json").read_text())
    assert rep["status"] == "done" and rep["pairs"] == 60 and rep["mapped_points"] == 300
    assert rep["corruption"]["corrupted_points"] == 60 and len(rep["corruption"]["corrupted_indices"]) == 60


def test_kin_run_through_processes_writes_the_results_folder(graph_env, tmp_path):
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(yaml.safe_dump(dict(TINY, runs=2)))
    out = tmp_path / "res"
    code = run_experiment(str(cfg), out=str(out))
    assert code == 0
    for f in ("summary.json", "curves.csv", "config.yaml", "grid.csv", "reaching_rate.png", "mean_error.png",
              "workspace.png", "transfer.json", "provenance.json", "report.html"):
        assert (out / f).is_file(), f
    s = load_summary(out)
    assert s["experiment"] == "tiny" and s["runs"] == 2 and s["threshold_m"] == 0.01
    assert s["provenance"]["kin"] and "paired" not in s["conditions"]["lpa"]  # TINY names no baseline
    for name in ("scratch", "lpa"):
        c = s["conditions"][name]
        assert c["samples"] == [100, 200]
        assert len(c["reaching_rate"]["per_run"]) == 2 and len(c["mean_error_m"]["mean"]) == 2
    rows = list(csv.DictReader((out / "curves.csv").open()))
    assert len(rows) == 2 * 2 * 2  # conditions x runs x evaluation points
    stores = sorted(p.name for p in (out / "samples").glob("*.db"))
    assert stores == ["lpa_run00.db", "lpa_run01.db", "scratch_run00.db", "scratch_run01.db"]
    t = json.loads((out / "transfer.json").read_text())
    assert t["transfers"] == 2 and 0 < t["share_within_0_01_m"]["mean"] <= 1
    # every node's log and parameter file is kept; no node process is left behind
    assert len(list((out / "logs").glob("*.log"))) >= 2 * (3 + 3) and len(list((out / "params").glob("*.yaml"))) >= 12
    me = os.getpid()
    for pid in os.listdir("/proc"):
        if pid.isdigit():
            try:
                with open(f"/proc/{pid}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            except OSError:
                continue
            assert ppid != me or int(pid) == me, f"leftover child process {pid}"


def test_a_node_that_dies_fails_its_run_with_its_name_and_log(graph_env, tmp_path):
    bad = dict(TINY, conditions={"broken": {"model": "wnn"}}, sim={"max_steps": 1})
    exp = experiment_from_dict(bad, (tmp_path / "b.yaml").resolve())
    exp.target_arm_path = tmp_path / "missing_arm.yaml"  # passes validation, then the nodes cannot load it
    results = Orchestrator(exp, tmp_path / "out").run()
    (r,) = results
    # the simulator, learner and evaluator all load the arm: whichever exits first is named
    assert r.error is not None and "missing_arm.yaml" in r.error, r.error
    assert re.search(r"node broken_run00_target_(sim|learner|evaluator) exited with code \d+; last log lines:", r.error), r.error


def test_a_condition_babbling_reaches_the_target_learner_only(tmp_path):
    cfg = dict(TINY, conditions={"curious": {"model": "wnn", "babbling": {"goals": "interest", "motor": 0.5}},
                                 "edge": {"model": "wnn", "babbling": {"goals": "frontier", "frontier_reach": 0.1}},
                                 "plain": {"model": "wnn"}})
    exp = experiment_from_dict(cfg, (tmp_path / "t.yaml").resolve())
    orch = Orchestrator(exp, tmp_path / "out")

    def babbling(cond):
        p = orch._learner_params(exp.target_arm_path, "wnn", {}, 10, 0, tmp_path / "s.db", "r", 0, 0,
                                 exp.babbling_of(cond) if cond else None)
        return p["babbling.goals"], p["babbling.motor"], p["babbling.motor_path"]
    assert babbling("curious") == ("interest", 0.5, "jump")
    assert babbling("edge") == ("frontier", 0.0, "jump")
    p = orch._learner_params(exp.target_arm_path, "wnn", {}, 10, 0, tmp_path / "s.db", "r", 0, 0, exp.babbling_of("edge"))
    assert p["babbling.frontier_reach"] == 0.1 and p["babbling.frontier_candidates"] == 8
    assert babbling("plain") == babbling(None) == ("uniform", 0.0, "jump")


def test_learners_prefetch_only_where_a_run_has_a_spare_core(monkeypatch, tmp_path):
    from kin_bringup import orchestrator
    from kin_bringup.orchestrator import learner_prefetch
    from kin_common.errors import ConfigError

    monkeypatch.setattr(orchestrator, "available_cores", lambda: 2)
    monkeypatch.delenv("KIN_PREFETCH", raising=False)

    def prefetch(parallel):
        orch = Orchestrator(experiment_from_dict(dict(TINY, parallel=parallel), (tmp_path / "t.yaml").resolve()),
                            tmp_path / "out")
        return orch._learner_params(orch.exp.target_arm_path, "wnn", {}, 10, 0, tmp_path / "s.db", "r", 0, 0)["prefetch"]
    assert prefetch(1) is True  # one run on two cores: the simulator's turn leaves a core idle
    assert prefetch(2) is False and prefetch(3) is False  # a run per core: CPU-bound
    assert learner_prefetch(1) is True  # what a sweep with a single run left to do gets
    monkeypatch.setenv("KIN_PREFETCH", "on")
    assert prefetch(2) is True
    monkeypatch.setenv("KIN_PREFETCH", "off")
    assert prefetch(1) is False
    monkeypatch.setenv("KIN_PREFETCH", "On")  # in any case
    assert prefetch(2) is True
    monkeypatch.setenv("KIN_PREFETCH", "")  # set but empty: the default
    assert prefetch(2) is False
    monkeypatch.setenv("KIN_PREFETCH", "Sometimes")
    with pytest.raises(ConfigError, match=r"KIN_PREFETCH: got 'Sometimes'; allowed: auto, on, off"):
        prefetch(1)


def test_a_bad_kin_prefetch_is_refused_before_waiting_for_a_claimed_folder(tmp_path, monkeypatch):
    """While another kin run holds the folder, the user hears about the typo, not about the wait."""
    from kin_bringup import run
    from kin_common.domains import claim_folder
    from kin_common.errors import ConfigError

    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(yaml.safe_dump(TINY))
    monkeypatch.setattr(run, "FOLDER_WAIT_S", 0.2)  # were the check after the claim: KinError, not ConfigError
    monkeypatch.setenv("KIN_PREFETCH", "yes")
    held = claim_folder(tmp_path / "out")
    try:
        with pytest.raises(ConfigError, match="KIN_PREFETCH"):
            run.run_experiment(str(cfg), out=str(tmp_path / "out"))
    finally:
        held.release()
    assert not (tmp_path / "out").exists()


def test_a_sweep_with_fewer_runs_than_workers_keeps_the_prefetch(graph_env, tmp_path, monkeypatch):
    """parallel counts the runs that could go side by side; with one run to do, one goes."""
    from kin_bringup import orchestrator

    monkeypatch.setattr(orchestrator, "available_cores", lambda: 2)
    monkeypatch.delenv("KIN_PREFETCH", raising=False)
    cfg = dict(TINY, samples=20, eval_every=20, parallel=2, conditions={"scratch": {"model": "wnn"}})
    exp = experiment_from_dict(cfg, (tmp_path / "t.yaml").resolve())
    (r,) = Orchestrator(exp, tmp_path / "out").run()
    assert r.error is None, r.error
    params = yaml.safe_load(next((tmp_path / "out" / "params").glob("*_learner.yaml")).read_text())
    assert params["/**"]["ros__parameters"]["prefetch"] is True


def test_a_trust_block_splits_between_the_transfer_node_and_the_target_learner():
    from kin_bringup.orchestrator import _trust_params

    p = _trust_params({"support_quantile": 0.05, "verify": 0.3, "probe_m": 0.01, "k": None})
    assert p == {"trust.enabled": True, "babbling.verify": 0.3, "trust.probe_m": 0.01, "trust.k": 0}
    assert _trust_params(None) == {}


def test_trusted_transfer_in_process_retires_what_the_checks_reject(graph_env, tmp_path):
    """transfer.trust end to end: the transfer node's support filter (reported) and the target
    learner's checks (retired rows noted in its store, restored with it)."""
    import numpy as np

    from kin_common import origins
    from kin_learner.store import SampleStore

    cfg = dict(TINY, conditions={"trusted": {"model": "llm", "transfer": {
        "method": "lpa", "at": 60, "corruption": {"fraction": 0.3, "kind": "gaussian_x", "size": 0.05},
        "trust": {"support_quantile": 0.05, "consistency_radius": 0.5, "verify": 0.5}}}})
    exp = experiment_from_dict(cfg, (tmp_path / "t.yaml").resolve())
    (r,) = Orchestrator(exp, tmp_path / "out", in_process=True).run()
    assert r.error is None, r.error
    rep = json.loads((tmp_path / "out" / "transfer" / "trusted_run00.json").read_text())
    assert rep["support"]["quantile"] == 0.05 and 0 < rep["support"]["kept"] <= rep["mapped_points"]
    assert rep["published_points"] == rep["support"]["kept"]
    with SampleStore(tmp_path / "out" / "samples" / "trusted_run00.db", run="trusted_run00", robot="target") as st:
        rows = st.load()
        retired = json.loads(st.note("retired") or "[]")
    transferred = np.flatnonzero(rows["origin"] == origins.TRANSFERRED)
    assert transferred.size == rep["published_points"]
    assert retired and set(retired) <= set(transferred.tolist())  # only transferred rows retire


def test_run_phases_add_each_stretch_to_its_phase():
    from kin_bringup.orchestrator import RunPhases
    clock = iter([10.0, 10.5, 12.0, 12.25, 13.0])
    p = RunPhases(clock=lambda: next(clock))  # starts at 10.0
    p.mark("a")
    p.mark("b")
    p.mark("a")  # a phase met again adds up
    p.mark("c")
    assert p == {"a": 0.5 + 0.25, "b": 1.5, "c": 0.75}
