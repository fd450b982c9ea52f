"""`kin run CONFIG`: a whole experiment through the node graph, then the results folder.

Results folder (contract.md): summary.json, curves.csv, config.yaml (resolved), grid.csv,
reaching_rate.png, mean_error.png, paired_difference.png (with a baseline), workspace.png
(+ workspace.json, its data), provenance.json (what produced it), report.html (one page with
everything, written last), samples/*.db
(one SQLite store per run), transfer.json (+ transfer/*.json per run), logs/ (every node's log),
params/ (every node's ROS parameter file), runs/*.json (one record per finished run, see
kin_bringup.resume), failures.json when runs failed.

One `kin run` at a time per folder: it claims the folder (kin_common.domains.claim_folder) and
its node processes inherit the claim, so a resume waits for the nodes of a killed run to end.
A folder that holds results is never written over silently: `kin run` refuses unless told
`--resume` (keep the finished runs, run the rest) or `--force` (delete it, start afresh).
Files that others read are written atomically (kin_common.files). SIGINT, SIGTERM and SIGHUP
(a closed terminal or ssh session) stop the running runs cleanly and keep what finished.
"""

from __future__ import annotations

import errno
import io
import json
import os
import shutil
import signal
import sys
import time
from pathlib import Path

import numpy as np
import yaml
from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from kin_bringup.experiment import Experiment, load_experiment
from kin_bringup.orchestrator import Orchestrator, RunResult, RunSpec, prefetch_setting
from kin_bringup.resume import KeptRun, archive_config, holds_results, plan_resume
from kin_common import dds
from kin_common.domains import claim_folder
from kin_common.errors import DdsWedged, KinError
from kin_common.files import write_atomic, write_json_atomic
from kin_common.provenance import collect, short_provenance, write_provenance
from kin_eval.plots import plot_results, save_workspace_data
from kin_eval.report import write_report
from kin_eval.results import TABLE_HEADERS, RunCurve, final_table, table_headers, write_results

# How long a run waits for the folder's earlier claim (a killed kin run's nodes: they stop
# within a second or two, SIGKILLed by their lifeline after 5 s).
FOLDER_WAIT_S = 15.0


def results_dir(exp: Experiment, out: str | None) -> Path:
    return Path(out) if out else Path("results") / exp.name


def _workspace(exp: Experiment, out: Path, results: list[RunResult], grid) -> None:
    """workspace.png shows the last run of the first transfer condition (else the first)."""
    from kin_learner.store import SampleStore

    ok = [r for r in results if r.error is None and r.store.exists()]
    if not ok:
        return
    pick = next((r for r in ok if r.spec.condition.uses_transfer), ok[0])
    with SampleStore(pick.store, run=pick.spec.tag, robot="target") as s:
        rows = s.load()
    save_workspace_data(out, exp.target_arm, grid, rows["x"], rows["origin"], label=f"{pick.spec.condition.label}, run {pick.spec.run}")


def _transfer_summary(out: Path, results: list[RunResult]) -> dict | None:
    reports = []
    for r in results:
        if r.transfer_report is not None and r.transfer_report.exists():
            rep = json.loads(r.transfer_report.read_text())
            if isinstance(rep.get("corruption"), dict):
                rep["corruption"] = {k: v for k, v in rep["corruption"].items() if k != "corrupted_indices"}
            reports.append({"condition": r.spec.condition.name, "run": r.spec.run, "seed": r.spec.seed, **rep})
    if not reports:
        return None
    shares = [r["share_within_0_01_m"] for r in reports if r.get("share_within_0_01_m") is not None]
    fits = [r["fit_time_s"] for r in reports if r.get("fit_time_s") is not None]
    summary = {
        "transfers": len(reports),
        "abandoned": sum(1 for r in reports if r.get("status") == "abandoned"),
        "share_within_0_01_m": {"mean": float(np.mean(shares)) if shares else None,
                                "std": float(np.std(shares)) if shares else None},
        "fit_time_s": {"mean": float(np.mean(fits)) if fits else None, "max": float(np.max(fits)) if fits else None},
        "runs": reports,
    }
    write_json_atomic(out / "transfer.json", summary)
    return summary


