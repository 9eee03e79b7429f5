"""ME's feature ops (``MinkowskiOps``): ``MinkowskiLinear``, ``cat`` / ``sum`` / ``mean`` / ``var`` of
tensors on one map, dense <-> sparse conversions and the ``MinkowskiStack*`` containers."""

from __future__ import annotations

from typing import Union

import torch
from torch.nn import Module

from sgn.compat.MinkowskiEngine.common import MinkowskiModuleBase
from sgn.compat.MinkowskiEngine.errors import require
from sgn.compat.MinkowskiEngine.sparse_tensor import SparseTensor
from sgn.compat.MinkowskiEngine.tensor import COORDINATE_KEY_DIFFERENT_ERROR, COORDINATE_MANAGER_DIFFERENT_ERROR
from sgn.compat.MinkowskiEngine.tensor_field import TensorField


class MinkowskiLinear(Module):
    """``MinkowskiLinear(in_features, out_features, bias=True)``: ``torch.nn.Linear`` (as
    ``self.linear``) over the features of a SparseTensor or TensorField."""

    def __init__(self, in_features, out_features, bias=True):
        super().__init__()
        self.linear = torch.nn.Linear(in_features, out_features, bias=bias)

    def forward(self, input: Union[SparseTensor, TensorField]):
        """input ``[N, in]`` -> ``[N, out]``, same coordinates."""
        return input._with_features(self.linear(input.F))

    def __repr__(self) -> str:
        lin = self.linear
        return type(self).__name__ + f"(in_features={lin.in_features}, out_features={lin.out_features}, " \
                                     f"bias={lin.bias is not None})"


def _tuple_operator(*tensors, operator):
    if len(tensors) == 1:
        require(isinstance(tensors[0], (tuple, list)), "pass the tensors as arguments or as one list / tuple")
        tensors = tensors[0]
    require(len(tensors) > 1, f"Invalid number of inputs. The input must be at least two len(sparse_tensors) > 1")
    first = tensors[0]
    if not isinstance(first, (SparseTensor, TensorField)):
        raise ValueError("Invalid data type. The input must be either a list of sparse tensors or a list of tensor "
                         "fields.")
    kind = type(first) if isinstance(first, TensorField) else SparseTensor
    for s in tensors:
        require(isinstance(s, kind), "Inputs must be either SparseTensors or TensorFields.")
        require(s.device == first.device, f"Device must be the same. {first.device} != {s.device}")
        require(s.coordinate_manager is first.coordinate_manager, COORDINATE_MANAGER_DIFFERENT_ERROR)
        require(s.coordinate_map_key == first.coordinate_map_key,
                f"{COORDINATE_KEY_DIFFERENT_ERROR} {first.coordinate_map_key} != {s.coordinate_map_key}")
    return first._with_features(operator([s.F for s in tensors]))


def cat(*sparse_tensors):
    """Features concatenated along channels, of tensors on one map (``ME.cat(a, b)`` or ``ME.cat([a, b])``)."""
    return _tuple_operator(*sparse_tensors, operator=lambda xs: torch.cat(xs, dim=-1))


def _total(xs: list) -> torch.Tensor:
    out = xs[0] + xs[1]
    for x in xs[2:]:
        out = out + x
    return out


def _sum(*sparse_tensors):
    """Features summed, of tensors on one map (``ME.sum``)."""
    return _tuple_operator(*sparse_tensors, operator=_total)


def mean(*sparse_tensors):
    return _tuple_operator(*sparse_tensors, operator=lambda xs: _total(xs) / len(xs))


def var(*sparse_tensors):
    def variance(xs):
        m = _total(xs) / len(xs)
        return _total([(x - m) ** 2 for x in xs]) / len(xs)

    return _tuple_operator(*sparse_tensors, operator=variance)


def dense_coordinates(shape: Union[list, torch.Size]) -> torch.Tensor:
    """Every coordinate ``(b, x1, ..)`` of a dense ``B x C x D1 x ..`` tensor, in its memory order."""
    require(len(shape) > 2, "Invalid shape. Shape must be batch x channel x spatial dimensions.")
    size = list(shape)
    axes = [torch.arange(size[0])] + [torch.arange(s) for s in size[2:]]
    grid = torch.meshgrid(*axes, indexing="ij")
    return torch.stack([g.reshape(-1) for g in grid], 1).int()


