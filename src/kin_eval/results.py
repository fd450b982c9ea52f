"""The results folder of an experiment: summary.json, curves.csv, and the final table.

summary.json follows the contract schema; per condition it adds these keys:
- "runs_per_point": how many runs have an evaluation at each sample count. Runs of unequal
  length (an interrupted run) are aligned on sample counts; mean and std at a point are over
  the runs that have it, and the run's per_run entries are null where it has none.
- "seeds": the seed of each run, in the order of per_run.
- "learner_cpu_s" (when measured): CPU seconds of the target learner process from the start of
  babbling to the run's last evaluation (babbling, model updates, answering the evaluator),
  {"mean", "std", "per_run"} over the runs that have it (null where a run has none, e.g. a
  restarted learner).
- "paired" (only for a condition that has a baseline, see kin_eval.paired): the baseline's
  name, the sample counts and seeds both conditions have, and per metric the mean paired
  difference (condition minus baseline) with its 95 % t interval, n and the paired t-test p:
  {"baseline": NAME, "confidence": 0.95, "test": str, "samples": [...], "seeds": [...],
   "reaching_rate": {"mean_diff": [...], "ci_low": [...], "ci_high": [...], "n": [...], "p": [...]},
   "mean_error_m": {...}} (and "coverage" when both conditions have it)
At the top level "provenance" (optional) is a short record of what produced the folder (the
full one is provenance.json).
std is the population standard deviation (ddof=0) over those runs (0 for a single run).
Non-finite numbers are written as null (JSON has no NaN) and read back as NaN.
"""

from __future__ import annotations

import csv
import io
import json
import math
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kin_common.files import write_atomic, write_json_atomic
from kin_eval.metrics import Evaluation
from kin_eval.paired import paired_section

SUMMARY_FILE = "summary.json"
CURVES_FILE = "curves.csv"
METRICS = ("reaching_rate", "mean_error_m")
OPTIONAL_METRICS = ("coverage",)  # summarised like METRICS; absent from older results folders
CURVE_COLUMNS = (
    "condition", "run", "seed", "samples", "reaching_rate", "mean_error_m", "median_error_m",
    "max_error_m", "threshold_m", "goals", "invalid", "model", "coverage",
)  # fmt: skip


@dataclass
class RunCurve:
    """The evaluations of one run of one condition, in the order they were made."""

    condition: str
    run: int
    seed: int
    evaluations: list[Evaluation] = field(default_factory=list)
    learner_cpu_s: float | None = None  # the target learner's CPU from its start to the last evaluation


def _nan_to_none(v: float) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def _none_to_nan(values: Iterable[Any]) -> list[float]:
    return [math.nan if v is None else float(v) for v in values]


def condition_summary(curves: Sequence[RunCurve]) -> dict[str, Any]:
    """The summary entry of one condition from its runs (aligned on sample counts)."""
    samples = sorted({e.samples for c in curves for e in c.evaluations})
    col = {s: i for i, s in enumerate(samples)}
    tables = {m: np.full((len(curves), len(samples)), np.nan) for m in METRICS + OPTIONAL_METRICS}
    present = np.zeros((len(curves), len(samples)), dtype=bool)
    for r, c in enumerate(curves):
        for e in c.evaluations:
            j = col[e.samples]
            if present[r, j]:
                raise ValueError(f"samples: got {e.samples} twice in run {c.run} of {c.condition!r}; allowed: one evaluation per sample count")
            present[r, j] = True
            for m in tables:
                tables[m][r, j] = getattr(e, m)
    out: dict[str, Any] = {"samples": samples}
    for m, table in tables.items():
        if m in OPTIONAL_METRICS and np.isnan(table).all():  # not measured (e.g. evaluations from before it)
            continue
        with warnings.catch_warnings():  # a point where every run has NaN gives NaN, quietly
            warnings.simplefilter("ignore", RuntimeWarning)
            mean, std = np.nanmean(table, axis=0), np.nanstd(table, axis=0)
        out[m] = {
            "mean": [_nan_to_none(v) for v in mean],
            "std": [_nan_to_none(v) for v in std],
            "per_run": [[_nan_to_none(v) for v in row] for row in table],
        }
    cpu = [c.learner_cpu_s for c in curves]
    if any(v is not None for v in cpu):  # measured (node processes on Linux)
        known = [v for v in cpu if v is not None]
        out["learner_cpu_s"] = {"mean": float(np.mean(known)), "std": float(np.std(known)),
                                "per_run": [_nan_to_none(v) if v is not None else None for v in cpu]}
    out["runs_per_point"] = present.sum(axis=0).astype(int).tolist()
    out["seeds"] = [int(c.seed) for c in curves]
    return out


