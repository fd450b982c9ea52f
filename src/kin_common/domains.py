"""ROS_DOMAIN_ID allocation for runs that must not see each other (two experiments on one
machine, parallel runs of one experiment, parallel test processes).

A claim is an exclusive flock on a per-domain file, so it is released by the kernel even when
the claiming process is killed: a crashed run never leaves a domain taken. Node processes
started for the run inherit the locked descriptor (`fd`, see kin_bringup.process), so the
domain also stays taken while any of them is alive: a node left over from a crashed run can
never talk into a new run.

claim_folder does the same for a results folder: one `kin run` (and its nodes) at a time.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

# DDS port arithmetic allows 0..232 on Linux; stay in the range every RMW accepts.
FIRST, LAST = 1, 101
LOCK_DIR = Path(os.environ.get("KIN_DOMAIN_LOCK_DIR", Path(tempfile.gettempdir()) / "kin-domains"))
FOLDER_LOCK_DIR = LOCK_DIR / "folders"


class DomainClaim:
    def __init__(self, domain_id: int, fd: int):
        self.domain_id, self._fd = domain_id, fd

    @property
    def fd(self) -> int:
        """The locked descriptor; pass it to child processes (Popen pass_fds) to share the claim."""
        return self._fd

    def release(self) -> None:
        # Close, never LOCK_UN: unlocking would also free the lock that children still hold.
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def claim_domain(start: int | None = None) -> DomainClaim:
    """Claim the first free domain at or after `start` (wrapping); raise RuntimeError if none."""
    LOCK_DIR.mkdir(parents=True, exist_ok=True)
    first = FIRST if start is None else max(FIRST, min(LAST, start))
    span = LAST - FIRST + 1
    for k in range(span):
        dom = FIRST + (first - FIRST + k) % span
        fd = os.open(LOCK_DIR / f"{dom}.lock", os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            continue
        return DomainClaim(dom, fd)
    raise RuntimeError(f"no free ROS_DOMAIN_ID in {FIRST}..{LAST} (locks in {LOCK_DIR})")


@contextmanager
def private_domain(start: int | None = None):
    """Claim a domain for a block; yields the DomainClaim (its domain_id and fd)."""
    claim = claim_domain(start)
    try:
        yield claim
    finally:
        claim.release()


class FolderClaim(DomainClaim):
    """An exclusive claim on a results folder, shared with node processes like a domain claim."""

    def __init__(self, folder: Path, fd: int):
        super().__init__(-1, fd)
        self.folder = folder


def claim_folder(folder: str | Path, wait_s: float = 0.0) -> FolderClaim | None:
    """Claim a results folder for one `kin run` and its nodes: an flock on a lock file named
    after the folder's resolved path, kept outside it (a refused run leaves the folder as it
    was). Waits up to `wait_s` (the nodes of a killed run take a moment to end); None if the
    folder is still claimed then."""
    folder = Path(folder).resolve()
    FOLDER_LOCK_DIR.mkdir(parents=True, exist_ok=True)
    name = hashlib.sha256(str(folder).encode()).hexdigest()[:32]
    fd = os.open(FOLDER_LOCK_DIR / f"{name}.lock", os.O_CREAT | os.O_RDWR, 0o666)
    deadline = time.monotonic() + wait_s
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return FolderClaim(folder, fd)
        except BlockingIOError:
            if time.monotonic() >= deadline:
                os.close(fd)
                return None
            time.sleep(0.1)  # waiting for other processes to let go, with a deadline
