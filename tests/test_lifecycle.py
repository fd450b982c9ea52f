"""No orphans, whatever ends `kin run`: a lost terminal (SIGHUP) is a clean stop like Ctrl-C;
after a SIGKILL its node processes follow it (PR_SET_PDEATHSIG, and the lifeline pipe behind a
`hosts:` prefix), and the ROS domain and results folder they held are free again."""

from __future__ import annotations

import json
import os
import pty
import select
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from kin_bringup.process import NodeProcess
from kin_common.domains import LOCK_DIR, claim_folder

pytestmark = [pytest.mark.ros, pytest.mark.multiprocess]

ROOT = Path(__file__).resolve().parents[1]
TINY = {
    "name": "lifecycle",
    "target_arm": str(ROOT / "configs/arms/two_link.yaml"),
    "samples": 200, "eval_every": 100, "runs": 3, "seed": 3, "parallel": 1,
    "grid": {"count": 25},
    "conditions": {"wnn": {"model": "wnn"}},
}
# A prefix that forks the node instead of exec'ing it (as sudo or a remote shell would): the
# node's parent is the shell, so the kernel's parent-death signal cannot reach it.
FORKING_PREFIX = ["sh", "-c", '"$@"; exit $?', "sh"]


def _processes_with(marker: str) -> dict[int, str]:
    """pid -> command line of every live process whose command line mentions `marker`."""
    found = {}
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                cmd = f.read().replace(b"\0", b" ").decode(errors="replace")
            with open(f"/proc/{pid}/stat") as f:
                state = f.read().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if marker in cmd and state != "Z":
            found[int(pid)] = cmd
    return found


def _wait_for(pred, timeout: float, what: str, proc: subprocess.Popen | None = None):
    deadline = time.monotonic() + timeout
    while True:
        value = pred()
        if value:
            return value
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"kin run exited ({proc.returncode}) before {what}")
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(0.05)  # polling other processes' state with a deadline


def _start_kin_run(tmp_path: Path, config: dict, out: Path, log: Path) -> subprocess.Popen:
    cfg = tmp_path / "lifecycle.yaml"
    cfg.write_text(yaml.safe_dump(config))
    return subprocess.Popen([sys.executable, "-m", "kin_bringup.cli", "run", str(cfg), "--out", str(out)],
                            stdin=subprocess.DEVNULL, stdout=log.open("wb"), stderr=subprocess.STDOUT)


def _ppid(pid: int) -> int:
    with open(f"/proc/{pid}/stat") as f:
        return int(f.read().rsplit(")", 1)[1].split()[1])


def _node_domains(pids) -> set[int]:
    """The domains whose claim (an flock on LOCK_DIR/<domain>.lock) the processes hold open."""
    doms = set()
    for pid in pids:
        try:
            targets = [os.readlink(f"/proc/{pid}/fd/{fd}") for fd in os.listdir(f"/proc/{pid}/fd")]
        except OSError:
            continue
        doms |= {int(Path(t).stem) for t in targets
                 if Path(t).parent == LOCK_DIR and Path(t).suffix == ".lock" and Path(t).stem.isdigit()}
    return doms


def _flock_takers(path: Path) -> set[int]:
    """The pids that took the flocks still held on `path` (/proc/locks): a descriptor inherited
    by another process keeps its lock listed under the pid that took it."""
    st = os.stat(path)
    key = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    takers = set()
    with open("/proc/locks") as f:
        for line in f:
            fields = line.split()
            if "FLOCK" in fields and key in fields:
                takers.add(int(fields[fields.index(key) - 1]))
    return takers


def _nodes_up(out: Path, n: int):
    """The node processes of `out`: `python -m kin_common.lifeline <module>` ones, and forks of
    its fork server (whose command line they share: a fork server process whose parent is one)."""
    def pred():
        procs = _processes_with(str(out))
        servers = {p for p, c in procs.items() if "kin_bringup.forkserver" in c}
        nodes = {p: c for p, c in procs.items()
                 if (".node " in c and not c.startswith("sh ")) or (p in servers and _ppid(p) in servers)}
        return nodes if len(nodes) >= n else None
    return pred


@pytest.mark.parametrize(("prefix", "fork_server"), [(None, False), (None, True), (FORKING_PREFIX, True)],
                         ids=["direct", "forked", "forking_prefix"])
