"""kin_common.memory: the allocator settings every node process applies, and page pre-faulting."""

import mmap
import os
import platform
import subprocess
import sys

import numpy as np
import pytest

from kin_common.memory import _MADV_POPULATE_WRITE, fix_mmap_threshold, populate, resident_in


@pytest.mark.skipif(not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc", reason="glibc only")
def test_mmap_threshold_is_pinned_on_glibc():
    assert fix_mmap_threshold() is True
    assert fix_mmap_threshold(256 * 1024) is True and fix_mmap_threshold() is True  # settable again


# Run in a child process (the settings are process-wide and stay): with or without the node
# settings, it prints what the allocator did. malloc/free through ctypes, so that Python's own
# allocator is not in between.
_ALLOCATOR_PROBE = r"""
import ctypes, sys, threading
from kin_common.memory import node_allocator_settings, resident_bytes
libc = ctypes.CDLL(None)
libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
libc.free.argtypes = [ctypes.c_void_p]
if sys.argv[1] == "node" and not node_allocator_settings():
    raise SystemExit("node_allocator_settings() returned False")

rss = resident_bytes

if sys.argv[2] == "retained":  # MiB still resident after a large block is freed, the 2nd time
    def cycle(size=8 << 20):
        p = libc.malloc(size)
        ctypes.memset(p, 1, size)
        libc.free(p)
    cycle()  # glibc's dynamic threshold rises to this block's size when it is freed
    base = rss()
    cycle()
    print((rss() - base) >> 20)
else:  # arenas in use while 6 threads each hold a block at the same time
    barrier = threading.Barrier(6)
    def hold():
        p = libc.malloc(1000)
        barrier.wait()
        libc.free(p)
    threads = [threading.Thread(target=hold) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    buf, size = ctypes.c_char_p(), ctypes.c_size_t()
    libc.open_memstream.restype = ctypes.c_void_p
    libc.malloc_info.argtypes = [ctypes.c_int, ctypes.c_void_p]
    libc.fclose.argtypes = [ctypes.c_void_p]
    fp = libc.open_memstream(ctypes.byref(buf), ctypes.byref(size))
    libc.malloc_info(0, fp)
    libc.fclose(fp)
    print(buf.value.decode().count("<heap nr="))
"""


def _probe(settings: str, what: str) -> int:
    # glibc's defaults for the control: no malloc settings from the environment
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_") and k != "GLIBC_TUNABLES"}
    out = subprocess.run([sys.executable, "-c", _ALLOCATOR_PROBE, settings, what], capture_output=True,
                         text=True, timeout=60, env=env)
    assert out.returncode == 0, out.stderr
    return int(out.stdout)


@pytest.mark.skipif(not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc", reason="glibc only")
def test_node_settings_return_freed_large_blocks_to_the_os():
    assert _probe("default", "retained") >= 4  # glibc's default: the second 8 MiB stays in the heap
    assert _probe("node", "retained") <= 1  # pinned threshold: mmap'd and unmapped on free


@pytest.mark.skipif(not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc", reason="glibc only")
def test_node_settings_cap_malloc_arenas_at_two():
    assert _probe("default", "arenas") >= 4  # glibc's default: an arena per thread (up to 8 per core)
    assert _probe("node", "arenas") <= 2


def _fresh_pages(nbytes: int) -> np.ndarray:
    """The bytes of a new private anonymous mapping, no page touched yet. Not np.empty: in a
    long-lived test process malloc served even 64 MiB from memory it already held (CI: 63 of
    64 MiB resident before populate, and not zeros)."""
    return np.frombuffer(mmap.mmap(-1, nbytes, flags=mmap.MAP_PRIVATE), dtype=np.uint8)


def _populate_shows_here() -> str | None:
    """Why this platform cannot show what populate does, or None: on a fresh mapping,
    madvise(MADV_POPULATE_WRITE) itself must leave every page resident by mincore, and none
    before (a sandboxed kernel may accept the advice and do nothing, or report every page
    resident)."""
    ref = _fresh_pages(8 << 20)
    before = resident_in(ref)
    if before is None:
        return "no mincore"
    if before != 0:
        return f"mincore reports {before >> 20} MiB of a fresh mapping resident"
    try:
        ref.base.obj.madvise(_MADV_POPULATE_WRITE)  # on the mmap itself, not through populate
    except OSError as e:
        return f"MADV_POPULATE_WRITE: {e.strerror}"
    missing = ref.nbytes - resident_in(ref)
    return f"MADV_POPULATE_WRITE left {missing >> 20} of 8 MiB not resident" if missing > ref.nbytes // 2 else None


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux only")
def test_populate_faults_pages_in_and_leaves_contents_alone():
    why = _populate_shows_here()
    if why is not None:
        pytest.skip(why)
    fresh = _fresh_pages(64 << 20).view(float).reshape(-1, 4)
    assert resident_in(fresh) == 0
    assert populate(fresh, 0, fresh.shape[0]) is True
    # resident now, though nothing was written (a few pages may be reclaimed at once on a
    # loaded machine; a populate that did nothing leaves none)
    assert resident_in(fresh) >= 0.9 * fresh.nbytes
    flat = fresh.reshape(-1)[None]  # C-contiguous, its axis of length 1 with stride 0
    assert flat.flags.c_contiguous and flat.strides[0] == 0 and resident_in(flat) == resident_in(fresh)
    a = np.arange(3 << 16, dtype=float).reshape(-1, 3)
    b = a.copy()
    assert populate(a, 100, 60000) is True
    assert np.array_equal(a, b)  # contents unchanged (it may run beside a writer)


def test_populate_declines_what_it_cannot_do():
    a = np.zeros((1000, 3))
    assert populate(a[:, :2], 0, 1000) is False  # not contiguous
    assert populate(a, 10, 10) is False  # empty range
