"""The CUDA simulation from Python: load it, pick the launch order, count launches, route
``sgn.sparse``'s ops to the simulated kernels, and one workload that launches every kernel.

``torch.ops.sgn_sim.<op>`` is the CUDA kernel of ``<op>`` (csrc/**/*_cuda.cu) run on the host,
on CPU tensors; ``torch.ops.sgn_sim_cpu.<op>`` the CPU kernel of the same build;
``torch.ops.sgn_sim_rt`` the runtime's controls (tests/cuda_sim/runtime.cpp).
"""

from __future__ import annotations

import contextlib
import os
import re
from dataclasses import dataclass
from typing import Callable, Iterator

import torch

from tests.cuda_sim import build

SANITIZE = os.environ.get("SGN_CUDA_SIM_SANITIZE", "0") == "1"


def gpu_ops():
    """The simulated CUDA ops."""
    return torch.ops.sgn_sim


def cpu_ops():
    """The CPU ops they are compared with: sgn._C's, or in the sanitized run the CPU kernels of the
    sanitized build (so AddressSanitizer + UBSan watch the CPU kernels too)."""
    return torch.ops.sgn_sim_cpu if SANITIZE else torch.ops.sgn


def load() -> None:
    """Builds (incrementally) and loads the simulation library of this process's variant."""
    import sgn.sparse  # noqa: F401  (sgn._C first: the CPU ops the tests compare with)

    build.load(SANITIZE)


@dataclass(frozen=True)
class Mode:
    """One way to run a launch: the order of its (block, thread)s, a cap on the grid's blocks
    (grid-stride loops then wrap), and how many host threads run it at once."""

    order: str = "shuffled"
    seed: int = 0
    grid_cap: int = 0
    host_threads: int = 1

    def __str__(self) -> str:
        parts = [self.order if self.order != "shuffled" else f"shuffled{self.seed}"]
        if self.grid_cap:
            parts.append(f"grid{self.grid_cap}")
        if self.host_threads > 1:
            parts.append(f"threads{self.host_threads}")
        return "-".join(parts)


# Two shuffled orders, the natural and the reversed order, a grid of two blocks, two host threads.
MODES = [Mode("shuffled", 1), Mode("shuffled", 2), Mode("in_order"), Mode("reversed"),
         Mode("shuffled", 3, grid_cap=2), Mode("shuffled", 4, host_threads=2)]


def configure(mode: Mode) -> None:
    torch.ops.sgn_sim_rt.configure(mode.order, mode.seed, mode.grid_cap, mode.host_threads)


@contextlib.contextmanager
def running(mode: Mode) -> Iterator[None]:
    configure(mode)
    try:
        yield
    finally:
        configure(Mode())


def in_every_mode(fn: Callable[[], object], modes=MODES) -> list:
    """fn()'s result under each mode."""
    results = []
    for mode in modes:
        with running(mode):
            results.append(fn())
    return results


def sites() -> dict[str, int]:
    """Every compiled launch site (kernel and template arguments) -> launches since the last reset."""
    names, counts = torch.ops.sgn_sim_rt.sites()
    return dict(zip(names, counts))


def reset_counts() -> None:
    torch.ops.sgn_sim_rt.reset_counts()


def reset_device() -> str:
    """Clears a sticky device-side assert; returns its message ('' if none)."""
    return torch.ops.sgn_sim_rt.reset_device()


def _without_launch_bounds(text: str) -> str:
    """text less its __launch_bounds__(...) annotations (their arguments nest parentheses)."""
    out, i = [], 0
    while (j := text.find("__launch_bounds__(", i)) >= 0:
        out.append(text[i:j])
        depth, k = 0, j + len("__launch_bounds__")
        while True:
            depth += {"(": 1, ")": -1}.get(text[k], 0)
            k += 1
            if depth == 0:
                break
        i = k
    return "".join(out) + text[i:]


def source_kernels() -> set[str]:
    """The names of the __global__ functions in csrc/**/*.cu."""
    names = set()
    for cu in build.cuda_sources():
        names.update(re.findall(r"__global__\s+void\s+(\w+)\s*\(", _without_launch_bounds(cu.read_text())))
    return names


def route_sparse_ops(monkeypatch, lib=None) -> None:
    """Make ``sgn.sparse.ops.<op>`` (what the library calls) run ``lib``'s ops (default: the
    simulated CUDA kernels)."""
    from sgn.sparse import ops

    lib = lib or gpu_ops()
    for name in ops.OPS:
        if hasattr(ops, name):  # (the hash-table ops have no Python entry point)
            monkeypatch.setattr(ops, name, getattr(lib, name))


