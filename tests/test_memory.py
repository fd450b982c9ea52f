"""kin_common.memory: the allocator settings every node process applies, and page pre-faulting."""

import mmap
import platform
import subprocess
import sys

import numpy as np
import pytest

from kin_common.memory import fix_mmap_threshold, populate


@pytest.mark.skipif(not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc", reason="glibc only")
def test_mmap_threshold_is_pinned_on_glibc():
    assert fix_mmap_threshold() is True
    assert fix_mmap_threshold(256 * 1024) is True and fix_mmap_threshold() is True  # settable again



@pytest.mark.skipif(not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc", reason="glibc only")
def test_node_allocator_settings_are_accepted_on_glibc():
    """mallopt accepts them (it does not say whether a later thread got an arena of its own:
    the effect is measured by bench/bench_models.py's bytes per sample). In a child process,
    so that the arena cap does not carry over into this one."""
    code = ("from kin_common.memory import limit_arenas, node_allocator_settings as s; "
            "raise SystemExit(0 if limit_arenas(1) and s() else 1)")
    assert subprocess.run([sys.executable, "-c", code], timeout=60).returncode == 0


def _rss() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * mmap.PAGESIZE


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux only")
def test_populate_faults_pages_in_and_leaves_contents_alone():
    fresh = np.empty((1 << 21, 4))  # 64 MiB from mmap, no page touched yet
    before = _rss()
    if not populate(fresh, 0, fresh.shape[0]):
        pytest.skip("kernel without MADV_POPULATE_WRITE")
    assert _rss() - before > 48 << 20  # resident now, though nothing was written
    a = np.arange(3 << 16, dtype=float).reshape(-1, 3)
    b = a.copy()
    assert populate(a, 100, 60000) is True
    assert np.array_equal(a, b)  # contents unchanged (it may run beside a writer)


def test_populate_declines_what_it_cannot_do():
    a = np.zeros((1000, 3))
    assert populate(a[:, :2], 0, 1000) is False  # not contiguous
    assert populate(a, 10, 10) is False  # empty range
