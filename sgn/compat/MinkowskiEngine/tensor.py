"""What ME's ``SparseTensor`` and ``TensorField`` share (``MinkowskiTensor``): the quantization and
operation modes, the global coordinate manager, features / coordinates accessors, batch-wise
decomposition and feature arithmetic."""

from __future__ import annotations

import copy
from enum import Enum

import torch

from sgn.compat.MinkowskiEngine.coordinate_map_key import CoordinateMapKey
from sgn.compat.MinkowskiEngine.errors import require


class SparseTensorOperationMode(Enum):
    """``SEPARATE_COORDINATE_MANAGER``: each new tensor from coordinates gets its own manager;
    ``SHARE_COORDINATE_MANAGER``: they share the global one (clear it with
    :func:`clear_global_coordinate_manager` after each pass)."""

    SEPARATE_COORDINATE_MANAGER = 0
    SHARE_COORDINATE_MANAGER = 1


class SparseTensorQuantizationMode(Enum):
    """How features of coordinates that fall in one cell are combined.

    ``RANDOM_SUBSAMPLE`` keeps the first of them here (deterministic; ME's CPU build keeps the
    first too, its CUDA build a random one); ``UNWEIGHTED_AVERAGE`` / ``UNWEIGHTED_SUM`` average /
    sum them; ``MAX_POOL`` takes the channel-wise max; ``NO_QUANTIZATION`` requires unique
    coordinates; ``SPLAT_LINEAR_INTERPOLATION`` is ``TensorField.splat()``'s.
    """

    RANDOM_SUBSAMPLE = 0
    UNWEIGHTED_AVERAGE = 1
    UNWEIGHTED_SUM = 2
    NO_QUANTIZATION = 3
    MAX_POOL = 4
    SPLAT_LINEAR_INTERPOLATION = 5


_sparse_tensor_operation_mode = SparseTensorOperationMode.SEPARATE_COORDINATE_MANAGER
_global_coordinate_manager = None

COORDINATE_MANAGER_DIFFERENT_ERROR = (
    "SparseTensors must share the same coordinate manager for this operation. Create the second tensor with "
    "coordinate_manager=first.coordinate_manager, or set_sparse_tensor_operation_mode(SHARE_COORDINATE_MANAGER).")
COORDINATE_KEY_DIFFERENT_ERROR = "SparseTensors must have the same coordinate_map_key."


def set_sparse_tensor_operation_mode(operation_mode: SparseTensorOperationMode) -> None:
    require(isinstance(operation_mode, SparseTensorOperationMode),
            f"Input must be an instance of SparseTensorOperationMode not {operation_mode}")
    global _sparse_tensor_operation_mode
    _sparse_tensor_operation_mode = operation_mode


def sparse_tensor_operation_mode() -> SparseTensorOperationMode:
    return copy.deepcopy(_sparse_tensor_operation_mode)


def global_coordinate_manager():
    return _global_coordinate_manager


def set_global_coordinate_manager(coordinate_manager) -> None:
    global _global_coordinate_manager
    _global_coordinate_manager = coordinate_manager


def clear_global_coordinate_manager() -> None:
    """Drop the global coordinate manager (``SHARE_COORDINATE_MANAGER`` mode: after each pass)."""
    global _global_coordinate_manager
    _global_coordinate_manager = None


def new_manager(D: int, device, minkowski_algorithm=None, allocator_type=None):
    """The manager of a new tensor: the global one in ``SHARE_COORDINATE_MANAGER`` mode (made on
    first use), else a new one."""
    from sgn.compat.MinkowskiEngine.coordinate_manager import CoordinateManager
    from sgn.compat.MinkowskiEngine.constants import CoordinateMapType

    kind = CoordinateMapType.CUDA if torch.device(device).type == "cuda" else CoordinateMapType.CPU
    if _sparse_tensor_operation_mode == SparseTensorOperationMode.SHARE_COORDINATE_MANAGER:
        if _global_coordinate_manager is None:
            set_global_coordinate_manager(CoordinateManager(D=D, coordinate_map_type=kind,
                                                            allocator_type=allocator_type,
                                                            minkowski_algorithm=minkowski_algorithm))
        return _global_coordinate_manager
    return CoordinateManager(D=D, coordinate_map_type=kind, allocator_type=allocator_type,
                             minkowski_algorithm=minkowski_algorithm)


_TYPES: dict[str, type] = {}


def register(cls: type) -> type:
    """Record a tensor type by name, so that ``SparseTensor`` can make ``TensorField``s and back
    without the two modules importing each other."""
    _TYPES[cls.__name__] = cls
    return cls


def tensor_type(name: str) -> type:
    """``"SparseTensor"`` or ``"TensorField"`` (registered when the package is imported)."""
    return _TYPES[name]


