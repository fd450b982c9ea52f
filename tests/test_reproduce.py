"""`kin reproduce` on a tiny results page and config: the markers are parsed, every quoted
figure is set beside the reproduced one and flagged when it differs at the quoted rounding, the
plots are copied under docs/img. No real sweep runs: a stand-in writes the results folder."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from rich.console import Console

from kin_bringup.cli import main
from kin_bringup.reproduce import Quoted, copy_plots, parse_results, reproduce, verdict
from kin_common.errors import ConfigError
from kin_eval.metrics import Evaluation
from kin_eval.results import RunCurve, write_results

ARM = str(Path("configs/arms/two_link.yaml").resolve())
PAGE = """# Results

## 1. Tiny arm

| condition | reaching rate |
|---|---|
| a | 0.150 ± 0.050 |

<!-- reproduce tiny: configs/tiny.yaml
a rate 0.150 ± 0.050
a error_mm 20.0 ± 5.0
a rate@100 0.10
b rate 0.3
b within_1cm_pct 75.5 ± 8.3
-->

## 2. Other

<!-- reproduce other: configs/other.yaml
a rate 0.9
-->
"""


def ev(samples, rate, error):
    return Evaluation(samples=samples, reaching_rate=rate, mean_error_m=error, threshold_m=0.01, model="wnn")


@pytest.fixture
def page(tmp_path):
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "results.md").write_text(PAGE)
    (tmp_path / "configs").mkdir()
    for name in ("tiny", "other"):
        (tmp_path / "configs" / f"{name}.yaml").write_text(yaml.safe_dump({
            "name": name, "target_arm": ARM, "samples": 200, "eval_every": 100, "runs": 2,
            "conditions": {"a": {"model": "wnn"}, "b": {"model": "nn"}}}))
    return docs / "results.md"


def fake_run(calls, rates):
    """A stand-in for run_experiment: writes summary.json (two runs per condition, final reaching
    rates `rates[condition]` as the two runs' values), transfer.json and the plots."""
    def run(config, *, runs=None, out=None, console=None, force=False):
        calls.append({"config": config, "runs": runs, "out": out, "force": force})
        out = Path(out)
        curves = [RunCurve(cond, r, r, [ev(100, 0.1, 0.03), ev(200, v, 0.02 + 0.005 * (2 * r - 1))])
                  for cond, values in rates.items() for r, v in enumerate(values)]
        write_results(out, Path(config).stem, curves, 1.0)
        (out / "transfer.json").write_text(json.dumps({"runs": [
            {"condition": "b", "run": 0, "share_within_0_01_m": 0.672},
            {"condition": "b", "run": 1, "share_within_0_01_m": 0.838}]}))
        for plot in ("reaching_rate", "mean_error"):
            (out / f"{plot}.png").write_bytes(b"png " + plot.encode())
        return 0
    return run


def test_markers_are_parsed_with_their_rounding(page):
    tiny, other = parse_results(page)
    assert (tiny.name, tiny.config, tiny.section) == ("tiny", page.parent.parent / "configs/tiny.yaml", "1. Tiny arm")
    assert other.section == "2. Other" and other.figures[0].mean == 0.9
    a_rate, a_err, a_at, b_rate, b_share = tiny.figures
    assert (a_rate.condition, a_rate.figure, a_rate.at, a_rate.mean, a_rate.std) == ("a", "rate", None, 0.15, 0.05)
    assert (a_rate.decimals, a_rate.std_decimals, a_err.decimals, a_at.at, a_at.decimals) == (3, 3, 1, 100, 2)
    assert b_rate.std is None and b_rate.decimals == 1 and b_share.figure == "within_1cm_pct"
    assert a_rate.line == PAGE.splitlines().index("a rate 0.150 ± 0.050") + 1


@pytest.mark.parametrize("line", ["a speed 0.1", "a rate fast", "a rate 0.1 +- 0.2", "rate 0.1"])
def test_a_malformed_figure_line_names_its_line(page, line):
    page.write_text(PAGE.replace("b rate 0.3", line))
    with pytest.raises(ConfigError) as e:
        parse_results(page)
    assert e.value.key == f"{page}:{PAGE.splitlines().index('b rate 0.3') + 1}" and "<condition>" in e.value.allowed


def test_a_page_without_markers_is_an_error(tmp_path):
    (tmp_path / "r.md").write_text("# nothing marked\n")
    with pytest.raises(ConfigError, match="no reproduce markers"):
        parse_results(tmp_path / "r.md")


@pytest.mark.parametrize("got, expected", [
    ((0.1504, 0.0504), "same"),  # rounds to the quoted 0.150 ± 0.050
    ((0.1496, 0.0496), "same"),
    ((0.1506, 0.050), "differs"),  # 0.151
    ((0.150, 0.0506), "differs"),  # the std differs at its rounding
    ((float("nan"), 0.0), "differs"),
    (None, "missing"),
])
def test_verdict_at_the_quoted_rounding(got, expected):
    q = Quoted("a", "rate", None, 0.150, 0.050, 3, 3, 1)
    assert verdict(q, got) == expected


def test_reproduce_runs_compares_flags_and_copies_the_plots(page, tmp_path):
    calls = []
    # a: runs 0.10 and 0.20 -> 0.150 ± 0.050 (same); b: 0.36 (quoted 0.3 -> 0.4 at one decimal: differs)
    run = fake_run(calls, {"a": [0.10, 0.20], "b": [0.36, 0.36]})
    console = Console(record=True, width=200)
    img = page.parent / "img"
    (img).mkdir()
    (img / "tiny_workspace.png").write_bytes(b"old")  # not produced by this run: left as it is
    code = reproduce(page, only=["tiny"], results_root=tmp_path / "results", console=console, run=run)
    out = console.export_text()
    assert code == 1  # one figure differs
    assert calls == [{"config": str(page.parent.parent / "configs/tiny.yaml"), "runs": None,
                      "out": str(tmp_path / "results" / "tiny"), "force": True}]
    cells = [[c.strip() for c in line.split("│")[1:-1]] for line in out.splitlines() if line.startswith("│")]
    rows = {(c[0], c[1]): " ".join(c[2:]) for c in cells}
    assert "0.150 ± 0.050" in rows[("a", "rate")] and "DIFFERS" not in rows[("a", "rate")]
    assert "20.0 ± 5.0" in rows[("a", "error_mm")] and "DIFFERS" not in rows[("a", "error_mm")]
    assert "0.10" in rows[("a", "rate@100")] and "DIFFERS" not in rows[("a", "rate@100")]
    assert "0.3" in rows[("b", "rate")] and "0.4" in rows[("b", "rate")] and "DIFFERS" in rows[("b", "rate")]
    assert "75.5 ± 8.3" in rows[("b", "within_1cm_pct")] and "DIFFERS" not in rows[("b", "within_1cm_pct")]
    assert "5 quoted figures: 4 reproduced, 1 differ, 0 missing" in out and "total" in out
    assert (img / "tiny_reaching_rate.png").read_bytes() == b"png reaching_rate"
    assert (img / "tiny_mean_error.png").read_bytes() == b"png mean_error"
    assert (img / "tiny_workspace.png").read_bytes() == b"old"
    assert not (img / "other_reaching_rate.png").exists()


def test_everything_reproduced_exits_0_and_a_quick_check_leaves_docs_img_alone(page, tmp_path):
    calls = []
    run = fake_run(calls, {"a": [0.10, 0.20], "b": [0.30, 0.30]})
    page.write_text(PAGE.replace("b within_1cm_pct 75.5 ± 8.3\n", "").replace("a rate 0.9", "a rate 0.2"))
    console = Console(record=True, width=200)
    assert reproduce(page, runs=2, results_root=tmp_path / "results", console=console, run=run) == 0
    assert [c["out"] for c in calls] == [str(tmp_path / "results" / "reproduce_runs2" / n) for n in ("tiny", "other")]
    assert all(c["runs"] == 2 and c["force"] for c in calls)
    assert not (page.parent / "img").exists()


def test_a_missing_figure_is_flagged(page, tmp_path):
    run = fake_run([], {"a": [0.10, 0.20]})  # no condition b at all
    console = Console(record=True, width=200)
    assert reproduce(page, only=["tiny"], results_root=tmp_path / "r", console=console, run=run) == 1
    out = console.export_text()
    assert "MISSING" in out and "4 reproduced, 0 differ, 1 missing" in out  # b's share comes from transfer.json


def test_dry_run_lists_without_running(page, tmp_path):
    console = Console(record=True, width=200)
    assert reproduce(page, dry_run=True, console=console, run=lambda *a, **k: pytest.fail("ran")) == 0
    out = console.export_text()
    assert "tiny:" in out and "other:" in out and "2 conditions x 2 runs" in out and "5 quoted figures" in out


def test_only_unknown_name_is_a_one_line_error(page, capsys):
    assert main(["reproduce", "--results-md", str(page), "--only", "tiny,nope", "--dry-run"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--only" in err[0] and "nope" in err[0] and "tiny, other" in err[0]


def test_copy_plots_uses_the_docs_img_names(tmp_path):
    (tmp_path / "res").mkdir()
    (tmp_path / "res" / "workspace.png").write_bytes(b"w")
    assert copy_plots(tmp_path / "res", "x", tmp_path / "img") == [tmp_path / "img" / "x_workspace.png"]


def test_copy_plots_covers_every_plot_the_results_page_shows():
    # docs/results.md shows docs/img/<experiment>_<plot>.png; kin reproduce must refresh each kind
    import re

    from kin_bringup.reproduce import PLOTS

    names = {e.name for e in parse_results("docs/results.md")}
    shown = set(re.findall(r"img/([a-z0-9_]+)\.png", Path("docs/results.md").read_text()))
    for img in shown:
        name = max((n for n in names if img.startswith(n + "_")), key=len, default=None)
        assert name is not None, img
        assert img[len(name) + 1:] in PLOTS, img


def test_the_shipped_results_page_marks_existing_configs():
    entries = parse_results("docs/results.md")
    assert {e.name for e in entries} >= {"two_link", "three_link", "three_link_transfer", "two_link_transfer", "corrupt_transfer"}
    for e in entries:
        assert e.config.is_file() and e.figures, e.name