def prepare_folder(folder: Path, exp: Experiment, specs: list[RunSpec], *, resume: bool, force: bool) -> dict[str, KeptRun]:
    """Check what `folder` holds before anything is written: refuse to write over results
    (KinError naming --resume and --force), delete them with force, or find the runs a resume
    keeps. A refusal leaves the folder as it was."""
    if resume and force:
        raise KinError("--resume and --force: got both; allowed: one of them (keep the finished runs, or start afresh)")
    held = holds_results(folder)
    if not held:
        return {}
    if force:
        if Path.cwd().resolve().is_relative_to(folder.resolve()):
            raise KinError(f"--force: {folder} contains the working directory; allowed: a results folder elsewhere")
        shutil.rmtree(folder)
        return {}
    if not resume:
        raise KinError(f"{folder} already holds results ({', '.join(held)}); use --resume to keep its finished "
                       f"runs and run the rest, or --force to replace it")
    return plan_resume(folder, exp.resolved(), {s.tag: s.condition.name for s in specs}, exp.samples,
                       exp.eval_every)


def _kept_result(orch: Orchestrator, spec: RunSpec, k: KeptRun) -> RunResult:
    report = orch.out / "transfer" / f"{spec.tag}.json" if spec.condition.uses_transfer else None
    curve = RunCurve(spec.condition.name, spec.run, spec.seed, evaluations=list(k.evaluations),
                     learner_cpu_s=k.learner_cpu_s)
    return RunResult(spec, curve, k.wall_time_s, orch.out / "samples" / f"{spec.tag}.db", report, restarts=k.restarts)


def _terminals() -> tuple[int, ...]:
    """Which of stdout/stderr are terminals (asked at the start: a hung-up one says no)."""
    return tuple(fd for fd in (1, 2) if os.isatty(fd))


def _quiet_after_hangup(signum: int, terminals: tuple[int, ...]) -> None:
    """After SIGHUP the terminal is gone and writing to it fails (EIO): send what went there
    to /dev/null so the summary and plots are still written."""
    if signum != getattr(signal, "SIGHUP", None) or not terminals:
        return
    null = os.open(os.devnull, os.O_WRONLY)
    for fd in terminals:
        try:
            os.dup2(null, fd)
        except OSError:
            pass
    os.close(null)


class _TerminalOut(io.TextIOBase):
    """stdout for the console, tolerant of a terminal that hangs up.

    Closing the terminal fails every write to it with EIO at once, while the SIGHUP that
    stops the runs is handled a moment later (at the main thread's next bytecode); a write
    from a progress callback in between must not end `kin run` with a traceback. After the
    first EIO the console writes nowhere; the SIGHUP handler does the rest."""

    def __init__(self, stream):
        self._stream = stream
        self.hung_up = False

    def write(self, text: str) -> int:
        if not self.hung_up:
            try:
                self._stream.write(text)
            except OSError as e:
                self._lost(e)
        return len(text)

    def flush(self) -> None:
        if not self.hung_up:
            try:
                self._stream.flush()
            except OSError as e:
                self._lost(e)

    def _lost(self, e: OSError) -> None:
        if e.errno != errno.EIO:
            raise e
        self.hung_up = True
        try:  # what the stream still buffers goes nowhere too, not into a failing flush at exit
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, self._stream.fileno())
            os.close(null)
        except (OSError, ValueError, io.UnsupportedOperation):
            pass

    def writable(self) -> bool:
        return True

    def isatty(self) -> bool:
        return not self.hung_up and self._stream.isatty()

    def fileno(self) -> int:
        return self._stream.fileno()

    @property
    def encoding(self):  # rich asks, to pick its box characters
        return getattr(self._stream, "encoding", "utf-8")


