"""Allocator settings for long-running node processes, and page pre-faulting for growing
arrays (pure Python, no rclpy).

glibc malloc serves blocks of at least M_MMAP_THRESHOLD (128 KiB) with mmap, and by default
raises that threshold to the size of every such block freed (up to 32 MiB). A learner frees
large blocks all the time (the database arrays when they double, index trees on every merge,
snapshot clouds), so after the first ones its large buffers come from the heap instead, where
the freed ones stay resident as fragments among small long-lived allocations (DDS, rclpy,
Python objects): measured on the soak, the heap's free-but-resident bytes grew ~100 B/sample
while the bytes in use stayed flat. Fixing the threshold (which also turns the dynamic
adjustment off) returns every large buffer to the OS when it is freed.

glibc also gives threads that allocate at the same time arenas of their own (up to 8 per core),
and each keeps its freed small blocks resident. A learner has the executor, DDS and an index
builder thread. The bench's database at 1e5 samples, three fresh processes each: 177-197 bytes
per sample with neither setting, 130-155 with two arenas only, 152-170 with both.
`node_allocator_settings()` applies both; every node process (kin_common.runner) and the
benchmarks call it first.
"""

from __future__ import annotations

import ctypes
import math
import mmap
import sys

M_MMAP_THRESHOLD = -3  # glibc malloc.h
M_ARENA_MAX = -8
MMAP_THRESHOLD = 128 * 1024  # glibc's default, kept fixed
ARENA_MAX = 2  # the GIL serialises most allocating threads anyway; builder C++ code is the rest


def _libc_function(name: str, argtypes: tuple, restype):
    """A C library function from the process's own symbols (libc is among them), or None
    off Linux or where the libc lacks it (e.g. musl has no mallopt). ctypes releases the GIL
    while it runs."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        f = getattr(ctypes.CDLL(None, use_errno=True), name)
    except (OSError, AttributeError):
        return None
    f.argtypes, f.restype = argtypes, restype
    return f


def _mallopt(param: int, value: int) -> bool:
    mallopt = _libc_function("mallopt", (ctypes.c_int, ctypes.c_int), ctypes.c_int)
    return mallopt is not None and mallopt(param, value) == 1


def fix_mmap_threshold(threshold: int = MMAP_THRESHOLD) -> bool:
    """Pin glibc's mmap threshold (no-op elsewhere). True if it was set."""
    return _mallopt(M_MMAP_THRESHOLD, threshold)


def limit_arenas(count: int = ARENA_MAX) -> bool:
    """Cap glibc's malloc arenas (no-op elsewhere); arenas already made are kept. True if set."""
    return _mallopt(M_ARENA_MAX, count)


def node_allocator_settings() -> bool:
    """The allocator settings of a long-running node process (module docstring). True if both
    were set."""
    threshold = fix_mmap_threshold()
    arenas = limit_arenas()
    return threshold and arenas


# madvise(MADV_POPULATE_WRITE) (Linux >= 5.14) maps pages writable without changing their
# contents, so it may run on rows another thread is writing. It moves the page faults of a
# growing array off the writer's thread: on the VMs this project runs on, first touches of
# fresh memory stalled a writer ~5 ms each a few times per 1e5 rows.
_MADV_POPULATE_WRITE = 23
_PAGE = mmap.PAGESIZE
_madvise = None  # looked up on first use: False once found missing


def _libc_madvise():
    global _madvise
    if _madvise is None:
        _madvise = _libc_function("madvise", (ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int), ctypes.c_int) or False
    return _madvise


def _whole_pages(arr, start: int, stop: int) -> tuple[int, int]:
    """Addresses [lo, hi) of the whole pages under rows [start, stop) of a C-contiguous array
    (hi <= lo: none)."""
    # a row's bytes from the shape, not strides[0]: numpy lets an axis of length 1 have any
    # stride (np.ones(4)[None] is C-contiguous with strides (0, 8))
    row = math.prod(arr.shape[1:]) * arr.itemsize if arr.ndim else arr.itemsize
    base = arr.ctypes.data
    return -(-(base + start * row) // _PAGE) * _PAGE, (base + stop * row) // _PAGE * _PAGE


def populate(arr, start: int, stop: int) -> bool:
    """Fault in the whole pages under rows [start, stop) of a C-contiguous array, contents
    unchanged; the partial pages at either end are left to fault as usual. False where the
    platform or kernel cannot (nothing happens then)."""
    f = _libc_madvise()
    if not f or not arr.flags.c_contiguous or stop <= start:
        return False
    lo, hi = _whole_pages(arr, start, stop)
    if hi <= lo:
        return True
    return f(lo, hi - lo, _MADV_POPULATE_WRITE) == 0


def resident_in(arr) -> int | None:
    """Bytes of the whole pages under a C-contiguous array that are in memory, by mincore(2),
    which reads the page tables; None where the platform has no mincore (a diagnostic for tests
    and benchmarks)."""
    mincore = _libc_function("mincore", (ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p), ctypes.c_int)
    if mincore is None or not arr.flags.c_contiguous:
        return None
    lo, hi = _whole_pages(arr, 0, arr.shape[0] if arr.ndim else 1)
    if hi <= lo:
        return 0
    vec = (ctypes.c_ubyte * ((hi - lo) // _PAGE))()
    if mincore(lo, hi - lo, vec) != 0:
        return None
    return sum(v & 1 for v in vec) * _PAGE


def resident_bytes(pid: int | str = "self") -> int:
    """A process's resident set size in bytes (VmRSS of /proc/<pid>/status)."""
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) << 10
    raise RuntimeError(f"no VmRSS in /proc/{pid}/status")
