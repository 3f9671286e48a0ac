"""The process's heap: large arrays taken straight from the OS and given back when freed.

glibc serves an allocation above its mmap threshold with its own mapping, unmapped on free,
but raises that threshold (up to 32 MB) to the size of each mapped block freed. After the first
refit the map's m × m matrices and grid chunks then come from the heap, whose freed space is
kept: the resident memory of a continued flight rose ~190 MB over what the map held (4 ha,
m = 1,849), and a cap on memory could not be kept. Fixing the threshold (``mallopt``) keeps it
at 128 KiB, so resident memory follows what is alive.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

M_MMAP_THRESHOLD = -3  # glibc's mallopt parameter number
MMAP_THRESHOLD_BYTES = 128 * 1024  # glibc's default, held fixed


def return_freed_memory() -> bool:
    """Fix glibc's mmap threshold at ``MMAP_THRESHOLD_BYTES`` (see the module docstring);
    whether it was set (False off Linux or without glibc)."""
    if not sys.platform.startswith("linux"):
        return False
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        return bool(libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES))
    except (OSError, AttributeError):
        return False
