"""Experiment configs (configs/experiments/*.yaml): what to compare, on which arms, how long.

Everything is checked before any process starts: unknown keys, wrong types, out-of-range
values, unknown model or mapping parameters and missing arm files are all ConfigErrors that
name the key, the value and what is allowed.
"""

from __future__ import annotations

import copy
import os
from dataclasses import dataclass, field
from pathlib import Path

from kin_bringup.schema import Field, check_mapping
from kin_common.errors import ConfigError
from kin_common.validate import load_yaml
from kin_learner.babbling import GOALS
from kin_sim.arm import Arm, arm_from_dict
from kin_transfer.corruption import CORRUPTION_KINDS

SUPPORT_QUANTILE_DEFAULT = 0.05  # kin_transfer.support: trust the LPA mixture's own 95 % support

MODELS = ("nn", "wnn", "nswnn", "llm")
MAX_PARALLEL = 16


def available_cores() -> int:
    """The cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def default_parallel() -> int:
    """One run per core this process may use, at most MAX_PARALLEL (each run is three or more
    node processes, but a babbling run keeps about one core busy: learner and simulator alternate)."""
    return max(1, min(available_cores(), MAX_PARALLEL))

TOP = {
    "name": Field(str, help="experiment name (results folder, summary.json)"),
    "description": Field(str, ""),
    "target_arm": Field(str, help="arm YAML of the learning robot"),
    "source_arm": Field(str, None, nullable=True, help="arm YAML of the experienced robot"),
    "samples": Field(int, lo=1, hi=10_000_000),
    "eval_every": Field(int, 100, lo=1, hi=1_000_000),
    "runs": Field(int, 10, lo=1, hi=1000),
    "seed": Field(int, 0, lo=0, hi=2**31 - 1),
    "parallel": Field(int, None, lo=1, hi=MAX_PARALLEL, nullable=True,
                      help="runs side by side, each on its own ROS domain (null: one per core)"),
    "threshold_m": Field(float, 0.01, lo=1e-6, hi=1.0),
    "grid": Field(dict, None, nullable=True),
    "sim": Field(dict, None, nullable=True),
    "babbling": Field(dict, None, nullable=True),
    "source": Field(dict, None, nullable=True),
    "timeouts": Field(dict, None, nullable=True),
    "on_node_death": Field(str, "fail", choices=("fail", "restart"), help="a dead node fails the run, or is restarted"),
    "max_restarts": Field(int, 3, lo=0, hi=100, help="restarts per run with on_node_death: restart"),
    "faults": Field(list, None, nullable=True, help="fault injection: nodes the orchestrator kills (SIGKILL)"),
    "hosts": Field(dict, None, nullable=True, help="where each robot's nodes run (command prefix + environment)"),
    "baseline": Field(str, None, nullable=True,
                      help="condition the others are compared with, seed by seed (summary.json: paired)"),
    "arms": Field(dict, None, nullable=True,
                  help="written into config.yaml: the arm descriptions as read; on load they must match the files"),
    "conditions": Field(dict),
}
HOSTS = {"source": Field(dict, None, nullable=True), "target": Field(dict, None, nullable=True)}
HOST = {
    "prefix": Field(list, None, nullable=True, help="command prefix, e.g. [ip, netns, exec, kin-a] or [ssh, robot2]"),
    "env": Field(dict, None, nullable=True, help="environment for the nodes there, e.g. ROS_STATIC_PEERS"),
}
FAULT = {
    "kill": Field(str, choices=("sim", "learner", "evaluator", "transfer")),
    "robot": Field(str, "target", choices=("target", "source")),
    "at_samples": Field(int, lo=1, hi=10_000_000, help="kill once an evaluation at or past this count is in"),
}
GRID = {"count": Field(int, 100, lo=4, hi=10_000)}
SIM = {
    "mode": Field(str, "kinematic", choices=("kinematic", "dynamic")),
    "noise_std": Field(float, 0.0, lo=0.0, hi=1.0),
    "max_steps": Field(int, 2000, lo=1, hi=1_000_000),
}
BABBLING = {
    "T": Field(int, 10, lo=1, hi=10_000, help="sub-targets per goal"),
    "sigma": Field(float, 0.05, lo=0.0, hi=10.0),
    "sigma_delta_ratio": Field(float, 0.1, lo=0.0, hi=10.0),
    "p_home": Field(float, 0.0, lo=0.0, hi=1.0),
    "goals": Field(str, "uniform", choices=GOALS,
                   help="uniform in the task box, active (competence progress), or the frontier of the own samples"),
    "regions": Field(int, 6, lo=1, hi=1000, help="goals: interest - regions per task-space axis"),
    "window": Field(int, 12, lo=2, hi=100_000, help="goals: interest - competences kept per region"),
    "uniform_share": Field(float, 0.2, lo=0.0, hi=1.0, help="goals: interest - share of uniform goals"),
    "frontier_candidates": Field(int, 8, lo=1, hi=10_000, help="goals: frontier - candidate goals per movement"),
    "frontier_reach": Field(float, 0.2, lo=1e-6, hi=100.0,
                            help="goals: frontier - distance from the own samples that scores best (m)"),
    "motor": Field(float, 0.0, lo=0.0, hi=1.0, help="share of goal movements replaced by motor babbling (random postures)"),
    "motor_path": Field(str, "jump", choices=("jump", "line"), help="motor movements: T random postures, or a joint line to one"),
}
FRONTIER_KEYS = ("frontier_candidates", "frontier_reach")  # read only with goals: frontier
SOURCE = {
    "samples": Field(int, 5000, lo=1, hi=10_000_000, help="own samples the source babbles before transfer"),
    "model": Field(str, "wnn", choices=MODELS),
    "params": Field(dict, None, nullable=True),
    "store": Field(str, None, nullable=True, help="a saved source database to load instead of pre-training"),
}
TIMEOUTS = {
    "startup_s": Field(float, 60.0, lo=1.0, hi=3600.0),
    "reply_s": Field(float, 2.0, lo=0.05, hi=600.0),
    "run_s": Field(float, 3600.0, lo=1.0, hi=86400.0, help="a run that takes longer fails"),
    "transfer_s": Field(float, 300.0, lo=1.0, hi=86400.0),
}
CONDITION = {
    "model": Field(str, choices=MODELS),
    "params": Field(dict, None, nullable=True),
    "transfer": Field(dict, None, nullable=True),
    "label": Field(str, None, nullable=True),
    "baseline": Field(str, None, nullable=True, help="this condition's baseline (default: the top-level baseline)"),
    "babbling": Field(dict, None, nullable=True,
                      help="the target's babbling in this condition: keys of the top-level babbling that replace it"),
    "answer_params": Field(dict, None, nullable=True,
                           help="model parameters that replace params in the learner's answers to the evaluator "
                           "(inverse requests); babbling keeps params"),
}
ARMS = {"target": Field(dict, None, nullable=True), "source": Field(dict, None, nullable=True)}
TRANSFER = {
    # kin_transfer.mapping.MAPPERS, spelled out: importing it here would load scikit-learn for
    # every kin command (tests/test_experiment_config.py keeps the two the same)
    "method": Field(str, "lpa", choices=("lpa", "pa", "displacement")),
    "at": Field(int, 900, lo=1, hi=10_000_000, help="T_guided: target samples used as correspondences"),
    "source_samples": Field(int, None, lo=1, hi=10_000_000, nullable=True, help="how many source samples to map (all if null)"),
    "params": Field(dict, None, nullable=True, help="mapping hyper-parameters (c_min, n_min, ...)"),
    "corruption": Field(dict, None, nullable=True),
    "oracle_threshold_m": Field(float, None, lo=0.0, hi=1.0, nullable=True),
    "retries": Field(int, 0, lo=0, hi=100, help="replays of the correspondences after the source stops answering; then abandon"),
    "trust": Field(dict, None, nullable=True, help="the target checks the transfer against its own experience (kin_learner.trust)"),
}
CORRUPTION = {
    "fraction": Field(float, lo=0.0, hi=1.0),
    "kind": Field(str, "gaussian_x", choices=CORRUPTION_KINDS),
    "size": Field(float, 0.05, lo=0.0, hi=100.0),
}


@dataclass
class Condition:
    name: str
    model: str
    params: dict
    transfer: dict | None
    label: str
    baseline: str | None = None  # the condition it is compared with (never itself)
    babbling: dict | None = None  # keys of the top-level babbling this condition's target replaces
    answer_params: dict | None = None  # model parameters of the learner's answers, over params

    @property
    def uses_transfer(self) -> bool:
        return self.transfer is not None


@dataclass
class Experiment:
    name: str
    description: str
    path: Path
    target_arm_path: Path
    source_arm_path: Path | None
    target_arm: Arm
    source_arm: Arm | None
    samples: int
    eval_every: int
    runs: int
    seed: int
    parallel: int
    threshold_m: float
    grid: dict
    sim: dict
    babbling: dict
    source: dict
    timeouts: dict
    on_node_death: str = "fail"
    max_restarts: int = 3
    faults: list = field(default_factory=list)
    hosts: dict = field(default_factory=dict)
    conditions: dict[str, Condition] = field(default_factory=dict)
    raw: dict = field(default_factory=dict)
    baseline: str | None = None
    target_arm_data: dict = field(default_factory=dict)  # the arm YAML content as read
    source_arm_data: dict | None = None

    @property
    def needs_source(self) -> bool:
        return any(c.uses_transfer for c in self.conditions.values())

    @property
    def baselines(self) -> dict[str, str]:
        """{condition: its baseline} for the conditions that have one."""
        return {n: c.baseline for n, c in self.conditions.items() if c.baseline}

    def resolved(self) -> dict:
        """The config with every default filled in (written as results/config.yaml). It carries
        the arm descriptions themselves under `arms` (the paths stay as where they came from),
        so the folder says what ran without the arm files; loaded again, `arms` must match them."""
        out = copy.deepcopy(self.raw)
        out["target_arm"] = str(self.target_arm_path)
        out["source_arm"] = str(self.source_arm_path) if self.source_arm_path else None
        out["arms"] = {"target": copy.deepcopy(self.target_arm_data), "source": copy.deepcopy(self.source_arm_data)}
        out["baseline"] = self.baseline
        for key in ("samples", "eval_every", "runs", "seed", "parallel", "threshold_m", "grid", "sim",
                    "babbling", "source", "timeouts", "on_node_death", "max_restarts", "faults", "hosts"):
            out[key] = getattr(self, key)
        out["conditions"] = {n: {"model": c.model, "params": c.params, "transfer": c.transfer, "label": c.label,
                                 "baseline": c.baseline, **({"babbling": c.babbling} if c.babbling else {}),
                                 **({"answer_params": c.answer_params} if c.answer_params else {})}
                             for n, c in self.conditions.items()}
        return out

    def babbling_of(self, condition: str) -> dict:
        """The target's babbling in a condition: the top-level babbling with its overrides."""
        return {**self.babbling, **(self.conditions[condition].babbling or {})}


