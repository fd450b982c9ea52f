"""`kin reproduce`: rerun every experiment docs/results.md quotes, and set each reproduced figure
beside the quoted one.

Which experiments, and which figures, is read from docs/results.md itself: every experiment
section carries one marker, an HTML comment (invisible on the rendered page) starting a line:

    <!-- reproduce two_link: configs/experiments/two_link.yaml
    wnn rate 0.148 ± 0.019
    wnn error_mm 38.0 ± 5.0
    wnn_lpa within_1cm_pct 75.5 ± 8.3
    wnn_lpa rate@1000 0.295
    -->

The first line names the experiment (its results folder, results/<name>, and its plots,
docs/img/<name>_<plot>.png) and its config (relative to the repository root, the folder above
docs/). Each further line is `<condition> <figure> <mean> [± <std>]`, the condition as named in
the config; figures (FIGURES):
  rate            reaching rate at the final evaluation
  error_mm        mean error at the final evaluation, in mm
  rate@N, error_mm@N   the same at N own samples
  within_1cm_pct  share of mapped points within 0.01 m of the truth, in % (transfer.json)
A figure is flagged when the reproduced value, rounded as the quoted one is written (its
number of decimals, for the mean and the std apart), differs from it.

Without --runs the results folders are replaced (results/<name>) and the plots copied to
docs/img; with --runs N (a quick check) they go to results/reproduce_runs<N>/<name> and
docs/img is left alone.
"""

from __future__ import annotations

import json
import math
import re
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from rich.console import Console
from rich.table import Table

from kin_common.errors import ConfigError

FIGURES = ("rate", "error_mm", "within_1cm_pct")
PLOTS = ("reaching_rate", "mean_error", "paired_difference", "coverage", "workspace")  # what kin plot draws
_MARKER = re.compile(r"^<!--\s*reproduce\s+(?P<name>\S+?)\s*:\s*(?P<config>\S+)[ \t]*\n(?P<body>.*?)-->", re.S | re.M)
_LINE = re.compile(r"^(?P<cond>\S+)\s+(?P<fig>[a-z_0-9]+)(?:@(?P<at>\d+))?\s+(?P<mean>[-+]?\d+(?:\.\d*)?)"
                   r"(?:\s*±\s*(?P<std>\d+(?:\.\d*)?))?\s*$")
LINE_FORMAT = "'<condition> <figure>[@<samples>] <mean> [± <std>]', figure one of " + ", ".join(FIGURES)


@dataclass(frozen=True)
class Quoted:
    """One figure as docs/results.md quotes it."""

    condition: str
    figure: str
    at: int | None  # own samples; None: the final evaluation
    mean: float
    std: float | None
    decimals: int  # of the mean as written
    std_decimals: int
    line: int  # in results.md

    @property
    def label(self) -> str:
        return self.figure + ("" if self.at is None else f"@{self.at}")

    def text(self) -> str:
        std = "" if self.std is None else f" ± {self.std:.{self.std_decimals}f}"
        return f"{self.mean:.{self.decimals}f}{std}"


@dataclass
class Entry:
    """One experiment docs/results.md quotes."""

    name: str
    config: Path
    section: str  # the heading of the section the marker sits in
    line: int
    figures: list[Quoted] = field(default_factory=list)


def _decimals(text: str) -> int:
    return len(text.split(".", 1)[1]) if "." in text else 0


