"""ME's ``TensorField``: features at continuous coordinates ``[N, 1 + D]`` (float), quantized to a
``SparseTensor`` by :meth:`TensorField.sparse` (or :meth:`TensorField.splat`) and sliced back by
``SparseTensor.slice``; ``inverse_mapping(key)`` is each point's row in a map made from it, or in a
strided map of one."""

from __future__ import annotations

import os

import numpy as np
import torch

from sgn.compat.MinkowskiEngine.common import StrideType, convert_to_int_list
from sgn.compat.MinkowskiEngine.constants import GPUMemoryAllocatorType, MinkowskiAlgorithm
from sgn.compat.MinkowskiEngine.coordinate_manager import CoordinateManager
from sgn.compat.MinkowskiEngine.coordinate_map_key import CoordinateMapKey
from sgn.compat.MinkowskiEngine.errors import require
from sgn.compat.MinkowskiEngine.sparse_tensor import SparseTensor, quantize_features
from sgn.compat.MinkowskiEngine.spmm import spmm
from sgn.compat.MinkowskiEngine.tensor import (COORDINATE_KEY_DIFFERENT_ERROR, COORDINATE_MANAGER_DIFFERENT_ERROR,
                                               SparseTensorQuantizationMode, Tensor, new_manager, register)

Q = SparseTensorQuantizationMode


def create_splat_coordinates(coordinates: torch.Tensor) -> torch.Tensor:
    """The ``2^D`` integer corners ``floor(x) + {0, 1}^D`` of each point: ``[N * 2^D, 1 + D]`` int32."""
    d = coordinates.shape[1] - 1
    corners = torch.tensor([[0] + [(c >> (d - 1 - j)) & 1 for j in range(d)] for c in range(2 ** d)],
                           dtype=torch.int32, device=coordinates.device)
    base = torch.floor(coordinates).int()
    return (base.unsqueeze(1) + corners.unsqueeze(0)).reshape(-1, d + 1)


