"""``MinkowskiEngineBackend._C``, as far as Python code reaches into it: ME's enums, ``CoordinateMapKey``
and the build queries (``is_cuda_available``, ...); its C++ functions (``ConvolutionForwardCPU``,
``CoordinateMapManagerCPU``, ...) are refused by name: the layers and ``CoordinateManager`` are the
API here."""

from __future__ import annotations

import sys

from sgn.compat.MinkowskiEngine.constants import (BroadcastMode, ConvolutionMode, CoordinateMapType,
                                                  CUDAKernelMapMode, GPUMemoryAllocatorType, MinkowskiAlgorithm,
                                                  PoolingMode, RegionType, cuda_version, cudart_version,
                                                  get_gpu_memory_info, is_cuda_available)
from sgn.compat.MinkowskiEngine.coordinate_map_key import CoordinateMapKey
from sgn.compat.MinkowskiEngine.errors import unsupported

_C = sys.modules[__name__]  # this module stands for both ``MinkowskiEngineBackend`` and its ``_C``

__all__ = ["BroadcastMode", "ConvolutionMode", "CoordinateMapType", "CUDAKernelMapMode", "GPUMemoryAllocatorType",
           "MinkowskiAlgorithm", "PoolingMode", "RegionType", "CoordinateMapKey", "cuda_version", "cudart_version",
           "get_gpu_memory_info", "is_cuda_available"]


def __getattr__(name: str):
    if name.startswith("__"):
        raise AttributeError(name)
    raise unsupported(f"MinkowskiEngineBackend._C.{name} (ME's C++ functions; use the layers and "
                      f"CoordinateManager)")
