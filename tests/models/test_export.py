"""torch.export of every packaged config (small geometry) with a dynamic point count: the exported
program equals the eager model on batches with other point counts (none included); an
AOTInductor package of sgn_tiny runs in a fresh process that imports only torch and the op
library; PackagedModel refuses what it cannot run, naming why."""

from __future__ import annotations

import copy

import json
import subprocess
import sys
import textwrap
import zipfile

import pytest
import torch
import yaml

from sgn.configs import load_config
from sgn.models.export import INPUT_KEYS, ExportError, PackagedModel, example_inputs, export, package_metadata
from sgn.models.sgn import build_model
from tests.helpers import REPO

CONFIGS = ["sgn_tiny", "sgn_tiny_nyuv2", "sgn_s_semantickitti", "sgn_l_semantickitti", "sgn_t_semantickitti",
           "sgn_s_kitti360", "sgn_l_kitti360", "sgn_t_kitti360"]


def small(name: str) -> dict:
    """The packaged config on a small grid and images (the full geometry exports the same graph,
    slowly)."""
    cfg = copy.deepcopy(load_config(name))
    cfg["data"]["grid_size"] = [32, 32, 8] if "nyu" not in name else [24, 24, 12]
    cfg["data"]["image_size"] = [64, 96]
    return cfg


def assert_same_outputs(eager: dict, exported: dict) -> None:
    assert sorted(eager) == sorted(exported)
    for key, value in eager.items():
        if value.is_floating_point():
            torch.testing.assert_close(exported[key], value, rtol=1e-4, atol=1e-4, msg=key)
        else:
            assert torch.equal(exported[key], value), key


@pytest.mark.parametrize("name", CONFIGS)
def test_export_of_every_packaged_config_equals_eager_for_other_point_counts(name):
    torch.manual_seed(0)
    cfg = small(name)
    model = build_model(cfg).eval()
    ep = export(model, example_inputs(cfg, num_points=1500, seed=0))
    run = ep.module()
    for n, seed in ((800, 1), (4000, 2), (0, 3)):
        batch = example_inputs(cfg, num_points=n, seed=seed)
        with torch.no_grad():
            assert_same_outputs(model(batch), run(batch))


@pytest.fixture(scope="module")
def tiny_package(exported):
    """sgn_tiny on the synthetic data's geometry, trained a few steps and exported by `sgn export`
    (the session's one package, tests/conftest.py): (path, eager model, config)."""
    return exported["pt2"], exported["model"], exported["cfg"]


FRESH = """
import sys
import torch
import sgn._C  # the op library, nothing else of sgn
run = torch._inductor.aoti_load_package(sys.argv[1])
inputs = torch.load(sys.argv[2])
torch.save(run(inputs), sys.argv[3])
print(sorted(m for m in sys.modules if m == "sgn" or m.startswith("sgn.")))
"""


