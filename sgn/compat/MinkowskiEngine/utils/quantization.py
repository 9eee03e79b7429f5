"""``ME.utils.sparse_quantize`` and its helpers: voxelisation of points (numpy or torch) with ME's
arguments and return values; duplicates keep their first point (ME's CPU order), a voxel's label is
its points' label when they agree and ``ignore_label`` when they do not."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Tuple, Union

import numpy as np
import torch

from sgn.compat.MinkowskiEngine.common import convert_to_int_list
from sgn.compat.MinkowskiEngine.coordinate_map import unique_rows
from sgn.compat.MinkowskiEngine.errors import require


def fnv_hash_vec(arr: np.ndarray) -> np.ndarray:
    """FNV64-1A hash of each row of an integer array ``[N, D]`` -> ``[N]`` uint64."""
    require(arr.ndim == 2, f"arr must be 2D, got {arr.ndim}D")
    arr = arr.astype(np.uint64, copy=True)
    h = np.full(arr.shape[0], np.uint64(14695981039346656037), dtype=np.uint64)
    for j in range(arr.shape[1]):
        h = h * np.uint64(1099511628211)
        h = np.bitwise_xor(h, arr[:, j])
    return h


def ravel_hash_vec(arr: np.ndarray) -> np.ndarray:
    """Rows of ``[N, D]`` raveled into one uint64 after subtracting the column minima."""
    require(arr.ndim == 2, f"arr must be 2D, got {arr.ndim}D")
    arr = arr - arr.min(0)
    arr = arr.astype(np.uint64, copy=False)
    arr_max = arr.max(0).astype(np.uint64) + 1
    keys = np.zeros(arr.shape[0], dtype=np.uint64)
    for j in range(arr.shape[1] - 1):
        keys += arr[:, j]
        keys *= arr_max[j + 1]
    keys += arr[:, -1]
    return keys


def _unique(coords: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    return unique_rows(coords.int())


def quantize(coords):
    """``(unique_map, inverse_map)`` of the rows of an int32 array / tensor."""
    if isinstance(coords, np.ndarray):
        require(coords.dtype == np.int32, f"Invalid coords type {coords.dtype} != np.int32")
        u, inv = _unique(torch.from_numpy(coords))
        return u.int().numpy(), inv.int().numpy()
    require(isinstance(coords, torch.Tensor), "Invalid coords type")
    return _unique(coords)


def _label_of_cells(labels: torch.Tensor, inverse: torch.Tensor, n: int, ignore_label: int) -> torch.Tensor:
    """Per cell, its rows' label if they all agree, else ``ignore_label``."""
    labels = labels.long()
    lo = torch.full((n,), torch.iinfo(torch.long).max, dtype=torch.long).scatter_reduce(0, inverse, labels, "amin")
    hi = torch.full((n,), torch.iinfo(torch.long).min, dtype=torch.long).scatter_reduce(0, inverse, labels, "amax")
    return torch.where(lo == hi, lo, torch.full_like(lo, ignore_label))


def quantize_label(coords, labels, ignore_label):
    """``(unique_map, inverse_map, cell labels)``."""
    numpy = isinstance(coords, np.ndarray)
    c = torch.from_numpy(coords) if numpy else coords
    lab = torch.from_numpy(np.asarray(labels)) if numpy else labels
    u, inv = _unique(c)
    colabels = _label_of_cells(lab, inv, u.shape[0], ignore_label)
    if numpy:
        return u.int().numpy(), inv.int().numpy(), colabels.int().numpy()
    return u, inv, colabels


def sparse_quantize(coordinates, features=None, labels=None, ignore_label=-100, return_index=False,
                    return_inverse=False, return_maps_only=False, quantization_size=None, device="cpu"):
    """Voxelise ``coordinates [N, D]`` (numpy or torch): ``floor(coordinates / quantization_size)``,
    one row per voxel (the first point of each).

    Returns, in ME's order and types: the voxel coordinates (int32; a torch tensor unless labels
    are given with numpy input), then the features of each voxel's first point (if given), the
    voxel labels (if given), ``unique_map`` (``return_index``) and ``inverse_map``
    (``return_inverse``, which needs ``return_index``); ``return_maps_only`` returns the maps alone.
    """
    require(isinstance(coordinates, (np.ndarray, torch.Tensor)), "Coords must be either np.array or torch.Tensor.")
    require(coordinates.ndim == 2, f"The coordinates must be a 2D matrix. The shape of the input is "
                                   f"{tuple(coordinates.shape)}")
    if return_inverse:
        require(return_index, "return_reverse must be set with return_index")
    use_label, use_feat = labels is not None, features is not None
    if use_feat:
        require(features.ndim == 2 and coordinates.shape[0] == features.shape[0],
                f"features must be [{coordinates.shape[0]}, C], got {tuple(features.shape)}")
    if use_label:
        require(coordinates.shape[0] == len(labels), f"labels must have {coordinates.shape[0]} entries, got "
                                                     f"{len(labels)}")
    numpy = isinstance(coordinates, np.ndarray)
    floor = np.floor if numpy else torch.floor
    if quantization_size is None:
        discrete = floor(coordinates)
    elif isinstance(quantization_size, (Sequence, np.ndarray, torch.Tensor)):
        require(len(quantization_size) == coordinates.shape[1], "Quantization size and coordinates size mismatch.")
        q = np.array(list(quantization_size)) if numpy else torch.tensor([float(v) for v in quantization_size])
        discrete = floor(coordinates / q)
    elif np.isscalar(quantization_size):
        discrete = floor(coordinates) if quantization_size == 1 else floor(coordinates / quantization_size)
    else:
        raise ValueError("Not supported type for quantization_size.")
    discrete = discrete.astype(np.int32) if numpy else discrete.int()
    if use_label:
        require(not (isinstance(labels, torch.Tensor) and labels.is_cuda) and not (
            isinstance(coordinates, torch.Tensor) and coordinates.is_cuda), "Quantization with label requires cpu "
                                                                             "tensors.")
        unique_map, inverse_map, colabels = quantize_label(discrete, labels, ignore_label)
        out = [discrete[unique_map]]
        if use_feat:
            out.append(features[unique_map])
        out.append(colabels)
        if return_index:
            out.append(unique_map)
        if return_inverse:
            out.append(inverse_map)
        return out[0] if len(out) == 1 else tuple(out)
    dev = torch.device(device) if isinstance(device, str) else device
    require(dev.type in ("cpu", "cuda"), "Invalid device. Only `cpu`, `cuda` or torch.device supported.")
    discrete = (discrete if isinstance(discrete, torch.Tensor) else torch.from_numpy(discrete)).to(dev)
    unique_map, inverse_map = _unique(discrete)
    if return_maps_only:
        return (unique_map, inverse_map) if return_inverse else unique_map
    out = [discrete[unique_map]]
    if use_feat:
        out.append(features[unique_map.cpu().numpy()] if isinstance(features, np.ndarray) else features[unique_map])
    if return_index:
        out.append(unique_map)
    if return_inverse:
        out.append(inverse_map)
    return out[0] if len(out) == 1 else tuple(out)


def unique_coordinate_map(coordinates: torch.Tensor,
                          tensor_stride: Union[int, Sequence, np.ndarray] = 1) -> Tuple[torch.Tensor, torch.Tensor]:
    """``(unique_map, inverse_map)`` of the rows of ``coordinates [N, 1 + D]``."""
    require(isinstance(coordinates, torch.Tensor) and coordinates.ndim == 2, "Coordinates must be a matrix")
    convert_to_int_list(tensor_stride, coordinates.shape[-1] - 1)
    return _unique(coordinates)
