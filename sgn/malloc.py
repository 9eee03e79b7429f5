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

_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
_INT_MAX = 2**31 - 1  # mallopt's value is a C int: the largest trim threshold it takes (2 GiB)
_done = False


def keep_freed_memory() -> bool:
    """Large allocations from the heap, freed memory kept; True when applied (glibc only, once)."""
    global _done
    if _done:
        return True
    if not sys.platform.startswith("linux") or os.environ.get("SGN_CPU_MALLOC", "").lower() == "system":
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        # argtypes: ctypes would otherwise mask a Python int to the C int silently (1 << 40 became
        # a trim threshold of 0, which trims the heap's top on every free)
        libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
        libc.mallopt.restype = ctypes.c_int
        ok = libc.mallopt(_M_MMAP_MAX, 0) == 1 and libc.mallopt(_M_TRIM_THRESHOLD, _INT_MAX) == 1
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    _done = ok
    return ok
