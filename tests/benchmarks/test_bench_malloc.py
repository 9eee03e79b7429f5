"""benchmarks/bench_malloc.py runs (a quick run in a fresh process: it changes glibc's malloc
settings, which no test process should inherit) and shows what the trimmed heap costs."""

from __future__ import annotations

import json
import subprocess
import sys

from tests.helpers import GLIBC_ONLY, REPO


@GLIBC_ONLY
def test_quick_run_alternates_the_settings_and_counts_the_page_faults(tmp_path):
    out = tmp_path / "malloc.json"
    proc = subprocess.run([sys.executable, str(REPO / "benchmarks" / "bench_malloc.py"), "--quick", "--threads", "1",
                           "--json", str(out)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(out.read_text())
    assert report["config"] == "sgn_tiny" and report["threads"] == [1]
    trimmed, kept = report["runs"]["trim_0"]["1"], report["runs"]["kept"]["1"]
    assert trimmed["median_s"] > 0 and kept["median_s"] > 0
    # a heap trimmed on every free hands each large temporary fresh pages again
    assert trimmed["median_faults"] > 1000 > kept["median_faults"], (trimmed, kept)
    assert "trimmed / kept" in proc.stdout
