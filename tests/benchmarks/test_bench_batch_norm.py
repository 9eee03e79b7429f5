"""benchmarks/bench_batch_norm.py runs (a quick in-process run) and leaves the fused path on and
the thread count as it found them."""

from __future__ import annotations

import json

from sgn.sparse import batch_norm
from tests.helpers import load_benchmark, run_benchmark


def test_quick_run_times_the_layer_and_a_backbone_and_writes_its_report(tmp_path, capsys):
    bench = load_benchmark("bench_batch_norm")
    out = tmp_path / "batch_norm.json"
    rc, kept_threads = run_benchmark(bench, ["--quick", "--json", str(out)])
    assert rc == 0 and kept_threads and batch_norm.enabled()
    report = json.loads(out.read_text())
    assert [(r["channels"], r["rows"]) for r in report["layers"]] == bench.QUICK_LAYERS
    for r in report["layers"]:
        assert all(v > 0 for v in r["median_ms"].values()) and r["torch_over_fused"]["t1"] > 0
    net = report["networks"]["second"]
    assert net["voxels"] > 500 and all(v > 0 for v in net["median_s"].values())
    assert "second" in capsys.readouterr().out
