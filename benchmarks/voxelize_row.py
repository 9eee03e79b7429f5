"""The sparse benchmark's voxelisation row: spconv 2.3.8's CPU point-to-voxel generator against
sgn's (the same ``Point2VoxelCPU3d`` call through ``sgn.compat.spconv``, and the native
``sgn.sparse.voxelize``) on a KITTI-size lidar scan (120000 points, OpenPCDet's KITTI settings:
0.05 x 0.05 x 0.1 m voxels, at most 5 points per voxel, 16000 / 40000 voxels for training /
testing), alternating the three in each round; medians of the rounds' medians."""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

from sgn.compat.cumm import tensorview as our_tv
from sgn.compat.spconv import utils as our_utils
from sgn.sparse.voxelize import voxelize

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # the repository: its test scenes
from tests.compat.voxel_cases import KITTI_RANGE, KITTI_VSIZE, lidar_scan  # noqa: E402


def _median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def voxelize_rows(rounds: int = 5, repeats: int = 15) -> list[dict]:
    """One row per ``max_num_voxels`` (16000, 40000); spconv's columns when it is installed."""
    try:
        from cumm import tensorview as tv
        import spconv.utils as their_utils
    except ImportError:
        tv = their_utils = None
    pts = lidar_scan().numpy()
    tpts = torch.from_numpy(pts)
    rows = []
    for max_voxels in (16000, 40000):
        ours = our_utils.Point2VoxelCPU3d(KITTI_VSIZE, KITTI_RANGE, 4, max_voxels, 5)
        theirs = None if their_utils is None else their_utils.Point2VoxelCPU3d(KITTI_VSIZE, KITTI_RANGE, 4,
                                                                               max_voxels, 5)
        calls = {"compat": lambda: [t.numpy() for t in ours.point_to_voxel(our_tv.from_numpy(pts))],
                 "native": lambda: voxelize(tpts, KITTI_VSIZE, KITTI_RANGE, 5, max_voxels, axes_order="zyx")}
        if theirs is not None:
            calls["spconv"] = lambda: [t.numpy() for t in theirs.point_to_voxel(tv.from_numpy(pts))]
            same = all(np.array_equal(a, b) for a, b in zip(calls["compat"](), calls["spconv"]()))
        times = {k: [] for k in calls}
        for _ in range(rounds):
            for k, fn in calls.items():
                fn()  # warm
                times[k].append(_median_ms(fn, repeats))
        row = {"case": f"point-to-voxel, {pts.shape[0]} points, max {max_voxels} voxels x 5 points",
               "voxels": int(ours.point_to_voxel(our_tv.from_numpy(pts))[0].shape[0]),
               **{f"{k}_ms": statistics.median(v) for k, v in times.items()},
               **{f"{k}_rounds_ms": v for k, v in times.items()}}
        if theirs is not None:
            row["equal_to_spconv"] = same
            row["spconv_over_compat"] = row["spconv_ms"] / row["compat_ms"]
            row["spconv_over_native"] = row["spconv_ms"] / row["native_ms"]
        rows.append(row)
    return rows


def print_rows(rows: list[dict]) -> None:
    print("\nvoxelisation (one thread; spconv's Point2VoxelCPU3d against sgn.compat's and the native op):")
    print(f"| {'case':62} | voxels | spconv ms | compat ms | native ms | spconv/compat | spconv/native |")
    for r in rows:
        sp = r.get("spconv_ms")
        print(f"| {r['case']:62} | {r['voxels']:6} | {sp if sp is None else f'{sp:9.2f}'} | {r['compat_ms']:9.2f} "
              f"| {r['native_ms']:9.2f} | {r.get('spconv_over_compat', float('nan')):12.2f}x "
              f"| {r.get('spconv_over_native', float('nan')):12.2f}x |")
