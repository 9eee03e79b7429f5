"""spconv's point-to-voxel generators on sgn.compat.spconv, bit for bit against what the real spconv
2.3.8 gave (tests/compat/data/spconv_2.3.8_voxels.pt, recorded by make_spconv_voxel_fixtures.py),
through every entry point its callers use, and OpenPCDet's data processor code shape, unchanged."""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import sgn.compat
from sgn.compat.cumm import tensorview as tv
from sgn.compat.spconv import utils as su
from sgn.compat.spconv.pytorch.utils import PointToVoxel, gather_features_by_pc_voxel_id
from tests.compat.voxel_cases import GENERATOR_CASES, STORED_WHOLE, small_cloud

FIXTURES = torch.load(Path(__file__).resolve().parent / "data" / "spconv_2.3.8_voxels.pt", weights_only=False)
CASES = FIXTURES["cases"]


def bits(a) -> np.ndarray:
    """The array's bytes as unsigned integers (so -0.0 != 0.0 and NaN == NaN, as bits)."""
    a = np.ascontiguousarray(a.numpy() if isinstance(a, torch.Tensor) else a)
    return a.view({1: np.uint8, 2: np.uint16, 4: np.uint32, 8: np.uint64}[a.itemsize])


def assert_bits_equal(ours, theirs, what: str) -> None:
    if isinstance(theirs, str):  # a digest
        got = hashlib.sha256(np.ascontiguousarray(ours).tobytes()).hexdigest()
        assert got == theirs, f"{what}: digest differs from spconv's"
        return
    ours = np.asarray(ours)
    assert ours.dtype == theirs.dtype and ours.shape == theirs.shape, \
        f"{what}: {ours.dtype} {ours.shape} vs spconv's {theirs.dtype} {theirs.shape}"
    assert np.array_equal(bits(ours), bits(theirs)), f"{what}: values differ from spconv's"


def spconv_cpu_mean_defect(voxels: np.ndarray, num: np.ndarray) -> np.ndarray:
    """What spconv 2.3.8's CPU empty-mean gives: each voxel's mean starts from the previous voxel's
    (its buffer is cleared with std::vector::clear() and then indexed), float32 throughout."""
    out = voxels.copy()
    residue = np.zeros(voxels.shape[2], np.float32)
    for i in range(voxels.shape[0]):
        n = int(num[i])
        if n > 0:
            m = residue.copy()
            for j in range(n):
                m += voxels[i, j]
            m /= np.float32(n)
            out[i, n:] = m
            residue = m
    return out


def true_mean(voxels: np.ndarray, num: np.ndarray) -> np.ndarray:
    out = voxels.copy()
    for i in range(voxels.shape[0]):
        n = int(num[i])
        s = np.zeros(voxels.shape[2], np.float32)
        for j in range(n):
            s += voxels[i, j]
        out[i, n:] = s / np.float32(n)
    return out


def points_of(case: str) -> torch.Tensor:
    pts = GENERATOR_CASES[case][-1]()
    rec = CASES[case]
    if "points" in rec:
        assert np.array_equal(bits(pts), bits(rec["points"])), "the case's cloud changed since it was recorded"
    else:
        assert hashlib.sha256(pts.numpy().tobytes()).hexdigest() == rec["points_digest"], \
            "the case's cloud changed since it was recorded"
    return pts


@pytest.mark.parametrize("case", list(GENERATOR_CASES))
def test_point2voxel_cpu_equals_spconv_bit_for_bit(case):
    ndim, vsize, crange, feats, max_v, max_p, _ = GENERATOR_CASES[case]
    rec, pts = CASES[case], points_of(case)
    gen = getattr(su, f"Point2VoxelCPU{ndim}d")(vsize, crange, feats, max_v, max_p)
    assert gen.grid_size == rec["grid_size"]
    meta = gen.calc_meta_data(vsize, crange)
    assert [list(v) for v in meta] == rec["meta"]
    for name, got in [("point_to_voxel", gen.point_to_voxel(tv.from_numpy(pts.numpy()))),
                      ("PointToVoxel", PointToVoxel(vsize, crange, feats, max_v, max_p).generate_voxel_with_id(pts))]:
        for i, (ours, theirs) in enumerate(zip(got, rec[name])):
            assert_bits_equal(ours.numpy(), theirs, f"{case} {name}[{i}]")
    ids = np.full([pts.shape[0]], -7, np.int64)
    res = type(gen).point_to_voxel_static(tv.from_numpy(pts.numpy()), gen.voxels, gen.indices, gen.num_per_voxel,
                                          gen.densehashdata if pts.shape[0] < 1000 else None, tv.from_numpy(ids),
                                          *meta, True)
    for i, (ours, theirs) in enumerate(zip([t.numpy() for t in res] + [ids], rec["point_to_voxel_static"])):
        assert_bits_equal(ours, theirs, f"{case} point_to_voxel_static[{i}]")


