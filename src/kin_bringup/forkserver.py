"""Node processes forked from a pre-imported server instead of started as new interpreters.

Every node still runs in a process of its own, created for its run and gone with it, exactly
as `python -m kin_common.lifeline <module>` would run it; only the start differs. A fresh
interpreter spends 0.3-1.7 s of CPU importing rclpy, PyBullet, numpy, scipy and scikit-learn
before a node exists (most of a short run's cost: three to six nodes per run). The server
imports them once; a node is then a fork of it (copy-on-write, milliseconds), which runs the
node module as `__main__` with the node's own arguments, environment and log file. A run
therefore starts from the same code in a new process, with no state of any earlier run: the
results are the same as with new interpreters (tests/test_forkserver.py compares the two),
and a node that dies takes nothing else with it.

    python -m kin_bringup.forkserver SOCKET_FD [LABEL] [--warm ARM_YAML...]

(LABEL, e.g. the results folder's log directory, only names the server and its nodes in `ps`:
a forked node's command line is the server's. --warm: arms whose evaluator start-up work, the
reachable region and coverage cells, the server does once for all its forks.)

Protocol, over a Unix SOCK_SEQPACKET socket pair (one JSON message per packet; descriptors a
node must hold, such as its run's domain claim, ride along with SCM_RIGHTS):
  -> {"op": "spawn", "id": N, "module": M, "args": [...], "env": {...}, "log": PATH}
  <- {"op": "started", "id": N, "pid": P} or {"op": "failed", "id": N, "error": TEXT}
  <- {"op": "exit", "id": N, "code": C}     (C as subprocess.Popen gives it: -SIG for a signal)
  <- {"op": "ready", "id": 0}               (once, after the imports and warm-up)
The server's stdin is the orchestrator's lifeline pipe (kin_common.lifeline) and every node
inherits it: when the orchestrator is gone, however, the server sees end-of-file and exits and
each node stops itself as it always did. The server also asks for SIGTERM on its parent's death,
and each node for SIGTERM on the server's.
"""

from __future__ import annotations

import ctypes
import json
import os
import selectors
import signal
import socket
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path

MAX_PACKET = 1 << 20
READY_TIMEOUT_S = 600.0  # the server's imports and warm-up, before any fork is timed
MAX_FDS = 16
SERVER_MODULE = "kin_bringup.forkserver"  # also what a forked node's command line shows
PRELOAD = ("rclpy", "numpy", "scipy.spatial", "pybullet", "sklearn.mixture", "sklearn.cluster",
           "kin_sim.node", "kin_learner.node", "kin_eval.node", "kin_transfer.node")


# -- the server ---------------------------------------------------------------------------------
def _flush_c_stdio() -> None:
    # C-level stdio (PyBullet's and Bullet's printf) is buffered apart from Python's: flushed
    # before a fork, so a child does not inherit (and repeat) the server's pending output, and
    # before a child's os._exit, which would drop it.
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass


