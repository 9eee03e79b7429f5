"""SSC metrics against hand-computed confusion matrices (SPEC §11)."""

import numpy as np
import pytest
import torch

from sgn.metrics import SSCMetric, confusion_matrix, format_table, range_window, scores_from_confusion

# gt / pred pairs (255 ignored): (0,0) (0,1) (1,1) (1,2) (2,2) (2,0) [255,1 ignored] (1,1)
GT = np.array([0, 0, 1, 1, 2, 2, 255, 1])
PRED = np.array([0, 1, 1, 2, 2, 0, 1, 1])
CM = np.array([[1, 1, 0],
               [0, 2, 1],
               [1, 0, 1]])


def test_confusion_matrix_matches_hand_count_and_ignores_255():
    cm = confusion_matrix(PRED, GT, 3)
    assert cm.dtype == torch.int64
    np.testing.assert_array_equal(cm.numpy(), CM)


def test_scores_match_hand_computed_values():
    s = scores_from_confusion(CM, ["empty", "a", "b"])
    # completion: TP = 2+1+0+1 = 4, FP = cm[0,1:] = 1, FN = cm[1:,0] = 1
    assert s["precision"] == pytest.approx(4 / 5)
    assert s["recall"] == pytest.approx(4 / 5)
    assert s["iou"] == pytest.approx(4 / 6)
    # class a: TP 2, FP 1, FN 1; class b: TP 1, FP 1, FN 1 (1e-5 in the denominator)
    assert s["per_class_iou"]["a"] == pytest.approx(2 / (4 + 1e-5), abs=1e-12)
    assert s["per_class_iou"]["b"] == pytest.approx(1 / (3 + 1e-5), abs=1e-12)
    assert s["miou"] == pytest.approx((2 / (4 + 1e-5) + 1 / (3 + 1e-5)) / 2, abs=1e-12)
    assert "empty" not in s["per_class_iou"]
    assert s["counts"] == {"tp": 4, "fp": 1, "fn": 1, "valid_voxels": 7}


def test_all_ignored_gives_zero_scores_not_nan():
    s = scores_from_confusion(np.zeros((3, 3), dtype=np.int64))
    assert s["iou"] == 0.0 and s["precision"] == 0.0 and s["recall"] == 0.0 and s["miou"] == 0.0


def test_bad_labels_are_rejected():
    with pytest.raises(ValueError):
        confusion_matrix(np.array([0, 3]), np.array([0, 1]), 3)
    with pytest.raises(ValueError):
        confusion_matrix(np.array([0, 1]), np.array([0, 7]), 3)


def test_semantickitti_range_windows_follow_spec():
    grid = (256, 256, 32)
    assert range_window(grid, 0.2, 51.2) == (256, 0, 256)
    assert range_window(grid, 0.2, 25.6) == (128, 64, 192)
    assert range_window(grid, 0.2, 12.8) == (64, 96, 160)


def _random_volume(rng, shape, k):
    gt = rng.integers(0, k, size=shape)
    gt[rng.random(shape) < 0.1] = 255
    pred = rng.integers(0, k, size=shape)
    return pred, gt


def test_ranges_equal_metric_with_gt_ignored_outside_window():
    rng = np.random.default_rng(0)
    shape = (2, 8, 8, 2)
    pred, gt = _random_volume(rng, shape, 4)
    m = SSCMetric(4, grid_size=shape[1:], voxel_size=0.2, ranges=(0.8, 1.6))
    m.update(torch.from_numpy(pred), torch.from_numpy(gt))
    res = m.compute()
    # 0.8 m: x < 4 and 2 <= y < 6
    gt_masked = gt.copy()
    keep = np.zeros(shape[1:], dtype=bool)
    keep[:4, 2:6] = True
    gt_masked[:, ~keep] = 255
    np.testing.assert_array_equal(m.confusion["0.8"].numpy(), confusion_matrix(pred, gt_masked, 4).numpy())
    np.testing.assert_array_equal(m.confusion["1.6"].numpy(), confusion_matrix(pred, gt, 4).numpy())
    # the largest range is the top level
    assert res["range"] == "1.6"
    assert res["iou"] == res["ranges"]["1.6"]["iou"]
    assert res["num_samples"] == 2


def test_merging_two_halves_equals_the_whole():
    rng = np.random.default_rng(1)
    pred, gt = _random_volume(rng, (6, 16, 16, 4), 5)
    whole = SSCMetric(5, grid_size=(16, 16, 4), voxel_size=0.2, ranges=(1.6, 3.2))
    whole.update(pred, gt)
    a = SSCMetric(5, grid_size=(16, 16, 4), voxel_size=0.2, ranges=(1.6, 3.2))
    b = SSCMetric(5, grid_size=(16, 16, 4), voxel_size=0.2, ranges=(1.6, 3.2))
    for i in range(3):
        a.update(pred[i], gt[i])
    b.update(pred[3:], gt[3:])
    a.merge(b)
    for key in whole.confusion:
        assert torch.equal(a.confusion[key], whole.confusion[key])
    assert a.compute() == whole.compute()
    # the flat state (what all-reduce sums) round-trips
    c = SSCMetric(5, grid_size=(16, 16, 4), voxel_size=0.2, ranges=(1.6, 3.2))
    c.load_state_tensor(a.state_tensor())
    assert c.compute() == whole.compute()


def test_perfect_prediction_scores_one_and_table_prints():
    rng = np.random.default_rng(2)
    gt = rng.integers(0, 3, size=(8, 8, 2))
    m = SSCMetric(3, ["empty", "a", "b"], grid_size=(8, 8, 2), voxel_size=0.2, ranges=(0.8, 1.6))
    m.update(gt, gt)
    res = m.compute()
    assert res["iou"] == 1.0 and res["precision"] == 1.0 and res["recall"] == 1.0
    assert res["miou"] == pytest.approx(1.0, abs=1e-5)
    table = format_table(res)
    assert "mIoU" in table and "0.8 m" in table and "1.6 m" in table and "100.00" in table


def test_shape_mismatch_is_an_error():
    m = SSCMetric(3, grid_size=(8, 8, 2))
    with pytest.raises(ValueError):
        m.update(np.zeros((4, 8, 2), dtype=np.int64), np.zeros((4, 8, 2), dtype=np.int64))
