"""`sgn eval --predictions` scores against what the official evaluation reads."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from sgn.cli import main
from sgn.data import io as data_io

from tests.helpers import tiny_config, write_config

GRID = (64, 64, 8)


@pytest.fixture()
def data_and_predictions(synthetic_root, tmp_path):
    """A copy of the tiny data and, as predictions, the raw ground-truth labels of sequence 08."""
    root = tmp_path / "data"
    shutil.copytree(synthetic_root, root)
    vox = root / "dataset" / "sequences" / "08" / "voxels"
    pred = tmp_path / "pred" / "sequences" / "08" / "predictions"
    for label in sorted(vox.glob("*.label")):
        data_io.write_voxel_label(pred / label.name, data_io.read_voxel_label(label, GRID))
    return root, tmp_path / "pred"


def _eval(root, pred, out, capsys):
    config = write_config(tiny_config(root), out.parent / "cfg.yaml")
    rc = main(["eval", "--config", str(config), "--data-root", str(root), "--predictions", str(pred), "--out",
               str(out), "--no-progress"])
    err = capsys.readouterr().err
    return rc, err


def test_voxel_label_files_are_the_ground_truth_when_present(data_and_predictions, tmp_path, capsys):
    root, pred = data_and_predictions
    # prepared labels that disagree with the voxel files (stale, or made with other options)
    for p in (root / "dataset" / "labels" / "08").glob("*_1_1.npy"):
        y = np.load(p)
        y[y == 9] = 0  # "road" removed
        np.save(p, y)
    rc, err = _eval(root, pred, tmp_path / "m.json", capsys)
    assert rc == 0, err
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["iou"] == pytest.approx(1.0) and m["per_class_iou"]["road"] == pytest.approx(1.0)


def test_prepared_labels_are_the_ground_truth_only_without_voxel_files(data_and_predictions, tmp_path, capsys):
    root, pred = data_and_predictions
    for p in (root / "dataset" / "sequences" / "08" / "voxels").glob("*.label"):
        p.unlink()
    for p in (root / "dataset" / "labels" / "08").glob("*_1_1.npy"):
        y = np.load(p)
        y[y == 9] = 0
        np.save(p, y)
    rc, err = _eval(root, pred, tmp_path / "m.json", capsys)
    assert rc == 0, err
    assert json.loads((tmp_path / "m.json").read_text())["per_class_iou"]["road"] == 0.0


@pytest.mark.parametrize("what, expected", [("invalid", "expected 4096 bytes"), ("label", "expected 65536 bytes")])
def test_a_truncated_ground_truth_file_is_an_error_naming_it(data_and_predictions, tmp_path, capsys, what, expected):
    root, pred = data_and_predictions
    p = root / "dataset" / "sequences" / "08" / "voxels" / f"000005.{what}"
    p.write_bytes(p.read_bytes()[:100])
    rc, err = _eval(root, pred, tmp_path / "m.json", capsys)
    assert rc == 1 and err.count("\n") == 1 and str(p) in err and expected in err, err
    assert not (tmp_path / "m.json").exists()


def test_an_unknown_raw_id_in_the_ground_truth_is_an_error_naming_it(data_and_predictions, tmp_path, capsys):
    root, pred = data_and_predictions
    p = root / "dataset" / "sequences" / "08" / "voxels" / "000000.label"
    raw = data_io.read_voxel_label(p, GRID)
    raw[0, 0, 0] = 777
    data_io.write_voxel_label(p, raw)
    rc, err = _eval(root, pred, tmp_path / "m.json", capsys)
    assert rc == 1 and str(p) in err and "unknown raw label id(s) [777]" in err, err


def test_out_of_range_prepared_ground_truth_is_an_error_naming_it(data_and_predictions, tmp_path, capsys):
    root, pred = data_and_predictions
    for p in (root / "dataset" / "sequences" / "08" / "voxels").glob("*.label"):
        p.unlink()
    p = root / "dataset" / "labels" / "08" / "000000_1_1.npy"
    y = np.load(p)
    y[3, 3, 3] = 200
    np.save(p, y)
    rc, err = _eval(root, pred, tmp_path / "m.json", capsys)
    assert rc == 1 and str(p) in err and "label values [200]" in err, err
