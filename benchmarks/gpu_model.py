"""A performance model of the CUDA sparse convolution: for each sparse conv layer of SGN-L / SGN-S
and of SECOND-, CenterPoint- and U-Net-style lidar backbones (and spconv's own benchmark network),
the useful FLOPs, what each CUDA path executes and moves, and its predicted time on an H100 (and
an A100, for spconv's published figures), forward and backward, float32 and bfloat16.

    python benchmarks/gpu_model.py                     # every network (~3 min on 2 cores)
    python benchmarks/gpu_model.py --networks second   # one
    python benchmarks/gpu_model.py --markdown          # also print docs/gpu.md's tables

The maps are real: SGN's from a forward of the model on `sgn bench`'s synthetic road scene (the
CPU kernels), the backbones' from sgn.sparse's map builders on a ray-cast lidar scene of the
published sensor and voxel size (their convs are not computed: only the maps matter). Per layer
the model counts the pairs, the (64-row tile, offset) pairs with an active pair (rows in map order
and sorted by offset mask, as the implicit GEMM takes them) and the 16-row steps of the weight
gradient, and from them, per path (csrc/conv: implicit GEMM, fused, im2col + cuBLAS):
  executed FLOPs, DRAM bytes and L2 bytes  ->  time = launches x t_launch +
      max(FLOPs / (peak x efficiency), DRAM / (HBM x 0.8), L2 / L2 bandwidth)
with the peak rates of NVIDIA's data sheets (dense, no sparsity) and the efficiencies below,
which are assumptions of this model (stated in the JSON), not measurements. The map builds,
pooling and point scatters get the same treatment (bytes of their gathers and sorts).

Nothing here ran on a GPU: benchmarks/device_check.sh times the same layers and paths when one is
lent, and its JSON sits beside this model's for the comparison. Writes
benchmarks/results/gpu_model.json.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import time
from typing import Any, Iterator

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import sgn.sparse as sp  # noqa: E402
from sgn.sparse import ops  # noqa: E402

# NVIDIA's data sheets (SXM parts, dense tensor-core rates): FLOP/s and bytes/s.
GPUS = {
    "H100-SXM5": dict(fp32=66.9e12, tf32=494.7e12, bf16=989.4e12, hbm=3.35e12, l2_bytes=50e6, sms=132),
    "A100-SXM4-80GB": dict(fp32=19.5e12, tf32=156e12, bf16=312e12, hbm=2.039e12, l2_bytes=40e6, sms=108),
}
# The model's assumptions (fractions of the peaks above; seconds).
ASSUME = dict(
    l2_over_hbm=2.5,        # L2 read bandwidth / HBM bandwidth (not published; microbenchmark ballpark)
    hbm_eff=0.8,            # streaming reads / writes at 80 % of the HBM peak
    random_eff=0.4,         # hash probes and gathers of 32-byte sectors beyond L2
    fma_eff=0.35,           # implicit FMA kernels: 4x4 register tiles, one shared buffer, no async copies
    wmma_eff=0.15,          # implicit WMMA kernels: synchronous loads, one buffer (Hopper's wgmma unused)
    cublas_eff=0.5,         # cuBLAS on the im2col columns: N = Cout is thin
    fused_fwd_rate=1 / 8,   # fused forward: two L1 loads per FMA, load-issue bound at 1/8 of FP32 peak
    fused_wgrad_rate=1 / 12,  # fused weight gradient: three loads per FMA
    launch_s=4e-6,          # per kernel launch (latency and tail of a short kernel)
    blocks_per_sm=2,        # a kernel with fewer blocks than SMs x this runs at that fraction of the rates
    host_layer_s=30e-6,     # host time of a sparse layer (Python, autograd, dispatch), for whole networks
    sort_passes=8,          # a stable radix sort of 64-bit keys with 32-bit values: passes over keys + values
)
BM, BK, GRAD_CHUNK = 64, 16, 512  # csrc/conv/implicit_gemm_cuda.cu, conv_rules.h
MIN_ROWS, SORT_ROWS = 4096, 8192  # csrc/conv/implicit_gemm.h: kImplicitMinRows, kImplicitSortRows
GRAD_BUDGET = 64 << 20
PATHS = ("implicit", "fused", "gemm")
DTYPES = {"fp32": 4, "bf16": 2}


# ----------------------------------------------------------------------------- map statistics

def offset_keys(act: torch.Tensor) -> torch.Tensor:
    """csrc/conv/implicit_gemm.h: row_offset_mask, as int64 keys."""
    n, K = act.shape
    key = torch.zeros(n, dtype=torch.long)
    for k in range(K):
        key |= act[:, k].long() << (k if K <= 64 else k * 64 // K)
    return key


def active_blocks(act: torch.Tensor, rows: int) -> int:
    """(block of `rows` rows, offset) pairs with at least one active pair."""
    n, K = act.shape
    if n == 0:
        return 0
    pad = (-n) % rows
    a = torch.cat([act, act.new_zeros(pad, K)]) if pad else act
    return int(a.view(-1, rows, K).any(1).sum())


def map_stats(nbr: torch.Tensor) -> dict[str, int]:
    act = nbr >= 0
    n, K = act.shape
    sorted_act = act[torch.sort(offset_keys(act), stable=True).indices] if n > BM and K > 1 else act
    return dict(rows=n, K=K, pairs=int(act.sum()), tiles=math.ceil(n / BM), tk_map_order=active_blocks(act, BM),
                tk_sorted=active_blocks(sorted_act, BM), wgrad_steps=active_blocks(act, BK))


class Recorder:
    """Records every sparse conv, map build, pooling and scatter that sgn.sparse runs (through
    sgn.sparse.ops); with compute=False the convs return zeros instead of running (the maps,
    all that the model needs, are built as usual)."""

    def __init__(self, compute: bool):
        self.compute = compute
        self.convs: list[dict[str, Any]] = []
        self.maps: list[dict[str, Any]] = []
        self.pools: list[dict[str, Any]] = []
        self.scatters: list[dict[str, Any]] = []

    @contextlib.contextmanager
    def active(self) -> Iterator["Recorder"]:
        names = ("conv_forward", "subm_map", "conv_map", "pool_forward", "scatter_sum", "scatter_max", "unique_coords")
        orig = {n: getattr(ops, n) for n in names}

        def conv_forward(x, weight, bias, nbr, centre, algo=0, reverse=False, check_map=True):
            K, cin, cout = weight.shape
            row = dict(n_in=x.shape[0], cin=cin, cout=cout, centre=centre, fwd=map_stats(nbr))
            symmetric = nbr.shape[0] == x.shape[0] and centre >= 0
            row["dgrad"] = row["fwd"] if symmetric else map_stats(torch.ops.sgn.invert_map(nbr, x.shape[0]))
            self.convs.append(row)
            if self.compute:
                return orig["conv_forward"](x, weight, bias, nbr, centre, algo, reverse, check_map)
            return torch.zeros(nbr.shape[0], cout, dtype=x.dtype)

        def subm_map(coords, shape, batch, ks, dil):
            nbr = orig["subm_map"](coords, shape, batch, ks, dil)
            self.maps.append(dict(kind="subm", n_in=coords.shape[0], n_out=nbr.shape[0], K=nbr.shape[1]))
            return nbr

        def conv_map(coords, *args):
            out = orig["conv_map"](coords, *args)
            self.maps.append(dict(kind="strided", n_in=coords.shape[0], n_out=out[1].shape[0], K=out[1].shape[1]))
            return out

        def pool_forward(x, nbr, mode, check_map=True):
            self.pools.append(dict(n_out=nbr.shape[0], K=nbr.shape[1], c=x.shape[1], pairs=int((nbr >= 0).sum())))
            return orig["pool_forward"](x, nbr, mode, check_map)

        def scatter(name):
            def fn(src, index, dim_size):
                self.scatters.append(dict(op=name, n=src.shape[0], c=src.shape[1] if src.dim() > 1 else 1,
                                          slots=int(dim_size)))
                return orig[name](src, index, dim_size)
            return fn

        def unique_coords(coords):
            self.scatters.append(dict(op="unique_coords", n=coords.shape[0], c=0, slots=0))
            return orig["unique_coords"](coords)

        patched = dict(conv_forward=conv_forward, subm_map=subm_map, conv_map=conv_map, pool_forward=pool_forward,
                       scatter_sum=scatter("scatter_sum"), scatter_max=scatter("scatter_max"),
                       unique_coords=unique_coords)
        for n, f in patched.items():
            setattr(ops, n, f)
        try:
            yield self
        finally:
            for n, f in orig.items():
                setattr(ops, n, f)


# ----------------------------------------------------------------------------- the cost of one pass

def roofline(gpu: dict, flops: float, peak: float, eff: float, dram: float, l2: float, launches: int,
             blocks: float = 1e9) -> float:
    """Seconds: the launches, then the slowest of compute, DRAM and L2 traffic, each at the fraction
    of the GPU that `blocks` blocks occupy."""
    busy = min(1.0, blocks / (gpu["sms"] * ASSUME["blocks_per_sm"]))
    hbm = gpu["hbm"] * ASSUME["hbm_eff"]
    return launches * ASSUME["launch_s"] + max(flops / (peak * eff), dram / hbm,
                                               l2 / (gpu["hbm"] * ASSUME["l2_over_hbm"])) / busy


def implicit_pass(st: dict, n_in: int, cin: int, cout: int, e: int, gpu: dict, weight_grad: bool) -> dict:
    tc = e == 2
    peak, eff = (gpu["bf16"], ASSUME["wmma_eff"]) if tc else (gpu["fp32"], ASSUME["fma_eff"])
    K, n = st["K"], st["rows"]
    if not weight_grad:
        bn = (32 if cout <= 32 else 64) if tc else (16 if cout <= 16 else 32 if cout <= 32 else 64)
        ct, sort = math.ceil(cout / bn), n >= SORT_ROWS and K > 1
        A = st["tk_sorted"] if sort else st["tk_map_order"]
        flops = 2 * A * BM * math.ceil(cin / BK) * BK * bn * ct
        l2 = ct * (A * BM * cin * e + A * cin * bn * e + st["tiles"] * BM * K * 4 + A * BM * 4)
        dram = n_in * cin * e + n * K * 4 + n * cout * e + K * cin * cout * e
        if sort:
            dram += n * K * 4 + ASSUME["sort_passes"] * n * 12 * 2
        launches = 1 + (5 if sort else 0)
        blocks = st["tiles"] * ct
    else:
        bm = 64 if tc else 32
        it, ct = math.ceil(cin / bm), math.ceil(cout / bm)
        S = st["wgrad_steps"]
        flops = 2 * S * BK * it * bm * ct * bm
        l2 = S * BK * (cin * ct + cout * it) * e + math.ceil(n / BK) * K * BK * 4 * it * ct
        rows = GRAD_CHUNK
        while rows < n and math.ceil(n / rows) * K * cin * cout * 4 > GRAD_BUDGET:
            rows *= 2
        partial = math.ceil(n / rows) * K * cin * cout * 4
        dram = n_in * cin * e + n * cout * e + n * K * 4 + 2 * partial + K * cin * cout * e
        launches = 2
        blocks = it * ct * K * math.ceil(n / rows)
    if n_in * cin * e > gpu["l2_bytes"] / 2:  # the gathered rows do not stay in L2
        dram += l2
    return dict(flops=flops, dram=dram, l2=l2, s=roofline(gpu, flops, peak, eff, dram, l2, launches, blocks))


def fused_pass(st: dict, n_in: int, cin: int, cout: int, e: int, gpu: dict, weight_grad: bool) -> dict:
    K, n, P = st["K"], st["rows"], st["pairs"]
    flops = 2 * P * cin * cout
    rate = ASSUME["fused_wgrad_rate"] if weight_grad else ASSUME["fused_fwd_rate"]
    dram = n_in * cin * e + n * cout * e + n * K * 4 + K * cin * cout * e
    if weight_grad:
        dram += 2 * math.ceil(n / GRAD_CHUNK) * K * cin * cout * 4
    l2 = P * cin * e + n * K * 4 * (cin * K if weight_grad else cout)
    blocks = (math.ceil(n / GRAD_CHUNK) * K * cin * cout if weight_grad else n * cout) / 256
    return dict(flops=flops, dram=dram, l2=l2,
                s=roofline(gpu, flops, gpu["fp32"], rate, dram, l2, 2 if weight_grad else 1, blocks))


def gemm_pass(st: dict, n_in: int, cin: int, cout: int, e: int, gpu: dict, weight_grad: bool, plain: bool) -> dict:
    K, n = st["K"], st["rows"]
    tc = e == 2
    peak = gpu["bf16"] if tc else gpu["fp32"]
    flops = 2 * n * K * cin * cout
    col = 0 if plain else n * K * cin * e
    dram = n_in * cin * e + n * cout * e + 2 * col + K * cin * cout * (4 if weight_grad else e)
    chunks = 1 if plain else max(1, math.ceil(col / (64 << 20)))
    l2 = st["pairs"] * cin * e
    # cuBLAS's tiles: 128 x 128 of the output (the weight gradient's output is [K * Cin, Cout])
    blocks = (math.ceil(K * cin / 128) if weight_grad else math.ceil(n / 128)) * math.ceil(cout / 128)
    if weight_grad:
        blocks *= 4  # split-K over the rows
    return dict(flops=flops, dram=dram, l2=l2,
                s=roofline(gpu, flops, peak, ASSUME["cublas_eff"], dram, l2, 2 * chunks, blocks))


def auto_path(n_out: int, cin: int, cout: int, K: int, centre: int, sixteen_bit: bool) -> str:
    """csrc/conv/implicit_gemm.h: cuda_conv_path for algo 0 (GPUs with tensor cores)."""
    if K == 1 and centre == 0:
        return "gemm"
    if min(cin, cout) >= 8 and K <= 1024:
        return "implicit" if sixteen_bit or n_out >= MIN_ROWS else "fused"
    return "fused" if cin <= 32 and cout <= 32 else "gemm"


def before_path(n_out: int, cin: int, cout: int, K: int, centre: int) -> str:
    """What auto picked before the implicit GEMM (the fused kernel up to 32 channels, else im2col)."""
    return "fused" if cin <= 32 and cout <= 32 else "gemm"


def conv_costs(row: dict, gpu: dict) -> dict:
    """Per path and dtype: forward, input gradient, weight gradient (seconds, FLOPs, bytes)."""
    cin, cout, n_in = row["cin"], row["cout"], row["n_in"]
    plain = row["fwd"]["K"] == 1 and row["centre"] == 0
    out = {}
    for dt, e in DTYPES.items():
        out[dt] = {}
        for path in PATHS:
            f = dict(implicit=implicit_pass, fused=fused_pass)
            if path == "gemm":
                fwd = gemm_pass(row["fwd"], n_in, cin, cout, e, gpu, False, plain)
                dg = gemm_pass(row["dgrad"], row["fwd"]["rows"], cout, cin, e, gpu, False, plain)
                wg = gemm_pass(row["fwd"], n_in, cin, cout, e, gpu, True, plain)
            else:
                fwd = f[path](row["fwd"], n_in, cin, cout, e, gpu, False)
                dg = f[path](row["dgrad"], row["fwd"]["rows"], cout, cin, e, gpu, False)
                wg = f[path](row["fwd"], n_in, cin, cout, e, gpu, True)
            out[dt][path] = dict(fwd_us=1e6 * fwd["s"], bwd_us=1e6 * (dg["s"] + wg["s"]),
                                 fwd_flops=fwd["flops"], fwd_dram=fwd["dram"], fwd_l2=fwd["l2"],
                                 bwd_flops=dg["flops"] + wg["flops"], bwd_dram=dg["dram"] + wg["dram"])
    return out


def other_costs(rec: Recorder, gpu: dict, e: int) -> dict:
    """Seconds of the map builds, pooling and scatters (forward) by their bytes."""
    rnd = gpu["hbm"] * ASSUME["random_eff"]
    hbm = gpu["hbm"] * ASSUME["hbm_eff"]
    maps = sum(4 * ASSUME["launch_s"] + (m["n_in"] * 64 + m["n_in"] * m["K"] * 64) / rnd + m["n_out"] * m["K"] * 4 / hbm
               for m in rec.maps)
    pools = sum(ASSUME["launch_s"] + p["pairs"] * p["c"] * e / rnd + p["n_out"] * p["c"] * e / hbm for p in rec.pools)
    scat = 0.0
    for s in rec.scatters:
        # scatter_cuda.cu sorts 32-bit keys (half the passes) when the slots fit
        passes = ASSUME["sort_passes"] // (2 if s["op"] != "unique_coords" and s["slots"] < 2**31 else 1)
        sort = passes * s["n"] * 12 * 2 / hbm + 4 * ASSUME["launch_s"]
        scat += sort + (s["n"] * s["c"] * e) / rnd + s["slots"] * s["c"] * e / hbm
    return dict(map_build_us=1e6 * maps, pool_us=1e6 * pools, scatter_us=1e6 * scat)


# ----------------------------------------------------------------------------- scenes and networks

def lidar_scene(voxel, lo, hi, beams, azimuths, elev, seed, boxes=80, front_only=False, sweeps=1) -> torch.Tensor:
    """A spinning lidar 1.73 m above a ground plane among box obstacles (cars, walls, poles), ray-cast
    and voxelized: coords [N, 4] (batch 0, x, y, z) int32 of the voxel grid [lo, hi) / voxel."""
    g = torch.Generator().manual_seed(seed)
    h = 1.73
    el = torch.deg2rad(torch.linspace(elev[0], elev[1], beams, dtype=torch.float64))
    pts = []
    for s in range(sweeps):  # sweeps: the sensor moved forward 0.5 m each
        az = torch.linspace(-math.pi, math.pi, azimuths + 1, dtype=torch.float64)[:-1] + s * 1e-3
        e_, a_ = torch.meshgrid(el, az, indexing="ij")
        d = torch.stack([e_.cos() * a_.cos(), e_.cos() * a_.sin(), e_.sin()], -1).view(-1, 3)
        t = torch.full((d.shape[0],), 80.0, dtype=torch.float64)
        down = d[:, 2] < -1e-6
        t[down] = torch.minimum(t[down], -h / d[down, 2])
        c = (torch.rand(boxes, 3, generator=g, dtype=torch.float64) - 0.5) * torch.tensor([80.0, 80.0, 0.0])
        size = torch.rand(boxes, 3, generator=g, dtype=torch.float64) * torch.tensor([4.0, 4.0, 2.5]) + torch.tensor(
            [0.5, 0.5, 1.0])
        c[:, 2] = -h + size[:, 2] / 2
        c[:, 0] -= s * 0.5
        lo_b, hi_b = c - size / 2, c + size / 2
        inv = 1.0 / torch.where(d.abs() < 1e-9, torch.full_like(d, 1e-9), d)
        t0 = (lo_b[None] - 0) * inv[:, None]
        t1 = (hi_b[None] - 0) * inv[:, None]
        tn = torch.minimum(t0, t1).amax(-1)
        tf = torch.maximum(t0, t1).amin(-1)
        hit = (tn <= tf) & (tn > 0.5)
        tb = torch.where(hit, tn, torch.full_like(tn, 1e9)).amin(1)
        t = torch.minimum(t, tb)
        p = d * t[:, None]
        p = p[t < 79.9]
        p[:, 0] += s * 0.5
        pts.append(p)
    p = torch.cat(pts)
    p[:, 2] += 0.0  # the sensor at z = 0, the ground at -1.73
    if front_only:
        p = p[(p[:, 0] > 0) & (p[:, 1].abs() < p[:, 0])]
    lo_t, v = torch.tensor(lo, dtype=torch.float64), torch.tensor(voxel, dtype=torch.float64)
    idx = ((p - lo_t) / v).floor().long()
    shape = [int(round((b - a) / s)) for a, b, s in zip(lo, hi, voxel)]
    inside = ((idx >= 0) & (idx < torch.tensor(shape))).all(1)
    idx = torch.unique(idx[inside], dim=0)
    return torch.cat([torch.zeros(idx.shape[0], 1, dtype=torch.long), idx], 1).int().contiguous(), shape


def run_backbone(layers, coords, shape, cin: int) -> Recorder:
    """Builds the maps of `layers` (a callable of a SparseTensor) on the scene, convs not computed."""
    rec = Recorder(compute=False)
    x = sp.SparseTensor(torch.zeros(coords.shape[0], cin), coords, shape, 1, check=False)
    with torch.no_grad(), rec.active():
        layers(x)
    return rec


def seq(*mods):
    def run(x):
        for m in mods:
            x = m(x)
        return x
    return run


def second_backbone():
    """SECOND's VoxelBackBone8x (KITTI, front camera's field of view, 0.05 x 0.05 x 0.1 m)."""
    S, C = sp.SubMConv3d, sp.SparseConv3d
    return seq(S(4, 16, 3, indice_key="s1"), S(16, 16, 3, indice_key="s1"),
               C(16, 32, 3, 2, 1, indice_key="d2"), S(32, 32, 3, indice_key="s2"), S(32, 32, 3, indice_key="s2"),
               C(32, 64, 3, 2, 1, indice_key="d3"), S(64, 64, 3, indice_key="s3"), S(64, 64, 3, indice_key="s3"),
               C(64, 64, 3, 2, (1, 1, 0), indice_key="d4"), S(64, 64, 3, indice_key="s4"), S(64, 64, 3, indice_key="s4"),
               C(64, 128, (1, 1, 3), (1, 1, 2), 0, indice_key="out")), 4


def centerpoint_backbone():
    """CenterPoint's VoxelResBackBone8x (nuScenes, 10 sweeps, 0.075 x 0.075 x 0.2 m): residual
    blocks of two submanifold convs, 2 / 2 / 2 / 2 per stage."""
    S, C = sp.SubMConv3d, sp.SparseConv3d

    def res(c, key, n=2):
        return [S(c, c, 3, indice_key=key) for _ in range(2 * n)]
    return seq(S(5, 16, 3, indice_key="s1"), *res(16, "s1"),
               C(16, 32, 3, 2, 1, indice_key="d2"), *res(32, "s2"),
               C(32, 64, 3, 2, 1, indice_key="d3"), *res(64, "s3"),
               C(64, 128, 3, 2, (1, 1, 0), indice_key="d4"), *res(128, "s4"),
               C(128, 128, (1, 1, 3), (1, 1, 2), 0, indice_key="out")), 5


def unet_backbone():
    """A MinkUNet18-style U-Net (SemanticKITTI, 0.05 m): stem 32, encoder 32 / 64 / 128 / 256 (k2 s2
    down, two 3x3x3 convs a stage), decoder 256 / 128 / 96 / 96 (inverse convs back to each stage's
    sites, skip features concatenated, two 3x3x3 convs), as in SPVCNN / MinkUNet."""
    S, C, I = sp.SubMConv3d, sp.SparseConv3d, sp.SparseInverseConv3d
    enc, dec = [32, 64, 128, 256], [256, 128, 96, 96]

    def run(x):
        x = S(4, 32, 3, indice_key="s0")(x)
        x = S(32, 32, 3, indice_key="s0")(x)
        skips, c = [x], 32
        for i, ce in enumerate(enc):
            x = C(c, c, 2, 2, indice_key=f"d{i}")(x)
            x = S(c, ce, 3, indice_key=f"s{i + 1}")(x)
            x = S(ce, ce, 3, indice_key=f"s{i + 1}")(x)
            skips.append(x)
            c = ce
        skips.pop()
        for i, cd in enumerate(dec):
            x = I(c, cd, 2, indice_key=f"d{len(enc) - 1 - i}")(x)
            skip = skips.pop()
            x = x.replace_features(torch.cat([x.features, skip.features], 1))
            x = S(cd + skip.features.shape[1], cd, 3, indice_key=f"s{len(enc) - 1 - i}")(x)
            x = S(cd, cd, 3, indice_key=f"s{len(enc) - 1 - i}")(x)
            c = cd
        return x
    return run, 4


def spconv_benchmark_net():
    """spconv's benchmark network (spconv/benchmark/basic.py): submanifold pairs 3->64->64, 64->96->96,
    ..., 224->256->256 with 2x2x2 max pooling between, on ~120k voxels; its published forward (f16)
    is 12.4 ms on an A100 and its backward 12.2 ms (docs/BENCHMARK.md, implicit GEMM)."""
    S, P = sp.SubMConv3d, sp.SparseMaxPool3d
    chans = [64, 96, 128, 160, 192, 224, 256]
    mods, c = [], 3
    for i, ch in enumerate(chans):
        mods += [S(c, ch, 3, bias=False, indice_key=f"c{i}"), S(ch, ch, 3, bias=False, indice_key=f"c{i}")]
        if i + 1 < len(chans):
            mods.append(P(2, 2))
        c = ch
    return seq(*mods), 3


BACKBONES = {
    # name: (builder, scene: voxel size, lo, hi, beams, azimuths, elevation range, front only, sweeps)
    "second": (second_backbone, ((0.05, 0.05, 0.1), (0.0, -40.0, -3.0), (70.4, 40.0, 1.0), 64, 2048, (-24.8, 2.0), True, 1)),
    "centerpoint": (centerpoint_backbone, ((0.075, 0.075, 0.2), (-54.0, -54.0, -5.0), (54.0, 54.0, 3.0), 32, 1084,
                                           (-30.0, 10.0), False, 10)),
    "unet": (unet_backbone, ((0.05, 0.05, 0.05), (-51.2, -51.2, -4.0), (51.2, 51.2, 2.4), 64, 2048, (-24.8, 2.0), False, 1)),
    "spconv_bench": (spconv_benchmark_net, ((0.05, 0.05, 0.05), (-51.2, -51.2, -4.0), (51.2, 51.2, 2.4), 64, 2048,
                                            (-24.8, 2.0), False, 2)),
}


def run_sgn(config: str) -> tuple[Recorder, dict]:
    """SGN's sparse layers on `sgn bench`'s input at the config's real sizes (computed: the seeds
    come from the SVPN's values)."""
    from sgn.configs import load_config
    from sgn.engine.profiling import calibrate_seeds, synthetic_inputs
    from sgn.models import build_model

    cfg = load_config(config)
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    batch = synthetic_inputs(cfg, torch.device("cpu"))
    calibrate_seeds(model, batch, 0.10)
    rec = Recorder(compute=True)
    with torch.no_grad(), rec.active():
        model(batch)
    return rec, dict(points=int(batch["points"].shape[0]), grid=list(cfg["data"]["grid_size"]))