def _child(req: dict, fds: list[int], server: socket.socket, private: tuple[int, ...], server_pid: int,
           session_ready: int) -> int:
    """In the forked child: become the node's process and run its module (never returns to the
    server loop)."""
    from kin_common import lifeline

    os.setsid()  # its own session and group, as start_new_session gives a Popen'd node
    os.close(session_ready)  # the server says "started" only now: a stop can reach the group
    signal.set_wakeup_fd(-1)
    signal.signal(signal.SIGCHLD, signal.SIG_DFL)
    server.close()
    for fd in private:  # the server's own descriptors (wake-up pipe, selector)
        try:
            os.close(fd)
        except OSError:
            pass
    log = os.open(req["log"], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(log, 1)
    os.dup2(log, 2)
    os.close(log)
    for fd in fds:  # the claims it holds for its lifetime (inheritable, as pass_fds makes them)
        os.set_inheritable(fd, True)
    os.environ.clear()
    os.environ.update(req["env"])
    os.environ[lifeline.PARENT_ENV] = str(server_pid)  # the lifeline checks we are still its child
    # Run the module as a new interpreter would: as __main__ only, not a second time beside the
    # server's preloaded copy (its dependencies stay loaded, which is the point).
    sys.modules.pop(req["module"], None)
    return lifeline.main([req["module"], *req["args"]])


def _spawn(req: dict, fds: list[int], server: socket.socket, private: tuple[int, ...]) -> int:
    sys.stdout.flush()
    sys.stderr.flush()
    _flush_c_stdio()
    server_pid = os.getpid()
    ready_r, ready_w = os.pipe()
    try:
        pid = os.fork()
    except OSError:
        os.close(ready_r)
        os.close(ready_w)
        raise
    if pid:
        os.close(ready_w)
        try:
            os.read(ready_r, 1)  # end-of-file once the child has its own session (or has died)
        finally:
            os.close(ready_r)
        return pid
    code = 1
    try:
        os.close(ready_r)
        code = _child(req, fds, server, private, server_pid, ready_w)
    except SystemExit as e:  # the node module's `raise SystemExit(main())`
        if isinstance(e.code, int) or e.code is None:
            code = e.code or 0
        else:  # as the interpreter does: the message to stderr, status 1
            print(e.code, file=sys.stderr)
    except KeyboardInterrupt:
        code = 128 + signal.SIGINT
    except BaseException:
        traceback.print_exc()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
            _flush_c_stdio()
        finally:
            os._exit(code)


def _send(sock: socket.socket, msg: dict) -> None:
    try:
        sock.send(json.dumps(msg).encode())
    except OSError:
        pass  # the orchestrator is gone; its end-of-file ends the loop


def _warm(arm_paths: list[str]) -> None:
    """Build what an evaluator computes at start from its arm alone, the reachable region and
    coverage cells (cached per arm in kin_eval.grid and kin_eval.coverage, which stay loaded):
    every forked evaluator inherits them instead of spending 0.3 s (two links), 1.9 s (three)
    or 12-23 s (ten) per run. They depend on the kinematics only, so the children compute nothing differently."""
    from kin_eval.coverage import coverage_cells
    from kin_sim.arm import load_arm

    for path in arm_paths:
        t0 = time.monotonic()
        try:
            coverage_cells(load_arm(path))
        except Exception as e:  # noqa: BLE001 - the evaluator reports a bad arm file itself
            print(f"forkserver: not warmed for {path}: {e}", flush=True)
        else:
            print(f"forkserver: warmed {path} in {time.monotonic() - t0:.2f} s", flush=True)


def _settle() -> None:
    """Do once here what every forked node would otherwise do first, each on its own copy
    (bench/run_overhead.py; a learner took 0.34 s from fork to node, 0.08 s after this):
    - rclpy loads a message type's C type support at its first publisher, subscription or
      service of that type (~0.05 s per node): loaded here for every interface class the
      imported modules hold;
    - rclpy's logger finds its caller through `inspect`, whose first call maps the file of every
      loaded module (~0.15 s, with scikit-learn and scipy loaded): mapped here;
    - a node's start-up `gc.collect()` walked every inherited object (~0.05 s, and each page
      it touches is copied): they are frozen here, out of the collector's reach in every fork.
    None of it changes what a node computes."""
    import gc
    import inspect

    from rclpy.type_support import check_for_type_support

    for name, module in list(sys.modules.items()):
        if module is None or not name.endswith((".msg", ".srv")):
            continue
        try:  # an odd module (a __getattr__ that raises) must not keep the server from starting
            classes = [getattr(module, attr, None) for attr in dir(module)]
        except Exception as e:  # noqa: BLE001 - a node loads what it needs itself (and reports it)
            print(f"forkserver: type supports of {name} not loaded: {e}", flush=True)
            continue
        for cls in classes:
            if isinstance(cls, type) and hasattr(type(cls), "__import_type_support__"):
                try:
                    check_for_type_support(cls)
                except Exception as e:  # noqa: BLE001 - as above, for one class
                    print(f"forkserver: no type support for {name}.{cls.__name__}: {e}", flush=True)
    inspect.getmodule(inspect.currentframe())
    gc.collect()
    gc.freeze()


def serve(sock: socket.socket, warm: list[str] | None = None) -> int:
    from kin_common.lifeline import set_parent_death_signal

    set_parent_death_signal(signal.SIGTERM)
    for name in PRELOAD:
        __import__(name)
    _warm(warm or [])
    _settle()
    _send(sock, {"op": "ready", "id": 0})  # spawn() timeouts count from here, not from the start
    children: dict[int, int] = {}  # pid -> request id
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)  # wakes the selector through the pipe
    sel = selectors.DefaultSelector()
    sel.register(sock, selectors.EVENT_READ, "sock")
    sel.register(0, selectors.EVENT_READ, "lifeline")
    sel.register(wake_r, selectors.EVENT_READ, "wake")
    while True:
        for key, _ in sel.select(timeout=1.0):
            if key.data == "lifeline":
                try:
                    if not os.read(0, 4096):
                        return 0  # the orchestrator is gone; the nodes follow by their lifeline
                except OSError:
                    return 0
            elif key.data == "wake":
                os.read(wake_r, 4096)
            else:
                try:
                    data, fds, _, _ = socket.recv_fds(sock, MAX_PACKET, MAX_FDS)
                except OSError:
                    return 0
                if not data:
                    return 0  # the orchestrator closed the socket: no more nodes
                req = None
                try:
                    req = json.loads(data)
                    rid = req["id"]
                    if not (isinstance(req["module"], str) and isinstance(req["args"], list)
                            and isinstance(req["env"], dict) and isinstance(req["log"], str)):
                        raise ValueError("module, args, env, log: of the wrong types")
                    pid = _spawn(req, fds, sock, (wake_r, wake_w, sel.fileno()))
                except (OSError, ValueError, KeyError, TypeError) as e:
                    _send(sock, {"op": "failed", "id": req.get("id") if isinstance(req, dict) else None,
                                 "error": str(e)})
                    continue
                finally:
                    # The child holds its own copies (or none was made): the server's must go, or it
                    # would hold every run's domain claim until the sweep ends (domains run out).
                    for fd in fds:
                        try:
                            os.close(fd)
                        except OSError:
                            pass
                children[pid] = rid
                _send(sock, {"op": "started", "id": rid, "pid": pid})
        while children:  # reap every child that has ended, and say so
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                break
            if pid == 0:
                break
            if pid in children:
                _send(sock, {"op": "exit", "id": children.pop(pid), "code": os.waitstatus_to_exitcode(status)})


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args, warm = (argv[: argv.index("--warm")], argv[argv.index("--warm") + 1 :]) if "--warm" in argv else (argv, [])
    if len(args) not in (1, 2) or not args[0].isdigit():
        print("usage: python -m kin_bringup.forkserver SOCKET_FD [LABEL] [--warm ARM_YAML...] (started by the "
              "orchestrator)", file=sys.stderr)
        return 2
    return serve(socket.socket(fileno=int(args[0])), warm)