def _resolve_path(value: str, config_path: Path, key: str, source: str) -> Path:
    p = Path(value)
    for cand in ([p] if p.is_absolute() else [Path.cwd() / p, config_path.parent / p]):
        if cand.is_file():
            return cand.resolve()
    raise ConfigError(key, value, "a path to an existing arm YAML file (relative to the working directory or the config)", source)


def _check_model(path: str, model: str, params: dict, arm: Arm, source: str) -> dict:
    """The given params, each as its parameter's type (an integer written for a real-valued
    parameter becomes a float: the learner declares its ROS parameters typed, and rclpy refuses
    an INTEGER override of a DOUBLE)."""
    from kin_learner.models import make_model

    try:
        checked = make_model(model, arm.dof, arm.limits, **params).params()  # validated, typed
    except (ValueError, TypeError) as e:
        raise ConfigError(f"{path}.params", params, str(e), source) from None
    return {key: checked[key] for key in params}


def _check_mapping(path: str, method: str, params: dict, source: str) -> dict:
    from kin_transfer.mapping import make_mapper

    try:
        make_mapper(method, **params)
    except (ValueError, TypeError) as e:
        raise ConfigError(f"{path}.params", params, str(e), source) from None
    return params


def _check_trust(path: str, trust, method: str, source: str) -> dict:
    """support_quantile (the transfer node's support filter), verify (the target learner's
    verification visits, kin_learner.babbling) and kin_learner.trust's parameters (the target
    learner's checks), every value checked; defaults filled in."""
    from kin_learner.trust import TRUST_PARAMS
    from kin_learner.trust import validate_params as validate_trust

    if not isinstance(trust, dict):
        raise ConfigError(path, trust, "a mapping of trust parameters", source)
    body = dict(trust)
    sq = body.pop("support_quantile", SUPPORT_QUANTILE_DEFAULT if method == "lpa" else 0.0)
    if isinstance(sq, bool) or not isinstance(sq, int | float) or not 0.0 <= sq <= 0.999:
        raise ConfigError(f"{path}.support_quantile", sq, "a number in [0, 0.999]", source)
    if sq and method != "lpa":
        raise ConfigError(f"{path}.support_quantile", sq, f"0 with method {method} (no mixture to judge the support by)", source)
    verify = body.pop("verify", 0.0)  # the target learner's babbler: visits to untested transferred points
    if isinstance(verify, bool) or not isinstance(verify, int | float) or not 0.0 <= verify <= 1.0:
        raise ConfigError(f"{path}.verify", verify, "a probability in [0, 1]", source)
    try:
        checked = validate_trust(body)
    except ConfigError as e:  # named by its place in the config
        key = e.key.split(".", 1)[-1]
        allowed = e.allowed if key in TRUST_PARAMS else "a parameter of trust: support_quantile, verify, " + ", ".join(TRUST_PARAMS)
        raise ConfigError(f"{path}.{key}", e.value, allowed, source) from None
    if verify and checked["probe"] == "off":
        raise ConfigError(f"{path}.verify", verify, "0 with probe off (only the probe tests the visited points)", source)
    return {"support_quantile": float(sq), "verify": float(verify), **checked}


