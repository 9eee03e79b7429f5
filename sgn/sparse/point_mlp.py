"""The SVPN's point voxeliser in one pass (SPEC §6.3): points -> their voxels and, per voxel, the
mean of a point MLP (``Linear(9 -> C) - LayerNorm - ReLU``) over its points.

``point_mlp_voxelize`` runs the extension's ``point_mlp_voxelize`` kernel where nothing needs a
gradient (inference: no grad, or frozen weights) on float32 CPU tensors: one pass over the
points for their voxels, then each voxel's points (in point order) through the MLP, summed,
without the op-by-op form's ``[P, 9]`` and ``[P, C]`` temporaries (P = 2.26M pseudo points on
SGN-L; the op-by-op form spends most of the SVPN's time there). Its voxels are the op-by-op
form's bit for bit, and so are the voxel means and corners it feeds the MLP (the same float32
operations in the same order); the MLP's sums round in their own order (within float32 noise
of torch's ``addmm`` / ``layer_norm``: 1e-6 of the features' scale on SGN-L). Training, other devices and dtypes run the op-by-op form, whose
gradients are the model's.
"""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F

from sgn.sparse import ops
from sgn.sparse.scatter import scatter_mean, unique_coords


def point_mlp_voxelize(points: torch.Tensor, points_batch: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor,
                       grid_size: Sequence[int], batch_size: int, voxel_size: float, box_eps: float,
                       weight: torch.Tensor, bias: torch.Tensor, norm_weight: torch.Tensor, norm_bias: torch.Tensor,
                       eps: float = 1e-5) -> tuple[torch.Tensor, torch.Tensor]:
    """points ``[P, 3]``, points_batch ``[P]`` -> (voxel coords ``[N_v, 4]`` int32 (b, x, y, z) sorted,
    voxel features ``[N_v, C]``).

    A point is kept when strictly inside ``(lower + box_eps, upper - box_eps)`` (``[3]`` float32
    tensors); its voxel is ``floor(grid_size * (p - lower) / (upper - lower))``, clamped to the
    grid. A voxel's feature is the mean over its points of ``relu(layer_norm(linear(f)))``, ``f`` the
    point, its offset from the mean of the voxel's points and from the voxel's corner ``lower +
    voxel * voxel_size``; ``weight [C, 9]`` / ``bias [C]`` are the Linear's, ``norm_weight`` /
    ``norm_bias [C]`` and ``eps`` the LayerNorm's."""
    params = (weight, bias, norm_weight, norm_bias)
    grid_size = [int(g) for g in grid_size]
    needs_grad = torch.is_grad_enabled() and any(t.requires_grad for t in params)
    if (not needs_grad and points.dtype == torch.float32 and all(t.dtype == torch.float32 for t in params)
            and not torch.is_autocast_enabled(points.device.type)):
        return ops.point_mlp_voxelize(points.contiguous(), points_batch.long().contiguous(), lower.contiguous(),
                                      upper.contiguous(), grid_size, int(batch_size), float(voxel_size),
                                      float(box_eps), *(t.contiguous() for t in params), float(eps))
    return point_mlp_voxelize_ops(points, points_batch, lower, upper, grid_size, voxel_size, box_eps, *params, eps)


def point_mlp_voxelize_ops(points, points_batch, lower, upper, grid_size, voxel_size, box_eps, weight, bias,
                           norm_weight, norm_bias, eps):
    """The op-by-op form of :func:`point_mlp_voxelize` (differentiable; any device)."""
    dims = torch.tensor(grid_size, dtype=points.dtype, device=points.device)
    keep = ((points > lower + box_eps) & (points < upper - box_eps)).all(1)
    p = points[keep]
    b = points_batch[keep].long()
    idx = torch.floor(dims * (p - lower) / (upper - lower)).long()
    idx = torch.minimum(idx.clamp_min(0), dims.long() - 1)
    coords = torch.cat([b[:, None], idx], 1).int()
    uniq, inverse, _ = unique_coords(coords)
    n_vox = uniq.shape[0]
    centre = scatter_mean(p, inverse, n_vox)
    corner = lower + idx.to(p.dtype) * voxel_size
    h = F.layer_norm(F.linear(torch.cat([p, p - centre[inverse], p - corner], 1), weight, bias),
                     (weight.shape[0],), norm_weight, norm_bias, eps).relu_()
    return uniq, scatter_mean(h, inverse, n_vox)
