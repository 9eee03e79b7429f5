"""ME's ``SparseTensor``: features ``F [N, C]`` at integer coordinates ``C [N, 1 + D]`` int32
``(b, x1, .., xD)`` at the input's resolution, a tensor stride, and the coordinate manager whose
map ``coordinate_map_key`` names them."""

from __future__ import annotations

import os
import warnings

import torch

from sgn.compat.MinkowskiEngine.common import StrideType, convert_to_int_list
from sgn.compat.MinkowskiEngine.constants import GPUMemoryAllocatorType, MinkowskiAlgorithm
from sgn.compat.MinkowskiEngine.coordinate_manager import CoordinateManager
from sgn.compat.MinkowskiEngine.coordinate_map_key import CoordinateMapKey
from sgn.compat.MinkowskiEngine.errors import require
from sgn.compat.MinkowskiEngine.interpolation import interpolate_features
from sgn.compat.MinkowskiEngine.spmm import spmm
from sgn.compat.MinkowskiEngine.tensor import (COORDINATE_KEY_DIFFERENT_ERROR, SparseTensorQuantizationMode, Tensor,
                                               new_manager, register, tensor_type)
from sgn.sparse.scatter import scatter_max, scatter_mean, scatter_sum

Q = SparseTensorQuantizationMode


def quantize_features(features: torch.Tensor, unique_index: torch.Tensor, inverse: torch.Tensor,
                      mode: SparseTensorQuantizationMode) -> torch.Tensor:
    """``features [N, C]`` of coordinates that fall into ``U`` cells -> ``[U, C]`` by ``mode``."""
    n_unique = unique_index.shape[0]
    if mode == Q.SPLAT_LINEAR_INTERPOLATION:
        raise ValueError("quantization_mode SPLAT_LINEAR_INTERPOLATION does not apply to a SparseTensor: use "
                         "TensorField(...).splat()")
    if n_unique == features.shape[0] or mode == Q.RANDOM_SUBSAMPLE:
        return features[unique_index]  # (no cell holds two rows: every mode keeps the rows)
        return features[unique_index]
    if mode == Q.UNWEIGHTED_AVERAGE:
        return scatter_mean(features, inverse, n_unique)
    if mode == Q.UNWEIGHTED_SUM:
        return scatter_sum(features, inverse, n_unique)
    if mode == Q.MAX_POOL:
        return scatter_max(features, inverse, n_unique)[0]
    raise ValueError(f"quantization_mode NO_QUANTIZATION needs unique coordinates; {features.shape[0] - n_unique} "
                     f"rows repeat a coordinate")