# -- the orchestrator's side ----------------------------------------------------------------------
class ForkedProcess:
    """A node forked by the server, with the part of subprocess.Popen that NodeProcess uses."""

    def __init__(self, pid: int, args: list[str], server: ForkServer):
        self.pid, self.args, self.stdin, self.returncode = pid, args, None, None
        self._done = threading.Event()
        self._server = server

    def _ended(self, code: int) -> None:
        self.returncode = code
        self._done.set()

    def poll(self) -> int | None:
        if self.returncode is None and not self._server.alive():
            self._orphaned()
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._done.wait(0.5 if deadline is None else max(0.0, min(0.5, deadline - time.monotonic()))):
            if self.poll() is not None:
                break
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(self.args, timeout)
        return self.returncode

    def _orphaned(self) -> None:
        # The server died first: nobody reports this node's exit, whose code is then unknown;
        # it is known to have ended by its pid only, and reported as killed (-SIGKILL).
        try:
            os.kill(self.pid, 0)
            with open(f"/proc/{self.pid}/stat") as f:
                if f.read().rpartition(")")[2].split()[0] != "Z":
                    return  # still running
        except OSError:
            pass
        self._ended(-signal.SIGKILL)


# Read when the interpreter or a library (OpenBLAS, OpenMP, glibc, scikit-learn, Kin's own
# module constants) starts, i.e. in the server, not when the node starts: a node that needs
# other values than the server's is started as a new interpreter.
_AT_START_PREFIXES = ("PYTHON", "LD_", "MALLOC_", "GLIBC_", "OPENBLAS_", "OMP_", "GOMP_", "MKL_", "KMP_", "SKLEARN_")
_AT_START_KEYS = ("KIN_DOMAIN_LOCK_DIR", "TZ")


def _read_at_start(key: str) -> bool:
    return key in _AT_START_KEYS or key.startswith(_AT_START_PREFIXES)


def _kill_group(pid: int) -> None:
    for kill in (os.killpg, os.kill):
        try:
            kill(pid, signal.SIGKILL)
            return
        except OSError:
            continue