def run_experiment(config: str, *, runs: int | None = None, seed: int | None = None, out: str | None = None,
                   samples: int | None = None, parallel: int | None = None, console: Console | None = None,
                   resume: bool = False, force: bool = False) -> int:
    # Piped into a log (make run in CI, nohup), rich would wrap the results table to 80
    # columns; a terminal keeps its own width. COLUMNS still overrides.
    console = console or Console(file=_TerminalOut(sys.stdout), stderr=False,
                                 width=None if sys.stdout.isatty() or "COLUMNS" in os.environ else 132)
    exp = load_experiment(config, runs=runs, seed=seed, samples=samples, parallel=parallel)
    prefetch_setting()  # a bad KIN_PREFETCH is refused at once, not after waiting for a claimed folder
    folder = results_dir(exp, out)
    claim = claim_folder(folder)
    if claim is None:
        console.print(f"waiting for an earlier kin run on {folder} (or its node processes) to end")
        claim = claim_folder(folder, wait_s=FOLDER_WAIT_S)
    if claim is None:
        raise KinError(f"{folder}: in use by another kin run or its node processes (still after {FOLDER_WAIT_S:.0f} s); "
                       "allowed: one kin run per results folder at a time")
    try:
        return _run_claimed(exp, folder, claim, console, resume=resume, force=force)
    finally:
        claim.release()


def _run_claimed(exp: Experiment, folder: Path, claim, console: Console, *, resume: bool, force: bool) -> int:
    terminals = _terminals()
    specs = Orchestrator(exp, folder).specs()
    kept = prepare_folder(folder, exp, specs, resume=resume, force=force)
    config_text = yaml.safe_dump(exp.resolved(), sort_keys=False)
    # a resume that rewrites config.yaml (conditions added, an earlier format): the config the
    # finished runs were made with stays in the folder
    archived = archive_config(folder, config_text) if resume else None
    folder.mkdir(parents=True, exist_ok=True)
    write_atomic(folder / "config.yaml", config_text)
    record = collect()  # provenance.json before any run: a killed sweep still says what made it
    write_provenance(folder, record, keep_earlier=resume)
    t0 = time.monotonic()
    results: list[RunResult] = []
    total = exp.runs * len(exp.conditions)
    console.print(f"[bold]{exp.name}[/]: {len(exp.conditions)} conditions x {exp.runs} runs, {exp.samples} samples, "
                  f"{exp.parallel} side by side -> {folder}")
    if resume:
        console.print(f"resume: keeping {len(kept)} finished run(s) of {total}, running {total - len(kept)}")
        if archived is not None:
            console.print(f"resume: config.yaml changes (conditions added, or an earlier version's format); the "
                          f"previous one is kept as {archived.relative_to(folder)}")
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[rate]}"),
                  TimeElapsedColumn(), TimeRemainingColumn(), console=console, transient=False) as bar:
        overall = bar.add_task("all runs", total=total, rate="")
        tasks: dict[str, int] = {}

        def progress(spec: RunSpec, n: int, rate: float | None) -> None:
            if spec.tag not in tasks:
                tasks[spec.tag] = bar.add_task(f"{spec.condition.name} run {spec.run}", total=exp.samples, rate="")
            bar.update(tasks[spec.tag], completed=n, rate="" if rate is None else f"rate {rate:.2f}")

        def finished(res: RunResult) -> None:
            results.append(res)
            bar.advance(overall)
            t = tasks.pop(res.spec.tag, None)
            if t is not None:
                bar.remove_task(t)
            last = res.curve.evaluations[-1] if res.curve.evaluations else None
            # an error holds node log lines ("[target.learner]", "[/..."): text, never markup
            status = f"[red]FAILED[/] {escape(res.error.splitlines()[0].split('; ')[0])}" if res.error else \
                f"rate {last.reaching_rate:.2f}, error {last.mean_error_m * 1000:.1f} mm" if last else "no evaluation"
            bar.console.print(f"  {res.spec.condition.name} run {res.spec.run} (seed {res.spec.seed}): {status} "
                              f"[{res.wall_time_s:.1f} s]")

        orch = Orchestrator(exp, folder, progress=progress, log=bar.console.print, keep_fds=(claim.fd,))
        for spec in specs:
            if spec.tag in kept:
                results.append(_kept_result(orch, spec, kept[spec.tag]))
                bar.advance(overall)
        interrupted = False

        def stop(signum, frame):  # SIGTERM, SIGHUP as Ctrl-C: runs stop cleanly, finished ones are kept
            _quiet_after_hangup(signum, terminals)
            orch.cancel.set()
            raise KeyboardInterrupt
        previous = {sig: signal.signal(sig, stop) for sig in _stop_signals()}
        try:
            orch.run(on_result=finished, skip=frozenset(kept))
        except KeyboardInterrupt:
            interrupted = True
            bar.console.print("[yellow]interrupted: keeping the runs that finished[/]")
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        interrupted |= bool(orch.dds_hung)  # stopped like an interrupt: what finished is summarised and kept
    hup = previous.get(getattr(signal, "SIGHUP", None))
    if hup is not None:  # a lost terminal from here on: finish the summary and plots quietly
        signal.signal(signal.SIGHUP, lambda signum, frame: _quiet_after_hangup(signum, terminals))
    try:
        stale = dds.clean_stale_shm()  # what killed nodes (fault tests, crashes) left in /dev/shm
        if stale:
            console.print(f"removed {stale} shared-memory segment(s) of DDS participants that died without cleaning up")
        code = _summarise(console, exp, folder, results, t0, interrupted, record)
    finally:
        if hup is not None:
            signal.signal(signal.SIGHUP, hup)
    if orch.dds_hung:
        raise DdsWedged(f"the DDS teardown of run {orch.dds_hung[0]}'s node hung (a Fast DDS deadlock, "
                        "eProsima/Fast-DDS#6502): the sweep stopped there and the runs that finished are kept; "
                        f"go on with: kin run {exp.path} --resume --out {folder}")
    return code


