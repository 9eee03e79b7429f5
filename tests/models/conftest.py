"""Synthetic batches with the documented keys and shapes (docs/INTERFACES.md), built here so the
model tests do not depend on sgn.data."""

from __future__ import annotations

import os

import pytest
import torch

from sgn.models import load_config

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TINY = os.path.join(ROOT, "configs", "sgn_tiny.yaml")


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


@pytest.fixture(autouse=True)
def _one_thread():
    """These tensors are small: one thread is as fast, and on a shared runner (more busy
    threads than cores) a 2-thread pool stalls at every barrier (20x slower measured).
    An explicit OMP_NUM_THREADS wins."""
    if "OMP_NUM_THREADS" in os.environ:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def tiny_cfg() -> dict:
    return load_config(TINY)
