"""`sgn demo --quick`: the README's first command, end to end, at smoke-test size; its printed
commands run as printed, from another folder; a rerun replaces the old run quietly."""

from __future__ import annotations

import json
import shlex

import numpy as np
import yaml

from sgn.cli import main
from sgn.data import io as data_io


def _printed(printed: str, start: str) -> list[str]:
    return shlex.split(next(x.strip() for x in printed.splitlines() if x.strip().startswith(start)))[1:]


def test_demo_quick_runs_end_to_end(tmp_path, capsys, monkeypatch, caplog):
    import torch

    monkeypatch.chdir(tmp_path)
    out = tmp_path / "demo"
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        assert main(["demo", "--quick", "--out", "demo", "--no-progress"]) == 0  # a relative --out
        restored = torch.get_num_threads()
    finally:
        torch.set_num_threads(threads)
    printed = capsys.readouterr().out
    assert "1 thread)" in printed and restored == 2  # the demo's own count whatever the process's, then restored
    assert "mIoU" in printed and "51.2 m" in printed and "render" in printed
    metrics = json.loads((out / "metrics.json").read_text())
    assert 0.0 <= metrics["iou"] <= 1.0 and "car" in metrics["per_class_iou"]
    assert metrics["split"] == "val" and metrics["sequences"] == ["08"]
    summary = (out / "metrics.md").read_text()  # what the docs quote
    assert "| IoU" in summary and "| mIoU" in summary and "51.2 m" in summary and "iterations" in summary
    # the mIoU over the classes the scenes hold (the quick run's tiny preset: all 16 of the generator)
    from sgn.data.synthetic import scene_classes

    assert metrics["scene_classes"] == scene_classes("tiny") and len(metrics["scene_classes"]) == 16
    want = sum(metrics["per_class_iou"][c] for c in metrics["scene_classes"]) / 16
    assert abs(metrics["scene_miou"]["51.2"] - want) < 1e-12
    assert "mIoU over the 16 classes of the synthetic scenes (car, bicycle," in printed
    assert "| **mIoU, the 16 scene classes**" in summary and "| traffic-sign" in summary
    # what a person looks at: the learning curves drawn as it trained, the evaluation's plots
    for png in ("work_dir/curves.png", "plots/per_class_iou.png", "plots/confusion.png"):
        assert (out / png).stat().st_size > 10_000, png
    assert str(out / "work_dir" / "curves.png") in printed and "plots" in printed
    # and the training weighed the classes by the counts of its own labels (sgn class-weights' rule)
    cfg_written = yaml.safe_load((out / "sgn_tiny_demo.yaml").read_text())
    assert len(cfg_written["model"]["class_weights"]) == 20 and min(cfg_written["model"]["class_weights"]) > 0
    labels = sorted(out.glob("predictions/sequences/08/predictions/*.label"))
    assert labels
    raw = data_io.read_voxel_label(labels[0], (64, 64, 8))
    assert raw.dtype == np.uint16
    assert (out / "predictions" / "renders" / f"08_{labels[0].stem}.png").is_file()
    assert (out / "work_dir" / "last.pth").is_file() and (out / "sgn_tiny_demo.yaml").is_file()
    # the written config names its data by absolute path: its commands work from any folder
    assert yaml.safe_load((out / "sgn_tiny_demo.yaml").read_text())["data"]["root"] == str(out / "data")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    for start in ("sgn eval --config", "sgn eval --predictions", "sgn render "):
        argv = _printed(printed, start)
        if argv[0] == "render":
            argv[argv.index("--out") + 1] = str(tmp_path / "scene.png")
        assert main(argv + ["--no-progress"] * (argv[0] == "eval")) == 0, capsys.readouterr().err
    assert (tmp_path / "scene.png").stat().st_size > 1000
    # the own-camera command (the temporal sgn_tiny: with the poses)
    argv = _printed(printed, "sgn predict ")
    assert "--poses" in argv
    assert main(argv + ["--no-progress", "--num-workers", "0"]) == 0, capsys.readouterr().err
    # and the demo runs again into the same folder (it owns it: the old run is replaced, saying so
    # in its own words, not as if --force had been given)
    caplog.clear()
    assert main(["demo", "--quick", "--out", str(out), "--no-progress"]) == 0
    again = capsys.readouterr().out
    assert f"the previous demo run in {out / 'work_dir'} was replaced" in again
    assert "--force" not in again + caplog.text


def test_single_frame_demo_config_predicts_a_bare_image_folder_without_poses(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--config", "sgn_tiny_single", "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    argv = _printed(printed, "sgn predict ")
    assert "--poses" not in argv and "--images" in argv
    assert main(argv + ["--no-progress", "--num-workers", "0"]) == 0, capsys.readouterr().err
    assert len(list((out / "own_camera" / "predictions").glob("*.label"))) == 5
    assert json.loads((out / "own_camera" / "summary.json").read_text())["config"] == "sgn_tiny_single_demo"


def test_nyu_demo_metrics_say_the_split_the_console_says(tmp_path, capsys):
    out = tmp_path / "nyu"
    assert main(["demo", "--quick", "--dataset", "nyuv2", "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "NYUtest" in printed
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["split"] == "test" and metrics["sequences"] == ["NYUtest"]
    argv = _printed(printed, "sgn eval --config")
    assert argv[argv.index("--split") + 1] == "test"
