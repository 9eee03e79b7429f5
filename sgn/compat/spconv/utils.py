"""``spconv.utils``: spconv 2.3's point-to-voxel generators, ``Point2VoxelCPU1d .. 4d`` and
``Point2VoxelGPU1d .. 4d``, computed by sgn's ``voxelize`` op (``sgn.sparse.voxelize``).

They take and return tensorview tensors (``from cumm import tensorview as tv``: the real cumm's or
``sgn.compat.cumm``'s; numpy arrays and torch tensors are taken too) and have spconv's buffers
(``voxels [max_num_voxels, max_num_points_per_voxel, C]`` float32, ``indices [max_num_voxels, D]``
int32 (zyx), ``num_per_voxel [max_num_voxels]`` int32, as spconv leaves them after each call). A
call returns spconv's contents: voxels
numbered by their first point, each voxel's points in input order up to the cap, the
``max_num_voxels`` cap, points on or past the range's upper bound dropped, float64 points voxelised
in float64 and stored as float32; ``clear_voxels=False`` leaves the earlier calls' values in the
unused slots, as spconv does.

Where sgn differs on purpose:
- A call returns tensors of its own (spconv's are views of its buffers, which the next call
  overwrites: OpenPCDet copies them with ``.numpy()`` for that reason); only a call with
  ``clear_voxels=False`` returns views of the buffers, as it builds on them.
- ``point_to_voxel_empty_mean`` on the CPU fills a voxel's unused slots with the mean of its points.
  spconv 2.3.8's CPU generator adds the previous voxel's mean to each voxel's sum (its mean buffer
  is cleared with ``std::vector::clear()`` and then indexed), so only its first voxel's mean is
  right; sgn gives every voxel the mean spconv's GPU generator computes.
- The GPU generators number voxels by their first point, like the CPU ones (spconv's GPU
  generator numbers them in its hash table's slot order and orders a voxel's points by atomic
  arrival, so its order changes from run to run): the same voxels, in a fixed order.
- ``densehashdata`` (the CPU generators' dense grid of -1s, 90M int32 for a KITTI grid) is made
  when read, not at construction; sgn hashes the occupied voxels instead.
"""

from __future__ import annotations

from typing import List, Sequence, Tuple

import torch

from sgn.compat.spconv.errors import require
from sgn.sparse import ops
from sgn.sparse.voxelize import _f32, grid_shape


def _tv():
    """The tensorview module callers use: the real cumm's when it is installed, else sgn's."""
    try:
        from cumm import tensorview
        return tensorview
    except ImportError:
        from sgn.compat.cumm import tensorview
        return tensorview


def as_torch(t, what: str = "points") -> torch.Tensor:
    """A torch tensor over ``t``: a tensorview tensor (sgn's or cumm's), a numpy array or a torch tensor."""
    if isinstance(t, torch.Tensor):
        return t
    if hasattr(t, "torch") and callable(t.torch):  # sgn.compat.cumm's
        return t.torch()
    if hasattr(t, "numpy_view"):  # the real cumm's (CPU)
        if getattr(t, "device", -1) >= 0:
            return torch.from_numpy(t.cpu().numpy())
        return torch.from_numpy(t.numpy_view())
    import numpy as np

    if isinstance(t, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(t))
    raise TypeError(f"{what} must be a tensorview tensor, a numpy array or a torch tensor, got {type(t).__name__}")


def calc_meta_data(vsize_xyz: Sequence[float], coors_range_xyz: Sequence[float]
                   ) -> Tuple[List[float], List[int], List[int], List[float]]:
    """spconv's ``calc_meta_data``: ``(vsize, grid_size, grid_stride, coors_range)``, all zyx (the
    floats rounded to float32)."""
    d = len(vsize_xyz)
    require(len(coors_range_xyz) == 2 * d, f"coors_range_xyz needs {2 * d} values for {d} voxel sizes, "
                                           f"got {len(coors_range_xyz)}")
    grid = grid_shape(vsize_xyz, coors_range_xyz)[::-1]
    stride = [1] * d
    for j in range(d - 2, -1, -1):
        stride[j] = stride[j + 1] * grid[j + 1]
    vsize = [_f32(v) for v in vsize_xyz][::-1]
    lo = [_f32(v) for v in coors_range_xyz[:d]][::-1]
    hi = [_f32(v) for v in coors_range_xyz[d:]][::-1]
    return vsize, grid, stride, lo + hi