def test_a_package_runs_in_a_fresh_process_with_only_torch_and_the_op_library(tiny_package, tmp_path):
    path, model, cfg = tiny_package
    for n, seed in ((2500, 5), (0, 6)):
        batch = example_inputs(cfg, num_points=n, seed=seed)
        torch.save(batch, tmp_path / "in.pt")
        proc = subprocess.run([sys.executable, "-c", textwrap.dedent(FRESH), str(path), str(tmp_path / "in.pt"),
                               str(tmp_path / "out.pt")], cwd=REPO, capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert proc.stdout.strip().splitlines()[-1] == "['sgn', 'sgn._C']"
        with torch.no_grad():
            assert_same_outputs(model(batch), torch.load(tmp_path / "out.pt"))


def test_packaged_model_checks_the_package_and_each_batch(tiny_package, tmp_path):
    path, model, cfg = tiny_package
    run = PackagedModel(path)
    assert run.config_name == "sgn_tiny" and run.geometry["grid_size"] == [64, 64, 8]
    batch = example_inputs(cfg, num_points=900, seed=7)
    with torch.no_grad():
        assert_same_outputs(model(batch), run(batch))
    run.check_config(cfg)
    other = copy.deepcopy(cfg)
    other["data"]["grid_size"] = [32, 32, 8]
    with pytest.raises(ExportError, match=r"another geometry than the config: grid_size: package \[64, 64, 8\], "
                                          r"config \[32, 32, 8\]"):
        run.check_config(other)
    bad = dict(batch, img=batch["img"][..., :32])
    T = len(cfg["data"]["frames"])
    with pytest.raises(ExportError, match=rf"batch\['img'\] must be \[B, {T}, 3, 64, 192\] for this package"):
        run(bad)
    bad = dict(batch, proj_uv=batch["proj_uv"][:, :, :10])
    with pytest.raises(ExportError, match=r"batch\['proj_uv'\] must be"):
        run(bad)
    nan = dict(batch, points=batch["points"].clone())
    nan["points"][3, 1] = float("nan")
    with pytest.raises(ValueError, match=r"batch\['points'\] contains NaN"):
        run(nan)
    with pytest.raises(ExportError, match=r"the batch has no \['points_batch'\]"):
        run({k: v for k, v in batch.items() if k != "points_batch"})


def _with_metadata(src, dst, drop=(), **changes):
    """A copy of a package whose metadata says something else (as one made elsewhere would)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename.endswith("_metadata.json"):  # (the wrapper's and the kernel's copy)
                meta = {k: v for k, v in json.loads(data).items() if k not in drop}
                meta.update(changes)
                data = json.dumps(meta).encode()
            zout.writestr(item, data)
    return dst


def test_packaged_model_refuses_packages_it_cannot_run(tiny_package, tmp_path):
    path, _, _ = tiny_package
    with pytest.raises(ExportError, match="model package not found"):
        PackagedModel(tmp_path / "nothing.pt2")
    (tmp_path / "junk.pt2").write_bytes(b"not a zip")
    with pytest.raises(ExportError, match="is not an AOTInductor package of this torch"):
        PackagedModel(tmp_path / "junk.pt2")
    old = _with_metadata(path, tmp_path / "old.pt2", torch_version="2.9.0+cpu")
    with pytest.raises(ExportError, match=r"was compiled by torch 2.9.0\+cpu, this is torch .*: compile it again"):
        PackagedModel(old)
    with pytest.raises(ExportError, match="not one of sgn's"):
        PackagedModel(_with_metadata(path, tmp_path / "foreign.pt2", drop=("geometry",)))


def test_example_inputs_have_the_documented_shapes():
    cfg = small("sgn_tiny")
    x = example_inputs(cfg, batch_size=2, num_points=10)
    assert list(x) == list(INPUT_KEYS)
    T = len(cfg["data"]["frames"])
    assert x["img"].shape == (2, T, 3, 64, 96) and x["proj_uv"].shape == (2, T, 16 * 16 * 4, 2)
    assert x["fov_mask"].dtype == torch.bool and x["points_batch"].tolist() == sorted(x["points_batch"].tolist())
    with pytest.raises(ExportError, match=r"no \['image_size'\]"):
        example_inputs({"data": {k: v for k, v in cfg["data"].items() if k != "image_size"}})
    assert yaml.safe_dump(json.loads(package_metadata(cfg, "cpu")["geometry"]))  # plain data


def test_the_cpp_loader_runs_a_package_without_python(tiny_package, sgn_run, tmp_path):
    """examples/cpp/sgn_run.cpp, built against the CPU torch wheel's libtorch, runs the package with
    our op library dlopen()ed (its Python module init is never needed) and gives eager's outputs."""
    import os

    import sgn._C

    exe = sgn_run
    path, model, cfg = tiny_package
    batch = example_inputs(cfg, num_points=1800, seed=9)
    torch.save([batch[k] for k in INPUT_KEYS], tmp_path / "in.pt")
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    proc = subprocess.run([str(exe), sgn._C.__file__, str(path), str(tmp_path / "in.pt"), str(tmp_path / "out.pt")],
                          capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "5 outputs of sgn_tiny" in proc.stdout
    outputs = torch.load(tmp_path / "out.pt")
    with torch.no_grad():
        eager = model(batch)
    assert_same_outputs(eager, dict(zip(eager, outputs)))


def test_without_the_op_library_a_package_is_refused_naming_what_is_missing(tiny_package, monkeypatch):
    """A process that did not load sgn._C: torch's own loader names the first sgn op it lacks;
    PackagedModel (sgn predict / eval --model) names the op library."""
    path, _, _ = tiny_package
    bare = "import sys, torch\ntry:\n    torch._inductor.aoti_load_package(sys.argv[1])\nexcept RuntimeError as e:\n" \
           "    print(e)\n"
    proc = subprocess.run([sys.executable, "-c", bare, str(path)], cwd="/", capture_output=True, text=True)
    assert proc.returncode == 0 and "Could not find schema for sgn::" in proc.stdout, proc.stdout + proc.stderr[-2000:]
    monkeypatch.setitem(sys.modules, "sgn._C", None)  # the op library cannot be imported
    with pytest.raises(ExportError, match=r"calls sgn's C\+\+ ops, but the op library sgn._C did not load"):
        PackagedModel(path)
