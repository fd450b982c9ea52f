"""Bad configs are rejected before anything starts, with the key, the value and what is allowed."""

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from kin_bringup.experiment import experiment_from_dict, load_experiment
from kin_common.errors import ConfigError

SHIPPED = sorted(Path("configs/experiments").glob("*.yaml"))
GOOD = {
    "name": "t", "target_arm": "configs/arms/three_link_target.yaml",
    "source_arm": "configs/arms/three_link_source.yaml", "samples": 300,
    "conditions": {"a": {"model": "wnn"}, "b": {"model": "nswnn", "transfer": {"at": 100}}},
}


def with_(path, value):
    """GOOD with one nested key replaced (value None deletes it)."""
    import copy
    d = copy.deepcopy(GOOD)
    *head, last = path.split(".")
    node = d
    for h in head:
        node = node.setdefault(h, {})
    if value is None:
        node.pop(last, None)
    else:
        node[last] = value
    return d


def test_the_transfer_methods_a_config_allows_are_the_mappings_there_are():
    from kin_bringup.experiment import TRANSFER
    from kin_transfer.mapping import MAPPERS
    assert TRANSFER["method"].choices == tuple(MAPPERS)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_experiments_load(path):
    exp = load_experiment(path)
    assert exp.conditions and exp.samples > 0


def test_good_config_fills_defaults():
    exp = experiment_from_dict(GOOD, Path("x.yaml").resolve())
    assert exp.eval_every == 100 and exp.runs == 10 and exp.babbling["sigma"] == 0.05
    assert exp.conditions["b"].transfer["method"] == "lpa" and exp.needs_source


def test_a_condition_babbles_its_own_way_over_the_top_level_babbling():
    exp = experiment_from_dict(with_("conditions.a.babbling", {"goals": "interest", "regions": 4}), Path("x.yaml").resolve())
    a, b = exp.babbling_of("a"), exp.babbling_of("b")
    assert a["goals"] == "interest" and a["regions"] == 4 and a["sigma"] == exp.babbling["sigma"]
    assert b == exp.babbling and exp.babbling["goals"] == "uniform"  # the others and the source unchanged
    resolved = exp.resolved()  # config.yaml: only the override, and only where there is one
    assert resolved["conditions"]["a"]["babbling"] == {"goals": "interest", "regions": 4}
    assert "babbling" not in resolved["conditions"]["b"]
    again = experiment_from_dict(resolved, Path("x.yaml").resolve())
    assert again.babbling_of("a") == a and again.babbling_of("b") == b


def test_frontier_keys_reach_the_conditions_that_babble_with_frontier_goals():
    data = with_("conditions.a.babbling", {"goals": "frontier"})
    data["babbling"] = {"frontier_reach": 0.1}  # top level, inherited by the frontier condition
    exp = experiment_from_dict(data, Path("x.yaml").resolve())
    assert exp.babbling_of("a")["goals"] == "frontier" and exp.babbling_of("a")["frontier_reach"] == 0.1
    again = experiment_from_dict(exp.resolved(), Path("x.yaml").resolve())  # config.yaml loads back
    assert again.babbling_of("a") == exp.babbling_of("a")


def test_model_params_take_their_parameters_types():
    # an integer for a real-valued parameter would reach rclpy as an INTEGER override of a DOUBLE
    exp = experiment_from_dict(with_("conditions.a", {"model": "llm", "params": {"trim_tolerance": 1, "iterations": 2}}),
                               Path("x.yaml").resolve())
    params = exp.conditions["a"].params
    assert params == {"trim_tolerance": 1.0, "iterations": 2}
    assert type(params["trim_tolerance"]) is float and type(params["iterations"]) is int
    src = experiment_from_dict(with_("source", {"model": "nswnn", "params": {"c": 1}}), Path("x.yaml").resolve()).source
    assert type(src["params"]["c"]) is float  # the source's learner too
    assert experiment_from_dict(GOOD, Path("x.yaml").resolve()).source["params"] is None  # unset stays unset


