"""DDS settings Kin applies to its own processes (children and the orchestrator's nodes), and
the clean-up of what a killed Fast DDS participant leaves in shared memory."""

from __future__ import annotations

import fcntl
import os
import re
import time
from pathlib import Path

PROFILE = Path(__file__).with_name("data") / "fastdds_profile.xml"


def with_defaults(env: dict[str, str]) -> dict[str, str]:
    """UDP-only builtin transports and Kin's Fast DDS profile (frequent start-up announcements:
    a fresh graph matches in ~0.8 s instead of ~4 s), unless the user chose their own. With
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, which every multi-process run uses, rmw_fastrtps
    sets up shared memory and UDP itself (discovery kept to localhost) and the transport
    variable has no effect: hence clean_stale_shm."""
    env.setdefault("FASTDDS_BUILTIN_TRANSPORTS", "UDPv4")
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(PROFILE))
    return env


def apply_to_this_process() -> None:
    with_defaults(os.environ)  # type: ignore[arg-type]


# A Fast DDS 2.x shared-memory segment: /dev/shm/fastrtps_<16 hex digits>, with <name>_el beside
# it, which its owner holds an exclusive flock on from before it creates the segment until after
# it removes it (RobustExclusiveLock; Fast DDS's own liveness check and eProsima's `fastdds shm
# clean` use the same rule). A process that has the segment mapped keeps its mapping when the file
# is unlinked. Ports (fastrtps_port<N>, 52 KB each, and their semaphores) are shared by every
# process that talks through them and are left alone: Fast DDS reclaims a port only when it
# reopens it, so ports of killed processes still accumulate.
_SEGMENT = re.compile(r"fastrtps_[0-9a-f]{16}")


def clean_stale_shm(directory: str | Path = "/dev/shm", min_age_s: float = 60.0,
                    names: set[str] | None = None) -> int:
    """Remove the shared-memory segments of Fast DDS participants that died without cleaning
    up (a SIGKILLed node), and return how many. A segment is stale when nobody holds the lock
    on its _el file: its owner is gone, whoever it was (another user's live processes keep
    theirs). Segments younger than min_age_s are left alone, a margin on top of the lock (Fast
    DDS locks before it creates a segment). names: only these segments."""
    directory = Path(directory)
    removed = 0
    try:
        entries = os.listdir(directory)
    except OSError:  # no /dev/shm (not Linux)
        return 0
    now = time.time()
    for name in entries:
        if not _SEGMENT.fullmatch(name) or (names is not None and name not in names):
            continue
        seg, lock = directory / name, directory / f"{name}_el"
        try:
            if now - max(seg.stat().st_mtime, lock.stat().st_mtime) < min_age_s:
                continue
            fd = os.open(lock, os.O_RDWR)
        except OSError:  # gone meanwhile, no lock file, or not ours to open
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:  # held: its owner lives
            os.close(fd)
            continue
        try:  # unlinked while we hold the lock, so no one can take it over in between
            seg.unlink()
            removed += 1  # counted only if it was still there (another cleaner may have been first)
            lock.unlink(missing_ok=True)
        except OSError:
            pass
        finally:
            os.close(fd)
    return removed
