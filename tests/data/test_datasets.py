"""Datasets read the synthetic data for every split and config; batches collate; the generator is deterministic."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import torch

from sgn.data import build_dataset, collate
from sgn.data.synthetic import make_synthetic_dataset, synthetic_data_config

SGN_T = [0, -12, -9, -6, -3]


def _cfg(root, base, **kw):
    cfg = dict(base)
    cfg["root"] = str(root)
    cfg.update(kw)
    return cfg


@pytest.mark.parametrize("split, seq, has_labels", [("train", "00", True), ("val", "08", True), ("test", "11", False)])
def test_every_split_loads_with_interface_shapes(synthetic_small, split, seq, has_labels):
    root, cfg = synthetic_small
    ds = build_dataset(cfg, split)
    assert [s for s, _ in ds.samples] == [seq, seq]  # keyframes 0 and 5 of a 6-frame sequence
    assert [f for _, f in ds.samples] == ["000000", "000005"]
    s = ds[1]
    H, W = cfg["image_size"]
    X, Y, Z = cfg["grid_size"]
    nf = X * Y * Z // 8
    assert s["img"].shape == (1, 3, H, W) and s["img"].dtype == torch.float32
    assert s["proj_uv"].shape == (1, nf, 2) and s["proj_uv"].dtype == torch.int64
    assert s["fov_mask"].shape == (1, nf) and s["fov_mask"].dtype == torch.bool
    assert s["points"].ndim == 2 and s["points"].shape[1] == 3 and s["points"].dtype == torch.float32
    assert len(s["points"]) > 1000
    assert s["meta"] == {**s["meta"], "sequence": seq, "frame_id": "000005", "dataset": "semantickitti"}
    assert ("target_1_1" in s) == has_labels
    if has_labels:
        assert s["target_1_1"].shape == (X, Y, Z) and s["target_1_1"].dtype == torch.int64
        assert s["target_1_2"].shape == (X // 2, Y // 2, Z // 2)
        vals = set(torch.unique(s["target_1_1"]).tolist())
        assert vals <= set(range(20)) | {255} and {0, 9, 255} <= vals
    # the pixels of in-view voxels lie in the crop
    uv = s["proj_uv"][0][s["fov_mask"][0]]
    assert uv[:, 0].min() >= 0 and uv[:, 0].max() < W and uv[:, 1].min() >= 0 and uv[:, 1].max() < H


def test_batches_of_two_collate_with_ragged_points(synthetic_small):
    _, cfg = synthetic_small
    ds = build_dataset(cfg, "train")
    a, b = ds[0], ds[1]
    batch = collate([a, b])
    assert batch["img"].shape[:2] == (2, 1)
    assert batch["target_1_1"].shape[0] == 2 and batch["target_1_2"].shape[0] == 2
    assert len(batch["points"]) == len(a["points"]) + len(b["points"])
    assert batch["points_batch"].tolist() == [0] * len(a["points"]) + [1] * len(b["points"])
    torch.testing.assert_close(batch["points"][batch["points_batch"] == 1], b["points"])
    assert [m["frame_id"] for m in batch["meta"]] == ["000000", "000005"]
    loader = torch.utils.data.DataLoader(ds, batch_size=2, collate_fn=collate)
    assert next(iter(loader))["proj_uv"].shape[:2] == (2, 1)
    test = collate([build_dataset(cfg, "test")[0]] * 2)
    assert "target_1_1" not in test and "target_1_2" not in test


def test_temporal_config_uses_offsets_and_boundary_rule(synthetic_temporal):
    root, cfg = synthetic_temporal
    ds = build_dataset(_cfg(root, cfg, frames=SGN_T), "train")
    assert [f for _, f in ds.samples] == ["000000", "000005", "000010", "000015"]
    frames = [ds[i]["meta"]["frames"] for i in range(len(ds))]
    assert frames[0] == ["000000"] * 5
    assert frames[2] == ["000010", "000010", "000001", "000004", "000007"]
    assert frames[3] == ["000015", "000003", "000006", "000009", "000012"]
    s = ds[3]
    assert s["img"].shape[0] == 5 and s["proj_uv"].shape[0] == 5
    # past frames see the current volume from further back: the frustum shifts, fewer voxels in view
    single = build_dataset(cfg, "train")[3]
    torch.testing.assert_close(s["proj_uv"][0], single["proj_uv"][0])
    torch.testing.assert_close(s["img"][0], single["img"][0])
    assert len(s["points"]) > len(single["points"])
    assert not torch.equal(s["fov_mask"][1], s["fov_mask"][0])


def test_config_keys_drive_the_dataset(synthetic_small):
    root, cfg = synthetic_small
    with pytest.raises(ValueError, match="num_classes = 19"):
        build_dataset(_cfg(root, cfg, num_classes=19), "train")
    with pytest.raises(ValueError, match="smaller than the crop"):
        build_dataset(_cfg(root, cfg, image_size=[128, 320]), "train")[0]
    with pytest.raises(ValueError, match="expected .* bytes"):
        build_dataset(_cfg(root, cfg, grid_size=[256, 256, 32], labels_dir="nolabels"), "train")[0]
    with pytest.raises(FileNotFoundError, match="no semantickitti samples"):
        build_dataset(_cfg(root, cfg, splits={"train": ["05"]}), "train")
    crop = build_dataset(_cfg(root, cfg, image_size=[64, 160]), "train")[0]
    assert crop["img"].shape[-2:] == (64, 160)
    full_p2 = build_dataset(_cfg(root, cfg, full_projection=True), "train")[0]
    ref = build_dataset(cfg, "train")[0]
    both = full_p2["fov_mask"][0] & ref["fov_mask"][0]
    du = (full_p2["proj_uv"][0, both, 0] - ref["proj_uv"][0, both, 0]).abs()
    # the 6 cm camera offset moves most voxels by at most a pixel (near ones more)
    assert (du <= 1).float().mean() > 0.9 and du.float().mean() > 0


def _digest(root):
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file() and p.name != "synthetic.yaml":
            h.update(p.relative_to(root).as_posix().encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def test_synthetic_generator_is_deterministic(tmp_path):
    a = make_synthetic_dataset(tmp_path / "a", ["00"], frames=2, seed=7, preset="tiny")
    make_synthetic_dataset(tmp_path / "b", ["00"], frames=2, seed=7, preset="tiny")
    make_synthetic_dataset(tmp_path / "c", ["00"], frames=2, seed=8, preset="tiny")
    assert _digest(tmp_path / "a") == _digest(tmp_path / "b")
    assert _digest(tmp_path / "a") != _digest(tmp_path / "c")
    assert a == synthetic_data_config(tmp_path / "a", "tiny")


def test_poses_and_temporal_extrinsics_agree_with_the_rendered_past_frames(synthetic_temporal):
    """Points of frame 15, projected into the camera of frame 3 with E_t, land where frame 3's depth map agrees."""
    from sgn.data import io
    from sgn.data.projection import lidar_poses_from_camera, project_points, temporal_extrinsic

    root, cfg = synthetic_temporal
    seq = root / "dataset" / "sequences" / "00"
    calib = io.read_calib(seq / "calib.txt")
    poses = lidar_poses_from_camera(io.read_poses(seq / "poses.txt"), calib["Tr"])
    depth_dir = root / "dataset" / "sequences_msnet3d_depth" / "sequences" / "00"
    pts = io.read_points(root / "dataset" / "sequences_msnet3d_lidar" / "sequences" / "00" / "000015.bin")[:, :3]
    pts = pts[(np.linalg.norm(pts, axis=1) < 40) & (pts[:, 2] > -1.2)]  # above the ground: depth is robust
    past = io.read_depth(depth_dir / "000003.npy")

    def median_depth_error(E):
        uv, mask = project_points(pts, E, calib["P2"], past.shape)
        z = (pts.astype(np.float64) @ E[:3, :3].T + E[:3, 3])[:, 2]
        assert mask.sum() > 1000
        return np.median(np.abs(past[uv[mask, 1], uv[mask, 0]] - z[mask]) / z[mask])

    good = median_depth_error(temporal_extrinsic(calib["Tr"], poses[15], poses[3]))
    assert good < 0.04, good  # static surfaces agree up to the depth noise (occlusions and moving cars do not)
    # the identity, or the pose of another frame, fails clearly
    assert median_depth_error(calib["Tr"]) > 3 * good
    assert median_depth_error(temporal_extrinsic(calib["Tr"], poses[15], poses[6])) > 3 * good