def test_answer_params_are_checked_typed_and_kept_in_the_resolved_config():
    exp = experiment_from_dict(with_("conditions.a", {"model": "llm", "answer_params": {"spread_damping": 1}}),
                               Path("x.yaml").resolve())
    answer = exp.conditions["a"].answer_params
    assert answer == {"spread_damping": 1.0} and type(answer["spread_damping"]) is float
    assert exp.conditions["b"].answer_params is None
    resolved = exp.resolved()
    assert resolved["conditions"]["a"]["answer_params"] == answer and "answer_params" not in resolved["conditions"]["b"]
    assert experiment_from_dict(resolved, Path("x.yaml").resolve()).conditions["a"].answer_params == answer
    with pytest.raises(ConfigError) as e:  # a parameter of another model
        experiment_from_dict(with_("conditions.a", {"model": "wnn", "answer_params": {"spread_damping": 0.1}}),
                             Path("x.yaml").resolve())
    assert "conditions.a.answer_params" in str(e.value) and "spread_damping" in str(e.value)
    # with the checked transfer too (TrustedModel.answering), and still checked against the model
    checked = experiment_from_dict(with_("conditions.b", {"model": "llm", "transfer": {"at": 100, "trust": {}},
                                                          "answer_params": {"spread_damping": 0.1}}), Path("x.yaml").resolve())
    assert checked.conditions["b"].answer_params == {"spread_damping": 0.1}
    with pytest.raises(ConfigError, match="conditions.b.answer_params"):
        experiment_from_dict(with_("conditions.b", {"model": "llm", "transfer": {"at": 100, "trust": {}},
                                                    "answer_params": {"spread_damping": -1}}), Path("x.yaml").resolve())


def test_trust_verify_needs_the_probe_and_unknown_trust_keys_list_every_key():
    with pytest.raises(ConfigError, match="verify: got 0.3.*probe off"):
        experiment_from_dict(with_("conditions.b.transfer.trust", {"verify": 0.3, "probe": "off"}), Path("x.yaml").resolve())
    with pytest.raises(ConfigError) as e:
        experiment_from_dict(with_("conditions.b.transfer.trust", {"verfy": 0.3}), Path("x.yaml").resolve())
    assert "support_quantile, verify, tolerance_m" in str(e.value)


BAD = [
    ("unknown top key", with_("colour", "red"), "colour"),
    ("missing name", with_("name", None), "name"),
    ("name not a string", with_("name", 3), "name"),
    ("missing samples", with_("samples", None), "samples"),
    ("samples zero", with_("samples", 0), "samples"),
    ("samples negative", with_("samples", -5), "samples"),
    ("samples a string", with_("samples", "many"), "samples"),
    ("samples a float", with_("samples", 1.5), "samples"),
    ("samples a bool", with_("samples", True), "samples"),
    ("runs zero", with_("runs", 0), "runs"),
    ("seed negative", with_("seed", -1), "seed"),
    ("parallel too many", with_("parallel", 99), "parallel"),
    ("eval_every zero", with_("eval_every", 0), "eval_every"),
    ("threshold zero", with_("threshold_m", 0.0), "threshold_m"),
    ("missing target arm file", with_("target_arm", "configs/arms/nope.yaml"), "target_arm"),
    ("missing source arm file", with_("source_arm", "nope.yaml"), "source_arm"),
    ("transfer without source arm", with_("source_arm", None), "conditions.b.transfer"),
    ("no conditions", with_("conditions", {}), "conditions"),
    ("conditions a list", with_("conditions", ["wnn"]), "conditions"),
    ("unknown model", with_("conditions.a.model", "knn"), "conditions.a.model"),
    ("missing model", with_("conditions.a", {"params": {}}), "conditions.a.model"),
    ("unknown condition key", with_("conditions.a.colour", 1), "conditions.a.colour"),
    ("unknown model param", with_("conditions.a.params", {"K": 3}), "conditions.a.params"),
    ("model param out of range", with_("conditions.a.params", {"k": 0}), "conditions.a.params"),
    ("llm neighbourhood too small for the arm", with_("conditions.a", {"model": "llm", "params": {"k": 3}}), "conditions.a.params"),
    ("nswnn bad age", with_("conditions.b.params", {"age": "old"}), "conditions.b.params"),
    ("transfer method", with_("conditions.b.transfer.method", "icp"), "conditions.b.transfer.method"),
    ("transfer at beyond samples", with_("conditions.b.transfer.at", 300), "conditions.b.transfer.at"),
    ("transfer at zero", with_("conditions.b.transfer.at", 0), "conditions.b.transfer.at"),
    ("unknown mapping param", with_("conditions.b.transfer.params", {"cmin": 1}), "conditions.b.transfer.params"),
    ("mapping param out of range", with_("conditions.b.transfer.params", {"c_min": -1.0}), "conditions.b.transfer.params"),
    ("corruption fraction > 1", with_("conditions.b.transfer.corruption", {"fraction": 1.5}), "conditions.b.transfer.corruption.fraction"),
    ("corruption kind", with_("conditions.b.transfer.corruption", {"fraction": 0.1, "kind": "flip"}), "conditions.b.transfer.corruption.kind"),
    ("corruption missing fraction", with_("conditions.b.transfer.corruption", {"kind": "swap"}), "conditions.b.transfer.corruption.fraction"),
    ("oracle threshold negative", with_("conditions.b.transfer.oracle_threshold_m", -0.1), "conditions.b.transfer.oracle_threshold_m"),
    ("trust verify > 1", with_("conditions.b.transfer.trust", {"verify": 1.5}), "conditions.b.transfer.trust.verify"),
    ("trust unknown key", with_("conditions.b.transfer.trust", {"probe_rad": 0.1}), "conditions.b.transfer.trust.probe_rad"),
    ("condition babbling key", with_("conditions.a.babbling", {"goal": "interest"}), "conditions.a.babbling.goal"),
    ("condition babbling goals", with_("conditions.a.babbling", {"goals": "curious"}), "conditions.a.babbling.goals"),
    ("condition babbling frontier reach", with_("conditions.a.babbling", {"goals": "frontier", "frontier_reach": 0.0}),
     "conditions.a.babbling.frontier_reach"),
    ("babbling frontier candidates", with_("babbling", {"frontier_candidates": 0}), "babbling.frontier_candidates"),
    ("frontier key without frontier goals", with_("conditions.a.babbling", {"goals": "interest", "frontier_reach": 0.1}),
     "conditions.a.babbling.frontier_reach"),
    ("top-level frontier key that nothing uses", with_("babbling", {"frontier_candidates": 3}), "babbling.frontier_candidates"),
    ("condition babbling a list", with_("conditions.a.babbling", ["interest"]), "conditions.a.babbling"),
    ("sim mode", with_("sim", {"mode": "warp"}), "sim.mode"),
    ("sim noise negative", with_("sim", {"noise_std": -1.0}), "sim.noise_std"),
    ("babbling unknown key", with_("babbling", {"sigmaa": 0.1}), "babbling.sigmaa"),
    ("babbling T zero", with_("babbling", {"T": 0}), "babbling.T"),
    ("babbling p_home > 1", with_("babbling", {"p_home": 2.0}), "babbling.p_home"),
    ("babbling motor > 1", with_("babbling", {"motor": 1.5}), "babbling.motor"),
    ("condition babbling motor_path", with_("conditions.a.babbling", {"motor_path": "walk"}), "conditions.a.babbling.motor_path"),
    ("grid count tiny", with_("grid", {"count": 1}), "grid.count"),
    ("source model", with_("source", {"model": "gp"}), "source.model"),
    ("source store missing", with_("source", {"store": "nope.db"}), "source.store"),
    ("timeouts unknown", with_("timeouts", {"forever": 1}), "timeouts.forever"),
    ("root not a mapping", ["a", "b"], "<root>"),
]