@register
class TensorField(Tensor):
    """ME's tensor field.

    Args:
        features: ``[N, C]``.
        coordinates: ``[N, 1 + D]`` (float; the batch index first). Either this or
            ``coordinate_field_map_key`` and ``coordinate_manager``.
        tensor_stride: of the field's coordinates (1 by default).
        quantization_mode: how :meth:`sparse` combines the points of a cell (default
            ``UNWEIGHTED_AVERAGE``; ``RANDOM_SUBSAMPLE`` keeps the first, ``UNWEIGHTED_SUM``,
            ``MAX_POOL``).
        allocator_type, minkowski_algorithm: accepted, no effect. requires_grad, device: as
            ``SparseTensor``'s.
    """

    def __init__(self, features: torch.Tensor, coordinates: torch.Tensor = None, tensor_stride: StrideType = 1,
                 coordinate_field_map_key: CoordinateMapKey = None, coordinate_manager: CoordinateManager = None,
                 quantization_mode: SparseTensorQuantizationMode = SparseTensorQuantizationMode.UNWEIGHTED_AVERAGE,
                 allocator_type: GPUMemoryAllocatorType = None, minkowski_algorithm: MinkowskiAlgorithm = None,
                 requires_grad=None, device=None):
        require(isinstance(features, torch.Tensor), f"features must be a torch.Tensor, got {type(features).__name__}")
        require(features.ndim == 2, f"The feature should be a matrix, The input feature is an order-{features.ndim} "
                                    f"tensor.")
        require(quantization_mode in (Q.UNWEIGHTED_AVERAGE, Q.UNWEIGHTED_SUM, Q.RANDOM_SUBSAMPLE, Q.MAX_POOL),
                f"invalid quantization mode for a TensorField: {quantization_mode!r}")
        self.quantization_mode = quantization_mode
        if coordinate_field_map_key is not None:
            require(isinstance(coordinate_field_map_key, CoordinateMapKey),
                    f"coordinate_field_map_key must be a CoordinateMapKey, got "
                    f"{type(coordinate_field_map_key).__name__}")
            require(coordinate_manager is not None,
                    "Must provide coordinate_manager if coordinate_field_map_key is provided")
            require(coordinates is None, "Must not provide coordinates if coordinate_field_map_key is provided")
        if coordinates is None and (coordinate_field_map_key is None or coordinate_manager is None):
            raise ValueError("Either coordinates or (coordinate_field_map_key, coordinate_manager) pair must be "
                             "provided.")
        if device is not None:
            features = features.to(device)
            if coordinates is not None:
                coordinates = coordinates.to(device)
        if coordinates is not None:
            require(isinstance(coordinates, torch.Tensor) and coordinates.dim() == 2 and coordinates.shape[1] >= 2,
                    f"coordinates must be a [N, 1 + D] tensor, got {tuple(getattr(coordinates, 'shape', ()))}")
        self._D = coordinates.size(1) - 1 if coordinates is not None else coordinate_manager.D
        if coordinate_manager is None:
            coordinate_manager = new_manager(self._D, coordinates.device, minkowski_algorithm, allocator_type)
        self._manager = coordinate_manager
        if coordinates is not None:
            require(features.shape[0] == coordinates.shape[0],
                    f"The number of rows in features ({features.shape[0]}) and coordinates ({coordinates.shape[0]}) "
                    f"must match.")
            require(features.device == coordinates.device,
                    f"features are on {features.device} but coordinates on {coordinates.device}")
            coordinate_field_map_key = self._manager.insert_field(
                coordinates.float(), convert_to_int_list(tensor_stride, self._D), "")
        else:
            require(coordinate_field_map_key.is_key_set(), "The coordinate field map key must be valid.")
            n = coordinate_manager.field_size(coordinate_field_map_key)
            require(features.shape[0] == n,
                    f"features has {features.shape[0]} rows but the coordinate field has {n}")
        if requires_grad is not None:
            features.requires_grad_(requires_grad)
        self._F = features
        self._C = coordinates
        self.coordinate_field_map_key = coordinate_field_map_key
        self._batch_rows = None
        self._inverse_mapping = {}
        self._splat = {}

    @property
    def coordinate_key(self) -> CoordinateMapKey:
        return self.coordinate_field_map_key

    @property
    def coordinate_map_key(self) -> CoordinateMapKey:
        return self.coordinate_field_map_key

    @property
    def coordinates(self) -> torch.Tensor:
        """``[N, 1 + D]`` float: the field's coordinates."""
        if self._C is None:
            self._C = self._manager.get_coordinate_field(self.coordinate_field_map_key)
        return self._C

    @property
    def _batchwise_row_indices(self) -> list[torch.Tensor]:
        if self._batch_rows is None:
            _, self._batch_rows = self._manager.origin_field_map(self.coordinate_field_map_key)
        return self._batch_rows

    def _with_features(self, features: torch.Tensor) -> "TensorField":
        return TensorField(features, coordinate_field_map_key=self.coordinate_field_map_key,
                           coordinate_manager=self._manager, quantization_mode=self.quantization_mode)

    def _same_key(self, other) -> None:
        require(isinstance(other, TensorField), f"expected a TensorField, got {type(other).__name__}")
        require(self._manager is other._manager, COORDINATE_MANAGER_DIFFERENT_ERROR)
        require(self.coordinate_field_map_key == other.coordinate_field_map_key, COORDINATE_KEY_DIFFERENT_ERROR)

    def _binary_functor(self, other, binary_fn):
        if isinstance(other, TensorField):
            self._same_key(other)
            return self._with_features(binary_fn(self._F, other.F))
        require(isinstance(other, torch.Tensor),
                f"the other operand must be a TensorField or a torch.Tensor, got {type(other).__name__}")
        return self._with_features(binary_fn(self._F, other))

    def sparse(self, tensor_stride: StrideType = 1, coordinate_map_key: CoordinateMapKey = None,
               quantization_mode: SparseTensorQuantizationMode = None) -> SparseTensor:
        """The field quantized to cells of ``tensor_stride`` (a new map), or onto the existing map
        ``coordinate_map_key`` (every point's cell must be on it)."""
        if quantization_mode is None:
            quantization_mode = self.quantization_mode
        require(quantization_mode != Q.SPLAT_LINEAR_INTERPOLATION, "Please use .splat() for splat quantization.")
        if coordinate_map_key is None:
            coordinate_map_key, (unique_index, inverse) = self._manager.field_to_sparse_insert_and_map(
                self.coordinate_field_map_key, convert_to_int_list(tensor_stride, self.D))
            n_rows = len(unique_index)
        else:
            rows, found = self._manager.field_to_sparse_map(self.coordinate_field_map_key, coordinate_map_key)
            require(found.shape[0] == len(self._F),
                    f"{len(self._F) - found.shape[0]} points of the field have no cell in {coordinate_map_key!r}")
            inverse = torch.empty_like(rows)
            inverse[found] = rows
            n_rows = self._manager.size(coordinate_map_key)
            first = torch.full((n_rows,), len(self._F), dtype=torch.long, device=inverse.device)
            unique_index = first.scatter_reduce_(0, inverse, torch.arange(len(self._F), device=inverse.device), "amin")
        features = quantize_features(self._F, unique_index, inverse, quantization_mode)
        self._inverse_mapping[coordinate_map_key] = inverse
        return SparseTensor(features, coordinate_map_key=coordinate_map_key, coordinate_manager=self._manager)

    def splat(self) -> SparseTensor:
        """Features splatted to the ``2^D`` integer corners of each point by linear weights (a new
        map of the corners); ``SparseTensor.interpolate`` reads them back."""
        corners = create_splat_coordinates(self.C)
        key, _ = self._manager.insert_and_map(corners)
        n_rows = self._manager.size(key)
        tensor_map, field_map, weights = self._manager.interpolation_map_weight(key, self.C.to(self._F.dtype))
        size = torch.Size([n_rows, len(self._F)])
        self._splat[key] = (tensor_map, field_map, weights, size)
        return SparseTensor(spmm(tensor_map, field_map, weights, size, self._F), coordinate_map_key=key,
                            coordinate_manager=self._manager)

    def inverse_mapping(self, sparse_tensor_map_key: CoordinateMapKey) -> torch.Tensor:
        """``[N]`` int64: each point's row in ``sparse_tensor_map_key``'s map (made from this field by
        :meth:`sparse`, or a stride of such a map)."""
        if sparse_tensor_map_key in self._inverse_mapping:
            return self._inverse_mapping[sparse_tensor_map_key]
        field_key = self.coordinate_field_map_key
        if self._manager.exists_field_to_sparse(field_key, sparse_tensor_map_key):
            inv = self._manager.get_field_to_sparse_map(field_key, sparse_tensor_map_key)[1]
        else:
            keys = self._manager.field_to_sparse_keys(field_key)
            one = [k for k in keys if np.prod(k.get_tensor_stride()) == 1]
            one_key = one[-1] if one else CoordinateMapKey([1] * self.D, "")
            if one_key not in self._inverse_mapping:
                self._inverse_mapping[one_key] = self._manager.get_field_to_sparse_map(field_key, one_key)[1]
            _, strided = self._manager.stride_map(one_key, sparse_tensor_map_key)
            inv = strided[self._inverse_mapping[one_key]]
        self._inverse_mapping[sparse_tensor_map_key] = inv
        return inv

    def __repr__(self) -> str:
        return (f"{type(self).__name__}({os.linesep}  coordinates={self.C}{os.linesep}  features={self.F}"
                f"{os.linesep}  coordinate_field_map_key={self.coordinate_field_map_key}{os.linesep}  "
                f"coordinate_manager={self._manager}  spatial dimension={self._D})")
