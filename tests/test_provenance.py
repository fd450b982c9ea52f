"""Provenance (issue 15 item 4): provenance.json says which code, packages, middleware, machine
and command produced a results folder; config.yaml embeds the arm descriptions, so the folder
is understood and plotted without the arm files."""

from __future__ import annotations

import copy
import json
import shutil
import subprocess
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest
import yaml

from kin_bringup.experiment import experiment_from_dict, load_experiment
from kin_common import provenance as prov
from kin_common.errors import ConfigError
from kin_eval import plots
from kin_eval.metrics import Evaluation
from kin_eval.results import RunCurve, write_results
from kin_sim.arm import arm_from_dict, load_arm

ROOT = Path(__file__).resolve().parents[1]
needs_git = pytest.mark.skipif(shutil.which("git") is None, reason="git is not installed")


def git(cwd: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(cwd), "-c", "user.name=t", "-c", "user.email=t@t", *args],
                          capture_output=True, text=True, check=True).stdout.strip()


@needs_git
def test_git_state_of_a_checkout_clean_and_dirty(tmp_path):
    repo = tmp_path / "kin"
    repo.mkdir()
    git(repo, "init", "-q")
    (repo / "a.py").write_text("x = 1\n")
    git(repo, "add", "a.py")
    git(repo, "commit", "-q", "-m", "one")
    head = git(repo, "rev-parse", "HEAD")
    (repo / "untracked.txt").write_text("results, not code\n")
    assert prov.git_state(repo) == {"commit": head, "dirty": False, "dirty_files": []}
    (repo / "a.py").write_text("x = 2\n")
    assert prov.git_state(repo) == {"commit": head, "dirty": True, "dirty_files": ["a.py"]}


@needs_git
def test_not_a_git_checkout_gives_nulls(tmp_path):
    none = {"commit": None, "dirty": None, "dirty_files": None}
    assert prov.git_state(tmp_path) == none  # no repository at all
    repo = tmp_path / "other"
    (repo / "site-packages").mkdir(parents=True)
    git(repo, "init", "-q")
    # Kin installed inside somebody else's repository: that repository's commit is not Kin's
    assert prov.git_state(repo / "site-packages") == none
    git(repo, "commit", "-q", "--allow-empty", "-m", "x")
    assert prov.git_state(repo / "site-packages") == none


def test_no_git_program_gives_nulls(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))  # nothing to run there
    assert prov.git_state(ROOT) == {"commit": None, "dirty": None, "dirty_files": None}


def test_record_names_versions_middleware_machine_and_command(monkeypatch):
    monkeypatch.delenv("RMW_IMPLEMENTATION", raising=False)
    rec = prov.collect(["kin", "run", "x.yaml"])
    assert rec["kin"] == metadata.version("kin")
    assert rec["packages"]["numpy"] == np.__version__
    assert rec["packages"]["scipy"] == metadata.version("scipy")
    assert rec["packages"]["scikit-learn"] == metadata.version("scikit-learn")
    assert rec["packages"]["pybullet"] == metadata.version("pybullet")
    assert rec["packages"]["matplotlib"] == metadata.version("matplotlib")
    assert rec["packages"]["rclpy"] == metadata.version("ros-jazzy-rclpy")
    import rclpy

    assert rec["rmw"] == {"name": rclpy.get_rmw_implementation_identifier(), "from": "rclpy default"}
    assert rec["command"] == ["kin", "run", "x.yaml"]
    assert rec["host"] and rec["cores"]["total"] >= 1 and rec["date_utc"].endswith("+00:00")
    assert set(rec["git"]) == {"commit", "dirty", "dirty_files"}
    json.dumps(rec, allow_nan=False)
    monkeypatch.setenv("RMW_IMPLEMENTATION", "rmw_cyclonedds_cpp")
    assert prov.collect()["rmw"] == {"name": "rmw_cyclonedds_cpp", "from": "RMW_IMPLEMENTATION"}


def test_record_names_the_cpu_and_the_kernels_numpy_and_blas_chose(monkeypatch):
    """Goal babbling with llm can part at a last-bit difference, so the record says which
    kernels ran (docs/results.md section 1)."""
    from threadpoolctl import threadpool_info

    monkeypatch.setenv("OPENBLAS_CORETYPE", "Haswell")
    monkeypatch.delenv("NPY_DISABLE_CPU_FEATURES", raising=False)
    cpu = prov.collect()["cpu"]
    assert cpu["model"] is None or isinstance(cpu["model"], str)  # None where the OS does not say
    assert cpu["env"] == {"OPENBLAS_CORETYPE": "Haswell", "NPY_DISABLE_CPU_FEATURES": None, "NPY_ENABLE_CPU_FEATURES": None}
    blas = [lib for lib in threadpool_info() if lib.get("user_api") == "blas"]
    assert blas and all(lib["internal_api"] in [b["internal_api"] for b in cpu["blas"]] for lib in blas)
    for b in cpu["blas"]:  # OpenBLAS names the kernels it chose (e.g. Haswell); MKL and others need not
        assert b["internal_api"] != "openblas" or b["architecture"]
    assert isinstance(cpu["numpy_simd"], list)  # what numpy dispatches to here (empty: baseline only)
    json.dumps(cpu, allow_nan=False)


def test_missing_package_is_null():
    assert prov.package_version("no-such-distribution-kin-test") is None
    assert prov.package_version("no-such-distribution-kin-test", "numpy") == np.__version__