# ----------------------------------------------------------------------------- the report

def network_report(name: str, rec: Recorder, scene: dict) -> dict:
    layers = []
    for i, row in enumerate(rec.convs):
        st = row["fwd"]
        entry = dict(layer=i, n_in=row["n_in"], n_out=st["rows"], K=st["K"], cin=row["cin"], cout=row["cout"],
                     pairs=st["pairs"], occupancy=st["pairs"] / max(1, st["rows"] * st["K"]),
                     tiles_active_map_order=st["tk_map_order"] / max(1, st["tiles"] * st["K"]),
                     tiles_active_sorted=st["tk_sorted"] / max(1, st["tiles"] * st["K"]),
                     useful_fwd_flops=2 * st["pairs"] * row["cin"] * row["cout"],
                     auto={dt: auto_path(st["rows"], row["cin"], row["cout"], st["K"], row["centre"], e == 2)
                           for dt, e in DTYPES.items()},
                     before=before_path(st["rows"], row["cin"], row["cout"], st["K"], row["centre"]),
                     gpus={g: conv_costs(row, spec) for g, spec in GPUS.items()})
        layers.append(entry)
    totals = {}
    for g, spec in GPUS.items():
        totals[g] = {}
        for dt, e in DTYPES.items():
            t: dict[str, float] = {}
            for path in PATHS + ("auto", "before", "best"):
                fwd = bwd = 0.0
                for lay in layers:
                    costs = lay["gpus"][g][dt]
                    if path in PATHS:
                        c = costs[path]
                    elif path == "best":
                        c = min(costs.values(), key=lambda v: v["fwd_us"] + v["bwd_us"])
                    elif path == "auto":
                        c = costs[lay["auto"][dt]]
                    else:
                        c = costs[lay[path]]
                    fwd, bwd = fwd + c["fwd_us"], bwd + c["bwd_us"]
                t[f"{path}_fwd_ms"], t[f"{path}_fwd_bwd_ms"] = fwd / 1e3, (fwd + bwd) / 1e3
            t.update({k.replace("_us", "_ms"): v / 1e3 for k, v in other_costs(rec, spec, e).items()})
            t["host_ms"] = 1e3 * ASSUME["host_layer_s"] * (len(layers) + len(rec.pools))
            totals[g][dt] = t
    useful = sum(lay["useful_fwd_flops"] for lay in layers)
    return dict(network=name, scene=scene, convs=len(layers), useful_fwd_gflop=useful / 1e9,
                sites=rec.convs[0]["n_in"] if rec.convs else 0, maps=rec.maps, pools=len(rec.pools),
                scatters=rec.scatters, totals=totals, layers=layers)


