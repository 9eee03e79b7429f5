"""Sparse-conv benchmark: ours vs spconv 2.3.8 (CPU, optional) vs dense nn.Conv3d, side by side.

    python benchmarks/bench_sparse_conv.py            # full run (a few minutes on 2 cores)
    python benchmarks/bench_sparse_conv.py --quick    # smoke run (seconds)
    python benchmarks/bench_sparse_conv.py --threads 1 --alternate 5   # + W1 ours / spconv in 5 alternating rounds
    python benchmarks/bench_sparse_conv.py --device cuda   # on a GPU: ours vs our torch backend
                                                           # on the same GPU vs dense cuDNN Conv3d

On CUDA the reference column is the pure-torch backend (``sp.set_backend("torch")``: sort /
searchsorted maps, index_select / mm / index_add), which is what ran on GPUs before our CUDA
kernels; every time is taken after ``torch.cuda.synchronize()``.

Prints a table and writes JSON (default benchmarks/results/sparse_conv.json). Times are
medians over repeats; GFLOP/s = 2 x pairs x Cin x Cout / time.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time

import torch

import sgn.sparse as sp
from sgn.sparse import functional as SF

try:  # optional, timing only (its CPU path is not a correctness oracle)
    import spconv.pytorch as spconv
    import spconv.pytorch.ops as _spops

    _spops.get_current_stream = lambda: 0  # its CPU backward asks a CPU build of torch for a CUDA stream
except Exception as exc:  # noqa: BLE001
    spconv = None
    SPCONV_ERROR = f"{type(exc).__name__}: {exc}"


DEVICE = torch.device("cpu")


def sync() -> None:
    if DEVICE.type == "cuda":
        torch.cuda.synchronize(DEVICE)


def median_time(fn, repeats: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        sync()
        t0 = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def surface_scene(shape, target: int, seed: int, frustum: bool = False) -> torch.Tensor:
    """Coherent occupancy like a driving scene seen by a depth sensor: a ground plane plus the
    surfaces (walls and roofs, one voxel thick) of boxes of many sizes, ~``target`` voxels.
    ``frustum``: the ground only inside a forward camera's 80-degree field of view, as a
    pseudo-lidar cloud from one camera covers it. Returns coords [N, 4] int32 sorted (batch 0)."""
    g = torch.Generator().manual_seed(seed)
    X, Y, Z = shape
    occ = torch.zeros(shape, dtype=torch.bool)
    if frustum:
        x = torch.arange(X).view(X, 1).float()
        y = (torch.arange(Y).view(1, Y) - Y / 2).abs()
        occ[:, :, 0] = y <= x * 0.84  # tan(40 deg)
    else:
        occ[:, :, : max(1, Z // 16)] = True  # ground
    while int(occ.sum()) < target:
        sx, sy = (int(v) for v in torch.randint(X // 32 + 2, X // 6 + 3, (2,), generator=g))
        sz = min(Z, int(torch.randint(Z // 8 + 2, Z + 1, (1,), generator=g)))
        x0 = int(torch.randint(0, X - sx, (1,), generator=g))
        y0 = int(torch.randint(0, Y - sy, (1,), generator=g))
        box = occ[x0:x0 + sx, y0:y0 + sy, :sz]
        box[0], box[-1], box[:, 0], box[:, -1], box[:, :, -1] = True, True, True, True, True
    coords = occ.nonzero()
    if coords.shape[0] > target:  # trim the last box's excess deterministically
        keep = torch.randperm(coords.shape[0], generator=g)[:target].sort().values
        coords = coords[keep]
    return torch.cat([torch.zeros(coords.shape[0], 1, dtype=torch.long), coords], 1).int().contiguous()


def mm_gflops(c: int, rows: int = 65536, repeats: int = 10) -> float:
    a, b, out = (torch.randn(rows, c, device=DEVICE), torch.randn(c, c, device=DEVICE),
                 torch.empty(rows, c, device=DEVICE))
    t = median_time(lambda: torch.mm(a, b, out=out), repeats)  # preallocated: the GEMM rate, not page faults
    return 2 * rows * c * c / t / 1e9


class Case:
    def __init__(self, name, shape, coords, cin, cout, kernel, stride=1, padding=0, subm=True):
        self.name, self.shape, self.coords = name, shape, coords
        self.cin, self.cout, self.kernel, self.stride, self.padding, self.subm = cin, cout, kernel, stride, padding, subm
        self.coords = coords.to(DEVICE)
        self.features = torch.randn(coords.shape[0], cin).to(DEVICE)


def bench_ours(case: Case, repeats: int, backend: str | None = None) -> dict:
    """Our layers on ``case``; ``backend`` "torch" times the pure-torch reference backend instead."""
    prev = sp.get_backend()
    if backend:
        sp.set_backend(backend)
    try:
        return _bench_layers(case, repeats)
    finally:
        sp.set_backend(prev)


def _bench_layers(case: Case, repeats: int) -> dict:
    torch.manual_seed(0)
    if case.subm:
        conv = sp.SubMConv3d(case.cin, case.cout, case.kernel, bias=False)
    else:
        conv = sp.SparseConv3d(case.cin, case.cout, case.kernel, stride=case.stride, padding=case.padding, bias=False)
    conv = conv.to(DEVICE)

    def make():
        return sp.SparseTensor(case.features, case.coords, case.shape, 1, check=False)

    x = make()
    with torch.no_grad():
        y = conv(x)  # builds and caches the map on x
    kmap = next(v.kmap if hasattr(v, "kmap") else v for v in x.kernel_maps.maps())
    pairs = kmap.num_pairs
    with torch.no_grad():
        t_cached = median_time(lambda: conv(x), repeats)
        t_full = median_time(lambda: conv(make()), repeats)
        t_map = median_time(lambda: SF.subm_kernel_map(make(), conv.kernel_size, conv.dilation) if case.subm
                            else SF.strided_kernel_map(make(), conv.kernel_size, conv.stride, conv.padding,
                                                       conv.dilation), repeats)
    feats = case.features.clone().requires_grad_(True)

    def fwd_bwd():
        xx = sp.SparseTensor(feats, case.coords, case.shape, 1, check=False)
        conv(xx).features.sum().backward()

    t_fb = median_time(fwd_bwd, repeats)
    return dict(pairs=pairs, out_sites=y.num_sites, fwd_cached_ms=t_cached * 1e3, fwd_ms=t_full * 1e3,
                map_ms=t_map * 1e3, fwd_bwd_ms=t_fb * 1e3,
                gflops_cached=2 * pairs * case.cin * case.cout / t_cached / 1e9)


def bench_spconv(case: Case, repeats: int) -> dict | None:
    if spconv is None or DEVICE.type != "cpu":
        return None
    torch.manual_seed(0)
    if case.subm:
        conv = spconv.SubMConv3d(case.cin, case.cout, case.kernel, bias=False, indice_key="k")
    else:
        conv = spconv.SparseConv3d(case.cin, case.cout, case.kernel, stride=case.stride, padding=case.padding,
                                   bias=False, indice_key="k")

    def make(feats=case.features):
        return spconv.SparseConvTensor(feats, case.coords, list(case.shape), 1)

    with torch.no_grad():
        x = make()
        y = conv(x)
        t_cached = None  # spconv reuses maps of submanifold convs only
        if case.subm:
            cached = make()
            cached.indice_dict = y.indice_dict
            t_cached = median_time(lambda: conv(cached), repeats)
        t_full = median_time(lambda: conv(make()), repeats)
    feats = case.features.clone().requires_grad_(True)

    def fwd_bwd():
        conv(make(feats)).features.sum().backward()

    t_fb = median_time(fwd_bwd, repeats)
    return dict(fwd_cached_ms=None if t_cached is None else t_cached * 1e3, fwd_ms=t_full * 1e3, fwd_bwd_ms=t_fb * 1e3)


def bench_dense(case: Case, repeats: int) -> dict | None:
    if math_prod(case.shape) * max(case.cin, case.cout) > 64 * 2**20:
        return None  # the dense volume would not be a sensible baseline at this size
    k = case.kernel
    conv = torch.nn.Conv3d(case.cin, case.cout, k, stride=case.stride if not case.subm else 1,
                           padding=(k // 2) if case.subm else case.padding, bias=False).to(DEVICE)
    dense = sp.SparseTensor(case.features, case.coords, case.shape, 1, check=False).dense()
    # seconds per call at 128 channels on the CPU
    reps = 1 if case.cin * case.cout > 1024 and DEVICE.type == "cpu" else repeats
    with torch.no_grad():
        t = median_time(lambda: conv(dense), reps)
    d = dense.clone().requires_grad_(True)
    t_fb = median_time(lambda: conv(d).sum().backward(), reps, warmup=0)
    return dict(fwd_ms=t * 1e3, fwd_bwd_ms=t_fb * 1e3)


def math_prod(v):
    out = 1
    for x in v:
        out *= x
    return out


def bench_scatter(n: int, c: int, repeats: int) -> list[dict]:
    # n points falling into n/3 voxels, shuffled, as a point cloud's voxel indices are
    coords = surface_scene((256, 256, 32), n // 3, seed=5, frustum=True)
    pts = coords.repeat(3, 1)[torch.randperm(3 * (n // 3), generator=torch.Generator().manual_seed(0))]
    pts = pts.contiguous().to(DEVICE)
    rows = []
    t_ours = median_time(lambda: sp.unique_coords(pts), repeats)
    t_ref = median_time(lambda: torch.unique(pts, dim=0, return_inverse=True, return_counts=True), repeats)
    rows.append(dict(op=f"unique_coords {pts.shape[0]} coords", ours_ms=t_ours * 1e3, ref_ms=t_ref * 1e3,
                     ref="torch.unique(dim=0)"))
    _, inverse, _ = sp.unique_coords(pts)
    m = int(inverse.max()) + 1
    src = torch.randn(pts.shape[0], c, device=DEVICE, requires_grad=True)
    idx2 = inverse.unsqueeze(1).expand(-1, c)

    def ours_mean():
        sp.scatter_mean(src, inverse, m).sum().backward()

    def ref_mean():
        torch.zeros(m, c, device=DEVICE).scatter_reduce(0, idx2, src, "mean", include_self=False).sum().backward()

    def ours_max():
        sp.scatter_max(src, inverse, m)[0].sum().backward()

    def ref_max():
        torch.zeros(m, c, device=DEVICE).scatter_reduce(0, idx2, src, "amax", include_self=False).sum().backward()

    for name, a, b in [("scatter_mean fwd+bwd", ours_mean, ref_mean), ("scatter_max fwd+bwd", ours_max, ref_max)]:
        rows.append(dict(op=f"{name} {pts.shape[0]}x{c}", ours_ms=median_time(a, repeats) * 1e3,
                         ref_ms=median_time(b, repeats) * 1e3, ref="torch.scatter_reduce"))
    return rows


def _time_pair(make_input, layer, repeats: int, features_of=lambda y: y.features):
    """Forward and forward + backward times of ``layer`` on a fresh input (maps built inside)."""
    with torch.no_grad():
        t_fwd = median_time(lambda: layer(make_input(None)), repeats)

    def fwd_bwd():
        feats = make_input(True)
        out = layer(feats)
        features_of(out).sum().backward()

    return dict(fwd_ms=t_fwd * 1e3, fwd_bwd_ms=median_time(fwd_bwd, repeats) * 1e3)


def bench_new_layers(quick: bool, repeats: int) -> list[dict]:
    """The layers beyond SGN's: a transposed conv (x2 up), a max pool and a 2D submanifold conv,
    ours vs spconv (CPU, where it runs; its CPU max pool is not correct, this times it) vs dense
    torch, and one row of the same conv through sgn.compat.spconv and natively."""
    import sgn.compat.spconv as compat

    s = 4 if quick else 1
    rows = []
    coarse = (64 // s, 64 // s, 8)
    c_coords = surface_scene(coarse, int(0.15 * math_prod(coarse)), seed=3).to(DEVICE)
    fine = (128 // s, 128 // s, 16)
    f_coords = surface_scene(fine, int(0.15 * math_prod(fine)), seed=1).to(DEVICE)
    bev = (512 // s, 512 // s)
    b3 = surface_scene((512 // s, 512 // s, 4), int(0.08 * math_prod(bev)), seed=4, frustum=True)
    b_coords = torch.unique(b3[:, :3], dim=0).int().contiguous().to(DEVICE)
    specs = [
        ("(e) transposed 64->64 k2 s2 (x2 up)", coarse, c_coords, 64,
         lambda L: L.SparseConvTranspose3d(64, 64, 2, stride=2, bias=False),
         lambda: torch.nn.ConvTranspose3d(64, 64, 2, 2, bias=False)),
        ("(f) max pool k2 s2, 64 ch", fine, f_coords, 64, lambda L: L.SparseMaxPool3d(2, 2),
         lambda: torch.nn.MaxPool3d(2, 2)),
        ("(g) 2D subm 64->64 k3 BEV", bev, b_coords, 64, lambda L: L.SubMConv2d(64, 64, 3, bias=False),
         lambda: torch.nn.Conv2d(64, 64, 3, padding=1, bias=False)),
    ]
    for name, shape, coords, cin, make_layer, make_dense in specs:
        print(f"running {name} ...", file=sys.stderr, flush=True)
        feats = torch.randn(coords.shape[0], cin, device=DEVICE)
        torch.manual_seed(0)
        ours = make_layer(sp).to(DEVICE)

        def ours_input(grad, feats=feats, coords=coords, shape=shape):
            f = feats.clone().requires_grad_(True) if grad else feats
            return sp.SparseTensor(f, coords, shape, 1, check=False)

        row = dict(op=name, sites=coords.shape[0], ours=_time_pair(ours_input, ours, repeats))
        row["spconv"] = None
        if spconv is not None and DEVICE.type == "cpu":
            theirs = make_layer(spconv)

            def their_input(grad, feats=feats, coords=coords, shape=shape):
                f = feats.clone().requires_grad_(True) if grad else feats
                return spconv.SparseConvTensor(f, coords, list(shape), 1)

            try:
                row["spconv"] = _time_pair(their_input, theirs, repeats)
            except Exception as exc:  # noqa: BLE001  (spconv's CPU build lacks some backward passes)
                row["spconv"] = dict(error=f"{type(exc).__name__}: {str(exc)[:80]}")
        dense_layer = make_dense().to(DEVICE)
        dense = ours_input(False).dense()
        with torch.no_grad():
            row["dense"] = dict(fwd_ms=median_time(lambda: dense_layer(dense), max(1, repeats // 2)) * 1e3)
        rows.append(row)
    # the compat layer against the native one: the same kernels, a few Python calls more
    print("running (h) compat vs native ...", file=sys.stderr, flush=True)
    feats = torch.randn(f_coords.shape[0], 64, device=DEVICE)
    torch.manual_seed(0)
    native = sp.SubMConv3d(64, 64, 3, bias=False).to(DEVICE)
    via_compat = compat.SubMConv3d(64, 64, 3, bias=False).to(DEVICE)
    via_compat.load_state_dict(native.state_dict())
    rounds = []
    for _ in range(3 if quick else 5):  # alternating, for a ratio a drifting machine does not bias
        a = _time_pair(lambda g: sp.SparseTensor(feats.clone().requires_grad_(bool(g)), f_coords, fine, 1,
                                                 check=False), native, repeats)
        b = _time_pair(lambda g: compat.SparseConvTensor(feats.clone().requires_grad_(bool(g)), f_coords,
                                                         list(fine), 1), via_compat, repeats)
        rounds.append((a, b))
    med = lambda key, i: statistics.median(r[i][key] for r in rounds)  # noqa: E731
    rows.append(dict(op="(h) SubMConv3d 64->64 k3 via sgn.compat.spconv", sites=f_coords.shape[0],
                     ours=dict(fwd_ms=med("fwd_ms", 0), fwd_bwd_ms=med("fwd_bwd_ms", 0)),
                     compat=dict(fwd_ms=med("fwd_ms", 1), fwd_bwd_ms=med("fwd_bwd_ms", 1)),
                     compat_over_native=statistics.median(r[1]["fwd_bwd_ms"] / r[0]["fwd_bwd_ms"] for r in rounds)))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small grids and few repeats (a smoke run)")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--device", default="cpu", help="cpu (default) or cuda")
    ap.add_argument("--json", default=None, help="JSON path (default benchmarks/results/sparse_conv[_cuda].json)")
    ap.add_argument("--out", dest="json", default=None, help=argparse.SUPPRESS)  # the old name of --json
    ap.add_argument("--alternate", type=int, default=0, metavar="N",
                    help="also time W1 (the 128->128 k3 15%% case) forward+backward in N rounds alternating ours "
                         "and spconv (CPU), for ratios that a drifting machine speed does not bias")
    ap.add_argument("--layers-only", action="store_true",
                    help="only the (e)-(h) layer rows (transposed conv, pooling, 2D, the spconv API)")
    ap.add_argument("--voxelize-only", action="store_true",
                    help="only the voxelisation row (spconv's Point2VoxelCPU3d against sgn's, alternating)")
    args = ap.parse_args(argv)
    global DEVICE
    DEVICE = torch.device(args.device)
    if DEVICE.type == "cuda" and not torch.cuda.is_available():
        print("--device cuda: CUDA is not available", file=sys.stderr)
        return 2
    if args.json is None:
        name = "sparse_conv.json" if DEVICE.type == "cpu" else f"sparse_conv_{DEVICE.type}.json"
        args.json = os.path.join(os.path.dirname(__file__), "results", name)
    torch.set_num_threads(args.threads)
    if args.voxelize_only:
        from voxelize_row import print_rows, voxelize_rows  # (benchmarks/ is this script's path)

        rows = voxelize_rows(rounds=2 if args.quick else 5)
        report = dict(machine=dict(platform=platform.platform(), threads=args.threads, torch=torch.__version__),
                      voxelize=rows)
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(report, f, indent=2)
        print_rows(rows)
        print(f"\nwrote {args.json}")
        return 0
    repeats = args.repeats or (2 if args.quick else 7)
    s = 4 if args.quick else 1  # shrink factor of the grids in quick mode
    g128 = (128 // s, 128 // s, 16)
    g256 = (256 // s, 256 // s, 32)
    sites = math_prod(g128)
    cases = []
    for occ in ([0.15] if args.quick else [0.05, 0.15, 0.30]):
        coords = surface_scene(g128, int(occ * sites), seed=1)
        cases.append(Case(f"(a) {g128} 128->128 k3 {int(occ * 100)}%", g128, coords, 128, 128, 3))
        cases.append(Case(f"(b) {g128} 128->128 k1 {int(occ * 100)}%", g128, coords, 128, 128, 1))
        if occ == 0.15:
            cases.append(Case(f"(d) {g128} 128->128 k3 s2 15%", g128, coords, 128, 128, 3, 2, 1, subm=False))
    for nv in ([60000 // s**2] if args.quick else [60000, 120000]):
        cases.append(Case(f"(c) {g256} 16->16 k3 {nv} vox", g256, surface_scene(g256, nv, seed=2, frustum=True),
                          16, 16, 3))
    mm_rate = mm_gflops(128)
    if args.layers_only:
        cases = []
    results = []
    for case in cases:
        print(f"running {case.name} ...", file=sys.stderr, flush=True)
        # the reference column: spconv on the CPU, our torch backend on the same GPU
        ref = bench_spconv(case, repeats) if DEVICE.type == "cpu" else bench_ours(case, repeats, backend="torch")
        results.append(dict(case=case.name, sites=case.coords.shape[0], ours=bench_ours(case, repeats),
                            spconv=ref, dense=bench_dense(case, repeats)))
    scatter = [] if args.layers_only else bench_scatter(120000 // (s * s), 16, repeats)
    layers = bench_new_layers(args.quick, repeats)
    w1 = next((c for c in cases if c.name.startswith("(a)") and c.name.endswith(" 15%")), None)
    alternating = alternate_w1(w1, args.alternate, repeats) if args.alternate > 0 and w1 else None
    gpu = torch.cuda.get_device_name(DEVICE) if DEVICE.type == "cuda" else None
    report = dict(machine=dict(platform=platform.platform(), threads=args.threads, torch=torch.__version__,
                               device=str(DEVICE), gpu=gpu, backend=sp.backend_info()["backend"],
                               mm_gflops_128=mm_rate,
                               spconv=None if spconv is None else getattr(spconv, "__version__", "2.3.8")),
                  reference="spconv 2.3.8" if DEVICE.type == "cpu" else "sgn torch backend (same GPU)",
                  quick=args.quick, repeats=repeats, conv=results, scatter=scatter, layers=layers)
    if alternating is not None:
        report["w1_alternating"] = alternating
    if spconv is None and DEVICE.type == "cpu":
        report["spconv_skipped"] = SPCONV_ERROR
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    with open(args.json, "w") as f:
        json.dump(report, f, indent=2)
    print_table(report)
    print(f"\nwrote {args.json}")
    return 0


def alternate_w1(case: Case, rounds: int, repeats: int) -> dict:
    """W1 forward+backward, ours then spconv, ``rounds`` times (each a median of ``repeats``)."""
    if spconv is None or DEVICE.type != "cpu":
        return dict(case=case.name, skipped="spconv is not installed" if spconv is None else "CPU only")
    ours, theirs = [], []
    for r in range(rounds):
        print(f"alternating W1, round {r + 1} of {rounds} ...", file=sys.stderr, flush=True)
        ours.append(bench_ours(case, repeats)["fwd_bwd_ms"])
        theirs.append(bench_spconv(case, repeats)["fwd_bwd_ms"])
    ratios = [t / o for o, t in zip(ours, theirs)]
    return dict(case=case.name, ours_fwd_bwd_ms=ours, spconv_fwd_bwd_ms=theirs, ratios=ratios,
                median_ratio=statistics.median(ratios))


def fmt(v, nd=1):
    return "-" if v is None else f"{v:.{nd}f}"


def print_table(report: dict) -> None:
    m = report["machine"]
    where = m.get("gpu") or f"{m['threads']} threads"
    ref = "spconv" if m.get("device", "cpu") == "cpu" else "torch-be"
    print(f"\ntorch.mm 128x128 rate: {m['mm_gflops_128']:.1f} GFLOP/s, {where}, backend {m['backend']}, "
          f"reference: {report.get('reference', 'spconv 2.3.8')}"
          + ("" if report.get("spconv_skipped") is None else f"  (spconv skipped: {report['spconv_skipped']})"))
    head = (f"| {'case':<40} | {'sites':>7} | {'map ms':>7} | {ref + ' map':>12} | {'fwd cached':>10} | {'% mm':>5} | "
            f"{'fwd ms':>7} | {ref + ' fwd':>12} | {'x':>5} | {'fwd+bwd':>8} | {ref + ' f+b':>12} | {'x':>5} | "
            f"{'dense fwd':>9} |")
    print(head)
    print("|" + "|".join("-" * (len(c)) for c in head.split("|")[1:-1]) + "|")
    for r in report["conv"]:
        o, s, d = r["ours"], r["spconv"] or {}, r["dense"] or {}
        sf, sfb = s.get("fwd_ms"), s.get("fwd_bwd_ms")
        # spconv: full - cached forward; the torch backend reports its map time itself
        smap = s.get("map_ms") or (sf - s["fwd_cached_ms"] if sf and s.get("fwd_cached_ms") else None)
        print(f"| {r['case']:<40} | {r['sites']:>7} | {fmt(o['map_ms'], 2):>7} | {fmt(smap, 2):>12} | "
              f"{fmt(o['fwd_cached_ms'], 2):>10} | "
              f"{100 * o['gflops_cached'] / m['mm_gflops_128']:>5.0f} | {fmt(o['fwd_ms'], 2):>7} | {fmt(sf, 2):>12} | "
              f"{fmt(sf / o['fwd_ms'] if sf else None):>5} | {fmt(o['fwd_bwd_ms'], 2):>8} | {fmt(sfb, 2):>12} | "
              f"{fmt(sfb / o['fwd_bwd_ms'] if sfb else None):>5} | {fmt(d.get('fwd_ms'), 2):>9} |")
    print()
    print(f"| {'op':<40} | {'ours ms':>8} | {'reference ms':>12} | {'speed-up':>8} | reference |")
    print(f"|{'-' * 42}|{'-' * 10}|{'-' * 14}|{'-' * 10}|-----------|")
    for r in report["scatter"]:
        print(f"| {r['op']:<40} | {r['ours_ms']:>8.2f} | {r['ref_ms']:>12.2f} | {r['ref_ms'] / r['ours_ms']:>8.1f} | "
              f"{r['ref']} |")
    print()
    print(f"| {'layer':<48} | {'sites':>7} | {'fwd ms':>7} | {ref + ' fwd':>12} | {'x':>5} | {'fwd+bwd':>8} | "
          f"{ref + ' f+b':>12} | {'x':>5} | {'dense fwd':>9} |")
    print(f"|{'-' * 50}|{'-' * 9}|{'-' * 9}|{'-' * 14}|{'-' * 7}|{'-' * 10}|{'-' * 14}|{'-' * 7}|{'-' * 11}|")
    for r in report.get("layers", []):
        o = r["ours"]
        t = r.get("compat") or r.get("spconv") or {}
        tf, tfb = t.get("fwd_ms"), t.get("fwd_bwd_ms")
        print(f"| {r['op']:<48} | {r['sites']:>7} | {fmt(o['fwd_ms'], 2):>7} | {fmt(tf, 2):>12} | "
              f"{fmt(tf / o['fwd_ms'] if tf else None, 2):>5} | {fmt(o['fwd_bwd_ms'], 2):>8} | {fmt(tfb, 2):>12} | "
              f"{fmt(tfb / o['fwd_bwd_ms'] if tfb else None, 2):>5} | {fmt((r.get('dense') or {}).get('fwd_ms'), 2):>9} |"
              + (f"  spconv: {t['error']}" if "error" in t else ""))
    if report.get("layers"):
        print(f"(h): the compat column is sgn.compat.spconv; compat / native forward+backward "
              f"{report['layers'][-1]['compat_over_native']:.3f} (median of alternating rounds)")
    alt = report.get("w1_alternating")
    if alt is not None:
        print()
        if "skipped" in alt:
            print(f"W1 alternating: skipped ({alt['skipped']})")
        else:
            ours, theirs, ratios = alt["ours_fwd_bwd_ms"], alt["spconv_fwd_bwd_ms"], alt["ratios"]
            print(f"W1 {alt['case']} forward+backward, {len(ratios)} rounds alternating: ours "
                  f"{min(ours):.1f}-{max(ours):.1f} ms, spconv {min(theirs):.1f}-{max(theirs):.1f} ms, "
                  f"spconv / ours {min(ratios):.2f}-{max(ratios):.2f}x (median {alt['median_ratio']:.2f}x)")


if __name__ == "__main__":
    sys.exit(main())