def experiment_from_dict(data: dict, path: Path, overrides: dict | None = None) -> Experiment:
    src = str(path)
    data = dict(data) if isinstance(data, dict) else data
    top = check_mapping("", data, TOP, src)
    from kin_bringup.schema import check_value

    for k, v in (overrides or {}).items():  # command-line overrides obey the same ranges
        if v is not None:
            top[k] = check_value(f"--{k}", v, TOP[k], "command line")
    target_path = _resolve_path(top["target_arm"], path, "target_arm", src)
    target_data, target_arm = _load_arm(target_path)
    source_path = _resolve_path(top["source_arm"], path, "source_arm", src) if top["source_arm"] else None
    source_data, source_arm = _load_arm(source_path) if source_path else (None, None)
    if top["arms"] is not None:  # a config.yaml run again: its arms must be the files' arms
        arms = check_mapping("arms", top["arms"], ARMS, src)
        _check_same_arm("arms.target", arms["target"], target_arm, target_path, src)
        _check_same_arm("arms.source", arms["source"], source_arm, source_path, src)
    conds_raw = top["conditions"]
    if not conds_raw:
        raise ConfigError("conditions", conds_raw, "at least one condition", src)
    names = [str(n) for n in conds_raw]
    if top["baseline"] is not None and top["baseline"] not in names:
        raise ConfigError("baseline", top["baseline"], "one of the conditions: " + ", ".join(names), src)
    babbling = check_mapping("babbling", top["babbling"], BABBLING, src)
    conditions: dict[str, Condition] = {}
    for name, body in conds_raw.items():
        p = f"conditions.{name}"
        c = check_mapping(p, body, CONDITION, src)
        params = _check_model(p, c["model"], c["params"] or {}, target_arm, src)
        transfer = None
        if c["transfer"] is not None:
            if source_arm is None:
                raise ConfigError(f"{p}.transfer", c["transfer"], "a transfer needs the top-level key source_arm", src)
            transfer = check_mapping(f"{p}.transfer", c["transfer"], TRANSFER, src)
            if transfer["at"] >= top["samples"]:
                raise ConfigError(f"{p}.transfer.at", transfer["at"], f"fewer than samples ({top['samples']})", src)
            transfer["params"] = _check_mapping(f"{p}.transfer", transfer["method"], transfer["params"] or {}, src)
            if transfer["corruption"] is not None:
                transfer["corruption"] = check_mapping(f"{p}.transfer.corruption", transfer["corruption"], CORRUPTION, src)
            if transfer["trust"] is not None:
                transfer["trust"] = _check_trust(f"{p}.transfer.trust", transfer["trust"], transfer["method"], src)
        baseline = c["baseline"]
        if baseline is not None and (baseline not in names or baseline == str(name)):
            raise ConfigError(f"{p}.baseline", baseline, "another condition: " + ", ".join(n for n in names if n != str(name)), src)
        if baseline is None and top["baseline"] != str(name):
            baseline = top["baseline"]
        override = None
        if c["babbling"] is not None:  # over the top-level babbling; the source's stays the top-level one
            merged = check_mapping(f"{p}.babbling", {**babbling, **c["babbling"]}, BABBLING, src)
            override = {k: merged[k] for k in c["babbling"]}
            for key in FRONTIER_KEYS:
                if key in c["babbling"] and merged["goals"] != "frontier":
                    raise ConfigError(f"{p}.babbling.{key}", c["babbling"][key],
                                      f"only with goals: frontier (this condition's goals: {merged['goals']})", src)
        answer = None
        if c["answer_params"]:
            merged = _check_model(f"{p}.answer_params", c["model"], {**(c["params"] or {}), **c["answer_params"]},
                                  target_arm, src)
            answer = {k: merged[k] for k in c["answer_params"]}
        conditions[str(name)] = Condition(str(name), c["model"], params, transfer, c["label"] or str(name), baseline,
                                          override, answer)
    uses_frontier = babbling["goals"] == "frontier" or any(
        (c.babbling or {}).get("goals") == "frontier" for c in conditions.values())
    for key in FRONTIER_KEYS:  # the defaults are written into every config.yaml: only a change counts
        if babbling[key] != BABBLING[key].default and not uses_frontier:
            raise ConfigError(f"babbling.{key}", babbling[key], "only with goals: frontier (no condition babbles "
                              "with it)", src)
    source = check_mapping("source", top["source"], SOURCE, src)
    if source_arm is not None:
        checked = _check_model("source", source["model"], source["params"] or {}, source_arm, src)
        if source["params"]:  # typed as the learner declares them (None stays None: same config)
            source["params"] = checked
        if source["store"]:
            st = Path(source["store"])
            if not st.is_absolute():
                st = (path.parent / st) if (path.parent / st).exists() else (Path.cwd() / st)
            if not st.is_file():
                raise ConfigError("source.store", source["store"], "an existing SQLite sample store", src)
            source["store"] = str(st.resolve())
    faults = []
    for i, f in enumerate(top["faults"] or []):
        faults.append(check_mapping(f"faults[{i}]", f, FAULT, src))
    hosts = {}
    for robot, h in check_mapping("hosts", top["hosts"], HOSTS, src).items():
        if h is None:
            continue
        h = check_mapping(f"hosts.{robot}", h, HOST, src)
        prefix, env = h["prefix"] or [], h["env"] or {}
        if not all(isinstance(a, str) for a in prefix):
            raise ConfigError(f"hosts.{robot}.prefix", prefix, "a list of strings (a command prefix)", src)
        if not all(isinstance(k, str) and isinstance(v, str | int) for k, v in env.items()):
            raise ConfigError(f"hosts.{robot}.env", env, "a mapping of variable names to strings", src)
        hosts[robot] = {"prefix": list(prefix), "env": {k: str(v) for k, v in env.items()}}
    return Experiment(
        on_node_death=top["on_node_death"], max_restarts=top["max_restarts"], faults=faults, hosts=hosts,
        name=top["name"], description=top["description"], path=path, target_arm_path=target_path,
        source_arm_path=source_path, target_arm=target_arm, source_arm=source_arm, samples=top["samples"],
        eval_every=top["eval_every"], runs=top["runs"], seed=top["seed"],
        parallel=default_parallel() if top["parallel"] is None else top["parallel"],
        threshold_m=top["threshold_m"], grid=check_mapping("grid", top["grid"], GRID, src),
        sim=check_mapping("sim", top["sim"], SIM, src), babbling=babbling,
        source=source, timeouts=check_mapping("timeouts", top["timeouts"], TIMEOUTS, src),
        conditions=conditions, raw=data, baseline=top["baseline"], target_arm_data=target_data,
        source_arm_data=source_data,
    )


def _load_arm(path: Path) -> tuple[dict, Arm]:
    """The arm YAML's content (kept for config.yaml) and the arm it describes."""
    data, p = load_yaml(path, "arm", "arm YAML file (see configs/arms/)")
    return data, arm_from_dict(data, source=str(p))


def _check_same_arm(key: str, recorded: dict | None, arm: Arm | None, path: Path | None, src: str) -> None:
    if recorded is None and arm is None:
        return
    if recorded is None or arm is None:
        raise ConfigError(key, recorded, f"the arm that {key.split('.')[1]}_arm names ({path or 'none'})", src)
    have = arm_from_dict(recorded, source=f"{src}: {key}").to_dict()
    diff = sorted(k for k, v in arm.to_dict().items() if have.get(k) != v)
    if diff:
        raise ConfigError(key, {k: recorded.get(k) for k in diff},
                          f"the description in {path} (that file differs in {', '.join(diff)}; "
                          "drop the key arms to use the file as it is)", src)


def load_experiment(path: str | Path, **overrides) -> Experiment:
    data, p = load_yaml(path, "config", "experiment YAML (see configs/experiments/)")
    return experiment_from_dict(data, p.resolve(), overrides)
