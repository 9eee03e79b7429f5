"""sgn.malloc: the sgn command keeps freed memory on glibc, and SGN_CPU_MALLOC=system opts out."""

from __future__ import annotations

import os
import subprocess
import sys

from tests.helpers import GLIBC_ONLY

CHECK = "from sgn.malloc import keep_freed_memory; print(keep_freed_memory())"


def run(env_value: str | None, script: str = CHECK) -> str:
    """The script's output in a fresh process, SGN_CPU_MALLOC unset or set to env_value."""
    env = dict(os.environ)
    env.pop("SGN_CPU_MALLOC", None)
    if env_value is not None:
        env["SGN_CPU_MALLOC"] = env_value
    return subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                          check=True).stdout.strip()


@GLIBC_ONLY
def test_keep_freed_memory_applies_on_glibc_and_opts_out_with_the_env_variable():
    assert run(None) == "True"
    assert run("system") == "False"


FAULTS = """
import ctypes, resource
from sgn.malloc import keep_freed_memory
print(keep_freed_memory())
libc = ctypes.CDLL("libc.so.6")
libc.malloc.restype, libc.free.argtypes = ctypes.c_void_p, [ctypes.c_void_p]
def faults(nbytes):
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    p = libc.malloc(nbytes)
    ctypes.memset(p, 1, nbytes)
    libc.free(p)
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0
sizes = (4 << 20, 64 << 20, 256 << 20)
[faults(n) for n in sizes]  # touched, then freed
print(*[faults(n) for n in sizes])
"""


def faults_of_a_reused_block(env_value: str | None) -> tuple[str, list[int]]:
    out = run(env_value, FAULTS).split()
    return out[0], [int(v) for v in out[1:]]


@GLIBC_ONLY
def test_a_freed_block_is_reused_without_page_faults():
    # A block of the size just freed comes back from memory already touched: no fresh pages.
    # (The trim threshold once reached glibc as 0, masked from 1 << 40 to a C int: every free
    # then trimmed the heap's top, and each reused block cost all its page faults again.)
    # Plain malloc: torch's 64-byte aligned blocks (posix_memalign) ask glibc 2.36 for a little
    # more than the block freed, so whether one is reused depends on the heap's layout.
    applied, faults = faults_of_a_reused_block(None)
    assert applied == "True"
    assert max(faults) < 64, f"page faults for a reused 4, 64, 256 MiB block: {faults}"
    applied, faults = faults_of_a_reused_block("system")
    assert applied == "False" and faults[-1] > 4096, f"glibc's defaults map a fresh 256 MiB block: {faults}"