def parse_results(path: str | Path) -> list[Entry]:
    """The reproduce markers of a results page, in page order."""
    path = Path(path)
    text = path.read_text()
    root = path.resolve().parent.parent
    entries: list[Entry] = []
    for m in _MARKER.finditer(text):
        start = text.count("\n", 0, m.start()) + 1
        headings = re.findall(r"^#{1,6}\s+(.+)$", text[: m.start()], re.M)
        config = Path(m["config"])
        entry = Entry(m["name"], config if config.is_absolute() else root / config, headings[-1].strip() if headings else "",
                      start)
        if any(e.name == entry.name for e in entries):
            raise ConfigError(f"{path}:{start}", entry.name, "one reproduce marker per experiment name")
        body_start = start + text.count("\n", m.start(), m.start("body"))
        for i, raw in enumerate(m["body"].splitlines()):
            line = raw.strip()
            if not line:
                continue
            f = _LINE.match(line)
            if f is None or f["fig"] not in FIGURES:
                raise ConfigError(f"{path}:{body_start + i}", line, LINE_FORMAT)
            entry.figures.append(Quoted(
                condition=f["cond"], figure=f["fig"], at=int(f["at"]) if f["at"] else None, mean=float(f["mean"]),
                std=float(f["std"]) if f["std"] else None, decimals=_decimals(f["mean"]),
                std_decimals=_decimals(f["std"]) if f["std"] else 0, line=body_start + i))
        entries.append(entry)
    if not entries:
        raise ConfigError(str(path), "no reproduce markers",
                          "a results page with markers '<!-- reproduce NAME: CONFIG' + figure lines + '-->'")
    return entries


def measured(folder: str | Path) -> Callable[[Quoted], tuple[float, float] | None]:
    """A lookup of reproduced figures (mean, std) in a results folder; None where it has none."""
    from kin_eval.results import load_summary

    folder = Path(folder)
    summary = load_summary(folder) if (folder / "summary.json").is_file() else {"conditions": {}}
    tpath = folder / "transfer.json"
    transfers = json.loads(tpath.read_text()).get("runs", []) if tpath.is_file() else []

    def lookup(q: Quoted) -> tuple[float, float] | None:
        if q.figure == "within_1cm_pct":
            import numpy as np

            shares = [r["share_within_0_01_m"] for r in transfers
                      if r.get("condition") == q.condition and r.get("share_within_0_01_m") is not None]
            return (100 * float(np.mean(shares)), 100 * float(np.std(shares))) if shares else None
        cond = summary["conditions"].get(q.condition)
        if not cond or not cond["samples"]:
            return None
        i = len(cond["samples"]) - 1 if q.at is None else (cond["samples"].index(q.at) if q.at in cond["samples"] else None)
        if i is None:
            return None
        metric, scale = ("reaching_rate", 1.0) if q.figure == "rate" else ("mean_error_m", 1000.0)
        return scale * cond[metric]["mean"][i], scale * cond[metric]["std"][i]

    return lookup


def _differs(quoted: float, got: float, decimals: int) -> bool:
    # Flagged when the reproduced value would be written differently at the quoted rounding
    # (a tolerance of 1e-9 of a unit keeps binary noise at exact halves from deciding).
    return not math.isfinite(got) or abs(got - quoted) > 0.5 * 10.0 ** -decimals * (1 + 1e-9)


def verdict(q: Quoted, got: tuple[float, float] | None) -> str:
    """'same', 'differs' or 'missing' (the reproduction has no such figure)."""
    if got is None:
        return "missing"
    if _differs(q.mean, got[0], q.decimals) or (q.std is not None and _differs(q.std, got[1], q.std_decimals)):
        return "differs"
    return "same"


def copy_plots(folder: Path, name: str, img_dir: Path) -> list[Path]:
    """results/<name>/<plot>.png -> docs/img/<name>_<plot>.png, for the plots the folder has."""
    out = []
    for plot in PLOTS:
        src = folder / f"{plot}.png"
        if src.is_file():
            img_dir.mkdir(parents=True, exist_ok=True)
            dst = img_dir / f"{name}_{plot}.png"
            shutil.copyfile(src, dst)
            out.append(dst)
    return out


def _compare_table(entry: Entry, lookup) -> tuple[Table, dict[str, int]]:
    table = Table(title=f"{entry.name} ({entry.section}): docs/results.md vs reproduced")
    for col in ("condition", "figure", "docs/results.md", "reproduced", ""):
        table.add_column(col, justify="left" if col in ("condition", "figure", "") else "right")
    counts = {"same": 0, "differs": 0, "missing": 0}
    for q in entry.figures:
        got = lookup(q)
        v = verdict(q, got)
        counts[v] += 1
        shown = "-" if got is None else (f"{got[0]:.{q.decimals}f}" + ("" if q.std is None else f" ± {got[1]:.{q.std_decimals}f}"))
        flag = {"same": "", "differs": "[bold red]DIFFERS[/]", "missing": "[yellow]MISSING[/]"}[v]
        table.add_row(q.condition, q.label, q.text(), shown, flag)
    return table, counts


