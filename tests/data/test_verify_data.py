"""`sgn verify-data`: a clean synthetic tree passes; trees broken in many ways fail (or warn)
naming the file and the command that fixes it; the printed fixes do fix; training agrees."""

from __future__ import annotations

import json
import shlex
import shutil

import numpy as np
import pytest
import yaml

from sgn.cli import main
from sgn.data import io
from sgn.data.synthetic import make_synthetic_dataset, synthetic_data_config
from tests.data.conftest import KITTI360_GRID, KITTI360_SEQ


@pytest.fixture(scope="module")
def clean_tree(tmp_path_factory):
    """tiny preset, train 00 / val 08 / test 11 (no labels), 10 frames: keyframes 0 and 5."""
    root = tmp_path_factory.mktemp("verify") / "syn"
    make_synthetic_dataset(root, sequences=("00", "08", "11"), frames=10, seed=0, preset="tiny")
    return root


def _tree(clean_tree, tmp_path, frames=(0, -3)):
    root = tmp_path / "syn"
    shutil.copytree(clean_tree, root)
    data = synthetic_data_config(root, "tiny", frames=list(frames))
    data["splits"] = {"train": ["00"], "val": ["08"], "test": ["11"]}
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(yaml.safe_dump({"name": "t", "data": data}))
    return root, root / "dataset", cfg


