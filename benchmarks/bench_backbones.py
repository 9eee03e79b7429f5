"""Detector backbones: ``sgn.compat.spconv`` against spconv 2.3.8's CPU build, in one process.

    PYTHONPATH=. /tmp/spv/bin/python benchmarks/bench_backbones.py    # spconv 2.3.8 beside sgn
    python benchmarks/bench_backbones.py --quick                     # smoke run (seconds; ours alone
                                                                     # where spconv is absent)

Six sparse backbones as their users write them (``tests/compat/spconv_nets.py``, built over the
real ``spconv.pytorch`` and over ``sgn.compat.spconv`` with the same weights), with their models'
channel plans, on synthetic lidar scans voxelised on their models' grids, shrunk in x / y
(``SCENES``): SECOND's voxel backbone (OpenPCDet ``VoxelBackBone8x``), its residual version
(``VoxelResBackBone8x``), a VoxelNeXt-style backbone with its 2D tail, CenterPoint's encoder with
basic blocks (the residual backbone on the nuScenes grid, as mmdet3d's ``SparseEncoder`` with
``basicblock`` builds it), a PartA2-style U-Net with inverse convs and a 2D pillar backbone
(PillarNet style). A scan is a ray-cast 64-beam (KITTI) or 32-beam, several-sweep (nuScenes)
lidar over a ground plane, cars, pedestrians, poles and buildings, so that the voxels lie on
surfaces as a real scan's do (uniformly random voxels would have almost no neighbours); a batch
holds two scans.

Each round times, per backbone and mode, spconv at one thread, ours at one thread and ours at two
threads, one after the other (so that a slow moment of a shared machine hits all three); the
modes are the forward (eval, no grad: inference) and forward + backward (training mode, the
backward of a fixed gradient of the output: a training step without its loss). Medians over the
rounds, ratios the median of the rounds' ratios. Every timed run also records the process's minor
page faults and the CPU time the hypervisor stole from the machine meanwhile (``/proc/stat``):
``--malloc keep`` runs with ``sgn.malloc.keep_freed_memory()`` (no page faults on reused memory,
as the ``sgn`` command runs), the default with glibc's defaults; on a shared 2-vCPU machine a
stolen vCPU can add half to a two-thread run, so the two-thread scaling is given over all rounds
and over the quiet ones (both runs lost at most 5 % of the machine's CPU time to steal), and as
the fastest one-thread run over the fastest two-thread run; each round also times a
``[4096, 256] @ [256, 256]`` ``torch.mm`` at one and two threads, so the backbones' scaling
stands beside what the machine's two threads gave a GEMM in the same rounds. Then one profiled forward + backward of ours at
one thread splits its time: kernel maps, conv kernels (forward, input gradient, weight gradient,
their rate against this machine's GEMM), BatchNorm / ReLU, other torch ops, and Python (the
unprofiled wall time less every op's time). Before timing, ours and spconv's outputs are compared
(eval mode, sites matched by coordinates).

Prints a table and writes JSON (default benchmarks/results/backbones_t1.json).
"""

from __future__ import annotations

import argparse
import collections
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import torch  # noqa: E402

import sgn.compat.spconv as ours  # noqa: E402
from benchmarks.report import median_ratio, minor_faults, quiet, steal_seconds, write_report  # noqa: E402
from sgn.malloc import keep_freed_memory  # noqa: E402
from sgn.sparse import ops as sgn_ops  # noqa: E402
from tests.compat.spconv_nets import (PartA2UNet, PillarBackbone8x, VoxelBackbone8x, VoxelNeXtBackbone,  # noqa: E402
                                      VoxelResBackbone8x, fill_parameters)

try:  # the reference, timing only (its own venv: PYTHONPATH=. /tmp/spv/bin/python ...)
    import spconv.pytorch as real
    import spconv.pytorch.conv as _spconv_conv
    import spconv.pytorch.ops as _spops

    _spops.get_current_stream = lambda: 0  # its CPU backward asks a CPU build of torch for a CUDA stream
    REAL_ERROR = ""