def build_summary(experiment: str, curves: Sequence[RunCurve], wall_time_s: float, runs: int | None = None,
                  threshold_m: float | None = None, baselines: dict[str, str] | None = None,
                  provenance: dict[str, Any] | None = None) -> dict[str, Any]:
    """The summary.json dict. Conditions keep the order of first appearance in `curves`;
    within a condition runs are ordered by run number. `runs` defaults to the most runs any
    condition has; `threshold_m` to the (single) threshold of the evaluations. `baselines`
    ({condition: baseline condition}) adds each such condition's "paired" entry (a baseline
    without any finished run gives empty lists); `provenance` is stored as is."""
    by_condition: dict[str, list[RunCurve]] = {}
    for c in curves:
        by_condition.setdefault(c.condition, []).append(c)
    thresholds = {e.threshold_m for c in curves for e in c.evaluations}
    if threshold_m is None:
        if len(thresholds) > 1:
            raise ValueError(f"threshold_m: got {sorted(thresholds)}; allowed: one threshold per experiment")
        threshold_m = thresholds.pop() if thresholds else math.nan
    elif thresholds - {threshold_m}:
        raise ValueError(f"threshold_m: got {threshold_m} but the evaluations used {sorted(thresholds)}")
    conditions = {name: condition_summary(sorted(runs_, key=lambda c: c.run)) for name, runs_ in by_condition.items()}
    for name, base in (baselines or {}).items():
        if name in conditions and base != name:
            conditions[name]["paired"] = paired_section(conditions[name], conditions.get(base) or condition_summary([]),
                                                        base, METRICS + OPTIONAL_METRICS)  # missing ones left out
    out = {
        "experiment": str(experiment),
        "runs": int(runs if runs is not None else max((len(v) for v in by_condition.values()), default=0)),
        "threshold_m": _nan_to_none(float(threshold_m)),
        "wall_time_s": float(wall_time_s),
        "conditions": conditions,
    }
    if provenance is not None:
        out["provenance"] = provenance
    return out


def write_results(results_dir: str | Path, experiment: str, curves: Sequence[RunCurve], wall_time_s: float,
                  runs: int | None = None, baselines: dict[str, str] | None = None,
                  provenance: dict[str, Any] | None = None) -> dict[str, Any]:
    """Write summary.json and curves.csv into results_dir (created if missing); returns the summary."""
    d = Path(results_dir)
    d.mkdir(parents=True, exist_ok=True)
    summary = build_summary(experiment, curves, wall_time_s, runs, baselines=baselines, provenance=provenance)
    write_summary(d / SUMMARY_FILE, summary)
    write_curves(d / CURVES_FILE, curves)
    return summary


def write_summary(path: str | Path, summary: dict[str, Any]) -> Path:
    # allow_nan=False: a NaN slipping through would make the file unreadable by strict parsers.
    return write_json_atomic(path, summary, allow_nan=False)


def _results_file(path: str | Path, name: str) -> Path:
    p = Path(path)
    return p / name if p.is_dir() else p