def markdown(report: dict) -> str:
    g = "H100-SXM5"
    out = ["| network | sparse convs | sites (input) | useful GFLOP (fwd) | dtype | implicit fwd / fwd+bwd ms | "
           "fused | im2col GEMM | auto (before) | auto (now) | maps + pools + scatters ms |",
           "|---|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|"]
    for net in report["networks"]:
        for dt in DTYPES:
            t = net["totals"][g][dt]
            pair = lambda p: f"{t[p + '_fwd_ms']:.2f} / {t[p + '_fwd_bwd_ms']:.2f}"  # noqa: E731
            other = t["map_build_ms"] + t["pool_ms"] + t["scatter_ms"]
            out.append(f"| {net['network']} | {net['convs']} | {net['sites']} | {net['useful_fwd_gflop']:.1f} | {dt} | "
                       f"{pair('implicit')} | {pair('fused')} | {pair('gemm')} | {pair('before')} | {pair('auto')} | "
                       f"{other:.2f} |")
    return "\n".join(out)


def layer_markdown(net: dict) -> str:
    g = "H100-SXM5"
    out = [f"| # | rows | K | Cin->Cout | occupancy | active (tile, offset): map order / sorted | useful MFLOP | "
           "fp32 µs implicit / fused / GEMM (fwd) | bf16 µs implicit / GEMM (fwd) | auto fp32 / bf16 |",
           "|---:|---:|---:|---|---:|---|---:|---|---|---|"]
    for lay in net["layers"]:
        c32, c16 = lay["gpus"][g]["fp32"], lay["gpus"][g]["bf16"]
        out.append(f"| {lay['layer']} | {lay['n_out']} | {lay['K']} | {lay['cin']}->{lay['cout']} | "
                   f"{lay['occupancy']:.2f} | {lay['tiles_active_map_order']:.2f} / {lay['tiles_active_sorted']:.2f} | "
                   f"{lay['useful_fwd_flops'] / 1e6:.0f} | {c32['implicit']['fwd_us']:.0f} / {c32['fused']['fwd_us']:.0f} / "
                   f"{c32['gemm']['fwd_us']:.0f} | {c16['implicit']['fwd_us']:.0f} / {c16['gemm']['fwd_us']:.0f} | "
                   f"{lay['auto']['fp32']} / {lay['auto']['bf16']} |")
    return "\n".join(out)