def _check_points(points: torch.Tensor, d: int, features: int, device: torch.device) -> None:
    require(points.dim() == 2 and points.shape[1] >= d, f"points must be [N, >= {d}], got {list(points.shape)}")
    require(points.dtype in (torch.float32, torch.float64),
            f"points must be float32 or float64, got {points.dtype} (spconv's generators take those two)")
    require(points.shape[1] == features, f"your points num features doesn't equal to voxel: points have "
                                         f"{points.shape[1]} features, voxels {features}")
    require(points.device.type == device.type and (device.type == "cpu" or points.device.index == device.index),
            f"points are on {points.device}, the voxel buffers on {device}")


def _voxelize(points: torch.Tensor, vsize, grid_size, coors_range, max_voxels: int, max_points: int,
              empty_mean: bool, dtype: torch.dtype):
    d = len(grid_size)
    return ops.voxelize(points.contiguous(), list(vsize), list(coors_range[:d]), list(grid_size),
                        list(range(d - 1, -1, -1)), max_voxels, max_points, empty_mean, dtype)


def _write(result, voxels: torch.Tensor, indices: torch.Tensor, num_per_voxel: torch.Tensor, clear_voxels: bool,
           empty_mean: bool, rows_used: int = -1) -> int:
    """A call's result into spconv's buffers, as spconv leaves them: with ``clear_voxels`` the rows
    after the M voxels zero (``rows_used``: how many leading rows may be non-zero, -1: unknown),
    without it the unused slots keeping what they held. Returns M."""
    vox, coords, num, _ = result
    m = vox.shape[0]
    with torch.no_grad():
        if clear_voxels:
            voxels[:m] = vox
            voxels[m: voxels.shape[0] if rows_used < 0 else max(rows_used, m)].zero_()
        elif empty_mean:
            voxels[:m] = vox
        else:
            mask = torch.arange(voxels.shape[1], device=vox.device)[None, :] < num[:, None]
            voxels[:m][mask] = vox[mask]
        indices[:m] = coords
        num_per_voxel.zero_()
        num_per_voxel[:m] = num
    return m


def voxelize_into(points: torch.Tensor, voxels: torch.Tensor, indices: torch.Tensor, num_per_voxel: torch.Tensor,
                  vsize: Sequence[float], grid_size: Sequence[int], coors_range: Sequence[float],
                  clear_voxels: bool, empty_mean: bool) -> Tuple[int, torch.Tensor]:
    """spconv's static point-to-voxel call: voxelise ``points`` into the given buffers (zyx meta
    data, as :func:`calc_meta_data` gives). Returns the voxel count M and each point's voxel (-1: none)."""
    _check_points(points, len(grid_size), voxels.shape[2], voxels.device)
    res = _voxelize(points, vsize, grid_size, coors_range, voxels.shape[0], voxels.shape[1], empty_mean, voxels.dtype)
    return _write(res, voxels, indices, num_per_voxel, clear_voxels, empty_mean), res[3]


