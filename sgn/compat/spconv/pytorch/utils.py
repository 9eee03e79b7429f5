"""``spconv.pytorch.utils``: ``PointToVoxel`` (spconv 2.3's torch point-to-voxel generator) and
``gather_features_by_pc_voxel_id``, over sgn's ``voxelize`` op.

``PointToVoxel`` keeps spconv's buffers and returns copies of their first M rows: ``voxels
[M, max_num_points_per_voxel, C]`` float32, ``indices [M, D]`` int32 zyx, ``num_per_voxel [M]``
int32 and, from ``generate_voxel_with_id``, ``pc_voxel_id [N]`` int64 (-1: outside the range or in a
voxel past ``max_num_voxels``), with spconv's CPU contents (see :mod:`sgn.compat.spconv.utils`
for where sgn differs: the CPU ``empty_mean`` and the GPU's voxel order).
"""

from __future__ import annotations

from typing import List, Union

import torch

from sgn.compat.spconv.errors import require
from sgn.compat.spconv.utils import VoxelBuffers, calc_meta_data


class PointToVoxel:
    """spconv's ``PointToVoxel(vsize_xyz, coors_range_xyz, num_point_features, max_num_voxels,
    max_num_points_per_voxel, device=cpu)``."""

    def __init__(self, vsize_xyz: List[float], coors_range_xyz: List[float], num_point_features: int,
                 max_num_voxels: int, max_num_points_per_voxel: int, device: torch.device = torch.device("cpu:0")):
        self.ndim = len(vsize_xyz)
        require(1 <= self.ndim <= 4, f"PointToVoxel: 1 to 4 voxel sizes, got {vsize_xyz}")
        self.device = torch.device(device)
        self.vsize, self.grid_size, self.grid_stride, self.coors_range = calc_meta_data(vsize_xyz, coors_range_xyz)
        self.num_point_features = num_point_features
        self.max_num_voxels = max_num_voxels
        self.max_num_points_per_voxel = max_num_points_per_voxel
        self._buffers = VoxelBuffers(max_num_voxels, max_num_points_per_voxel, num_point_features, self.ndim,
                                     self.device)
        self.point_indice_data = torch.Tensor()

    @property
    def voxels(self) -> torch.Tensor:
        return self._buffers.full()[0]

    @property
    def indices(self) -> torch.Tensor:
        return self._buffers.full()[1]

    @property
    def num_per_voxel(self) -> torch.Tensor:
        return self._buffers.full()[2]

    @property
    def hashdata(self) -> torch.Tensor:
        """spconv's dense grid of -1s on the CPU (made when read: sgn hashes the occupied voxels)."""
        if self.device.type == "cpu":
            return torch.full(self.grid_size, -1, dtype=torch.int32)
        return torch.empty([1, 2], dtype=torch.int64, device=self.device)

    def __call__(self, pc: torch.Tensor, clear_voxels: bool = True, empty_mean: bool = False):
        """``(voxels, indices, num_per_voxel)`` of point cloud ``pc [N, >= D]``."""
        res = self.generate_voxel_with_id(pc, clear_voxels, empty_mean)
        return res[0], res[1], res[2]

    def generate_voxel_with_id(self, pc: torch.Tensor, clear_voxels: bool = True, empty_mean: bool = False):
        """``(voxels, indices, num_per_voxel, pc_voxel_id)`` of point cloud ``pc [N, >= D]``."""
        require(isinstance(pc, torch.Tensor), f"pc must be a torch tensor, got {type(pc).__name__}")
        require(pc.device.type == self.device.type, "your pc device is wrong")
        with torch.no_grad():
            voxels, indices, num, pc_voxel_id = self._buffers.run(pc, self.vsize, self.grid_size, self.coors_range,
                                                                  clear_voxels, empty_mean)
        if not clear_voxels:  # views of the buffers: spconv returns copies
            voxels, indices, num = voxels.clone(), indices.clone(), num.clone()
        return voxels, indices, num, pc_voxel_id


def gather_features_by_pc_voxel_id(seg_res_features: torch.Tensor, pc_voxel_id: torch.Tensor,
                                   invalid_value: Union[int, float] = 0) -> torch.Tensor:
    """Per-voxel results ``[M, ...]`` back on the points ``[N, ...]`` by ``pc_voxel_id [N]``
    (``invalid_value`` where a point has no voxel)."""
    if seg_res_features.device != pc_voxel_id.device:
        pc_voxel_id = pc_voxel_id.to(seg_res_features.device)
    out = torch.full((pc_voxel_id.shape[0], *seg_res_features.shape[1:]), invalid_value,
                     dtype=seg_res_features.dtype, device=seg_res_features.device)
    valid = (pc_voxel_id != -1).nonzero().view(-1)
    out[valid] = seg_res_features[pc_voxel_id[valid]]
    return out
