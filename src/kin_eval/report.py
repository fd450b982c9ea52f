"""report.html: one self-contained page per results folder (`kin report RESULTS`).

The page holds the experiment (config.yaml, arms included) and its provenance
(provenance.json), the final table, the learning curves, the paired differences to each
condition's baseline (table and plot), the transfer reports (transfer.json), the failed runs
and the workspace plot. Plots are embedded as base64 PNG data URIs and the style is inline, so
the file opens anywhere without network access or the folder beside it. Everything is read from
the folder alone (no arm files, no stores). All text is escaped.

Numbers in the tables carry their exact value in a data-value attribute (repr of the float, ""
for null), so a reader (or a test) can compare the page with summary.json without parsing the
rounded text.
"""

from __future__ import annotations

import base64
import datetime
import html
import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import yaml

from kin_common.files import write_atomic
from kin_common.provenance import load_provenance
from kin_eval import plots
from kin_eval.results import SUMMARY_FILE, load_summary

REPORT_FILE = "report.html"
CONFIG_FILE = "config.yaml"
TRANSFER_FILE = "transfer.json"
FAILURES_FILE = "failures.json"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 2em auto; max-width: 1200px;
       padding: 0 1em; color: #222; line-height: 1.4; }
h1 { margin-bottom: 0.2em; } h2 { border-bottom: 1px solid #ccc; padding-bottom: 0.2em; margin-top: 2em; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.9em; display: block; overflow-x: auto; max-width: 100%; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; vertical-align: top; }
th { background: #f0f0f0; text-align: left; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
img { max-width: 100%; border: 1px solid #ddd; margin: 0.5em 0; }
figure { margin: 0.5em 0; } .row { display: flex; flex-wrap: wrap; gap: 1em; } .row figure { flex: 1 1 480px; }
code, pre { font-family: ui-monospace, Menlo, Consolas, monospace; font-size: 0.9em; }
pre { background: #f7f7f7; padding: 0.6em; overflow-x: auto; }
.muted { color: #666; } .bad { color: #b00; }
"""


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _finite(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _fmt(v: Any, digits: int = 3, signed: bool = False) -> str:
    if not _finite(v):
        return "n/a"
    return f"{v:+.{digits}f}" if signed else f"{v:.{digits}f}"


def _num(v: Any, digits: int = 3, signed: bool = False) -> str:
    """A numeric cell: rounded text, the exact value in data-value."""
    exact = repr(float(v)) if _finite(v) else ""
    return f'<td class="num" data-value="{_e(exact)}">{_e(_fmt(v, digits, signed))}</td>'


def _int(v: Any) -> str:
    return f'<td class="num" data-value="{_e("" if v is None else int(v))}">{_e("n/a" if v is None else int(v))}</td>'


def _td(text: Any) -> str:
    return f"<td>{_e('' if text is None else text)}</td>"


def _table(headers: Sequence[str], rows: Iterable[Sequence[str]], table_id: str) -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in headers)
    body = "\n".join("<tr>" + "".join(r) + "</tr>" for r in rows)
    return f'<table id="{_e(table_id)}">\n<thead><tr>{head}</tr></thead>\n<tbody>\n{body}\n</tbody>\n</table>'


def _kv_table(items: Iterable[tuple[str, Any]], table_id: str) -> str:
    rows = [[f"<th>{_e(k)}</th>", _td(_plain(v))] for k, v in items]
    body = "\n".join("<tr>" + "".join(r) + "</tr>" for r in rows)
    return f'<table id="{_e(table_id)}">\n<tbody>\n{body}\n</tbody>\n</table>'


def _plain(v: Any) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, dict | list):
        return json.dumps(v, sort_keys=False, default=str)
    return str(v)


def _img(path: Path, alt: str) -> str:
    data = path.read_bytes()
    if not data.startswith(PNG_MAGIC):
        return f'<p class="bad">{_e(path.name)} is not a PNG file</p>'
    uri = "data:image/png;base64," + base64.b64encode(data).decode("ascii")
    return f'<figure><img alt="{_e(alt)}" title="{_e(path.name)}" src="{uri}"></figure>'


def _load_json(path: Path) -> Any:
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except ValueError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None


def _load_config(d: Path) -> dict | None:
    p = d / CONFIG_FILE
    if not p.is_file():
        return None
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        raise ValueError(f"{p}: not valid YAML ({' '.join(str(e).split())})") from None
    return data if isinstance(data, dict) else None


# -- sections --------------------------------------------------------------------------------

def _section_experiment(config: dict | None, summary: dict) -> str:
    if config is None:
        return '<h2 id="experiment">Experiment</h2><p class="muted">no config.yaml in the folder</p>'
    out = ['<h2 id="experiment">Experiment</h2>']
    keys = ("samples", "eval_every", "runs", "seed", "parallel", "threshold_m", "baseline", "grid", "sim", "babbling",
            "source", "on_node_death", "faults")
    out.append(_kv_table([(k, config.get(k)) for k in keys if k in config], "experiment-settings"))
    arms = config.get("arms") or {}
    arm_rows = []
    for robot in ("target", "source"):
        desc = arms.get(robot)
        path = config.get(f"{robot}_arm")
        if desc is None and path is None:
            continue
        desc = desc or {}
        arm_rows.append([_td(robot), _td(desc.get("name", "not recorded")), _td(_plain(desc.get("links"))),
                         _td(_plain(desc.get("joint_limits"))), _td(_plain(desc.get("home"))), _td(path)])
    if arm_rows:
        out.append("<h3>Arms</h3>")
        out.append(_table(("robot", "name", "links (m)", "joint limits (rad)", "home", "read from"), arm_rows, "arms"))
    cond_rows = []
    for name, c in (config.get("conditions") or {}).items():
        c = c or {}
        t = c.get("transfer")
        if t:
            corr = t.get("corruption")
            tr = f"{t.get('method')} at {t.get('at')}"
            if corr:
                tr += f", {corr.get('fraction')} corrupted ({corr.get('kind')}, size {corr.get('size')})"
            if t.get("oracle_threshold_m"):
                tr += f", oracle filter < {t['oracle_threshold_m']} m"
        else:
            tr = "none"
        cond_rows.append([_td(name), _td(c.get("label")), _td(c.get("model")), _td(_plain(c.get("params") or {})),
                          _td(tr), _td(c.get("baseline") or "")])
    out.append("<h3>Conditions</h3>")
    out.append(_table(("condition", "label", "model", "params", "transfer", "baseline"), cond_rows, "conditions"))
    out.append(f'<p class="muted">{_e(summary.get("runs"))} runs per condition, wall time '
               f'{_e(_fmt(summary.get("wall_time_s"), 1))} s. The whole resolved config:</p>')
    out.append(f"<details><summary>config.yaml</summary><pre>{_e(yaml.safe_dump(config, sort_keys=False))}</pre></details>")
    return "\n".join(out)


def _section_provenance(prov: dict | None) -> str:
    head = '<h2 id="provenance">Provenance</h2>'
    if prov is None:
        return head + '<p class="muted">no provenance.json in the folder (written by kin run since provenance records exist)</p>'
    git = prov.get("git") or {}
    commit = git.get("commit")
    dirty = git.get("dirty")
    code = "not a git checkout" if commit is None else commit + (" (modified: " + ", ".join(git.get("dirty_files") or []) + ")" if dirty else " (clean)")
    rmw = prov.get("rmw") or {}
    pk = prov.get("packages") or {}
    items = [("Kin", prov.get("kin")), ("code", code), ("Python", prov.get("python"))]
    items += [(name, version) for name, version in pk.items()]
    items += [("RMW", f"{rmw.get('name')} ({rmw.get('from')})" if rmw.get("name") else None),
              ("ROS distribution", prov.get("ros_distro")), ("date (UTC)", prov.get("date_utc")),
              ("host", prov.get("host")), ("platform", prov.get("platform")),
              ("cores", (prov.get("cores") or {}).get("usable") or (prov.get("cores") or {}).get("total")),
              ("command", " ".join(map(str, prov.get("command") or []))), ("working directory", prov.get("cwd"))]
    out = [head, _kv_table(items, "provenance")]
    earlier = prov.get("earlier") or []
    if earlier:
        rows = [[_td(r.get("date_utc")), _td((r.get("git") or {}).get("commit")), _td(r.get("host")),
                 _td(" ".join(map(str, r.get("command") or [])))] for r in earlier if isinstance(r, dict)]
        out.append("<p>Earlier invocations that added runs to this folder (resumed):</p>")
        out.append(_table(("date (UTC)", "commit", "host", "command"), rows, "provenance-earlier"))
    return "\n".join(out)


FINAL_HEADERS = ("condition", "samples", "runs", "reaching rate", "± std", "mean error (m)", "± std")
COVERAGE_HEADERS = ("coverage", "± std")  # when the evaluations measured it (kin_eval.coverage)


def _section_final(summary: dict) -> str:
    with_cov = any("coverage" in c for c in summary["conditions"].values())
    headers = FINAL_HEADERS + (COVERAGE_HEADERS if with_cov else ())
    rows = []
    for name, cond in summary["conditions"].items():
        if not cond.get("samples"):
            rows.append([_td(name), _td("no evaluation")] + [_td("")] * (len(headers) - 2))
            continue
        rr, me = cond["reaching_rate"], cond["mean_error_m"]
        runs = (cond.get("runs_per_point") or [len(rr.get("per_run", []))])[-1]
        row = [_td(name), _int(cond["samples"][-1]), _int(runs), _num(rr["mean"][-1], 3), _num(rr["std"][-1], 3),
               _num(me["mean"][-1], 4), _num(me["std"][-1], 4)]
        if with_cov:
            cov = cond.get("coverage") or {}
            row += [_num((cov.get("mean") or [None])[-1], 3), _num((cov.get("std") or [None])[-1], 3)]
        rows.append(row)
    return ('<h2 id="final">Final evaluation</h2>'
            f'<p>Per condition at its last evaluation: mean ± std (population, ddof 0) over runs; reaching rate = '
            f'share of test goals reached within {_e(_fmt(summary.get("threshold_m"), 4))} m.</p>'
            + _table(headers, rows, "final"))


PAIRED_HEADERS = ("condition", "baseline", "samples", "n", "Δ reaching rate", "CI low", "CI high", "p",
                  "Δ mean error (m)", "CI low", "CI high", "p")


def _paired_row(name: str, paired: dict, i: int) -> list[str]:
    rr, me = paired.get("reaching_rate") or {}, paired.get("mean_error_m") or {}

    def at(entry: dict, key: str) -> Any:
        v = entry.get(key)
        return v[i] if v else None

    return [_td(name), _td(paired["baseline"]), _int(paired["samples"][i]), _int(at(rr, "n")),
            _num(at(rr, "mean_diff"), 3, True), _num(at(rr, "ci_low"), 3, True), _num(at(rr, "ci_high"), 3, True),
            _num(at(rr, "p"), 3), _num(at(me, "mean_diff"), 4, True), _num(at(me, "ci_low"), 4, True),
            _num(at(me, "ci_high"), 4, True), _num(at(me, "p"), 3)]


def _section_paired(summary: dict, d: Path) -> str:
    paired = {n: c["paired"] for n, c in summary["conditions"].items() if c.get("paired")}
    head = '<h2 id="paired">Paired differences to the baseline</h2>'
    if not paired:
        return head + '<p class="muted">no condition has a baseline (config key <code>baseline</code>)</p>'
    conf = next(iter(paired.values())).get("confidence", 0.95)
    test = next(iter(paired.values())).get("test", "")
    out = [head, f"<p>Condition minus baseline, seed by seed (run k of every condition has the same seed), mean over "
                 f"the seeds both have; {_e(f'{100 * conf:g}')} % confidence interval and p: {_e(test)}. "
                 "n/a where undefined (one pair, or every pair the same).</p>"]
    final_rows, all_rows = [], []
    for name, p in paired.items():
        if not p.get("samples"):
            final_rows.append([_td(name), _td(p["baseline"]), _td("no common evaluation")] + [_td("")] * (len(PAIRED_HEADERS) - 3))
            continue
        final_rows.append(_paired_row(name, p, len(p["samples"]) - 1))
        all_rows += [_paired_row(name, p, i) for i in range(len(p["samples"]))]
    out.append("<h3>At the last common evaluation</h3>")
    out.append(_table(PAIRED_HEADERS, final_rows, "paired-final"))
    out.append("<details><summary>At every evaluation</summary>" + _table(PAIRED_HEADERS, all_rows, "paired-all") + "</details>")
    png = d / plots.PAIRED_PNG
    if png.is_file():
        out.append(_img(png, "paired differences to the baseline with confidence bands"))
    return "\n".join(out)


TRANSFER_HEADERS = ("condition", "run", "seed", "status", "method", "pairs", "mapped points",
                    "share < 0.01 m", "share < 0.005 m", "mean error (m)", "p90 error (m)",
                    "out of limits", "components", "corruption", "oracle kept", "published", "fit time (s)")


def _section_transfer(d: Path) -> str:
    head = '<h2 id="transfer">Transfer reports</h2>'
    data = _load_json(d / TRANSFER_FILE)
    if not isinstance(data, dict):
        return head + '<p class="muted">no transfer in this experiment (no transfer.json)</p>'
    share, fit = data.get("share_within_0_01_m") or {}, data.get("fit_time_s") or {}
    out = [head, _kv_table([("transfers", data.get("transfers")), ("abandoned", data.get("abandoned")),
                            ("mapped points within 0.01 m (mean over transfers)", _fmt(share.get("mean"), 3)),
                            ("… std", _fmt(share.get("std"), 3)),
                            ("fit time (s), mean", _fmt(fit.get("mean"), 2)), ("fit time (s), max", _fmt(fit.get("max"), 2))],
                           "transfer-summary")]
    rows = []
    for r in data.get("runs") or []:
        if not isinstance(r, dict):
            continue
        err = r.get("errors") or {}
        c = r.get("corruption") or {}
        corr = f"{c.get('corrupted_points')} ({c.get('kind')}, {c.get('size')})" if c.get("fraction") else "none"
        o = r.get("oracle") or {}
        status = r.get("status") or ""
        if r.get("reason"):
            status += f": {r['reason']}"
        rows.append([_td(r.get("condition")), _int(r.get("run")), _int(r.get("seed")), _td(status), _td(r.get("method")),
                     _int(r.get("pairs")), _int(r.get("mapped_points")), _num(r.get("share_within_0_01_m"), 3),
                     _num(r.get("share_within_0_005_m"), 3), _num(err.get("mean"), 4), _num(err.get("p90"), 4),
                     _num(r.get("out_of_limits_share"), 3), _td(r.get("n_components")), _td(corr),
                     _td(o.get("kept") if o.get("threshold_m") else "no filter"), _int(r.get("published_points")),
                     _num(r.get("fit_time_s"), 2)])
    out.append(_table(TRANSFER_HEADERS, rows, "transfer-runs"))
    return "\n".join(out)


def _section_failures(d: Path) -> str:
    data = _load_json(d / FAILURES_FILE)
    if not data:
        return ""
    rows = [[_td(f.get("condition")), _int(f.get("run")), _int(f.get("seed")),
             f"<td><pre>{_e(f.get('error', ''))}</pre></td>"] for f in data if isinstance(f, dict)]
    return ('<h2 id="failures" class="bad">Failed runs</h2><p>These runs are not in the tables or plots.</p>'
            + _table(("condition", "run", "seed", "error"), rows, "failures"))


def _section_plots(d: Path, names: Sequence[tuple[str, str]], title: str, section_id: str) -> str:
    figs = [_img(d / name, alt) for name, alt in names if (d / name).is_file()]
    if not figs:
        return ""
    return f'<h2 id="{_e(section_id)}">{_e(title)}</h2><div class="row">' + "\n".join(figs) + "</div>"


def build_report(results_dir: str | Path) -> str:
    """The HTML of report.html for a results folder (its PNGs must already be drawn)."""
    d = Path(results_dir)
    summary = load_summary(d / SUMMARY_FILE)
    config = _load_config(d)
    prov = load_provenance(d)
    name = summary.get("experiment", "")
    description = (config or {}).get("description") or ""
    shown = {plots.REACHING_RATE_PNG, plots.MEAN_ERROR_PNG, plots.PAIRED_PNG, plots.WORKSPACE_PNG}
    others = sorted(p.name for p in d.glob("*.png") if p.name not in shown)
    workspace = _load_json(d / plots.WORKSPACE_FILE)
    label = workspace.get("label", "") if isinstance(workspace, dict) else ""
    now = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{_e(name)}: Kin results</title>",
        f"<style>{_CSS}</style></head><body>",
        f"<h1>{_e(name)}</h1>",
        f"<p>{_e(description)}</p>" if description else "",
        f'<p class="muted">Results folder <code>{_e(d.resolve())}</code>; this page written {_e(now)} '
        "by <code>kin report</code> from the folder's files.</p>",
        _section_experiment(config, summary),
        _section_provenance(prov),
        _section_final(summary),
        _section_plots(d, [(plots.REACHING_RATE_PNG, "reaching rate curves"), (plots.MEAN_ERROR_PNG, "mean error curves")],
                       "Learning curves", "curves"),
        _section_paired(summary, d),
        _section_transfer(d),
        _section_failures(d),
        _section_plots(d, [(plots.WORKSPACE_PNG, "workspace: reachable region, test grid and samples")],
                       "Workspace" + (f" ({label})" if label else ""), "workspace"),
        _section_plots(d, [(n, n) for n in others], "Other plots", "other-plots"),
        "</body></html>",
    ]
    return "\n".join(p for p in parts if p) + "\n"


def write_report(results_dir: str | Path, redraw: bool = True) -> Path:
    """Write report.html into a results folder (atomically). redraw: draw the plots from the
    folder's data first (as `kin plot` does); False when they were just drawn."""
    d = Path(results_dir)
    if redraw:
        plots.plot_results(d)
    return write_atomic(d / REPORT_FILE, build_report(d))


__all__ = ["REPORT_FILE", "build_report", "write_report"]
