"""The plots: a run's learning curves from its log (every loss term, the learning rate, the
validations), refreshed while it trains, and an evaluation's per-class IoU and confusion matrix."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sgn.engine.plots import plot_confusion, plot_learning_curves, plot_per_class_iou, read_log, smoothed
from sgn.metrics import SSCMetric


def _log(path, iters=40, val_at=(20, 40)):
    with open(path, "w") as f:
        for i in range(1, iters + 1):
            f.write(json.dumps({"type": "train", "global_iter": i, "lr": 1e-3 * i / iters, "loss": 10.0 / i,
                                "loss_ssc": 5.0 / i, "loss_geo_scal": 3.0 / i, "loss_pts": 2.0 / i}) + "\n")
            if i in val_at:
                f.write(json.dumps({"type": "val", "global_iter": i, "iou": 0.5, "miou": 0.1 * i / iters}) + "\n")
        f.write('{"type": "train", "global_it')  # a record being written: skipped


def test_learning_curves_read_every_record_and_draw_one_png(tmp_path):
    import cv2

    _log(tmp_path / "log.jsonl")
    train, val = read_log(tmp_path / "log.jsonl")
    assert len(train) == 40 and [r["global_iter"] for r in val] == [20, 40]
    out = plot_learning_curves(tmp_path / "log.jsonl", tmp_path / "curves.png", "run")
    img = cv2.imread(str(out))
    assert img.shape == (750, 1100, 3) and img.std() > 10
    assert not list(tmp_path.glob(".curves.png.*"))  # written whole: no temporary left
    # an empty log (the first refresh of a run) still draws
    (tmp_path / "empty.jsonl").write_text("")
    assert cv2.imread(str(plot_learning_curves(tmp_path / "empty.jsonl", tmp_path / "e.png"))).shape == (750, 1100, 3)


def test_smoothing_is_the_running_mean_of_the_window():
    np.testing.assert_allclose(smoothed([1, 2, 3, 4, 5], 2), [1, 1.5, 2.5, 3.5, 4.5])
    np.testing.assert_allclose(smoothed([1, 2, 3], 1), [1, 2, 3])


@pytest.fixture()
def metrics():
    names = ["empty", "car", "road", "building"]
    metric = SSCMetric(4, names, grid_size=(8, 8, 2), voxel_size=1.0, ranges=(4.0, 8.0))
    gt = np.zeros((8, 8, 2), np.int64)
    gt[:, :, 0] = 2
    gt[6:, :, 1] = 3
    gt[2, 3, 1] = 1
    pred = gt.copy()
    pred[7, :, 1] = 0
    pred[0, 0, 0] = 3
    import torch

    metric.update(torch.from_numpy(pred[None]), torch.from_numpy(gt[None]))
    return metric.compute(), gt, pred


def test_the_metrics_hold_the_confusion_matrix_they_were_computed_from(metrics):
    m, gt, pred = metrics
    cm = np.zeros((4, 4), np.int64)
    np.add.at(cm, (gt.reshape(-1), pred.reshape(-1)), 1)
    assert m["confusion"] == cm.tolist()  # the 8 m window is the whole grid
    assert np.asarray(m["ranges"]["4.0"]["confusion"]).sum() == 4 * 4 * 2  # x < 4, |y - 4| < 2


def test_evaluation_plots_draw_the_classes_asked_for(metrics, tmp_path):
    import cv2

    m, _, _ = metrics
    bars = cv2.imread(str(plot_per_class_iou(m, tmp_path / "iou.png", classes=["road", "building"])))
    assert bars is not None and bars.shape[1] == 700
    cm = cv2.imread(str(plot_confusion(m, tmp_path / "cm.png")))
    assert cm is not None and cm.shape[0] > 200