def reproduce(results_md: str | Path = "docs/results.md", *, only: list[str] | None = None, runs: int | None = None,
              dry_run: bool = False, results_root: str | Path = "results", img_dir: str | Path | None = None,
              console: Console | None = None, run: Callable[..., int] | None = None) -> int:
    """Run the marked experiments (all, or `only` these names) and compare; 0 when every quoted
    figure is reproduced, 1 when one differs or is missing or a run failed, 130 on Ctrl-C.
    `run` is kin_bringup.run.run_experiment unless given (tests pass a stand-in)."""
    console = console or Console()
    results_md = Path(results_md)
    entries = parse_results(results_md)
    names = [e.name for e in entries]
    if only:
        unknown = [n for n in only if n not in names]
        if unknown:
            raise ConfigError("--only", ",".join(unknown), "names of experiments marked in the results page: " + ", ".join(names))
        entries = [e for e in entries if e.name in only]
    img_dir = Path(img_dir) if img_dir is not None else results_md.parent / "img"
    root = Path(results_root) if runs is None else Path(results_root) / f"reproduce_runs{runs}"
    for e in entries:
        if not e.config.is_file():
            raise ConfigError(f"{results_md}:{e.line}", str(e.config), "an existing experiment config")
    if dry_run:
        from kin_bringup.experiment import load_experiment

        for e in entries:
            exp = load_experiment(e.config, runs=runs)
            console.print(f"{e.name}: {e.config} ({e.section}) -> {root / e.name}: {len(exp.conditions)} conditions x "
                          f"{exp.runs} runs, {exp.samples} samples; {len(e.figures)} quoted figures")
        return 0
    if run is None:
        from kin_bringup.run import run_experiment as run
    t0 = time.monotonic()
    totals = {"same": 0, "differs": 0, "missing": 0}
    failed, walls = [], {}
    for e in entries:
        console.rule(f"{e.name}: {e.config}")
        folder = root / e.name
        t1 = time.monotonic()
        # force: the reproduction replaces its own results folder (kin run refuses an existing one otherwise)
        code = run(str(e.config), runs=runs, out=str(folder), console=console, force=True)
        walls[e.name] = time.monotonic() - t1
        if code == 130:
            console.print("[yellow]interrupted[/]")
            return 130
        if code != 0:
            failed.append(e.name)
        if runs is None:
            for p in copy_plots(folder, e.name, img_dir):
                console.print(f"plot {p}")
        table, counts = _compare_table(e, measured(folder))
        console.print(table)
        for k, v in counts.items():
            totals[k] += v
    wall = time.monotonic() - t0
    console.rule("reproduce")
    console.print(f"{len(entries)} experiments, {sum(totals.values())} quoted figures: {totals['same']} reproduced, "
                  f"{totals['differs']} differ, {totals['missing']} missing" + (f"; runs failed in {', '.join(failed)}" if failed else ""))
    console.print("wall time " + ", ".join(f"{n} {w:.0f} s" for n, w in walls.items()) + f"; total {wall:.1f} s")
    return 0 if not failed and totals["differs"] == 0 and totals["missing"] == 0 else 1


def add_parsers(sub) -> None:
    from kin_bringup.cli import command

    p = command(sub, "reproduce", _reproduce, "rerun every experiment docs/results.md quotes and compare the figures")
    p.add_argument("--only", help="comma-separated experiment names (as marked in the results page)")
    p.add_argument("--runs", type=int, help="runs per condition, a quick check (results/reproduce_runs<N>/, plots not copied)")
    p.add_argument("--dry-run", action="store_true", help="list what would run")
    p.add_argument("--results-md", default="docs/results.md", help="the results page with the reproduce markers")


def _reproduce(args) -> int:
    only = [n.strip() for n in args.only.split(",") if n.strip()] if args.only else None
    return reproduce(args.results_md, only=only, runs=args.runs, dry_run=args.dry_run)