@pytest.mark.parametrize("case", STORED_WHOLE)
def test_empty_mean_is_the_true_mean_where_spconv_cpu_carries_the_previous_voxel(case):
    """sgn gives every voxel the mean of its points (spconv's GPU rule); spconv's CPU output is
    exactly our voxels with its defect applied, so the difference is that defect and nothing else."""
    ndim, vsize, crange, feats, max_v, max_p, _ = GENERATOR_CASES[case]
    rec, pts = CASES[case], points_of(case)
    gen = getattr(su, f"Point2VoxelCPU{ndim}d")(vsize, crange, feats, max_v, max_p)
    plain = [t.numpy() for t in gen.point_to_voxel(tv.from_numpy(pts.numpy()))]
    voxels, idx, num = [t.numpy() for t in gen.point_to_voxel_empty_mean(tv.from_numpy(pts.numpy()))]
    p2v = PointToVoxel(vsize, crange, feats, max_v, max_p).generate_voxel_with_id(pts, empty_mean=True)
    for name, got in [("point_to_voxel_empty_mean", [voxels, idx, num]),
                      ("PointToVoxel_empty_mean", [t.numpy() for t in p2v])]:
        theirs = rec[name]
        assert_bits_equal(got[1], theirs[1], f"{case} {name} indices")
        assert_bits_equal(got[2], theirs[2], f"{case} {name} num_per_voxel")
        assert_bits_equal(spconv_cpu_mean_defect(plain[0], plain[2]), theirs[0], f"{case} {name}: spconv's defect")
        assert_bits_equal(got[0], true_mean(plain[0], plain[2]), f"{case} {name}: the mean")
        if len(num):  # the first voxel has no previous one: there the two agree
            assert_bits_equal(got[0][:1], theirs[0][:1], f"{case} {name}: first voxel")


def test_second_call_without_clearing_keeps_spconvs_stale_slots():
    ndim, vsize, crange, feats, max_v, max_p, _ = GENERATOR_CASES["3d"]
    rec, pts = CASES["3d"]["second_call_no_clear"], points_of("3d")
    gen = su.Point2VoxelCPU3d(vsize, crange, feats, max_v, max_p)
    gen.point_to_voxel(tv.from_numpy(pts.numpy()))
    returned = gen.point_to_voxel(tv.from_numpy(rec["points"].numpy()), False)
    for i, (ours, theirs) in enumerate(zip(returned, rec["returned"])):
        assert_bits_equal(ours.numpy(), theirs, f"returned[{i}]")
    for name in ("voxels", "indices", "num_per_voxel"):  # the whole buffers
        assert_bits_equal(getattr(gen, name).numpy(), rec[name], name)
    p2v = PointToVoxel(vsize, crange, feats, max_v, max_p)
    p2v(pts)
    got = p2v.generate_voxel_with_id(rec["points"], clear_voxels=False)
    theirs = CASES["3d"]["PointToVoxel_second_call_no_clear"]
    for i, (ours, t) in enumerate(zip(list(got) + [p2v.voxels], theirs)):
        assert_bits_equal(ours.numpy(), t, f"PointToVoxel second call [{i}]")


def test_a_calls_results_are_its_own_where_spconvs_are_views_the_next_call_overwrites():
    gen = su.Point2VoxelCPU3d([0.5, 0.5, 0.5], [0, 0, 0, 4, 4, 4], 4, 100, 3)
    voxels, _, _ = gen.point_to_voxel(tv.from_numpy(small_cloud(200, 3, 4, seed=1).numpy()))
    view, copy = voxels.numpy_view(), voxels.numpy()
    gen.point_to_voxel(tv.from_numpy(small_cloud(200, 3, 4, seed=2).numpy()))
    assert np.array_equal(view, copy)
    assert not np.array_equal(gen.voxels.numpy()[: len(copy)], copy)  # the buffer holds the second call's


