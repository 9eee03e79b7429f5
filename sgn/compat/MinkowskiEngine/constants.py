"""ME's enums (``MinkowskiEngineBackend._C``'s), with its names and values.

They are ``IntEnum``s: ME's pybind enums compare with ints too (``region_type=1`` is
``RegionType.HYPER_CROSS``). The allocator, algorithm and convolution-mode choices are accepted
and have no effect: sgn picks its own kernels.
"""

from __future__ import annotations

from enum import Enum, IntEnum

import torch


class _MEEnum(IntEnum):
    """An int enum printed as ME's pybind enums are (``RegionType.HYPER_CUBE``)."""

    __str__ = Enum.__str__


class GPUMemoryAllocatorType(_MEEnum):
    PYTORCH = 0
    CUDA = 1


class CUDAKernelMapMode(_MEEnum):
    MEMORY_EFFICIENT = 0
    SPEED_OPTIMIZED = 1


class MinkowskiAlgorithm(_MEEnum):
    DEFAULT = 0
    MEMORY_EFFICIENT = 1
    SPEED_OPTIMIZED = 2


class CoordinateMapType(_MEEnum):
    CPU = 0
    CUDA = 1


class RegionType(_MEEnum):
    HYPER_CUBE = 0
    HYPER_CROSS = 1
    CUSTOM = 2


class PoolingMode(_MEEnum):
    LOCAL_SUM_POOLING = 0
    LOCAL_AVG_POOLING = 1
    LOCAL_MAX_POOLING = 2
    GLOBAL_SUM_POOLING_DEFAULT = 3
    GLOBAL_AVG_POOLING_DEFAULT = 4
    GLOBAL_MAX_POOLING_DEFAULT = 5
    GLOBAL_SUM_POOLING_KERNEL = 6
    GLOBAL_AVG_POOLING_KERNEL = 7
    GLOBAL_MAX_POOLING_KERNEL = 8
    GLOBAL_SUM_POOLING_PYTORCH_INDEX = 9
    GLOBAL_AVG_POOLING_PYTORCH_INDEX = 10
    GLOBAL_MAX_POOLING_PYTORCH_INDEX = 11


class BroadcastMode(_MEEnum):
    ELEMENTWISE_ADDITON = 0  # (sic: ME's spelling)
    ELEMENTWISE_MULTIPLICATION = 1


class ConvolutionMode(_MEEnum):
    DEFAULT = 0
    DIRECT_GEMM = 1
    COPY_GEMM = 2


def pooling_reduction(mode: PoolingMode) -> str:
    """``"sum"``, ``"avg"`` or ``"max"`` for any of ME's pooling modes."""
    name = PoolingMode(mode).name
    for red in ("SUM", "AVG", "MAX"):
        if f"_{red}_" in f"_{name}_":
            return red.lower()
    raise ValueError(f"invalid pooling mode {mode!r}")


def is_cuda_available() -> bool:
    """Whether sgn's sparse ops have CUDA kernels here (ME: whether it was built with CUDA)."""
    from sgn.sparse import ops

    return torch.cuda.is_available() and ops.has_kernel("conv_forward", "cuda")


def cuda_version() -> int:
    """The CUDA version torch was built with, as ME's integer (e.g. 12040), or -1."""
    v = torch.version.cuda
    if not v:
        return -1
    major, minor = (int(p) for p in v.split(".")[:2])
    return major * 1000 + minor * 10


cudart_version = cuda_version


def get_gpu_memory_info() -> tuple[int, int]:
    """``(free, total)`` bytes of the current CUDA device."""
    return torch.cuda.mem_get_info()
