"""``cumm``, as far as spconv's users touch it: :mod:`sgn.compat.cumm.tensorview` (``from cumm import
tensorview as tv``). :func:`sgn.compat.install` maps ``cumm`` / ``cumm.tensorview`` here only when the
real cumm is not installed."""

from sgn.compat.cumm import tensorview

__all__ = ["tensorview"]
