"""Hard voxelisation of point clouds: the points of each voxel, up to a cap, and the voxel of each point.

>>> v = voxelize(points, voxel_size=(0.05, 0.05, 0.1), point_range=(0, -40, -3, 70.4, 40, 1),
...              max_points_per_voxel=5, max_voxels=40000)
>>> v.voxels.shape, v.coords.shape        # [M, 5, C], [M, 3] int32 (x, y, z)
>>> mean = v.voxels.sum(1) / v.num_points[:, None]   # one feature row per voxel

Voxels are numbered by their first point and keep their points in input order (the first
``max_points_per_voxel``); voxels past ``max_voxels`` (counted in that order) are dropped, as are
points outside ``point_range`` (a point on the upper bound included). The voxel of a point is
``floor((p - range_min) / voxel_size)`` per axis, in the points' precision, with ``voxel_size``
and the range rounded to float32 and the grid's size ``round((max - min) / voxel_size)`` in
float32: spconv 2.x's arithmetic, so both give the same voxels (``sgn.compat.spconv``'s
generators are this op). Deterministic on both devices, for any thread count.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Optional, Sequence

import numpy as np
import torch

from sgn.sparse import ops


class Voxelization(NamedTuple):
    """What :func:`voxelize` returns (M voxels of N points)."""

    voxels: torch.Tensor       #: ``[M, max_points_per_voxel, C]``: each voxel's points, zero (or the mean) after them
    coords: torch.Tensor       #: ``[M, D]`` int32 voxel coordinates, in ``axes_order``
    num_points: torch.Tensor   #: ``[M]`` int32: points stored in each voxel (at most ``max_points_per_voxel``)
    point_voxel: torch.Tensor  #: ``[N]`` int64: each point's voxel, -1 for points outside or in a dropped voxel


def _f32(v: float) -> float:
    """``v`` rounded to float32, as a Python float."""
    return float(np.float32(v))


def grid_shape(voxel_size: Sequence[float], point_range: Sequence[float]) -> list[int]:
    """The grid of ``point_range`` (``(min_0 .. min_{D-1}, max_0 .. max_{D-1})``) in voxels of
    ``voxel_size`` (D entries), per axis ``round((max - min) / size)`` in float32, halves away
    from zero (spconv's rule)."""
    d = len(voxel_size)
    if d < 1 or d > 4 or len(point_range) != 2 * d:
        raise ValueError(f"voxelize: voxel_size needs 1 to 4 entries and point_range twice as many "
                         f"(mins, then maxes), got {len(voxel_size)} and {len(point_range)}")
    shape = []
    with np.errstate(all="ignore"):
        for j in range(d):
            lo, hi, size = np.float32(point_range[j]), np.float32(point_range[d + j]), np.float32(voxel_size[j])
            if not (math.isfinite(size) and size > 0):
                raise ValueError(f"voxelize: voxel_size[{j}] must be > 0, got {voxel_size[j]}")
            cells = float((hi - lo) / size)  # float32 arithmetic
            if not (math.isfinite(cells) and cells >= 0.5):
                raise ValueError(f"voxelize: point_range axis {j} ({point_range[j]} .. {point_range[d + j]}) holds "
                                 f"no voxel of size {voxel_size[j]}")
            shape.append(int(math.floor(cells + 0.5)))
    return shape


def voxelize(points: torch.Tensor, voxel_size: Sequence[float], point_range: Sequence[float],
             max_points_per_voxel: int, max_voxels: Optional[int] = None, *, empty_mean: bool = False,
             axes_order: str = "xyz", voxel_dtype: Optional[torch.dtype] = None) -> Voxelization:
    """Hard voxelisation of ``points [N, C]`` (float32 or float64; columns 0 .. D-1 are the
    coordinates, in ``x, y, z[, t]`` order).

    Args:
        voxel_size: D sizes, in the points' column order.
        point_range: ``(min_0, .., min_{D-1}, max_0, .., max_{D-1})`` (mmdet3d / OpenPCDet's
            ``point_cloud_range``); points outside, or on a max, are dropped.
        max_points_per_voxel: the points a voxel keeps (the first ones, in input order).
        max_voxels: the voxels kept (the first ones, by first point); None: all.
        empty_mean: fill a voxel's unused slots with the mean of its points (else zeros).
        axes_order: ``"xyz"``: ``coords`` in the points' column order (sgn.sparse's
            ``(b, x, y, z)`` layout after a batch column); ``"zyx"``: reversed (spconv's, OpenPCDet's).
        voxel_dtype: the dtype of ``voxels`` (default: the points').
    """
    if not isinstance(points, torch.Tensor) or points.dim() != 2:
        raise ValueError(f"voxelize: points must be a [N, C] tensor, got {getattr(points, 'shape', type(points))}")
    if points.dtype not in (torch.float32, torch.float64):
        raise ValueError(f"voxelize: points must be float32 or float64, got {points.dtype} (use points.float())")
    d = len(voxel_size)
    shape = grid_shape(voxel_size, point_range)
    if points.shape[1] < d:
        raise ValueError(f"voxelize: points [N, {points.shape[1]}] have fewer columns than the {d} axes of voxel_size")
    if axes_order not in ("xyz", "zyx"):
        raise ValueError(f"voxelize: axes_order must be 'xyz' or 'zyx', got {axes_order!r}")
    if max_points_per_voxel < 1:
        raise ValueError(f"voxelize: max_points_per_voxel must be >= 1, got {max_points_per_voxel}")
    if max_voxels is not None and max_voxels < 0:
        raise ValueError(f"voxelize: max_voxels must be >= 0 or None, got {max_voxels}")
    axes = list(range(d)) if axes_order == "xyz" else list(range(d - 1, -1, -1))
    res = ops.voxelize(points, [_f32(voxel_size[j]) for j in axes], [_f32(point_range[j]) for j in axes],
                       [shape[j] for j in axes], axes, points.shape[0] if max_voxels is None else int(max_voxels),
                       int(max_points_per_voxel), empty_mean, voxel_dtype)
    return Voxelization(*res)
