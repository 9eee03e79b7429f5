"""``spconv.pytorch.cppcore``: the helpers spconv's callers use to hand torch tensors to its
generators (``torch_tensor_to_tv``, ``get_current_stream``)."""

from __future__ import annotations

import torch

from sgn.compat.spconv.utils import _tv, _wrap_for


def torch_tensor_to_tv(ten: torch.Tensor, dtype=None, shape=None, stride=None):
    """A tensorview tensor over ``ten``'s memory (``dtype`` / ``shape`` / ``stride``: accepted, the
    tensor's own must fit them)."""
    if not isinstance(ten, torch.Tensor):
        raise TypeError(f"torch_tensor_to_tv expects a torch tensor, got {type(ten).__name__}")
    if shape is not None and list(shape) != list(ten.shape):
        ten = ten.reshape(list(shape))
    return _wrap_for(_tv())(ten)


def get_current_stream() -> int:
    """The current CUDA stream's handle (0 on a machine without CUDA)."""
    return torch.cuda.current_stream().cuda_stream if torch.cuda.is_available() else 0