except Exception as exc:  # noqa: BLE001
    real = None
    REAL_ERROR = f"{type(exc).__name__}: {exc}"


# ------------------------------------------------------------------------------------ scenes
def lidar_scan(seed: int, beams: int, elevation: tuple[float, float], azimuths: int, fov: tuple[float, float],
               height: float, sweeps: int = 1, step: float = 0.0) -> torch.Tensor:
    """A ray-cast lidar scan: ``[P, 5]`` points (x, y, z, intensity, sweep time), sensor at the
    origin ``height`` m above a ground plane, x forward; boxes (cars, pedestrians, poles,
    buildings) at random places; ``sweeps`` scans ``step`` m apart along x (a moving car's sweeps)."""
    g = torch.Generator().manual_seed(seed)
    rows = []

    def boxes(n, xr, yr, size, jitter):
        u = torch.rand(n, 6, generator=g, dtype=torch.float64)
        s = torch.tensor(size, dtype=torch.float64) * (1 + jitter * (u[:, 2:5] - 0.5))
        rows.append(torch.cat([xr[0] + (xr[1] - xr[0]) * u[:, :1], yr[0] + (yr[1] - yr[0]) * u[:, 1:2],
                               -height + s[:, 2:3] / 2, s, math.pi * u[:, 5:6]], 1))

    boxes(14, (-60, 60), (-25, 25), (3.9, 1.6, 1.56), 0.3)    # cars (centre x, y, z, l, w, h, yaw)
    boxes(6, (-40, 40), (-15, 15), (0.8, 0.6, 1.73), 0.3)     # pedestrians
    boxes(10, (-60, 60), (-30, 30), (0.3, 0.3, 4.0), 0.5)     # poles, trunks
    boxes(8, (-70, 70), (14, 30), (12.0, 6.0, 6.0), 0.8)      # buildings, left
    boxes(8, (-70, 70), (-30, -14), (12.0, 6.0, 6.0), 0.8)    # and right
    B = torch.cat(rows)
    el = torch.deg2rad(torch.linspace(elevation[0], elevation[1], beams, dtype=torch.float64))
    az = torch.deg2rad(torch.linspace(fov[0], fov[1], azimuths, dtype=torch.float64))
    el, az = torch.meshgrid(el, az, indexing="ij")
    d = torch.stack([el.cos() * az.cos(), el.cos() * az.sin(), el.sin()], -1).reshape(-1, 3)
    c, s = B[:, 6].cos(), B[:, 6].sin()
    inv = 1.0 / torch.stack([c[None] * d[:, :1] + s[None] * d[:, 1:2], -s[None] * d[:, :1] + c[None] * d[:, 1:2],
                             d[:, 2:3].expand(-1, B.shape[0])], -1)   # ray directions in each box's frame
    half = B[:, 3:6] / 2
    far = 80.0
    pts = []
    for sweep in range(sweeps):
        ox, oy, oz = sweep * step - B[:, 0], -B[:, 1], -B[:, 2]
        lo = torch.stack([c * ox + s * oy, -s * ox + c * oy, oz], -1)   # the sensor in each box's frame
        t1, t2 = (-half - lo) * inv, (half - lo) * inv                   # slab test
        tmin, tmax = torch.minimum(t1, t2).amax(2), torch.maximum(t1, t2).amin(2)
        t = torch.where((tmax >= tmin) & (tmin > 0.5), tmin, torch.full_like(tmin, far)).amin(1)
        t = torch.minimum(t, torch.where(d[:, 2] < 0, -height / d[:, 2], torch.full_like(t, far)))
        hit = t < far - 0.1
        r = t[hit, None] + 0.02 * torch.randn(int(hit.sum()), 1, generator=g, dtype=torch.float64)
        p = torch.tensor([sweep * step, 0.0, 0.0], dtype=torch.float64) + d[hit] * r
        pts.append(torch.cat([p, torch.rand(p.shape[0], 1, generator=g, dtype=torch.float64),
                              torch.full((p.shape[0], 1), 0.05 * sweep, dtype=torch.float64)], 1))
    return torch.cat(pts).float()