class VoxelBuffers:
    """A generator's buffers (spconv's ``voxels [max_voxels, P, C]`` float32, ``indices [max_voxels,
    D]`` int32, ``num_per_voxel [max_voxels]`` int32), made and filled only when read: a call with
    ``clear_voxels`` returns its own tensors and leaves its result pending here, so that the common
    call neither clears nor copies spconv's whole buffers; reading them (or a call without
    ``clear_voxels``, which builds on them) writes what spconv's would hold."""

    def __init__(self, max_voxels: int, max_points: int, features: int, ndim: int, device: torch.device):
        self.shape = (max_voxels, max_points, features)
        self.ndim, self.device = ndim, device
        self._full = None  # (voxels, indices, num_per_voxel), or None before anything read them
        self._pending = None  # the last call's result, not yet written
        self._rows_used = 0  # leading rows of the voxel buffer that may be non-zero

    def full(self) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        if self._full is None:
            m, p, c = self.shape
            self._full = (torch.zeros(m, p, c, device=self.device),
                          torch.zeros(m, self.ndim, dtype=torch.int32, device=self.device),
                          torch.zeros(m, dtype=torch.int32, device=self.device))
        if self._pending is not None:
            self._rows_used = _write(self._pending, *self._full, True, False, self._rows_used)
            self._pending = None
        return self._full

    def run(self, points: torch.Tensor, vsize, grid, crange, clear_voxels: bool, empty_mean: bool):
        """One call: ``(voxels, indices, num_per_voxel, point_voxel)``, the first three the call's own
        tensors (with ``clear_voxels``) or views of the buffers' first M rows (without)."""
        max_v, max_p, c = self.shape
        _check_points(points, self.ndim, c, self.device)
        res = _voxelize(points, vsize, grid, crange, max_v, max_p, empty_mean, torch.float32)
        if clear_voxels:
            self._pending = res
            return res
        full = self.full()
        m = _write(res, *full, False, empty_mean)
        self._rows_used = max(self._rows_used, m)
        return full[0][:m], full[1][:m], full[2][:m], res[3]


class _Point2Voxel:
    """One of spconv's generators (``ndim`` and the device set by the subclasses)."""

    ndim = 3
    _gpu = False

    def __init__(self, vsize_xyz: List[float], coors_range_xyz: List[float], num_point_features: int,
                 max_num_voxels: int, max_num_points_per_voxel: int):
        require(len(vsize_xyz) == self.ndim, f"{type(self).__name__} needs {self.ndim} voxel sizes, got {vsize_xyz}")
        require(max_num_voxels >= 0 and max_num_points_per_voxel >= 0 and num_point_features >= self.ndim,
                f"max_num_voxels ({max_num_voxels}) and max_num_points_per_voxel ({max_num_points_per_voxel}) must "
                f"be >= 0 and num_point_features ({num_point_features}) >= {self.ndim}")
        self._vsize, self._grid, self._stride, self._range = calc_meta_data(vsize_xyz, coors_range_xyz)
        device = _gpu_device() if self._gpu else torch.device("cpu")
        self._buffers = VoxelBuffers(max_num_voxels, max_num_points_per_voxel, num_point_features, self.ndim, device)
        self._wrap = _wrap_for(_tv())

    @property
    def voxels(self):
        return self._wrap(self._buffers.full()[0])

    @property
    def indices(self):
        return self._wrap(self._buffers.full()[1])

    @property
    def num_per_voxel(self):
        return self._wrap(self._buffers.full()[2])

    @property
    def grid_size(self) -> List[int]:
        return list(self._grid)

    @staticmethod
    def calc_meta_data(vsize_xyz: List[float], coors_range_xyz: List[float]):
        return calc_meta_data(vsize_xyz, coors_range_xyz)

    def _run(self, points, clear_voxels: bool, empty_mean: bool):
        res = self._buffers.run(as_torch(points), self._vsize, self._grid, self._range, clear_voxels, empty_mean)
        return tuple(self._wrap(t) for t in res[:3])


def _static_call(points, voxels, indices, num_per_voxel, points_voxel_id, vsize, grid_size, coors_range,
                 clear_voxels: bool, empty_mean: bool):
    """spconv's static generator calls: into the caller's buffers, returning views of their first M rows."""
    v, i, n = as_torch(voxels, "voxels"), as_torch(indices, "indices"), as_torch(num_per_voxel, "num_per_voxel")
    m, point_voxel = voxelize_into(as_torch(points), v, i, n, vsize, grid_size, coors_range, clear_voxels, empty_mean)
    as_torch(points_voxel_id, "points_voxel_id").copy_(point_voxel)
    wrap = _wrap_for(_tv())
    return wrap(v[:m]), wrap(i[:m]), wrap(n[:m])


def _static(empty_mean: bool):
    def point_to_voxel_static(points, voxels, indices, num_per_voxel, densehashdata, points_voxel_id,
                              vsize: List[float], grid_size: List[int], grid_stride: List[int],
                              coors_range: List[float], clear_voxels: bool = True):
        return _static_call(points, voxels, indices, num_per_voxel, points_voxel_id, vsize, grid_size, coors_range,
                            clear_voxels, empty_mean)

    return staticmethod(point_to_voxel_static)


