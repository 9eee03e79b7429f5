"""benchmarks/report.py: the median ratio, the stolen CPU time and which runs count as quiet."""

from __future__ import annotations

import os
import sys

from benchmarks.report import median_ratio, minor_faults, quiet, steal_seconds


def test_steal_seconds_reads_the_machine_counter_and_never_goes_back():
    a = steal_seconds()
    sum(i * i for i in range(200_000))
    b = steal_seconds()
    if sys.platform.startswith("linux"):  # /proc/stat is Linux's
        assert isinstance(a, float) and 0 <= a <= b
    else:
        assert a is None and b is None


def test_minor_faults_counts_the_pages_a_fresh_block_touches():
    a = minor_faults()
    if a is None:  # no getrusage here
        return
    block = bytearray(64 << 20)  # 64 MiB: glibc maps it fresh, zero pages touched by the fill below
    block[::4096] = b"\x01" * len(block[::4096])
    assert minor_faults() - a >= 1000


def test_median_ratio_is_the_median_of_the_rounds_ratios():
    assert median_ratio([2.0, 9.0, 3.0], [1.0, 3.0, 2.0]) == 2.0


def test_a_run_is_quiet_when_steal_took_at_most_five_percent_of_the_machine():
    cpus = os.cpu_count() or 1
    assert quiet(None, 0.1)  # unknown: nothing to hold against the run
    assert quiet(0.0, 0.1) and quiet(0.05 * 0.1 * cpus, 0.1)
    assert not quiet(0.06 * 0.1 * cpus, 0.1)
    assert quiet(0.06 * 0.1 * cpus, 0.1, max_share=0.1)