def voxelize(points: torch.Tensor, lower, voxel, shape, channels: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean features (first ``channels`` of x, y, z, intensity, time) of the points of each voxel of
    the grid ``shape`` (z, y, x or, for pillars, y, x) from ``lower`` with ``voxel`` sizes (x, y,
    z): ``(spatial indices [N, ndim] int32 in shape's axis order, features [N, channels])``,
    sorted by index."""
    idx = torch.floor((points[:, :3] - torch.tensor(lower)) / torch.tensor(voxel)).long()
    X, Y = shape[-1], shape[-2]
    Z = shape[0] if len(shape) == 3 else 1
    ok = ((idx >= 0) & (idx < torch.tensor([X, Y, Z]))).all(1)
    idx, points = idx[ok], points[ok]
    key = (idx[:, 2] * Y + idx[:, 1]) * X + idx[:, 0]
    uniq, inverse = torch.unique(key, return_inverse=True)
    n = uniq.shape[0]
    feats = torch.zeros(n, points.shape[1]).index_add_(0, inverse, points)
    feats = feats / torch.bincount(inverse, minlength=n)[:, None]
    zyx = torch.stack([uniq // (X * Y), (uniq // X) % Y, uniq % X], 1)
    return (zyx if len(shape) == 3 else zyx[:, 1:]).int(), feats[:, :channels].contiguous()


# name -> the sensor, its grid (voxel sizes x, y, z; lower corner; spatial shape) and features
KITTI_LIDAR = dict(beams=64, elevation=(-24.8, 2.0), azimuths=520, fov=(-45.0, 45.0), height=1.73)
NUSCENES_LIDAR = dict(beams=32, elevation=(-30.0, 10.0), azimuths=1084, fov=(-180.0, 180.0), height=1.84,
                      sweeps=3, step=0.5)
SCENES = {
    # SECOND / PartA2 on KITTI: 0.05 x 0.05 x 0.1 m voxels, [41, 1600, 1408] over x 0-70.4, y +-40 m;
    # here x 0-35.2, y +-20 m (a quarter of the area, 87 % of the full grid's voxels)
    "kitti": dict(lidar=KITTI_LIDAR, lower=(0.0, -20.0, -3.0), voxel=(0.05, 0.05, 0.1), shape=[41, 800, 704],
                  channels=4),
    # CenterPoint / VoxelNeXt on nuScenes: 0.075 x 0.075 x 0.2 m, [41, 1440, 1440] over +-54 m; here
    # +-27 m, 3 sweeps of the 32-beam lidar (10 in the models' configs)
    "nuscenes": dict(lidar=NUSCENES_LIDAR, lower=(-27.0, -27.0, -5.0), voxel=(0.075, 0.075, 0.2),
                     shape=[41, 720, 720], channels=5),
    # PillarNet on nuScenes: 0.075 m pillars, [1440, 1440]; here +-27 m; 32 features per pillar
    # (random: what a pillar encoder would give)
    "nuscenes_pillars": dict(lidar=NUSCENES_LIDAR, lower=(-27.0, -27.0, -5.0), voxel=(0.075, 0.075, 8.0),
                             shape=[720, 720], channels=32),
}
QUICK_SCENES = {  # --quick: a few thousand voxels
    "kitti": dict(SCENES["kitti"], lower=(0.0, -3.0, -3.0), shape=[41, 120, 120],
                  lidar=dict(KITTI_LIDAR, beams=32, azimuths=120)),
    "nuscenes": dict(SCENES["nuscenes"], lower=(-4.5, -4.5, -5.0), shape=[41, 120, 120],
                     lidar=dict(NUSCENES_LIDAR, beams=16, azimuths=240, sweeps=1)),
    "nuscenes_pillars": dict(SCENES["nuscenes_pillars"], lower=(-4.5, -4.5, -5.0), shape=[120, 120],
                             lidar=dict(NUSCENES_LIDAR, beams=16, azimuths=240, sweeps=1)),
}

# name -> (network over a namespace of layers, scene, what it is)
BACKBONES = {
    "second": (lambda L: VoxelBackbone8x(L, 4, 16), "kitti",
               "SECOND VoxelBackBone8x (16-16-32-64-64, 128 out)"),
    "second_res": (lambda L: VoxelResBackbone8x(L, 4, 16), "kitti",
                   "SECOND VoxelResBackBone8x (residual, 16-32-64-128)"),
    "voxelnext": (lambda L: VoxelNeXtBackbone(L, 5, 16), "nuscenes",
                  "VoxelNeXt (residual to x32, 2D tail, 16-32-64-128-128-128)"),
    "centerpoint": (lambda L: VoxelResBackbone8x(L, 5, 16), "nuscenes",
                    "CenterPoint SparseEncoder, basic blocks (16-32-64-128)"),
    "parta2": (lambda L: PartA2UNet(L, 4, 16), "kitti", "PartA2 U-Net with inverse convs (16-32-64-64)"),
    "pillar": (lambda L: PillarBackbone8x(L, 32, 32), "nuscenes_pillars",
               "PillarNet-style 2D backbone (32-64-128-256)"),
}


def scene_batch(scene: dict, batch_size: int = 2, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """``batch_size`` scans of ``scene``: features ``[N, C]``, indices ``[N, 1 + ndim]`` int32 (b, ...)."""
    feats, indices = [], []
    for b in range(batch_size):
        pts = lidar_scan(seed + b, **scene["lidar"])
        idx, f = voxelize(pts, scene["lower"], scene["voxel"], scene["shape"], min(scene["channels"], 5))
        if scene["channels"] > f.shape[1]:  # a pillar encoder's output width
            g = torch.Generator().manual_seed(seed + b)
            f = torch.randn(f.shape[0], scene["channels"], generator=g)
        feats.append(f)
        indices.append(torch.cat([torch.full((idx.shape[0], 1), b, dtype=torch.int32), idx], 1))
    return torch.cat(feats), torch.cat(indices).contiguous()


# ------------------------------------------------------------------------------------ running
def output_rows(out):
    """A backbone's output as (features or dense map, indices or None)."""
    if isinstance(out, tuple):  # VoxelNeXt: (features, indices)
        return out
    if isinstance(out, torch.Tensor):
        return out, None
    return out.features, out.indices


def site_gradient(indices: torch.Tensor, channels: int) -> torch.Tensor:
    """A fixed gradient for sparse outputs that depends on each row's site only (the two libraries
    order their output rows differently): ``[N, channels]``."""
    h = (indices.double() * torch.tensor([0.7, 1.3, 2.9, 5.1][: indices.shape[1]], dtype=torch.float64)).sum(1)
    return (torch.sin(h)[:, None] * torch.cos(torch.arange(channels, dtype=torch.float64) * 0.37)[None]).float()


class Case:
    """One backbone built over one library, its input and its fixed output gradient."""

    def __init__(self, L, make, feats, indices, shape, batch_size, seed):
        self.L, self.feats, self.indices, self.shape, self.batch_size = L, feats, indices, shape, batch_size
        self.net = make(L)
        fill_parameters(self.net, seed)
        self.dense_grad = None

    def forward(self):
        x = self.L.SparseConvTensor(self.feats, self.indices, self.shape, self.batch_size)
        return output_rows(self.net(x))

    def infer(self) -> float:
        self.net.eval()
        if real is not None and self.L is real:
            # spconv 2.3.8's CPU build refuses a conv bias in eval mode ("cpu don't support act and
            # bias"); its training-mode path adds the bias after the conv: the same outputs
            for m in self.net.modules():
                if isinstance(m, _spconv_conv.SparseConvolution) and m.bias is not None:
                    m.training = True
        t, c = time.perf_counter(), time.thread_time()
        with torch.no_grad():
            self.forward()
        return time.perf_counter() - t, time.thread_time() - c

    def train_step(self) -> float:
        self.net.train()
        self.net.zero_grad(set_to_none=True)
        t, c = time.perf_counter(), time.thread_time()
        out, idx = self.forward()
        if idx is None:
            if self.dense_grad is None or self.dense_grad.shape != out.shape:
                g = torch.Generator().manual_seed(7)
                self.dense_grad = torch.randn(out.shape, generator=g)
            grad = self.dense_grad
        else:
            grad = site_gradient(idx, out.shape[1])
        out.backward(grad)
        return time.perf_counter() - t, time.thread_time() - c


def agreement(a: Case, b: Case) -> float:
    """max |a - b| / max |a| of the two libraries' eval outputs (sites matched by coordinates)."""
    a.infer(), b.infer()  # (eval mode, as infer sets it)
    with torch.no_grad():
        (fa, ia), (fb, ib) = a.forward(), b.forward()
    if ia is not None:
        def ordered(f, i):
            key = torch.zeros(i.shape[0], dtype=torch.float64)
            for col in range(i.shape[1]):
                key = key * 4096 + i[:, col].double()
            return f[torch.argsort(key)]
        if ia.shape[0] != ib.shape[0]:
            return float("inf")
        fa, fb = ordered(fa, ia), ordered(fb, ib)
    return float((fa - fb).abs().max() / fa.abs().max().clamp_min(1e-30))


# ------------------------------------------------------------------------------------ breakdown
MAP_OPS = ("sgn::subm_map", "sgn::conv_map", "sgn::invert_map", "sgn::unique_coords", "sgn::hash_build",
           "sgn::hash_query")
NORM_OPS = ("aten::native_batch_norm", "aten::native_batch_norm_backward", "aten::_batch_norm_with_update",
            "aten::batch_norm_backward", "aten::relu", "aten::relu_", "aten::clamp_min", "aten::clamp_min_",
            "aten::threshold_backward", "sgn::batch_norm_relu", "sgn::batch_norm_relu_backward")


def gemm_rate(m: int = 4096, n: int = 64, k: int = 64, repeats: int = 50) -> float:
    """This machine's float32 GEMM rate (FLOP/s) on a conv-sized ``[m, k] @ [k, n]`` (median of 5)."""
    a, b = torch.randn(m, k), torch.randn(k, n)
    torch.mm(a, b)
    rates = []
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(repeats):
            torch.mm(a, b)
        rates.append(2 * m * n * k * repeats / (time.perf_counter() - t))
    return statistics.median(rates)


def gemm_seconds(a: torch.Tensor, b: torch.Tensor, threads: int, repeats: int = 5) -> float:
    """The median time of ``a @ b`` at ``threads`` threads (the caller restores the count)."""
    torch.set_num_threads(threads)
    torch.mm(a, b)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        torch.mm(a, b)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def breakdown(case: Case) -> dict:
    """Where one forward + backward of ``case`` (ours, the current thread count) spends its time,
    from a profiled run: seconds per part (Python: the run's wall time less its ops' times), and
    the conv kernels' FLOP rate."""
    from torch.profiler import ProfilerActivity, profile

    flops = collections.Counter()
    f0, f1 = sgn_ops.conv_forward, sgn_ops.conv_weight_grad

    def fwd(x, w, b, nbr, *rest):
        flops["conv"] += 2 * int((nbr >= 0).sum()) * w.shape[1] * w.shape[2]
        return f0(x, w, b, nbr, *rest)

    def wgrad(x, g, nbr, *rest):
        flops["conv"] += 2 * int((nbr >= 0).sum()) * x.shape[1] * g.shape[1]
        return f1(x, g, nbr, *rest)

    sgn_ops.conv_forward, sgn_ops.conv_weight_grad = fwd, wgrad
    try:
        case.train_step()  # the FLOPs (the pair counts are not timed below)
    finally:
        sgn_ops.conv_forward, sgn_ops.conv_weight_grad = f0, f1
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        wall = case.train_step()[0]
    parts = collections.Counter()
    for e in prof.events():
        t = e.self_cpu_time_total / 1e6
        name = e.name
        if name == "sgn::conv_forward":
            a = e.cpu_parent
            while a is not None and "Backward" not in a.name:
                a = a.cpu_parent
            parts["conv input grad" if a is not None else "conv forward"] += t
        elif name == "sgn::conv_weight_grad":
            parts["conv weight grad"] += t
        elif name in MAP_OPS:
            parts["kernel maps"] += t
        elif name in NORM_OPS:
            parts["BatchNorm / ReLU"] += t
        elif name.startswith("aten::") or name.startswith("sgn::"):
            parts["other torch ops"] += t
        else:  # autograd Functions' Python, the engine
            parts["Python / autograd"] += t
    profiled = sum(parts.values())
    parts["Python / autograd"] += max(0.0, wall - profiled)
    total = sum(parts.values())
    conv_s = parts["conv forward"] + parts["conv input grad"] + parts["conv weight grad"]
    return {"seconds": dict(parts), "total_s": total, "conv_gflop": flops["conv"] / 1e9,
            "conv_gflops_per_s": flops["conv"] / conv_s / 1e9 if conv_s else 0.0}


PARTS = ("kernel maps", "conv forward", "conv input grad", "conv weight grad", "BatchNorm / ReLU",
         "other torch ops", "Python / autograd")


# ------------------------------------------------------------------------------------ main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small scenes, one round, no warm-up (a smoke run)")
    ap.add_argument("--rounds", type=int, default=5, help="alternating rounds (default 5)")
    ap.add_argument("--only", nargs="+", choices=sorted(BACKBONES), help="these backbones alone")
    ap.add_argument("--threads", type=int, default=2, help="our second thread count (default 2)")
    ap.add_argument("--no-breakdown", action="store_true", help="skip the profiled breakdown")
    ap.add_argument("--json", default=None, help="JSON path (default benchmarks/results/backbones_t1.json)")
    ap.add_argument("--malloc", choices=("system", "keep"), default="system",
                    help="glibc's defaults (what a library user has), or keep freed memory in the process "
                         "(sgn.malloc.keep_freed_memory(), what the sgn command does): no page faults on reuse")
    args = ap.parse_args(argv)
    kept = keep_freed_memory() if args.malloc == "keep" else False
    prev_threads = torch.get_num_threads()
    scenes = QUICK_SCENES if args.quick else SCENES
    rounds, warmup = (1, 0) if args.quick else (args.rounds, 1)
    names = args.only or list(BACKBONES)
    libs = {"sgn": ours} if real is None else {"spconv": real, "sgn": ours}
    threads = {"sgn": [1, args.threads], "spconv": [1]}
    cache: dict[str, tuple] = {}
    torch.set_num_threads(1)
    load_start = os.getloadavg()
    rate = gemm_rate()
    probe = (torch.randn(4096, 256), torch.randn(256, 256))  # the GEMM each round times beside the backbones
    print(f"GEMM rate {rate / 1e9:.1f} GFLOP/s at 1 thread; " +
          ("spconv 2.3.8 beside sgn" if real is not None else f"spconv absent ({REAL_ERROR}): ours alone"))
    results = {}
    try:
        for name in names:
            make, scene_name, what = BACKBONES[name]
            scene = scenes[scene_name]
            if scene_name not in cache:
                cache[scene_name] = scene_batch(scene)
            feats, indices = cache[scene_name]
            cases = {lib: Case(L, make, feats, indices, scene["shape"], 2, seed=1) for lib, L in libs.items()}
            torch.set_num_threads(1)
            agree = agreement(cases["spconv"], cases["sgn"]) if "spconv" in cases else None
            runs = [(lib, t) for lib in cases for t in threads[lib]]
            times = {mode: {f"{lib}_t{t}": [] for lib, t in runs} for mode in ("forward", "forward_backward")}
            cpu = {mode: {f"{lib}_t1": [] for lib in cases} for mode in times}  # the main thread's CPU time
            steal = {mode: {k: [] for k in d} for mode, d in times.items()}  # the machine's stolen CPU time
            faults = {mode: {k: [] for k in d} for mode, d in times.items()}  # the process's minor page faults
            gemm = {mode: [] for mode in times}  # torch.mm's one-thread time over its two-thread time, per round
            for r in range(warmup + rounds):
                for mode in times:
                    g1, g2 = gemm_seconds(*probe, 1), gemm_seconds(*probe, args.threads)
                    if r >= warmup:
                        gemm[mode].append(g1 / g2)
                    for lib, t in runs:
                        torch.set_num_threads(t)
                        case = cases[lib]
                        s0, f0 = steal_seconds(), minor_faults()
                        dt, dc = case.infer() if mode == "forward" else case.train_step()
                        s1, f1 = steal_seconds(), minor_faults()
                        if r >= warmup:
                            times[mode][f"{lib}_t{t}"].append(dt)
                            steal[mode][f"{lib}_t{t}"].append(None if s0 is None else s1 - s0)
                            faults[mode][f"{lib}_t{t}"].append(None if f0 is None else f1 - f0)
                            if t == 1:
                                cpu[mode][f"{lib}_t1"].append(dc)
            res = {"what": what, "scene": scene_name, "voxels": int(feats.shape[0]), "grid": scene["shape"],
                   "max_rel_output_difference": agree, "seconds": times, "cpu_seconds": cpu, "steal_seconds": steal,
                   "minor_faults": faults, "gemm_t1_over_tn": gemm,
                   "median_s": {m: {k: statistics.median(v) for k, v in d.items()} for m, d in times.items()}}
            ratios = {}
            for mode, d in times.items():
                if "spconv_t1" in d:
                    ratios[f"{mode}_spconv_over_sgn_t1"] = median_ratio(d["spconv_t1"], d["sgn_t1"])
                    ratios[f"{mode}_spconv_over_sgn_t1_cpu"] = median_ratio(cpu[mode]["spconv_t1"], cpu[mode]["sgn_t1"])
                one, many = "sgn_t1", f"sgn_t{args.threads}"
                ratios[f"{mode}_sgn_t1_over_t{args.threads}"] = median_ratio(d[one], d[many])
                calm = [i for i in range(len(d[one]))
                        if quiet(steal[mode][one][i], d[one][i]) and quiet(steal[mode][many][i], d[many][i])]
                ratios[f"{mode}_sgn_t1_over_t{args.threads}_quiet"] = (
                    median_ratio([d[one][i] for i in calm], [d[many][i] for i in calm]) if calm else None)
                ratios[f"{mode}_quiet_rounds"] = len(calm)
                ratios[f"{mode}_sgn_t1_over_t{args.threads}_best"] = min(d[one]) / min(d[many])
                ratios[f"{mode}_gemm_t1_over_t{args.threads}"] = statistics.median(gemm[mode])
            res["ratios"] = ratios
            if not args.no_breakdown:
                torch.set_num_threads(1)
                res["breakdown_t1"] = breakdown(cases["sgn"])
            results[name] = res
            med = res["median_s"]
            line = f"{name:12} {res['voxels']:7d} vox"
            for mode in ("forward", "forward_backward"):
                m = med[mode]
                sp = f"spconv {m['spconv_t1']:.3f} s / " if "spconv_t1" in m else ""
                x = (f" = {ratios[f'{mode}_spconv_over_sgn_t1']:.2f}x (CPU time "
                     f"{ratios[f'{mode}_spconv_over_sgn_t1_cpu']:.2f}x)" if "spconv_t1" in m else "")
                line += (f" | {mode}: {sp}ours {m['sgn_t1']:.3f} s{x}, {args.threads} threads "
                         f"{m[f'sgn_t{args.threads}']:.3f} s ({scaling(ratios, mode, args.threads, rounds)})")
            print(line + (f" | outputs agree to {agree:.1e}" if agree is not None else ""), flush=True)
    finally:
        torch.set_num_threads(prev_threads)
    print_tables(results, args.threads, rounds)
    report = {"benchmark": "detector backbones, sgn.compat.spconv against spconv 2.3.8 CPU", "rounds": rounds,
              "malloc": "keep freed memory (sgn.malloc)" if kept else "glibc defaults",
              "threads": [1, args.threads], "gemm_gflops_per_s_t1": rate / 1e9, "backbones": results,
              "load_average": {"start": load_start, "end": os.getloadavg()},
              "scenes": {k: {kk: vv for kk, vv in v.items()} for k, v in scenes.items()},
              "spconv": getattr(real, "__version__", "2.3.8") if real is not None else None,
              "spconv_error": REAL_ERROR or None, "torch": torch.__version__, "python": platform.python_version(),
              "machine": platform.processor() or platform.machine()}
    write_report(report, args.json, REPO / "benchmarks" / "results" / "backbones_t1.json", args.quick)
    return 0


def scaling(ratios: dict, mode: str, threads: int, rounds: int) -> str:
    """``1.71x, quiet 1.86x (5 of 7), best 1.84x; GEMM 1.80x``: our one-thread time over the
    ``threads``-thread one in all rounds, then in the rounds whose two runs lost little CPU time to
    steal (``quiet``), then the fastest one-thread run over the fastest ``threads``-thread run (a
    shared machine's noise only ever adds time), then the same ratio of a ``torch.mm`` timed in
    each of those rounds (what the machine's two threads gave a GEMM at those moments)."""
    q, n = ratios[f"{mode}_sgn_t1_over_t{threads}_quiet"], ratios[f"{mode}_quiet_rounds"]
    return (f"{ratios[f'{mode}_sgn_t1_over_t{threads}']:.2f}x, quiet "
            + (f"{q:.2f}x" if q is not None else "-") + f" ({n} of {rounds}), "
            f"best {ratios[f'{mode}_sgn_t1_over_t{threads}_best']:.2f}x; "
            f"GEMM {ratios[f'{mode}_gemm_t1_over_t{threads}']:.2f}x")


def print_tables(results: dict, threads: int, rounds: int) -> None:
    """The README's tables: times and ratios, then the breakdown."""
    print(f"\n| backbone | voxels | forward: spconv s | ours s | spconv / ours (CPU time) | forward + backward: "
          f"spconv s | ours s | spconv / ours (CPU time) | ours, {threads} threads: forward | forward + backward |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, r in results.items():
        m, q = r["median_s"], r["ratios"]
        cells = [name, str(r["voxels"])]
        for mode in ("forward", "forward_backward"):
            sp = m[mode].get("spconv_t1")
            cells += [f"{sp:.3f}" if sp else "-", f"{m[mode]['sgn_t1']:.3f}",
                      f"{q[f'{mode}_spconv_over_sgn_t1']:.2f}x ({q[f'{mode}_spconv_over_sgn_t1_cpu']:.2f}x)"
                      if sp else "-"]
        for mode in ("forward", "forward_backward"):
            cells.append(f"{m[mode][f'sgn_t{threads}']:.3f} s ({scaling(q, mode, threads, rounds)})")
        print("| " + " | ".join(cells) + " |")
    if not any("breakdown_t1" in r for r in results.values()):
        return
    print("\n| backbone, ours, forward + backward, 1 thread | " + " | ".join(PARTS) + " | conv GFLOP/s |")
    print("|---|" + "---:|" * (len(PARTS) + 1))
    for name, r in results.items():
        b = r.get("breakdown_t1")
        if b:
            tot = b["total_s"]
            cells = [f"{100 * b['seconds'].get(p, 0.0) / tot:.0f} %" for p in PARTS]
            print(f"| {name} ({tot:.3f} s) | " + " | ".join(cells) + f" | {b['conv_gflops_per_s']:.1f} |")


if __name__ == "__main__":
    raise SystemExit(main())
