"""NYUv2Dataset on synthetic rooms written in the real format: keys and shapes, geometry
(labels, depth and projection agree), the label cache, user depth maps and prepared points."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sgn.cli import main
from sgn.data import build_dataset, collate
from sgn.data.nyu_io import nyu_targets, read_nyu_depth, read_sscnet_bin
from sgn.data.synthetic_nyu import nyu_data_config


@pytest.fixture(scope="module")
def rooms(tmp_path_factory):
    """Two training rooms and one test room, written by `sgn make-synthetic --dataset nyuv2`."""
    root = tmp_path_factory.mktemp("nyu")
    assert main(["make-synthetic", "--dataset", "nyuv2", "--out", str(root), "--frames", "2", "--test-frames", "1",
                 "--seed", "5", "--preset", "tiny"]) == 0
    return root


def _data(root, **kw):
    cfg = nyu_data_config(root)
    cfg.update(image_size=[120, 160], **kw)
    return cfg


def test_make_synthetic_writes_the_nyu_layout(rooms):
    names = sorted(p.name for p in (rooms / "NYUtrain").iterdir())
    assert names == ["NYU0001_0000.bin", "NYU0001_0000.png", "NYU0001_0000_color.jpg",
                     "NYU0002_0000.bin", "NYU0002_0000.png", "NYU0002_0000_color.jpg"]
    assert sorted(p.name for p in (rooms / "NYUtest").iterdir())[0] == "NYU5001_0000.bin"
    assert read_nyu_depth(rooms / "NYUtrain" / "NYU0001_0000.png").shape == (480, 640)


def test_sample_keys_shapes_and_collate(rooms):
    ds = build_dataset(_data(rooms), "train")
    assert len(ds) == 2 and ds.samples[0] == ("NYUtrain", "NYU0001_0000")
    s = ds[0]
    assert s["img"].shape == (1, 3, 120, 160) and s["img"].dtype == torch.float32
    assert s["proj_uv"].shape == (1, 30 * 30 * 18, 2) and s["proj_uv"].dtype == torch.int64
    assert s["fov_mask"].shape == (1, 30 * 30 * 18) and s["fov_mask"].dtype == torch.bool
    assert s["target_1_1"].shape == (60, 60, 36) and s["target_1_2"].shape == (30, 30, 18)
    pts = s["points"]
    assert pts.ndim == 2 and pts.shape[1] == 3 and len(pts) > 1000
    assert (pts >= 0).all() and (pts <= torch.tensor([4.8, 4.8, 2.88])).all()  # cropped to the volume
    assert s["meta"] == {"sequence": "NYUtrain", "frame_id": "NYU0001_0000", "dataset": "nyuv2",
                         "frames": ["NYU0001_0000"], "flipped": False}
    uv = s["proj_uv"][0][s["fov_mask"][0]]
    assert (uv[:, 0] >= 0).all() and (uv[:, 0] < 160).all() and (uv[:, 1] >= 0).all() and (uv[:, 1] < 120).all()
    b = collate([ds[0], ds[1]])
    assert b["img"].shape == (2, 1, 3, 120, 160) and b["points_batch"].max() == 1
    assert build_dataset(_data(rooms), "test").samples == [("NYUtest", "NYU5001_0000")]


def test_labels_depth_and_projection_agree(rooms):
    """The pose, the voxel origin, the intrinsics and the axis order are read consistently: the
    Kinect points fall in occupied voxels, and the voxels they hit project into the image."""
    ds = build_dataset(_data(rooms), "train")
    s = ds[1]
    y = s["target_1_1"].numpy()
    idx = np.minimum((s["points"].numpy() / 0.08).astype(int), [59, 59, 35])
    hit = y[idx[:, 0], idx[:, 1], idx[:, 2]]
    assert (hit > 0).mean() > 0.8 and (hit == 255).mean() < 0.01
    # feature voxels (0.16 m) holding points are in the camera's view
    fidx = np.unique(idx // 2, axis=0)
    flat = (fidx[:, 0] * 30 + fidx[:, 1]) * 18 + fidx[:, 2]
    assert s["fov_mask"][0].numpy()[flat].mean() > 0.95


def test_prepared_labels_equal_the_bin_and_are_used(rooms, tmp_path):
    assert main(["prepare-labels", "--dataset", "nyuv2", "--data-root", str(rooms)]) == 0
    out = rooms / "preprocess" / "labels" / "NYUtrain"
    y1 = np.load(out / "NYU0002_0000_1_1.npy")
    want1, want2 = nyu_targets(read_sscnet_bin(rooms / "NYUtrain" / "NYU0002_0000.bin")[2])
    np.testing.assert_array_equal(y1, want1)
    np.testing.assert_array_equal(np.load(out / "NYU0002_0000_1_2.npy"), want2)
    ds = build_dataset(_data(rooms), "train")
    np.save(out / "NYU0002_0000_1_1.npy", np.full((60, 60, 36), 12, np.uint8))  # the cache is what is read
    with pytest.raises(ValueError, match=r"NYU0002_0000_1_1\.npy: label values \[12\] are neither classes 0..11"):
        ds.load_targets("NYUtrain", "NYU0002_0000")
    np.save(out / "NYU0002_0000_1_1.npy", want1)


def test_user_depth_maps_and_prepared_points(rooms):
    """data.depth_dir: the user's maps (.npy metres, any size) replace the Kinect depth;
    `sgn depth --dataset nyuv2` writes the same points once, read through data.lidar_dir."""
    for split, name in (("NYUtrain", "NYU0001_0000"), ("NYUtrain", "NYU0002_0000"), ("NYUtest", "NYU5001_0000")):
        d = read_nyu_depth(rooms / split / f"{name}.png")
        (rooms / "pred" / split).mkdir(parents=True, exist_ok=True)
        np.save(rooms / "pred" / split / f"{name}.npy", d[::4, ::4])  # 120x160, the model's image size
    kinect = build_dataset(_data(rooms), "train")[0]["points"]
    pred = build_dataset(_data(rooms, depth_dir="pred"), "train")[0]["points"]
    assert 0.5 * len(kinect) < len(pred) <= len(kinect)
    assert main(["depth", "--dataset", "nyuv2", "--method", "convert", "--data-root", str(rooms), "--depth-dir", "pred"]) == 0
    assert (rooms / "pseudo_lidar" / "NYUtest" / "NYU5001_0000.bin").is_file()
    prepared = build_dataset(_data(rooms, lidar_dir="pseudo_lidar"), "train")[0]["points"]
    torch.testing.assert_close(prepared, pred)


def test_bad_settings_and_missing_files_are_named(rooms, tmp_path):
    with pytest.raises(ValueError, match=r"data\.frames must be \[0\] for nyuv2"):
        build_dataset(_data(rooms, frames=[0, -1]), "train")
    with pytest.raises(ValueError, match="data.flip_prob must be 0 for nyuv2"):
        build_dataset(_data(rooms, flip_prob=0.5), "train")
    with pytest.raises(FileNotFoundError, match="no nyuv2 samples for split 'train'"):
        build_dataset(_data(tmp_path), "train")
    ds = build_dataset(_data(rooms, depth_dir="nowhere"), "train")
    with pytest.raises(FileNotFoundError, match=r"nowhere/NYUtrain/NYU0001_0000\.npy: depth map not found"):
        ds[0]


def test_class_weights_command_counts_the_training_labels(rooms, capsys, tmp_path):
    import yaml

    from sgn.data.classes import class_weights_from_frequencies

    out = tmp_path / "weights.yaml"
    assert main(["class-weights", "--config", "sgn_tiny_nyuv2", "--data-root", str(rooms), "--out", str(out)]) == 0
    got = yaml.safe_load(capsys.readouterr().out)
    assert got == yaml.safe_load(out.read_text())
    want = np.zeros(12, np.int64)
    for name in ("NYU0001_0000", "NYU0002_0000"):
        y = nyu_targets(read_sscnet_bin(rooms / "NYUtrain" / f"{name}.bin")[2])[0]
        want += np.bincount(y[y != 255].reshape(-1), minlength=12)
    assert list(got["frequencies"].values()) == want.tolist() and list(got["frequencies"])[0] == "empty"
    expected = class_weights_from_frequencies(want)
    expected[want == 0] = expected[want > 0].max()  # a class without voxels: the rarest present's weight
    assert got["model"]["class_weights"] == expected.tolist()
