"""Keep freed memory in the process on Linux (glibc), for the CPU's memory-bound stages.

glibc serves every allocation above 32 MiB with a fresh ``mmap`` and returns it on free, so
each large temporary (the model's 100-300 MB volumes) is zero-filled page by page by the
kernel on first touch: on the development machine an elementwise op on a new 268 MB tensor
took 0.44 s, the same op into memory already touched 0.07 s. Serving large blocks from the
heap and not trimming it (``mallopt(M_MMAP_MAX, 0)``; ``M_TRIM_THRESHOLD`` at the largest a C
int holds, so glibc returns the heap's free top only when it exceeds 2 GiB) reuses freed memory
the way a caching allocator does; the process keeps its peak resident size.

The ``sgn`` command turns this on at start; ``SGN_CPU_MALLOC=system`` leaves glibc's defaults.
A library user calls :func:`keep_freed_memory` in their own process if they want it.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

M_TRIM_THRESHOLD = -1  # glibc's malloc.h
M_MMAP_MAX = -4
_INT_MAX = 2**31 - 1  # mallopt's value is a C int
KEPT_TRIM_THRESHOLD = _INT_MAX  # what keep_freed_memory sets: the largest a C int holds (2 GiB)
_done = False


def mallopt(param: int, value: int) -> bool:
    """glibc's ``mallopt(param, value)``; True when glibc took it (False: not glibc). ``value`` is
    a C int: ctypes would otherwise mask a larger Python int silently (``1 << 40`` once reached
    glibc as a trim threshold of 0, which trims the heap's top on every free)."""
    if not -2**31 <= value <= _INT_MAX:
        raise ValueError(f"mallopt's value is a C int, got {value}")
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
        libc.mallopt.restype = ctypes.c_int
        return libc.mallopt(param, value) == 1
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False


def keep_freed_memory() -> bool:
    """Large allocations from the heap, freed memory kept; True when applied (glibc only, once)."""
    global _done
    if _done:
        return True
    if not sys.platform.startswith("linux") or os.environ.get("SGN_CPU_MALLOC", "").lower() == "system":
        return False
    _done = mallopt(M_MMAP_MAX, 0) and mallopt(M_TRIM_THRESHOLD, KEPT_TRIM_THRESHOLD)
    return _done
