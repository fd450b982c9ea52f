"""Nodes as OS processes, the way a launch file would start them (there is no `ros2 launch`).

Every node runs as `python -m <module>` with standard --ros-args, in its own session so a stop
reaches the whole process group; stop = SIGINT, then SIGTERM after a grace period, then
SIGKILL, so nothing is ever left behind. stdout/stderr go to a log file whose tail is quoted
when a node dies.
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
                 keep_fds: tuple[int, ...] = (), prefix: list[str] | None = None):
        self.name, self.module, self.args, self.env, self.log_path = name, module, args, env, Path(log_path)
        self.keep_fds = tuple(fd for fd in keep_fds if fd >= 0)
        # e.g. ['ip', 'netns', 'exec', 'kin-a']: it execs the node, so pid and group stay the node's
        self.prefix = list(prefix or [])
        self.proc: subprocess.Popen | None = None

    def start(self) -> NodeProcess:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        log = open(self.log_path, "ab")
        try:
            self.proc = subprocess.Popen(
                [*self.prefix, sys.executable, "-m", self.module, *self.args], env=self.env, stdin=subprocess.DEVNULL,
                stdout=log, stderr=subprocess.STDOUT, start_new_session=True, pass_fds=self.keep_fds,
            )
        finally:
            log.close()
        return self

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc else None

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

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
        return self.proc.wait()

    def kill(self) -> None:
        """SIGKILL at once (fault injection)."""
        if self.proc is not None and self.proc.poll() is None:
            self._signal_group(signal.SIGKILL)
            self.proc.wait()


def start_node(kind: str, *, env: dict[str, str], log_dir: Path, name: str | None = None,
               namespace: str | None = None, params_file: str | Path | None = None,
               params: dict | None = None, keep_fds: tuple[int, ...] = (),
               prefix: list[str] | None = None) -> NodeProcess:
    """Start one Kin node (`kind` in NODE_MODULES) as its own process. `keep_fds`: descriptors
    the child inherits (the run's domain claim, so the domain stays taken while it lives)."""
    if kind not in NODE_MODULES:
        raise ValueError(f"kind: got {kind!r}; allowed: {', '.join(NODE_MODULES)}")
    label = name or f"{(namespace or '').strip('/') or 'root'}_{kind}"
    args = ros_args(namespace=namespace, params_file=params_file, params=params)
    return NodeProcess(label, NODE_MODULES[kind], args, env, Path(log_dir) / f"{label}.log", keep_fds, prefix).start()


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
