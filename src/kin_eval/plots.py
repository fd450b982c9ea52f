"""Plots of a results folder: reaching_rate.png, mean_error.png, coverage.png (when the
evaluations measured it), paired_difference.png (when a condition has a baseline),
workspace.png (own samples coloured by their order). Every PNG is written atomically; all of them are
drawn from the folder's own files (summary.json, workspace.json, config.yaml), never from arm files.

A sweep of many conditions (more than 8) is drawn as small multiples: when the folder's
config.yaml gives its conditions more than one kind of transfer (none, clean, or each
corruption setting), the curves get one panel per kind, with the baselines its conditions are
compared with drawn dashed in it, and the paired differences one row of panels per kind
(condition_groups). The curves and the paired plot give a condition the same colour.

Figures are built with matplotlib.figure.Figure directly (Agg canvas, no pyplot): no display
is needed and no global figure state is kept, so nodes and tests can call these freely.

workspace.png needs data that summary.json does not hold; the orchestrator writes it with
save_workspace_data() into workspace.json:
  {"arm": Arm.to_dict(), "grid": [[x, y], ...], "label": str,
   "samples": {"x": [[x, y], ...], "origin": [0|1|2, ...]}}
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from matplotlib.figure import Figure

from kin_common import origins
from kin_common.files import write_atomic
from kin_eval.grid import ReachableRegion, reachable_region
from kin_eval.results import SUMMARY_FILE, load_summary
from kin_sim.arm import Arm, arm_from_dict

REACHING_RATE_PNG = "reaching_rate.png"
MEAN_ERROR_PNG = "mean_error.png"
COVERAGE_PNG = "coverage.png"
WORKSPACE_PNG = "workspace.png"
PAIRED_PNG = "paired_difference.png"
WORKSPACE_FILE = "workspace.json"
DPI = 120

ORIGIN_STYLE = {  # colour-blind-safe (Okabe-Ito) colours per sample origin
    origins.OWN: ("#0072B2", "own"),
    origins.TRANSFERRED: ("#E69F00", "transferred"),
    origins.CORRESPONDENCE: ("#009E73", "correspondence"),
}
_CURVE_LABELS = {
    "reaching_rate": "reaching rate (share of goals with error < {t})",
    "mean_error_m": "mean reaching error (m)",
    "coverage": "coverage (reachable 5 mm cells within 2 cm of a sample)",
}
_SHARES = ("reaching_rate", "coverage")  # metrics in [0, 1]


def _fmt_m(value: float) -> str:
    return f"{value * 100:g} cm" if value < 1 else f"{value:g} m"


def _colour(i: int, n: int):
    """The colour of the i-th of n conditions (the default cycle has 10 colours: more
    conditions would share them, so tab20 then)."""
    if n > 10:
        import matplotlib

        return matplotlib.colormaps["tab20"](i % 20)
    return f"C{i}"


def _colours(names: list[str]) -> dict[str, Any]:
    """Colour per condition by its place in `names`: the summary's conditions, or a panel's;
    the curves and the paired plot draw the same conditions in the same colours."""
    return {name: _colour(i, len(names)) for i, name in enumerate(names)}


_REF_DASHES = ("--", "-.", (0, (1, 1.5)), (0, (5, 1, 1, 1, 1, 1)))  # a panel's baselines, told apart
_LEGEND_INSIDE_MAX = 8  # more entries than this go beside the axes, where they hide no curve


def _legend(ax, handles=None, labels=None, beside: bool = False) -> None:
    """The legend of ax (or of the given handles): inside if it is short, else beside the axes."""
    if handles is None:
        handles, labels = ax.get_legend_handles_labels()
    if not handles:
        return
    if not beside and len(handles) <= _LEGEND_INSIDE_MAX:
        ax.legend(handles, labels, loc="best", fontsize="small")
    else:
        ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="x-small",
                  borderaxespad=0.0, ncols=1 + len(handles) // 25)


def _group_name(transfer: dict | None) -> str:
    if not transfer:
        return "without transfer"
    c = transfer.get("corruption")
    if not c or (isinstance(c, dict) and not c.get("fraction")):
        return "clean transfer"
    try:
        return (f"transfer, {100 * float(c['fraction']):g} % corrupted ({c.get('kind', '?')}, "
                f"{_fmt_m(float(c.get('size') or 0))})")
    except (TypeError, ValueError, KeyError, AttributeError):  # not the resolved form: shown as written
        return f"transfer, corruption {c}"


def condition_groups(config: dict[str, Any] | None) -> dict[str, list[str]] | None:
    """Conditions of a results folder's config grouped by their kind of transfer (none, clean,
    or one corruption setting), in the config's order; None when there is only one kind, or no
    usable config (the plots then keep every condition in one panel)."""
    conditions = config.get("conditions") if isinstance(config, dict) else None
    if not isinstance(conditions, dict):
        return None
    groups: dict[str, list[str]] = {}
    for name, cond in conditions.items():
        transfer = cond.get("transfer") if isinstance(cond, dict) else None
        groups.setdefault(_group_name(transfer if isinstance(transfer, dict) else None), []).append(str(name))
    return groups if len(groups) > 1 else None


def load_groups(results_dir: str | Path) -> dict[str, list[str]] | None:
    """condition_groups of the folder's config.yaml (None without one, or if it does not parse)."""
    path = Path(results_dir) / "config.yaml"
    try:
        return condition_groups(yaml.safe_load(path.read_text()))
    except (OSError, yaml.YAMLError):
        return None


