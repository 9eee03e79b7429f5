"""`sgn export` -> a .pt2 package -> `sgn predict --model` / `sgn eval --model` on the tiny
synthetic data: the package's .label files agree with the eager model's (>= 99.99 % of voxels),
eval reads them as it reads the eager ones, `predict --compile` too (one compile for samples of
other point counts); bad input gets one line. The package is the session's (tests/conftest.py)."""

from __future__ import annotations

import copy

import numpy as np
import torch
from torch._dynamo.utils import counters

from sgn.cli import main
from sgn.engine.common import prepare_config
from sgn.engine.train import train
from tests.helpers import tiny_config, write_config


def labels_of(folder):
    files = sorted(folder.rglob("*.label"))
    assert files
    return [np.fromfile(f, dtype=np.uint16) for f in files]


def test_export_prints_a_line_per_phase_and_checks_the_package(exported):
    text, out = exported["report"], exported["pt2"]
    for phase in ("[1/5 model]", "[2/5 example batch] done", "val sample 0 of", "[3/5 torch.export] done",
                  "[4/5 AOTInductor] done", "[5/5 check] done", "voxel agreement 100.0000 %", f"wrote {out}"):
        assert phase in text, (phase, text)
    assert out.stat().st_size > 0 and not list(out.parent.glob(".m.pt2.*"))  # no temporary left
    assert not [w for w in exported["warnings"] if "LeafSpec" in w], exported["warnings"]  # torch's, not the user's


def test_without_data_the_example_batch_is_synthetic_of_the_configs_geometry(exported, tmp_path):
    from sgn.engine.export import example_batch
    from sgn.models.export import INPUT_KEYS

    cfg = copy.deepcopy(exported["cfg"])
    cfg["data"]["root"] = str(tmp_path / "no-data-here")
    batch, source = example_batch(cfg, "val", torch.device("cpu"))
    assert source.startswith("synthetic") and "not found" in source
    real, _ = example_batch(exported["cfg"], "val", torch.device("cpu"))
    for key in INPUT_KEYS:  # the same geometry: the same exported graph
        assert batch[key].dtype == real[key].dtype and (key.startswith("points") or batch[key].shape == real[key].shape)


def test_predict_with_the_package_writes_the_eager_models_labels(exported, tmp_path, capsys):
    args = ["predict", "--config", str(exported["config"]), "--split", "val", "--no-progress"]
    assert main(args + ["--checkpoint", str(exported["ckpt"]), "--out", str(tmp_path / "eager")]) == 0
    assert main(args + ["--model", str(exported["pt2"]), "--out", str(tmp_path / "pkg")]) == 0
    torch._dynamo.reset()
    counters.clear()
    assert main(args + ["--checkpoint", str(exported["ckpt"]), "--compile", "--out", str(tmp_path / "comp")]) == 0
    # one compile for both val samples, whose point clouds differ in size (dynamic sizes)
    assert counters["stats"]["unique_graphs"] > 0 and not counters["recompiles"], dict(counters)
    eager, pkg, comp = (labels_of(tmp_path / n) for n in ("eager", "pkg", "comp"))
    total = sum(a.size for a in eager)
    for other in (pkg, comp):
        same = sum(int((a == b).sum()) for a, b in zip(eager, other))
        assert same / total >= 0.9999, same / total
    capsys.readouterr()
    ev = ["eval", "--config", str(exported["config"]), "--split", "val", "--no-progress"]
    assert main(ev + ["--model", str(exported["pt2"])]) == 0
    from_model = capsys.readouterr().out
    assert main(ev + ["--predictions", str(tmp_path / "pkg")]) == 0
    from_labels = capsys.readouterr().out
    assert "IoU" in from_model and "IoU" in from_labels


def test_bad_deploy_input_is_a_one_line_error(exported, tmp_path, capsys):
    def err(args):
        assert main(args) != 0
        return capsys.readouterr().err.strip().splitlines()[-1]

    base = ["predict", "--config", str(exported["config"]), "--split", "val", "--out", str(tmp_path / "o")]
    assert "--model takes a package from `sgn export` (.pt2)" in err(base + ["--model", str(exported["ckpt"])])
    assert "is a model package: give it with --model" in err(base + ["--checkpoint", str(exported["pt2"])])
    assert "compiled already: --compile is for checkpoints" in err(base + ["--model", str(exported["pt2"]),
                                                                            "--compile"])
    assert "model package not found" in err(base + ["--model", str(tmp_path / "none.pt2")])
    other = copy.deepcopy(exported["cfg"])
    other["data"]["grid_size"] = [32, 32, 8]
    other_cfg = write_config(other, tmp_path / "other.yaml")
    msg = err(["predict", "--config", str(other_cfg), "--split", "val", "--out", str(tmp_path / "o2"), "--model",
               str(exported["pt2"])])
    assert "was made for another geometry than the config: grid_size: package [64, 64, 8], config [32, 32, 8]" in msg
    exp = ["export", "--config", str(exported["config"]), "--checkpoint", str(exported["ckpt"])]
    assert "--out must name a .pt2 package" in err(exp + ["--out", str(tmp_path / "m.pth")])
    assert "already exists (pass --force to replace it)" in err(exp + ["--out", str(exported["pt2"])])


