"""What this machine's threads give plain torch work: a GEMM and a streaming add at one thread and
at N threads, alternating round by round, as the ceiling the models' thread scaling stands under.

    python benchmarks/bench_machine.py                 # 25 rounds, 1 and 2 threads
    python benchmarks/bench_machine.py --quick         # 2 rounds (a smoke run)

Cases: ``torch.mm`` 2048 x 2048 x 2048 (compute-bound), ``[40000, 64] @ [64, 64]`` (a narrow,
conv-sized GEMM), and ``torch.add(a, b, out=c)`` over 12, 48 and 192 MB of float32 (from a
working set the last-level cache holds to one only memory holds). Per case: the median rate at
each thread count, and the median, least and largest of the rounds' one-thread over N-thread
time ratios (on a shared virtual machine a round's ratio moves with what the host runs beside it).
Writes ``benchmarks/results/machine_threads.json`` and prints a table.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from report import write_report  # noqa: E402

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")


def cases(quick: bool) -> dict:
    """name -> (the call, its work per call, the work's unit, calls per timing)."""
    scale = 4 if quick else 1
    n = 2048 // scale
    a, b = torch.randn(n, n), torch.randn(n, n)
    x, w = torch.randn(40000 // scale, 64), torch.randn(64, 64)
    out = {
        f"mm {n}^3": (lambda: torch.mm(a, b), 2 * n ** 3, "GFLOP/s", 3),
        f"mm [{x.shape[0]}, 64] @ [64, 64]": (lambda: torch.mm(x, w), 2 * x.shape[0] * 64 * 64, "GFLOP/s", 20),
    }
    for mb in (12, 48, 192):
        numel = (mb << 20) // 12 // scale  # three float32 tensors of numel
        p, q, r = torch.randn(numel), torch.randn(numel), torch.empty(numel)
        out[f"add, {mb // scale} MB touched"] = (lambda p=p, q=q, r=r: torch.add(p, q, out=r), 12 * numel, "GB/s", 10)
    return out


def run(threads: int, rounds: int, quick: bool) -> dict:
    kept = torch.get_num_threads()
    results = {}
    try:
        for name, (fn, work, unit, calls) in cases(quick).items():
            times = {1: [], threads: []}
            fn()
            for _ in range(rounds):
                for t in times:
                    torch.set_num_threads(t)
                    fn()
                    start = time.perf_counter()
                    for _ in range(calls):
                        fn()
                    times[t].append((time.perf_counter() - start) / calls)
            ratios = sorted(a / b for a, b in zip(times[1], times[threads]))
            results[name] = {
                "unit": unit, "seconds": times,
                "rate_t1": work / statistics.median(times[1]) / 1e9,
                f"rate_t{threads}": work / statistics.median(times[threads]) / 1e9,
                f"t1_over_t{threads}": {"median": statistics.median(ratios), "least": ratios[0], "largest": ratios[-1]},
            }
    finally:
        torch.set_num_threads(kept)
    return results


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2, help="the second thread count (default 2)")
    ap.add_argument("--rounds", type=int, default=25)
    ap.add_argument("--quick", action="store_true", help="small cases, 2 rounds (writes only to --json)")
    ap.add_argument("--json", help="where to write the report (default: benchmarks/results/machine_threads.json)")
    args = ap.parse_args(argv)
    if args.threads < 2 or args.rounds < 1:
        ap.error("--threads must be at least 2 and --rounds at least 1")
    rounds = 2 if args.quick else args.rounds
    start_load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    results = run(args.threads, rounds, args.quick)
    t = args.threads
    print(f"| case | 1 thread | {t} threads | {t} threads' speed-up: median | least | largest |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, r in results.items():
        s = r[f"t1_over_t{t}"]
        print(f"| {name} | {r['rate_t1']:.1f} {r['unit']} | {r[f'rate_t{t}']:.1f} {r['unit']} | {s['median']:.2f}x | "
              f"{s['least']:.2f}x | {s['largest']:.2f}x |")
    report = {"what": "plain torch work at 1 and N threads, alternating round by round", "threads": [1, t],
              "rounds": rounds, "cases": results, "torch": torch.__version__,
              "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs",
              "load_average_at_start": start_load}
    write_report(report, args.json, os.path.join(RESULTS, "machine_threads.json"), args.quick)
    return 0


if __name__ == "__main__":
    sys.exit(main())