def test_sigkill_of_kin_run_leaves_no_process_and_frees_its_domain(graph_env, tmp_path, prefix, fork_server,
                                                                    monkeypatch):
    out = tmp_path / "out"
    config = dict(TINY, hosts={"target": {"prefix": prefix}}) if prefix else TINY
    monkeypatch.setenv("KIN_FORK_SERVER", "1" if fork_server else "0")
    proc = _start_kin_run(tmp_path, config, out, tmp_path / "kin.log")
    try:
        nodes = _wait_for(_nodes_up(out, 3), 60, "the three node processes of run 0", proc)
        doms = _node_domains(nodes)
        assert len(doms) == 1, doms
        parents = {_ppid(p) for p in nodes}
        if prefix:  # the nodes are the shells' children, not kin run's
            shells = {p for p, c in _processes_with(str(out)).items() if c.startswith("sh -c")}
            assert len(shells) == 3 and parents == shells, _processes_with(str(out))
        elif fork_server:  # forks of kin run's one fork server
            assert len(parents) == 1 and {_ppid(p) for p in parents} == {proc.pid}, _processes_with(str(out))
        else:
            assert parents == {proc.pid}
        t0 = time.monotonic()
        proc.kill()
        proc.wait(timeout=10)
        _wait_for(lambda: not _processes_with(str(out)), 15, f"no process of {out} left "
                  f"(left: {_processes_with(str(out))})")
        print(f"{len(nodes)} node processes gone {time.monotonic() - t0:.2f} s after SIGKILL of kin run")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pid in _processes_with(str(out)):  # a failing test must not leak its orphans
            os.kill(pid, signal.SIGKILL)
    (dom,) = doms
    # The dead run's claim (kin run's flock, which its nodes inherited) is gone. Checked by the
    # lock's taker, not by claiming the domain again: a test beside this one (pytest -n 2) may
    # rightly have claimed the freed domain in the meantime.
    assert proc.pid not in _flock_takers(LOCK_DIR / f"{dom}.lock")
    folder = claim_folder(out)
    assert folder is not None
    folder.release()


