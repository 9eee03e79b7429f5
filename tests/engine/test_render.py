"""Renders: bird's-eye view, 3D view, PNG files and the `sgn render` command."""

import numpy as np
import pytest

from sgn.cli import main
from sgn.data import io
from sgn.data.classes import SEMANTIC_KITTI
from sgn.engine.render import render_3d, render_bev, render_volumes

COLORS = SEMANTIC_KITTI.colors


def _scene(shape=(32, 32, 8)):
    lab = np.zeros(shape, dtype=np.uint8)
    lab[:, :, 0] = 9             # road everywhere
    lab[10:14, 20:24, 1:4] = 1   # a car on it, left of the centre
    lab[0:2, 0:2, :] = 255       # ignored corner
    return lab


def test_bev_shows_the_top_voxel_of_each_column_forward_up_left_left():
    lab = _scene()
    img = render_bev(lab, COLORS, scale=1)
    assert img.shape == (32, 32, 3) and img.dtype == np.uint8
    # image row = X-1-x, column = Y-1-y; the car roof is the highest voxel -> full brightness
    np.testing.assert_array_equal(img[31 - 12, 31 - 21], COLORS[1])
    road = img[31 - 25, 31 - 5].astype(int)
    assert np.argmax(road) in (0, 2) and road[1] == 0  # magenta road, shaded
    np.testing.assert_array_equal(img[31, 31], [255, 255, 255])  # ignored column: background


def test_3d_view_draws_only_labelled_voxels_in_class_colours():
    lab = _scene()
    img = render_3d(lab, COLORS)
    px = img.reshape(-1, 3)
    drawn = px[(px != 255).any(1)]
    assert len(drawn) > 500
    # every drawn pixel is a shade of road or car
    hue = drawn.astype(float) / np.maximum(drawn.max(1, keepdims=True), 1)
    ref = np.stack([COLORS[c] / COLORS[c].max() for c in (1, 9)])
    dist = np.abs(hue[:, None] - ref[None]).max(-1).min(1)
    assert (dist < 0.05).mean() > 0.99
    empty = render_3d(np.zeros((8, 8, 4), dtype=np.uint8), COLORS)
    assert (empty == 255).all()


def test_render_volumes_writes_a_png(tmp_path):
    import matplotlib.image as mpimg

    out = render_volumes([("pred", _scene()), ("gt", _scene())], COLORS, SEMANTIC_KITTI.names, tmp_path / "a.png")
    img = mpimg.imread(out)
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100


def test_sgn_render_command_reads_label_and_npy(tmp_path, capsys):
    lab = _scene((256, 256, 32))
    raw = SEMANTIC_KITTI.inverse_lut()[lab]
    io.write_voxel_label(tmp_path / "000000.label", raw)
    np.save(tmp_path / "000000_1_1.npy", lab.astype(np.float32))
    out = tmp_path / "r.png"
    rc = main(["render", str(tmp_path / "000000.label"), str(tmp_path / "000000_1_1.npy"), "--out", str(out)])
    assert rc == 0 and out.stat().st_size > 1000
    assert str(out) in capsys.readouterr().out


@pytest.mark.parametrize("name,content", [("x.label", b"\x00" * 10), ("x.txt", b"hi")])
def test_sgn_render_bad_input_is_one_line_error(tmp_path, capsys, name, content):
    (tmp_path / name).write_bytes(content)
    rc = main(["render", str(tmp_path / name), "--out", str(tmp_path / "r.png")])
    err = capsys.readouterr().err
    assert rc == 1 and err.startswith("sgn render: error:") and err.count("\n") == 1
