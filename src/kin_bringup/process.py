"""Nodes as OS processes, the way a launch file would start them (there is no `ros2 launch`).

Every node runs as `python -m <module>` with standard --ros-args, in its own session so a stop
reaches the whole process group; stop = SIGINT, then SIGTERM after a grace period, then
SIGKILL, so nothing is ever left behind. stdout/stderr go to a log file whose tail is quoted
when a node dies.

A node also dies with the process that started it, however that one ends (SIGKILL, a lost
terminal): it runs through kin_common.lifeline, which asks the kernel for SIGTERM on the
parent's death (PR_SET_PDEATHSIG) and watches its stdin, a pipe whose only write end this
process holds (it reaches the node behind a `hosts:` prefix too, e.g. ssh). The kernel's signal
follows the *thread* that started the node: start nodes from a thread that outlives them (the
orchestrator's run threads and main threads do).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections import deque
from pathlib import Path

NODE_MODULES = {
    "sim": "kin_sim.node",
    "learner": "kin_learner.node",
    "transfer": "kin_transfer.node",
    "evaluator": "kin_eval.node",
}
LIFELINE = "kin_common.lifeline"  # runs the node module, tied to this process (see above)


class NodeDied(RuntimeError):
    """A node process exited while the run still needed it."""

    def __init__(self, name: str, returncode: int | None, tail: str):
        self.name, self.returncode, self.tail = name, returncode, tail
        super().__init__(f"node {name} exited with code {returncode}; last log lines:\n{tail}")


def ros_args(namespace: str | None = None, node_name: str | None = None,
             params_file: str | Path | None = None, params: dict | None = None) -> list[str]:
    args = ["--ros-args"]
    if namespace:
        args += ["-r", f"__ns:={namespace}"]
    if node_name:
        args += ["-r", f"__node:={node_name}"]
    if params_file:
        args += ["--params-file", str(params_file)]
    for k, v in (params or {}).items():
        args += ["-p", f"{k}:={_param_literal(v)}"]
    return args


def _param_literal(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return v
    return repr(v) if isinstance(v, float) else str(v)


class NodeProcess:
    def __init__(self, name: str, module: str, args: list[str], env: dict[str, str], log_path: Path,
                 keep_fds: tuple[int, ...] = (), prefix: list[str] | None = None, server=None):
        self.name, self.module, self.args, self.env, self.log_path = name, module, args, env, Path(log_path)
        self.keep_fds = tuple(fd for fd in keep_fds if fd >= 0)
        # e.g. ['ip', 'netns', 'exec', 'kin-a']: it execs the node, so pid and group stay the node's
        self.prefix = list(prefix or [])
        # a kin_bringup.forkserver.ForkServer: fork the node from it (not behind a prefix)
        self.server = None if self.prefix else server
        self.proc = None  # subprocess.Popen, or forkserver.ForkedProcess
        self.forked = False

    def command(self) -> list[str]:
        return [*self.prefix, sys.executable, "-m", LIFELINE, self.module, *self.args]

    def start(self) -> NodeProcess:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        if self.server is not None:
            try:
                self.proc = self.server.spawn(self.module, self.args, self.env, self.log_path, self.keep_fds)
                self.forked = True
                return self
            except OSError as e:  # a server that died or cannot fork: a new interpreter, as without it
                with open(self.log_path, "a") as f:
                    f.write(f"[kin] fork server unavailable ({e}); starting a new interpreter\n")
        log = open(self.log_path, "ab")
        try:
            # stdin=PIPE is the lifeline: we never write to it; its end-of-file tells the node
            # we are gone (the pipe is close-on-exec here, so no other child holds it open).
            env = self.env if self.prefix else dict(self.env, KIN_LIFELINE_PARENT=str(os.getpid()))
            self.proc = subprocess.Popen(
                self.command(), env=env, stdin=subprocess.PIPE,
                stdout=log, stderr=subprocess.STDOUT, start_new_session=True, pass_fds=self.keep_fds,
            )
        finally:
            log.close()
        return self

    def _reaped(self) -> int:
        code = self.proc.wait()
        if self.proc.stdin is not None and not self.proc.stdin.closed:
            self.proc.stdin.close()
        return code

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc else None

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def cpu_seconds(self) -> float | None:
        """User + system CPU the node process has used so far (Linux /proc), None if unknown:
        not started, exited, no /proc, or the pid is not the node itself (a host prefix such as
        ssh or `sh -c` that does not exec the node; `ip netns exec` does)."""
        if not self.alive():
            return None
        try:
            if not self.forked:  # a fork of the server is the node; otherwise check the pid is
                with open(f"/proc/{self.proc.pid}/cmdline", "rb") as f:
                    argv = f.read().split(b"\0")
                if LIFELINE.encode() not in argv or self.module.encode() not in argv:
                    return None
            with open(f"/proc/{self.proc.pid}/stat") as f:
                return cpu_of_stat(f.read())
        except (OSError, ValueError, IndexError):
            return None

    def check(self) -> None:
        """Raise NodeDied if the process has exited."""
        if self.proc is not None and self.proc.poll() is not None:
            raise NodeDied(self.name, self.proc.returncode, self.tail())

    def tail(self, lines: int = 15) -> str:
        try:
            with open(self.log_path, errors="replace") as f:
                return "".join(deque(f, maxlen=lines)).rstrip()
        except OSError:
            return "(no log)"

    def _signal_group(self, sig: int) -> None:
        try:
            os.killpg(self.proc.pid, sig)
        except ProcessLookupError:
            pass

    def stop(self, grace: float = 5.0) -> int | None:
        """SIGINT, then SIGTERM after `grace` s, then SIGKILL; always reaps. Returns the exit code."""
        if self.proc is None:
            return None
        for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, grace), (signal.SIGKILL, 10.0)):
            if self.proc.poll() is not None:
                break
            self._signal_group(sig)
            try:
                self.proc.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                continue
        # Children of the node (none expected) would share its group: make sure they are gone.
        self._signal_group(signal.SIGKILL)
        return self._reaped()

    def kill(self) -> None:
        """SIGKILL at once (fault injection)."""
        if self.proc is not None and self.proc.poll() is None:
            self._signal_group(signal.SIGKILL)
            self._reaped()


def cpu_of_stat(stat: str) -> float:
    """utime + stime in seconds from a /proc/<pid>/stat line (fields 14 and 15; the command
    name in field 2 is in parentheses and may hold spaces and parentheses)."""
    fields = stat.rpartition(")")[2].split()  # fields from 3 on
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def start_node(kind: str, *, env: dict[str, str], log_dir: Path, name: str | None = None,
               namespace: str | None = None, params_file: str | Path | None = None,
               params: dict | None = None, keep_fds: tuple[int, ...] = (),
               prefix: list[str] | None = None, server=None) -> NodeProcess:
    """Start one Kin node (`kind` in NODE_MODULES) as its own process. `keep_fds`: descriptors
    the child inherits (the run's domain claim, so the domain stays taken while it lives)."""
    if kind not in NODE_MODULES:
        raise ValueError(f"kind: got {kind!r}; allowed: {', '.join(NODE_MODULES)}")
    label = name or f"{(namespace or '').strip('/') or 'root'}_{kind}"
    args = ros_args(namespace=namespace, params_file=params_file, params=params)
    return NodeProcess(label, NODE_MODULES[kind], args, env, Path(log_dir) / f"{label}.log", keep_fds, prefix,
                       server).start()


def stop_all(nodes: list[NodeProcess], grace: float = 5.0) -> None:
    """Stop nodes in reverse start order; SIGINT to all first so they shut down in parallel."""
    for n in nodes:
        if n.alive():
            n._signal_group(signal.SIGINT)
    deadline = time.monotonic() + grace
    for n in reversed(nodes):
        if n.proc is not None:
            try:
                n.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        n.stop(grace=grace)
