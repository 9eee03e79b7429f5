"""On-disk formats: bit packing, round trips, and clear errors on bad files."""

from __future__ import annotations

import numpy as np
import pytest

from sgn.data import io


def test_pack_bits_is_msb_first():
    mask = np.zeros(16, dtype=bool)
    mask[0] = True  # voxel 0 -> most significant bit of byte 0
    mask[15] = True  # voxel 15 -> least significant bit of byte 1
    assert io.pack_bits(mask).tolist() == [0b10000000, 0b00000001]


@pytest.mark.parametrize("shape", [(256, 256, 32), (128, 128, 16), (4, 4, 2)])
def test_voxel_bits_round_trip(tmp_path, shape):
    rng = np.random.default_rng(0)
    mask = rng.random(shape) < 0.3
    path = tmp_path / "000000.invalid"
    io.write_voxel_bits(path, mask)
    assert path.stat().st_size == int(np.prod(shape)) // 8
    np.testing.assert_array_equal(io.read_voxel_bits(path, shape), mask)
    np.testing.assert_array_equal(io.unpack_bits(io.pack_bits(mask), shape), mask)


def test_voxel_label_round_trip_is_byte_identical(tmp_path):
    rng = np.random.default_rng(1)
    labels = rng.choice([0, 10, 40, 252, 99], size=(256, 256, 32)).astype(np.uint16)
    p = tmp_path / "000000.label"
    io.write_voxel_label(p, labels)
    assert p.read_bytes() == labels.astype("<u2").tobytes()  # C-order (x, y, z)
    np.testing.assert_array_equal(io.read_voxel_label(p), labels)
    q = tmp_path / "copy.label"
    io.write_voxel_label(q, io.read_voxel_label(p))
    assert q.read_bytes() == p.read_bytes()


def test_truncated_and_wrong_size_voxel_files_raise(tmp_path):
    p = tmp_path / "000000.bin"
    p.write_bytes(b"\0" * (256 * 256 * 32 // 8 - 1))
    with pytest.raises(ValueError, match=r"000000\.bin.*expected 262144 bytes"):
        io.read_voxel_bits(p)
    lab = tmp_path / "000000.label"
    lab.write_bytes(b"\0" * 100)
    with pytest.raises(ValueError, match=r"000000\.label.*expected 4194304 bytes"):
        io.read_voxel_label(lab)
    with pytest.raises(FileNotFoundError, match="missing.invalid"):
        io.read_voxel_bits(tmp_path / "missing.invalid")


def test_calib_round_trip_and_tr_is_homogeneous(tmp_path):
    rng = np.random.default_rng(2)
    calib = {k: rng.standard_normal((3, 4)) for k in ("P0", "P1", "P2", "P3")}
    calib["Tr"] = io.to_homogeneous(rng.standard_normal((3, 4)))
    io.write_calib(tmp_path / "calib.txt", calib)
    back = io.read_calib(tmp_path / "calib.txt")
    for k in calib:
        np.testing.assert_allclose(back[k], calib[k], rtol=1e-11)
    assert back["Tr"].shape == (4, 4) and back["P2"].shape == (3, 4)


@pytest.mark.parametrize(
    "text, match",
    [
        ("P2: 1 2 3\nTr: " + " ".join(["0"] * 12), r"calib\.txt:1: expected 12 numbers, found 3"),
        ("P2: " + " ".join(["x"] * 12) + "\n", r"calib\.txt:1: expected 12 numbers, could not parse"),
        ("P2 1 2 3 4 5 6 7 8 9 10 11 12\n", r"calib\.txt:1: expected 'KEY: 12 numbers'"),
        ("P2: " + " ".join(["0"] * 12) + "\n", r"calib\.txt: missing calibration line\(s\) Tr"),
    ],
)
def test_bad_calib_raises_with_file_and_line(tmp_path, text, match):
    p = tmp_path / "calib.txt"
    p.write_text(text)
    with pytest.raises(ValueError, match=match):
        io.read_calib(p)


def test_poses_round_trip_both_formats(tmp_path):
    rng = np.random.default_rng(3)
    poses = np.stack([io.to_homogeneous(rng.standard_normal((3, 4))) for _ in range(5)])
    io.write_poses(tmp_path / "poses.txt", poses)
    np.testing.assert_allclose(io.read_poses(tmp_path / "poses.txt"), poses, rtol=1e-11)
    sparse = {0: poses[0], 3: poses[1], 10: poses[2]}
    io.write_poses_kitti360(tmp_path / "p360.txt", sparse)
    back = io.read_poses_kitti360(tmp_path / "p360.txt")
    assert sorted(back) == [0, 3, 10]
    np.testing.assert_allclose(back[3], poses[1], rtol=1e-11)
    (tmp_path / "bad.txt").write_text("1 2 3\n")
    with pytest.raises(ValueError, match=r"bad\.txt:1: expected 12 numbers"):
        io.read_poses(tmp_path / "bad.txt")


def test_points_depth_image_and_label_npy_round_trip(tmp_path):
    rng = np.random.default_rng(4)
    pts = rng.standard_normal((50, 3)).astype(np.float32)
    io.write_points(tmp_path / "p.bin", pts)
    back = io.read_points(tmp_path / "p.bin")
    np.testing.assert_array_equal(back[:, :3], pts)
    np.testing.assert_array_equal(back[:, 3], 1.0)
    (tmp_path / "bad.bin").write_bytes(b"\0" * 10)
    with pytest.raises(ValueError, match=r"bad\.bin.*multiple of 16 bytes"):
        io.read_points(tmp_path / "bad.bin")

    depth = rng.random((6, 9)).astype(np.float32)
    io.write_depth(tmp_path / "d.npy", depth)
    np.testing.assert_array_equal(io.read_depth(tmp_path / "d.npy", (6, 9)), depth)
    with pytest.raises(ValueError, match=r"d\.npy: expected depth of shape \(5, 9\)"):
        io.read_depth(tmp_path / "d.npy", (5, 9))

    img = rng.integers(0, 256, (7, 11, 3), dtype=np.uint8)
    io.write_image(tmp_path / "i.png", img)
    np.testing.assert_array_equal(io.read_image(tmp_path / "i.png"), img)

    lab = rng.choice([0, 3, 255], (4, 4, 2)).astype(np.uint8)
    io.write_label_npy(tmp_path / "x_1_1.npy", lab, full_resolution=True)
    assert np.load(tmp_path / "x_1_1.npy").dtype == np.float32
    np.testing.assert_array_equal(io.read_label_npy(tmp_path / "x_1_1.npy", (4, 4, 2)), lab)
    with pytest.raises(ValueError, match=r"x_1_1\.npy: expected label grid of shape"):
        io.read_label_npy(tmp_path / "x_1_1.npy", (8, 8, 4))


def test_atomic_write_leaves_nothing_on_error(tmp_path):
    target = tmp_path / "out.npy"
    with pytest.raises(RuntimeError):
        with io.atomic_path(target) as tmp:
            tmp.write_bytes(b"partial")
            raise RuntimeError("interrupted")
    assert list(tmp_path.iterdir()) == []
