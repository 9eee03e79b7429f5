"""benchmarks/bench_machine.py runs (a quick in-process run) and leaves the thread count as it found it."""

from __future__ import annotations

import json

from tests.helpers import load_benchmark, run_benchmark


def test_quick_run_times_every_case_at_both_thread_counts(tmp_path, capsys):
    bench = load_benchmark("bench_machine")
    out = tmp_path / "machine.json"
    rc, kept_threads = run_benchmark(bench, ["--quick", "--json", str(out)])
    assert rc == 0 and kept_threads
    report = json.loads(out.read_text())
    assert report["threads"] == [1, 2] and report["rounds"] == 2 and len(report["cases"]) == 5
    for r in report["cases"].values():
        assert len(r["seconds"]["1"]) == 2 and len(r["seconds"]["2"]) == 2
        assert r["rate_t1"] > 0 and r["rate_t2"] > 0
        s = r["t1_over_t2"]
        assert 0 < s["least"] <= s["median"] <= s["largest"]
    assert "speed-up" in capsys.readouterr().out
