"""The part of ``cumm.tensorview`` that spconv's users call around its point-to-voxel generators
(OpenPCDet's ``VoxelGeneratorWrapper``: ``tv.from_numpy(points)``, then ``.numpy()`` /
``.numpy_view()`` of the results), over torch tensors. :func:`sgn.compat.install` makes
``from cumm import tensorview as tv`` resolve here only when the real cumm is not installed.

A :class:`Tensor` wraps a torch tensor (sharing its memory): ``shape`` / ``dtype`` (tensorview's
integer codes) / ``ndim`` / ``size`` / ``dim(i)`` / ``device`` (-1: CPU, else the GPU's index),
``numpy()`` (a copy), ``numpy_view()`` (a view, CPU only), ``cpu()``, ``clone()``, ``zero_()``,
``slice_first_axis``, ``view``; :func:`from_numpy`, :func:`zeros`, :func:`empty`, :func:`full`;
``tv.float32`` and the other dtype codes. What else cumm has (GEMM, NVRTC, kernels, timers) is
not here: using it raises ``AttributeError`` naming this module.
"""

from __future__ import annotations

from typing import Sequence, Union

import numpy as np
import torch

# tensorview's dtype codes (cumm 0.7)
float32, int32, int16, int8, float64, bool_, uint8, float16, int64, uint16, uint32, uint64 = (
    0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11)
bfloat16 = 12
custom128 = 106

_TORCH = {float32: torch.float32, int32: torch.int32, int16: torch.int16, int8: torch.int8, float64: torch.float64,
          bool_: torch.bool, uint8: torch.uint8, float16: torch.float16, int64: torch.int64, uint16: torch.uint16,
          uint32: torch.uint32, uint64: torch.uint64, bfloat16: torch.bfloat16}
_CODE = {v: k for k, v in _TORCH.items()}
TENSOR_TO_NPDTYPE_MAP = {k: np.dtype(v) for k, v in {
    float32: np.float32, int32: np.int32, int16: np.int16, int8: np.int8, float64: np.float64, bool_: np.bool_,
    uint8: np.uint8, float16: np.float16, int64: np.int64, uint16: np.uint16, uint32: np.uint32,
    uint64: np.uint64}.items()}
NPDTYPE_TO_TENSOR_MAP = {v: k for k, v in TENSOR_TO_NPDTYPE_MAP.items()}


def _code(dtype: Union[int, torch.dtype]) -> int:
    if isinstance(dtype, torch.dtype):
        if dtype not in _CODE:
            raise ValueError(f"tensorview (sgn.compat.cumm): no tensorview dtype for {dtype}")
        return _CODE[dtype]
    if dtype not in _TORCH:
        raise ValueError(f"tensorview (sgn.compat.cumm): unknown dtype code {dtype!r} (tv.float32, tv.int32, ...)")
    return int(dtype)


class Tensor:
    """A tensorview tensor over a torch tensor (the same memory)."""

    def __init__(self, data: torch.Tensor = None):
        self._t = torch.empty(0) if data is None else data

    # ------------------------------------------------------------------ what it is
    @property
    def shape(self) -> list[int]:
        return list(self._t.shape)

    @property
    def dtype(self) -> int:
        return _code(self._t.dtype)

    @property
    def ndim(self) -> int:
        return self._t.dim()

    @property
    def size(self) -> int:
        return self._t.numel()

    @property
    def itemsize(self) -> int:
        return self._t.element_size()

    @property
    def device(self) -> int:
        return -1 if self._t.device.type == "cpu" else (self._t.device.index or 0)

    def dim(self, axis: int) -> int:
        return int(self._t.shape[axis])

    def stride(self, axis: int) -> int:
        return int(self._t.stride(axis))

    def empty(self) -> bool:
        return self._t.numel() == 0

    def is_contiguous(self) -> bool:
        return self._t.is_contiguous()

    def __repr__(self) -> str:
        return f"tv.Tensor(shape={self.shape}, dtype={self.dtype}, device={self.device})"

    # ------------------------------------------------------------------ conversions
    def numpy(self) -> np.ndarray:
        """A numpy copy (from any device)."""
        return self._t.detach().cpu().numpy().copy()

    def numpy_view(self) -> np.ndarray:
        """A numpy array over the same memory (CPU tensors only)."""
        if self._t.device.type != "cpu":
            raise ValueError("tensorview (sgn.compat.cumm): numpy_view() needs a CPU tensor; call .cpu() first")
        return self._t.detach().numpy()

    def cpu(self) -> "Tensor":
        return Tensor(self._t.cpu())

    def clone(self) -> "Tensor":
        return Tensor(self._t.clone())

    def zero_(self, *args) -> "Tensor":
        self._t.zero_()
        return self

    def slice_first_axis(self, start: int, end: int) -> "Tensor":
        return Tensor(self._t[start:end])

    def view(self, *shape) -> "Tensor":
        shape = shape[0] if len(shape) == 1 and isinstance(shape[0], (list, tuple)) else shape
        return Tensor(self._t.view(*shape))

    def torch(self) -> torch.Tensor:
        """The torch tensor underneath (sgn's addition; cumm has none)."""
        return self._t


def from_numpy(arr: np.ndarray) -> Tensor:
    """A tensor over ``arr``'s memory (as cumm's: no copy)."""
    if not isinstance(arr, np.ndarray):
        raise TypeError(f"tv.from_numpy expects a numpy array, got {type(arr).__name__}")
    if not arr.flags.c_contiguous:
        arr = np.ascontiguousarray(arr)
    return Tensor(torch.from_numpy(arr))


def _device(device: int) -> torch.device:
    return torch.device("cpu") if device < 0 else torch.device("cuda", device)


def zeros(shape: Sequence[int], dtype: int = float32, device: int = -1) -> Tensor:
    return Tensor(torch.zeros(list(shape), dtype=_TORCH[_code(dtype)], device=_device(device)))


def empty(shape: Sequence[int], dtype: int = float32, device: int = -1) -> Tensor:
    return Tensor(torch.empty(list(shape), dtype=_TORCH[_code(dtype)], device=_device(device)))


def full(shape: Sequence[int], value, dtype: int = float32, device: int = -1) -> Tensor:
    return Tensor(torch.full(list(shape), value, dtype=_TORCH[_code(dtype)], device=_device(device)))


def from_torch(t: torch.Tensor) -> Tensor:
    """A tensor over a torch tensor's memory (spconv's ``torch_tensor_to_tv``)."""
    if not isinstance(t, torch.Tensor):
        raise TypeError(f"expected a torch tensor, got {type(t).__name__}")
    return Tensor(t)


def is_cpu_only() -> bool:
    return not torch.cuda.is_available()


def __getattr__(name: str):
    raise AttributeError(f"sgn.compat.cumm.tensorview has no {name!r}: it covers what spconv's point-to-voxel "
                         "callers use (Tensor, from_numpy, zeros / empty / full, the dtype codes); install the real "
                         "cumm for the rest")
