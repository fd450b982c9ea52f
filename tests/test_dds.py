"""What a killed Fast DDS participant leaves in shared memory, and kin_common.dds.clean_stale_shm,
which removes it (LOCALHOST discovery gives every node process a shared-memory transport,
whatever FASTDDS_BUILTIN_TRANSPORTS says)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from kin_common.dds import _SEGMENT, clean_stale_shm

ARM = "configs/arms/two_link.yaml"
HOLD = ("import fcntl, os, sys\n"
        "fd = os.open(sys.argv[1], os.O_RDWR)\n"
        "fcntl.flock(fd, fcntl.LOCK_EX)\n"
        "print('held', flush=True)\n"
        "sys.stdin.read()\n")


def _segment(directory: Path, name: str, age_s: float) -> None:
    for path in (directory / name, directory / f"{name}_el"):
        path.write_bytes(b"")
        t = time.time() - age_s
        os.utime(path, (t, t))


def test_only_segments_whose_lock_nobody_holds_are_removed(tmp_path):
    live, dead, young = "fastrtps_00000000000000aa", "fastrtps_00000000000000bb", "fastrtps_00000000000000cc"
    for name in (live, dead):
        _segment(tmp_path, name, 120)
    _segment(tmp_path, young, 1)
    _segment(tmp_path, "fastrtps_port7000", 120)  # ports are Fast DDS's own to clean
    (tmp_path / "unrelated").write_bytes(b"")
    with subprocess.Popen([sys.executable, "-c", HOLD, str(tmp_path / f"{live}_el")],
                          stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True) as holder:
        try:
            assert holder.stdout.readline().strip() == "held"  # the live owner has its lock
            assert clean_stale_shm(tmp_path) == 1
            left = set(os.listdir(tmp_path))
            assert dead not in left and f"{dead}_el" not in left
            assert {live, f"{live}_el", young, f"{young}_el", "fastrtps_port7000", "unrelated"} <= left
            assert clean_stale_shm(tmp_path, names={young}, min_age_s=0) == 1  # only the named one
            assert young not in os.listdir(tmp_path)
        finally:
            holder.stdin.close()
            holder.wait(timeout=10)
    assert clean_stale_shm(tmp_path) == 1  # its owner gone, the live one is stale too
    assert clean_stale_shm(tmp_path / "nowhere") == 0


@pytest.mark.ros
@pytest.mark.multiprocess
@pytest.mark.skipif(not Path("/dev/shm").is_dir(), reason="no /dev/shm")
@pytest.mark.skipif(os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") != "rmw_fastrtps_cpp",
                    reason="Fast DDS's shared-memory segments only")
def test_a_sigkilled_node_leaves_a_segment_that_is_removed_and_a_live_one_keeps_its_own(graph_env, tmp_path):
    """Fast DDS itself: a node with LOCALHOST discovery makes a shared-memory segment and holds
    its lock while it lives; after a SIGKILL the segment stays and clean_stale_shm removes it."""
    from kin_bringup.process import start_node

    sim = start_node("sim", env=graph_env, log_dir=tmp_path, namespace="/arm", params={"arm": ARM})
    try:
        # its own segments: the owner keeps each one's lock file open (processes that only map
        # a segment do not), so other nodes on the machine cannot be mistaken for it
        deadline = time.monotonic() + 30
        mine: set[str] = set()
        while not mine and time.monotonic() < deadline:
            mine = _owned_segments(sim.pid)
            time.sleep(0.1)
        assert mine, f"no shared-memory segment appeared: {sim.tail()}"
        assert clean_stale_shm(names=mine, min_age_s=0) == 0  # alive: its lock is held
        for name in mine:  # young again, so another test session's clean-up (min_age_s 5) spares them
            os.utime(f"/dev/shm/{name}")
    finally:
        sim.kill()  # SIGKILL, and reaped
    assert set(os.listdir("/dev/shm")) >= mine  # nobody removed them
    assert clean_stale_shm(names=mine, min_age_s=0) == len(mine)
    assert not set(os.listdir("/dev/shm")) & mine


def _owned_segments(pid: int) -> set[str]:
    out = set()
    try:
        fds = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return out
    for fd in fds:
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        segment = os.path.basename(target).removesuffix("_el")
        if target.startswith("/dev/shm/") and target.endswith("_el") and _SEGMENT.fullmatch(segment):
            out.add(segment)
    return out
