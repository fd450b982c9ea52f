"""`kin run --resume` finishes a killed sweep with exactly the results of an uninterrupted one;
`kin run` never writes over a results folder unless told (--resume, --force); a folder that
cannot be resumed (another config, a corrupted store, record or summary) is refused with one
line naming the run or file, and nothing in it changes."""

from __future__ import annotations

import csv
import hashlib
import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from kin_bringup.cli import main
from kin_bringup.resume import expected_counts, fingerprint, normalised

pytestmark = [pytest.mark.ros, pytest.mark.multiprocess]

ROOT = Path(__file__).resolve().parents[1]
TINY = {
    "name": "resume",
    "target_arm": str(ROOT / "configs/arms/two_link.yaml"),
    "samples": 200, "eval_every": 100, "runs": 2, "seed": 11, "parallel": 1,
    "grid": {"count": 25},
    "conditions": {"wnn": {"model": "wnn"}, "nswnn": {"model": "nswnn"}},
}
WALL = ("wall_time_s", "provenance")  # when and with what it ran, not what it gave
CPU = "learner_cpu_s"  # per condition and run: measured, like the wall time


def _config(tmp: Path, **changes) -> Path:
    p = tmp / "resume.yaml"
    p.write_text(yaml.safe_dump(dict(TINY, **changes), sort_keys=False))
    return p


def _snapshot(folder: Path) -> dict[str, tuple[str, int]]:
    return {str(f.relative_to(folder)): (hashlib.sha256(f.read_bytes()).hexdigest(), f.stat().st_mtime_ns)
            for f in sorted(folder.rglob("*")) if f.is_file()}


def _per_run(folder: Path) -> dict:
    """summary.json without its wall-time and provenance fields."""
    s = json.loads((folder / "summary.json").read_text())
    for k in WALL:
        s.pop(k, None)
    for cond in s["conditions"].values():
        cond.pop(CPU, None)
    return s


def _curves(folder: Path) -> list[dict]:
    return list(csv.DictReader((folder / "curves.csv").open()))


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """One uninterrupted sweep (2 conditions x 2 runs, two side by side), run once per module."""
    tmp = tmp_path_factory.mktemp("finished")
    out = tmp / "out"
    code = subprocess.call([sys.executable, "-m", "kin_bringup.cli", "run", str(_config(tmp)), "--out", str(out),
                            "--parallel", "2"], stdout=subprocess.DEVNULL)
    assert code == 0
    return out