def test_written_records_and_a_resume_keeps_the_earlier_ones(tmp_path):
    first = dict(prov.collect(["kin", "run", "a"]), date_utc="2026-01-01T00:00:00+00:00")
    prov.write_provenance(tmp_path, first)
    assert prov.load_provenance(tmp_path) == first
    second = prov.collect(["kin", "run", "a", "--resume"])
    prov.write_provenance(tmp_path, second, keep_earlier=True)
    back = prov.load_provenance(tmp_path)
    assert back["command"][-1] == "--resume" and back["earlier"] == [first]
    prov.write_provenance(tmp_path, second)  # a fresh run does not carry old records
    assert "earlier" not in prov.load_provenance(tmp_path)
    short = prov.short_provenance(back)
    assert short["git_commit"] == back["git"]["commit"] and short["file"] == "provenance.json"
    assert prov.load_provenance(tmp_path / "nowhere") is None


# -- the resolved config embeds the arms -----------------------------------------------------

def experiment_with_copied_arms(tmp_path: Path):
    arms = tmp_path / "arms"
    arms.mkdir()
    for name in ("three_link_target", "three_link_source"):
        shutil.copy(ROOT / "configs" / "arms" / f"{name}.yaml", arms / f"{name}.yaml")
    cfg = {"name": "t", "target_arm": str(arms / "three_link_target.yaml"),
           "source_arm": str(arms / "three_link_source.yaml"), "samples": 300,
           "conditions": {"a": {"model": "wnn"}, "b": {"model": "wnn", "transfer": {"at": 100}}}}
    return cfg, arms


def test_resolved_config_holds_the_arm_descriptions_and_no_provenance(tmp_path):
    cfg, arms = experiment_with_copied_arms(tmp_path)
    r = experiment_from_dict(cfg, tmp_path / "x.yaml").resolved()
    assert r["arms"]["target"] == yaml.safe_load((arms / "three_link_target.yaml").read_text())
    assert r["arms"]["source"] == yaml.safe_load((arms / "three_link_source.yaml").read_text())
    assert r["target_arm"] == str(arms / "three_link_target.yaml")  # where it came from, kept as info
    assert not set(r) & {"provenance", "date_utc", "host", "git", "kin"}  # config.yaml says what to run, not who ran it
    text = yaml.safe_dump(r, sort_keys=False)
    shutil.rmtree(arms)
    back = yaml.safe_load(text)  # another machine: only config.yaml
    assert arm_from_dict(back["arms"]["target"]).to_dict() == load_arm(ROOT / "configs/arms/three_link_target.yaml").to_dict()


def test_config_yaml_runs_again_only_with_the_same_arms(tmp_path):
    cfg, arms = experiment_with_copied_arms(tmp_path)
    resolved = experiment_from_dict(cfg, tmp_path / "x.yaml").resolved()
    again = experiment_from_dict(copy.deepcopy(resolved), tmp_path / "config.yaml")
    assert again.resolved() == resolved
    target = arms / "three_link_target.yaml"
    target.write_text(target.read_text().replace("links: [0.5, 0.25, 0.5]", "links: [0.5, 0.25, 0.6]"))
    assert load_arm(target).links[2] == 0.6
    with pytest.raises(ConfigError) as e:
        experiment_from_dict(copy.deepcopy(resolved), tmp_path / "config.yaml")
    assert e.value.key == "arms.target" and "links" in str(e.value) and "\n" not in str(e.value)


def test_kin_plot_needs_only_the_folder(tmp_path):
    cfg, arms = experiment_with_copied_arms(tmp_path)
    exp = experiment_from_dict(cfg, tmp_path / "x.yaml")
    d = tmp_path / "results"
    d.mkdir()
    (d / "config.yaml").write_text(yaml.safe_dump(exp.resolved(), sort_keys=False))
    ev = Evaluation(samples=100, reaching_rate=0.5, mean_error_m=0.02, threshold_m=0.01, model="wnn")
    write_results(d, "t", [RunCurve("a", 0, 0, [ev]), RunCurve("b", 0, 0, [ev])], 1.0)
    plots.save_workspace_data(d, exp.target_arm, np.zeros((1, 2)), np.zeros((3, 2)), np.zeros(3, dtype=int))
    shutil.rmtree(arms)
    moved = tmp_path / "elsewhere"
    shutil.move(d, moved)
    from kin_bringup.cli import main as kin

    assert kin(["plot", str(moved)]) == 0
    assert (moved / plots.WORKSPACE_PNG).is_file() and (moved / plots.REACHING_RATE_PNG).is_file()


def test_kin_run_writes_provenance_before_the_runs_start(tmp_path, monkeypatch):
    """provenance.json exists as soon as the folder is prepared (a killed sweep still has it)."""
    from kin_bringup import run

    seen = {}

    class Stop(Exception):
        pass

    def orch_run(self, *a, **k):
        seen["provenance"] = json.loads((self.out / prov.PROVENANCE_FILE).read_text())
        raise Stop

    monkeypatch.setattr(run.Orchestrator, "run", orch_run)
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump({"name": "p", "target_arm": str(ROOT / "configs/arms/two_link.yaml"), "samples": 100,
                                   "conditions": {"a": {"model": "wnn"}}}))
    with pytest.raises(Stop):
        run.run_experiment(str(cfg), out=str(tmp_path / "out"))
    assert seen["provenance"]["kin"] == metadata.version("kin")
    assert "provenance" not in yaml.safe_load((tmp_path / "out" / "config.yaml").read_text())
    assert load_experiment(cfg).resolved()["arms"]["target"]["name"] == "two_link"