def _wrap_for(tv):
    """Torch tensor -> the tensorview tensor type callers get (sgn's, or the real cumm's via numpy on the CPU)."""
    if hasattr(tv, "from_torch"):
        return tv.from_torch
    return lambda t: tv.from_numpy(t.numpy()) if t.device.type == "cpu" else t


class _Point2VoxelCPU(_Point2Voxel):
    """spconv's ``Point2VoxelCPU{D}d(vsize_xyz, coors_range_xyz, num_point_features, max_num_voxels,
    max_num_points_per_voxel)``."""

    def point_to_voxel(self, points, clear_voxels: bool = True):
        """``(voxels [M, P, C], indices [M, D] zyx, num_per_voxel [M])``."""
        return self._run(points, clear_voxels, False)

    def point_to_voxel_empty_mean(self, points, clear_voxels: bool = True):
        """As :meth:`point_to_voxel`, each voxel's unused slots holding the mean of its points."""
        return self._run(points, clear_voxels, True)

    point_to_voxel_static = _static(False)
    point_to_voxel_empty_mean_static = _static(True)

    @property
    def densehashdata(self):
        return self._wrap(torch.full(self._grid, -1, dtype=torch.int32))


def _gpu_device() -> torch.device:
    """The device of the GPU generators: the current CUDA device."""
    if not torch.cuda.is_available():
        raise RuntimeError("spconv.utils.Point2VoxelGPU*d needs a CUDA device (torch.cuda.is_available() is False); "
                           "use Point2VoxelCPU*d, or spconv.pytorch.utils.PointToVoxel on the CPU")
    return torch.device("cuda", torch.cuda.current_device())


class _Point2VoxelGPU(_Point2Voxel):
    """spconv's ``Point2VoxelGPU{D}d(vsize_xyz, coors_range_xyz, num_point_features, max_num_voxels,
    max_num_points_per_voxel)`` (CUDA builds of spconv; points on the GPU)."""

    _gpu = True

    def point_to_voxel_hash(self, points, clear_voxels: bool = True, empty_mean: bool = False, stream_int: int = 0):
        """``(voxels [M, P, C], indices [M, D] zyx, num_per_voxel [M])`` on the GPU."""
        return self._run(points, clear_voxels, empty_mean)

    @staticmethod
    def point_to_voxel_hash_static(points, voxels, indices, num_per_voxel, hashdata, point_indice_data,
                                   points_voxel_id, vsize: List[float], grid_size: List[int], grid_stride: List[int],
                                   coors_range: List[float], clear_voxels: bool = True, empty_mean: bool = False,
                                   stream_int: int = 0):
        return _static_call(points, voxels, indices, num_per_voxel, points_voxel_id, vsize, grid_size, coors_range,
                            clear_voxels, empty_mean)

    @property
    def hashdata(self):
        return self._wrap(torch.empty(0, 2, dtype=torch.int64, device=self._buffers.device))

    @property
    def point_indice_data(self):
        return self._wrap(torch.empty(0, dtype=torch.int64, device=self._buffers.device))


def _generator(base: type, ndim: int, name: str) -> type:
    return type(name, (base,), {"ndim": ndim, "__module__": __name__, "__qualname__": name})


Point2VoxelCPU1d = _generator(_Point2VoxelCPU, 1, "Point2VoxelCPU1d")
Point2VoxelCPU2d = _generator(_Point2VoxelCPU, 2, "Point2VoxelCPU2d")
Point2VoxelCPU3d = _generator(_Point2VoxelCPU, 3, "Point2VoxelCPU3d")
Point2VoxelCPU4d = _generator(_Point2VoxelCPU, 4, "Point2VoxelCPU4d")
Point2VoxelGPU1d = _generator(_Point2VoxelGPU, 1, "Point2VoxelGPU1d")
Point2VoxelGPU2d = _generator(_Point2VoxelGPU, 2, "Point2VoxelGPU2d")
Point2VoxelGPU3d = _generator(_Point2VoxelGPU, 3, "Point2VoxelGPU3d")
Point2VoxelGPU4d = _generator(_Point2VoxelGPU, 4, "Point2VoxelGPU4d")
