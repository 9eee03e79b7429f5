"""Writes tests/compat/data/spconv_2.3.8_voxels.pt: what the real spconv 2.3.8 (CPU build) gives
for the point-to-voxel cases of tests/compat/voxel_cases.py, through every entry point OpenPCDet-
and mmdet3d-style code calls (``spconv.utils.Point2VoxelCPU{1..4}d``: ``point_to_voxel``,
``point_to_voxel_empty_mean``, ``point_to_voxel_static``, the buffers after a call with
``clear_voxels=False``, ``calc_meta_data``; ``spconv.pytorch.utils.PointToVoxel``), so that the
tests compare sgn.compat.spconv with spconv itself without having it installed. The KITTI-size
scan's outputs are stored as SHA-256 digests of their bytes.

Run with a Python that has spconv 2.3.8 (``python -m venv /tmp/spv && /tmp/spv/bin/pip install
torch==2.13.0 spconv==2.3.8``), from the repository root:

    /tmp/spv/bin/python -m tests.compat.make_spconv_voxel_fixtures
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import torch

from tests.compat.voxel_cases import GENERATOR_CASES, STORED_WHOLE, small_cloud

OUT = Path(__file__).resolve().parent / "data" / "spconv_2.3.8_voxels.pt"


def digest(arr: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(arr).tobytes()).hexdigest()


def record(case: str) -> dict:
    from cumm import tensorview as tv
    import spconv.utils as su
    from spconv.pytorch.utils import PointToVoxel

    ndim, vsize, crange, feats, max_v, max_p, make = GENERATOR_CASES[case]
    pts = make()
    gen = getattr(su, f"Point2VoxelCPU{ndim}d")(vsize, crange, feats, max_v, max_p)
    out = {"grid_size": list(gen.grid_size), "meta": [list(v) for v in gen.calc_meta_data(vsize, crange)]}
    out["point_to_voxel"] = [t.numpy() for t in gen.point_to_voxel(tv.from_numpy(pts.numpy()))]
    out["point_to_voxel_empty_mean"] = [t.numpy() for t in gen.point_to_voxel_empty_mean(tv.from_numpy(pts.numpy()))]
    # the static form, with the point-to-voxel ids
    ids = np.full([pts.shape[0]], -7, np.int64)
    v, g, s, r = gen.calc_meta_data(vsize, crange)
    res = su.__dict__[f"Point2VoxelCPU{ndim}d"].point_to_voxel_static(
        tv.from_numpy(pts.numpy()), gen.voxels, gen.indices, gen.num_per_voxel, gen.densehashdata, tv.from_numpy(ids),
        v, g, s, r, True)
    out["point_to_voxel_static"] = [t.numpy() for t in res] + [ids.copy()]
    # spconv.pytorch.utils.PointToVoxel on the CPU
    p2v = PointToVoxel(vsize, crange, feats, max_v, max_p)
    out["PointToVoxel"] = [t.numpy() for t in p2v.generate_voxel_with_id(pts)]
    out["PointToVoxel_empty_mean"] = [t.numpy() for t in p2v.generate_voxel_with_id(pts, empty_mean=True)]
    if case == "3d":  # a second cloud without clearing: the unused slots keep the first call's values
        other = small_cloud(900, 3, 4, seed=33)
        gen.point_to_voxel(tv.from_numpy(pts.numpy()))
        res = [t.numpy() for t in gen.point_to_voxel(tv.from_numpy(other.numpy()), False)]
        out["second_call_no_clear"] = {"points": other, "returned": res, "voxels": gen.voxels.numpy(),
                                       "indices": gen.indices.numpy(), "num_per_voxel": gen.num_per_voxel.numpy()}
        p2v(pts)
        res = [t.numpy() for t in p2v.generate_voxel_with_id(other, clear_voxels=False)]
        out["PointToVoxel_second_call_no_clear"] = res + [p2v.voxels.numpy().copy()]
    if case not in STORED_WHOLE:
        out = {k: ([digest(a) for a in v] if isinstance(v, list) and k not in ("grid_size", "meta") else v)
               for k, v in out.items()}
        out["points_digest"] = digest(pts.numpy())
    else:
        out["points"] = pts
    return out


def main() -> None:
    import spconv

    out = {"version": spconv.__version__, "cases": {case: record(case) for case in GENERATOR_CASES}}
    OUT.parent.mkdir(parents=True, exist_ok=True)
    torch.save(out, OUT)
    print(f"wrote {OUT} ({OUT.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
