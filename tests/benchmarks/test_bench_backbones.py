"""benchmarks/bench_backbones.py runs (a quick in-process run of two backbones, one with a dense BEV
output and one with a sparse one; ours alone where spconv is not installed, as in CI)."""

from __future__ import annotations

import json

from tests.helpers import load_benchmark, run_benchmark


def test_quick_run_times_backbones_and_writes_its_report(tmp_path, capsys):
    bench = load_benchmark("bench_backbones")
    out = tmp_path / "backbones.json"
    rc, kept_threads = run_benchmark(bench, ["--quick", "--only", "second", "voxelnext", "--json", str(out)])
    assert rc == 0 and kept_threads
    report = json.loads(out.read_text())
    assert set(report["backbones"]) == {"second", "voxelnext"} and report["rounds"] == 1
    for r in report["backbones"].values():
        assert r["voxels"] > 500
        for mode in ("forward", "forward_backward"):
            assert r["median_s"][mode]["sgn_t1"] > 0 and r["median_s"][mode]["sgn_t2"] > 0
            steal = r["steal_seconds"][mode]["sgn_t2"]
            assert len(steal) == 1 and (steal[0] is None or steal[0] >= 0)
            quiet = r["ratios"][f"{mode}_sgn_t1_over_t2_quiet"]
            assert r["ratios"][f"{mode}_quiet_rounds"] in (0, 1) and (quiet is None or quiet > 0)
            assert r["ratios"][f"{mode}_sgn_t1_over_t2_best"] > 0
            assert len(r["gemm_t1_over_tn"][mode]) == 1 and r["ratios"][f"{mode}_gemm_t1_over_t2"] > 0
        b = r["breakdown_t1"]
        assert b["conv_gflops_per_s"] > 0 and abs(sum(b["seconds"].values()) - b["total_s"]) < 1e-9
        if bench.real is None:
            assert r["max_rel_output_difference"] is None
        else:
            assert r["max_rel_output_difference"] < 1e-4 and r["ratios"]["forward_spconv_over_sgn_t1"] > 0
    text = capsys.readouterr().out
    assert "| backbone |" in text and "kernel maps" in text and "quiet" in text and "GEMM" in text
