"""report.html (issue 15 item 5): one self-contained page per results folder, checked by
parsing it: every plot an <img> whose data: URI decodes to a PNG, the tables' numbers equal to
summary.json's, all text escaped, nothing fetched from elsewhere, made from the folder alone."""

from __future__ import annotations

import base64
import json
import shutil
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
import yaml

from kin_bringup.cli import main as kin
from kin_bringup.experiment import load_experiment
from kin_common.provenance import collect, write_provenance
from kin_eval import plots, report
from kin_eval.metrics import Evaluation
from kin_eval.results import RunCurve, write_results
from kin_sim.arm import load_arm

ROOT = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
ODD = 'lpa <b>&"x"'  # a condition name that must come out as text, not markup


class Page(HTMLParser):
    """The parts of report.html a test looks at: images, tables (cells with their data-value),
    every tag and attribute, and the text."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.images: list[dict[str, str]] = []
        self.tables: dict[str, list[list[tuple[str, str | None]]]] = {}
        self.tags: list[tuple[str, dict]] = []
        self.text: list[str] = []
        self._table: str | None = None
        self._cell: list[str] | None = None
        self._value: str | None = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags.append((tag, a))
        if tag == "img":
            self.images.append(a)
        elif tag == "table":
            self._table = a.get("id", f"table{len(self.tables)}")
            self.tables[self._table] = []
        elif tag == "tr" and self._table is not None:
            self.tables[self._table].append([])
        elif tag in ("td", "th") and self._table is not None:
            self._cell, self._value = [], a.get("data-value")

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.tables[self._table][-1].append(("".join(self._cell).strip(), self._value))
            self._cell = None
        elif tag == "table":
            self._table = None

    def handle_data(self, data):
        self.text.append(data)
        if self._cell is not None:
            self._cell.append(data)

    def rows(self, table: str) -> list[list[tuple[str, str | None]]]:
        return [r for r in self.tables[table] if r]


def parse(path: Path) -> Page:
    p = Page()
    p.feed(path.read_text(encoding="utf-8"))
    p.close()
    return p


def ev(samples, rate, error):
    return Evaluation(samples=samples, reaching_rate=rate, mean_error_m=error, threshold_m=0.01, model="wnn",
                      median_error_m=error, max_error_m=2 * error, goals=100, invalid=0)


def make_folder(tmp_path: Path) -> Path:
    """A results folder as kin run leaves it, from an arm file that is deleted afterwards."""
    arm_file = tmp_path / "arms" / "two_link.yaml"
    arm_file.parent.mkdir()
    shutil.copy(ROOT / "configs" / "arms" / "two_link.yaml", arm_file)
    cfg = tmp_path / "exp.yaml"
    cfg.write_text(yaml.safe_dump({
        "name": "demo", "description": "a <demo> & its report", "target_arm": str(arm_file), "samples": 300,
        "baseline": "scratch", "conditions": {"scratch": {"model": "wnn"}, ODD: {"model": "nn"}}}))
    exp = load_experiment(cfg)
    d = tmp_path / "results"
    d.mkdir()
    (d / "config.yaml").write_text(yaml.safe_dump(exp.resolved(), sort_keys=False))
    write_provenance(d, collect(["kin", "run", str(cfg)]))
    rng = np.random.default_rng(3)
    curves = []
    for name, lift in (("scratch", 0.0), (ODD, 0.1)):
        for run in range(3):
            curves.append(RunCurve(name, run, 7 + run, [ev(100 * k, float(min(1, 0.2 * k + lift + rng.uniform(0, 0.05))),
                                                           float(0.05 / k + rng.uniform(0, 0.01))) for k in (1, 2, 3)]))
    write_results(d, "demo", curves, 12.0, runs=3, baselines=exp.baselines, provenance={"kin": "0.1.0"})
    arm = load_arm(arm_file)
    grid = np.array([[0.5, 0.5], [0.8, 0.1]])
    plots.save_workspace_data(d, arm, grid, rng.uniform(-1, 1, (50, 2)), rng.integers(0, 2, 50), label="scratch, run 0")
    (d / "transfer.json").write_text(json.dumps({
        "transfers": 2, "abandoned": 1, "share_within_0_01_m": {"mean": 0.9275, "std": 0.0}, "fit_time_s": {"mean": 1.5, "max": 1.5},
        "runs": [{"condition": ODD, "run": 0, "seed": 7, "status": "done", "method": "lpa", "pairs": 900,
                  "mapped_points": 5000, "share_within_0_01_m": 0.9275, "share_within_0_005_m": 0.8,
                  "errors": {"mean": 0.004, "p90": 0.009}, "out_of_limits_share": 0.01, "n_components": 12,
                  "corruption": {"fraction": 0.3, "kind": "gaussian_x", "size": 0.05, "corrupted_points": 1500},
                  "oracle": {"threshold_m": None, "kept": 5000}, "published_points": 5000, "fit_time_s": 1.5},
                 {"condition": ODD, "run": 1, "seed": 8, "status": "abandoned", "reason": "no <source> answer",
                  "method": "lpa", "pairs": 3, "mapped_points": 0, "share_within_0_01_m": None}]}))
    (d / "failures.json").write_text(json.dumps([{"condition": ODD, "run": 2, "seed": 9, "error": "learner died <x>"}]))
    shutil.rmtree(tmp_path / "arms")  # from here on the folder is all there is
    return d


@pytest.fixture
def folder(tmp_path):
    return make_folder(tmp_path)


def test_every_plot_is_an_embedded_png(folder):
    out = report.write_report(folder)
    assert out == folder / "report.html"
    page = parse(out)
    titles = {img.get("title") for img in page.images}
    assert {plots.REACHING_RATE_PNG, plots.MEAN_ERROR_PNG, plots.PAIRED_PNG, plots.WORKSPACE_PNG} <= titles
    for img in page.images:
        src = img["src"]
        assert src.startswith("data:image/png;base64,"), src[:40]
        assert base64.b64decode(src.split(",", 1)[1], validate=True).startswith(PNG_MAGIC)
        assert img.get("alt")


def test_final_table_numbers_equal_the_summary(folder):
    report.write_report(folder)
    page = parse(folder / "report.html")
    summary = json.loads((folder / "summary.json").read_text())
    rows = page.rows("final")
    header, body = rows[0], rows[1:]
    assert [c for c, _ in header] == list(report.FINAL_HEADERS)  # no coverage measured here
    assert [r[0][0] for r in body] == list(summary["conditions"])  # the odd name as text
    for row in body:
        c = summary["conditions"][row[0][0]]
        values = [v for _, v in row[1:]]
        expected = [c["samples"][-1], c["runs_per_point"][-1], c["reaching_rate"]["mean"][-1],
                    c["reaching_rate"]["std"][-1], c["mean_error_m"]["mean"][-1], c["mean_error_m"]["std"][-1]]
        assert [float(v) for v in values] == [float(x) for x in expected]
        assert row[3][0] == f"{c['reaching_rate']['mean'][-1]:.3f}"  # the shown text is the rounded value


def test_paired_table_numbers_equal_the_summary(folder):
    report.write_report(folder)
    page = parse(folder / "report.html")
    p = json.loads((folder / "summary.json").read_text())["conditions"][ODD]["paired"]
    (row,) = page.rows("paired-final")[1:]
    cells = dict(zip(report.PAIRED_HEADERS[:8], row[:8], strict=True))
    assert cells["condition"][0] == ODD and cells["baseline"][0] == "scratch"
    rr = p["reaching_rate"]
    assert float(cells["samples"][1]) == p["samples"][-1] and float(cells["n"][1]) == rr["n"][-1]
    assert float(cells["Δ reaching rate"][1]) == rr["mean_diff"][-1]
    got_ci = [float(v) for _, v in row[5:7]]
    assert got_ci == [rr["ci_low"][-1], rr["ci_high"][-1]]
    assert float(row[7][1]) == rr["p"][-1]
    assert float(row[8][1]) == p["mean_error_m"]["mean_diff"][-1]
    assert len(page.rows("paired-all")) == 1 + len(p["samples"])


def test_transfer_failures_experiment_and_provenance_are_there(folder):
    report.write_report(folder)
    page = parse(folder / "report.html")
    runs = page.rows("transfer-runs")[1:]
    assert [r[3][0] for r in runs] == ["done", "abandoned: no <source> answer"]
    assert float(runs[0][7][1]) == 0.9275
    assert page.rows("failures")[1][3][0] == "learner died <x>"
    conditions = {r[0][0]: r for r in page.rows("conditions")[1:]}
    assert conditions[ODD][5][0] == "scratch" and conditions["scratch"][5][0] == ""
    arms = page.rows("arms")[1:]
    assert arms[0][1][0] == "two_link"  # from config.yaml's embedded description, the file is gone
    prov = dict((r[0][0], r[1][0]) for r in page.rows("provenance"))
    assert prov["Kin"] == "0.1.0" and prov["numpy"] == np.__version__ and prov["command"].startswith("kin run ")
    assert "a <demo> & its report" in "".join(page.text)


def test_text_is_escaped_and_nothing_comes_from_elsewhere(folder):
    report.write_report(folder)
    page = parse(folder / "report.html")
    tags = {t for t, _ in page.tags}
    assert "b" not in tags and "demo" not in tags and "x" not in tags and "source" not in tags  # escaped, not markup
    assert "script" not in tags and "link" not in tags and "iframe" not in tags
    for _, attrs in page.tags:
        for k in ("src", "href"):
            assert not (attrs.get(k) or "").startswith(("http:", "https:", "//", "file:")), attrs


def test_kin_report_works_on_a_copied_folder(folder, tmp_path, capsys):
    moved = tmp_path / "elsewhere"
    shutil.copytree(folder, moved)
    for png in moved.glob("*.png"):
        png.unlink()  # drawn again from the folder's data
    assert kin(["report", str(moved)]) == 0
    assert capsys.readouterr().out.strip().endswith("report.html")
    page = parse(moved / "report.html")
    assert plots.PAIRED_PNG in {img.get("title") for img in page.images}


def test_kin_report_on_a_folder_without_results_is_one_line(tmp_path, capsys):
    assert kin(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("kin: error:") and "summary.json" in err[0]


def test_a_folder_without_baseline_transfer_or_provenance(tmp_path):
    d = tmp_path / "r"
    write_results(d, "plain", [RunCurve("wnn", 0, 1, [ev(100, 0.5, 0.02)])], 1.0)
    page = parse(report.write_report(d))
    assert "paired-final" not in page.tables and "transfer-runs" not in page.tables
    text = "".join(page.text)
    assert "no condition has a baseline" in text and "no provenance.json" in text and "no config.yaml" in text
    assert {img["title"] for img in page.images} == {plots.REACHING_RATE_PNG, plots.MEAN_ERROR_PNG}


def test_coverage_columns_when_measured(tmp_path):
    d = tmp_path / "r"
    e = Evaluation(samples=100, reaching_rate=0.5, mean_error_m=0.02, threshold_m=0.01, model="wnn", coverage=0.375)
    write_results(d, "cov", [RunCurve("wnn", 0, 1, [e])], 1.0)
    page = parse(report.write_report(d))
    header, row = page.rows("final")
    assert [c for c, _ in header] == list(report.FINAL_HEADERS + report.COVERAGE_HEADERS)
    assert float(row[7][1]) == 0.375 and float(row[8][1]) == 0.0


@pytest.mark.parametrize("verb, damaged", [("report", "summary.json"), ("report", "transfer.json"),
                                           ("report", "config.yaml"), ("report", "workspace.json"),
                                           ("plot", "summary.json"), ("plot", "workspace.json")])
def test_a_damaged_file_is_one_line_naming_it(folder, capsys, verb, damaged):
    (folder / damaged).write_text("{ not: [ json")
    assert kin([verb, str(folder)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("kin: error:") and damaged in err[0], err
    assert not (folder / "report.html").exists()
