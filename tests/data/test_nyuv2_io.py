"""NYUv2 SSC files: the SSCNet .bin (bit-exact round trip, a hand-built file, bad files), the
bit-rotated depth PNG, the 36 -> 12 map and the 1:4 block rule."""

from __future__ import annotations

import struct

import cv2
import numpy as np
import pytest

from sgn.data.nyu_io import (SEG_CLASS_MAP, SSCNET_GRID, nyu_targets, read_nyu_depth, read_sscnet_bin,
                             read_sscnet_header, sscnet_to_xyz, write_nyu_depth, write_sscnet_bin, xyz_to_sscnet)

N = 240 * 144 * 240


def _pack(origin, pose, runs) -> bytes:
    """An SSCNet .bin written by hand (not by our writer): 19 float32, then uint32 (value, count) pairs."""
    head = struct.pack("<3f", *origin) + struct.pack("<16f", *np.asarray(pose, float).reshape(-1))
    return head + b"".join(struct.pack("<II", v, c) for v, c in runs)


def test_hand_built_bin_decodes_to_the_expected_grid(tmp_path):
    pose = np.arange(16, dtype=np.float64).reshape(4, 4) / 8.0
    runs = [(3, 240), (0, N - 240 - 3), (36, 1), (5, 1), (255, 1)]
    path = tmp_path / "NYU0001_0000.bin"
    path.write_bytes(_pack((1.5, -2.25, 0.125), pose, runs))
    origin, P, raw = read_sscnet_bin(path, raw=True)
    np.testing.assert_array_equal(origin, [1.5, -2.25, 0.125])
    np.testing.assert_array_equal(P, pose)  # eighths are exact in float32
    assert raw.shape == SSCNET_GRID and raw.dtype == np.uint8
    # the stream's first 240 voxels are SSCNet's x = 0..239 at y = z = 0: world y, at world x = z = 0
    xyz = sscnet_to_xyz(raw)
    assert xyz.shape == (240, 240, 144)
    assert (xyz[0, :, 0] == 3).all() and xyz[0, :, 1:].max() == 0 and xyz[1:, :, 0].max() == 0
    # the last three voxels: world x = 239, z = 143, y = 237, 238, 239
    assert xyz[239, 237:, 143].tolist() == [36, 5, 255]
    _, _, labels = read_sscnet_bin(path)  # the 36 -> 12 map: 3 wall -> 3, 36 -> objects 11, 5 -> objects 11
    assert sscnet_to_xyz(labels)[239, 237:, 143].tolist() == [11, 11, 255]
    assert (sscnet_to_xyz(labels)[0, :, 0] == 3).all()
    assert read_sscnet_header(path)[0].tolist() == [1.5, -2.25, 0.125]


def test_class_map_has_37_ids_onto_12_classes():
    assert len(SEG_CLASS_MAP) == 37 and sorted(set(SEG_CLASS_MAP)) == list(range(12))
    assert SEG_CLASS_MAP[:5] == (0, 1, 2, 3, 4) and SEG_CLASS_MAP[6:10] == (5, 6, 7, 8)  # chair, bed, sofa, table


def test_bin_write_read_write_is_bit_exact(tmp_path):
    rng = np.random.default_rng(0)
    # runs of random length and id (0..36, 255) over the whole grid
    ids = rng.choice(np.r_[np.arange(37), 255], size=5000)
    lengths = rng.multinomial(N - 5000, np.ones(5000) / 5000) + 1
    raw = np.repeat(ids, lengths).astype(np.uint8).reshape(SSCNET_GRID)
    origin = np.array([0.1, -3.7, 1.234567])
    pose = np.eye(4)
    pose[:3, :3] = cv2.Rodrigues(np.array([0.3, -0.2, 0.1]))[0]
    pose[:3, 3] = [1.0, 2.0, 3.0]
    a, b = tmp_path / "a.bin", tmp_path / "b.bin"
    write_sscnet_bin(a, origin, pose, raw)
    o2, p2, raw2 = read_sscnet_bin(a, raw=True)
    np.testing.assert_array_equal(raw2, raw)
    np.testing.assert_array_equal(o2, origin.astype(np.float32))
    np.testing.assert_array_equal(p2, pose.astype(np.float32))
    write_sscnet_bin(b, o2, p2, raw2)
    assert a.read_bytes() == b.read_bytes()
    # the stream is (value, count) pairs of maximal runs: as many pairs as runs of distinct ids
    changes = 1 + int((raw.reshape(-1)[1:] != raw.reshape(-1)[:-1]).sum())
    assert a.stat().st_size == 76 + 8 * changes


