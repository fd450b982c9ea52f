"""Node processes die with the process that started them, however it ends (SIGKILL included).

    python -m kin_common.lifeline MODULE [ARGS...]

runs MODULE as `python -m MODULE ARGS...` would, with two ties to the parent:
  - PR_SET_PDEATHSIG: the kernel sends SIGTERM (the node's clean stop) when the parent thread
    that started us ends. It only reaches a direct child, so it is lost behind a prefix that
    forks (sudo) or runs elsewhere (ssh).
  - the lifeline, our stdin: the parent holds the only write end of a pipe and never writes to
    it. When the parent is gone, for whatever reason, the read end sees end-of-file, here or
    through ssh (which forwards stdin and closes it when the local side dies). We then stop
    like a stop from the orchestrator would (SIGTERM), and SIGKILL ourselves if that has not
    ended the process within GRACE_S.
Started with a stdin that is not such a pipe (a terminal, /dev/null), the node would stop at
once: only the process launcher (kin_bringup.process) should run nodes through this module.
"""

from __future__ import annotations

import ctypes
import os
import runpy
import signal
import sys
import threading
import time

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
GRACE_S = 5.0
PARENT_ENV = "KIN_LIFELINE_PARENT"  # the pid that started us, when it is our direct parent


def set_parent_death_signal(sig: int = signal.SIGTERM) -> bool:
    """Ask the kernel for `sig` when our parent (thread) ends; False where that is unavailable."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch(fd: int, grace: float) -> None:
    while True:
        try:
            if not os.read(fd, 4096):
                break  # end-of-file: the parent is gone
        except InterruptedError:
            continue
        except OSError:
            break
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(grace)  # the clean stop had its chance
    os.kill(os.getpid(), signal.SIGKILL)


def watch_lifeline(fd: int = 0, grace: float = GRACE_S) -> threading.Thread:
    """Stop this process (SIGTERM, then SIGKILL after `grace` s) when `fd` reaches end-of-file."""
    t = threading.Thread(target=_watch, args=(fd, grace), name="kin-lifeline", daemon=True)
    t.start()
    return t


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv:
        print("usage: python -m kin_common.lifeline MODULE [ARGS...]", file=sys.stderr)
        return 2
    set_parent_death_signal(signal.SIGTERM)
    # A parent that died before prctl was in place sent no signal; it did close the pipe, so
    # the watcher sees end-of-file at once. Without a prefix we also know our parent's pid.
    parent = os.environ.pop(PARENT_ENV, None)
    if parent is not None and os.getppid() != int(parent):
        return 1
    watch_lifeline(0)
    module, *args = argv
    sys.argv = [module, *args]
    runpy.run_module(module, run_name="__main__", alter_sys=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