def test_a_killed_sweep_resumed_gives_the_files_of_an_uninterrupted_one(finished, tmp_path, capsys):
    out = tmp_path / "out"
    cfg = _config(tmp_path)
    log = (tmp_path / "kin.log").open("wb")
    proc = subprocess.Popen([sys.executable, "-m", "kin_bringup.cli", "run", str(cfg), "--out", str(out),
                             "--parallel", "2"], stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 120
        while not all((out / "runs" / f"{t}_run00.json").exists() for t in ("wnn", "nswnn")):  # two of four done
            assert proc.poll() is None and time.monotonic() < deadline, (tmp_path / "kin.log").read_text()
            time.sleep(0.05)  # polling another process's output with a deadline
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    kept = sorted(p.stem for p in (out / "runs").glob("*.json"))
    assert "wnn_run00" in kept and "nswnn_run00" in kept and len(kept) < 4
    assert not (out / "summary.json").exists()
    kept_records = {t: (out / "runs" / f"{t}.json").read_bytes() for t in kept}

    assert main(["run", str(cfg), "--out", str(out)]) == 2  # no flag: refused, nothing run
    assert "--resume" in capsys.readouterr().err
    capsys.readouterr()
    assert main(["run", str(cfg), "--out", str(out), "--resume", "--parallel", "2"]) == 0
    assert f"keeping {len(kept)} finished run(s) of 4, running {4 - len(kept)}" in capsys.readouterr().out
    for t, body in kept_records.items():  # kept, not run again
        assert (out / "runs" / f"{t}.json").read_bytes() == body
    assert _per_run(out) == _per_run(finished)
    assert _curves(out) == _curves(finished)
    assert sorted(p.name for p in (out / "samples").glob("*.db")) == sorted(p.name for p in (finished / "samples").glob("*.db"))
    for name in ("reaching_rate.png", "mean_error.png", "workspace.png"):
        assert (out / name).is_file()


def test_every_run_records_its_learner_cpu(finished):
    """The target learner's CPU from start to the last evaluation, per run and per condition."""
    records = [json.loads(p.read_text()) for p in sorted((finished / "runs").glob("*.json"))]
    assert len(records) == 4 and all(0 < r[CPU] < r["wall_time_s"] * 4 for r in records), [r[CPU] for r in records]
    for name, cond in json.loads((finished / "summary.json").read_text())["conditions"].items():
        per_run = [r[CPU] for r in records if r["condition"] == name]
        assert sorted(cond[CPU]["per_run"]) == sorted(per_run)


def test_resuming_a_finished_folder_runs_nothing_and_changes_no_result(finished, tmp_path, capsys):
    out = tmp_path / "out"
    shutil.copytree(finished, out)
    stores = {p.name: p.read_bytes() for p in (out / "samples").glob("*.db")}
    for _ in range(2):  # the second resume checks that the first left every store as recorded
        assert main(["run", str(_config(tmp_path)), "--out", str(out), "--resume", "--runs", "2"]) == 0
        assert "keeping 4 finished run(s) of 4, running 0" in capsys.readouterr().out
    assert {p.name: p.read_bytes() for p in (out / "samples").glob("*.db")} == stores
    assert _per_run(out) == _per_run(finished) and _curves(out) == _curves(finished)


def test_resume_with_fewer_runs_or_other_parallel_is_the_same_config(finished, tmp_path, capsys):
    out = tmp_path / "out"
    shutil.copytree(finished, out)
    assert main(["run", str(_config(tmp_path)), "--out", str(out), "--resume", "--runs", "1", "--parallel", "1"]) == 0
    assert "keeping 2 finished run(s) of 2, running 0" in capsys.readouterr().out
    s = json.loads((out / "summary.json").read_text())
    assert s["runs"] == 1 and all(len(c["reaching_rate"]["per_run"]) == 1 for c in s["conditions"].values())


@pytest.mark.parametrize("damage, says", [
    ("config", "it was made with another config (config.yaml differs in samples)"),
    ("store", "run wnn_run01: samples/wnn_run01.db changed or is corrupted since the run finished"),
    ("missing_store", "run nswnn_run00: samples/nswnn_run00.db is missing"),
    ("record", "run wnn_run00: runs/wnn_run00.json is corrupted"),
    ("summary", "summary.json is corrupted"),
    ("curves", "curves.csv is corrupted"),
])
def test_a_folder_that_cannot_be_resumed_is_refused_in_one_line_and_left_alone(finished, tmp_path, capsys, damage, says):
    out = tmp_path / "out"
    shutil.copytree(finished, out)
    argv = ["run", str(_config(tmp_path)), "--out", str(out), "--resume"]
    if damage == "config":
        argv += ["--samples", "300"]
    elif damage == "store":
        with (out / "samples" / "wnn_run01.db").open("r+b") as f:
            f.seek(200)
            f.write(b"\xff" * 16)
    elif damage == "missing_store":
        (out / "samples" / "nswnn_run00.db").unlink()
    elif damage == "record":
        p = out / "runs" / "wnn_run00.json"
        p.write_text(p.read_text()[:40])
    elif damage == "summary":
        p = out / "summary.json"
        p.write_text(p.read_text()[:100])
    else:
        (out / "curves.csv").write_text("condition,run\nwnn,zero\n")
    before = _snapshot(out)
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"kin: error: --resume {out}: ") and says in err, err
    assert "nothing was changed" in err and "--force" in err
    assert _snapshot(out) == before