def to_sparse(x: torch.Tensor, format: str = None, coordinates=None, device=None) -> SparseTensor:
    """A dense tensor (batch axis first; ``format`` e.g. ``"BCXXX"``) -> its non-zero sites
    (those where some channel is not 0)."""
    require(isinstance(x, torch.Tensor), "to_sparse expects a torch.Tensor")
    require(x.ndim > 2, "Input has 0 spatial dimension.")
    if format is None:
        format = "BC" + "X" * (x.ndim - 2)
    require(x.ndim == len(format), f"Invalid format: {format}. len(format) != x.ndim")
    require("B" == format[0] and format.count("B") == 1,
            "The input must have the batch axis and the format must include 'B' indicating the batch axis.")
    require(format.count("C") == 1, "The format must indicate the channel axis")
    if device is None:
        device = x.device
    ch = format.find("C")
    xc = x.movedim(ch, -1)
    mask = xc.abs().sum(-1) != 0
    coords = mask.nonzero().int()
    return SparseTensor(features=xc[mask], coordinates=coords, device=device)


def to_sparse_all(dense_tensor: torch.Tensor, coordinates: torch.Tensor = None) -> SparseTensor:
    """Every site of ``dense_tensor [B, C, D1, ..]`` (differentiable)."""
    d = dense_tensor.ndim - 2
    require(d > 0, "Invalid shape. Shape must be batch x channel x spatial dimensions.")
    if coordinates is None:
        coordinates = dense_coordinates(dense_tensor.shape)
    feats = dense_tensor.permute(0, *(2 + i for i in range(d)), 1)
    return SparseTensor(feats.reshape(-1, dense_tensor.size(1)), coordinates, device=dense_tensor.device)


class MinkowskiToSparseTensor(MinkowskiModuleBase):
    """A TensorField's ``sparse()``, or a dense ``[B, C, ..]`` tensor's sites (``remove_zeros``: its
    non-zero ones; with ``coordinates``: all, at those coordinates)."""

    def __init__(self, remove_zeros: bool = True, coordinates: torch.Tensor = None):
        super().__init__()
        self.remove_zeros = remove_zeros
        self.coordinates = coordinates

    def forward(self, input: Union[TensorField, torch.Tensor]) -> SparseTensor:
        if isinstance(input, TensorField):
            return input.sparse()
        if isinstance(input, torch.Tensor):
            # (ME's condition, kept: zeros are removed only when coordinates are given too)
            if self.remove_zeros and self.coordinates is not None:
                return to_sparse(input)
            return to_sparse_all(input, self.coordinates)
        raise ValueError("Unsupported type. Only TensorField and torch.Tensor are supported")

    def __repr__(self) -> str:
        return type(self).__name__ + "()"


class MinkowskiToDenseTensor(MinkowskiModuleBase):
    """``SparseTensor.dense(shape)[0]``: ``[B, C, D1, ..]``."""

    def __init__(self, shape: torch.Size = None):
        super().__init__()
        self.shape = shape

    def forward(self, input: SparseTensor) -> torch.Tensor:
        return input.dense(shape=self.shape)[0]

    def __repr__(self) -> str:
        return type(self).__name__ + "()"


class MinkowskiToFeature(MinkowskiModuleBase):
    """The features ``F`` of a SparseTensor or TensorField, as a torch tensor."""

    def forward(self, x) -> torch.Tensor:
        require(isinstance(x, (SparseTensor, TensorField)), "Invalid input type for MinkowskiToFeature")
        return x.F


class MinkowskiStackCat(torch.nn.Sequential):
    def forward(self, x):
        return cat([module(x) for module in self])


class MinkowskiStackSum(torch.nn.Sequential):
    def forward(self, x):
        return _sum([module(x) for module in self])


class MinkowskiStackMean(torch.nn.Sequential):
    def forward(self, x):
        return mean([module(x) for module in self])


class MinkowskiStackVar(torch.nn.Sequential):
    def forward(self, x):
        return var([module(x) for module in self])


__all__ = ["MinkowskiLinear", "MinkowskiToSparseTensor", "MinkowskiToDenseTensor", "MinkowskiToFeature",
           "MinkowskiStackCat", "MinkowskiStackSum", "MinkowskiStackMean", "MinkowskiStackVar", "cat", "mean", "var",
           "to_sparse", "to_sparse_all", "dense_coordinates", "_sum"]
