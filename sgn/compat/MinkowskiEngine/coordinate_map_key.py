"""``CoordinateMapKey``: the name of a coordinate map in a coordinate manager, ``(tensor_stride,
string_id)``; equal keys name the same map."""

from __future__ import annotations

from collections.abc import Sequence

from sgn.compat.MinkowskiEngine.errors import require


class CoordinateMapKey:
    """``CoordinateMapKey(coordinate_size)``: a key not set yet (a layer sets it to its output's
    map); ``CoordinateMapKey(tensor_stride, string_id="")``: the key of the map of that tensor
    stride (D ints) and id."""

    __slots__ = ("_coordinate_size", "_key")

    def __init__(self, arg, string_id: str = ""):
        if isinstance(arg, int) and not isinstance(arg, bool):
            self._coordinate_size = int(arg)
            self._key = None
        else:
            require(isinstance(arg, Sequence), f"CoordinateMapKey takes a coordinate size (int) or a tensor "
                                               f"stride (list of ints), got {arg!r}")
            stride = tuple(int(s) for s in arg)
            self._coordinate_size = len(stride) + 1
            self._key = (stride, str(string_id))

    def get_coordinate_size(self) -> int:
        return self._coordinate_size

    def is_key_set(self) -> bool:
        return self._key is not None

    def get_key(self) -> tuple[list[int], str]:
        require(self._key is not None, "Key not set")
        return list(self._key[0]), self._key[1]

    def set_key(self, tensor_stride, string_id: str | None = None) -> None:
        """``set_key(tensor_stride, string_id)`` or ``set_key((tensor_stride, string_id))``."""
        if string_id is None:
            tensor_stride, string_id = tensor_stride
        stride = tuple(int(s) for s in tensor_stride)
        require(len(stride) == self._coordinate_size - 1,
                f"Invalid tensor_stride size: {list(stride)}, coordinate_size: {self._coordinate_size}")
        self._key = (stride, str(string_id))

    def get_tensor_stride(self) -> list[int]:
        require(self._key is not None, "Key not set")
        return list(self._key[0])

    @property
    def value(self) -> tuple[tuple[int, ...], str]:
        """The key as a hashable ``(tensor_stride tuple, string_id)`` (sgn's, for dict keys)."""
        require(self._key is not None, "Key not set")
        return self._key

    def __eq__(self, other) -> bool:
        if not isinstance(other, CoordinateMapKey):
            return NotImplemented
        return self._key is not None and other._key is not None and self._key == other._key

    def __hash__(self) -> int:
        return hash(self._key)

    def __repr__(self) -> str:
        if self._key is None:
            return f"coordinate map key: unset (coordinate size {self._coordinate_size})"
        return f"coordinate map key:{list(self._key[0])}" + (f":{self._key[1]}" if self._key[1] else "")
