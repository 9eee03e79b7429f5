"""What the tests share that is not a fixture: the repository's paths, random sparse
volumes, synthetic model batches, and sgn_tiny configs for the synthetic data.

Every test module imports them one way, ``from tests.helpers import ...``; the
``conftest.py`` files hold only fixtures.
"""

from __future__ import annotations

import copy
import platform
import sys
from pathlib import Path

import pytest
import torch
import yaml

REPO = Path(__file__).resolve().parent.parent
TINY_CONFIG = REPO / "configs" / "sgn_tiny.yaml"
# sgn.malloc's settings are glibc's mallopt: the tests of their effect run on Linux with glibc
# (CI's machine) and nowhere else, where keep_freed_memory is a no-op that returns False
GLIBC_ONLY = pytest.mark.skipif(not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc",
                                reason="glibc's mallopt: Linux with glibc only")


# ---- sparse volumes (tests/sparse) ----

def generator(seed: int) -> torch.Generator:
    """A seeded generator on the default device (CUDA inside a cuda backend test)."""
    return torch.Generator(torch.get_default_device()).manual_seed(seed)


def random_sparse(batch: int, shape, channels: int, density: float, seed: int, dtype=torch.float64):
    """A random dense volume [B, C, *shape] (1 to 3 spatial dims) with ``density`` active sites
    and its SparseTensor."""
    import sgn.sparse as sp

    g = generator(seed)
    mask = torch.rand((batch,) + tuple(shape), generator=g) < density
    dense = torch.randn((batch, channels) + tuple(shape), generator=g, dtype=dtype) * mask.unsqueeze(1)
    return dense, mask, sp.SparseTensor.from_dense(dense, mask)


def at_sites(dense: torch.Tensor, coords: torch.Tensor) -> torch.Tensor:
    """The rows of a dense [B, C, *spatial] volume at ``coords`` [N, 1 + ndim] (b, x, ...): [N, C]."""
    c = coords.long()
    return dense.movedim(1, -1)[tuple(c[:, i] for i in range(c.shape[1]))]


# submanifold map cases (batch, shape, density, kernel, dilation) that the CUDA tests and the CUDA
# simulation's compare with the CPU maps
SUBM_MAP_CASES = [
    (1, (9, 8, 7), 0.3, [3, 3, 3], [1, 1, 1]),
    (3, (12, 10, 6), 0.1, [5, 5, 5], [1, 1, 1]),
    (2, (16, 16, 8), 0.2, [1, 1, 7], [1, 1, 1]),
    (2, (10, 10, 10), 0.5, [3, 1, 1], [2, 2, 2]),
    (2, (40, 40, 16), 0.05, [3, 3, 3], [1, 1, 1]),
]


def check_strided_conv_and_transpose(algo: int, cin: int, cout: int, dtype: torch.dtype, tol: float,
                                     wgrad_tol: float) -> None:
    """One C++ conv algo on a k3 s2 map of a random batch of 3, against the torch backend:
    the forward, the conv over the inverted map with W^T (the input gradient) and the weight
    gradient."""
    from sgn.sparse import reference

    dense, mask, x = random_sparse(3, (9, 8, 7), cin, 0.25, seed=4, dtype=dtype)
    out_coords, nbr = torch.ops.sgn.conv_map(x.coords, list(x.spatial_shape), 3, [3, 3, 3], [2, 2, 2], [1, 1, 1],
                                             [1, 1, 1], [5, 4, 4])
    w, b = torch.randn(27, cin, cout, dtype=dtype), torch.randn(cout, dtype=dtype)
    out = torch.ops.sgn.conv_forward(x.features, w, b, nbr, -1, algo)
    torch.testing.assert_close(out, reference.conv_forward(x.features, w, b, nbr, -1), rtol=tol, atol=tol)
    t = torch.ops.sgn.invert_map(nbr, x.num_sites)
    g = torch.randn(out.shape, dtype=dtype)
    wt = w.transpose(1, 2).contiguous()
    torch.testing.assert_close(torch.ops.sgn.conv_forward(g, wt, None, t, -1, algo),
                               reference.conv_forward(g, wt, None, t, -1), rtol=tol, atol=tol)
    torch.testing.assert_close(torch.ops.sgn.conv_weight_grad(x.features, g, nbr, -1, algo),
                               reference.conv_weight_grad(x.features, g, nbr, -1), rtol=wgrad_tol, atol=wgrad_tol)


# ---- model batches (tests/models), built here so the model tests do not depend on sgn.data ----

