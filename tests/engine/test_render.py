"""Renders: bird's-eye view, 3D view, PNG files and the `sgn render` command."""

import numpy as np
import pytest

from sgn.cli import main
from sgn.data import io
from sgn.data.classes import SEMANTIC_KITTI
from sgn.engine.render.image import render_3d, render_bev, render_volumes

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


def _frames(video):
    import cv2

    cap = cv2.VideoCapture(str(video))
    n = 0
    while cap.read()[0]:
        n += 1
    return n


def test_video_of_a_predict_images_folder_has_one_frame_per_volume(tmp_path, capsys):
    """`predict --images` writes each prediction twice (.npy training ids, .label raw ids)."""
    pred = tmp_path / "predictions"
    for i in range(3):
        lab = _scene((32, 32, 8))
        lab[10 + 3 * i:14 + 3 * i, 20:24, 1:4] = 1
        io.write_voxel_label(pred / f"img_{i}.label", SEMANTIC_KITTI.inverse_lut()[lab])
        io.save_npy(pred / f"img_{i}.npy", lab)
    video = tmp_path / "v.mp4"
    assert main(["render", str(pred), "--grid-size", "32", "32", "8", "--video", str(video), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert f"3 .label files from {pred} (3 .npy of the same names skipped" in out
    assert "(3 frames, " in out and _frames(video) == 3


def test_video_says_which_codec_it_used(tmp_path, capsys):
    import cv2

    io.write_voxel_label(tmp_path / "seq" / "000000.label", SEMANTIC_KITTI.inverse_lut()[_scene((32, 32, 8))])
    argv = ["render", str(tmp_path / "seq"), "--grid-size", "32", "32", "8", "--no-progress", "--video"]
    assert main(argv + [str(tmp_path / "v.mp4")]) == 0
    out = capsys.readouterr().out
    h264 = cv2.VideoWriter(str(tmp_path / "probe.mp4"), cv2.VideoWriter_fourcc(*"avc1"), 10.0, (32, 32)).isOpened()
    if h264:
        assert "(1 frames, H.264)" in out and "note" not in out
    else:  # this OpenCV has no H.264: say so, and what plays in a browser
        assert "MPEG-4 Part 2 (mp4v)" in out and "browsers do not play mp4v" in out and ".webm" in out
    assert main(argv + [str(tmp_path / "v.webm")]) == 0
    assert "(1 frames, VP8)" in capsys.readouterr().out and _frames(tmp_path / "v.webm") == 1


def _nyu_room():
    from sgn.data.classes import NYUV2

    lab = np.zeros((60, 60, 36), np.uint8)
    lab[:, :, 0] = NYUV2.names.index("floor")
    lab[:, :, 30] = NYUV2.names.index("ceiling")
    lab[20:30, 20:30, 1:8] = NYUV2.names.index("bed")
    return lab


def test_an_nyu_label_rendered_with_the_kitti_table_is_refused_naming_the_dataset(tmp_path, capsys):
    from sgn.data.classes import NYUV2

    path = tmp_path / "room.label"
    io.write_voxel_label(path, NYUV2.inverse_lut()[_nyu_room()])
    assert main(["render", str(path), "--grid-size", "60", "60", "36", "--out", str(tmp_path / "a.png")]) == 1
    err = capsys.readouterr().err
    assert "are not semantickitti ids" in err and "they fit nyuv2 (also kitti360): pass --dataset nyuv2" in err
    assert not (tmp_path / "a.png").exists()
    # the config says the dataset and the grid
    assert main(["render", str(path), "--config", "sgn_tiny_nyuv2", "--out", str(tmp_path / "a.png")]) == 0


def test_an_nyu_npy_without_dataset_warns_that_its_grid_is_nyus(tmp_path, capsys, caplog):
    io.save_npy(tmp_path / "room.npy", _nyu_room())  # training ids 0..11 fit the KITTI table too
    assert main(["render", str(tmp_path / "room.npy"), "--out", str(tmp_path / "a.png")]) == 0
    assert "the volumes' grid 60x60x36 is nyuv2's, but the colours and names are semantickitti's" in caplog.text
    caplog.clear()
    assert main(["render", str(tmp_path / "room.npy"), "--dataset", "nyuv2", "--out", str(tmp_path / "a.png")]) == 0
    assert "grid" not in caplog.text


def test_nyu_views_leave_the_ceiling_out_by_default(tmp_path, capsys):
    import matplotlib.image as mpimg

    from sgn.data.classes import NYUV2

    path = tmp_path / "room.npy"
    io.save_npy(path, _nyu_room())
    ceiling, floor = NYUV2.colors[1].astype(int), NYUV2.colors[2].astype(int)

    def share(png, color):
        img = (mpimg.imread(png)[..., :3] * 255).round().astype(int)
        return (np.abs(img - color).max(-1) <= 2).mean()

    assert main(["render", str(path), "--dataset", "nyuv2", "--out", str(tmp_path / "a.png")]) == 0
    assert share(tmp_path / "a.png", ceiling) == 0 and share(tmp_path / "a.png", floor) > 0.01
    # --hide alone hides nothing: the ceiling covers the room from above
    assert main(["render", str(path), "--dataset", "nyuv2", "--hide", "--out", str(tmp_path / "b.png")]) == 0
    assert share(tmp_path / "b.png", ceiling) > 0.01
    assert main(["render", str(path), "--dataset", "nyuv2", "--html", str(tmp_path / "v.html")]) == 0
    assert '"hidden":[1]' in (tmp_path / "v.html").read_text()
    assert main(["render", str(path), "--dataset", "nyuv2", "--hide", "roof", "--out", str(tmp_path / "c.png")]) == 1
    assert "--hide roof: not a nyuv2 class; choose from ceiling, floor" in capsys.readouterr().err


def test_a_label_of_another_grid_names_the_grids_it_fits(tmp_path, capsys, synthetic_root):
    path = tmp_path / "000000.label"
    io.write_voxel_label(path, np.zeros((64, 64, 8), np.uint16))
    assert main(["render", str(path), "--out", str(tmp_path / "a.png")]) == 1
    err = capsys.readouterr().err
    assert "65536 bytes, not the 4194304 of a uint16 .label on the grid 256x256x32" in err
    assert "it fits 64x64x8 (make-synthetic --preset tiny or demo): pass --grid-size X Y Z, or --config C" in err
    # eval --predictions of such files against the default grid
    pred = tmp_path / "pred" / "sequences" / "08" / "predictions"
    pred.mkdir(parents=True)
    for f in ("000000", "000005"):
        io.write_voxel_label(pred / f"{f}.label", np.zeros((64, 64, 8), np.uint16))
    assert main(["eval", "--predictions", str(tmp_path / "pred"), "--data-root", str(synthetic_root),
                 "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "it fits 64x64x8" in err and "pass --config C whose data.grid_size the predictions were made on" in err


def test_ply_message_counts_faces_triangles_and_vertices(tmp_path, capsys):
    io.save_npy(tmp_path / "a.npy", _scene((16, 16, 4)))
    assert main(["render", str(tmp_path / "a.npy"), "--ply", str(tmp_path / "m.ply")]) == 0
    out = capsys.readouterr().out
    header = (tmp_path / "m.ply").read_bytes().split(b"end_header")[0].decode()
    tris = int(header.split("element face ")[1].split()[0])
    verts = int(header.split("element vertex ")[1].split()[0])
    assert f"({tris // 2} voxel faces: {tris} triangles, {verts} vertices)" in out


def test_an_empty_volume_is_said_not_drawn_silently(tmp_path, capsys, caplog):
    io.save_npy(tmp_path / "a.npy", np.zeros((16, 16, 4), np.uint8))
    assert main(["render", str(tmp_path / "a.npy"), "--out", str(tmp_path / "a.png")]) == 0
    assert "holds no labelled voxel" in caplog.text
