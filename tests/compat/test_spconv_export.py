"""spconv networks deploy: four networks written in the clients' style against sgn.compat.spconv (a
SECOND voxel backbone, a CenterPoint encoder with residual blocks, a U-Net with SparseInverseConv3d,
a 2D pillar backbone) go through ``torch.export`` with a dynamic voxel count (no data-dependent
guard), equal eager for other voxel counts; their AOTInductor packages run in a fresh process that
imports only torch and sgn._C and from examples/cpp/sgn_run.cpp; ``torch.compile`` runs them
without recompiling across voxel counts (their bits at 1 and 2 threads: test_spconv_threads.py)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from concurrent.futures import ThreadPoolExecutor

import pytest
import torch
import torch._dynamo
from torch._dynamo.utils import counters

import sgn.compat.spconv as spconv
from tests.compat.spconv_deploy import NETWORKS, build, export, voxels
from tests.helpers import REPO

pytest.importorskip("sgn._C")

COUNTS = (2300, 517, 1)  # other voxel counts than the export's example (3000)


@pytest.fixture(scope="module")
def exported():
    """name -> (eager model, ExportedProgram)."""
    out = {}
    for name in NETWORKS:
        model = build(name)
        out[name] = model, export(model, voxels(name, 3000, seed=0))
    return out


@pytest.mark.parametrize("name", list(NETWORKS))
def test_export_traces_without_guards_and_equals_eager_for_other_voxel_counts(exported, name):
    model, ep = exported[name]
    run = ep.module()
    for i, n in enumerate(COUNTS):
        args = voxels(name, n, seed=10 + i)
        with torch.no_grad():
            torch.testing.assert_close(run(*args), model(*args), rtol=1e-5, atol=1e-5)


def test_sparse_conv_tensor_is_a_pytree_node_that_export_takes_and_gives():
    """A backbone whose input and output are SparseConvTensors exports (flattened to features and
    indices, spatial shape and batch size as static context) and rebuilds them on the way out."""
    model = build("second")
    conv1 = spconv.SparseSequential(model.net.conv_input, model.net.conv1)
    feats, coords = voxels("second", 900, seed=3)
    x = spconv.SparseConvTensor(feats, coords, model.spatial_shape, 2)
    n = torch.export.Dim("voxels", min=1, max=1 << 20)
    with torch.no_grad():
        ep = torch.export.export(conv1, (x,), dynamic_shapes=([{0: n}, {0: n}],), strict=False)
        f2, c2 = voxels("second", 650, seed=4)
        y = spconv.SparseConvTensor(f2, c2, model.spatial_shape, 2)
        got, want = ep.module()(y), conv1(y)
    assert isinstance(got, spconv.SparseConvTensor) and got.spatial_shape == want.spatial_shape
    assert torch.equal(got.indices, want.indices) and torch.allclose(got.features, want.features, atol=1e-6)


@pytest.mark.parametrize("name", list(NETWORKS))
def test_compile_runs_every_voxel_count_without_recompiling(name):
    model = build(name)
    compiled = torch.compile(model)
    torch._dynamo.reset()
    counters.clear()
    with torch.no_grad(), torch._dynamo.config.patch(capture_dynamic_output_shape_ops=True,
                                                     capture_scalar_outputs=True):
        for i, n in enumerate((3000,) + COUNTS[:2]):
            args = voxels(name, n, seed=20 + i)
            for t in args:
                torch._dynamo.maybe_mark_dynamic(t, 0)
            torch.testing.assert_close(compiled(*args), model(*args), rtol=1e-5, atol=1e-5)
    assert counters["stats"]["unique_graphs"] > 0 and not counters["recompiles"], dict(counters)


@pytest.fixture(scope="module")
def packages(tmp_path_factory):
    """name -> the network's AOTInductor package, each made by `python -m tests.compat.spconv_deploy`
    in a process of its own, two at a time."""
    out = tmp_path_factory.mktemp("spconv_packages")

    def make(name):
        proc = subprocess.run([sys.executable, "-m", "tests.compat.spconv_deploy", name, str(out)], cwd=REPO,
                              capture_output=True, text=True)
        assert proc.returncode == 0, f"{name}: {proc.stderr[-3000:]}"
        return name, out / f"{name}.pt2"

    with ThreadPoolExecutor(2) as pool:
        return dict(pool.map(make, NETWORKS))


FRESH = """
import sys
import torch
import sgn._C  # the op library, nothing else of sgn
cases = torch.load(sys.argv[1])
out = {name: [torch._inductor.aoti_load_package(path)(*args) for args in inputs] for name, (path, inputs) in cases.items()}
torch.save(out, sys.argv[2])
print(sorted(m for m in sys.modules if m == "sgn" or m.startswith("sgn.")))
"""


def test_packages_run_in_a_fresh_process_with_only_torch_and_the_op_library(packages, tmp_path):
    cases = {name: (str(path), [voxels(name, n, seed=30 + i) for i, n in enumerate(COUNTS)])
             for name, path in packages.items()}
    torch.save(cases, tmp_path / "in.pt")
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(FRESH), str(tmp_path / "in.pt"),
                           str(tmp_path / "out.pt")], cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip().splitlines()[-1] == "['sgn', 'sgn._C']"
    outputs = torch.load(tmp_path / "out.pt")
    for name, (_, inputs) in cases.items():
        model = build(name)
        for args, got in zip(inputs, outputs[name]):
            with torch.no_grad():
                torch.testing.assert_close(got, model(*args), rtol=1e-5, atol=1e-5, msg=name)


def test_packages_run_from_the_cpp_example(packages, sgn_run, tmp_path):
    import sgn._C

    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    for name, path in packages.items():
        args = voxels(name, 1234, seed=40)
        torch.save(list(args), tmp_path / "in.pt")
        proc = subprocess.run([str(sgn_run), sgn._C.__file__, str(path), str(tmp_path / "in.pt"),
                               str(tmp_path / "out.pt")], capture_output=True, text=True, env=env)
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert f"1 outputs of {name}" in proc.stdout
        (got,) = torch.load(tmp_path / "out.pt")
        with torch.no_grad():
            torch.testing.assert_close(got, build(name)(*args), rtol=1e-5, atol=1e-5, msg=name)


def test_exported_network_refuses_a_frame_whose_strided_layer_keeps_no_site():
    """The one input a traced graph does not take: a strided layer that keeps no site (the
    BatchNorm after it could not run on an unknown count); eager runs it, giving no sites."""

    class Down(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.net = spconv.SparseSequential(spconv.SparseConv3d(4, 4, 2, stride=2, bias=False),
                                               torch.nn.BatchNorm1d(4), torch.nn.ReLU())

        def forward(self, feats, coords):
            return self.net(spconv.SparseConvTensor(feats, coords, [5, 5, 5], 1)).features

    model = Down().eval()
    feats, coords = torch.randn(3, 4), torch.tensor([[0, 0, 0, 0], [0, 2, 3, 1], [0, 4, 4, 0]], dtype=torch.int32)
    n = torch.export.Dim("voxels", min=1, max=1 << 20)
    with torch.no_grad():
        ep = torch.export.export(model, (feats, coords), dynamic_shapes=({0: n}, {0: n}), strict=False)
        torch.testing.assert_close(ep.module()(feats[1:], coords[1:]), model(feats[1:], coords[1:]))
        lone = (feats[2:], coords[2:])  # z = 4 of 5: outside every 2x2x2 window
        assert model(*lone).shape == (0, 4)
        with pytest.raises(RuntimeError):
            ep.module()(*lone)


def test_points_to_bev_with_the_voxelisation_in_the_exported_graph():
    """A deployment that takes the raw scan: sgn.sparse.voxelize (the op of spconv's generators)
    inside the exported graph, the voxel count data-dependent, then a SECOND backbone."""
    from sgn.sparse.voxelize import voxelize
    from tests.compat.voxel_cases import lidar_scan

    class PointsToBEV(torch.nn.Module):
        def __init__(self, net):
            super().__init__()
            self.net = net

        def forward(self, points):
            v = voxelize(points, [0.4, 0.4, 0.1], [0, -16, -3, 32, 16, 1], 5, 4000, axes_order="zyx")
            feats = v.voxels.sum(1) / v.num_points[:, None].clamp(min=1).to(v.voxels.dtype)  # OpenPCDet's MeanVFE
            coords = torch.cat([torch.zeros_like(v.coords[:, :1]), v.coords], 1)
            return self.net(spconv.SparseConvTensor(feats, coords, [40, 80, 80], 1))

    model = PointsToBEV(build("second").net).eval()
    n = torch.export.Dim("points", min=1, max=1 << 22)
    with torch.no_grad():
        ep = torch.export.export(model, (lidar_scan(16, 600, seed=1),), dynamic_shapes=({0: n},), strict=False)
        for seed, (beams, az) in enumerate([(32, 900), (8, 300)]):
            scan = lidar_scan(beams, az, seed=2 + seed)
            assert torch.equal(ep.module()(scan), model(scan))