def spconv_ratio(report: dict) -> dict | None:
    """spconv's benchmark network: our predicted forward / backward (the convs on auto's paths, the
    map builds and pools, each layer's host time) against spconv's published A100 figures."""
    net = next((n for n in report["networks"] if n["network"] == "spconv_bench"), None)
    if net is None:
        return None
    out = {}
    for g in GPUS:
        t = net["totals"][g]["bf16"]  # fp16 runs the same kernels at the same rates
        kernels = t["auto_fwd_ms"] + t["map_build_ms"] + t["pool_ms"]
        out[g] = dict(fwd_kernels_ms=kernels, fwd_ms=kernels + t["host_ms"],
                      bwd_ms=t["auto_fwd_bwd_ms"] - t["auto_fwd_ms"] + t["host_ms"])
    a100 = out["A100-SXM4-80GB"]
    out["spconv_published_a100_f16"] = dict(fwd_ms=12.4, bwd_ms=12.2, source="spconv docs/BENCHMARK.md, implicit GEMM")
    out["predicted_over_spconv_a100"] = dict(fwd=a100["fwd_ms"] / 12.4, bwd=a100["bwd_ms"] / 12.2)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--networks", nargs="*", default=["sgn_l", "sgn_s", *BACKBONES])
    ap.add_argument("--out", default="benchmarks/results/gpu_model.json")
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(max(1, torch.get_num_threads()))
    report: dict[str, Any] = dict(gpus=GPUS, assumptions=ASSUME, tile=dict(rows=BM, k_step=BK), networks=[])
    for name in args.networks:
        t0 = time.perf_counter()
        if name in ("sgn_l", "sgn_s"):
            rec, scene = run_sgn(f"{name}_semantickitti")
        else:
            build, (voxel, lo, hi, beams, az, elev, front, sweeps) = BACKBONES[name]
            coords, shape = lidar_scene(voxel, lo, hi, beams, az, elev, seed=1, front_only=front, sweeps=sweeps)
            layers, cin = build()
            rec = run_backbone(layers, coords, shape, cin)
            scene = dict(voxel=voxel, grid=shape, voxels=int(coords.shape[0]), beams=beams, sweeps=sweeps)
        report["networks"].append(network_report(name, rec, scene))
        print(f"{name}: {len(rec.convs)} convs in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    report["spconv"] = spconv_ratio(report)
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(report, f, indent=1)
    print(markdown(report))
    if args.markdown:
        for net in report["networks"]:
            if net["network"] in ("sgn_l", "sgn_s"):
                print(f"\n{net['network']}\n\n" + layer_markdown(net))
    if report["spconv"]:
        print("\nspconv's benchmark network:", json.dumps(report["spconv"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
