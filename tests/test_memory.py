"""kin_common.memory: the allocator settings every node process applies, and page pre-faulting."""

import mmap
import platform
import sys

import numpy as np
import pytest

from kin_common.memory import fix_mmap_threshold, limit_arenas, node_allocator_settings, populate


@pytest.mark.skipif(not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc", reason="glibc only")
def test_mmap_threshold_is_pinned_on_glibc():
    assert fix_mmap_threshold() is True
    assert fix_mmap_threshold(256 * 1024) is True and fix_mmap_threshold() is True  # settable again
    assert limit_arenas() is True and node_allocator_settings() is True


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
