"""The GPU check's scripts run here on the CPU where they can: the training-step benchmark on
sgn_tiny, the target summary on recorded JSON, the shell script's syntax. (Their CUDA paths
run in benchmarks/device_check.sh on a GPU machine.)"""

from __future__ import annotations

import json
import os
import subprocess
import sys

from tests.helpers import REPO, load_benchmark


def test_training_step_benchmark_runs_on_sgn_tiny_with_a_batch_of_two():
    bench = load_benchmark("bench_train")
    r = bench.measure("sgn_tiny", 2, repeats=1, warmup=0, seed_ratio=0.1, device="cpu", amp=None)
    assert r["batch"] == 2 and r["step_s"] > 0 and r["peak_mem_bytes"] is None and r["seeds"] > 0
    assert "sgn_tiny" in bench.fmt_table([r])


def test_device_summary_reads_the_check_results(tmp_path):
    summary = load_benchmark("device_summary")
    case = lambda name, ours, ref: {"case": name, "ours": {"fwd_ms": ours, "fwd_bwd_ms": 2 * ours},  # noqa: E731
                                    "spconv": {"fwd_ms": ref, "fwd_bwd_ms": 2 * ref}}
    (tmp_path / "sparse_conv_cuda.json").write_text(json.dumps({"conv": [
        case("(a) (128, 128, 16) 128->128 k3 15%", 1.0, 4.0), case("(c) (256, 256, 32) 16->16 k3 120000 vox", 1.0, 2.0)]}))
    (tmp_path / "model_cuda_fp32.json").write_text(json.dumps({"results": [
        {"model": "sgn_l_semantickitti", "latency_s": 0.040, "gpu": "H100"}]}))
    (tmp_path / "model_cuda_bf16.json").write_text(json.dumps({"results": [
        {"model": "sgn_l_semantickitti", "latency_s": 0.030}]}))
    (tmp_path / "train_cuda.json").write_text(json.dumps({"results": [
        {"model": "sgn_l_semantickitti", "batch": 1, "step_s": 0.3, "peak_mem_bytes": 3e9},
        {"model": "sgn_l_semantickitti", "batch": 4, "error": "out of memory"}]}))
    proc = subprocess.run([sys.executable, os.path.join(REPO, "benchmarks", "device_summary.py"),
                           str(tmp_path)], capture_output=True, text=True, check=True)
    lines = proc.stdout.splitlines()
    row = lambda start: next(ln for ln in lines if ln.startswith("| " + start))  # noqa: E731
    assert row("W1").endswith("| yes |") and "4.0x" in row("W1")
    assert row("SVPN").endswith("| NO |")
    assert row("SGN-L inference, batch 1").endswith("| yes |") and "40.0 ms" in row("SGN-L inference, batch 1")
    assert row("SGN-L training peak memory").endswith("| yes |")
    assert row("SGN-L training, batch 4 fits").endswith("| NO |")
    assert "H100" in lines[0]
    assert summary.find([{"a": 1}, {"a": 2}], a=2) == {"a": 2}


def test_device_check_script_parses():
    subprocess.run(["bash", "-n", os.path.join(REPO, "benchmarks", "device_check.sh")], check=True)
    subprocess.run(["bash", "-n", os.path.join(REPO, ".ci", "cuda_build.sh")], check=True)