@pytest.mark.parametrize("what,data,key", BAD, ids=[b[0] for b in BAD])
def test_bad_config_names_key_value_and_allowed(what, data, key):
    with pytest.raises(ConfigError) as e:
        experiment_from_dict(data, Path("bad.yaml").resolve())
    assert e.value.key == key, str(e.value)
    assert "allowed:" in str(e.value) and "got" in str(e.value)


def test_there_are_at_least_30_malformed_inputs():
    assert len(BAD) >= 30


@pytest.mark.parametrize("data", [with_("samples", 0), with_("conditions.a.model", "knn"), "{ not yaml: ["],
                         ids=["range", "model", "yaml"])
def test_kin_run_rejects_bad_config_in_one_line_exit_2(tmp_path, data):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    r = subprocess.run([sys.executable, "-m", "kin_bringup.cli", "run", str(cfg)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("kin: error:") and "allowed" in lines[0], r.stderr
    assert "Traceback" not in r.stderr + r.stdout


def test_command_line_overrides_are_checked():
    with pytest.raises(ConfigError) as e:
        load_experiment("configs/experiments/two_link.yaml", runs=0)
    assert e.value.key == "--runs" and e.value.source == "command line"


@pytest.mark.parametrize("cores, expected", [(1, 1), (2, 2), (32, 16)])
def test_parallel_defaults_to_the_cores_at_most_16(monkeypatch, cores, expected):
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: set(range(cores)))
    exp = experiment_from_dict(GOOD, Path("x.yaml").resolve())
    assert exp.parallel == expected and exp.resolved()["parallel"] == expected  # the resolved value is recorded
    assert experiment_from_dict(with_("parallel", 3), Path("x.yaml").resolve()).parallel == 3  # the config overrides
    assert experiment_from_dict(with_("parallel", 3), Path("x.yaml").resolve(), {"parallel": 1}).parallel == 1
