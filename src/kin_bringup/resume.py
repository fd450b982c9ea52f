"""What a results folder already holds, and which of its runs `kin run --resume` may keep.

A run is finished when the orchestrator wrote its record, runs/<tag>.json (atomically, as the
last step of a run that succeeded, after its nodes stopped and its store was checkpointed into
one file). The record holds the run's evaluations, the fingerprint of the resolved config and
the sha256 of every file the run left (its store, its transfer report). A run is kept when
  - the record reads and belongs to the same config (fingerprint),
  - it has every evaluation: each `eval_every` own samples and the last one (an incomplete
    record, e.g. an evaluation lost to a checkpoint timeout, is run again),
  - every file still has the recorded sha256 (store complete and untouched).
The fingerprint is the resolved config (as config.yaml holds it) without `runs` and `parallel`:
run k of a condition depends on neither, so a sweep can be resumed with more runs or cores.
A config that only adds conditions (every other key and every condition already there the
same) resumes too: the finished runs are kept and the new conditions run. Whenever a resume
rewrites config.yaml into other text (conditions added, or an earlier version's format), the
previous file is kept as config_history/<sha256 of the file>.yaml, so every record's
fingerprint still belongs to a config in the folder. A changed or removed condition is
refused (its runs would be orphaned or replaced).
Babbling and trust keys added later (LATER_BABBLING_DEFAULTS, LATER_TRUST_SWITCHES) count only
when they are not at the value that means "off", and a goal choice's own keys (GOAL_CHOICE_KEYS)
only where that choice is made, so folders written before them resume.

Everything here only reads, but archive_config, which a resume calls once every check has
passed: a refused resume leaves the folder as it was.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from kin_common import origins
from kin_common.errors import KinError
from kin_common.files import write_atomic, write_json_atomic
from kin_eval.metrics import Evaluation

RUNS_DIR = "runs"
CONFIG_HISTORY = "config_history"  # every config.yaml a resume rewrote into other text
RECORD_FORMAT = 1
# Keys of the resolved config that no run's result depends on.
NOT_FINGERPRINTED = ("runs", "parallel")
# Files or folders whose presence means "this folder holds results" (kin run refuses to write over them).
RESULT_MARKERS = ("config.yaml", "summary.json", "curves.csv", RUNS_DIR, "samples")


def normalised(resolved: dict) -> dict:
    """The resolved config as config.yaml gives it back (tuples as lists, paths as str)."""
    return yaml.safe_load(yaml.safe_dump(resolved, sort_keys=False))


# Babbling keys added after results folders existed, with the value that means "off" (what a
# folder without them ran with): left out of the fingerprint, so those folders stay resumable and
# their records' fingerprints stay valid.
LATER_BABBLING_DEFAULTS = {"motor": 0.0, "motor_path": "jump"}
# Babbling keys that only a goal choice reads: they count where that choice is made (top level or
# a condition's override), with the values it runs with, and nowhere else.
GOAL_CHOICE_KEYS = {"frontier": ("frontier_candidates", "frontier_reach")}
# The same for parameters of a transfer's trust block (kin_learner.trust) added later: a switch,
# its off value, and the keys that only count with it on (with tolerance_growth off neither it
# nor its quantile changes a run; with fallback off, neither do its neighbours and radius).
LATER_TRUST_SWITCHES = {"tolerance_growth": ("off", ("growth_quantile",)),
                        "fallback": ("off", ("fallback_neighbours", "fallback_radius")),
                        "agree_own_m": (0.0, ()),
                        "agree_where": ("everywhere", ("agree_radius", "agree_share", "agree_neighbours")),
                        "agree_when": ("always", ("agree_competent_m", "agree_competent_k",
                                                  "agree_competent_radius")),
                        "consistency_degree": (1, ()),
                        "consistency_refine": ("off", ("consistency_refine_m",)),
                        "probe_region": ("off", ("probe_region_degree", "probe_region_fit_radius",
                                                 "probe_region_voters", "probe_region_radius",
                                                 "probe_region_share"))}
# Of a switch with several on values, the dependent keys that only one value reads: with
# agree_where: missed the share and neighbours change nothing, with contaminated the radius.
TRUST_VALUE_KEYS = {"agree_where": {"missed": ("agree_radius",), "contaminated": ("agree_share", "agree_neighbours")}}


def _without_later_defaults(babbling):
    if not isinstance(babbling, dict):
        return babbling
    return {k: v for k, v in babbling.items() if LATER_BABBLING_DEFAULTS.get(k, object()) != v}


def _unused_goal_keys(goals) -> set[str]:
    return {k for choice, keys in GOAL_CHOICE_KEYS.items() if choice != goals for k in keys}


def _without_later_trust(c: dict) -> dict:
    t = c.get("transfer")
    if not (isinstance(t, dict) and isinstance(t.get("trust"), dict)):
        return c
    trust = dict(t["trust"])
    for switch, (off, dependent) in LATER_TRUST_SWITCHES.items():
        if trust.get(switch, off) == off:
            for key in (switch, *dependent):
                trust.pop(key, None)
    for switch, by_value in TRUST_VALUE_KEYS.items():
        for value, keys in by_value.items():
            if trust.get(switch) != value:
                for key in keys:
                    trust.pop(key, None)
    return c | {"transfer": t | {"trust": trust}}


def comparable(resolved: dict) -> dict:
    """What the fingerprint covers: the normalised config without NOT_FINGERPRINTED keys and
    without later babbling and trust keys at their off value; a condition's babbling keeps only
    the keys that differ from the top-level babbling (config.yaml once held a full copy per
    condition, now only the override: the same experiment either way)."""
    body = _fingerprinted(resolved)
    full = _without_later_defaults(body.get("babbling"))
    top = full
    if isinstance(full, dict):
        top = {k: v for k, v in full.items() if k not in _unused_goal_keys(full.get("goals"))}
    if "babbling" in body:
        body["babbling"] = top
    if isinstance(body.get("conditions"), dict):
        def own(c):
            if isinstance(c, dict):
                c = _without_later_trust(c)
            if not (isinstance(c, dict) and isinstance(c.get("babbling"), dict)):
                return c
            ran = (full if isinstance(full, dict) else {}) | c["babbling"]  # what its target babbled with
            unused = _unused_goal_keys(ran.get("goals"))
            b = {k: v for k, v in (_without_later_defaults(c["babbling"]) | {
                     k: ran[k] for keys in GOAL_CHOICE_KEYS.values() for k in keys if k in ran}).items()
                 if k not in unused and not (isinstance(top, dict) and top.get(k, object()) == v)}
            return {k: v for k, v in c.items() if k != "babbling"} | ({"babbling": b} if b else {})
        body["conditions"] = {name: own(c) for name, c in body["conditions"].items()}
    return body


def _fingerprinted(resolved: dict) -> dict:
    return {k: v for k, v in normalised(resolved).items() if k not in NOT_FINGERPRINTED}


def _digest(body: dict) -> str:
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def fingerprint(resolved: dict) -> str:
    return _digest(comparable(resolved))


def legacy_fingerprint(resolved: dict) -> str:
    """The fingerprint as records written before `comparable` hold it (the plain normalised
    config): such a record belongs to its folder's config.yaml."""
    return _digest(_fingerprinted(resolved))