def test_kin_run_refuses_to_write_over_results_and_force_replaces_them(finished, tmp_path, capsys):
    out = tmp_path / "out"
    shutil.copytree(finished, out)
    (out / "stale.txt").write_text("from an earlier sweep")
    before = _snapshot(out)
    cfg = _config(tmp_path, runs=1, conditions={"wnn": {"model": "wnn"}})
    capsys.readouterr()
    assert main(["run", str(cfg), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "already holds results" in err and "--resume" in err and "--force" in err, err
    assert _snapshot(out) == before
    assert main(["run", str(cfg), "--out", str(out), "--resume", "--force"]) == 2
    assert "got both" in capsys.readouterr().err
    assert main(["run", str(cfg), "--out", str(out), "--force"]) == 0
    assert not (out / "stale.txt").exists()
    assert sorted(p.stem for p in (out / "runs").glob("*.json")) == ["wnn_run00"]
    assert list(json.loads((out / "summary.json").read_text())["conditions"]) == ["wnn"]


def test_the_fingerprint_ignores_runs_and_parallel_only(tmp_path):
    from kin_bringup.experiment import experiment_from_dict

    def resolved(**changes):
        return experiment_from_dict(dict(TINY, **changes), tmp_path / "c.yaml").resolved()
    base = fingerprint(resolved())
    assert fingerprint(resolved(runs=7, parallel=2)) == base
    assert fingerprint(normalised(resolved())) == base  # as config.yaml gives it back
    for change in ({"seed": 12}, {"samples": 300}, {"eval_every": 50}, {"conditions": {"wnn": {"model": "nn"}}}):
        assert fingerprint(resolved(**change)) != base, change
    assert expected_counts(250, 100) == [100, 200, 250] and expected_counts(200, 100) == [100, 200]
    with_motor = dict(TINY, conditions={"wnn": {"model": "wnn", "babbling": {"motor": 0.5}}, "nswnn": {"model": "nswnn"}})
    assert fingerprint(resolved(**with_motor)) != base  # a babbling change is another experiment
    # a goal choice's own keys count only where that choice is made, with the values it runs with
    babble = dict(TINY.get("babbling") or {})
    unused = resolved()  # (the config check refuses this one; a fingerprint must not depend on it)
    unused["babbling"]["frontier_reach"] = 0.5
    assert fingerprint(unused) == base  # goals: uniform
    def frontier(**kw):
        return dict(TINY, conditions={"wnn": {"model": "wnn", "babbling": {"goals": "frontier", **kw}},
                                      "nswnn": {"model": "nswnn"}})
    edge = fingerprint(resolved(**frontier()))
    assert edge != base and fingerprint(resolved(**frontier(frontier_reach=0.2))) == edge  # 0.2: the default
    assert fingerprint(resolved(**frontier(frontier_reach=0.1))) != edge
    assert fingerprint(resolved(**dict(frontier(), babbling=dict(babble, frontier_reach=0.1)))) != edge  # inherited


def test_a_folder_written_before_later_babbling_keys_resumes(finished, tmp_path, capsys):
    """config.yaml of an earlier version: a full babbling copy in every condition, no motor
    keys, records fingerprinted the old way. The same experiment: kept, nothing rerun."""
    from kin_bringup.resume import legacy_fingerprint

    out = tmp_path / "out"
    shutil.copytree(finished, out)
    old = yaml.safe_load((out / "config.yaml").read_text())
    for b in [old["babbling"], *(c.setdefault("babbling", {}) for c in old["conditions"].values())]:
        later = ("motor", "motor_path", "frontier_candidates", "frontier_reach")
        b.update({k: v for k, v in old["babbling"].items() if k not in later})
        for k in later:
            b.pop(k, None)
    (out / "config.yaml").write_text(yaml.safe_dump(old, sort_keys=False))
    for p in (out / "runs").glob("*.json"):
        rec = json.loads(p.read_text())
        rec["config_sha256"] = legacy_fingerprint(old)
        p.write_text(json.dumps(rec))
    for _ in range(2):  # the first rewrites config.yaml (kept in config_history/); the second still keeps all
        assert main(["run", str(_config(tmp_path)), "--out", str(out), "--resume"]) == 0
        assert "keeping 4 finished run(s) of 4, running 0" in capsys.readouterr().out
    assert len(list((out / "config_history").glob("*.yaml"))) == 1
    assert _per_run(out) == _per_run(finished)


def test_a_config_that_adds_a_condition_keeps_the_finished_runs_and_the_earlier_config(finished, tmp_path, capsys):
    out = tmp_path / "out"
    shutil.copytree(finished, out)
    first = (out / "config.yaml").read_text()
    stores = {p.name: p.read_bytes() for p in (out / "samples").glob("*.db")}
    more = dict(TINY["conditions"], nn={"model": "nn", "baseline": "wnn"})
    assert main(["run", str(_config(tmp_path, conditions=more)), "--out", str(out), "--resume"]) == 0
    said = capsys.readouterr().out
    assert "keeping 4 finished run(s) of 6, running 2" in said and "config_history/" in said
    # the finished runs untouched, the earlier config kept under its fingerprint
    assert {p.name: p.read_bytes() for p in (out / "samples").glob("*.db") if p.name in stores} == stores
    history = list((out / "config_history").glob("*.yaml"))
    assert [p.read_text() for p in history] == [first]
    assert history[0].stem == hashlib.sha256(first.encode()).hexdigest()
    s = _per_run(out)
    assert list(s["conditions"]) == ["wnn", "nswnn", "nn"]
    for name in ("wnn", "nswnn"):
        assert s["conditions"][name] == _per_run(finished)["conditions"][name]
    assert s["conditions"]["nn"]["paired"]["baseline"] == "wnn"
    # again: the records of both configs are recognised, nothing reruns
    assert main(["run", str(_config(tmp_path, conditions=more)), "--out", str(out), "--resume"]) == 0
    assert "keeping 6 finished run(s) of 6, running 0" in capsys.readouterr().out


@pytest.mark.parametrize("conditions, says", [
    ({"wnn": {"model": "wnn", "params": {"k": 5}}, "nswnn": {"model": "nswnn"}}, "differs in conditions (changed: wnn)"),
    ({"wnn": {"model": "wnn"}}, "differs in conditions (removed: nswnn)"),
])
def test_a_changed_or_removed_condition_is_refused(finished, tmp_path, capsys, conditions, says):
    out = tmp_path / "out"
    shutil.copytree(finished, out)
    before = _snapshot(out)
    capsys.readouterr()
    assert main(["run", str(_config(tmp_path, conditions=conditions)), "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and says in err and "a resume may only add conditions" in err, err
    assert _snapshot(out) == before


def test_trust_keys_added_later_count_only_away_from_their_off_value():
    """A folder whose config.yaml predates trust.tolerance_growth (and its quantile), or
    trust.fallback (and its neighbours and radius), holds the same experiment as the config now
    resolved with them at "off": same fingerprint, so it resumes; the same condition with one
    of them on is a changed condition."""
    from kin_bringup.resume import LATER_TRUST_SWITCHES, condition_changes, fingerprint
    from kin_learner.trust import TRUST_PARAMS

    later = {k: TRUST_PARAMS[k].default for switch, (_, dep) in LATER_TRUST_SWITCHES.items() for k in (switch, *dep)}
    assert all(TRUST_PARAMS[switch].default == off for switch, (off, _) in LATER_TRUST_SWITCHES.items())

    def config(trust):
        return {"name": "t", "samples": 100, "runs": 2, "conditions": {
            "checked": {"model": "llm", "transfer": {"method": "lpa", "at": 50, "trust": trust}},
            "plain": {"model": "llm", "transfer": {"method": "lpa", "at": 50, "trust": None}}}}

    before = config({"radius": 0.1, "probe": "on"})
    now = config({"radius": 0.1, "probe": "on", **later})
    assert fingerprint(before) == fingerprint(now)
    assert condition_changes(before, now) == ([], [], [])
    # with a switch off its dependent keys change nothing, so any value of them is the same experiment
    assert fingerprint(config({"radius": 0.1, "probe": "on", "growth_quantile": 0.5})) == fingerprint(before)
    assert fingerprint(config({"radius": 0.1, "probe": "on", "fallback_radius": 0.2})) == fingerprint(before)
    for switch, on_value in (("tolerance_growth", "own"), ("fallback", "own"), ("consistency_refine", "on"),
                             ("agree_when", "competent")):
        on = config({"radius": 0.1, "probe": "on", **later, switch: on_value})
        assert fingerprint(on) != fingerprint(before), switch
        assert condition_changes(before, on) == ([], ["checked"], []), switch
    on = config({"radius": 0.1, "probe": "on", **later, "tolerance_growth": "own"})
    on_75 = config({"radius": 0.1, "probe": "on", "tolerance_growth": "own", "growth_quantile": 0.75})
    assert fingerprint(on_75) != fingerprint(on)
    assert fingerprint(config({"radius": 0.1, "probe": "on", "consistency_refine_m": 0.02})) == fingerprint(before)
    refined = config({"radius": 0.1, "probe": "on", **later, "consistency_refine": "on"})
    assert fingerprint(config({"radius": 0.1, "probe": "on", **later, "consistency_refine": "on",
                               "consistency_refine_m": 0.02})) != fingerprint(refined)
    assert fingerprint(config({"radius": 0.1, "probe": "on", "agree_competent_m": 0.02})) == fingerprint(before)
    competent = config({"radius": 0.1, "probe": "on", **later, "agree_when": "competent"})
    assert fingerprint(config({"radius": 0.1, "probe": "on", **later, "agree_when": "competent",
                               "agree_competent_k": 5})) != fingerprint(competent)
    fb = config({"radius": 0.1, "probe": "on", **later, "fallback": "own"})
    assert fingerprint(config({"radius": 0.1, "probe": "on", **later, "fallback": "own", "fallback_radius": 0.1})) != fingerprint(fb)
    # a switch with several on values: each reads its own keys, and only those count
    base = {"radius": 0.1, "probe": "on", **later, "fallback": "agree", "probe_region": "on"}
    missed, cont = config({**base, "agree_where": "missed"}), config({**base, "agree_where": "contaminated"})
    assert fingerprint(config({**base, "agree_where": "missed", "agree_share": 0.5})) == fingerprint(missed)
    assert fingerprint(config({**base, "agree_where": "missed", "agree_radius": 0.1})) != fingerprint(missed)
    assert fingerprint(config({**base, "agree_where": "contaminated", "agree_radius": 0.1})) == fingerprint(cont)
    assert fingerprint(config({**base, "agree_where": "contaminated", "agree_neighbours": 0})) != fingerprint(cont)
    assert fingerprint(missed) != fingerprint(cont)
