"""What every test shares: one intra-op thread, the tiny synthetic dataset and one exported model
package of it (helpers that are not fixtures: tests.helpers)."""

from __future__ import annotations

import contextlib
import io
import os
import warnings
from pathlib import Path

import pytest
import torch

# The test tensors are small and the test machines small and shared: one thread is as fast,
# and on a runner with more busy threads than cores a 2-thread pool stalls at every barrier
# (20x slower measured). An explicit OMP_NUM_THREADS wins.
if "OMP_NUM_THREADS" not in os.environ:
    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def synthetic_root(tmp_path_factory) -> Path:
    """Synthetic SemanticKITTI layout, ``tiny`` preset (64x64x8 grid, 64x192 images):
    train sequence 00 and val sequence 08 with 2 keyframes each (frames 0 and 5)."""
    from sgn.data import make_synthetic_dataset

    root = tmp_path_factory.mktemp("synthetic")
    make_synthetic_dataset(root, sequences=("00", "08"), frames=10, seed=0, preset="tiny")
    return root


@pytest.fixture(scope="session")
def exported(synthetic_root, tmp_path_factory) -> dict:
    """A few iterations of sgn_tiny on the synthetic data and its checkpoint exported with
    `sgn export`, once per session (an AOTInductor compile is a minute on 2 cores): ``cfg``,
    ``config`` (its file), ``ckpt``, ``pt2`` (the package), ``model`` (the eager model of the
    checkpoint), ``report`` (what `sgn export` printed), ``warnings`` (the ones it raised)."""
    from sgn.cli import main
    from sgn.engine.checkpoint import load_trained_model
    from sgn.engine.common import prepare_config
    from sgn.engine.train import train
    from tests.helpers import tiny_config, write_config

    tmp = tmp_path_factory.mktemp("deploy")
    cfg = prepare_config(tiny_config(synthetic_root, epochs=1, lr=5e-3))
    train(cfg, tmp / "run", progress=False)
    config = write_config(cfg, tmp / "cfg.yaml")
    ckpt = tmp / "run" / "last.pth"
    report = io.StringIO()
    with contextlib.redirect_stdout(report), warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert main(["export", "--config", str(config), "--checkpoint", str(ckpt), "--out", str(tmp / "m.pt2")]) == 0
    model = load_trained_model(cfg, ckpt, torch.device("cpu"))
    return {"cfg": cfg, "config": config, "ckpt": ckpt, "pt2": tmp / "m.pt2", "model": model, "tmp": tmp,
            "report": report.getvalue(), "warnings": [str(w.message) for w in caught]}


@pytest.fixture(scope="session")
def sgn_run(tmp_path_factory) -> Path:
    """examples/cpp/sgn_run.cpp built against the CPU torch wheel's libtorch (once per session)."""
    import shutil
    import subprocess

    import torch.utils.cpp_extension

    from tests.helpers import REPO

    cxx = shutil.which("c++") or shutil.which("g++")
    assert cxx, "a C++ compiler is needed (the extension was built with one)"
    root = torch.utils.cpp_extension.include_paths()[0].rsplit("/include", 1)[0]
    exe = tmp_path_factory.mktemp("sgn_run") / "sgn_run"
    build = [cxx, "-std=c++20", "-O1", str(REPO / "examples" / "cpp" / "sgn_run.cpp"), "-o", str(exe),
             f"-I{root}/include", f"-I{root}/include/torch/csrc/api/include", f"-L{root}/lib",
             f"-Wl,-rpath,{root}/lib", "-ltorch", "-ltorch_cpu", "-lc10", "-ldl",
             f"-D_GLIBCXX_USE_CXX11_ABI={int(torch._C._GLIBCXX_USE_CXX11_ABI)}"]
    proc = subprocess.run(build, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return exe