def load_summary(path: str | Path) -> dict[str, Any]:
    """summary.json from a results folder (or the file itself), checked against the schema;
    nulls in the metric lists come back as NaN."""
    p = _results_file(path, SUMMARY_FILE)
    try:
        data = json.loads(p.read_text())
    except ValueError as e:  # json.JSONDecodeError, UnicodeDecodeError: name the file
        raise ValueError(f"{p}: not valid JSON ({e})") from None
    for key in ("experiment", "runs", "threshold_m", "wall_time_s", "conditions"):
        if key not in data:
            raise ValueError(f"{p}: {key}: missing; allowed: a summary.json with keys experiment, runs, threshold_m, wall_time_s, conditions")
    if data["threshold_m"] is None:
        data["threshold_m"] = math.nan
    for name, cond in data["conditions"].items():
        n = len(cond.get("samples", []))
        for metric in METRICS + tuple(m for m in OPTIONAL_METRICS if m in cond):
            m = cond.get(metric)
            if not isinstance(m, dict) or len(m.get("mean", ())) != n or len(m.get("std", ())) != n:
                raise ValueError(f"{p}: conditions.{name}.{metric}: got {m!r:.80}; allowed: mean and std lists as long as samples ({n})")
            m["mean"], m["std"] = _none_to_nan(m["mean"]), _none_to_nan(m["std"])
            m["per_run"] = [_none_to_nan(row) for row in m.get("per_run", [])]
        if cond.get("paired") is not None:
            _load_paired(cond["paired"], f"{p}: conditions.{name}.paired")
    return data


def _load_paired(paired: Any, where: str) -> None:
    if not isinstance(paired, dict) or not isinstance(paired.get("baseline"), str) or not isinstance(paired.get("samples"), list):
        raise ValueError(f"{where}: got {paired!r:.80}; allowed: a mapping with baseline, samples and per-metric lists")
    n = len(paired["samples"])
    for metric, entry in paired.items():
        if not isinstance(entry, dict):
            continue
        for key in ("mean_diff", "ci_low", "ci_high", "n", "p"):
            if not isinstance(entry.get(key), list) or len(entry[key]) != n:
                raise ValueError(f"{where}.{metric}.{key}: got {entry.get(key)!r:.80}; allowed: a list as long as samples ({n})")
        for key in ("mean_diff", "ci_low", "ci_high", "p"):
            entry[key] = _none_to_nan(entry[key])


def write_curves(path: str | Path, curves: Sequence[RunCurve]) -> Path:
    """curves.csv: one row per condition, run and evaluation point (columns CURVE_COLUMNS);
    NaN is written as an empty cell."""
    f = io.StringIO(newline="")
    w = csv.writer(f)
    w.writerow(CURVE_COLUMNS)
    for c in curves:
        for e in c.evaluations:
            d = e.to_dict()
            row = {"condition": c.condition, "run": c.run, "seed": c.seed, **d}
            w.writerow(["" if row[k] is None else (repr(row[k]) if isinstance(row[k], float) else row[k]) for k in CURVE_COLUMNS])
    return write_atomic(path, f.getvalue())


def load_curves(path: str | Path) -> list[RunCurve]:
    """The run curves from curves.csv (a results folder or the file), in file order."""
    p = _results_file(path, CURVES_FILE)
    curves: dict[tuple[str, int], RunCurve] = {}
    with p.open(newline="") as f:
        for row in csv.DictReader(f):
            key = (row["condition"], int(row["run"]))
            if key not in curves:
                curves[key] = RunCurve(row["condition"], int(row["run"]), int(row["seed"]))
            values = {k: (None if v == "" else v) for k, v in row.items()}
            curves[key].evaluations.append(Evaluation.from_dict(values))
    return list(curves.values())


# -- the final table ------------------------------------------------------------------------

TABLE_HEADERS = ("condition", "samples", "runs", "reaching rate", "mean error (m)")
# with a baseline: the paired difference at the last sample count both conditions have
PAIRED_HEADERS = ("baseline", "pairs", "Δ rate [95% CI]", "Δ error (m) [95% CI]")


@dataclass(frozen=True)
class PairedFinal:
    """A condition's paired difference to its baseline at their last common sample count."""

    baseline: str
    samples: int | None  # None: no common sample count
    n: int
    rate_diff: float
    rate_ci: tuple[float, float]
    rate_p: float
    error_diff: float
    error_ci: tuple[float, float]
    error_p: float


def _signed(v: float, digits: int) -> str:
    return "n/a" if not math.isfinite(v) else f"{v:+.{digits}f}"


def _diff_cell(diff: float, ci: tuple[float, float], digits: int) -> str:
    ci_text = f"[{_signed(ci[0], digits)}, {_signed(ci[1], digits)}]" if all(map(math.isfinite, ci)) else "[no CI]"
    return f"{_signed(diff, digits)} {ci_text}"


