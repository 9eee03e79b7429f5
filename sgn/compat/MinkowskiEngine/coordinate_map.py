"""Coordinate maps as ME keeps them: integer coordinates ``[N, 1 + D]`` int32 ``(b, x1, .., xD)`` at
the input's resolution, in a fixed row order, and the lookups the coordinate manager builds its
kernel maps from, over sgn's hash table ops (``sgn::hash_build`` / ``sgn::hash_query``; a sort and
``searchsorted`` where sgn has no kernel for the device, or on the torch backend).

Coordinates may be negative and of any dimension: each lookup packs the rows it needs into int64
keys in a mixed-radix frame that covers the table and every query, so no query is out of range.
"""

from __future__ import annotations

import torch

from sgn.sparse import ops

_MAX_KEY = 2**62


class CoordinateMap:
    """The coordinates of one map and its tensor stride (D ints)."""

    __slots__ = ("coordinates", "tensor_stride")

    def __init__(self, coordinates: torch.Tensor, tensor_stride: tuple[int, ...]):
        self.coordinates = coordinates.to(torch.int32).contiguous()  # [N, 1 + D]
        self.tensor_stride = tuple(int(s) for s in tensor_stride)

    def __len__(self) -> int:
        return self.coordinates.shape[0]

    @property
    def device(self) -> torch.device:
        return self.coordinates.device


def _frame(parts: list[tuple[torch.Tensor, torch.Tensor]], width: int, device) -> tuple[torch.Tensor, torch.Tensor]:
    """``(lo [W], radix [W])`` int64 of a packing frame covering every ``(lo, hi)`` column range in
    ``parts``; the first column is the most significant (keys sort as the rows do)."""
    los = [lo for lo, _ in parts]
    his = [hi for _, hi in parts]
    lo = torch.stack(los).min(0).values if los else torch.zeros(width, dtype=torch.long, device=device)
    hi = torch.stack(his).max(0).values if his else torch.zeros(width, dtype=torch.long, device=device)
    ext = (hi - lo + 1).clamp(min=1).tolist()
    radix = [1] * width
    total = ext[-1]
    for j in range(width - 2, -1, -1):
        radix[j] = radix[j + 1] * ext[j + 1]
        total *= ext[j]
    if total >= _MAX_KEY:
        raise ValueError(f"coordinates span too large a box for int64 keys: extents {ext} (batch first), "
                         f"{total} cells >= 2**62; quantize the coordinates more coarsely")
    return lo, torch.tensor(radix, dtype=torch.long, device=device)


def _range(coords: torch.Tensor, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    c = coords.long()
    if c.shape[0] == 0:
        z = torch.zeros(width, dtype=torch.long, device=coords.device)
        return z, z
    return c.min(0).values, c.max(0).values


def _pack(coords: torch.Tensor, lo: torch.Tensor, radix: torch.Tensor) -> torch.Tensor:
    return ((coords.long() - lo) * radix).sum(1)


def _use_hash(device: torch.device) -> bool:
    return ops.get_backend() == "cpp" and ops.has_kernel("hash_build", device.type) \
        and ops.has_kernel("hash_query", device.type)


class _Table:
    """Row lookup of int64 keys: sgn's hash table, or a sorted array."""

    def __init__(self, keys: torch.Tensor):
        self.n = keys.shape[0]
        self.hashed = _use_hash(keys.device)
        if self.hashed:
            self.tk, self.tv = torch.ops.sgn.hash_build(keys.contiguous(), 0)
        else:
            self.sorted, self.order = torch.sort(keys)

    def find(self, queries: torch.Tensor) -> torch.Tensor:
        """Rows of ``queries`` (any shape, int64), -1 where absent: int64, the queries' shape."""
        if self.n == 0 or queries.numel() == 0:
            return torch.full(queries.shape, -1, dtype=torch.long, device=queries.device)
        if self.hashed:
            return torch.ops.sgn.hash_query(self.tk, self.tv, queries.reshape(-1).contiguous()).view(
                queries.shape).long()
        pos = torch.searchsorted(self.sorted, queries).clamp_(max=self.n - 1)
        hit = self.sorted[pos] == queries
        return torch.where(hit, self.order[pos], torch.full_like(pos, -1))


def find_rows(table: torch.Tensor, queries: torch.Tensor) -> torch.Tensor:
    """For each row of ``queries [M, W]``, its row in ``table [N, W]`` (unique rows), or -1: ``[M]`` int64."""
    w = table.shape[1]
    lo, radix = _frame([_range(table, w), _range(queries, w)], w, table.device)
    return _Table(_pack(table, lo, radix)).find(_pack(queries, lo, radix))


def neighbour_map(in_coords: torch.Tensor, out_coords: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """The kernel map ME's conv reads: ``nbr[i, k]`` = the row of ``out_coords[i] + (0, offsets[k])``
    in ``in_coords`` (unique rows), or -1. ``offsets [K, D]`` -> ``[N_out, K]`` int32."""
    w = in_coords.shape[1]
    dev = in_coords.device
    off = torch.cat([torch.zeros(offsets.shape[0], 1, dtype=torch.long, device=dev), offsets.to(dev).long()], 1)
    parts = [_range(in_coords, w)]
    if out_coords.shape[0] and off.shape[0]:
        olo, ohi = _range(out_coords, w)
        parts.append((olo + off.min(0).values, ohi + off.max(0).values))
    lo, radix = _frame(parts, w, dev)
    table = _Table(_pack(in_coords, lo, radix))
    base = _pack(out_coords, lo, radix)
    delta = (off * radix).sum(1)
    return table.find(base[:, None] + delta[None, :]).int()


def unique_rows(coords: torch.Tensor, sort: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """``(unique_index [U], inverse [N])`` int64 of ``coords [N, W]``: ``coords[unique_index]`` are
    the unique rows, ``coords[unique_index][inverse] == coords``. Rows are numbered by their first
    occurrence (ME's CPU order: the first of duplicates is kept), or sorted by ``(b, x1, ...)``
    with ``sort`` (each unique row's first occurrence is the representative either way)."""
    n, w = coords.shape
    dev = coords.device
    if n == 0:
        e = torch.zeros(0, dtype=torch.long, device=dev)
        return e, e.clone()
    lo, radix = _frame([_range(coords, w)], w, dev)
    keys = _pack(coords, lo, radix)
    uniq, inverse = torch.unique(keys, sorted=True, return_inverse=True)
    first = torch.full((uniq.shape[0],), n, dtype=torch.long, device=dev)
    first.scatter_reduce_(0, inverse, torch.arange(n, device=dev), "amin")
    if sort:
        return first, inverse
    order = torch.argsort(first)
    rank = torch.empty_like(order)
    rank[order] = torch.arange(order.shape[0], device=dev)
    return first[order], rank[inverse]
