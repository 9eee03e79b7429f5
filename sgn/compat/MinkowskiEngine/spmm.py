"""ME's COO sparse-matrix products (``sparse_matrix_functions``): ``out[rows[i]] += vals[i] *
mat[cols[i]]``, differentiable in ``mat`` (and ``vals``), summed in a fixed order."""

from __future__ import annotations

import torch

from sgn.compat.MinkowskiEngine.errors import require


def spmm(rows: torch.Tensor, cols: torch.Tensor, vals: torch.Tensor, size: torch.Size, mat: torch.Tensor,
         is_sorted: bool = False) -> torch.Tensor:
    """``S @ mat`` for the ``size[0] x size[1]`` COO matrix ``S`` (``rows``, ``cols``, ``vals``):
    ``mat [size[1], C]`` -> ``[size[0], C]``."""
    require(rows.shape == cols.shape == vals.shape, "rows, cols and vals must have the same length")
    require(mat.dim() == 2 and mat.shape[0] == size[1], f"mat must be [{size[1]}, C], got {tuple(mat.shape)}")
    contrib = mat.index_select(0, cols.long()) * vals.to(mat.dtype).unsqueeze(1)
    return mat.new_zeros((size[0], mat.shape[1])).index_add(0, rows.long(), contrib)


def spmm_average(rows: torch.Tensor, cols: torch.Tensor, size: torch.Size, mat: torch.Tensor) -> torch.Tensor:
    """Each output row the mean of the ``mat`` rows its entries pick (0 for rows with none)."""
    count = torch.bincount(rows.long(), minlength=size[0])[: size[0]].clamp(min=1).to(mat.dtype)
    return spmm(rows, cols, torch.ones(rows.shape, dtype=mat.dtype, device=mat.device), size, mat) / count[:, None]


class MinkowskiSPMMFunction:
    """``MinkowskiSPMMFunction().apply(rows, cols, vals, size, mat)``: :func:`spmm`."""

    @staticmethod
    def apply(rows, cols, vals, size, mat, is_sorted: bool = False):
        return spmm(rows, cols, vals, size, mat)


class MinkowskiSPMMAverageFunction:
    """``MinkowskiSPMMAverageFunction().apply(rows, cols, size, mat)``: :func:`spmm_average`."""

    @staticmethod
    def apply(rows, cols, size, mat):
        return spmm_average(rows, cols, size, mat)