def test_a_lost_terminal_stops_kin_run_cleanly_and_keeps_the_finished_runs(graph_env, tmp_path):
    # kin run on a terminal of its own (setsid -c: its controlling terminal); closing the
    # terminal's master side hangs it up: the kernel sends SIGHUP, and writing to it fails.
    out = tmp_path / "out"
    cfg = tmp_path / "lifecycle.yaml"
    # runs long enough (a few seconds) that the terminal closes while run 1 is still going:
    # 200-sample runs could all end before the test saw run 1's nodes
    cfg.write_text(yaml.safe_dump(dict(TINY, samples=3000, eval_every=1000)))
    cmd = [sys.executable, "-m", "kin_bringup.cli", "run", str(cfg), "--out", str(out)]
    setsid = shutil.which("setsid")
    master, slave = pty.openpty()
    # kin run leaves an ignored SIGHUP alone (nohup); a terminal session's is the default, and a
    # child inherits an ignored one across exec: start it with the default whatever ours is
    hup = signal.signal(signal.SIGHUP, signal.SIG_DFL)
    try:
        proc = subprocess.Popen([setsid, "-c", *cmd] if setsid else cmd, stdin=slave, stdout=slave, stderr=slave)
    finally:
        signal.signal(signal.SIGHUP, hup)
    os.close(slave)
    shown = bytearray()

    def drained(pred):  # keep reading the terminal, or kin run blocks on a full one
        def check():
            while select.select([master], [], [], 0)[0]:
                try:
                    shown.extend(os.read(master, 65536))
                except OSError:
                    break
            return pred()
        return check
    try:
        _wait_for(drained(lambda: (out / "runs" / "wnn_run00.json").exists()), 90, "run 0 to finish", proc)
        _wait_for(drained(_nodes_up(out, 3)), 60, "the node processes of run 1", proc)
        t0 = time.monotonic()
        os.close(master)
        if not setsid:
            proc.send_signal(signal.SIGHUP)
        code = proc.wait(timeout=60)
        print(f"kin run exited {time.monotonic() - t0:.2f} s after its terminal closed (summary and plots written)")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert code == 130, shown.decode(errors="replace")[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    finished = sorted(p.stem for p in (out / "runs").glob("*.json"))
    assert finished and "wnn_run02" not in finished, finished
    per_run = summary["conditions"]["wnn"]["reaching_rate"]["per_run"]
    assert len(per_run) == len(finished) and summary["conditions"]["wnn"]["seeds"] == [3 + int(t[-2:]) for t in finished]
    assert (out / "curves.csv").is_file() and (out / "reaching_rate.png").is_file()
    assert not _processes_with(str(out)), _processes_with(str(out))  # stopped, not orphaned


def test_a_node_stops_when_its_lifeline_closes(graph_env, tmp_path):
    # The parent (here: the test) going away closes the pipe; the node then stops itself
    # (SIGTERM) even where no parent-death signal could reach it.
    ready = tmp_path / "ready"
    n = NodeProcess("lifeline", "kin_bringup._ignore_sigint", [], dict(graph_env, KIN_READY_FILE=str(ready)),
                    tmp_path / "l.log").start()
    try:
        _wait_for(ready.exists, 30, "the child to start")
        assert "kin_common.lifeline" in " ".join(n.proc.args)
        n.proc.stdin.close()
        assert n.proc.wait(timeout=10) == -signal.SIGTERM
    finally:
        n.kill()


def test_console_writes_to_a_hung_up_terminal_are_dropped_not_raised():
    # The terminal can fail a write (EIO) before the SIGHUP handler has run; a progress line
    # written then must not end kin run with a traceback (exit 1 instead of 130).
    import errno
    import io

    from kin_bringup.run import _TerminalOut

    class HungUp(io.StringIO):
        fail = errno.EIO

        def write(self, text):
            raise OSError(self.fail, "Input/output error")

        def isatty(self):
            return True

    out = _TerminalOut(HungUp())
    assert out.isatty() and out.write("progress\n") == 9 and out.hung_up and not out.isatty()
    out.flush()
    other = HungUp()
    other.fail = errno.ENOSPC  # anything but a lost terminal still raises
    with pytest.raises(OSError):
        _TerminalOut(other).write("x")


# kin run with the teardown of run 1's own node made to hang the way Fast DDS 2.14 can
# (eProsima/Fast-DDS#6502: a writer deletion that never returns). Everything else is real.
_HANG_TEARDOWN = """
import sys, threading
from kin_bringup import orchestrator, cli
real_init = orchestrator._Graph.__init__
def init(self, domain_id, name):
    real_init(self, domain_id, name)
    if name.endswith("run01"):
        self.node.destroy_node = lambda: threading.Event().wait()  # never returns
orchestrator._Graph.__init__ = init
sys.exit(cli.main(sys.argv[1:]))
"""


def test_a_hung_dds_teardown_stops_the_sweep_keeps_what_finished_and_resumes(graph_env, tmp_path):
    out = tmp_path / "out"
    cfg = tmp_path / "lifecycle.yaml"
    cfg.write_text(yaml.safe_dump(TINY))
    env = dict(os.environ, KIN_CLOSE_TIMEOUT_S="2")
    t0 = time.monotonic()
    try:
        done = subprocess.run([sys.executable, "-c", _HANG_TEARDOWN, "run", str(cfg), "--out", str(out)],
                              env=env, capture_output=True, text=True, timeout=240)
    finally:
        for pid in _processes_with(str(out)):  # a failing test must not leak its orphans
            os.kill(pid, signal.SIGKILL)
    took = time.monotonic() - t0
    assert done.returncode == 75, (done.stdout, done.stderr)
    err = done.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("kin: error: the DDS teardown of run wnn_run01's node hung"), done.stderr
    assert "--resume" in err[0] and "Traceback" not in done.stdout + done.stderr
    # run 1 itself had finished when its teardown hung: kept; run 2 never started
    assert sorted(p.name for p in (out / "runs").glob("*.json")) == ["wnn_run00.json", "wnn_run01.json"]
    assert json.loads((out / "summary.json").read_text())["conditions"]["wnn"]["runs_per_point"][-1] == 2
    _wait_for(lambda: not _processes_with(str(out)), 15, f"no process of {out} left (left: {_processes_with(str(out))})")
    print(f"hung teardown: kin run ended with 75 after {took:.1f} s")
    # the folder is free, and a resume runs only what is missing
    resumed = subprocess.run([sys.executable, "-m", "kin_bringup.cli", "run", str(cfg), "--out", str(out), "--resume"],
                             env=env, capture_output=True, text=True, timeout=240)
    assert resumed.returncode == 0, (resumed.stdout, resumed.stderr)
    assert "keeping 2 finished run(s) of 3, running 1" in resumed.stdout
