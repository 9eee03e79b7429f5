"""Backend dispatch: the C++ extension (``torch.ops.sgn``) or the pure-torch reference.

``set_backend("cpp")`` (default when the extension is built) or ``set_backend("torch")``.
With the cpp backend each op asks the dispatcher whether ``sgn._C`` registered a kernel for
its tensor's device; an op without one (CUDA on a CPU-only build, another device) falls back
to the torch backend for that op alone.
"""

from __future__ import annotations

import logging
import os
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
    """What was built and what runs: backend, extension, CUDA, OpenMP threads, CPU vector kernels."""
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
        # AVX-512 / AVX2 / none: what the CPU has, capped by ATEN_CPU_CAPABILITY as ATen's are
        info["cpu_kernels"] = str(torch.ops.sgn.cpu_kernels())
    else:
        info["extension_error"] = _EXT_ERROR
    return info


_DISPATCH_KEYS = {"cpu": "CPU", "cuda": "CUDA"}
_has_kernel: dict[tuple[str, str], bool] = {}


@torch.compiler.assume_constant_result  # a fact of the build: dynamo takes it as a constant
def has_kernel(name: str, device_type: str) -> bool:
    """Whether ``sgn._C`` registered a kernel of op ``name`` for ``device_type`` ("cpu", "cuda")."""
    key = (name, device_type)
    if key not in _has_kernel:
        dk = _DISPATCH_KEYS.get(device_type)
        _has_kernel[key] = (_C is not None and dk is not None
                            and torch._C._dispatch_has_kernel_for_dispatch_key(f"sgn::{name}", dk))
        if not _has_kernel[key] and _C is not None:
            log.debug("sgn::%s has no %s kernel; it runs on the torch backend", name, device_type)
    return _has_kernel[key]


def missing_kernels(device_type: str) -> list[str]:
    """The ops of this module with no ``sgn._C`` kernel for ``device_type`` (all of them without the extension)."""
    return [name for name in OPS if not has_kernel(name, device_type)]


def _half_on_cpu(args) -> bool:
    return any(isinstance(a, torch.Tensor) and a.dtype == torch.float16 and a.device.type == "cpu" for a in args)


def _in_float32(fn: Callable, *args):
    """``fn`` on float16 tensors, computed in float32 and rounded to float16 once: the CPU kernels
    take float32, float64 and bfloat16 (CPU autocast to float16 and half models still run)."""
    out = fn(*(a.float() if isinstance(a, torch.Tensor) and a.dtype == torch.float16 else a for a in args))
    if isinstance(out, tuple):
        return tuple(o.half() if o.dtype == torch.float32 else o for o in out)
    return out.half() if out.dtype == torch.float32 else out


def _dispatch(name: str) -> Callable:
    ref = getattr(reference, name)

    def op(first: torch.Tensor, *args, **kwargs):
        if _backend == "cpp" and has_kernel(name, first.device.type):
            fn = getattr(torch.ops.sgn, name)
            if first.device.type == "cpu" and _half_on_cpu((first,) + args) and not kwargs:
                return _in_float32(fn, first, *args)
            return fn(first, *args, **kwargs)
        return ref(first, *args, **kwargs)

    op.__name__ = name
    op.__doc__ = ref.__doc__
    return op


# The CUDA convolution's kernel (csrc/conv/implicit_gemm.h: cuda_conv_path): "auto" picks by
# shape (the implicit GEMM for convs of 8+ channels); the others force one path for every CUDA
# conv, the earlier ones kept as oracles. SGN_CUDA_CONV_ALGO sets it for a process.
CUDA_CONV_ALGOS = {"auto": 0, "gemm": 1, "fused": 2, "implicit": 6}
_cuda_conv_algo = "auto"


def set_cuda_conv_algo(name: str) -> None:
    """Pick the kernel of every sparse conv on CUDA: "auto", "implicit", "fused" or "gemm"."""
    global _cuda_conv_algo
    if name not in CUDA_CONV_ALGOS:
        raise ValueError(f"CUDA conv algo must be one of {sorted(CUDA_CONV_ALGOS)}, got {name!r}")
    _cuda_conv_algo = name


def get_cuda_conv_algo() -> str:
    return _cuda_conv_algo


def conv_algo(device_type: str) -> int:
    """The ``algo`` argument of conv_forward / conv_weight_grad for tensors on ``device_type``."""
    return CUDA_CONV_ALGOS[_cuda_conv_algo] if device_type == "cuda" else 0


set_cuda_conv_algo(os.environ.get("SGN_CUDA_CONV_ALGO", "auto"))

OPS = ("hash_build", "hash_query", "subm_map", "conv_map", "invert_map", "conv_forward", "conv_weight_grad",
       "pool_forward", "pool_max_backward", "scatter_sum", "scatter_count", "scatter_max", "unique_coords", "upsample_head",
       "voxelize")
# ops with a CPU kernel alone: on other devices the torch reference serves them (by design, so
# missing_kernels does not list them)
CPU_ONLY_OPS = ("batch_norm_relu", "batch_norm_relu_backward", "point_mlp_voxelize")

subm_map = _dispatch("subm_map")
conv_map = _dispatch("conv_map")
invert_map = _dispatch("invert_map")
conv_forward = _dispatch("conv_forward")
conv_weight_grad = _dispatch("conv_weight_grad")
pool_forward = _dispatch("pool_forward")
pool_max_backward = _dispatch("pool_max_backward")
scatter_sum = _dispatch("scatter_sum")
scatter_count = _dispatch("scatter_count")
scatter_max = _dispatch("scatter_max")
unique_coords = _dispatch("unique_coords")
upsample_head = _dispatch("upsample_head")
voxelize = _dispatch("voxelize")
point_mlp_voxelize = _dispatch("point_mlp_voxelize")
batch_norm_relu = _dispatch("batch_norm_relu")
batch_norm_relu_backward = _dispatch("batch_norm_relu_backward")
