"""benchmarks/bench_model.py runs (one in-process case of sgn_tiny, and the table formatter)."""

from __future__ import annotations

from tests.helpers import load_benchmark


def test_bench_case_reports_every_stage_and_calibrated_seeds():
    bench = load_benchmark("bench_model")
    r = bench.run_case("sgn_tiny", False, repeats=1, warmup=0, seed_ratio=0.1, device="cpu", threads=None)
    assert set(r["stages_s"]) == set(bench.STAGES)
    assert r["latency_s"] > 0 and r["peak_mem_bytes"] >= 0
    assert abs(r["seeds"] - 0.1 * 64 * 64 * 8) <= 0.01 * 64 * 64 * 8  # ties in the logits
    table = bench.fmt_table([r])
    assert "sgn_tiny" in table and "encoder s" in table