CUDA_DTYPES = (torch.float32, torch.float64, torch.float16, torch.bfloat16)  # what the CUDA kernels dispatch on
IMPLICIT_ROWS = 64  # the implicit GEMM's row thresholds in the simulation's tests (conftest.py)


def exercise_every_kernel(lib=None, dtypes=CUDA_DTYPES) -> None:
    """Calls every op of ``lib`` (default torch.ops.sgn_sim) on small inputs of every dtype its
    CUDA kernels dispatch on, so that every compiled launch site runs."""
    lib = lib or torch.ops.sgn_sim
    g = torch.Generator().manual_seed(0)
    coords = torch.unique(torch.randint(0, 6, (60, 4), generator=g, dtype=torch.int32), dim=0)
    coords[:, 0] %= 2
    coords = torch.unique(coords, dim=0).contiguous()
    n = coords.shape[0]
    keys, vals = lib.hash_build(torch.arange(0, 3 * n, 3, dtype=torch.long), 0)
    lib.hash_query(keys, vals, torch.arange(-2, 3 * n, dtype=torch.long))
    lib.unique_coords(torch.cat([coords, coords[:7]]).contiguous())
    nbr = lib.subm_map(coords, [6, 6, 6], 2, [3, 3, 3], [1, 1, 1])
    out_coords, snbr = lib.conv_map(coords, [6, 6, 6], 2, [3, 3, 3], [2, 2, 2], [1, 1, 1], [1, 1, 1], [3, 3, 3])
    lib.invert_map(snbr, n)
    lib.conv_map(coords, [6, 6, 6], 2, [2, 2, 2], [2, 2, 2], [0, 0, 0], [1, 1, 1], [12, 12, 12], True)
    # more rows than an implicit-GEMM tile (64), so that the rows are sorted by offset mask
    big = torch.unique(torch.randint(0, 9, (400, 4), generator=g, dtype=torch.int32), dim=0)
    big[:, 0] %= 2
    big = torch.unique(big, dim=0).contiguous()
    big_nbr = lib.subm_map(big, [9, 9, 9], 2, [3, 3, 3], [1, 1, 1])
    implicit = lib is torch.ops.sgn_sim  # (algo 6 is CUDA's)
    for dtype in dtypes:
        for cin, cout in ((4, 5), (40, 3)):  # the fused path and the im2col + GEMM path
            x = torch.randn(n, cin, generator=g).to(dtype)
            w = torch.randn(27, cin, cout, generator=g).to(dtype)
            b = torch.randn(cout, generator=g).to(dtype)
            out = lib.conv_forward(x, w, b, nbr, 13)
            lib.conv_forward(out, w.transpose(1, 2).contiguous(), None, nbr, 13, 0, True)
            lib.conv_weight_grad(x, out, nbr, 13)
        tf32_too = [False, True] if implicit and dtype == torch.float32 else [False]
        for tf32 in tf32_too:  # float32 on the FMA kernels, and on tf32 tensor cores when allowed
            was, torch.backends.cuda.matmul.allow_tf32 = torch.backends.cuda.matmul.allow_tf32, tf32
            try:
                for cout in ((16, 32, 64) if implicit else ()):  # every tile width of the implicit GEMM
                    x = torch.randn(big.shape[0], 16, generator=g).to(dtype)
                    w = torch.randn(27, 16, cout, generator=g).to(dtype)
                    lib.conv_forward(x, w, None, big_nbr, 13, 6)
                    if cout == 16:
                        lib.conv_weight_grad(x, x, big_nbr, 13, 6)
            finally:
                torch.backends.cuda.matmul.allow_tf32 = was
        x = torch.randn(n, 3, generator=g).to(dtype)
        lib.pool_forward(x, snbr, 0)
        pooled, arg = lib.pool_forward(x, snbr, 1)
        lib.pool_max_backward(pooled, arg, lib.invert_map(snbr, n))
        src = torch.randn(n, 3, generator=g).to(dtype)
        index = torch.randint(0, 5, (n,), generator=g)
        lib.scatter_sum(src, index, 7)
        lib.scatter_max(src, index, 7)
    lib.scatter_count(torch.randint(0, 5, (n,), generator=g), 7)
    for dtype in (torch.float32, torch.float64):
        pts = torch.rand(90, 4, generator=g).to(dtype) * 3
        for vdtype in (torch.float32, torch.float64):
            lib.voxelize(pts, [0.5, 0.4, 0.3], [0.0, 0.0, 0.0], [6, 6, 6], [2, 1, 0], 20, 3, True, vdtype)
        x = torch.randn(1, 3, 2, 4, 8, generator=g).to(dtype)
        lib.upsample_head(x, torch.ones(8, dtype=dtype), torch.zeros(8, dtype=dtype),
                          torch.randn(5, 8, generator=g).to(dtype), torch.zeros(5, dtype=dtype), 1e-5)