def expected_counts(samples: int, eval_every: int) -> list[int]:
    """The own-sample counts a finished run has an evaluation at (see the learner's checkpoints)."""
    if not eval_every:
        return []
    return sorted(set(range(eval_every, samples + 1, eval_every)) | {samples})


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def seal_store(path: Path, run: str, robot: str = "target") -> int:
    """Checkpoint a store's write-ahead log into the main file (so one file is the whole store
    and its hash means something) and return its own-sample count. The run's nodes are stopped."""
    conn = sqlite3.connect(f"file:{path}?mode=rw", uri=True, isolation_level=None, timeout=30.0)
    try:
        conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        (n,) = conn.execute("SELECT COUNT(*) FROM samples WHERE run = ? AND robot = ? AND origin = ?",
                            (run, robot, origins.OWN)).fetchone()
    finally:
        conn.close()
    return int(n)


def holds_results(folder: Path) -> list[str]:
    """The result files/folders `folder` holds (empty: nothing kin run would overwrite)."""
    if not folder.is_dir():
        return []
    return [m for m in RESULT_MARKERS if (folder / m).exists()]


def record_path(out: Path, tag: str) -> Path:
    return out / RUNS_DIR / f"{tag}.json"


def write_record(out: Path, *, tag: str, condition: str, run: int, seed: int, config_fingerprint: str,
                 evaluations: list[Evaluation], own_samples: int, wall_time_s: float,
                 files: list[Path], restarts: list[str], learner_cpu_s: float | None = None) -> Path:
    """runs/<tag>.json for a run that finished; `files` are hashed (paths relative to `out`)."""
    rec = {
        "format": RECORD_FORMAT, "tag": tag, "condition": condition, "run": run, "seed": seed,
        "config_sha256": config_fingerprint, "own_samples": own_samples, "wall_time_s": wall_time_s,
        "restarts": list(restarts), "learner_cpu_s": learner_cpu_s,
        "evaluations": [e.to_dict() for e in evaluations],
        "files": {str(f.relative_to(out)): sha256_file(f) for f in files},
    }
    (out / RUNS_DIR).mkdir(parents=True, exist_ok=True)
    return write_json_atomic(record_path(out, tag), rec, allow_nan=False)


