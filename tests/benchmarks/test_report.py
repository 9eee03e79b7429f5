"""benchmarks/report.py: the median ratio, the stolen CPU time and which runs count as quiet."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from benchmarks.report import median_ratio, minor_faults, quiet, steal_seconds

REPO = Path(__file__).resolve().parents[2]


def test_steal_seconds_reads_the_machine_counter_and_never_goes_back():
    a = steal_seconds()
    sum(i * i for i in range(200_000))
    b = steal_seconds()
    if sys.platform.startswith("linux"):  # /proc/stat is Linux's
        assert isinstance(a, float) and 0 <= a <= b
    else:
        assert a is None and b is None


def test_minor_faults_counts_the_pages_a_fresh_block_touches():
    """In a fresh process, with glibc's defaults (a test before this one may have made this
    process keep freed memory, sgn.malloc): a 64 MiB block is mapped fresh, and touching its
    pages faults them in."""
    code = ("from benchmarks.report import minor_faults\n"
            "a = minor_faults()\n"
            "block = bytearray(64 << 20)\n"
            "block[::4096] = b'\\x01' * len(block[::4096])\n"
            "b = minor_faults()\n"
            "print('none' if a is None else b - a)\n")
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True,
                         check=True).stdout.strip()
    if out == "none":  # no getrusage here
        assert minor_faults() is None
        return
    assert int(out) >= 1000


def test_median_ratio_is_the_median_of_the_rounds_ratios():
    assert median_ratio([2.0, 9.0, 3.0], [1.0, 3.0, 2.0]) == 2.0


def test_a_run_is_quiet_when_steal_took_at_most_five_percent_of_the_machine():
    cpus = os.cpu_count() or 1
    assert quiet(None, 0.1)  # unknown: nothing to hold against the run
    assert quiet(0.0, 0.1) and quiet(0.05 * 0.1 * cpus, 0.1)
    assert not quiet(0.06 * 0.1 * cpus, 0.1)
    assert quiet(0.06 * 0.1 * cpus, 0.1, max_share=0.1)