def test_clean_tree_passes_with_a_table(clean_tree, tmp_path, capsys):
    root, base, cfg = _tree(clean_tree, tmp_path)
    assert main(["verify-data", "--config", str(cfg), "--no-progress"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0].split() == ["split", "sequence", "images", "poses", "keyframes", "img", "ok", "labels", "depth",
                                "pseudo-lidar", "status"]
    assert lines[1].split() == ["train", "00", "10", "10", "2", "2", "2", "2", "2", "ok"]
    assert lines[3].split() == ["test", "11", "10", "10", "2", "2", "-", "2", "2", "ok"]  # no labels expected
    assert "ok: training and evaluation can read every file (0 warning(s))" in out


def _break(case, base):
    """Break the tree one way; returns (the file the report must name, what it says, fix or None)."""
    s00, s08 = base / "sequences" / "00", base / "sequences" / "08"
    lidar08 = base / "sequences_msnet3d_lidar" / "sequences" / "08"
    depth08 = base / "sequences_msnet3d_depth" / "sequences" / "08"
    if case == "missing image":
        (s08 / "image_2" / "000005.png").unlink()
        return s08 / "image_2" / "000005.png", "missing image (frame 000005)", None
    if case == "image of a temporal frame":
        (s08 / "image_2" / "000002.png").unlink()
        return s08 / "image_2" / "000002.png", "missing image (frame 000002 of keyframe 000005)", None
    if case == "small image":
        io.write_image(s00 / "image_2" / "000000.png", np.zeros((32, 100, 3), np.uint8))
        return s00 / "image_2" / "000000.png", "image is 32x100, smaller than data.image_size 64x192", None
    if case == "missing lidar, depth there":
        (lidar08 / "000005.bin").unlink()
        return lidar08 / "000005.bin", "missing pseudo-lidar", "--method convert --sequences 08"
    if case == "missing lidar and depth":
        (lidar08 / "000000.bin").unlink()
        (depth08 / "000000.npy").unlink()
        return lidar08 / "000000.bin", "missing pseudo-lidar", "--method sgbm --sequences 08"
    if case == "lidar of a temporal frame":
        (lidar08 / "000002.bin").unlink()
        return lidar08 / "000002.bin", "(frame 000002 of keyframe 000005, offset -3)", "--method convert"
    if case == "truncated lidar":
        p = lidar08 / "000000.bin"
        p.write_bytes(p.read_bytes()[:-3])
        return p, "is not whole float32 (x, y, z, 1) rows", "--method convert --sequences 08 --force"
    if case == "no labels at all":
        (base / "labels" / "08" / "000005_1_1.npy").unlink()
        (s08 / "voxels" / "000005.label").unlink()
        return base / "labels" / "08" / "000005_1_1.npy", "no labels (neither prepared", "sgn prepare-labels"
    if case == "labels of another grid":
        np.save(base / "labels" / "00" / "000000_1_1.npy", np.zeros((32, 32, 4), np.float32))
        return base / "labels" / "00" / "000000_1_1.npy", "prepared labels of shape (32, 32, 4), expected (64, 64, 8)", \
            "sgn prepare-labels --data-root"
    if case == "truncated voxel label":
        p = s00 / "voxels" / "000005.label"
        p.write_bytes(p.read_bytes()[:100])
        return p, "voxels/*.label of 100 bytes, expected 65536", None
    if case == "truncated voxel bin":
        p = s08 / "voxels" / "000000.bin"
        p.write_bytes(b"\x00" * 7)
        return p, "voxels/*.bin of 7 bytes, expected 4096", None
    if case == "bad calib":
        (s08 / "calib.txt").write_text("P2: 1 2 3\n")
        return s08 / "calib.txt", "expected 12 numbers", None
    if case == "poses too short":
        lines = (s00 / "poses.txt").read_text().splitlines()
        (s00 / "poses.txt").write_text("\n".join(lines[:4]) + "\n")
        return s00 / "poses.txt", "poses.txt has 4 lines for 10 images", None
    if case == "missing val sequence":
        shutil.rmtree(s08)
        return None, "no sequence of split val is present", None
    if case == "no keyframes":
        for p in (s00 / "voxels").glob("*.bin"):
            p.unlink()
        return s00 / "voxels", "no keyframes", None
    raise AssertionError(case)


ERROR_CASES = ["missing image", "image of a temporal frame", "small image", "missing lidar, depth there",
               "missing lidar and depth", "lidar of a temporal frame", "truncated lidar", "no labels at all",
               "labels of another grid", "truncated voxel label", "truncated voxel bin", "bad calib",
               "poses too short", "missing val sequence", "no keyframes"]


@pytest.mark.parametrize("case", ERROR_CASES)
def test_broken_tree_fails_naming_the_file_and_the_fix(clean_tree, tmp_path, capsys, case):
    root, base, cfg = _tree(clean_tree, tmp_path)
    path, what, fix = _break(case, base)
    assert main(["verify-data", "--config", str(cfg), "--no-progress"]) == 1
    out = capsys.readouterr().out
    first = next(line for line in out.splitlines() if line.startswith("error:"))
    assert what in first, out
    if path is not None:
        assert str(path) in first, out
    if fix is not None:
        assert fix in out, out
    assert "training or evaluation would fail" in out


@pytest.mark.parametrize("case,what", [
    ("unprepared labels", "no prepared labels: built from voxels/*.label at every load"),
    ("depth of another size", "depth map is (10, 10), its image 64x192"),
    ("fewer poses than images", "poses.txt has 9 lines for 10 images"),
])
def test_warnings_do_not_fail(clean_tree, tmp_path, capsys, case, what):
    root, base, cfg = _tree(clean_tree, tmp_path)
    if case == "unprepared labels":
        (base / "labels" / "00" / "000000_1_1.npy").unlink()
    elif case == "depth of another size":
        np.save(base / "sequences_msnet3d_depth" / "sequences" / "00" / "000000.npy", np.ones((10, 10), np.float32))
    else:  # the keyframes (0, 5) and their temporal frames all have a pose
        p = base / "sequences" / "00" / "poses.txt"
        p.write_text("\n".join(p.read_text().splitlines()[:9]) + "\n")
    assert main(["verify-data", "--config", str(cfg), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "warning:" in out and what in out and "ok: training and evaluation" in out


def test_printed_fixes_fix_the_tree(clean_tree, tmp_path, capsys):
    root, base, cfg = _tree(clean_tree, tmp_path)
    (base / "sequences_msnet3d_lidar" / "sequences" / "08" / "000002.bin").unlink()
    np.save(base / "labels" / "00" / "000000_1_1.npy", np.zeros((32, 32, 4), np.float32))
    assert main(["verify-data", "--config", str(cfg), "--no-progress"]) == 1
    out = capsys.readouterr().out
    fixes = [line.split("fix: ", 1)[1] for line in out.splitlines() if line.strip().startswith("fix: sgn ")]
    assert len(fixes) == 2
    for cmd in fixes:
        argv = shlex.split(cmd)[1:]
        if argv[0] == "prepare-labels":
            argv += ["--grid-size", "64", "64", "8"]  # the tiny grid (the default is the benchmark's)
        assert main(argv) == 0, capsys.readouterr().err
    assert main(["verify-data", "--config", str(cfg), "--no-progress"]) == 0, capsys.readouterr().out


def test_agrees_with_the_loader(clean_tree, tmp_path, capsys):
    """A tree verify-data passes loads every sample; one it fails does not."""
    from sgn.data import build_dataset

    root, base, cfg = _tree(clean_tree, tmp_path)
    data = yaml.safe_load(cfg.read_text())["data"]
    (base / "sequences_msnet3d_lidar" / "sequences" / "08" / "000002.bin").unlink()
    assert main(["verify-data", "--config", str(cfg), "--no-progress", "--splits", "train"]) == 0
    for i in range(len(build_dataset(data, "train"))):
        build_dataset(data, "train")[i]
    assert main(["verify-data", "--config", str(cfg), "--no-progress", "--splits", "val"]) == 1
    ds = build_dataset(data, "val")
    with pytest.raises(FileNotFoundError, match="000002.bin"):
        ds[1]


def test_data_root_without_config_and_errors(clean_tree, tmp_path, capsys):
    root, base, cfg = _tree(clean_tree, tmp_path, frames=(0,))
    rc = main(["verify-data", "--data-root", str(root), "--dataset", "semantickitti", "--no-progress",
               "--set", "data.grid_size=[64,64,8]", "data.image_size=[64,192]", "--splits", "val"])
    assert rc == 0, capsys.readouterr().out
    assert main(["verify-data", "--data-root", str(tmp_path / "nope"), "--no-progress"]) == 1
    assert "data root not found" in capsys.readouterr().out
    assert main(["verify-data"]) == 1
    assert "give --config C, or --data-root R" in capsys.readouterr().err


def test_an_interrupted_make_synthetic_keeps_whole_sequences_and_the_same_command_resumes(tmp_path, capsys,
                                                                                        monkeypatch):
    import sgn.data.synthetic as synthetic

    out = tmp_path / "syn"
    argv = ["make-synthetic", "--out", str(out), "--sequences", "00", "08", "--frames", "10", "--preset", "tiny",
            "--no-progress"]
    real = synthetic.depth_to_points
    calls = []

    def ctrl_c_at_frame_17(*args, **kwargs):  # once per frame: 10 of 00, then 7 of 08
        calls.append(1)
        if len(calls) == 17:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(synthetic, "depth_to_points", ctrl_c_at_frame_17)
    assert main(argv) == 130
    err = capsys.readouterr().err
    assert "interrupted while writing sequence 08, which was not kept (sequences complete: 00); the same command " \
           "again writes the rest" in err
    base = out / "dataset"
    assert len(list((base / "sequences" / "00" / "image_2").glob("*.png"))) == 10
    assert not any(d.exists() for d in synthetic.sequence_folders(base, "08")) and not list(out.glob(".partial-*"))
    assert list(yaml.safe_load((out / "synthetic.yaml").read_text())["sequences"]) == ["00"]
    monkeypatch.setattr(synthetic, "depth_to_points", real)
    before = (base / "sequences" / "00" / "poses.txt").stat().st_mtime_ns
    assert main(argv) == 0  # no --force: 00 is skipped, 08 written
    assert (base / "sequences" / "00" / "poses.txt").stat().st_mtime_ns == before
    assert len(list((base / "sequences" / "08" / "image_2").glob("*.png"))) == 10
    data = yaml.safe_load((out / "synthetic.yaml").read_text())
    assert list(data["sequences"]) == ["00", "08"] and data["data"]["root"] == str(out.resolve())
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(yaml.safe_dump({"data": {**data["data"], "splits": {"train": ["00"], "val": ["08"]}}}))
    assert main(["verify-data", "--config", str(cfg), "--no-progress"]) == 0, capsys.readouterr().out


def test_an_incomplete_sequence_is_an_error_naming_the_missing_images(clean_tree, tmp_path, capsys):
    """What an interrupted copy leaves: every keyframe's files, but the images stop at frame 6 of 10."""
    root, base, cfg = _tree(clean_tree, tmp_path, frames=(0,))
    for f in range(6, 10):
        (base / "sequences" / "00" / "image_2" / f"{f:06d}.png").unlink()
    assert main(["verify-data", "--config", str(cfg), "--no-progress"]) == 1
    out = capsys.readouterr().out
    assert "incomplete sequence: no image for 4 of the 10 frames poses.txt lists (000006.png-000009.png)" in out
    assert "poses.txt has" not in out  # one message for the one cause


def test_stray_files_are_named_not_counted(clean_tree, tmp_path, capsys):
    root, base, cfg = _tree(clean_tree, tmp_path)
    img = base / "sequences" / "00" / "image_2"
    shutil.copy(img / "000000.png", img / "000000 (copy).png")
    assert main(["verify-data", "--config", str(cfg), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "1 file(s) not named like a frame (NNNNNN.png), not read and not counted: '000000 (copy).png'" in out
    assert out.splitlines()[1].split()[:3] == ["train", "00", "10"]  # 10 images, not 11
    assert "poses.txt has" not in out


def test_a_corrupt_image_is_one_error_not_also_a_depth_warning(clean_tree, tmp_path, capsys):
    root, base, cfg = _tree(clean_tree, tmp_path)
    p = base / "sequences" / "00" / "image_2" / "000005.png"
    p.write_bytes(p.read_bytes()[:200])
    assert main(["verify-data", "--config", str(cfg), "--no-progress"]) == 1
    out = capsys.readouterr().out
    assert f"{p}: truncated PNG (no end chunk)" in out
    assert "depth map" not in out and "1 error(s), 0 warning(s)" in out


def test_data_of_another_preset_than_the_config_is_one_error_saying_so(clean_tree, tmp_path, capsys):
    """`make-synthetic --preset tiny` checked against sgn_tiny (the small preset's geometry)."""
    root, base, cfg = _tree(clean_tree, tmp_path)
    argv = ["verify-data", "--config", "sgn_tiny", "--data-root", str(root), "--no-progress",
            "--set", "data.splits={train: ['00'], val: ['08']}"]
    assert main(argv) == 1
    out = capsys.readouterr().out
    assert "error: the tree was written by make-synthetic for grid 64x64x8 of 0.8 m voxels" in out
    assert "but the config reads grid 128x128x16 of 0.4 m voxels" in out
    assert "write data for this config with `sgn make-synthetic --preset small`" in out
    assert "restore" not in out and "1 error(s)" in out
    rows = [line.split() for line in out.splitlines() if line.startswith(("train ", "val "))]
    assert len(rows) == 2 and all(r[-1] == "ERRORS" for r in rows), out  # no "ok" row beside the error
    # without synthetic.yaml (data from elsewhere): one error per sequence from the voxel files' sizes
    (root / "synthetic.yaml").unlink()
    assert main(argv) == 1
    out = capsys.readouterr().out
    assert "every voxels/*.bin is 4096 bytes, a grid of 32768 voxels, but data.grid_size 128x128x16 has 262144" in out
    assert "restore the voxel files" not in out and "prepared labels of shape" not in out


@pytest.fixture(scope="module")
def nyu_tree(tmp_path_factory):
    from sgn.data.synthetic_nyu import make_synthetic_nyu

    root = tmp_path_factory.mktemp("nyu") / "rooms"
    make_synthetic_nyu(root, {"train": 2, "test": 1}, seed=1, preset="tiny")
    assert main(["prepare-labels", "--dataset", "nyuv2", "--data-root", str(root), "--no-progress"]) == 0
    return root


def test_nyu_trees_are_verified(nyu_tree, tmp_path, capsys):
    root = tmp_path / "rooms"
    shutil.copytree(nyu_tree, root)
    for argv in (["--config", "sgn_tiny_nyuv2", "--data-root", str(root)], ["--dataset", "nyuv2", "--data-root",
                                                                          str(root)]):
        assert main(["verify-data", *argv, "--no-progress"]) == 0, capsys.readouterr().out
        out = capsys.readouterr().out
        assert out.splitlines()[1].split() == ["train", "NYUtrain", "2", "-", "2", "2", "2", "2", "0", "ok"]
        assert out.splitlines()[2].split()[:2] == ["test", "NYUtest"]
    train, test = root / "NYUtrain", root / "NYUtest"
    names = sorted(p.stem for p in train.glob("*.bin"))
    (train / f"{names[0]}.png").unlink()
    b = test / next(p.name for p in test.glob("*.bin"))
    b.write_bytes(b.read_bytes()[:-8])
    (train / "notes.txt").write_text("x")
    shutil.rmtree(root / "preprocess" / "labels" / "NYUtest")
    report = tmp_path / "r.json"
    assert main(["verify-data", "--config", "sgn_tiny_nyuv2", "--data-root", str(root), "--no-progress",
                 "--json", str(report)]) == 1
    out = capsys.readouterr().out
    assert f"{train / names[0]}.png: missing depth map (Kinect)" in out
    assert f"{b}: run-length counts sum to" in out
    assert "1 file(s) not named like a frame" in out and "'notes.txt'" in out
    assert "no prepared labels: built from the .bin at every load" in out
    assert f"fix: sgn prepare-labels --dataset nyuv2 --data-root {root}" in out
    data = json.loads(report.read_text())
    assert data["errors"] == 2 and {p["severity"] for p in data["problems"]} == {"error", "warning"}


# ------------------------------------------------------------------ SSCBench-KITTI-360 trees

K360_SEQ = KITTI360_SEQ


@pytest.fixture(scope="module")
def kitti360_tree(kitti360_root):
    """tests/data/conftest.py's KITTI-360 tree and a config reading it with the offsets [0, -2]."""
    data = {"dataset": "kitti360", "root": str(kitti360_root), "frames": [0, -2], "grid_size": list(KITTI360_GRID),
            "voxel_size": 3.2, "origin": [0.0, -25.6, -2.0], "image_size": [32, 64], "num_classes": 19,
            "splits": {"train": [K360_SEQ]}}
    return kitti360_root, data


def _kitti360(kitti360_tree, tmp_path):
    src, data = kitti360_tree
    root = tmp_path / "kitti360"
    shutil.copytree(src, root)
    cfg = tmp_path / "k360.yaml"
    cfg.write_text(yaml.safe_dump({"name": "k360", "data": {**data, "root": str(root)}}))
    return root, root / "data_2d_raw" / K360_SEQ, cfg


def test_a_clean_kitti360_tree_passes_and_the_loader_reads_it(kitti360_tree, tmp_path, capsys):
    from sgn.data import build_dataset

    root, sdir, cfg = _kitti360(kitti360_tree, tmp_path)
    assert main(["verify-data", "--config", str(cfg), "--no-progress"]) == 0, capsys.readouterr().out
    row = capsys.readouterr().out.splitlines()[1].split()
    assert row == ["train", K360_SEQ, "8", "7", "2", "2", "2", "2", "2", "ok"]
    data = yaml.safe_load(cfg.read_text())["data"]
    ds = build_dataset(data, "train")
    assert [ds[i]["meta"]["frames"] for i in range(len(ds))] == [["000000", "000000"], ["000005", "000003"]]


KITTI360_CASES = {
    # name: (break the tree (root, sequence folder) -> the file the report names, what it says, fix or None)
    "missing keyframe image": (lambda r, s: _rm(s / "image_00" / "data_rect" / "0000000005.png"),
                               "missing image (frame 000005)", None),
    "missing image of a temporal frame": (lambda r, s: _rm(s / "image_00" / "data_rect" / "0000000003.png"),
                                          "missing image (frame 000003 of keyframe 000005)", None),
    "pseudo-lidar of a temporal frame": (lambda r, s: _rm(r / "msnet3d_pseudo_lidar" / K360_SEQ / "000003.bin"),
                                         "missing pseudo-lidar (frame 000003 of keyframe 000005, offset -2)",
                                         f"sgn depth --data-root {{root}} --dataset kitti360 --method convert "
                                         f"--sequences {K360_SEQ}"),
    "truncated pseudo-lidar": (lambda r, s: _cut(r / "msnet3d_pseudo_lidar" / K360_SEQ / "000000.bin", 5),
                               "is not whole float32 (x, y, z, 1) rows", "--force"),
    "broken poses": (lambda r, s: _write(s / "poses.txt", "0 1 2 3\n"), "expected 13 numbers, found 4", None),
    "labels of another grid": (lambda r, s: _npy(r / "preprocess" / "labels" / K360_SEQ / "000005_1_1.npy",
                                                 (8, 8, 2)),
                               "prepared labels of shape (8, 8, 2), expected (16, 16, 4)",
                               "sgn prepare-labels --data-root {root} --dataset kitti360"),
    "no labels": (lambda r, s: _rm(r / "preprocess" / "labels" / K360_SEQ / "000000_1_1.npy"),
                  "no labels (neither prepared 000000_1_1.npy nor voxels/000000.label)", None),
    "voxel file cut short": (lambda r, s: _cut(s / "voxels" / "000005.bin", 3),
                             "voxels/*.bin of 3 bytes, expected 128 for the grid 16x16x4", None),
}


def _rm(p):
    p.unlink()
    return p


def _cut(p, n):
    p.write_bytes(p.read_bytes()[:n] if n < 5 else p.read_bytes()[:-n])
    return p


def _write(p, text):
    p.write_text(text)
    return p


def _npy(p, shape):
    np.save(p, np.zeros(shape, np.float32))
    return p


@pytest.mark.parametrize("case", list(KITTI360_CASES))
def test_a_broken_kitti360_tree_fails_naming_the_file_and_the_fix(kitti360_tree, tmp_path, capsys, case):
    root, sdir, cfg = _kitti360(kitti360_tree, tmp_path)
    breaks, what, fix = KITTI360_CASES[case]
    path = breaks(root, sdir)
    assert main(["verify-data", "--config", str(cfg), "--no-progress"]) == 1
    out = capsys.readouterr().out
    first = next(line for line in out.splitlines() if line.startswith("error:"))
    assert what in first and str(path) in first, out
    if fix is not None:
        assert fix.format(root=root) in out, out


def test_stray_kitti360_images_are_named_with_the_names_it_reads(kitti360_tree, tmp_path, capsys):
    root, sdir, cfg = _kitti360(kitti360_tree, tmp_path)
    (sdir / "image_00" / "data_rect" / "thumbs.db").write_bytes(b"x")
    assert main(["verify-data", "--config", str(cfg), "--no-progress"]) == 0
    assert "not named like a frame (NNNNNN.png or NNNNNNNNNN.png), not read and not counted: 'thumbs.db'" in \
        capsys.readouterr().out


# ------------------------------------------------------------------ more broken NYUv2 trees

NYU_CASES = {
    # name: (break (root, first train frame name) -> the file named, what it says, extra --set or [])
    "image of another size": (lambda r, n: _jpg(r / "NYUtrain" / f"{n}_color.jpg", (100, 120)),
                              "image is 100x120, expected the NYU 480x640", []),
    "truncated image": (lambda r, n: _cut(r / "NYUtrain" / f"{n}_color.jpg", 200), "truncated JPEG", []),
    "missing image": (lambda r, n: _rm(r / "NYUtrain" / f"{n}_color.jpg"), "missing image", []),
    "label cache of another grid": (lambda r, n: _npy(r / "preprocess" / "labels" / "NYUtrain" / f"{n}_1_1.npy",
                                                      (30, 30, 18)),
                                    "prepared labels of shape (30, 30, 18), expected (60, 60, 36)", []),
    "your depth map missing": (lambda r, n: _user_depth(r, n), "missing depth map (NAME.npy in metres",
                               ["data.depth_dir=mine"]),
    "prepared points truncated": (lambda r, n: _points(r, n), "points of 20 bytes are not whole float32",
                                  ["data.lidar_dir=pts"]),
}


def _jpg(p, hw):
    import cv2

    cv2.imwrite(str(p), np.zeros((*hw, 3), np.uint8))
    return p


def _user_depth(root, name):
    folder = root / "mine" / "NYUtrain"
    folder.mkdir(parents=True)
    for p in (root / "NYUtrain").glob("*.bin"):
        if p.stem != name:
            np.save(folder / f"{p.stem}.npy", np.ones((480, 640), np.float32))
    return folder / f"{name}.npy"


def _points(root, name):
    folder = root / "pts" / "NYUtrain"
    folder.mkdir(parents=True)
    for p in (root / "NYUtrain").glob("*.bin"):
        io.write_points(folder / p.name, np.zeros((4, 3), np.float32))
    (folder / f"{name}.bin").write_bytes(b"\x00" * 20)
    return folder / f"{name}.bin"


@pytest.mark.parametrize("case", list(NYU_CASES))
def test_a_broken_nyu_tree_fails_naming_the_file(nyu_tree, tmp_path, capsys, case):
    root = tmp_path / "rooms"
    shutil.copytree(nyu_tree, root)
    breaks, what, sets = NYU_CASES[case]
    name = sorted(p.stem for p in (root / "NYUtrain").glob("*.bin"))[0]
    path = breaks(root, name)
    argv = ["verify-data", "--config", "sgn_tiny_nyuv2", "--data-root", str(root), "--no-progress"]
    assert main(argv + (["--set", *sets] if sets else [])) == 1
    out = capsys.readouterr().out
    first = next(line for line in out.splitlines() if line.startswith("error:"))
    assert what in first and str(path) in first, out
