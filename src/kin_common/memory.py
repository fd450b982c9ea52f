"""Allocator settings for long-running node processes (pure Python, no rclpy).

glibc malloc serves blocks of at least M_MMAP_THRESHOLD (128 KiB) with mmap, and by default
raises that threshold to the size of every such block freed (up to 32 MiB). A learner frees
large blocks all the time (the database arrays when they double, index trees on every merge,
snapshot clouds), so after the first ones its large buffers come from the heap instead, where
the freed ones stay resident as fragments among small long-lived allocations (DDS, rclpy,
Python objects): measured on the soak, the heap's free-but-resident bytes grew ~100 B/sample
while the bytes in use stayed flat. Fixing the threshold (which also turns the dynamic
adjustment off) returns every large buffer to the OS when it is freed.
"""

from __future__ import annotations

import ctypes
import sys

M_MMAP_THRESHOLD = -3  # glibc malloc.h
MMAP_THRESHOLD = 128 * 1024  # glibc's default, kept fixed


def fix_mmap_threshold(threshold: int = MMAP_THRESHOLD) -> bool:
    """Pin glibc's mmap threshold (no-op elsewhere). True if it was set."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt  # the process's own symbols: libc is among them
    except (OSError, AttributeError):  # not glibc (e.g. musl has no mallopt)
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return mallopt(M_MMAP_THRESHOLD, threshold) == 1
