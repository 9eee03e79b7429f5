"""``ME.utils`` batching: ``batched_coordinates``, ``sparse_collate``, ``batch_sparse_collate`` and
``SparseCollation`` (the batch index prepended as column 0)."""

from __future__ import annotations

import collections.abc
import logging

import numpy as np
import torch

from sgn.compat.MinkowskiEngine.errors import require

log = logging.getLogger(__name__)


def _as_torch(x):
    return torch.from_numpy(x) if isinstance(x, np.ndarray) else x


def batched_coordinates(coords, dtype=torch.int32, device=None) -> torch.Tensor:
    """A sequence of ``[N_b, D]`` coordinate arrays -> ``[sum N_b, 1 + D]`` with the batch index
    first (floored to int32, or float32 with ``dtype=torch.float32``)."""
    require(isinstance(coords, collections.abc.Sequence), "The coordinates must be a sequence.")
    require(all(c.ndim == 2 for c in coords), "All coordinates must be in a 2D array.")
    dims = {c.shape[1] for c in coords}
    require(len(dims) == 1, f"Dimension of the array mismatch. All dimensions: {sorted(dims)}")
    require(dtype in (torch.int32, torch.float32), "Only torch.int32, torch.float32 supported for coordinates.")
    d = dims.pop()
    if device is None:
        device = coords[0].device if isinstance(coords[0], torch.Tensor) else "cpu"
    n = sum(len(c) for c in coords)
    out = torch.zeros((n, d + 1), dtype=dtype, device=device)
    s = 0
    for b, c in enumerate(coords):
        c = _as_torch(c)
        if dtype == torch.int32 and c.is_floating_point():
            c = c.floor()
        out[s: s + len(c), 1:] = c.to(dtype)
        out[s: s + len(c), 0] = b
        s += len(c)
    return out


def sparse_collate(coords, feats, labels=None, dtype=torch.int32, device=None):
    """Per-sample coordinates, features (and labels) -> ``(batched coordinates, features[, labels])``
    concatenated, the batch index prepended to the coordinates."""
    require(isinstance(coords, collections.abc.Sequence), "The coordinates must be a sequence of arrays or tensors.")
    require(isinstance(feats, collections.abc.Sequence), "The features must be a sequence of arrays or tensors.")
    if labels is not None:
        require(isinstance(labels, collections.abc.Sequence), "The labels must be a sequence of arrays or tensors.")
    n, nf = sum(len(c) for c in coords), sum(len(f) for f in feats)
    require(n == nf, f"Coordinate length {n} != Feature length {nf}")
    bcoords = batched_coordinates(list(coords), dtype=dtype, device=device)
    feats_batch = torch.cat([_as_torch(f) for f in feats], 0)
    if labels is None:
        return bcoords, feats_batch
    labels_batch = [_as_torch(lab) for lab in labels]
    if isinstance(labels_batch[0], torch.Tensor):
        labels_batch = torch.cat(labels_batch, 0)
    return bcoords, feats_batch, labels_batch


def batch_sparse_collate(data, dtype=torch.int32, device=None):
    """``collate_fn`` for a DataLoader of ``(coordinates, features, labels)`` samples."""
    return sparse_collate(*list(zip(*data)), dtype=dtype, device=device)


class SparseCollation:
    """``collate_fn`` that stops adding samples once ``limit_numpoints`` (> 0) points are reached."""

    def __init__(self, limit_numpoints: int = -1, dtype=torch.int32, device=None):
        self.limit_numpoints = limit_numpoints
        self.dtype = dtype
        self.device = device

    def __call__(self, list_data):
        coords, feats, labels = list(zip(*list_data))
        keep, total = 0, 0
        for c in coords:
            total += c.shape[0]
            if 0 < self.limit_numpoints < total:
                log.warning("Cannot fit %d points into %d points limit. Truncating batch size at %d out of %d with "
                            "%d.", sum(len(x) for x in coords), self.limit_numpoints, keep, len(coords),
                            total - c.shape[0])
                break
            keep += 1
        return sparse_collate(list(coords[:keep]), list(feats[:keep]), list(labels[:keep]), dtype=self.dtype,
                              device=self.device)
