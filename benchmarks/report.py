"""What the benchmark scripts share: the median ratio of alternating runs, the machine's stolen
CPU time, the process's page faults, writing their JSON report."""

from __future__ import annotations

import json
import os
import statistics
from pathlib import Path


def median_ratio(num: list[float], den: list[float]) -> float:
    """The median of the rounds' ratios ``num[i] / den[i]`` (runs alternated round by round, so a
    slow moment hits both sides of a ratio)."""
    return statistics.median(a / b for a, b in zip(num, den))


def steal_seconds() -> float | None:
    """CPU time the hypervisor has taken from this virtual machine's CPUs since boot, all CPUs
    together (``/proc/stat``'s steal column, in clock ticks of usually 10 ms), or None where the
    system does not say (not Linux). A stolen CPU runs nothing of ours: a timed run that saw steal
    measured the host's contention as much as the code."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def minor_faults() -> int | None:
    """Minor page faults of this process so far (``getrusage``; None where there is none): each is
    a page the kernel zero-fills on first touch, memory glibc mapped fresh for a large block."""
    try:
        import resource
    except ImportError:  # not POSIX
        return None
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt


def quiet(steal: float | None, wall: float, max_share: float = 0.05) -> bool:
    """Whether a run of ``wall`` seconds that saw ``steal`` seconds stolen (over all of the
    machine's CPUs; None: unknown) lost at most ``max_share`` of the machine's CPU time to steal."""
    return steal is None or steal <= max_share * wall * (os.cpu_count() or 1)


def write_report(report: dict, json_arg: str | None, default: Path, quick: bool, indent: int = 1) -> None:
    """``report`` as JSON at ``json_arg`` (or ``default``), printing where; a ``--quick`` run writes
    only to a path it was given (a smoke run never overwrites the recorded results)."""
    if quick and not json_arg:
        return
    out = Path(json_arg or default)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=indent))
    print(f"wrote {out}")