class VoxelGeneratorWrapper:
    """OpenPCDet's data-processor wrapper, in its code shape: it imports spconv and cumm by name
    (here resolved by sgn.compat.install()), builds a ``Point2VoxelCPU3d`` and calls it per frame."""

    def __init__(self, vsize_xyz, coors_range_xyz, num_point_features, max_num_points_per_voxel, max_num_voxels):
        from spconv.utils import Point2VoxelCPU3d as VoxelGenerator
        from cumm import tensorview as tv  # noqa: F811

        self._tv = tv
        self._voxel_generator = VoxelGenerator(vsize_xyz=vsize_xyz, coors_range_xyz=coors_range_xyz,
                                               num_point_features=num_point_features,
                                               max_num_points_per_voxel=max_num_points_per_voxel,
                                               max_num_voxels=max_num_voxels)

    def generate(self, points):
        voxel_output = self._voxel_generator.point_to_voxel(self._tv.from_numpy(points))
        tv_voxels, tv_coordinates, tv_num_points = voxel_output
        return tv_voxels.numpy(), tv_coordinates.numpy(), tv_num_points.numpy()


@pytest.fixture
def installed():
    saved = {k: v for k, v in sys.modules.items() if k.split(".")[0] in ("spconv", "cumm")}
    sgn.compat.install(torch_scatter=False)
    yield
    sgn.compat.uninstall()
    sys.modules.update(saved)


def test_openpcdet_style_data_processor_runs_unchanged_on_the_compat(installed):
    import cumm

    assert cumm.__name__ == "sgn.compat.cumm"  # no real cumm here: ours stands in
    ndim, vsize, crange, feats, max_v, max_p, _ = GENERATOR_CASES["kitti_scan"]
    voxels, coords, num = VoxelGeneratorWrapper(vsize, crange, feats, max_p, max_v).generate(
        points_of("kitti_scan").numpy())
    theirs = CASES["kitti_scan"]["point_to_voxel"]
    for i, (ours, t) in enumerate(zip([voxels, coords, num], theirs)):
        assert_bits_equal(ours, t, f"kitti scan output {i}")
    assert voxels.shape == (max_v, max_p, 4) and coords.dtype == np.int32  # the cap bites on this scan


def test_gather_features_by_pc_voxel_id_puts_voxel_results_back_on_points():
    pts = small_cloud(300, 3, 4, seed=9)
    _, _, _, ids = PointToVoxel([0.5, 0.5, 0.5], [0, 0, 0, 4, 4, 4], 4, 50, 3).generate_voxel_with_id(pts)
    per_voxel = torch.randn(int(ids.max()) + 1, 2)
    got = gather_features_by_pc_voxel_id(per_voxel, ids, invalid_value=-9)
    assert torch.equal(got[ids >= 0], per_voxel[ids[ids >= 0]]) and bool((got[ids < 0] == -9).all())
    assert bool((ids < 0).any()) and bool((ids >= 0).any())


def test_generator_errors_name_what_is_wrong():
    gen = su.Point2VoxelCPU3d([0.5, 0.5, 0.5], [0, 0, 0, 4, 4, 4], 4, 10, 3)
    with pytest.raises(ValueError, match="num features"):
        gen.point_to_voxel(tv.from_numpy(np.zeros((5, 5), np.float32)))
    with pytest.raises(TypeError, match="tensorview tensor, a numpy array or a torch tensor"):
        gen.point_to_voxel([[0.0, 0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="float32 or float64"):
        gen.point_to_voxel(tv.from_numpy(np.zeros((5, 4), np.float16)))
    with pytest.raises(ValueError, match="3 voxel sizes"):
        su.Point2VoxelCPU3d([0.5, 0.5], [0, 0, 4, 4], 4, 10, 3)
    with pytest.raises(ValueError, match="holds no voxel"):
        su.Point2VoxelCPU3d([0.5, 0.5, 0.5], [0, 0, 4, 4, 4, 0], 4, 10, 3)
    with pytest.raises(ValueError, match="your pc device is wrong"):
        PointToVoxel([0.5, 0.5, 0.5], [0, 0, 0, 4, 4, 4], 4, 10, 3, device="meta")(torch.zeros(3, 4))
    if not torch.cuda.is_available():
        with pytest.raises(RuntimeError, match="needs a CUDA device"):
            su.Point2VoxelGPU3d([0.5, 0.5, 0.5], [0, 0, 0, 4, 4, 4], 4, 10, 3)