@register
class SparseTensor(Tensor):
    """ME's sparse tensor.

    Args:
        features: ``[N, C]`` floating tensor.
        coordinates: ``[N, 1 + D]`` int32 ``(b, x1, .., xD)`` (floats are floored, with ME's
            warning); rows that repeat a coordinate are combined by ``quantization_mode``. Either
            this or ``coordinate_map_key`` and ``coordinate_manager``.
        tensor_stride: the spacing of the coordinates (int or D ints).
        coordinate_map_key, coordinate_manager: an existing map of ``N`` rows to put the features on.
        quantization_mode: :class:`SparseTensorQuantizationMode` (default ``RANDOM_SUBSAMPLE``:
            the first of each cell's rows here).
        allocator_type, minkowski_algorithm: accepted, no effect.
        requires_grad: sets ``features.requires_grad``.
        device: moves features and coordinates there.
    """

    def __init__(self, features: torch.Tensor, coordinates: torch.Tensor = None, tensor_stride: StrideType = 1,
                 coordinate_map_key: CoordinateMapKey = None, coordinate_manager: CoordinateManager = None,
                 quantization_mode: SparseTensorQuantizationMode = SparseTensorQuantizationMode.RANDOM_SUBSAMPLE,
                 allocator_type: GPUMemoryAllocatorType = None, minkowski_algorithm: MinkowskiAlgorithm = None,
                 requires_grad=None, device=None):
        require(isinstance(features, torch.Tensor), f"features must be a torch.Tensor, got {type(features).__name__}")
        require(features.ndim == 2, f"The feature should be a matrix, The input feature is an order-{features.ndim} "
                                    f"tensor.")
        require(isinstance(quantization_mode, SparseTensorQuantizationMode),
                f"quantization_mode must be a SparseTensorQuantizationMode, got {quantization_mode!r}")
        self.quantization_mode = quantization_mode
        if coordinates is not None:
            require(isinstance(coordinates, torch.Tensor),
                    f"coordinates must be a torch.Tensor, got {type(coordinates).__name__}")
        if coordinate_map_key is not None:
            require(isinstance(coordinate_map_key, CoordinateMapKey),
                    f"coordinate_map_key must be a CoordinateMapKey, got {type(coordinate_map_key).__name__}")
            require(coordinate_manager is not None, "Must provide coordinate_manager if coordinate_map_key is provided")
            require(coordinates is None, "Must not provide coordinates if coordinate_map_key is provided")
        if coordinate_manager is not None:
            require(isinstance(coordinate_manager, CoordinateManager),
                    f"coordinate_manager must be a CoordinateManager, got {type(coordinate_manager).__name__}")
        if coordinates is None and (coordinate_map_key is None or coordinate_manager is None):
            raise ValueError("Either coordinates or (coordinate_map_key, coordinate_manager) pair must be provided.")
        if device is not None:
            features = features.to(device)
            if coordinates is not None:
                coordinates = coordinates.to(device)
        if coordinates is not None:
            require(coordinates.dim() == 2 and coordinates.shape[1] >= 2,
                    f"coordinates must be [N, 1 + D] (batch index first), got {tuple(coordinates.shape)}")
        self._D = coordinates.size(1) - 1 if coordinates is not None else coordinate_manager.D
        if coordinate_manager is None:
            coordinate_manager = new_manager(self._D, coordinates.device, minkowski_algorithm, allocator_type)
        self._manager = coordinate_manager
        self.unique_index = None
        self.inverse_mapping = None
        if coordinates is not None:
            require(features.shape[0] == coordinates.shape[0],
                    f"The number of rows in features ({features.shape[0]}) and coordinates ({coordinates.shape[0]}) "
                    f"must match.")
            require(features.device == coordinates.device,
                    f"features are on {features.device} but coordinates on {coordinates.device}")
            coordinates, features, coordinate_map_key = self.initialize_coordinates(
                coordinates, features, CoordinateMapKey(convert_to_int_list(tensor_stride, self._D), ""))
        else:
            require(coordinate_map_key.is_key_set(), "The coordinate key must be valid.")
            n = coordinate_manager.size(coordinate_map_key)
            require(features.shape[0] == n, f"features has {features.shape[0]} rows but the coordinate map "
                                            f"{coordinate_map_key!r} has {n}")
        if requires_grad is not None:
            features.requires_grad_(requires_grad)
        self._F = features
        self._C = coordinates
        self.coordinate_map_key = coordinate_map_key
        self._batch_rows = None

    @classmethod
    def _on_map(cls, features: torch.Tensor, key: CoordinateMapKey, manager: CoordinateManager) -> "SparseTensor":
        """A tensor on an existing map (unchecked: for layers, whose outputs have the map's rows)."""
        out = cls.__new__(cls)
        out.quantization_mode = Q.RANDOM_SUBSAMPLE
        out._D = manager.D
        out._manager = manager
        out.unique_index = out.inverse_mapping = None
        out._F, out._C = features, None
        out.coordinate_map_key = key
        out._batch_rows = None
        return out

    def _with_features(self, features: torch.Tensor) -> "SparseTensor":
        return SparseTensor._on_map(features, self.coordinate_map_key, self._manager)

    @property
    def coordinate_key(self) -> CoordinateMapKey:
        return self.coordinate_map_key

    def initialize_coordinates(self, coordinates: torch.Tensor, features: torch.Tensor,
                               coordinate_map_key: CoordinateMapKey):
        if coordinates.dtype != torch.int32:
            warnings.warn("coordinates implicitly converted to torch.IntTensor. To remove this warning, use "
                          "`.int()` to convert the coords into an torch.IntTensor")
            coordinates = torch.floor(coordinates).int() if coordinates.is_floating_point() else coordinates.int()
        key, (unique_index, inverse_mapping) = self._manager.insert_and_map(coordinates,
                                                                            *coordinate_map_key.get_key())
        self.unique_index = unique_index.long()
        self.inverse_mapping = inverse_mapping
        coordinates = coordinates[self.unique_index]
        features = quantize_features(features, self.unique_index, inverse_mapping, self.quantization_mode)
        return coordinates, features, key

    # ------------------------------------------------------------------ conversions
    def sparse(self, min_coords=None, max_coords=None, contract_coords: bool = True):
        """A torch sparse COO tensor ``[B, *spatial, C]`` (the features a dense last dimension),
        its min coordinates and the tensor stride: ``(sparse, min_coords, tensor_stride)``."""
        ts = torch.tensor(self.tensor_stride, dtype=torch.int32, device=self.device)
        coords, batch = self.C[:, 1:], self.C[:, :1]
        if min_coords is None:
            min_coords = coords.min(0, keepdim=True).values
        else:
            min_coords = min_coords.to(self.device).view(1, -1)
        require(bool((min_coords % ts == 0).all()), "The minimum coordinates must be divisible by the tensor stride.")
        coords = coords - min_coords
        size = None
        if max_coords is not None:
            max_coords = max_coords.to(self.device).view(1, -1)
            require(bool((max_coords % ts == 0).all()),
                    "The maximum coordinates must be divisible by the tensor stride.")
        if contract_coords:
            coords = torch.div(coords, ts, rounding_mode="floor")
            if max_coords is not None:
                max_coords = torch.div(max_coords, ts, rounding_mode="floor")
            min_coords = torch.div(min_coords, ts, rounding_mode="floor")
        if max_coords is not None:
            extent = (max_coords - min_coords + 1).view(-1).tolist()
            size = torch.Size([int(batch.max()) + 1, *extent, self.F.size(1)])
        idx = torch.cat([batch, coords], 1).long().t()
        st = torch.sparse_coo_tensor(idx, self.F, size, check_invariants=False) if size is not None else \
            torch.sparse_coo_tensor(idx, self.F, check_invariants=False)
        return st, min_coords, torch.IntTensor(self.tensor_stride)

    def dense(self, shape: torch.Size = None, min_coordinate=None, contract_stride: bool = True):
        """``(dense [B, C, *spatial], min_coordinate, tensor_stride)`` (differentiable); a feature's
        place is ``min_coordinate + tensor_stride * index`` (ME's rules: without ``min_coordinate``
        the grid starts at 0 and coordinates must be >= 0; ``0`` uses the origin)."""
        if shape is not None:
            require(isinstance(shape, torch.Size) and len(shape) == self._D + 2,
                    f"shape must be a torch.Size of {self._D + 2} entries (batch, channel, spatial), got {shape!r}")
            if shape[1] != self._F.size(1):
                shape = torch.Size([shape[0], self._F.size(1), *shape[2:]])
        if len(self) == 0:
            require(shape is not None, "shape is required to densify an empty tensor")
            return (torch.zeros(shape, dtype=self.dtype, device=self.device),
                    torch.zeros(self._D, dtype=torch.int32, device=self.device), self.tensor_stride)
        ts = torch.tensor(self.tensor_stride, dtype=torch.int32, device=self.device)
        batch = self.C[:, 0].long()
        if min_coordinate is None:
            min_coordinate = self.C.min(0, keepdim=True).values[:, 1:]
            if not bool((min_coordinate >= 0).all()):
                raise ValueError(f"Coordinate has a negative value: {min_coordinate}. Please provide "
                                 f"min_coordinate argument")
            coords = self.C[:, 1:]
        elif isinstance(min_coordinate, int) and min_coordinate == 0:
            coords = self.C[:, 1:]
        else:
            require(isinstance(min_coordinate, torch.Tensor) and min_coordinate.numel() == self._D,
                    f"min_coordinate must be an IntTensor of {self._D} entries, got {min_coordinate!r}")
            min_coordinate = min_coordinate.to(self.device).int().view(1, -1)
            coords = self.C[:, 1:] - min_coordinate
        require(bool((torch.as_tensor(min_coordinate, device=self.device) % ts == 0).all()),
                "The minimum coordinates must be divisible by the tensor stride.")
        if contract_stride:
            coords = torch.div(coords, ts, rounding_mode="floor")
        coords = coords.long()
        require(bool((coords >= 0).all()), "coordinates below min_coordinate cannot be densified")
        if shape is None:
            size = (coords.max(0).values + 1).tolist()
            shape = torch.Size([int(batch.max()) + 1, self._F.size(1), *size])
        require(bool((coords < torch.tensor(shape[2:], device=self.device)).all()) and int(batch.max()) < shape[0],
                f"coordinates fall outside the dense shape {tuple(shape)}")
        out = self._F.new_zeros((shape[0], *shape[2:], shape[1]))
        out = out.index_put((batch, *coords.t()), self._F)
        return out.movedim(-1, 1), min_coordinate, torch.IntTensor(self.tensor_stride)

    def to(self, *args, **kwargs) -> "SparseTensor":
        """Features moved / cast as ``torch.Tensor.to`` (sgn's addition; ME 0.5.4 has no ``to``). A
        new device gets a copy of the coordinate manager's maps there (kernel maps are rebuilt)."""
        features = self._F.to(*args, **kwargs)
        if features.device == self._F.device:
            return self._with_features(features)
        return SparseTensor._on_map(features, self.coordinate_map_key, self._manager.to(features.device))

    def cpu(self) -> "SparseTensor":
        return self.to("cpu")

    def cuda(self, device=None) -> "SparseTensor":
        return self.to("cuda" if device is None else (f"cuda:{device}" if isinstance(device, int) else device))

    # ------------------------------------------------------------------ fields
    def interpolate(self, X):
        """Features at the points of the tensor field ``X`` (splat weights if ``X.splat()`` made this
        map, else :meth:`features_at_coordinates`)."""
        TensorField = tensor_type("TensorField")
        require(isinstance(X, TensorField), f"X must be a TensorField, got {type(X).__name__}")
        if self.coordinate_map_key in X._splat:
            tensor_map, field_map, weights, size = X._splat[self.coordinate_map_key]
            features = spmm(field_map, tensor_map, weights, torch.Size([size[1], size[0]]), self._F)
        else:
            features = self.features_at_coordinates(X.C.to(self.dtype))
        return TensorField(features, coordinate_field_map_key=X.coordinate_field_map_key,
                           coordinate_manager=X.coordinate_manager)

    def slice(self, X):
        """This tensor's features at the points of ``X``: a TensorField (``X`` a TensorField this map
        was made from or is a stride of), or ``X``'s input rows (``X`` a SparseTensor made from
        coordinates, on this map)."""
        TensorField = tensor_type("TensorField")

        require(X.quantization_mode in (Q.RANDOM_SUBSAMPLE, Q.UNWEIGHTED_AVERAGE),
                "slice only available for sparse tensors with quantization RANDOM_SUBSAMPLE or UNWEIGHTED_AVERAGE")
        if isinstance(X, TensorField):
            return TensorField(self.F[X.inverse_mapping(self.coordinate_map_key).long()],
                               coordinate_field_map_key=X.coordinate_field_map_key,
                               coordinate_manager=X.coordinate_manager, quantization_mode=X.quantization_mode)
        if isinstance(X, SparseTensor):
            require(X.coordinate_map_key == self.coordinate_map_key,
                    "Slice can only be applied on the same coordinates (coordinate_map_key)")
            require(X.inverse_mapping is not None, "X was not made from coordinates: it has no inverse_mapping")
            inv = X.inverse_mapping
            return TensorField(self.F[inv], coordinates=self.C[inv], coordinate_manager=self.coordinate_manager,
                               quantization_mode=self.quantization_mode)
        raise ValueError("Invalid input. The input must be an instance of TensorField or SparseTensor.")

    def cat_slice(self, X):
        """As :meth:`slice`, with ``X``'s own features concatenated after this tensor's."""
        TensorField = tensor_type("TensorField")

        require(X.quantization_mode in (Q.RANDOM_SUBSAMPLE, Q.UNWEIGHTED_AVERAGE),
                "slice only available for sparse tensors with quantization RANDOM_SUBSAMPLE or UNWEIGHTED_AVERAGE")
        if isinstance(X, TensorField):
            inv = X.inverse_mapping(self.coordinate_map_key).long()
            return TensorField(torch.cat((self.F[inv], X.F), dim=1), coordinate_field_map_key=X.coordinate_field_map_key,
                               coordinate_manager=X.coordinate_manager, quantization_mode=X.quantization_mode)
        if isinstance(X, SparseTensor):
            require(X.coordinate_map_key == self.coordinate_map_key,
                    "Slice can only be applied on the same coordinates (coordinate_map_key)")
            require(X.inverse_mapping is not None, "X was not made from coordinates: it has no inverse_mapping")
            inv = X.inverse_mapping
            return TensorField(torch.cat((self.F[inv], X.F[inv]), dim=1), coordinates=self.C[inv],
                               coordinate_manager=self.coordinate_manager, quantization_mode=self.quantization_mode)
        raise ValueError("Invalid input. The input must be an instance of TensorField or SparseTensor.")

    def features_at_coordinates(self, query_coordinates: torch.Tensor) -> torch.Tensor:
        """Linearly interpolated features at ``query_coordinates [M, 1 + D]`` (this tensor's float
        dtype): ``[M, C]``, 0 where no corner is on this map (differentiable in the features)."""
        require(self.dtype == query_coordinates.dtype,
                f"Invalid query_coordinates dtype {query_coordinates.dtype}; use {self.dtype}")
        require(query_coordinates.device == self.device,
                f"query coordinates device ({query_coordinates.device}) does not match the sparse tensor device "
                f"({self.device}).")
        return interpolate_features(self.F, self.coordinate_map_key, self.coordinate_manager, query_coordinates)[0]

    def __repr__(self) -> str:
        return (f"{type(self).__name__}({os.linesep}  coordinates={self.C}{os.linesep}  features={self.F}"
                f"{os.linesep}  coordinate_map_key={self.coordinate_map_key}{os.linesep}  coordinate_manager="
                f"{self._manager}  spatial dimension={self._D})")

    def _union_functor(self, other, binary_fn):
        out_key = CoordinateMapKey(self.coordinate_map_key.get_coordinate_size())
        (a, b) = self._manager.union_map([self.coordinate_map_key, other.coordinate_map_key], out_key)
        n = self._manager.size(out_key)
        out = self._F.new_zeros((n, self._F.size(1)))
        out = out.index_put((a[1],), self._F[a[0]])
        out = out.index_put((b[1],), binary_fn(out[b[1]], other.F[b[0]]))
        return SparseTensor._on_map(out, out_key, self._manager)


