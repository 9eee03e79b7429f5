"""sgn's fused BatchNorm + ReLU (sgn.sparse.batch_norm) against torch's BatchNorm1d + ReLU.

    python benchmarks/bench_batch_norm.py              # a few minutes on 2 cores
    python benchmarks/bench_batch_norm.py --quick      # smoke run (seconds)

Two parts, each alternating the two forms in one process (a slow moment of a shared machine hits
both), medians over the rounds, ratios the median of the rounds' ratios:
- **the layer:** a training-mode ``BatchNorm1d`` + ``ReLU`` forward + backward on ``[N, C]``
  features, the backbones' layer sizes (16 channels x 78k rows ... 128 x 6k), at one and two threads;
- **the backbones** of benchmarks/bench_backbones.py whose BatchNorms are all in a
  ``SparseSequential`` (SECOND, the PartA2 U-Net, pillars) and SECOND's residual version (its
  residual blocks call torch's BatchNorm themselves), forward + backward in training mode, fused
  on and off (``sgn.sparse.batch_norm.set_enabled``), at one and two threads.

Prints a table and writes JSON (default benchmarks/results/batch_norm_t1.json).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import torch  # noqa: E402
from torch import nn  # noqa: E402

import sgn.compat.spconv as ours  # noqa: E402
from benchmarks.report import median_ratio, write_report  # noqa: E402
from sgn.sparse import batch_norm  # noqa: E402

LAYERS = [(16, 78000), (32, 40000), (64, 16000), (128, 6000)]  # (channels, rows)
QUICK_LAYERS = [(16, 4000), (64, 1000)]
NETWORKS = ["second", "second_res", "parta2", "pillar"]


def _timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def layer_step(bn: nn.BatchNorm1d, x: torch.Tensor, grad: torch.Tensor, fused: bool):
    def step():
        xi = x.detach().requires_grad_()
        y = batch_norm.batch_norm_module(bn, xi, True) if fused else torch.relu(bn(xi))
        y.backward(grad)
    return step


def bench_layers(layers, rounds: int, repeats: int) -> list[dict]:
    rows = []
    for c, n in layers:
        g = torch.Generator().manual_seed(c)
        x, grad = torch.randn(n, c, generator=g), torch.randn(n, c, generator=g)
        bn = nn.BatchNorm1d(c, eps=1e-3, momentum=0.01)
        times = {(f, t): [] for f in (False, True) for t in (1, 2)}
        for r in range(rounds + 1):
            for t in (1, 2):
                torch.set_num_threads(t)
                for fused in (False, True):
                    step = layer_step(bn, x, grad, fused)
                    dt = statistics.median(_timed(step) for _ in range(repeats))
                    if r:  # round 0 warms up
                        times[(fused, t)].append(dt)
        row = {"channels": c, "rows": n,
               "median_ms": {f"{'fused' if f else 'torch'}_t{t}": statistics.median(v) * 1e3
                             for (f, t), v in times.items()},
               "torch_over_fused": {f"t{t}": median_ratio(times[(False, t)], times[(True, t)]) for t in (1, 2)},
               "fused_t1_over_t2": median_ratio(times[(True, 1)], times[(True, 2)]),
               "torch_t1_over_t2": median_ratio(times[(False, 1)], times[(False, 2)])}
        rows.append(row)
        print(f"{c:4d} x {n:6d}: torch {row['median_ms']['torch_t1']:.2f} ms / fused "
              f"{row['median_ms']['fused_t1']:.2f} ms = {row['torch_over_fused']['t1']:.2f}x at 1 thread, "
              f"{row['torch_over_fused']['t2']:.2f}x at 2", flush=True)
    return rows


def bench_networks(names, scenes, rounds: int) -> dict:
    from benchmarks import bench_backbones as bb

    out = {}
    for name in names:
        make, scene_name, what = bb.BACKBONES[name]
        scene = scenes[scene_name]
        feats, indices = bb.scene_batch(scene)
        case = bb.Case(ours, make, feats, indices, scene["shape"], 2, seed=1)
        times = {(f, t): [] for f in (False, True) for t in (1, 2)}
        for r in range(rounds + 1):
            for t in (1, 2):
                torch.set_num_threads(t)
                for fused in (False, True):
                    batch_norm.set_enabled(fused)
                    dt = case.train_step()[0]
                    if r:
                        times[(fused, t)].append(dt)
        batch_norm.set_enabled(True)
        res = {"what": what, "voxels": int(feats.shape[0]),
               "median_s": {f"{'fused' if f else 'torch'}_t{t}": statistics.median(v) for (f, t), v in times.items()},
               "torch_over_fused": {f"t{t}": median_ratio(times[(False, t)], times[(True, t)]) for t in (1, 2)},
               "t1_over_t2": {"fused": median_ratio(times[(True, 1)], times[(True, 2)]),
                              "torch": median_ratio(times[(False, 1)], times[(False, 2)])}}
        out[name] = res
        m = res["median_s"]
        print(f"{name:12} fwd + bwd: torch BN {m['torch_t1']:.3f} s / fused {m['fused_t1']:.3f} s = "
              f"{res['torch_over_fused']['t1']:.3f}x at 1 thread, {res['torch_over_fused']['t2']:.3f}x at 2; "
              f"2 threads / 1: torch BN {res['t1_over_t2']['torch']:.2f}x, fused {res['t1_over_t2']['fused']:.2f}x",
              flush=True)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, one round (a smoke run)")
    ap.add_argument("--rounds", type=int, default=7, help="alternating rounds (default 7)")
    ap.add_argument("--json", default=None, help="JSON path (default benchmarks/results/batch_norm_t1.json)")
    args = ap.parse_args(argv)
    from benchmarks import bench_backbones as bb

    prev = torch.get_num_threads()
    rounds = 1 if args.quick else args.rounds
    load_start = os.getloadavg()
    try:
        layers = bench_layers(QUICK_LAYERS if args.quick else LAYERS, rounds, 3 if args.quick else 10)
        networks = bench_networks(["second"] if args.quick else NETWORKS, bb.QUICK_SCENES if args.quick else bb.SCENES,
                                  rounds)
    finally:
        torch.set_num_threads(prev)
        batch_norm.set_enabled(True)
    report = {"benchmark": "fused BatchNorm + ReLU against torch's BatchNorm1d + ReLU, training mode", "rounds": rounds,
              "layers": layers, "networks": networks, "load_average": {"start": load_start, "end": os.getloadavg()},
              "torch": torch.__version__, "python": platform.python_version(),
              "machine": platform.processor() or platform.machine()}
    write_report(report, args.json, REPO / "benchmarks" / "results" / "batch_norm_t1.json", args.quick)
    return 0


if __name__ == "__main__":
    sys.exit(main())