def test_train_compile_steps_like_the_eager_model(synthetic_root, tmp_path):
    """train.compile: true runs the training forward compiled: its first step compiles, the next
    steps (other point, voxel and seed counts) reuse the graphs, and its losses are the eager
    run's to float noise."""
    import torch._dynamo
    from torch._dynamo.utils import counters

    losses = {}
    for compile_ in (False, True):
        torch._dynamo.reset()
        counters.clear()
        cfg = prepare_config(tiny_config(synthetic_root, epochs=2, lr=5e-3, compile=compile_, log_every=1))
        seen = []
        train(cfg, tmp_path / f"run{compile_}", max_iters=3, progress=False,
              on_iteration=lambda it, values: seen.append((values["loss"], counters["stats"]["unique_graphs"])))
        losses[compile_] = seen
    graphs = [g for _, g in losses[True]]
    assert len(graphs) == 3 and graphs[0] > 0 and graphs[1] == graphs[0] and graphs[2] == graphs[0], graphs
    assert not counters["recompiles"]
    np.testing.assert_allclose([v for v, _ in losses[True]], [v for v, _ in losses[False]], rtol=1e-3)


def test_export_prints_and_records_the_packages_sha256_and_writes_it_0644(exported):
    """A package is native code: `sgn export` says so, prints its SHA-256 and writes it beside the
    package in sha256sum's format; the package gets a checkpoint's mode (mkstemp's 0600 before)."""
    from sgn.data.io import file_mode
    from sgn.engine.packages import sha256_file

    pt2 = exported["pt2"]
    digest = sha256_file(pt2)
    assert f"SHA-256 {digest}" in exported["report"] and "native code" in exported["report"]
    assert (pt2.parent / "m.pt2.sha256").read_text() == f"{digest}  m.pt2\n"
    assert pt2.stat().st_mode & 0o777 == file_mode()


def test_a_pinned_package_loads_and_any_other_file_is_refused(exported, tmp_path, capsys, caplog):
    from sgn.engine.packages import sha256_file

    digest = sha256_file(exported["pt2"])
    base = ["eval", "--config", str(exported["config"]), "--split", "val", "--no-progress", "--model",
            str(exported["pt2"])]
    caplog.clear()
    assert main(base) == 0
    assert "native code that runs in this process" in caplog.text  # unpinned: said where it loads
    caplog.clear()
    assert main(base + ["--model-sha256", digest]) == 0
    assert "native code" not in caplog.text
    assert main(base + ["--model-sha256", str(exported["pt2"]) + ".sha256"]) == 0  # the recorded file
    capsys.readouterr()
    assert main(base + ["--model-sha256", "0" * 64]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"its SHA-256 is {digest}, not the pinned {'0' * 64}" in err, err
    assert main(base + ["--model-sha256", "abc"]) == 1
    assert "--model-sha256 takes the 64 hex digits" in capsys.readouterr().err
    ckpt = ["eval", "--config", str(exported["config"]), "--split", "val", "--checkpoint", str(exported["ckpt"])]
    assert main(ckpt + ["--model-sha256", digest]) == 1
    assert "pins a model package: give the package with --model" in capsys.readouterr().err


def test_a_truncated_package_or_one_given_as_a_checkpoint_is_one_clear_line(exported, tmp_path, capsys, caplog):
    """Not torch's "Loading outdated pt2 file" and "not a package of this torch" (a truncated copy
    is no version mismatch); a package where a checkpoint goes is named as one by every command."""
    def err(args):
        assert main(args) != 0
        text = capsys.readouterr().err.strip()
        assert text.count("\n") == 0, text
        return text

    data = exported["pt2"].read_bytes()
    cut = tmp_path / "cut.pt2"
    cut.write_bytes(data[: len(data) // 2])
    caplog.clear()
    msg = err(["predict", "--config", str(exported["config"]), "--split", "val", "--out", str(tmp_path / "p"),
               "--model", str(cut)])
    assert f"{cut} is not a whole model package (truncated or damaged" in msg and "this torch" not in msg, msg
    assert "outdated" not in caplog.text and "native code" not in caplog.text  # the one line, no warning first
    ev = ["eval", "--config", str(exported["config"]), "--split", "val", "--no-progress"]
    assert "is a model package: give it with --model" in err(ev + ["--checkpoint", str(exported["pt2"])])
    assert "--model takes a package from `sgn export` (.pt2)" in err(ev + ["--model", str(exported["ckpt"])])
    renamed = tmp_path / "renamed.pth"
    renamed.write_bytes(data)
    assert "is a model package from `sgn export`, not a checkpoint: give it with --model" in err(
        ev + ["--checkpoint", str(renamed)])
    exp = ["export", "--config", str(exported["config"]), "--out", str(tmp_path / "again.pt2")]
    assert "is a model package already (from `sgn export`): export the checkpoint (.pth)" in err(
        exp + ["--checkpoint", str(exported["pt2"])])
    pth_as_pt2 = tmp_path / "ckpt.pt2"
    pth_as_pt2.write_bytes(exported["ckpt"].read_bytes())
    assert "is a zip archive but not a model package from `sgn export` (a checkpoint? give it with --checkpoint)" in \
        err(ev + ["--model", str(pth_as_pt2)])
