"""What keeping freed memory is worth: a model's forward with glibc's heap trimmed on every free
(the trim threshold at 0: what ``sgn.malloc.keep_freed_memory`` set before 5e21dc3, where ctypes
masked ``1 << 40`` to a C int) against the heap kept (the threshold at 2 GiB, what it sets now),
alternating in one process, at one and two threads.

    python benchmarks/bench_malloc.py                      # SGN-L, 5 rounds, 1 and 2 threads
    python benchmarks/bench_malloc.py --quick              # sgn_tiny, one round (a smoke run)

Both settings serve large blocks from the heap (``M_MMAP_MAX`` 0), as the ``sgn`` command does;
each forward records its wall time and the process's minor page faults (fresh pages the kernel
zero-filled). The settings share the process, so each switch is followed by an untimed forward:
the heap the other setting left (trimmed, or kept at its peak) is not what is timed. Writes ``benchmarks/results/malloc_<config>.json`` and prints a table.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from report import median_ratio, minor_faults, steal_seconds, write_report  # noqa: E402

from sgn import malloc  # noqa: E402
from sgn.configs import load_config  # noqa: E402
from sgn.engine.common import markdown_table  # noqa: E402
from sgn.engine.profiling import bench_models, timed_forward  # noqa: E402

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
# the trim threshold of each setting (M_MMAP_MAX is 0 in both)
SETTINGS = {"trim_0": 0, "kept": malloc.KEPT_TRIM_THRESHOLD}


def forward(model, batch) -> tuple[float, int]:
    """One forward without grad: wall seconds and the page faults it took."""
    f0 = minor_faults() or 0
    with torch.no_grad():
        dt = timed_forward(model, batch, torch.device("cpu"))[0]
    return dt, (minor_faults() or 0) - f0


def run(config: str, rounds: int, threads: list[int], warmup: int = 1) -> dict:
    """Rounds of (setting x thread count) forwards, alternating; medians and ratios per thread count."""
    if not (malloc.mallopt(malloc.M_MMAP_MAX, 0) and malloc.mallopt(malloc.M_TRIM_THRESHOLD, 0)):
        raise SystemExit("bench_malloc: glibc's mallopt is not available here (Linux with glibc only)")
    cfg = load_config(config)
    models, batch = bench_models(cfg, ["sparse"], 0.10, torch.device("cpu"))
    model = models["sparse"]
    kept_threads = torch.get_num_threads()
    runs = {s: {t: {"s": [], "faults": []} for t in threads} for s in SETTINGS}
    steal0 = steal_seconds()
    t_start = time.perf_counter()
    try:
        for r in range(warmup + rounds):
            for s, trim in SETTINGS.items():
                malloc.mallopt(malloc.M_TRIM_THRESHOLD, trim)
                forward(model, batch)  # settles the heap: the other setting's trims or kept pages
                for t in threads:
                    torch.set_num_threads(t)
                    dt, faults = forward(model, batch)
                    if r >= warmup:
                        runs[s][t]["s"].append(round(dt, 4))
                        runs[s][t]["faults"].append(faults)
            if r >= warmup:
                print(f"round {r - warmup + 1}/{rounds}: " + "  ".join(
                    f"{s} {t}t {runs[s][t]['s'][-1]:.3f} s" for s in SETTINGS for t in threads), flush=True)
    finally:
        torch.set_num_threads(kept_threads)
        malloc.mallopt(malloc.M_TRIM_THRESHOLD, SETTINGS["kept"])
    steal1 = steal_seconds()
    for s in SETTINGS:
        for t in threads:
            d = runs[s][t]
            d["median_s"] = statistics.median(d["s"])
            d["median_faults"] = statistics.median(d["faults"])
    report = {
        "what": f"{config}'s forward (batch 1, sgn bench's synthetic inputs, seeds calibrated to 10 %), glibc's heap "
                "trimmed on every free (trim_0: keep_freed_memory before 5e21dc3) against kept (trim threshold "
                "2 GiB), alternating in one process; M_MMAP_MAX 0 in both",
        "config": config, "rounds": rounds, "warm_up_rounds": warmup, "threads": threads,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs",
        "torch": torch.__version__, "load_average_at_start": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "steal_seconds": None if steal0 is None else round(steal1 - steal0, 2),
        "wall_seconds": round(time.perf_counter() - t_start, 1),
        "runs": runs,
        "trim_0_over_kept": {t: median_ratio(runs["trim_0"][t]["s"], runs["kept"][t]["s"]) for t in threads},
    }
    if len(threads) > 1:
        t1, t2 = threads[0], threads[1]
        report["scaling"] = {s: {"median_ratio": median_ratio(runs[s][t1]["s"], runs[s][t2]["s"]),
                                 "best": min(runs[s][t1]["s"]) / min(runs[s][t2]["s"])} for s in SETTINGS}
    return report


def table(report: dict) -> str:
    rows = []
    for t in report["threads"]:
        old, new = report["runs"]["trim_0"][t], report["runs"]["kept"][t]
        rows.append([str(t), f"{old['median_s']:.3f}", f"{old['median_faults']:.0f}", f"{new['median_s']:.3f}",
                     f"{new['median_faults']:.0f}", f"{report['trim_0_over_kept'][t]:.2f}x"])
    return markdown_table([["threads", "trimmed: s", "page faults", "kept: s", "page faults", "trimmed / kept"]] + rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="sgn_l_semantickitti")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--quick", action="store_true", help="sgn_tiny, one round (a smoke run; writes only to --json)")
    ap.add_argument("--json", help="where to write the report (default: benchmarks/results/malloc_<config>.json)")
    args = ap.parse_args(argv)
    if args.quick:
        args.config, args.rounds = "sgn_tiny", 1
    if args.rounds < 1 or any(t < 1 for t in args.threads):
        ap.error("--rounds and --threads must be at least 1")
    report = run(args.config, args.rounds, args.threads, warmup=0 if args.quick else 1)
    print(table(report))
    for s, v in report.get("scaling", {}).items():
        print(f"{s}: {args.threads[0]} over {args.threads[1]} threads {v['median_ratio']:.2f}x (best {v['best']:.2f}x)")
    write_report(report, args.json, os.path.join(RESULTS, f"malloc_{args.config}.json"), args.quick)
    return 0


if __name__ == "__main__":
    sys.exit(main())
