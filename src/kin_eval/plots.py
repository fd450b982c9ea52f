"""Plots of a results folder: reaching_rate.png, mean_error.png, coverage.png (when the
evaluations measured it), paired_difference.png (when a condition has a baseline),
workspace.png (own samples coloured by their order). Every PNG is written atomically; all of them are
drawn from the folder's own files (summary.json, workspace.json), never from arm files.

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
    """The colour of the i-th of n conditions, the same in every plot (the default cycle has
    10 colours: more conditions would share them, so tab20 then)."""
    if n > 10:
        import matplotlib

        return matplotlib.colormaps["tab20"](i % 20)
    return f"C{i}"


def png_bytes(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return buf.getvalue()


def save_png(fig: Figure, path: str | Path) -> Path:
    """fig as a PNG at path, written atomically (a reader never sees half an image)."""
    return write_atomic(path, png_bytes(fig))


def plot_curves(summary: dict[str, Any], metric: str, path: str | Path | None = None) -> Figure:
    """Learning curves of one metric ("reaching_rate", "mean_error_m" or "coverage"): per condition the
    mean over runs (a line labelled with the condition) and a +-std band."""
    if metric not in _CURVE_LABELS:
        raise ValueError(f"metric: got {metric!r}; allowed: {', '.join(_CURVE_LABELS)}")
    threshold = float(summary.get("threshold_m") or math.nan)
    fig = Figure(figsize=(7, 4.5), layout="constrained")
    ax = fig.add_subplot()
    positive = True
    n_cond = len(summary["conditions"])
    for i, (name, cond) in enumerate(summary["conditions"].items()):
        if metric not in cond:  # e.g. coverage in a folder from before it was measured
            continue
        x = np.asarray(cond["samples"], dtype=float)
        mean = np.asarray(cond[metric]["mean"], dtype=float)
        std = np.asarray(cond[metric]["std"], dtype=float)
        (line,) = ax.plot(x, mean, marker="o", markersize=3, label=name, color=_colour(i, n_cond))
        lo, hi = mean - std, mean + std
        if metric in _SHARES:
            lo, hi = np.clip(lo, 0, 1), np.clip(hi, 0, 1)
        ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.2, linewidth=0)
        finite = mean[np.isfinite(mean)]
        positive &= bool(finite.size == 0 or finite.min() > 0)
    ax.set_xlabel("samples (own database size)")
    t = _fmt_m(threshold) if math.isfinite(threshold) else "the threshold"
    ax.set_ylabel(_CURVE_LABELS[metric].format(t=t))
    if metric in _SHARES:
        ax.set_ylim(-0.02, 1.02)
    else:
        if math.isfinite(threshold):
            ax.axhline(threshold, color="0.4", linestyle="--", linewidth=1, label=f"threshold {_fmt_m(threshold)}")
        if positive:  # errors span decades as learning proceeds
            ax.set_yscale("log")
    runs = summary.get("runs", "?")
    ax.set_title(f"{summary.get('experiment', '')}: mean ± std over {runs} runs")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    if path is not None:
        save_png(fig, path)
    return fig


_PAIRED_LABELS = {
    "reaching_rate": "Δ reaching rate (condition − baseline)",
    "mean_error_m": "Δ mean error (m; below 0: smaller than the baseline's)",
    "coverage": "Δ coverage (share of reachable cells visited)",
}


def has_paired(summary: dict[str, Any]) -> bool:
    return any(c.get("paired") and c["paired"].get("samples") for c in summary["conditions"].values())


def plot_paired(summary: dict[str, Any], path: str | Path | None = None) -> Figure:
    """Paired difference curves: per condition with a baseline, the mean difference to it over
    seeds (a line) and its 95 % confidence band, one panel per metric, and the zero line.
    Points without an interval (one pair, or every pair the same) have no band."""
    metrics = [m for m in _PAIRED_LABELS if any(m in (c.get("paired") or {}) for c in summary["conditions"].values())]
    n = max(1, len(metrics))
    ncols, nrows = min(2, n), math.ceil(n / 2)  # two panels a row: wider figures read badly
    fig = Figure(figsize=(6.5 * ncols, 4.3 * nrows), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax in axes[len(metrics):]:
        ax.set_visible(False)
    n_cond = len(summary["conditions"])
    conf = 0.95
    for ax, metric in zip(axes, metrics, strict=False):
        ax.axhline(0.0, color="0.3", linewidth=1)
        for i, (name, cond) in enumerate(summary["conditions"].items()):
            paired = cond.get("paired")
            if not paired or metric not in paired or not paired.get("samples"):
                continue
            conf = paired.get("confidence", conf)
            x = np.asarray(paired["samples"], dtype=float)
            entry = paired[metric]
            mean, lo, hi = (np.array([math.nan if v is None else v for v in entry[k]], dtype=float)
                            for k in ("mean_diff", "ci_low", "ci_high"))
            colour = _colour(i, n_cond)
            ax.plot(x, mean, marker="o", markersize=3, color=colour, label=f"{name} − {paired['baseline']}")
            ok = np.isfinite(lo) & np.isfinite(hi)
            ax.fill_between(x, np.where(ok, lo, 0), np.where(ok, hi, 0), where=ok, color=colour, alpha=0.2,
                            linewidth=0)
        ax.set_xlabel("samples (own database size)")
        ax.set_ylabel(_PAIRED_LABELS[metric])
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    fig.suptitle(f"{summary.get('experiment', '')}: paired difference to the baseline, mean and "
                 f"{100 * conf:g}% CI over seeds")
    if path is not None:
        save_png(fig, path)
    return fig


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
    written = []
    for metric, name in (("reaching_rate", REACHING_RATE_PNG), ("mean_error_m", MEAN_ERROR_PNG)):
        plot_curves(summary, metric, d / name)
        written.append(d / name)
    if any("coverage" in c for c in summary["conditions"].values()):
        plot_curves(summary, "coverage", d / COVERAGE_PNG)
        written.append(d / COVERAGE_PNG)
    if has_paired(summary):
        plot_paired(summary, d / PAIRED_PNG)
        written.append(d / PAIRED_PNG)
    if (d / WORKSPACE_FILE).is_file():
        w = load_workspace_data(d / WORKSPACE_FILE)
        plot_workspace(w.arm, w.grid, w.x, w.origin, d / WORKSPACE_PNG, label=w.label)
        written.append(d / WORKSPACE_PNG)
    return written
