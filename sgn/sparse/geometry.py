"""Grid geometry shared by both backends: coordinate keys, kernel offsets, output sizes."""

from __future__ import annotations

from typing import Sequence

import torch

IntOr3 = int | Sequence[int]

_MAX_KEY = 2**62


def triple(value: IntOr3, name: str) -> tuple[int, int, int]:
    """``3`` -> ``(3, 3, 3)``; a 3-sequence is checked and returned as a tuple."""
    if isinstance(value, int):
        out = (value, value, value)
    else:
        out = tuple(int(v) for v in value)
        if len(out) != 3:
            raise ValueError(f"{name} must be an int or a 3-tuple, got {value!r}")
    return out  # type: ignore[return-value]


def check_key_range(spatial_shape: Sequence[int], batch_size: int) -> None:
    """Raise if ``(b, x, y, z)`` cannot be packed into one int64 key."""
    total = int(batch_size)
    for s in spatial_shape:
        total *= int(s)
    if total >= _MAX_KEY:
        raise ValueError(
            f"grid too large for int64 coordinate keys: batch_size {batch_size} x spatial_shape "
            f"{tuple(spatial_shape)} = {total} sites >= 2**62")


def encode_keys(coords: torch.Tensor, spatial_shape: Sequence[int], batch_size: int) -> torch.Tensor:
    """Mixed-radix key ``((b*X + x)*Y + y)*Z + z`` (int64); its order is lexicographic (b, x, y, z)."""
    c = coords.long()
    x, y, z = (int(s) for s in spatial_shape)
    return ((c[:, 0] * x + c[:, 1]) * y + c[:, 2]) * z + c[:, 3]


def decode_keys(keys: torch.Tensor, spatial_shape: Sequence[int], batch_size: int) -> torch.Tensor:
    x, y, z = (int(s) for s in spatial_shape)
    out = torch.empty(keys.shape[0], 4, dtype=torch.long, device=keys.device)
    out[:, 3] = keys % z
    rest = keys // z
    out[:, 2] = rest % y
    rest = rest // y
    out[:, 1] = rest % x
    out[:, 0] = rest // x
    return out


def kernel_offsets(kernel_size: Sequence[int], dilation: Sequence[int], centred: bool,
                   device: torch.device | str = "cpu") -> torch.Tensor:
    """``[K, 3]`` int64 offsets in weight order (x slowest, z fastest), scaled by dilation.

    ``centred``: offsets relative to the kernel centre (submanifold, odd kernels), else ``k * d``.
    """
    axes = []
    for k, d in zip(kernel_size, dilation):
        r = torch.arange(k, device=device)
        if centred:
            r = r - k // 2
        axes.append(r * d)
    grid = torch.meshgrid(*axes, indexing="ij")
    return torch.stack([g.reshape(-1) for g in grid], 1)


def conv_output_shape(spatial_shape: Sequence[int], kernel_size: Sequence[int], stride: Sequence[int],
                      padding: Sequence[int], dilation: Sequence[int]) -> tuple[int, int, int]:
    """The output size of ``torch.nn.functional.conv3d`` for the same arguments."""
    out = []
    for s, k, st, p, d in zip(spatial_shape, kernel_size, stride, padding, dilation):
        o = (s + 2 * p - d * (k - 1) - 1) // st + 1
        if o <= 0:
            raise ValueError(
                f"conv output would be empty: spatial_shape {tuple(spatial_shape)}, kernel_size "
                f"{tuple(kernel_size)}, stride {tuple(stride)}, padding {tuple(padding)}, dilation {tuple(dilation)}")
        out.append(o)
    return tuple(out)  # type: ignore[return-value]
