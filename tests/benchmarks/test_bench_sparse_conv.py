"""benchmarks/bench_sparse_conv.py runs (a quick in-process run, with the W1 alternation)."""

from __future__ import annotations

import json

from tests.helpers import load_benchmark, run_benchmark


def test_quick_run_writes_every_case_and_the_w1_alternation(tmp_path, capsys):
    bench = load_benchmark("bench_sparse_conv")
    out = tmp_path / "sparse.json"
    assert run_benchmark(bench, ["--quick", "--threads", "1", "--alternate", "2", "--json", str(out)])[0] == 0
    report = json.loads(out.read_text())
    assert [r["case"][:3] for r in report["conv"]] == ["(a)", "(b)", "(d)", "(c)"]
    assert all(r["ours"]["fwd_bwd_ms"] > 0 for r in report["conv"])
    assert [r["op"][:3] for r in report["layers"]] == ["(e)", "(f)", "(g)", "(h)"]
    assert all(r["ours"]["fwd_bwd_ms"] > 0 and r["sites"] > 0 for r in report["layers"])
    assert report["layers"][-1]["compat_over_native"] > 0
    alt = report["w1_alternating"]
    assert alt["case"].startswith("(a)") and alt["case"].endswith("15%")
    if bench.spconv is None:
        assert alt["skipped"] == "spconv is not installed"
    else:
        assert len(alt["ratios"]) == 2 and alt["median_ratio"] > 0
    assert "W1" in capsys.readouterr().out
