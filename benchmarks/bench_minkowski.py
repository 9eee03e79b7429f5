"""MinkUNet34C forward + backward: ``sgn.compat.MinkowskiEngine`` against MinkowskiEngine 0.5.4's CPU
build, in one process, alternating rounds, one thread by default.

    OMP_NUM_THREADS=1 /tmp/mevenv/bin/python benchmarks/bench_minkowski.py        # ME built by
        ../shared/oracles/build_minkowski.sh /tmp/mevenv; run from the repository root
    python benchmarks/bench_minkowski.py --quick                                   # smoke run

Both libraries run the same network (``tests/compat/minkowski_nets.py``'s MinkUNet34C, ME's
example architecture: 37.9 M parameters, 3 -> 20 channels) with the same weights (ME's
initialisation, loaded into ours with ``strict=True``) on the same scene: a synthetic room (floor,
walls, furniture boxes) voxelised at 5 cm, one sample, features its colours. Each round times one
training step per library (a new SparseTensor, so every kernel map is built again, forward,
backward); the outputs of the two are compared first. Without MinkowskiEngine it times ours alone.

Prints a table and writes JSON (default benchmarks/results/minkowski_t1.json).
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import torch  # noqa: E402

import sgn.compat.MinkowskiEngine as ours  # noqa: E402
from benchmarks.report import write_report  # noqa: E402
from tests.compat.minkowski_nets import build  # noqa: E402

try:  # the oracle, for timing (its own venv)
    import MinkowskiEngine as real
    REAL_ERROR = ""
except Exception as exc:  # noqa: BLE001
    real = None
    REAL_ERROR = f"{type(exc).__name__}: {exc}"


def room(voxel: float, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """A 6 x 5 x 2.5 m room's surfaces (floor, four walls, eight boxes) sampled and voxelised at
    ``voxel`` metres: ``(coordinates [N, 4] int32 (batch 0), colours [N, 3])``."""
    g = torch.Generator().manual_seed(seed)

    def plane(origin, u, v, n):
        a, b = torch.rand(n, 1, generator=g), torch.rand(n, 1, generator=g)
        return torch.tensor(origin) + a * torch.tensor(u) + b * torch.tensor(v)

    density = int(4 / voxel ** 2)  # points per square metre: about 4 per voxel face
    parts = [plane([0, 0, 0], [6, 0, 0], [0, 5, 0], 30 * density),
             plane([0, 0, 0], [6, 0, 0], [0, 0, 2.5], 15 * density), plane([0, 5, 0], [6, 0, 0], [0, 0, 2.5], 15 * density),
             plane([0, 0, 0], [0, 5, 0], [0, 0, 2.5], 12 * density), plane([6, 0, 0], [0, 5, 0], [0, 0, 2.5], 12 * density)]
    for _ in range(8):
        lo = torch.rand(3, generator=g) * torch.tensor([5.0, 4.0, 0.0])
        size = 0.3 + torch.rand(3, generator=g) * torch.tensor([0.8, 0.8, 1.0])
        x, y, z = size.tolist()
        o = lo.tolist()
        area = 2 * (x * y + x * z + y * z)
        n = int(area * density / 6)
        parts += [plane(o, [x, 0, 0], [0, y, 0], n), plane([o[0], o[1], o[2] + z], [x, 0, 0], [0, y, 0], n),
                  plane(o, [x, 0, 0], [0, 0, z], n), plane([o[0], o[1] + y, o[2]], [x, 0, 0], [0, 0, z], n),
                  plane(o, [0, y, 0], [0, 0, z], n), plane([o[0] + x, o[1], o[2]], [0, y, 0], [0, 0, z], n)]
    pts = torch.cat(parts)
    coords = torch.floor(pts / voxel).int()
    uniq = torch.unique(coords, dim=0)
    uniq = uniq[torch.randperm(len(uniq), generator=g)]  # scans arrive in sensor order, not sorted
    colours = torch.rand(len(uniq), 3, generator=g)
    return torch.cat([torch.zeros(len(uniq), 1, dtype=torch.int32), uniq], 1), colours


def step(ME, net, coords, feats, labels) -> float:
    """One training step (kernel maps built anew): seconds."""
    t0 = time.perf_counter()
    x = ME.SparseTensor(feats, coordinates=coords)
    out = net(x)
    torch.nn.functional.cross_entropy(out.F, labels).backward()
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a small scene, one round, no warm-up (a smoke run)")
    ap.add_argument("--voxel", type=float, default=0.05, help="voxel size in metres (default 0.05)")
    ap.add_argument("--rounds", type=int, default=5, help="alternating rounds (default 5)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", default=None, help="JSON path (default benchmarks/results/minkowski_t<threads>.json)")
    args = ap.parse_args(argv)
    warmup = 0 if args.quick else 1
    if args.quick:
        args.voxel, args.rounds = 0.35, 1
    torch.set_num_threads(args.threads)
    coords, feats = room(args.voxel, seed=0)
    labels = torch.randint(0, 20, (len(coords),), generator=torch.Generator().manual_seed(1))
    libs = {"sgn.compat.MinkowskiEngine": ours}
    if real is not None:
        libs = {"MinkowskiEngine": real, **libs}
    torch.manual_seed(0)
    nets = {name: build(ME).MinkUNet34C(3, 20, D=3) for name, ME in libs.items()}
    first = next(iter(nets.values()))
    for net in nets.values():
        net.load_state_dict(first.state_dict(), strict=True)
        net.train()
    params = sum(p.numel() for p in first.parameters())
    print(f"MinkUNet34C ({params / 1e6:.1f} M parameters), {len(coords)} voxels at {args.voxel} m, "
          f"{args.threads} thread(s)" + ("" if real is not None else f"; MinkowskiEngine absent ({REAL_ERROR})"))

    # the two agree before they are timed (same weights, same input, batch statistics in training)
    with torch.no_grad():
        outs = {name: nets[name](ME.SparseTensor(feats, coordinates=coords)).F for name, ME in libs.items()}
    agreement = None
    if real is not None:
        a, b = outs.values()
        agreement = float((a - b).abs().max() / a.abs().max())
        print(f"max |ME - ours| / max |ME| = {agreement:.2e}")

    times = {name: [] for name in libs}
    for r in range(args.rounds + warmup):  # (the first round warms up)
        for name, ME in libs.items():
            nets[name].zero_grad(set_to_none=True)
            t = step(ME, nets[name], coords, feats, labels)
            if r >= warmup:
                times[name].append(t)
    med = {name: statistics.median(ts) for name, ts in times.items()}
    print(f"| {'library':<28} | forward + backward s (median of {args.rounds}) | rounds |")
    for name in libs:
        print(f"| {name:<28} | {med[name]:>36.2f} | {', '.join(f'{t:.2f}' for t in times[name])} |")
    ratio = None
    if real is not None:
        ratios = [a / b for a, b in zip(times["MinkowskiEngine"], times["sgn.compat.MinkowskiEngine"])]
        ratio = statistics.median(ratios)
        print(f"ME / ours per round: {', '.join(f'{v:.2f}' for v in ratios)} (median {ratio:.2f}x)")
    report = {
        "benchmark": "MinkUNet34C forward + backward (one training step, kernel maps built anew)",
        "voxels": len(coords), "voxel_size_m": args.voxel, "parameters": params, "threads": args.threads,
        "rounds": args.rounds, "seconds": times, "median_seconds": med, "me_over_ours_median": ratio,
        "max_rel_output_difference": agreement, "minkowskiengine": getattr(real, "__version__", None),
        "minkowskiengine_error": REAL_ERROR or None, "torch": torch.__version__, "python": platform.python_version(),
        "machine": platform.processor() or platform.machine(), "backend": ours.__name__,
    }
    write_report(report, args.json, REPO / "benchmarks" / "results" / f"minkowski_t{args.threads}.json", args.quick,
                 indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
