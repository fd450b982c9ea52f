"""Paired differences to a baseline condition (issue 12 item 5): statistics checked against
numbers computed by hand, pairing by seed (a mutant pairing by position is caught), the
baseline config key, summary.json, the final table and the difference plot."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from kin_bringup.experiment import experiment_from_dict
from kin_common.errors import ConfigError
from kin_eval import paired as P
from kin_eval import plots
from kin_eval.metrics import Evaluation
from kin_eval.results import (
    PAIRED_HEADERS,
    TABLE_HEADERS,
    RunCurve,
    build_summary,
    final_table,
    format_table,
    load_summary,
    table_headers,
    write_results,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
# t quantile 0.975 with 2 degrees of freedom: sqrt(2) * 0.95 / sqrt(1 - 0.95^2) (closed form for df = 2)
T975_DF2 = math.sqrt(2) * 0.95 / math.sqrt(1 - 0.95**2)


def ev(samples: int, rate: float, error: float) -> Evaluation:
    return Evaluation(samples=samples, reaching_rate=rate, mean_error_m=error, threshold_m=0.01, model="wnn")


# Three seeds. The conditions' runs are listed in different seed orders, so pairing by
# position would pair different runs. Per seed (10, 11, 12):
#   scratch rate @100: 0.2 0.3 0.1   @200: 0.5 0.6 0.2   @300 (seed 10 only): 0.8
#   lpa     rate @100: 0.2 0.3 0.1   @200: 0.7 0.7 0.5   @300 (seed 10 only): 0.9
#   differences @100: 0 0 0 (same first samples: zero variance)  @200: 0.2 0.1 0.3  @300: 0.1 (n = 1)
#   errors: lpa - scratch = -0.01, -0.02, -0.03 at 200 (and 0 at 100)
SCRATCH = {10: ([0.2, 0.5, 0.8], [0.05, 0.03, 0.02]), 11: ([0.3, 0.6], [0.05, 0.04]), 12: ([0.1, 0.2], [0.06, 0.05])}
LPA = {12: ([0.1, 0.5], [0.06, 0.02]), 10: ([0.2, 0.7, 0.9], [0.05, 0.02, 0.01]), 11: ([0.3, 0.7], [0.05, 0.02])}


def curves() -> list[RunCurve]:
    out = []
    for cond, table in (("scratch", SCRATCH), ("lpa", LPA)):
        for run, (seed, (rates, errors)) in enumerate(table.items()):
            out.append(RunCurve(cond, run, seed, [ev(100 * (k + 1), r, e) for k, (r, e) in enumerate(zip(rates, errors, strict=True))]))
    return out


def test_paired_point_matches_a_hand_computed_t_interval():
    # d = 0.2, 0.1, 0.3: mean 0.2, sd 0.1, sem 0.1/sqrt(3), t = 2 sqrt(3), p = 1 - sqrt(12/14) (df = 2)
    mean, lo, hi, p = P.paired_point([0.2, 0.1, 0.3])
    half = T975_DF2 * 0.1 / math.sqrt(3)
    assert mean == pytest.approx(0.2)
    assert (lo, hi) == (pytest.approx(0.2 - half), pytest.approx(0.2 + half))
    assert half == pytest.approx(0.248414, abs=1e-6)
    assert p == pytest.approx(1 - math.sqrt(12 / 14))


def test_undefined_intervals_are_nan_not_errors():
    assert all(math.isnan(v) for v in P.paired_point([]))
    mean, lo, hi, p = P.paired_point([0.25])  # one pair: a difference, no interval
    assert mean == 0.25 and math.isnan(lo) and math.isnan(hi) and math.isnan(p)
    mean, lo, hi, p = P.paired_point([0.1, 0.1, 0.1])  # zero variance (0.1 has a rounding residue)
    assert mean == pytest.approx(0.1) and math.isnan(lo) and math.isnan(hi) and math.isnan(p)


def check_hand_computed(section: dict) -> None:
    """The paired section of 'lpa' against 'scratch' for the data above, computed by hand."""
    assert section["baseline"] == "scratch" and section["samples"] == [100, 200, 300]
    assert section["seeds"] == [10, 11, 12]
    rr = section["reaching_rate"]
    assert rr["n"] == [3, 3, 1]
    assert rr["mean_diff"] == [pytest.approx(0.0, abs=1e-12), pytest.approx(0.2), pytest.approx(0.1)]
    half = T975_DF2 * 0.1 / math.sqrt(3)
    assert rr["ci_low"][0] is None and rr["ci_high"][0] is None and rr["p"][0] is None  # zero variance
    assert rr["ci_low"][1] == pytest.approx(0.2 - half) and rr["ci_high"][1] == pytest.approx(0.2 + half)
    assert rr["p"][1] == pytest.approx(1 - math.sqrt(12 / 14))
    assert rr["ci_low"][2] is None and rr["p"][2] is None  # n = 1
    me = section["mean_error_m"]
    # -0.01, -0.02, -0.03: mean -0.02, sd 0.01
    assert me["mean_diff"][1] == pytest.approx(-0.02)
    assert me["ci_high"][1] == pytest.approx(-0.02 + T975_DF2 * 0.01 / math.sqrt(3))


def test_summary_pairs_by_seed_with_hand_computed_numbers():
    s = build_summary("demo", curves(), 1.0, baselines={"lpa": "scratch"})
    assert "paired" not in s["conditions"]["scratch"]  # the baseline itself has none
    check_hand_computed(s["conditions"]["lpa"]["paired"])
    json.dumps(s, allow_nan=False)  # undefined values are null, not NaN


def test_mutant_that_pairs_by_position_fails_the_hand_computed_check(monkeypatch):
    """Mutation check: if runs were paired by their position in per_run instead of by seed, the
    test above would fail (the means agree, the intervals and n=3 zero-variance point do not)."""
    real = P.per_seed

    def by_position(samples, per_run, seeds, where=""):
        return real(samples, per_run, list(range(len(seeds))), where)

    monkeypatch.setattr(P, "per_seed", by_position)
    s = build_summary("demo", curves(), 1.0, baselines={"lpa": "scratch"})
    with pytest.raises(AssertionError):
        check_hand_computed(s["conditions"]["lpa"]["paired"])


def test_only_common_sample_counts_and_seeds_are_paired():
    extra = curves() + [RunCurve("lpa", 3, 99, [ev(100, 0.9, 0.01), ev(400, 1.0, 0.005)])]  # seed 99: lpa only
    section = build_summary("demo", extra, 1.0, baselines={"lpa": "scratch"})["conditions"]["lpa"]["paired"]
    assert section["samples"] == [100, 200, 300]  # 400: lpa only
    assert section["seeds"] == [10, 11, 12]
    assert section["reaching_rate"]["n"] == [3, 3, 1]


def test_a_baseline_without_runs_gives_empty_lists_and_the_table_says_so():
    only = [c for c in curves() if c.condition == "lpa"]
    s = build_summary("demo", only, 1.0, baselines={"lpa": "scratch"})
    section = s["conditions"]["lpa"]["paired"]
    assert section["samples"] == [] and section["reaching_rate"]["n"] == []
    (row,) = final_table(s)
    assert row.cells(True)[-4:] == ("scratch", "0", "no common evaluation", "")


def test_summary_round_trip_and_final_table_with_the_paired_columns(tmp_path):
    write_results(tmp_path, "demo", curves(), 1.0, baselines={"lpa": "scratch"}, provenance={"kin": "x"})
    s = load_summary(tmp_path)
    assert s["provenance"] == {"kin": "x"}
    rr = s["conditions"]["lpa"]["paired"]["reaching_rate"]
    assert math.isnan(rr["ci_low"][0]) and rr["mean_diff"][1] == pytest.approx(0.2)
    rows = final_table(s)
    assert table_headers(rows) == TABLE_HEADERS + PAIRED_HEADERS
    lpa = rows[1]
    assert lpa.paired.baseline == "scratch" and lpa.paired.samples == 300 and lpa.paired.n == 1
    cells = lpa.cells(True)
    assert cells[5:8] == ("scratch", "1", "+0.100 [no CI]")
    assert rows[0].cells(True)[5:] == ("", "", "", "")
    text = format_table(rows)
    assert "Δ rate [95% CI]" in text and "+0.100 [no CI]" in text


def test_final_paired_cell_shows_the_interval():
    two = [c for c in curves() if not (c.seed == 10)]  # seeds 11, 12: last common count 200, n = 2
    s = build_summary("demo", two, 1.0, baselines={"lpa": "scratch"})
    p = final_table(s)[1].paired
    half = 12.706204736174707 * 0.1  # t(0.975, df 1) * sem; d = 0.1, 0.3: sd 0.1 sqrt(2), sem 0.1
    assert p.samples == 200 and p.n == 2 and p.rate_diff == pytest.approx(0.2)
    assert p.rate_ci == (pytest.approx(0.2 - half), pytest.approx(0.2 + half))
    assert final_table(s)[1].cells(True)[6:8] == ("2", f"+0.200 [{0.2 - half:+.3f}, {0.2 + half:+.3f}]")
    assert table_headers(final_table(build_summary("demo", two, 1.0))) == TABLE_HEADERS  # no baseline, no columns


def test_duplicate_seeds_in_a_condition_are_refused():
    dup = curves() + [RunCurve("lpa", 7, 10, [ev(100, 0.2, 0.05)])]
    with pytest.raises(ValueError, match="each seed once"):
        build_summary("demo", dup, 1.0, baselines={"lpa": "scratch"})


def test_extra_metrics_in_a_condition_are_tolerated():
    s = build_summary("demo", curves(), 1.0, baselines={"lpa": "scratch"})
    for cond in s["conditions"].values():
        cond["coverage"] = {"mean": [0.5] * len(cond["samples"]), "std": [0.0] * len(cond["samples"]),
                            "per_run": [[0.5] * len(cond["samples"])] * len(cond["seeds"])}
    section = P.paired_section(s["conditions"]["lpa"], s["conditions"]["scratch"], "scratch",
                               ("reaching_rate", "coverage", "not_there"))
    assert section["coverage"]["mean_diff"] == [0.0, 0.0, 0.0] and "not_there" not in section


# -- the config key ----------------------------------------------------------------------------

CONFIG = {
    "name": "t", "target_arm": "configs/arms/two_link.yaml", "samples": 300,
    "conditions": {"scratch": {"model": "wnn"}, "llm": {"model": "llm"}, "nn": {"model": "nn"}},
}


def load(**changes) -> object:
    import copy

    d = copy.deepcopy(CONFIG)
    for key, value in changes.items():
        if key in d["conditions"]:
            d["conditions"][key]["baseline"] = value
        else:
            d[key] = value
    return experiment_from_dict(d, Path("x.yaml").resolve())


def test_no_baseline_by_default():
    exp = load()
    assert exp.baselines == {} and exp.resolved()["baseline"] is None


def test_top_level_baseline_applies_to_every_other_condition_and_can_be_overridden():
    exp = load(baseline="scratch", nn="llm")
    assert exp.baselines == {"llm": "scratch", "nn": "llm"}  # scratch itself has none
    r = exp.resolved()
    assert r["baseline"] == "scratch" and r["conditions"]["nn"]["baseline"] == "llm"
    assert r["conditions"]["scratch"]["baseline"] is None
    assert load(llm="nn").baselines == {"llm": "nn"}  # a per-condition baseline alone


@pytest.mark.parametrize("changes, key, value", [
    ({"baseline": "scrach"}, "baseline", "scrach"),
    ({"llm": "nope"}, "conditions.llm.baseline", "nope"),
    ({"llm": "llm"}, "conditions.llm.baseline", "llm"),  # itself
    ({"baseline": 3}, "baseline", 3),
])
def test_a_wrong_baseline_is_one_line_naming_key_value_and_the_conditions(changes, key, value):
    with pytest.raises(ConfigError) as e:
        load(**changes)
    msg = str(e.value)
    assert e.value.key == key and e.value.value == value and "\n" not in msg
    if isinstance(value, str):
        assert "scratch" in msg and "nn" in msg and "allowed:" in msg


# -- the plot ------------------------------------------------------------------------------

def test_kin_plot_draws_the_difference_curves_only_with_a_baseline(tmp_path):
    write_results(tmp_path / "a", "demo", curves(), 1.0, baselines={"lpa": "scratch"})
    written = plots.plot_results(tmp_path / "a")
    assert tmp_path / "a" / plots.PAIRED_PNG in written
    assert (tmp_path / "a" / plots.PAIRED_PNG).read_bytes().startswith(PNG_MAGIC)
    fig = plots.plot_paired(load_summary(tmp_path / "a"))
    (ax_rate, ax_err) = fig.axes
    (line,) = [ln for ln in ax_rate.get_lines() if ln.get_label() == "lpa − scratch"]
    np.testing.assert_allclose(line.get_ydata(), [0.0, 0.2, 0.1], atol=1e-12)
    assert any(np.allclose(ln.get_ydata(), 0.0) and len(set(ln.get_ydata())) == 1 for ln in ax_rate.get_lines()
               if ln is not line)  # the zero line
    assert ax_rate.collections, "no confidence band"
    write_results(tmp_path / "b", "demo", curves(), 1.0)
    assert tmp_path / "b" / plots.PAIRED_PNG not in plots.plot_results(tmp_path / "b")
    assert not (tmp_path / "b" / plots.PAIRED_PNG).exists()


def test_coverage_is_paired_when_both_conditions_measured_it():
    cov = {"scratch": 0.30, "lpa": 0.45}
    with_cov = [RunCurve(c.condition, c.run, c.seed, [Evaluation(**{**e.__dict__, "coverage": cov[c.condition] + 0.01 * c.seed})
                                                    for e in c.evaluations]) for c in curves()]
    s = build_summary("demo", with_cov, 1.0, baselines={"lpa": "scratch"})
    section = s["conditions"]["lpa"]["paired"]
    assert section["coverage"]["mean_diff"] == [pytest.approx(0.15)] * 3  # same seed: the 0.01 * seed cancels
    assert section["coverage"]["ci_low"][1] is None  # every pair the same
    assert len([ax for ax in plots.plot_paired(s).axes if ax.get_visible()]) == 3
    assert "coverage" not in build_summary("demo", curves(), 1.0, baselines={"lpa": "scratch"})["conditions"]["lpa"]["paired"]


def test_many_conditions_are_drawn_one_panel_per_kind_of_transfer(tmp_path):
    """A sweep's config gives the kinds of transfer (none, clean, each corruption): with more
    than 8 conditions the curves get a panel per kind with its conditions' baselines dashed, the
    differences a row per kind, in the same colours; a few conditions stay in one panel."""
    clean = {"method": "lpa", "corruption": None}
    noisy = {"method": "lpa", "corruption": {"fraction": 0.3, "kind": "gaussian_x", "size": 0.05}}
    extra = [f"lpa_{i}" for i in range(5)] + [f"lpa_30_{i}" for i in range(2)]
    config = {"conditions": {"scratch": {"model": "llm", "transfer": None}, "lpa": {"model": "llm", "transfer": clean},
                             **{n: {"transfer": noisy if "30" in n else clean} for n in extra},
                             "lpa_30": {"model": "llm", "transfer": noisy}}}
    groups = plots.condition_groups(config)
    noisy_title = "transfer, 30 % corrupted (gaussian_x, 5 cm)"
    assert groups == {"without transfer": ["scratch"], "clean transfer": ["lpa"] + extra[:5],
                      noisy_title: extra[5:] + ["lpa_30"]}
    assert plots.condition_groups({"conditions": {"a": {"transfer": None}, "b": {}}}) is None  # one kind
    assert plots.condition_groups(None) is None and plots.condition_groups({"conditions": []}) is None
    odd = plots.condition_groups({"conditions": {"a": {}, "b": {"transfer": {"corruption": {"fraction": "30%"}}}}})
    assert list(odd) == ["without transfer", "transfer, corruption {'fraction': '30%'}"]  # named, no crash

    lpa = [c for c in curves() if c.condition == "lpa"]
    runs = curves() + [RunCurve(n, c.run, c.seed, c.evaluations) for n in extra + ["lpa_30"] for c in lpa]
    write_results(tmp_path, "demo", runs, 1.0, baselines={n: "scratch" for n in ["lpa", "lpa_30", *extra]})
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    assert plots.load_groups(tmp_path) == groups
    written = {p.name for p in plots.plot_results(tmp_path)}
    assert {plots.REACHING_RATE_PNG, plots.PAIRED_PNG} <= written

    s = load_summary(tmp_path)
    panels = [ax for ax in plots.plot_curves(s, "reaching_rate", groups=groups).axes if ax.get_visible()]
    assert [ax.get_title() for ax in panels] == list(groups)
    labels = [[ln.get_label() for ln in ax.get_lines()] for ax in panels]
    assert labels[0] == ["scratch"] and labels[1] == ["lpa", *extra[:5], "scratch (baseline)"]
    assert labels[2] == [*extra[5:], "lpa_30", "scratch (baseline)"]
    ref = [ln for ln in panels[1].get_lines() if ln.get_label() == "scratch (baseline)"][0]
    np.testing.assert_allclose(ref.get_ydata(), s["conditions"]["scratch"]["reaching_rate"]["mean"])
    assert ref.get_linestyle() == "--" and len(panels[1].collections) == 6  # a band per condition, none for the baseline
    curve_colour = {ln.get_label(): ln.get_color() for ax in panels for ln in ax.get_lines()}

    fig = plots.plot_paired(s, groups=groups)
    visible = [ax for ax in fig.axes if ax.get_visible()]
    assert len(visible) == 2 * 2  # two kinds with pairs (scratch has none) x two metrics
    assert [ax.get_title() for ax in visible] == ["clean transfer"] * 2 + [noisy_title] * 2
    (line,) = [ln for ln in visible[0].get_lines() if ln.get_label() == "lpa − scratch"]
    np.testing.assert_allclose(line.get_ydata(), [0.0, 0.2, 0.1], atol=1e-12)
    assert [ln.get_label() for ln in visible[2].get_lines() if "−" in ln.get_label()] == [
        f"{n} − scratch" for n in [*extra[5:], "lpa_30"]]
    for ax in visible:
        for ln in ax.get_lines():
            if "−" in ln.get_label():
                assert ln.get_color() == curve_colour[ln.get_label().split(" − ")[0]]  # the same colours
    legends = [ax.get_legend() for ax in visible if ax.get_legend() is not None]
    assert len(legends) == 2 and [t.get_text() for t in legends[1].get_texts()] == [
        f"{n} − scratch" for n in [*extra[5:], "lpa_30"]]  # one per row, every condition of the row

    # few conditions, or no usable config: every condition in one panel, as before
    few = tmp_path / "few"
    write_results(few, "demo", curves(), 1.0, baselines={"lpa": "scratch"})
    (few / "config.yaml").write_text(yaml.safe_dump({"conditions": {"scratch": {"transfer": None}, "lpa": {"transfer": clean}}}))
    assert plots.load_groups(few) is not None and plots.groups_for(few, load_summary(few)) is None
    assert plots.groups_for(tmp_path, s) == groups
    (tmp_path / "config.yaml").write_text("conditions: [unclosed")
    assert plots.load_groups(tmp_path) is None
    assert len([ax for ax in plots.plot_curves(s, "reaching_rate").axes if ax.get_visible()]) == 1