def _get_coordinate_map_key(input: SparseTensor, coordinates=None, tensor_stride: StrideType = 1,
                            expand_coordinates: bool = False) -> CoordinateMapKey:
    """The output key of a layer: the map of ``coordinates`` (a tensor: inserted at
    ``tensor_stride``; a SparseTensor: its key; a key), else an unset key the layer sets."""
    if coordinates is not None and not expand_coordinates:
        require(isinstance(coordinates, (CoordinateMapKey, torch.Tensor, SparseTensor)),
                f"coordinates must be an IntTensor, a CoordinateMapKey or a SparseTensor, got "
                f"{type(coordinates).__name__}")
        if isinstance(coordinates, torch.Tensor):
            require(coordinates.ndim == 2, f"coordinates must be [N, 1 + D], got {tuple(coordinates.shape)}")
            key, _ = input._manager.insert_and_map(coordinates, convert_to_int_list(tensor_stride, input.D), "")
            return key
        if isinstance(coordinates, SparseTensor):
            require(coordinates.coordinate_manager is input.coordinate_manager,
                    "the output coordinates must share the input's coordinate manager")
            return coordinates.coordinate_map_key
        return coordinates
    return CoordinateMapKey(input.coordinate_map_key.get_coordinate_size())


__all__ = ["SparseTensor", "COORDINATE_KEY_DIFFERENT_ERROR"]