@pytest.mark.parametrize("body, message", [
    (b"\x00" * 40, r"truncated SSCNet \.bin: 40 bytes, expected at least 76"),
    (_pack((0, 0, 0), np.eye(4), [(0, N)]) + b"\x01\x02\x03", r"run-length part has 11 bytes, expected whole \(value, count\) uint32 pairs"),
    (_pack((0, 0, 0), np.eye(4), [(0, N - 7)]), rf"run-length counts sum to {N - 7} voxels, expected 240\*144\*240 = {N}"),
    (_pack((0, 0, 0), np.eye(4), [(0, N - 2), (40, 1), (37, 1)]), r"unknown class id\(s\) \[37, 40\]; expected SSCNet ids 0..36 or 255"),
])
def test_bad_bin_files_name_the_file_and_what_was_expected(tmp_path, body, message):
    path = tmp_path / "NYU0007_0003.bin"
    path.write_bytes(body)
    with pytest.raises(ValueError, match=r"NYU0007_0003\.bin: " + message):
        read_sscnet_bin(path)


def test_writer_refuses_bad_labels(tmp_path):
    with pytest.raises(ValueError, match=r"x\.bin: expected labels of shape \(240, 144, 240\)"):
        write_sscnet_bin(tmp_path / "x.bin", (0, 0, 0), np.eye(4), np.zeros((240, 240, 144), np.uint8))
    bad = np.zeros(SSCNET_GRID, np.uint8)
    bad[0, 0, 0] = 40
    with pytest.raises(ValueError, match=r"raw ids \[40\] are neither 0..36 nor 255"):
        write_sscnet_bin(tmp_path / "x.bin", (0, 0, 0), np.eye(4), bad)


def test_one_to_four_targets_follow_the_block_rule():
    xyz = np.zeros((240, 240, 144), np.uint8)
    blk = lambda i, j, k: (slice(4 * i, 4 * i + 4), slice(4 * j, 4 * j + 4), slice(4 * k, 4 * k + 4))  # noqa: E731
    b = xyz[blk(1, 2, 3)].reshape(-1)  # 40 chair, 20 bed, 4 empty -> chair
    b[:40], b[40:60] = 5, 6
    xyz[blk(1, 2, 3)] = b.reshape(4, 4, 4)
    b = np.zeros(64, np.uint8)  # 62 empty + 2 sofa: 96.9 % empty > 95 % -> empty
    b[:2] = 7
    xyz[blk(4, 4, 4)] = b.reshape(4, 4, 4)
    b[:4] = 7  # 60 empty + 4 sofa: 93.75 % -> sofa
    xyz[blk(5, 5, 5)] = b.reshape(4, 4, 4)
    b = np.full(64, 255, np.uint8)  # 40 ignore + 24 empty -> ignore
    b[:24] = 0
    xyz[blk(6, 6, 6)] = b.reshape(4, 4, 4)
    b[:] = 0  # 32 + 32: tie between empty and ignore -> ignore; 3 table + 3 tvs tie -> smallest id
    b[:32] = 255
    xyz[blk(7, 7, 7)] = b.reshape(4, 4, 4)
    b[:] = 0
    b[:3], b[3:6] = 9, 8
    xyz[blk(8, 8, 8)] = b.reshape(4, 4, 4)
    y1, y2 = nyu_targets(xyz_to_sscnet(xyz))
    assert y1.shape == (60, 60, 36) and y2.shape == (30, 30, 18)
    assert [y1[1, 2, 3], y1[4, 4, 4], y1[5, 5, 5], y1[6, 6, 6], y1[7, 7, 7], y1[8, 8, 8]] == [5, 0, 7, 255, 255, 8]
    assert int((y1 != 0).sum()) == 5
    # the model's 1:2 = the 8x8x8 blocks of the full grid (not the 1:2 of the 1:4 grid): block (0, 1, 1)
    # holds the chair block; in block (2, 2, 2) the 6 sofa voxels of 512 vanish, though one of its
    # eight 1:4 voxels is sofa (which the 1:2 of the 1:4 labels would keep)
    assert y2[0, 1, 1] == 5 and y2[2, 2, 2] == 0


def test_depth_png_round_trip_and_bit_rotation(tmp_path):
    rng = np.random.default_rng(1)
    depth = np.round(rng.uniform(0, 10, (48, 64)) * 1000) / 1000
    depth[0, 0] = 0.0
    depth[0, 1] = 1.0
    path = tmp_path / "NYU0001_0000.png"
    write_nyu_depth(path, depth)
    back = read_nyu_depth(path)
    assert back.dtype == np.float32 and back.shape == (48, 64)
    np.testing.assert_array_equal(back, (np.round(depth * 1000).astype(np.uint16)).astype(np.float32) / 1000)
    stored = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert stored.dtype == np.uint16 and stored[0, 1] == 8000  # 1000 mm rotated left by 3 bits
    assert stored[0, 0] == 0
    with pytest.raises(ValueError, match=r"NYU0001_0000\.png: depth must be finite metres in \[0, 65\.535\]"):
        write_nyu_depth(path, np.full((2, 2), 70.0))
    cv2.imwrite(str(tmp_path / "rgb.png"), np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(ValueError, match=r"rgb\.png: expected a single-channel 16-bit depth PNG"):
        read_nyu_depth(tmp_path / "rgb.png")
