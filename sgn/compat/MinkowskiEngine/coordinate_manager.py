"""``CoordinateManager``: ME's registry of the coordinate maps of one network pass and of the kernel
maps between them, with ME's rules for which map a layer's output lands on:

- ``insert_and_map``: a new map of the unique rows of the given coordinates, in first-occurrence
  order (ME's CPU order); when ``(tensor_stride, string_id)`` is taken, a new string id.
- ``stride(key, s)``: the map at ``tensor_stride * s`` with the same string id, made from
  ``floor(c / ts') * ts'`` of the input's coordinates when it does not exist yet (so a stride-1
  conv stays on its input's map, and two convs of the same stride land on the same map).
- ``stride_region``: the coordinates a kernel reaches (generative transposed convs,
  ``expand_coordinates``); a transposed conv without it lands on the map ``(ts / s, "")``.
- ``union_map`` (``merge``), ``prune``, ``origin`` (one row ``(b, 0, .., 0)`` per batch index).

Maps this manager makes (strided, expanded, merged, origin) have their rows sorted by
``(b, x1, ..)``; ME's come in its hash table's order. Kernel maps are sgn.sparse's
``KernelMap`` (``nbr [N_out, K]``, the kernel's offsets in ME's order), cached per
``(in key, out key, kernel)`` as ME caches them; a transposed conv uses the map of the strided conv
it inverts, reversed.
"""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Sequence

import numpy as np
import torch

from sgn.compat.MinkowskiEngine.common import convert_to_int_list
from sgn.compat.MinkowskiEngine.constants import (CoordinateMapType, GPUMemoryAllocatorType, MinkowskiAlgorithm,
                                                  RegionType)
from sgn.compat.MinkowskiEngine.coordinate_map import CoordinateMap, find_rows, neighbour_map, unique_rows
from sgn.compat.MinkowskiEngine.coordinate_map_key import CoordinateMapKey
from sgn.compat.MinkowskiEngine.errors import require, unsupported
from sgn.compat.MinkowskiEngine.kernel_generator import region_offsets
from sgn.sparse.kernel_maps import KernelMap

_allocator_type = GPUMemoryAllocatorType.PYTORCH
_coordinate_map_type = CoordinateMapType.CPU
_minkowski_algorithm = MinkowskiAlgorithm.DEFAULT


def set_coordinate_map_type(coordinate_map_type: CoordinateMapType) -> None:
    """Accepted for ME's API; a map lives on the device of its coordinates."""
    global _coordinate_map_type
    _coordinate_map_type = coordinate_map_type


def set_gpu_allocator(backend: GPUMemoryAllocatorType) -> None:
    """Accepted for ME's API: sgn allocates through torch's allocator."""
    require(isinstance(backend, GPUMemoryAllocatorType), f"Input must be an instance of GPUMemoryAllocatorType "
                                                         f"not {backend}")
    global _allocator_type
    _allocator_type = backend


def set_memory_manager_backend(backend: GPUMemoryAllocatorType) -> None:
    warnings.warn("`set_memory_manager_backend` has been deprecated. Use `set_gpu_allocator` instead.")
    set_gpu_allocator(backend)


class CoordsManager:
    def __init__(self, *args, **kwargs):
        raise DeprecationWarning("`CoordsManager` has been deprecated. Use `CoordinateManager` instead.")


def lround(x: torch.Tensor) -> torch.Tensor:
    """Round half away from zero (C's ``lroundf``, which ME rounds batch indices with; torch.round
    rounds half to even)."""
    return torch.sign(x) * torch.floor(x.abs() + 0.5)


def _floor_to(coords: torch.Tensor, stride: Sequence[int]) -> torch.Tensor:
    """``(b, floor(x / s) * s, ..)``: the cell of stride ``s`` each row falls in."""
    s = torch.tensor([1] + list(stride), dtype=torch.long, device=coords.device)
    c = coords.long()
    return (torch.div(c, s, rounding_mode="floor") * s).int()


class _FieldMap:
    __slots__ = ("coordinates", "tensor_stride")

    def __init__(self, coordinates: torch.Tensor, tensor_stride):
        self.coordinates = coordinates
        self.tensor_stride = tuple(tensor_stride)