def _summarise(console: Console, exp: Experiment, folder: Path, results: list[RunResult], t0: float,
               interrupted: bool, record: dict) -> int:
    wall = time.monotonic() - t0
    good = [r for r in results if r.error is None]
    failed = [r for r in results if r.error is not None]
    if failed:
        write_json_atomic(folder / "failures.json", [
            {"condition": r.spec.condition.name, "run": r.spec.run, "seed": r.spec.seed, "error": r.error} for r in failed])
        for r in failed:
            console.print(f"[red]run {r.spec.tag} failed[/]: {escape(r.error)}")
    elif not interrupted:
        (folder / "failures.json").unlink(missing_ok=True)  # a resume that ran the failed runs again
    if not good:
        console.print("[red]no run finished; nothing to summarise[/]")
        return 130 if interrupted else 1
    order = list(exp.conditions)  # the table and the summary follow the config, not finishing order
    good.sort(key=lambda r: (order.index(r.spec.condition.name), r.spec.run))
    summary = write_results(folder, exp.name, [r.curve for r in good], wall, runs=exp.runs,
                            baselines=exp.baselines, provenance=short_provenance(record))
    from kin_eval.grid import load_grid
    _, grid = load_grid(folder / "grid.csv")
    _workspace(exp, folder, good, grid)
    tsum = _transfer_summary(folder, good)
    plot_results(folder)
    write_report(folder, redraw=False)
    _print_table(console, summary, exp)
    if tsum is not None:
        share = tsum["share_within_0_01_m"]["mean"]
        console.print(f"transfer: {tsum['transfers']} fits, mapped points within 0.01 m: "
                      f"{'n/a' if share is None else f'{100 * share:.1f}%'}, mean fit time {tsum['fit_time_s']['mean'] or 0:.2f} s"
                      f"{', ' + str(tsum['abandoned']) + ' abandoned' if tsum['abandoned'] else ''}")
    console.print(f"wall time {wall:.1f} s; results in {folder}")
    if interrupted:
        return 130
    return 1 if failed else 0


def _stop_signals() -> list[int]:
    sigs = [signal.SIGINT, signal.SIGTERM]
    # SIGHUP: the terminal or ssh session closed. Left alone when ignored (nohup).
    if hasattr(signal, "SIGHUP") and signal.getsignal(signal.SIGHUP) is not signal.SIG_IGN:
        sigs.append(signal.SIGHUP)
    return sigs


def _print_table(console: Console, summary: dict, exp: Experiment) -> None:
    table = Table(title=f"{exp.name}: final evaluation (mean ± std over runs)")
    rows = final_table(summary)
    headers = table_headers(rows)  # with a baseline: the final paired difference and its CI too
    for col in headers:
        table.add_column(col, justify="left" if col in ("condition", "baseline") else "right")
    for row in rows:
        table.add_row(*row.cells(len(headers) > len(TABLE_HEADERS)))
    console.print(table)
