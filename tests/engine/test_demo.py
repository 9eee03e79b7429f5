"""`sgn demo --quick`: the README's first command, end to end, at smoke-test size."""

from __future__ import annotations

import json
import shlex

import numpy as np

from sgn.cli import main
from sgn.data import io as data_io


def test_demo_quick_runs_end_to_end(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "mIoU" in printed and "51.2 m" in printed and "render" in printed
    metrics = json.loads((out / "metrics.json").read_text())
    assert 0.0 <= metrics["iou"] <= 1.0 and "car" in metrics["per_class_iou"]
    labels = sorted(out.glob("predictions/sequences/08/predictions/*.label"))
    assert labels
    raw = data_io.read_voxel_label(labels[0], (64, 64, 8))
    assert raw.dtype == np.uint16
    assert (out / "predictions" / "renders" / f"08_{labels[0].stem}.png").is_file()
    assert (out / "work_dir" / "last.pth").is_file() and (out / "sgn_tiny_demo.yaml").is_file()
    # the render command the demo prints runs as printed
    line = next(x.strip() for x in printed.splitlines() if x.strip().startswith("sgn render "))
    argv = shlex.split(line)[1:]
    argv[argv.index("--out") + 1] = str(tmp_path / "scene.png")
    assert main(argv) == 0, capsys.readouterr().err
    assert (tmp_path / "scene.png").stat().st_size > 1000
    # and the demo runs again into the same folder (it owns it: the old run is replaced)
    assert main(["demo", "--quick", "--out", str(out)]) == 0