class CoordinateManager:
    """The coordinate maps (and kernel maps) shared by the sparse tensors of one network pass.

    Args:
        D: the spatial dimension (coordinates are ``[N, 1 + D]``).
        num_threads, coordinate_map_type, allocator_type, minkowski_algorithm: accepted (ME's
            arguments); maps live on their coordinates' device, sgn picks its own kernels.
    """

    def __init__(self, D: int = 0, num_threads: int = -1, coordinate_map_type: CoordinateMapType = None,
                 allocator_type: GPUMemoryAllocatorType = None, minkowski_algorithm: MinkowskiAlgorithm = None):
        if D < 1:
            raise ValueError(f"Invalid rank D > 0, D = {D}.")
        self.D = int(D)
        self.minkowski_algorithm = _minkowski_algorithm if minkowski_algorithm is None else minkowski_algorithm
        self.coordinate_map_type = _coordinate_map_type if coordinate_map_type is None else coordinate_map_type
        self._maps: dict[tuple, CoordinateMap] = {}
        self._fields: dict[tuple, _FieldMap] = {}
        self._field_to_sparse: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}
        self._kernel_maps: dict[tuple, object] = {}
        self._ids = itertools.count(1)

    # ------------------------------------------------------------------ keys and maps
    def _key(self, stride, string_id: str) -> CoordinateMapKey:
        return CoordinateMapKey(list(stride), string_id)

    def get_random_string_id(self, tensor_stride, string_id: str = "") -> CoordinateMapKey:
        """A key of ``tensor_stride`` whose string id no map has yet (ME draws a random one; this
        counts, so ids are reproducible)."""
        stride = tuple(int(s) for s in tensor_stride)
        while True:
            sid = f"{string_id}#{next(self._ids)}"
            if (stride, sid) not in self._maps and (stride, sid) not in self._fields:
                return self._key(stride, sid)

    def exists(self, key: CoordinateMapKey) -> bool:
        return key.is_key_set() and key.value in self._maps

    def map(self, key: CoordinateMapKey) -> CoordinateMap:
        """The coordinate map of ``key`` (sgn's accessor)."""
        require(isinstance(key, CoordinateMapKey) and key.is_key_set(), f"expected a set CoordinateMapKey, got {key!r}")
        m = self._maps.get(key.value)
        require(m is not None, f"coordinate map not found: {key!r} (not made by this coordinate manager)")
        return m

    def _insert(self, key: CoordinateMapKey, coordinates: torch.Tensor) -> CoordinateMapKey:
        require(coordinates.shape[1] == self.D + 1,
                f"coordinates must be [N, {self.D + 1}] (batch index and {self.D} coordinates), "
                f"got {list(coordinates.shape)}")
        self._maps[key.value] = CoordinateMap(coordinates, key.value[0])
        return key

    def _new_key(self, stride, string_id: str) -> CoordinateMapKey:
        stride = tuple(int(s) for s in stride)
        if (stride, string_id) in self._maps:
            return self.get_random_string_id(stride, string_id)
        return self._key(stride, string_id)

    def insert_and_map(self, coordinates: torch.Tensor, tensor_stride=1, string_id: str = ""
                       ) -> tuple[CoordinateMapKey, tuple[torch.Tensor, torch.Tensor]]:
        """A new map of the unique rows of ``coordinates [N, 1 + D]`` (int32) ->
        ``(key, (unique_map [U], inverse_map [N]))`` int64: ``coordinates[unique_map]`` are the
        map's rows (first occurrences, in input order), ``coordinates[unique_map][inverse_map] ==
        coordinates``."""
        require(isinstance(coordinates, torch.Tensor) and coordinates.dim() == 2,
                f"coordinates must be a 2D tensor [N, {self.D + 1}], got {type(coordinates).__name__} "
                f"{tuple(getattr(coordinates, 'shape', ()))}")
        require(coordinates.dtype == torch.int32, f"coordinates must be int32 (torch.IntTensor), got {coordinates.dtype}")
        stride = convert_to_int_list(tensor_stride, self.D)
        unique_index, inverse = unique_rows(coordinates)
        key = self._new_key(stride, string_id)
        self._insert(key, coordinates[unique_index])
        return key, (unique_index, inverse)

    def insert_field(self, coordinates: torch.Tensor, tensor_stride, string_id: str = "") -> CoordinateMapKey:
        """A new coordinate field (float coordinates ``[N, 1 + D]``, kept as given)."""
        require(coordinates.dim() == 2 and coordinates.shape[1] == self.D + 1,
                f"coordinates must be [N, {self.D + 1}], got {list(coordinates.shape)}")
        stride = tuple(convert_to_int_list(tensor_stride, self.D))
        key = self._key(stride, string_id)
        if key.value in self._fields:
            key = self.get_random_string_id(stride, string_id)
        self._fields[key.value] = _FieldMap(coordinates.float() if not coordinates.is_floating_point()
                                            else coordinates, stride)
        return key

    def _field(self, key: CoordinateMapKey) -> _FieldMap:
        require(isinstance(key, CoordinateMapKey) and key.is_key_set() and key.value in self._fields,
                f"coordinate field not found: {key!r}")
        return self._fields[key.value]

    def exists_field(self, key: CoordinateMapKey) -> bool:
        return key.is_key_set() and key.value in self._fields

    def quantize_field(self, field_key: CoordinateMapKey, tensor_stride) -> torch.Tensor:
        """The field's coordinates as integer cells of ``tensor_stride``: the batch index rounded,
        ``ts * floor(x / ts)`` (ME's ``quantize_coordinates``)."""
        f = self._field(field_key).coordinates
        ts = torch.tensor(convert_to_int_list(tensor_stride, self.D), dtype=f.dtype, device=f.device)
        out = torch.empty(f.shape, dtype=torch.int32, device=f.device)
        out[:, 0] = lround(f[:, 0]).int()
        out[:, 1:] = (torch.floor(f[:, 1:] / ts) * ts).int()
        return out

    def field_to_sparse_insert_and_map(self, field_map_key: CoordinateMapKey, sparse_tensor_stride,
                                       sparse_tensor_string_id: str = ""):
        """A new map of the field's cells at ``sparse_tensor_stride`` ->
        ``(key, (unique_index, inverse_mapping))``."""
        coords = self.quantize_field(field_map_key, sparse_tensor_stride)
        key, maps = self.insert_and_map(coords, sparse_tensor_stride, sparse_tensor_string_id)
        self._field_to_sparse[(field_map_key.value, key.value)] = maps
        return key, maps

    def exists_field_to_sparse(self, field_map_key: CoordinateMapKey, sparse_map_key: CoordinateMapKey) -> bool:
        return (field_map_key.value, sparse_map_key.value) in self._field_to_sparse

    def field_to_sparse_keys(self, field_map_key) -> list[CoordinateMapKey]:
        fv = field_map_key.value if isinstance(field_map_key, CoordinateMapKey) else (
            tuple(field_map_key[0]), field_map_key[1])
        return [self._key(*sv) for (f, sv) in self._field_to_sparse if f == fv]

    def get_field_to_sparse_map(self, field_map_key: CoordinateMapKey, sparse_map_key: CoordinateMapKey):
        """``(unique_index, inverse_mapping)`` of a field and a map made from it (or mapped to it)."""
        m = self._field_to_sparse.get((field_map_key.value, sparse_map_key.value))
        require(m is not None, "Field To Sparse Map doesn't exist")
        return m

    def field_to_sparse_map(self, field_map_key: CoordinateMapKey, sparse_map_key: CoordinateMapKey):
        """Each field point's row in an existing map (its cell at the map's tensor stride) ->
        ``(map rows, field rows)`` of the points whose cell the map has."""
        cells = self.quantize_field(field_map_key, self.map(sparse_map_key).tensor_stride)
        rows = find_rows(self.map(sparse_map_key).coordinates, cells)
        found = (rows >= 0).nonzero().squeeze(1)
        self._field_to_sparse[(field_map_key.value, sparse_map_key.value)] = (found, rows)
        return rows[found], found

    # ------------------------------------------------------------------ derived maps
    def stride(self, coordinate_map_key: CoordinateMapKey, stride, string_id: str = "") -> CoordinateMapKey:
        """The map at ``tensor_stride * stride`` (made when missing), same string id unless given."""
        stride = convert_to_int_list(stride, self.D)
        in_map = self.map(coordinate_map_key)
        out_ts = tuple(t * s for t, s in zip(in_map.tensor_stride, stride))
        key = self._key(out_ts, string_id or coordinate_map_key.value[1])
        if key.value not in self._maps:
            cells = _floor_to(in_map.coordinates, out_ts)
            self._insert(key, cells[unique_rows(cells, sort=True)[0]])
        return key

    def stride_region(self, in_key: CoordinateMapKey, offsets: torch.Tensor, out_tensor_stride,
                      expand_coordinates: bool, is_transpose: bool) -> CoordinateMapKey:
        """The map ``(out_tensor_stride, "")`` if it exists and ``expand_coordinates`` is False, else
        a new map of every ``c + offset`` (a conv keeps those aligned to ``out_tensor_stride``)."""
        out_ts = tuple(int(s) for s in out_tensor_stride)
        key = self._key(out_ts, "")
        exists = key.value in self._maps
        if exists and not expand_coordinates:
            return key
        c = self.map(in_key).coordinates.long()
        off = torch.cat([torch.zeros(offsets.shape[0], 1, dtype=torch.long), offsets], 1).to(c.device)
        cand = (c[:, None, :] + off[None, :, :]).reshape(-1, self.D + 1)
        if not is_transpose:
            ts = torch.tensor(out_ts, dtype=torch.long, device=c.device)
            cand = cand[(cand[:, 1:] % ts == 0).all(1)]
        cand = cand.int()
        if exists:
            key = self.get_random_string_id(out_ts, "")
        return self._insert(key, cand[unique_rows(cand, sort=True)[0]])

    def origin(self) -> CoordinateMapKey:
        """The map of one row ``(b, 0, .., 0)`` per batch index of this manager's maps (sorted)."""
        key = self._key((0,) * self.D, "")
        if key.value not in self._maps:
            require(len(self._maps) > 0 or len(self._fields) > 0, "No coordinate map found")
            batches = [m.coordinates[:, 0] for m in self._maps.values()]
            batches += [lround(f.coordinates[:, 0]).int() for f in self._fields.values()]
            device = batches[0].device
            b = torch.unique(torch.cat([x.to(device) for x in batches]))
            coords = torch.zeros(b.shape[0], self.D + 1, dtype=torch.int32, device=device)
            coords[:, 0] = b
            self._insert(key, coords)
        return key

    origin_field = origin

    def origin_rows(self, key: CoordinateMapKey, field: bool = False) -> torch.Tensor:
        """``[N]`` int64: each row's row in the origin map (its batch index's)."""
        batch = (lround(self._field(key).coordinates[:, 0]).int() if field
                 else self.map(key).coordinates[:, 0])
        origin = self.map(self.origin()).coordinates
        rows = find_rows(origin[:, :1], batch.view(-1, 1).to(origin.device))
        if rows.numel() and bool((rows < 0).any()):
            missing = int(batch[(rows < 0).nonzero()[0, 0]])
            raise ValueError(f"batch index {missing} is not in this coordinate manager's origin map (made when "
                             f"the first global pooling / broadcast ran); build the sparse tensors of one pass "
                             f"before pooling them")
        return rows

    def prune(self, in_key: CoordinateMapKey, keep: torch.Tensor) -> CoordinateMapKey:
        """A map of the rows of ``in_key`` where ``keep [N]`` (bool) is True, in their order."""
        in_map = self.map(in_key)
        key = self._new_key(in_map.tensor_stride, "pruned")
        return self._insert(key, in_map.coordinates[keep])

    def merge(self, keys: list[CoordinateMapKey]) -> CoordinateMapKey:
        """A map of the union of the rows of ``keys`` (sorted), at the smallest tensor stride."""
        require(len(keys) > 1, "Got one or zero map. Merge at least 2 maps.")
        maps = [self.map(k) for k in keys]
        ts = tuple(min(s) for s in zip(*(m.tensor_stride for m in maps)))
        coords = torch.cat([m.coordinates for m in maps], 0)
        key = self.get_random_string_id(ts, "merge")
        return self._insert(key, coords[unique_rows(coords, sort=True)[0]])

    def union_map(self, in_keys: list, out_key: CoordinateMapKey) -> list[torch.Tensor]:
        """Sets ``out_key`` (unset) to the union of ``in_keys``' maps -> per input ``[2, N_i]`` int64
        (its rows, their rows in the union)."""
        require(not out_key.is_key_set(), "Out coordinate map key should be uninitialized")
        key = self.merge(list(in_keys))
        out_key.set_key(key.value)
        union = self.map(key).coordinates
        out = []
        for k in in_keys:
            c = self.map(k).coordinates
            out.append(torch.stack([torch.arange(c.shape[0], device=c.device), find_rows(union, c)]))
        return out

    def size(self, coordinate_map_key: CoordinateMapKey) -> int:
        """Rows of the map of ``coordinate_map_key`` (else of the field of that key, as in ME)."""
        if coordinate_map_key.is_key_set() and coordinate_map_key.value not in self._maps \
                and coordinate_map_key.value in self._fields:
            return self.field_size(coordinate_map_key)
        return len(self.map(coordinate_map_key))

    def field_size(self, field_key: CoordinateMapKey) -> int:
        return self._field(field_key).coordinates.shape[0]

    def get_coordinate_map_keys(self, tensor_stride) -> list[CoordinateMapKey]:
        stride = tuple(convert_to_int_list(tensor_stride, self.D))
        return [self._key(*v) for v in self._maps if v[0] == stride]

    def _get_coordinate_map_key(self, key_or_tensor_strides) -> CoordinateMapKey:
        if isinstance(key_or_tensor_strides, CoordinateMapKey):
            return key_or_tensor_strides
        require(isinstance(key_or_tensor_strides, (Sequence, np.ndarray, torch.Tensor, int)),
                f"The input must be either a CoordinateMapKey or tensor_stride of type (int, list, tuple, array, "
                f"Tensor). Invalid: {key_or_tensor_strides}")
        keys = self.get_coordinate_map_keys(key_or_tensor_strides)
        require(len(keys) > 0, f"no coordinate map of tensor stride {key_or_tensor_strides}")
        return keys[0]

    def get_coordinates(self, coords_key_or_tensor_strides) -> torch.Tensor:
        """``[N, 1 + D]`` int32 coordinates of a map (a key, or the first map of a tensor stride)."""
        return self.map(self._get_coordinate_map_key(coords_key_or_tensor_strides)).coordinates

    def get_coordinate_field(self, coords_key) -> torch.Tensor:
        return self._field(coords_key).coordinates

    def number_of_unique_batch_indices(self) -> int:
        return len(self.map(self.origin()))

    origin_map_size = number_of_unique_batch_indices

    def get_unique_coordinate_map_key(self, tensor_stride) -> CoordinateMapKey:
        return self.get_random_string_id(convert_to_int_list(tensor_stride, self.D), "")

    # ------------------------------------------------------------------ kernel maps
    def stride_index(self, in_key: CoordinateMapKey, out_key: CoordinateMapKey) -> torch.Tensor:
        """``[N_in]`` int64: the row of each input row's cell ``floor(c / ts_out) * ts_out`` in the
        output map (ME's stride map; a pool whose kernel equals its stride uses it)."""
        ck = ("stride_index", in_key.value, out_key.value)
        idx = self._kernel_maps.get(ck)
        if idx is None:
            out_map = self.map(out_key)
            idx = find_rows(out_map.coordinates, _floor_to(self.map(in_key).coordinates, out_map.tensor_stride))
            if idx.numel() and bool((idx < 0).any()):
                raise ValueError(f"Invalid out_coordinate_map: the map {out_key!r} lacks the cell of some rows of "
                                 f"{in_key!r} at its tensor stride")
            self._kernel_maps[ck] = idx
        return idx

    def region_kernel_map(self, in_key: CoordinateMapKey, out_key: CoordinateMapKey, kernel_size, stride,
                          dilation, region_type) -> KernelMap:
        """The map of a conv from ``in_key`` to ``out_key``: ``nbr[i, k]`` = the input row at the output
        row's coordinates plus offset ``k`` (at the input's tensor stride), cached."""
        kernel_size, stride, dilation = (tuple(convert_to_int_list(v, self.D)) for v in (kernel_size, stride,
                                                                                           dilation))
        ck = ("region", in_key.value, out_key.value, kernel_size, stride, dilation, int(region_type))
        kmap = self._kernel_maps.get(ck)
        if kmap is None:
            in_map, out_map = self.map(in_key), self.map(out_key)
            offsets = region_offsets(region_type, kernel_size, dilation, in_map.tensor_stride)
            nbr = neighbour_map(in_map.coordinates, out_map.coordinates, offsets)
            same = in_key == out_key
            zero = (offsets == 0).all(1).nonzero()
            centre = int(zero[0, 0]) if same and zero.numel() else -1  # nbr[:, centre] is the identity
            # a hypercube of odd sizes on one map: offsets k and K-1-k mirror each other
            mirrored = int(region_type) == RegionType.HYPER_CUBE and all(k % 2 for k in kernel_size)
            kmap = KernelMap(nbr, len(in_map), centre=centre, symmetric=same and mirrored, checked=True)
            self._kernel_maps[ck] = kmap
        return kmap

    def conv_kernel_map(self, in_key: CoordinateMapKey, out_key: CoordinateMapKey, kernel_size, stride, dilation,
                        region_type, is_transpose: bool) -> KernelMap:
        """The map a conv (``is_transpose``: a transposed conv) reads its input through. A transposed
        conv's is the strided conv's from its output map to its input map, reversed."""
        if not is_transpose:
            return self.region_kernel_map(in_key, out_key, kernel_size, stride, dilation, region_type)
        ck = ("transposed", in_key.value, out_key.value, tuple(convert_to_int_list(kernel_size, self.D)),
              tuple(convert_to_int_list(stride, self.D)), tuple(convert_to_int_list(dilation, self.D)),
              int(region_type))
        kmap = self._kernel_maps.get(ck)
        if kmap is None:
            kmap = self.region_kernel_map(out_key, in_key, kernel_size, stride, dilation, region_type).reversed()
            self._kernel_maps[ck] = kmap
        return kmap

    def kernel_map(self, in_key: CoordinateMapKey, out_key: CoordinateMapKey, stride=1, kernel_size=3, dilation=1,
                   region_type=RegionType.HYPER_CUBE, region_offset=None, is_transpose: bool = False,
                   is_pool: bool = False) -> dict:
        """ME's kernel map: ``{k: [2, n_k] int32}`` (input rows, output rows) for each offset ``k``
        with pairs. ``in_key`` / ``out_key`` may be tensor strides."""
        if isinstance(kernel_size, int):
            require(kernel_size > 0, f"Invalid kernel size: {kernel_size}")
        if all(k == 1 for k in convert_to_int_list(kernel_size, self.D)):
            region_type = RegionType.HYPER_CUBE  # (ME: region type 1 with kernel size 1 is invalid)
        if region_offset is not None and torch.as_tensor(region_offset).numel():
            raise unsupported("kernel_map with a custom region_offset")
        in_key, out_key = self._get_coordinate_map_key(in_key), self._get_coordinate_map_key(out_key)
        ks = convert_to_int_list(kernel_size, self.D)
        st = convert_to_int_list(stride, self.D)
        if is_pool and ks == st:
            if is_transpose:  # each output row reads its cell in the input map
                idx = self.stride_index(out_key, in_key)
                return {0: torch.stack([idx, torch.arange(idx.shape[0], device=idx.device)]).int()}
            idx = self.stride_index(in_key, out_key)
            return {0: torch.stack([torch.arange(idx.shape[0], device=idx.device), idx]).int()}
        kmap = self.conv_kernel_map(in_key, out_key, ks, st, dilation, region_type, is_transpose)
        out = {}
        for k in range(kmap.nbr.shape[1]):
            rows = (kmap.nbr[:, k] >= 0).nonzero().squeeze(1)
            if rows.numel():
                out[k] = torch.stack([kmap.nbr[rows, k].long(), rows]).int()
        return out

    def get_kernel_map(self, *args, **kwargs) -> dict:
        warnings.warn("`get_kernel_map` will be deprecated. Please use `kernel_map` instead.")
        return self.kernel_map(*args, **kwargs)

    def origin_map(self, key: CoordinateMapKey) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """``(batch_indices [B'], rows)``: the origin map's batch indices and, for each batch index
        ``b`` from 0 to the largest, the rows of ``key``'s map in batch ``b`` (ascending)."""
        return self._origin_map(key, field=False)

    def origin_field_map(self, key: CoordinateMapKey) -> tuple[torch.Tensor, list[torch.Tensor]]:
        return self._origin_map(key, field=True)

    def _origin_map(self, key, field: bool):
        origin = self.map(self.origin()).coordinates
        batch_indices = origin[:, 0].long()
        batch = (lround(self._field(key).coordinates[:, 0]).long() if field
                 else self.map(key).coordinates[:, 0].long())
        nb = int(batch_indices.max()) + 1 if batch_indices.numel() else 0
        order = torch.argsort(batch, stable=True)
        counts = torch.bincount(batch, minlength=nb)[:nb].tolist() if batch.numel() else [0] * nb
        return batch_indices, list(torch.split(order, counts))

    def stride_map(self, in_key: CoordinateMapKey, stride_key: CoordinateMapKey) -> tuple[torch.Tensor, torch.Tensor]:
        """``(in rows [N_in], strided rows [N_in])`` int64: each row of ``in_key`` and its cell's row in
        ``stride_key`` (whose tensor stride must be a multiple of the input's)."""
        ts_in, ts_out = self.map(in_key).tensor_stride, self.map(stride_key).tensor_stride
        require(all(o % i == 0 for i, o in zip(ts_in, ts_out)),
                f"The tensor stride of the strided map must be divisible by the tensor stride of the input map. "
                f"strided_map_stride: {list(ts_out)} in_map_stride: {list(ts_in)}")
        idx = self.stride_index(in_key, stride_key)
        return torch.arange(idx.shape[0], device=idx.device), idx

    def interpolation_map_weight(self, key: CoordinateMapKey, samples: torch.Tensor):
        """Linear interpolation of a map at continuous ``samples [M, 1 + D]``: ``(map rows, sample
        rows, weights)`` over the ``2^D`` corners ``lb = ts * floor(x / ts)`` / ``lb + ts`` that the
        map has, weight ``prod(1 - |x - corner| / ts)`` (ME's order: corner by corner)."""
        m = self.map(key)
        ts = torch.tensor(m.tensor_stride, dtype=samples.dtype, device=samples.device)
        lb = torch.floor(samples[:, 1:] / ts) * ts
        batch = lround(samples[:, :1])
        in_rows, out_rows, weights = [], [], []
        for corner in range(2 ** self.D):
            # bit 0 of ``corner`` is the last axis (ME's mask order)
            bits = torch.tensor([(corner >> (self.D - 1 - j)) & 1 for j in range(self.D)], dtype=samples.dtype,
                                device=samples.device)
            c = lb + bits * ts
            rows = find_rows(m.coordinates, torch.cat([batch, c], 1).int())
            hit = (rows >= 0).nonzero().squeeze(1)
            w = (1 - (samples[hit, 1:] - c[hit]).abs() / ts).prod(1)
            in_rows.append(rows[hit])
            out_rows.append(hit)
            weights.append(w)
        return torch.cat(in_rows).int(), torch.cat(out_rows).int(), torch.cat(weights)

    def to(self, device) -> "CoordinateManager":
        """A copy of this manager with its coordinate maps (not its kernel maps) on ``device``."""
        out = CoordinateManager(self.D, coordinate_map_type=self.coordinate_map_type,
                                minkowski_algorithm=self.minkowski_algorithm)
        out._maps = {k: CoordinateMap(m.coordinates.to(device), m.tensor_stride) for k, m in self._maps.items()}
        out._fields = {k: _FieldMap(f.coordinates.to(device), f.tensor_stride) for k, f in self._fields.items()}
        out._field_to_sparse = {k: tuple(t.to(device) for t in v) for k, v in self._field_to_sparse.items()}
        out._ids = self._ids
        return out

    def __repr__(self) -> str:
        maps = "".join(f"\t{self._key(*k)!r}: {len(m)} rows\n" for k, m in self._maps.items())
        return f"CoordinateManager(D={self.D},\n{maps}\talgorithm={self.minkowski_algorithm!r}\n  )\n"