@dataclass(frozen=True)
class TableRow:
    """One condition at its final evaluation point (the largest sample count)."""

    condition: str
    samples: int
    runs: int  # runs that have this point
    rate_mean: float
    rate_std: float
    error_mean: float
    error_std: float
    paired: PairedFinal | None = None

    def cells(self, with_paired: bool = False) -> tuple[str, ...]:
        """Strings for TABLE_HEADERS (+ PAIRED_HEADERS with with_paired), e.g. for
        rich.table.Table.add_row(*row.cells())."""
        out = (
            self.condition,
            str(self.samples),
            str(self.runs),
            f"{self.rate_mean:.3f} ± {self.rate_std:.3f}",
            f"{self.error_mean:.4f} ± {self.error_std:.4f}",
        )
        if not with_paired:
            return out
        p = self.paired
        if p is None:
            return out + ("", "", "", "")
        if p.samples is None:
            return out + (p.baseline, "0", "no common evaluation", "")
        at = "" if p.samples == self.samples else f" @{p.samples}"
        return out + (p.baseline + at, str(p.n), _diff_cell(p.rate_diff, p.rate_ci, 3), _diff_cell(p.error_diff, p.error_ci, 4))


def table_headers(rows: Sequence[TableRow]) -> tuple[str, ...]:
    """The headers for these rows: the paired columns only when some row has a baseline."""
    return TABLE_HEADERS + (PAIRED_HEADERS if any(r.paired is not None for r in rows) else ())


def _paired_final(paired: dict[str, Any]) -> PairedFinal:
    nan = _none_to_nan
    if not paired.get("samples"):
        return PairedFinal(paired["baseline"], None, 0, math.nan, (math.nan, math.nan), math.nan, math.nan,
                           (math.nan, math.nan), math.nan)
    rr, me = paired.get("reaching_rate", {}), paired.get("mean_error_m", {})

    def last(entry: dict, key: str) -> float:
        return nan(entry[key])[-1] if entry.get(key) else math.nan

    return PairedFinal(
        baseline=paired["baseline"], samples=int(paired["samples"][-1]), n=int((rr.get("n") or [0])[-1]),
        rate_diff=last(rr, "mean_diff"), rate_ci=(last(rr, "ci_low"), last(rr, "ci_high")), rate_p=last(rr, "p"),
        error_diff=last(me, "mean_diff"), error_ci=(last(me, "ci_low"), last(me, "ci_high")), error_p=last(me, "p"),
    )


def final_table(summary: dict[str, Any]) -> list[TableRow]:
    """Rows of the final table, one per condition, in summary order (conditions without any
    evaluation are left out). Accepts a summary as built or as loaded (null or NaN)."""
    rows = []
    for name, cond in summary["conditions"].items():
        if not cond["samples"]:
            continue
        rr, me = cond["reaching_rate"], cond["mean_error_m"]
        nan = _none_to_nan
        runs = cond.get("runs_per_point", [len(rr.get("per_run", []))] * len(cond["samples"]))[-1]
        rows.append(
            TableRow(
                condition=name,
                samples=int(cond["samples"][-1]),
                runs=int(runs),
                rate_mean=nan(rr["mean"])[-1],
                rate_std=nan(rr["std"])[-1],
                error_mean=nan(me["mean"])[-1],
                error_std=nan(me["std"])[-1],
                paired=_paired_final(cond["paired"]) if cond.get("paired") else None,
            )
        )
    return rows


def format_table(rows: Sequence[TableRow]) -> str:
    """A plain-text table (columns padded, a rule under the header)."""
    headers = table_headers(rows)
    with_paired = len(headers) > len(TABLE_HEADERS)
    grid = [headers] + [r.cells(with_paired) for r in rows]
    widths = [max(len(line[i]) for line in grid) for i in range(len(headers))]

    def line(cells: Sequence[str]) -> str:
        return " | ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths, strict=True))).rstrip()

    rule = "-+-".join("-" * w for w in widths)
    return "\n".join([line(grid[0]), rule] + [line(r) for r in grid[1:]])