def test_synthetic_voxels_hold_raw_ids_and_an_invalid_mask_of_unseen_voxels(synthetic_small):
    from sgn.data import io
    from sgn.data.classes import SEMANTIC_KITTI

    root, cfg = synthetic_small
    grid = tuple(cfg["grid_size"])
    vox = root / "dataset" / "sequences" / "00" / "voxels"
    raw = io.read_voxel_label(vox / "000005.label", grid)
    invalid = io.read_voxel_bits(vox / "000005.invalid", grid)
    occluded = io.read_voxel_bits(vox / "000005.occluded", grid)
    scan = io.read_voxel_bits(vox / "000005.bin", grid)
    ids = set(np.unique(raw).tolist())
    assert {0, 40, 48, 50, 72} <= ids and ids & {10, 252}  # raw ids: road, sidewalk, building, terrain, cars
    assert ids <= set(SEMANTIC_KITTI.learning_map)
    occ = raw > 0
    # voxels two layers deep inside solid objects cannot be seen
    deep = occ.copy()
    for _ in range(2):
        prev = deep.copy()
        for ax in range(3):
            for sh in (-1, 1):
                deep &= np.roll(prev, sh, axis=ax)
    deep[:, :, :2] = deep[[0, -1]] = deep[:, [0, -1]] = False
    assert deep.sum() > 100 and invalid[deep].mean() > 0.99
    # the road just ahead of the car is seen; the lidar input hits occupied voxels only
    ahead = (slice(3, 20), slice(grid[1] // 2 - 2, grid[1] // 2 + 2), 0)
    assert (raw[ahead] == 40).mean() > 0.9 and invalid[ahead].mean() < 0.1
    assert scan.sum() > 100 and occ[scan].all()
    assert not (invalid & ~occluded).any()  # what nobody saw, the current sweep did not see either
    # preprocessed labels = learning map of the raw ids with invalid voxels ignored
    y = np.load(root / "dataset" / "labels" / "00" / "000005_1_1.npy")
    np.testing.assert_array_equal(y == 255, invalid | (SEMANTIC_KITTI.learning_lut()[raw] == 255))


def _fake_sample(n_points, with_targets=True, frame="000000"):
    s = {
        "img": torch.zeros(2, 3, 4, 8),
        "proj_uv": torch.zeros(2, 6, 2, dtype=torch.int64),
        "fov_mask": torch.zeros(2, 6, dtype=torch.bool),
        "points": torch.randn(n_points, 3),
        "meta": {"sequence": "00", "frame_id": frame, "dataset": "semantickitti"},
    }
    if with_targets:
        s["target_1_1"] = torch.zeros(4, 2, 2, dtype=torch.int64)
        s["target_1_2"] = torch.zeros(2, 1, 1, dtype=torch.int64)
    return s


def test_collate_handles_empty_point_clouds_and_missing_targets():
    batch = collate([_fake_sample(0), _fake_sample(3, frame="000005"), _fake_sample(0)])
    assert batch["points"].shape == (3, 3) and batch["points_batch"].tolist() == [1, 1, 1]
    assert batch["img"].shape == (3, 2, 3, 4, 8) and batch["target_1_1"].shape == (3, 4, 2, 2)
    mixed = collate([_fake_sample(2), _fake_sample(2, with_targets=False)])
    assert "target_1_1" not in mixed and "target_1_2" not in mixed
    with pytest.raises(ValueError, match="empty list"):
        collate([])


def test_build_dataset_rejects_bad_configs(tmp_path):
    with pytest.raises(ValueError, match="needs 'dataset' and 'root'"):
        build_dataset({"dataset": "semantickitti"}, "train")
    with pytest.raises(ValueError, match="data.dataset = 'nuscenes'"):
        build_dataset({"dataset": "nuscenes", "root": str(tmp_path)}, "train")
    with pytest.raises(ValueError, match="unknown split 'trainval'"):
        build_dataset({"dataset": "semantickitti", "root": str(tmp_path)}, "trainval")
    with pytest.raises(ValueError, match="must start with the current frame 0"):
        build_dataset({"dataset": "semantickitti", "root": str(tmp_path), "frames": [-3, 0]}, "train")
    with pytest.raises(FileNotFoundError, match="no semantickitti samples for split 'val'"):
        build_dataset({"dataset": "semantickitti", "root": str(tmp_path)}, "val")


def test_root_may_point_at_the_dataset_folder_itself(synthetic_small):
    root, cfg = synthetic_small
    a = build_dataset(cfg, "val")
    b = build_dataset(_cfg(root / "dataset", cfg), "val")
    assert a.samples == b.samples
    torch.testing.assert_close(a[0]["points"], b[0]["points"])


def test_every_registered_dataset_name_has_a_class_table_and_weights():
    from sgn.data import dataset_names
    from sgn.data.classes import get_class_table
    from sgn.models.sgn import default_class_weights

    names = dataset_names()
    assert {"semantickitti", "synthetic", "kitti360"} <= set(names)
    for name in names:
        table = get_class_table(name)
        assert default_class_weights(name, table.num_classes) == list(table.weights), name


def test_an_unknown_dataset_name_lists_the_registered_ones(tmp_path):
    with pytest.raises(ValueError, match=r"data.dataset = 'kitty'; expected one of .*kitti360.*semantickitti"):
        build_dataset({"dataset": "kitty", "root": str(tmp_path)}, "train")
