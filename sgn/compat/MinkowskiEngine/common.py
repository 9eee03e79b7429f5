"""ME's argument helpers (``MinkowskiCommon``): strides, kernel sizes and dilations as ints,
sequences, numpy arrays or tensors, one per spatial dimension."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Union

import numpy as np
import torch
from torch.nn import Module

from sgn.compat.MinkowskiEngine.errors import require

StrideType = Union[int, Sequence, np.ndarray, torch.IntTensor]


def convert_to_int_list(arg: StrideType, dimension: int) -> list[int]:
    """``3`` -> ``[3] * dimension``; a sequence / array / tensor of ``dimension`` ints -> a list."""
    if isinstance(arg, (Sequence, np.ndarray, torch.Tensor)) and not isinstance(arg, str):
        out = [int(i) for i in (arg.tolist() if hasattr(arg, "tolist") else arg)]
        require(len(out) == dimension, f"expected {dimension} values (one per spatial dimension), got {list(out)}")
        return out
    if np.isscalar(arg) and not isinstance(arg, str):
        return [int(arg)] * dimension
    raise ValueError(f"Input must be a scalar or a sequence, got {arg!r}")


def convert_to_int_tensor(arg: StrideType, dimension: int) -> torch.IntTensor:
    """As :func:`convert_to_int_list`, as an int32 tensor."""
    return torch.tensor(convert_to_int_list(arg, dimension), dtype=torch.int32)


def prep_args(tensor_stride, stride, kernel_size, dilation, region_type, D=-1):
    """ME's helper: the four size arguments as int32 tensors and the region type as an int."""
    require(D > 0, f"dimension must be a positive integer, got {D}")
    out = tuple(convert_to_int_tensor(a, D) for a in (tensor_stride, stride, kernel_size, dilation))
    require(bool((out[2] > 0).all()), f"kernel_size must be positive, got {out[2].tolist()}")
    return out + (int(region_type),)


def get_postfix(tensor: torch.Tensor) -> str:
    return "GPU" if tensor.is_cuda else "CPU"


class MinkowskiModuleBase(Module):
    """The base class of ME's modules."""