def groups_for(results_dir: str | Path, summary: dict[str, Any]) -> dict[str, list[str]] | None:
    """The groups plot_results draws a folder with: load_groups, but only for more than 8
    conditions (a few read well in one panel)."""
    return load_groups(results_dir) if len(summary["conditions"]) > _LEGEND_INSIDE_MAX else None


def png_bytes(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return buf.getvalue()


def save_png(fig: Figure, path: str | Path) -> Path:
    """fig as a PNG at path, written atomically (a reader never sees half an image)."""
    return write_atomic(path, png_bytes(fig))


def plot_curves(summary: dict[str, Any], metric: str, path: str | Path | None = None,
                groups: dict[str, list[str]] | None = None) -> Figure:
    """Learning curves of one metric ("reaching_rate", "mean_error_m" or "coverage"): per condition the
    mean over runs (a line labelled with the condition) and a +-std band. With `groups`
    (condition_groups), one panel per group, each with the baselines of its conditions dashed."""
    if metric not in _CURVE_LABELS:
        raise ValueError(f"metric: got {metric!r}; allowed: {', '.join(_CURVE_LABELS)}")
    conditions = summary["conditions"]
    panels = _panels(conditions, groups)
    threshold = float(summary.get("threshold_m") or math.nan)
    threshold_line = metric not in _SHARES and math.isfinite(threshold)
    ncols = min(2, len(panels))
    nrows = math.ceil(len(panels) / ncols)
    # one panel whose legend goes beside it: a wider figure keeps the axes their size
    wide = len(panels) == 1 and sum(metric in conditions[n] for n in panels[0][1]) + threshold_line > _LEGEND_INSIDE_MAX
    fig = Figure(figsize=((10 if wide else 7) if ncols == 1 else 13, 4.5 * nrows), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    t = _fmt_m(threshold) if math.isfinite(threshold) else "the threshold"
    for ax, (title, names) in zip(axes, panels, strict=False):
        refs = [] if len(panels) == 1 else _references(conditions, names)
        colour = _colours(names)
        positive = True
        for name in names + refs:
            cond = conditions[name]
            if metric not in cond:  # e.g. coverage in a folder from before it was measured
                continue
            ref = name in refs
            x = np.asarray(cond["samples"], dtype=float)
            mean = np.asarray(cond[metric]["mean"], dtype=float)
            std = np.asarray(cond[metric]["std"], dtype=float)
            style = dict(color="0.2", linestyle=_REF_DASHES[refs.index(name) % len(_REF_DASHES)], linewidth=1.2) \
                if ref else dict(marker="o", markersize=3, color=colour[name])
            (line,) = ax.plot(x, mean, label=f"{name} (baseline)" if ref else name, **style)
            if not ref:
                lo, hi = mean - std, mean + std
                if metric in _SHARES:
                    lo, hi = np.clip(lo, 0, 1), np.clip(hi, 0, 1)
                ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.2, linewidth=0)
            finite = mean[np.isfinite(mean)]
            positive &= bool(finite.size == 0 or finite.min() > 0)
        ax.set_xlabel("samples (own database size)")
        ax.set_ylabel(_CURVE_LABELS[metric].format(t=t))
        if metric in _SHARES:
            ax.set_ylim(-0.02, 1.02)
        else:
            if threshold_line:  # thin and solid: the dashes are the baselines'
                ax.axhline(threshold, color="0.55", linestyle="-", linewidth=0.9, label=f"threshold {_fmt_m(threshold)}")
            if positive:  # errors span decades as learning proceeds
                ax.set_yscale("log")
        if title:
            ax.set_title(title, fontsize="medium")
        ax.grid(True, alpha=0.3)
        _legend(ax)
    runs = summary.get("runs", "?")
    fig.suptitle(f"{summary.get('experiment', '')}: mean ± std over {runs} runs")
    if path is not None:
        save_png(fig, path)
    return fig


def _panels(conditions: dict[str, Any], groups: dict[str, list[str]] | None) -> list[tuple[str, list[str]]]:
    """(title, condition names) per panel: the groups' conditions that the summary has, or
    every condition in one untitled panel."""
    if groups:
        panels = [(title, [n for n in names if n in conditions]) for title, names in groups.items()]
        grouped = {n for _, names in panels for n in names}
        rest = [n for n in conditions if n not in grouped]  # e.g. a summary newer than the config
        panels = [p for p in panels if p[1]] + ([("not in config.yaml", rest)] if rest else [])
        if len(panels) > 1:
            return panels
    return [("", list(conditions))]


def _references(conditions: dict[str, Any], names: list[str]) -> list[str]:
    """The baselines of a panel's conditions that are not in the panel themselves."""
    refs: list[str] = []
    for name in names:
        base = (conditions[name].get("paired") or {}).get("baseline")
        if base in conditions and base not in names and base not in refs:
            refs.append(base)
    return refs


_PAIRED_LABELS = {
    "reaching_rate": "Δ reaching rate (condition − baseline)",
    "mean_error_m": "Δ mean error (m; below 0: smaller than the baseline's)",
    "coverage": "Δ coverage (share of reachable cells visited)",
}


def has_paired(summary: dict[str, Any]) -> bool:
    return any(_has_pairs(c) for c in summary["conditions"].values())


def plot_paired(summary: dict[str, Any], path: str | Path | None = None,
                groups: dict[str, list[str]] | None = None) -> Figure:
    """Paired difference curves: per condition with a baseline, the mean difference to it over
    seeds (a line) and its 95 % confidence band, one panel per metric, and the zero line.
    With `groups` (condition_groups), one row of panels per group that has such conditions,
    with the colours of the curves plot's panels. Points without an interval (one pair, or
    every pair the same) have no band."""
    conditions = summary["conditions"]
    metrics = [m for m in _PAIRED_LABELS if any(m in (c.get("paired") or {}) for c in conditions.values())]
    rows = [(title, names, _colours(names)) for title, names in _panels(conditions, groups)]
    rows = [(t, [n for n in names if _has_pairs(conditions[n])], c) for t, names, c in rows]
    rows = [r for r in rows if r[1]] or [("", [], {})]
    n = max(1, len(metrics))
    if len(rows) == 1:
        ncols, nrows = min(2, n), math.ceil(n / 2)  # two panels a row: wider figures read badly
    else:
        ncols, nrows = n, len(rows)
    fig = Figure(figsize=(6.5 * ncols, 4.3 * nrows), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False)
    conf = 0.95
    for r, (title, names, colour) in enumerate(rows):
        row_axes = list(axes.ravel()[:len(metrics)]) if len(rows) == 1 else list(axes[r])
        handles: dict[str, Any] = {}  # the row's legend: every condition drawn in any of its panels
        for ax, metric in zip(row_axes, metrics, strict=False):
            ax.axhline(0.0, color="0.3", linewidth=1)
            for name in names:
                paired = conditions[name]["paired"]
                if metric not in paired:
                    continue
                conf = paired.get("confidence", conf)
                x = np.asarray(paired["samples"], dtype=float)
                entry = paired[metric]
                mean, lo, hi = (np.array([math.nan if v is None else v for v in entry[k]], dtype=float)
                                for k in ("mean_diff", "ci_low", "ci_high"))
                label = f"{name} − {paired['baseline']}"
                (line,) = ax.plot(x, mean, marker="o", markersize=3, color=colour[name], label=label)
                handles.setdefault(label, line)
                ok = np.isfinite(lo) & np.isfinite(hi)
                ax.fill_between(x, np.where(ok, lo, 0), np.where(ok, hi, 0), where=ok, color=colour[name], alpha=0.2,
                                linewidth=0)
            ax.set_xlabel("samples (own database size)")
            ax.set_ylabel(_PAIRED_LABELS[metric])
            if title:
                ax.set_title(title, fontsize="medium")
            ax.grid(True, alpha=0.3)
            if len(rows) == 1:
                _legend(ax)
        if len(rows) > 1 and row_axes:  # in rows: one legend, beside the row's last panel
            _legend(row_axes[len(metrics) - 1], list(handles.values()), list(handles), beside=True)
    for ax in axes.ravel():
        if not ax.lines:  # a panel no metric was drawn in (fewer metrics than the grid has room for)
            ax.set_visible(False)
    fig.suptitle(f"{summary.get('experiment', '')}: paired difference to the baseline, mean and "
                 f"{100 * conf:g}% CI over seeds")
    if path is not None:
        save_png(fig, path)
    return fig


def _has_pairs(cond: dict[str, Any]) -> bool:
    return bool(cond.get("paired") and cond["paired"].get("samples"))


def plot_workspace(
    arm: Arm,
    grid: np.ndarray,
    x: np.ndarray,
    origin: np.ndarray,
    path: str | Path | None = None,
    region: ReachableRegion | None = None,
    show_home: bool = True,
    label: str = "",
) -> Figure:
    """The reachable region (grey), the test grid (black +), the sample cloud x (n, 2) by origin
    (n,): own samples coloured by their order (x is in insertion order), transferred and
    correspondence ones in their colours; and the arm at home."""
    x = np.asarray(x, dtype=float).reshape(-1, 2)
    origin = np.asarray(origin).reshape(-1)
    grid = np.asarray(grid, dtype=float).reshape(-1, 2)
    if origin.shape[0] != x.shape[0]:
        raise ValueError(f"origin: got {origin.shape[0]} entries; allowed: one per sample ({x.shape[0]})")
    region = reachable_region(arm) if region is None else region
    fig = Figure(figsize=(8.5, 6), layout="constrained")
    ax = fig.add_subplot()
    ax.imshow(region.mask, origin="lower", extent=region.extent, cmap="Greys", vmin=0, vmax=4, interpolation="nearest")
    for code, (colour, name) in ORIGIN_STYLE.items():
        sel = origin == code
        if sel.any() and code == origins.OWN:
            dots = ax.scatter(x[sel, 0], x[sel, 1], s=4, c=np.arange(sel.sum()), cmap="viridis", alpha=0.7,
                              linewidths=0, zorder=3, label=f"{name} ({sel.sum()})")
            fig.colorbar(dots, ax=ax, shrink=0.6, pad=0.01, label="own sample (order)")
        elif sel.any():
            ax.scatter(x[sel, 0], x[sel, 1], s=4, color=colour, alpha=0.6, linewidths=0, label=f"{name} ({sel.sum()})")
    ax.plot(grid[:, 0], grid[:, 1], "k+", markersize=6, label=f"test grid ({len(grid)})")
    if show_home:
        joints = arm.joint_positions(arm.home)
        ax.plot(joints[:, 0], joints[:, 1], "-o", color="#CC0000", linewidth=2, markersize=4, label="arm at home")
    ax.set_aspect("equal")
    xmin, xmax, ymin, ymax = region.extent
    pad = 0.04 * max(xmax - xmin, ymax - ymin)
    ax.set_xlim(xmin - pad, xmax + pad)
    ax.set_ylim(ymin - pad, ymax + pad)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    title = f"{arm.name}: reachable region (grey), test grid and samples"
    ax.set_title(title + (f"\n{label}" if label else ""), fontsize="medium")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1), fontsize="small", markerscale=2)
    if path is not None:
        save_png(fig, path)
    return fig


