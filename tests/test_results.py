"""The results folder (summary.json, curves.csv), the final table and the plots."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from kin_common import origins
from kin_eval import grid as G
from kin_eval import plots
from kin_eval.metrics import Evaluation
from kin_eval.results import (
    CURVE_COLUMNS,
    RunCurve,
    build_summary,
    final_table,
    format_table,
    load_curves,
    load_summary,
    write_results,
)
from kin_sim.arm import load_arm

TWO_LINK = Path(__file__).resolve().parents[1] / "configs" / "arms" / "two_link.yaml"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def ev(samples: int, rate: float, error: float, model: str = "wnn") -> Evaluation:
    return Evaluation(samples=samples, reaching_rate=rate, mean_error_m=error, threshold_m=0.01, model=model,
                      median_error_m=error / 2, max_error_m=error * 3, goals=100, invalid=0)  # fmt: skip


def make_curves() -> list[RunCurve]:
    """Two conditions; 'lpa' run 2 was interrupted after its first evaluation."""
    out = []
    for run, seed in enumerate((11, 12, 13)):
        out.append(RunCurve("wnn", run, seed, [ev(100 * k, 0.1 * k + 0.01 * run, 0.1 / k + 0.001 * run) for k in (1, 2, 3)]))
    for run, seed in enumerate((21, 22, 23)):
        ks = (1,) if run == 2 else (1, 2, 3)
        out.append(RunCurve("lpa", run, seed, [ev(100 * k, 0.2 * k + 0.02 * run, 0.05 / k, "nswnn") for k in ks]))
    return out


def test_summary_follows_the_contract_schema_and_statistics():
    s = build_summary("demo", make_curves(), wall_time_s=12.5)
    assert set(s) == {"experiment", "runs", "threshold_m", "wall_time_s", "conditions"}
    assert (s["experiment"], s["runs"], s["threshold_m"], s["wall_time_s"]) == ("demo", 3, 0.01, 12.5)
    assert list(s["conditions"]) == ["wnn", "lpa"]  # order of first appearance
    w = s["conditions"]["wnn"]
    assert w["samples"] == [100, 200, 300]
    table = np.array([[0.1 * k + 0.01 * run for k in (1, 2, 3)] for run in range(3)])
    np.testing.assert_allclose(w["reaching_rate"]["per_run"], table)
    np.testing.assert_allclose(w["reaching_rate"]["mean"], table.mean(axis=0))
    np.testing.assert_allclose(w["reaching_rate"]["std"], table.std(axis=0))  # ddof=0
    assert set(w["mean_error_m"]) == {"mean", "std", "per_run"}
    assert w["runs_per_point"] == [3, 3, 3] and w["seeds"] == [11, 12, 13]
    json.dumps(s, allow_nan=False)


def test_unequal_runs_are_aligned_on_samples():
    lpa = build_summary("demo", make_curves(), 1.0)["conditions"]["lpa"]
    assert lpa["samples"] == [100, 200, 300]
    assert lpa["runs_per_point"] == [3, 2, 2]
    assert lpa["reaching_rate"]["per_run"][2] == [pytest.approx(0.24), None, None]
    # mean over the runs that have the point: at 200 only runs 0 and 1
    assert lpa["reaching_rate"]["mean"][1] == pytest.approx((0.4 + 0.42) / 2)
    assert lpa["reaching_rate"]["mean"][0] == pytest.approx((0.2 + 0.22 + 0.24) / 3)


def test_nan_errors_become_null_and_come_back_as_nan(tmp_path):
    curves = [RunCurve("c", 0, 1, [ev(100, 0.0, math.nan), ev(200, 0.5, 0.02)])]
    write_results(tmp_path, "nan", curves, 1.0)
    raw = json.loads((tmp_path / "summary.json").read_text())
    assert raw["conditions"]["c"]["mean_error_m"]["mean"][0] is None
    back = load_summary(tmp_path)
    assert math.isnan(back["conditions"]["c"]["mean_error_m"]["mean"][0])
    assert math.isnan(load_curves(tmp_path)[0].evaluations[0].mean_error_m)


def test_write_and_load_round_trip(tmp_path):
    curves = make_curves()
    summary = write_results(tmp_path / "out", "demo", curves, wall_time_s=3.0, runs=3)
    assert json.loads((tmp_path / "out" / "summary.json").read_text()) == summary
    loaded = load_summary(tmp_path / "out")
    assert loaded["conditions"]["wnn"] == summary["conditions"]["wnn"]
    assert loaded["conditions"]["lpa"]["reaching_rate"]["per_run"][2][1:] == [pytest.approx(math.nan, nan_ok=True)] * 2
    lines = (tmp_path / "out" / "curves.csv").read_text().splitlines()
    assert lines[0] == ",".join(CURVE_COLUMNS)
    assert len(lines) == 1 + sum(len(c.evaluations) for c in curves)
    assert load_curves(tmp_path / "out" / "curves.csv") == curves
    # the summary can be rebuilt from curves.csv alone
    assert build_summary("demo", load_curves(tmp_path / "out"), 3.0, runs=3) == summary


def test_inconsistent_inputs_are_rejected():
    mixed = [RunCurve("a", 0, 0, [ev(100, 0.1, 0.1)]), RunCurve("a", 1, 1, [Evaluation(100, 0.1, 0.1, 0.02, "m")])]
    with pytest.raises(ValueError, match="threshold_m"):
        build_summary("x", mixed, 0.0)
    twice = [RunCurve("a", 0, 0, [ev(100, 0.1, 0.1), ev(100, 0.2, 0.1)])]
    with pytest.raises(ValueError, match="twice"):
        build_summary("x", twice, 0.0)


def test_final_table_rows_and_text():
    rows = final_table(build_summary("demo", make_curves(), 1.0))
    assert [r.condition for r in rows] == ["wnn", "lpa"]
    wnn, lpa = rows
    assert (wnn.samples, wnn.runs) == (300, 3)
    assert wnn.rate_mean == pytest.approx(0.31) and wnn.rate_std == pytest.approx(np.std([0.3, 0.31, 0.32]))
    assert lpa.runs == 2 and lpa.rate_mean == pytest.approx(0.61)
    text = format_table(rows)
    lines = text.splitlines()
    assert lines[0].startswith("condition") and set(lines[1]) <= {"-", "+"}
    assert "0.310 ± 0.008" in lines[2] and lines[3].startswith("lpa")
    assert len(lines) == 4


# -- plots ----------------------------------------------------------------------------------


def assert_png(path: Path, min_kb: float = 10) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC and len(data) > min_kb * 1024


def test_curve_plots_draw_the_summary_means(tmp_path):
    s = build_summary("demo", make_curves(), 1.0)
    for metric in ("reaching_rate", "mean_error_m"):
        fig = plots.plot_curves(s, metric, tmp_path / f"{metric}.png")
        ax = fig.axes[0]
        lines = {ln.get_label(): ln for ln in ax.get_lines()}
        for name, cond in s["conditions"].items():
            np.testing.assert_array_equal(lines[name].get_xdata(), cond["samples"])
            np.testing.assert_allclose(lines[name].get_ydata(), cond[metric]["mean"])
        assert len(ax.collections) == 2  # one spread band per condition
        assert "(m)" in ax.get_ylabel() or "1 cm" in ax.get_ylabel()
        assert "samples" in ax.get_xlabel()
        assert_png(tmp_path / f"{metric}.png")
    assert "threshold 1 cm" in lines  # the threshold line on the error plot
    with pytest.raises(ValueError, match="metric"):
        plots.plot_curves(s, "speed")


def test_spread_band_is_mean_plus_minus_std():
    s = build_summary("demo", make_curves(), 1.0)
    ax = plots.plot_curves(s, "mean_error_m").axes[0]
    band = ax.collections[0].get_paths()[0].vertices
    cond = s["conditions"]["wnn"]["mean_error_m"]
    top = np.array(cond["mean"]) + np.array(cond["std"])
    for x, y in zip(s["conditions"]["wnn"]["samples"], top, strict=True):
        assert np.any(np.isclose(band[:, 0], x) & np.isclose(band[:, 1], y))


def test_workspace_plot_shows_grid_and_samples_by_origin(tmp_path):
    arm = load_arm(TWO_LINK)
    grid = G.test_grid(arm)
    rng = np.random.default_rng(0)
    x = arm.fk(arm.sample_q(rng, 300))
    origin = np.repeat([origins.OWN, origins.TRANSFERRED, origins.CORRESPONDENCE], [200, 80, 20])
    fig = plots.plot_workspace(arm, grid, x, origin, tmp_path / "ws.png")
    ax = fig.axes[0]
    scatters = {c.get_label(): c.get_offsets() for c in ax.collections}
    np.testing.assert_array_equal(scatters["own (200)"], x[:200])
    np.testing.assert_array_equal(scatters["transferred (80)"], x[200:280])
    np.testing.assert_array_equal(scatters["correspondence (20)"], x[280:])
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    np.testing.assert_array_equal(np.column_stack(lines[f"test grid ({len(grid)})"].get_data()), grid)
    np.testing.assert_allclose(np.column_stack(lines["arm at home"].get_data())[-1], arm.fk(arm.home))
    assert len(ax.images) == 1 and ax.images[0].get_array().shape == G.reachable_region(arm).mask.shape
    assert_png(tmp_path / "ws.png", min_kb=20)
    with pytest.raises(ValueError, match="origin"):
        plots.plot_workspace(arm, grid, x, origin[:10])


def test_plot_results_redraws_everything_from_the_folder(tmp_path):
    arm = load_arm(TWO_LINK)
    write_results(tmp_path, "demo", make_curves(), 1.0)
    assert [p.name for p in plots.plot_results(tmp_path)] == ["reaching_rate.png", "mean_error.png"]
    x = arm.fk(arm.sample_q(np.random.default_rng(1), 50))
    plots.save_workspace_data(tmp_path, arm, G.test_grid(arm), x, np.zeros(50, int), label="wnn run 0")
    w = plots.load_workspace_data(tmp_path)
    assert w.arm.name == "two_link" and w.label == "wnn run 0"
    np.testing.assert_array_equal(w.x, x)
    written = plots.plot_results(tmp_path)
    assert [p.name for p in written] == ["reaching_rate.png", "mean_error.png", "workspace.png"]
    for p in written:
        assert_png(p)


def test_learner_cpu_is_summarised_where_measured():
    curves = make_curves()
    assert all("learner_cpu_s" not in c for c in build_summary("demo", curves, 1.0)["conditions"].values())
    for c, cpu in zip(curves, (0.5, 1.5, None, 2.0, 4.0, 3.0), strict=True):
        c.learner_cpu_s = cpu
    s = build_summary("demo", curves, 1.0)["conditions"]
    assert s["wnn"]["learner_cpu_s"] == {"mean": 1.0, "std": 0.5, "per_run": [0.5, 1.5, None]}
    assert s["lpa"]["learner_cpu_s"]["mean"] == pytest.approx(3.0)
    json.dumps(s, allow_nan=False)