@dataclass
class KeptRun:
    """A finished run read back from its record."""

    tag: str
    evaluations: list[Evaluation]
    wall_time_s: float
    restarts: list[str] = field(default_factory=list)
    learner_cpu_s: float | None = None


def _refuse(folder: Path, what: str) -> KinError:
    return KinError(f"--resume {folder}: {what}; nothing was changed (use --force to start it afresh)")


def _read_config(folder: Path, path: Path) -> dict:
    try:
        config = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise _refuse(folder, f"{path.relative_to(folder)} is unreadable ({' '.join(str(e).split())[:120]})") from None
    if not isinstance(config, dict):
        raise _refuse(folder, f"{path.relative_to(folder)} is not a resolved experiment config")
    return config


def _conditions(body: dict) -> dict:
    c = body.get("conditions")
    return c if isinstance(c, dict) else {}


def condition_changes(old: dict, new: dict) -> tuple[list[str], list[str], list[str]] | None:
    """(added, changed, removed) condition names of `new` against `old`, or None when they
    differ outside the conditions too."""
    a, b = comparable(old), comparable(new)
    if {k: v for k, v in a.items() if k != "conditions"} != {k: v for k, v in b.items() if k != "conditions"}:
        return None
    ca, cb = _conditions(a), _conditions(b)
    return ([n for n in cb if n not in ca], [n for n in ca if n in cb and ca[n] != cb[n]],
            [n for n in ca if n not in cb])


def check_config(folder: Path, resolved: dict) -> dict:
    """Refuse unless config.yaml in `folder` is the same config (ignoring runs and parallel) or
    the same with conditions added; returns config.yaml as read."""
    path = folder / "config.yaml"
    old = _read_config(folder, path)
    if fingerprint(old) != fingerprint(resolved):
        changes = condition_changes(old, resolved)
        if changes is not None and not changes[1] and not changes[2]:
            return old  # conditions added only
        if changes is not None:
            what = "; ".join(f"{kind}: {', '.join(names)}" for kind, names in zip(("changed", "removed"), changes[1:],
                                                                                strict=True) if names)
            raise _refuse(folder, f"it was made with another config ({path.name} differs in conditions ({what}); "
                          "a resume may only add conditions)")
        a, b = comparable(old), comparable(resolved)
        keys = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
        raise _refuse(folder, f"it was made with another config ({path.name} differs in {', '.join(keys)})")
    return old


def earlier_configs(folder: Path) -> list[dict]:
    """The configs archived in config_history/ by earlier resumes (see archive_config)."""
    hist = folder / CONFIG_HISTORY
    return [_read_config(folder, p) for p in sorted(hist.glob("*.yaml"))] if hist.is_dir() else []