@dataclass(frozen=True)
class WorkspaceData:
    arm: Arm
    grid: np.ndarray  # (g, 2)
    x: np.ndarray  # (n, 2)
    origin: np.ndarray  # (n,) int
    label: str = ""


def save_workspace_data(results_dir: str | Path, arm: Arm, grid: np.ndarray, x: np.ndarray, origin: np.ndarray, label: str = "") -> Path:
    """Write workspace.json (the input of workspace.png) into results_dir."""
    d = Path(results_dir)
    d.mkdir(parents=True, exist_ok=True)
    data = {
        "arm": arm.to_dict(),
        "grid": np.asarray(grid, dtype=float).reshape(-1, 2).tolist(),
        "label": label,
        "samples": {"x": np.asarray(x, dtype=float).reshape(-1, 2).tolist(), "origin": np.asarray(origin, dtype=int).reshape(-1).tolist()},
    }
    return write_atomic(d / WORKSPACE_FILE, json.dumps(data, allow_nan=False))


def load_workspace_data(path: str | Path) -> WorkspaceData:
    """workspace.json from a results folder (or the file itself)."""
    p = Path(path)
    p = p / WORKSPACE_FILE if p.is_dir() else p
    try:
        data = json.loads(p.read_text())
    except ValueError as e:  # json.JSONDecodeError, UnicodeDecodeError: name the file
        raise ValueError(f"{p}: not valid JSON ({e})") from None
    return WorkspaceData(
        arm=arm_from_dict(data["arm"], source=str(p)),
        grid=np.asarray(data["grid"], dtype=float).reshape(-1, 2),
        x=np.asarray(data["samples"]["x"], dtype=float).reshape(-1, 2),
        origin=np.asarray(data["samples"]["origin"], dtype=int).reshape(-1),
        label=str(data.get("label", "")),
    )


def plot_results(results_dir: str | Path) -> list[Path]:
    """Redraw every plot of a results folder from its files; returns the PNGs written.
    paired_difference.png is drawn only if a condition has a baseline, workspace.png only if
    workspace.json is there."""
    d = Path(results_dir)
    summary = load_summary(d / SUMMARY_FILE)
    groups = groups_for(d, summary)
    written = []
    for metric, name in (("reaching_rate", REACHING_RATE_PNG), ("mean_error_m", MEAN_ERROR_PNG)):
        plot_curves(summary, metric, d / name, groups)
        written.append(d / name)
    if any("coverage" in c for c in summary["conditions"].values()):
        plot_curves(summary, "coverage", d / COVERAGE_PNG, groups)
        written.append(d / COVERAGE_PNG)
    if has_paired(summary):
        plot_paired(summary, d / PAIRED_PNG, groups)
        written.append(d / PAIRED_PNG)
    if (d / WORKSPACE_FILE).is_file():
        w = load_workspace_data(d / WORKSPACE_FILE)
        plot_workspace(w.arm, w.grid, w.x, w.origin, d / WORKSPACE_PNG, label=w.label)
        written.append(d / WORKSPACE_PNG)
    return written
