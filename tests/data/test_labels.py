"""Learning map (SPEC §1.3), class tables, and the 1:2 downsampling rule (§12.1)."""

from __future__ import annotations

import numpy as np
import pytest

from sgn.data.classes import KITTI360, SEMANTIC_KITTI, class_weights_from_frequencies, get_class_table
from sgn.data.labels import downsample_labels, remap_labels


def test_learning_map_special_rule_and_invalid():
    raw = np.array([0, 1, 10, 252, 52, 99, 40, 60, 81, 259, 1234], dtype=np.uint16)
    out = remap_labels(raw, "semantickitti")
    assert out.tolist() == [0, 255, 1, 1, 255, 255, 9, 9, 19, 5, 255]
    invalid = np.zeros(raw.shape, bool)
    invalid[2] = True
    assert remap_labels(raw, "semantickitti", invalid)[2] == 255


def test_strict_remap_names_the_file_and_unknown_id():
    with pytest.raises(ValueError, match=r"seq/000000\.label: unknown raw label id\(s\) \[1234\]"):
        remap_labels(np.array([0, 1234]), "semantickitti", strict=True, source="seq/000000.label")


def test_class_tables_are_consistent():
    for table in (SEMANTIC_KITTI, KITTI360):
        assert len(table.weights) == len(table.names) == len(table.inverse) == table.num_classes
        np.testing.assert_array_equal(class_weights_from_frequencies(table.frequencies), table.weights)
        assert table.colors.shape == (table.num_classes, 3)
    assert SEMANTIC_KITTI.num_classes == 20 and KITTI360.num_classes == 19
    # the inverse map sends every training id back to a raw id that maps to it
    lut = SEMANTIC_KITTI.learning_lut()
    assert [int(lut[r]) for r in SEMANTIC_KITTI.inverse] == list(range(20))
    assert get_class_table("synthetic") is SEMANTIC_KITTI
    with pytest.raises(ValueError, match="unknown dataset"):
        get_class_table("nuscenes")


def _grid_with_block(values):
    g = np.zeros((2, 2, 2), dtype=np.uint8)
    g.reshape(-1)[:] = values
    return g


@pytest.mark.parametrize(
    "values, expected",
    [
        ([0] * 8, 0),  # all empty
        ([255] * 8, 255),  # all ignore
        ([0] * 4 + [255] * 4, 255),  # tie between empty and ignore -> 255
        ([0] * 5 + [255] * 3, 0),  # more empties
        ([0] * 3 + [255] * 5, 255),
        ([0] * 7 + [13], 13),  # one semantic voxel wins over empties
        ([255] * 7 + [4], 4),  # ... and over ignores
        ([3, 3, 5, 5, 0, 0, 0, 0], 3),  # tie between classes -> smallest id
        ([9, 9, 9, 1, 1, 255, 255, 0], 9),  # most frequent class
    ],
)
def test_downsample_block_rule(values, expected):
    assert downsample_labels(_grid_with_block(values))[0, 0, 0] == expected


def test_downsample_matches_loop_oracle():
    rng = np.random.default_rng(0)
    y = rng.choice([0, 0, 0, 255, 1, 9, 13, 19], size=(8, 6, 4)).astype(np.uint8)
    fast = downsample_labels(y)
    for i in range(4):
        for j in range(3):
            for k in range(2):
                b = y[2 * i:2 * i + 2, 2 * j:2 * j + 2, 2 * k:2 * k + 2].reshape(-1)
                n0, n255 = (b == 0).sum(), (b == 255).sum()
                if n0 + n255 > 0.95 * 8:
                    exp = 0 if n0 > n255 else 255
                else:
                    sem = b[(b > 0) & (b < 255)]
                    vals, counts = np.unique(sem, return_counts=True)
                    exp = vals[counts == counts.max()].min()
                assert fast[i, j, k] == exp