class ForkServer:
    """The server process and its socket; spawn() is safe from any thread. Start it from a
    thread that outlives every node it forks (its parent-death signal follows that thread)."""

    def __init__(self, env: dict[str, str], log_path: Path, label: str = "", start_timeout: float = 60.0,
                 warm: list[str] | tuple[str, ...] = ()):
        """`warm`: arm files whose evaluator start-up work the server does once (see _warm)."""
        self._sock, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        Path(log_path).parent.mkdir(parents=True, exist_ok=True)
        log = open(log_path, "ab")
        try:
            self.proc = subprocess.Popen([sys.executable, "-m", SERVER_MODULE, str(theirs.fileno()),
                                          *([label] if label else []), *(["--warm", *map(str, warm)] if warm else [])],
                                         env=env, stdin=subprocess.PIPE, stdout=log, stderr=subprocess.STDOUT,
                                         pass_fds=(theirs.fileno(),), start_new_session=True)
        finally:
            log.close()
            theirs.close()
        self.log_path, self.start_timeout = Path(log_path), start_timeout
        self.env = dict(env)
        self._broken = False
        self._sock.settimeout(10.0)  # a send to a stalled server fails instead of blocking
        self._lock = threading.Lock()
        self._next = 0
        self._waiting: dict[int, tuple[threading.Event, list, list[str]]] = {}
        self._children: dict[int, ForkedProcess] = {}
        self._closed = False
        self._ready = threading.Event()  # imports and warm-up done
        self._reader = threading.Thread(target=self._read, name="kin-forkserver", daemon=True)
        self._reader.start()

    def alive(self) -> bool:
        return not self._broken and self.proc.poll() is None

    def _read(self) -> None:
        while True:
            try:
                data = self._sock.recv(MAX_PACKET)
            except TimeoutError:
                continue  # idle; the timeout is there for sends
            except OSError:
                data = b""
            if not data:
                break
            try:
                msg = json.loads(data)
                op, rid = msg["op"], msg["id"]
                if op == "ready":
                    self._ready.set()
                    continue
                if op == "exit":  # always after its "started": the server sends in that order
                    child = self._children.pop(rid, None)
                    if child is not None:
                        child._ended(int(msg["code"]))
                    continue
                with self._lock:
                    waiting = self._waiting.get(rid)
                    if op == "started":  # registered here, before its exit can be read
                        child = ForkedProcess(int(msg["pid"]), waiting[2] if waiting else [], self)
                        self._children[rid] = child
                        if waiting is None:  # its spawn() gave up (timeout) and started the node
                            _kill_group(child.pid)  # another way: this fork must not run beside it
                            continue
                        waiting[1].append(child)
                    elif waiting is not None:
                        waiting[1].append(msg)
                    else:
                        continue
                waiting[0].set()
            except (ValueError, KeyError, TypeError, IndexError):
                continue  # not a message of ours
        with self._lock:
            self._broken = True  # the server is gone: nobody will answer
            self._ready.set()
            for ev, _, _ in self._waiting.values():
                ev.set()

    def spawn(self, module: str, args: list[str], env: dict[str, str], log_path: Path,
              fds: tuple[int, ...] = ()) -> ForkedProcess:
        """Fork a node running `module` with `args`; raises OSError if the server cannot."""
        differs = sorted(k for k in set(env) | set(self.env) if _read_at_start(k) and env.get(k) != self.env.get(k))
        if differs:  # read when the interpreter or a library starts: a fork would not see them
            raise OSError(f"the node's environment differs from the server's in {', '.join(differs)}")
        with self._lock:
            if self._closed or not self.alive():
                raise OSError("the fork server is not running")
            self._next += 1
            rid = self._next
            ev, box = threading.Event(), []
            self._waiting[rid] = (ev, box, [sys.executable, "-m", SERVER_MODULE, module, *args])
            req = {"op": "spawn", "id": rid, "module": module, "args": list(args), "env": dict(env),
                   "log": str(log_path)}
            try:
                socket.send_fds(self._sock, [json.dumps(req).encode()], list(fds))
            except OSError:
                self._waiting.pop(rid, None)
                raise
        try:
            # Imports and warm-up first (a ten-link arm's coverage cells take 12-23 s), then the
            # fork itself within start_timeout; a server that never gets ready is given up.
            ready = self._ready.wait(READY_TIMEOUT_S)
            if not ready or not ev.wait(self.start_timeout) or not box:
                self._give_up()
                raise OSError(f"the fork server did not start {module} within {self.start_timeout:.0f} s")
            if not isinstance(box[0], ForkedProcess):
                raise OSError(f"the fork server could not start {module}: {box[0].get('error')}")
            return box[0]
        finally:
            with self._lock:
                self._waiting.pop(rid, None)

    def _give_up(self) -> None:
        """A server that stalls is not used again (its nodes keep running until they stop)."""
        self._broken = True
        try:
            self.proc.kill()
        except OSError:
            pass

    def close(self, timeout: float = 10.0) -> None:
        """No more nodes: the server exits, and so does every node it forked that still runs
        (their lifeline, the server's stdin, ends here)."""
        with self._lock:
            self._closed = True
        try:
            self._sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._sock.close()
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()



if __name__ == "__main__":
    raise SystemExit(main())
