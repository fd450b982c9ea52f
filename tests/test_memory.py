"""kin_common.memory: the allocator setting every node process applies."""

import platform
import sys

import pytest

from kin_common.memory import fix_mmap_threshold


@pytest.mark.skipif(not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc", reason="glibc only")
def test_mmap_threshold_is_pinned_on_glibc():
    assert fix_mmap_threshold() is True
    assert fix_mmap_threshold(256 * 1024) is True and fix_mmap_threshold() is True  # settable again