def project(grid, voxel_size, origin, image_size, shift=0.0):
    """Pinhole projection of feature-voxel centroids: proj_uv [Nf, 2] int64, fov [Nf] bool."""
    X, Y, Z = grid
    H, W = image_size
    ii, jj, kk = torch.meshgrid(torch.arange(X), torch.arange(Y), torch.arange(Z), indexing="ij")
    o = torch.tensor(origin)
    p = torch.stack([ii, jj, kk], -1).reshape(-1, 3).float() * voxel_size + o + voxel_size / 2
    xc, yc, zc = -p[:, 1] + shift, -p[:, 2] + 1.7, p[:, 0]
    f = W / 2.0
    u = torch.round(f * xc / zc.clamp_min(1e-6) + W / 2).long()
    v = torch.round(f * yc / zc.clamp_min(1e-6) + H / 2).long()
    fov = (u >= 0) & (u < W) & (v >= 0) & (v < H) & (zc > 0)
    return torch.stack([u, v], 1), fov


def make_batch(cfg: dict, B: int = 2, n_points: int = 3000, seed: int = 0, empty_points: tuple[int, ...] = ()):
    """A collated batch with the documented keys and shapes (docs/INTERFACES.md) for ``cfg``;
    the samples in ``empty_points`` have no points."""
    g = torch.Generator().manual_seed(seed)
    data = cfg["data"]
    grid = data["grid_size"]
    fgrid = [s // 2 for s in grid]
    T = len(data["frames"])
    H, W = data["image_size"]
    K = data["num_classes"]
    vs = data["voxel_size"]
    origin = data["origin"]
    img = torch.randn(B, T, 3, H, W, generator=g)
    uv, fov = zip(*[project(fgrid, 2 * vs, origin, (H, W), shift=0.3 * t) for t in range(T)])
    proj_uv = torch.stack(uv).unsqueeze(0).expand(B, -1, -1, -1).contiguous()
    fov_mask = torch.stack(fov).unsqueeze(0).expand(B, -1, -1).contiguous()
    lo = torch.tensor(origin)
    size = torch.tensor(grid, dtype=torch.float32) * vs
    pts, pb = [], []
    for b in range(B):
        n = 0 if b in empty_points else n_points
        # points on a few horizontal slabs so that voxels hold several points
        p = torch.rand(n, 3, generator=g) * size + lo
        p[:, 2] = lo[2] + size[2] * (torch.randint(0, 4, (n,), generator=g).float() + 0.5) / 4
        pts.append(p)
        pb.append(torch.full((n,), b, dtype=torch.long))
    y1 = torch.randint(0, K, (B, *grid), generator=g)
    y1[torch.rand(B, *grid, generator=g) < 0.5] = 0
    y1[torch.rand(B, *grid, generator=g) < 0.1] = 255
    y2 = torch.randint(0, K, (B, *fgrid), generator=g)
    y2[torch.rand(B, *fgrid, generator=g) < 0.5] = 0
    y2[torch.rand(B, *fgrid, generator=g) < 0.1] = 255
    return {
        "img": img, "proj_uv": proj_uv, "fov_mask": fov_mask,
        "points": torch.cat(pts), "points_batch": torch.cat(pb),
        "target_1_1": y1, "target_1_2": y2,
        "meta": [{"sequence": "00", "frame_id": f"{b:06d}", "dataset": "synthetic"} for b in range(B)],
    }


def slice_batch(batch: dict, b: int) -> dict:
    """Sample b of a collated batch, as a batch of one."""
    keep = batch["points_batch"] == b
    out = {k: batch[k][b : b + 1] for k in ("img", "proj_uv", "fov_mask", "target_1_1", "target_1_2")}
    out["points"] = batch["points"][keep]
    out["points_batch"] = torch.zeros(int(keep.sum()), dtype=torch.long)
    out["meta"] = [batch["meta"][b]]
    return out


# ---- configs (tests/engine) ----

def tiny_config(root: Path, **train) -> dict:
    """sgn_tiny on the tiny synthetic data at ``root``; ``train`` overrides the train section."""
    from sgn.data import synthetic_data_config

    with open(TINY_CONFIG) as f:
        cfg = yaml.safe_load(f)
    cfg["data"] = synthetic_data_config(root, "tiny", frames=cfg["data"]["frames"])
    cfg["train"].update({"batch_size": 1, "num_workers": 0, "val_every": 0, "warmup_iters": 2})
    cfg["train"].update(train)
    return copy.deepcopy(cfg)


def write_config(cfg: dict, path: Path) -> Path:
    """``cfg`` as YAML at ``path``."""
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def run_python(code: str) -> str:
    """``code`` run by this Python in a fresh process at the repository root: its stdout (the test
    fails with its stderr when it fails)."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def load_benchmark(name: str):
    """The module of ``benchmarks/<name>.py`` (the benchmark scripts are not a package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, REPO / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def run_benchmark(bench, argv: list[str]) -> tuple[int, bool]:
    """``bench.main(argv)`` (a module of :func:`load_benchmark`): its return code and whether it
    left torch's thread count as it found it; the count is restored either way."""
    import torch

    threads = torch.get_num_threads()
    try:
        rc = bench.main(argv)
        return rc, torch.get_num_threads() == threads
    finally:
        torch.set_num_threads(threads)