def accepted_fingerprints(resolved: dict, configs: list[dict]) -> dict[str, frozenset[str]]:
    """Per condition of `resolved`: the record fingerprints its finished runs may carry. A run
    made with a config of the folder (config.yaml or one in config_history/) counts when that
    config has no other difference to `resolved` than its conditions and holds this condition
    unchanged, under the fingerprint or its legacy form (records of an earlier version, see
    legacy_fingerprint)."""
    new = _conditions(comparable(resolved))
    out = {name: {fingerprint(resolved)} for name in new}
    for config in configs:
        changes = condition_changes(config, resolved)
        if changes is None:
            continue
        for name in (n for n in _conditions(comparable(config)) if n in new and n not in changes[1]):
            out[name] |= {fingerprint(config), legacy_fingerprint(config)}
    return {name: frozenset(fps) for name, fps in out.items()}


def archive_config(folder: Path, new_text: str) -> Path | None:
    """Before a resume rewrites config.yaml as `new_text`: keep the present file, when its text
    differs, as config_history/<sha256 of it>.yaml (None when there is nothing to keep)."""
    path = folder / "config.yaml"
    try:
        old = path.read_bytes()
    except FileNotFoundError:
        return None
    if old == new_text.encode():
        return None
    kept = folder / CONFIG_HISTORY / f"{hashlib.sha256(old).hexdigest()}.yaml"
    kept.parent.mkdir(exist_ok=True)
    write_atomic(kept, old)
    return kept


def check_summary(folder: Path) -> None:
    """Refuse if summary.json or curves.csv is there but does not read."""
    from kin_eval.results import load_curves, load_summary

    for name, load in (("summary.json", load_summary), ("curves.csv", load_curves)):
        p = folder / name
        if p.exists():
            try:
                load(p)
            except Exception as e:  # any parse or schema error: the file is not what kin run wrote
                raise _refuse(folder, f"{name} is corrupted ({' '.join(str(e).split())[:160]})") from None


def kept_run(folder: Path, tag: str, config_fingerprint: str | frozenset[str], counts: list[int]) -> KeptRun | None:
    """The run's record if it may be kept; None if the run has to run (again); KinError if the
    folder is inconsistent (a corrupted record, another config, a store changed after the run)."""
    path = record_path(folder, tag)
    if not path.exists():
        return None
    rel = path.relative_to(folder)
    try:
        rec = json.loads(path.read_text())
        if not isinstance(rec, dict) or rec.get("format") != RECORD_FORMAT or rec.get("tag") != tag:
            raise ValueError(f"not a run record of format {RECORD_FORMAT} for {tag}")
        evaluations = [Evaluation.from_dict(e) for e in rec["evaluations"]]
        files: dict[str, str] = dict(rec["files"])
        wall = float(rec["wall_time_s"])
        cpu = rec.get("learner_cpu_s")  # absent from records written before it was measured
        cpu = None if cpu is None else float(cpu)
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise _refuse(folder, f"run {tag}: {rel} is corrupted ({' '.join(str(e).split())[:120]})") from None
    accepted = {config_fingerprint} if isinstance(config_fingerprint, str) else config_fingerprint
    if rec.get("config_sha256") not in accepted:
        raise _refuse(folder, f"run {tag}: {rel} was made with another config")
    if [e.samples for e in evaluations] != counts:
        return None  # the run ended without every evaluation: it runs again
    for name, digest in files.items():
        f = folder / name
        if not f.is_file():
            raise _refuse(folder, f"run {tag}: {name} is missing (the run's record lists it)")
        if sha256_file(f) != digest:
            raise _refuse(folder, f"run {tag}: {name} changed or is corrupted since the run finished (sha256 differs)")
    return KeptRun(tag, evaluations, wall, list(rec.get("restarts", [])), cpu)


def plan_resume(folder: Path, resolved: dict, tags: dict[str, str], samples: int, eval_every: int) -> dict[str, KeptRun]:
    """The runs of `folder` that `--resume` keeps (by tag; `tags` maps each run's tag to its
    condition); raises KinError (one line, naming the file or run) where the folder cannot be
    resumed. Reads only."""
    old = check_config(folder, resolved)
    check_summary(folder)
    # a record holds the fingerprint of the config it ran with: today's, an earlier one that
    # only lacked conditions, or (written by an earlier version) the legacy one of config.yaml
    accepted = accepted_fingerprints(resolved, [old, *earlier_configs(folder)])
    counts = expected_counts(samples, eval_every)
    kept = {}
    for tag, condition in tags.items():
        k = kept_run(folder, tag, accepted[condition], counts)
        if k is not None:
            kept[tag] = k
    return kept
