"""How the MinkowskiEngine drop-in refuses what it leaves out, and ME's checks.

ME checks its arguments with bare ``assert``; here a failed check is an ``AssertionError`` that is
also a ``ValueError`` (code that catches either still does) with a message naming the argument.
"""

from __future__ import annotations


class MEAssertion(AssertionError, ValueError):
    pass


def require(condition: bool, message: str) -> None:
    if not condition:
        raise MEAssertion(message)


def unsupported(feature: str) -> NotImplementedError:
    return NotImplementedError(f"sgn.compat.MinkowskiEngine does not support {feature}; "
                               "see docs/sparse.md, 'Coming from MinkowskiEngine'")


def refused(name: str, why: str = ""):
    """A callable (function or class stand-in) named ``name`` that raises NotImplementedError
    naming it when called."""

    def refuse(*args, **kwargs):
        raise unsupported(f"{name}{' (' + why + ')' if why else ''}")

    refuse.__name__ = refuse.__qualname__ = name
    refuse.__doc__ = f"Not supported by sgn.compat.MinkowskiEngine: calling it raises NotImplementedError. {why}"
    return refuse