class Tensor:
    """The base of ``SparseTensor`` and ``TensorField``: features ``F [N, C]``, coordinates
    ``C [N, 1 + D]`` (batch index first), a coordinate manager and a key into it."""

    @property
    def coordinate_manager(self):
        return self._manager

    @property
    def tensor_stride(self) -> list[int]:
        return self.coordinate_map_key.get_tensor_stride()

    @tensor_stride.setter
    def tensor_stride(self, p):
        raise SyntaxError("Direct modification of tensor_stride is not permitted")

    def _get_coordinates(self) -> torch.Tensor:
        return self._manager.get_coordinates(self.coordinate_map_key)

    @property
    def C(self) -> torch.Tensor:
        """``[N, 1 + D]`` int32 ``(b, x1, .., xD)`` at the input's resolution."""
        return self.coordinates

    @property
    def coordinates(self) -> torch.Tensor:
        if self._C is None:
            self._C = self._get_coordinates()
        return self._C

    @property
    def F(self) -> torch.Tensor:
        """``[N, C]`` features, one row per coordinate."""
        return self._F

    @property
    def features(self) -> torch.Tensor:
        return self._F

    @property
    def _batchwise_row_indices(self) -> list[torch.Tensor]:
        if self._batch_rows is None:
            _, self._batch_rows = self._manager.origin_map(self.coordinate_map_key)
        return self._batch_rows

    @property
    def _sorted_batchwise_row_indices(self) -> list[torch.Tensor]:
        return self._batchwise_row_indices  # (ascending already)

    @property
    def decomposition_permutations(self) -> list[torch.Tensor]:
        """Per batch index, the rows of that batch item (ascending): ``F[perm]`` is its features."""
        return self._batchwise_row_indices

    @property
    def decomposed_coordinates(self) -> list[torch.Tensor]:
        """Per batch index, its coordinates without the batch column ``[N_b, D]``."""
        return [self.C[rows, 1:] for rows in self._batchwise_row_indices]

    def coordinates_at(self, batch_index: int) -> torch.Tensor:
        return self.C[self._batchwise_row_indices[batch_index], 1:]

    @property
    def decomposed_features(self) -> list[torch.Tensor]:
        return [self._F[rows] for rows in self._batchwise_row_indices]

    def features_at(self, batch_index: int) -> torch.Tensor:
        return self._F[self._batchwise_row_indices[batch_index]]

    def coordinates_and_features_at(self, batch_index: int) -> tuple[torch.Tensor, torch.Tensor]:
        rows = self._batchwise_row_indices[batch_index]
        return self.C[rows, 1:], self._F[rows]

    @property
    def decomposed_coordinates_and_features(self) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        rows = self._batchwise_row_indices
        return [self.C[r, 1:] for r in rows], [self._F[r] for r in rows]

    @property
    def dimension(self) -> int:
        return self._D

    @property
    def D(self) -> int:
        return self._D

    @property
    def requires_grad(self) -> bool:
        return self._F.requires_grad

    def requires_grad_(self, requires_grad: bool = True):
        self._F.requires_grad_(requires_grad)

    def float(self):
        self._F = self._F.float()
        return self

    def double(self):
        self._F = self._F.double()
        return self

    def __len__(self) -> int:
        return len(self._F)

    def size(self) -> torch.Size:
        return self._F.size()

    @property
    def shape(self) -> torch.Size:
        return self._F.shape

    @property
    def device(self) -> torch.device:
        return self._F.device

    @property
    def dtype(self) -> torch.dtype:
        return self._F.dtype

    def detach(self):
        """Detaches the features in place and returns this tensor (ME's semantics)."""
        self._F = self._F.detach()
        return self

    def get_device(self) -> int:
        return self._F.get_device()

    # ------------------------------------------------------------------ arithmetic
    def _same_key(self, other) -> None:
        require(isinstance(other, type(self)), f"expected a {type(self).__name__}, got {type(other).__name__}")
        require(self._manager is other._manager, COORDINATE_MANAGER_DIFFERENT_ERROR)
        require(self.coordinate_map_key == other.coordinate_map_key, COORDINATE_KEY_DIFFERENT_ERROR)

    def __iadd__(self, other):
        self._same_key(other)
        self._F += other.F
        return self

    def __isub__(self, other):
        self._same_key(other)
        self._F -= other.F
        return self

    def __imul__(self, other):
        self._same_key(other)
        self._F *= other.F
        return self

    def __itruediv__(self, other):
        self._same_key(other)
        self._F /= other.F
        return self

    __idiv__ = __itruediv__

    def _with_features(self, features: torch.Tensor):
        """A tensor of this type on the same coordinates with ``features``."""
        raise NotImplementedError

    def _binary_functor(self, other, binary_fn):
        require(isinstance(other, (type(self), torch.Tensor)),
                f"the other operand must be a {type(self).__name__} or a torch.Tensor, got {type(other).__name__}")
        if isinstance(other, torch.Tensor):
            return self._with_features(binary_fn(self._F, other))
        require(self._manager is other._manager, COORDINATE_MANAGER_DIFFERENT_ERROR)
        if self.coordinate_map_key == other.coordinate_map_key:
            return self._with_features(binary_fn(self._F, other.F))
        return self._union_functor(other, binary_fn)

    def _union_functor(self, other, binary_fn):
        raise ValueError(COORDINATE_KEY_DIFFERENT_ERROR)

    def __add__(self, other):
        """Feature sum; tensors on different maps of one manager are summed on the union of their
        coordinates (a missing row counts as 0)."""
        return self._binary_functor(other, lambda x, y: x + y)

    def __sub__(self, other):
        return self._binary_functor(other, lambda x, y: x - y)

    def __mul__(self, other):
        return self._binary_functor(other, lambda x, y: x * y)

    def __truediv__(self, other):
        return self._binary_functor(other, lambda x, y: x / y)

    def __power__(self, power):  # (sic: ME's name; Python's ``**`` does not call it)
        return self._with_features(self._F ** power)


def is_key(key) -> bool:
    return isinstance(key, CoordinateMapKey)
