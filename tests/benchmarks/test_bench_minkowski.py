"""benchmarks/bench_minkowski.py runs (a quick in-process run; ours alone where MinkowskiEngine is
not installed, as in CI)."""

from __future__ import annotations

import json

from tests.helpers import load_benchmark, run_benchmark


def test_quick_run_times_minkunet34c_and_writes_its_report(tmp_path, capsys):
    bench = load_benchmark("bench_minkowski")
    out = tmp_path / "minkowski.json"
    assert run_benchmark(bench, ["--quick", "--json", str(out)])[0] == 0
    report = json.loads(out.read_text())
    assert report["parameters"] == 37856052 and report["voxels"] > 500 and report["rounds"] == 1
    assert report["median_seconds"]["sgn.compat.MinkowskiEngine"] > 0
    if bench.real is None:
        assert report["me_over_ours_median"] is None and report["minkowskiengine_error"]
    else:
        assert report["me_over_ours_median"] > 0 and report["max_rel_output_difference"] < 1e-3
    assert "MinkUNet34C" in capsys.readouterr().out
