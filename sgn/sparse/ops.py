"""Backend dispatch: the C++ extension (``torch.ops.sgn``) or the pure-torch reference.

``set_backend("cpp")`` (default when the extension is built) or ``set_backend("torch")``.
Tensors on a device the extension has no kernels for (CUDA without a CUDA build) use
the torch backend automatically.
"""

from __future__ import annotations

import logging
from typing import Callable

import torch

from sgn.sparse import reference

log = logging.getLogger(__name__)

try:
    from sgn import _C  # noqa: F401  (loading the library registers torch.ops.sgn.*)
    _EXT_ERROR = ""
    from sgn.sparse import fake as _fake

    _fake.register()
except ImportError as exc:  # not built: the torch backend serves
    _C = None
    _EXT_ERROR = str(exc)

_BACKENDS = ("cpp", "torch")
_backend = "cpp" if _C is not None else "torch"
if _C is None:
    log.debug("sgn._C not available (%s); using the torch backend", _EXT_ERROR)


def extension_loaded() -> bool:
    return _C is not None


def _ext_has_cuda() -> bool:
    return _C is not None and bool(torch.ops.sgn.built_with_cuda())


def set_backend(name: str) -> None:
    """Select the implementation of every sparse op: ``"cpp"`` or ``"torch"``."""
    global _backend
    if name not in _BACKENDS:
        raise ValueError(f"backend must be one of {_BACKENDS}, got {name!r}")
    if name == "cpp" and _C is None:
        raise RuntimeError(f"the C++ extension sgn._C is not built ({_EXT_ERROR}); "
                           "run `pip install --no-build-isolation -e .` or use set_backend('torch')")
    _backend = name


def get_backend() -> str:
    return _backend


def backend_info() -> dict:
    """What was built and what runs: backend, extension, CUDA, OpenMP threads."""
    info = {
        "backend": _backend,
        "extension": _C is not None,
        "extension_cuda": _ext_has_cuda(),
        "torch": torch.__version__,
        "torch_cuda_available": torch.cuda.is_available(),
        "threads": torch.get_num_threads(),
    }
    if _C is not None:
        info["openmp"] = bool(torch.ops.sgn.built_with_openmp())
        info["extension_threads"] = int(torch.ops.sgn.num_threads())
    else:
        info["extension_error"] = _EXT_ERROR
    return info


def _use_cpp(t: torch.Tensor) -> bool:
    if _backend != "cpp":
        return False
    return t.device.type == "cpu" or (t.device.type == "cuda" and _ext_has_cuda())


def _dispatch(name: str) -> Callable:
    ref = getattr(reference, name)

    def op(first: torch.Tensor, *args, **kwargs):
        if _use_cpp(first):
            return getattr(torch.ops.sgn, name)(first, *args, **kwargs)
        return ref(first, *args, **kwargs)

    op.__name__ = name
    op.__doc__ = ref.__doc__
    return op


subm_map = _dispatch("subm_map")
conv_map = _dispatch("conv_map")
invert_map = _dispatch("invert_map")
conv_forward = _dispatch("conv_forward")
conv_weight_grad = _dispatch("conv_weight_grad")
scatter_sum = _dispatch("scatter_sum")
scatter_count = _dispatch("scatter_count")
scatter_max = _dispatch("scatter_max")
unique_coords = _dispatch("unique_coords")
