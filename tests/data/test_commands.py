"""`sgn make-synthetic`, `sgn prepare-labels` and `sgn depth` end to end through sgn.cli."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from sgn.cli import main
from sgn.data import io


@pytest.fixture()
def tiny_root(tmp_path):
    root = tmp_path / "syn"
    assert main(["make-synthetic", "--out", str(root), "--sequences", "0", "--frames", "2",
                 "--preset", "tiny", "--keyframe-every", "1"]) == 0
    return root


def test_make_synthetic_writes_the_semantic_kitti_layout(tiny_root):
    seq = tiny_root / "dataset" / "sequences" / "00"
    for rel in ("calib.txt", "poses.txt", "image_2/000001.png", "image_3/000001.png", "voxels/000001.bin",
                "voxels/000001.label", "voxels/000001.invalid", "voxels/000001.occluded"):
        assert (seq / rel).is_file(), rel
    base = tiny_root / "dataset"
    for rel in ("labels/00/000001_1_1.npy", "labels/00/000001_1_2.npy",
                "sequences_msnet3d_depth/sequences/00/000001.npy", "sequences_msnet3d_lidar/sequences/00/000001.bin"):
        assert (base / rel).is_file(), rel
    assert len(io.read_poses(seq / "poses.txt")) == 2
    raw = io.read_voxel_label(seq / "voxels" / "000001.label", (64, 64, 8))
    assert {10, 40, 48, 50} & set(np.unique(raw).tolist())  # raw SemanticKITTI ids, not training ids
    assert (tiny_root / "synthetic.yaml").is_file()


def test_prepare_labels_rebuilds_skips_and_forces(tiny_root):
    labels = tiny_root / "dataset" / "labels"
    ref = {p.name: p.read_bytes() for p in (labels / "00").iterdir()}
    shutil.rmtree(labels)
    args = ["prepare-labels", "--data-root", str(tiny_root), "--grid-size", "64", "64", "8"]
    assert main(args) == 0
    assert {p.name: p.read_bytes() for p in (labels / "00").iterdir()} == ref
    target = labels / "00" / "000000_1_1.npy"
    stamp = target.stat().st_mtime_ns
    target.with_name("000000_1_2.npy").unlink()
    assert main(args) == 0  # only the missing file is rewritten
    assert target.stat().st_mtime_ns == stamp and target.with_name("000000_1_2.npy").is_file()
    assert main(args + ["--force"]) == 0
    assert target.stat().st_mtime_ns != stamp
    assert not [p for p in (labels / "00").iterdir() if p.name.startswith(".")]  # no temp files left


def test_prepare_labels_reports_user_errors_in_one_line(tiny_root, capsys):
    assert main(["prepare-labels", "--data-root", str(tiny_root), "--force"]) == 1  # default 256x256x32 does not match
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("sgn prepare-labels:")]
    assert len(err) == 1 and "000000.label: expected 4194304 bytes" in err[0]
    assert main(["prepare-labels", "--data-root", str(tiny_root / "nowhere")]) == 1
    assert "folder not found" in capsys.readouterr().err
    label = tiny_root / "dataset" / "sequences" / "00" / "voxels" / "000000.label"
    raw = io.read_voxel_label(label, (64, 64, 8))
    raw[0, 0, 0] = 777
    io.write_voxel_label(label, raw)
    args = ["prepare-labels", "--data-root", str(tiny_root), "--grid-size", "64", "64", "8", "--force"]
    assert main(args) == 1
    assert "000000.label: unknown raw label id(s) [777]" in capsys.readouterr().err
    assert main(args + ["--no-strict"]) == 0  # SPEC §1.3: unknown ids become 255
    y = np.load(tiny_root / "dataset" / "labels" / "00" / "000000_1_1.npy")
    assert y[0, 0, 0] == 255


def test_depth_convert_and_sgbm(tiny_root):
    base = tiny_root / "dataset"
    stored = io.read_points(base / "sequences_msnet3d_lidar" / "sequences" / "00" / "000001.bin")
    assert main(["depth", "--data-root", str(tiny_root), "--method", "convert", "--lidar-dir", "converted"]) == 0
    np.testing.assert_array_equal(io.read_points(base / "converted" / "sequences" / "00" / "000001.bin"), stored)
    assert main(["depth", "--data-root", str(tiny_root), "--method", "sgbm", "--depth-dir", "sgbm_depth",
                 "--lidar-dir", "sgbm_lidar", "--max-disparity", "64"]) == 0
    d = io.read_depth(base / "sgbm_depth" / "sequences" / "00" / "000000.npy", (64, 192))
    assert np.isfinite(d).all() and (d > 0).all()
    assert len(io.read_points(base / "sgbm_lidar" / "sequences" / "00" / "000000.bin")) > 1000
    # disparity maps from another estimator convert with the calibration's baseline
    truth = io.read_depth(base / "sequences_msnet3d_depth" / "sequences" / "00" / "000000.npy")
    calib = io.read_calib(base / "sequences" / "00" / "calib.txt")
    bf = calib["P2"][0, 3] - calib["P3"][0, 3]
    io.write_depth(base / "disp" / "sequences" / "00" / "000000.npy", bf / truth)
    assert main(["depth", "--data-root", str(tiny_root), "--method", "convert", "--disparity", "--depth-dir", "disp",
                 "--lidar-dir", "from_disp"]) == 0
    pts = io.read_points(base / "from_disp" / "sequences" / "00" / "000000.bin")
    ref = io.read_points(base / "sequences_msnet3d_lidar" / "sequences" / "00" / "000000.bin")
    np.testing.assert_allclose(pts, ref, rtol=1e-4, atol=1e-3)


def test_interrupted_prepare_labels_leaves_no_partial_file_and_resumes(tiny_root, monkeypatch):
    import sgn.data.labels as labels_mod

    labels = tiny_root / "dataset" / "labels" / "00"
    ref = {p.name: p.read_bytes() for p in labels.iterdir()}
    shutil.rmtree(labels)
    real = labels_mod.downsample_labels
    calls = {"n": 0}

    def interrupt_second(y, factor=2):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(y, factor)

    monkeypatch.setattr(labels_mod, "downsample_labels", interrupt_second)
    args = ["prepare-labels", "--data-root", str(tiny_root), "--grid-size", "64", "64", "8"]
    assert main(args) == 130
    written = sorted(p.name for p in labels.iterdir())
    assert written == ["000000_1_1.npy", "000000_1_2.npy", "000001_1_1.npy"]  # whole files only, no temp files
    monkeypatch.setattr(labels_mod, "downsample_labels", real)
    assert main(args) == 0
    assert {p.name: p.read_bytes() for p in labels.iterdir()} == ref


def test_worker_processes_give_the_same_files(tiny_root):
    base = tiny_root / "dataset"
    labels = base / "labels" / "00"
    ref = {p.name: p.read_bytes() for p in labels.iterdir()}
    shutil.rmtree(labels)
    assert main(["prepare-labels", "--data-root", str(tiny_root), "--grid-size", "64", "64", "8", "--num-workers", "2"]) == 0
    assert {p.name: p.read_bytes() for p in labels.iterdir()} == ref
    assert main(["depth", "--data-root", str(tiny_root), "--method", "convert", "--lidar-dir", "par", "--num-workers", "2"]) == 0
    for f in ("000000", "000001"):
        a = (base / "par" / "sequences" / "00" / f"{f}.bin").read_bytes()
        assert a == (base / "sequences_msnet3d_lidar" / "sequences" / "00" / f"{f}.bin").read_bytes()
    assert main(["depth", "--data-root", str(tiny_root), "--method", "convert", "--num-workers", "0"]) == 1


def test_depth_says_what_it_wrote_and_why_it_skipped_frames(tiny_root, capsys):
    """Synthetic data comes with depth maps and points: a run without --force writes nothing and
    says why, also with --no-progress (which once printed nothing at all)."""
    assert main(["depth", "--data-root", str(tiny_root), "--method", "sgbm", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "0 frame(s) written" in out and "2 skipped: their depth maps and pseudo-lidar exist already" in out
    assert "--force rewrites them" in out
    assert main(["depth", "--data-root", str(tiny_root), "--method", "convert", "--no-progress", "--force"]) == 0
    out = capsys.readouterr().out
    assert "2 frame(s) written" in out and "skipped" not in out


def test_class_weights_of_absent_classes_are_never_negative(tiny_root, capsys, caplog):
    """A class without voxels gets the largest weight of the classes present, not 10 / ln(0.001) < 0
    (which would reward mistakes once pasted into a config for data that has the class)."""
    import yaml

    from sgn.data.classes import class_weights_from_frequencies

    args = ["class-weights", "--config", "sgn_tiny", "--data-root", str(tiny_root), "--set", "data.grid_size=[64, 64, 8]",
            "data.voxel_size=0.8", "data.splits={train: ['00']}", "--no-progress"]
    assert main(args) == 0
    got = yaml.safe_load(capsys.readouterr().out)
    counts = np.array(list(got["frequencies"].values()))
    weights = np.array(got["model"]["class_weights"])
    assert (counts == 0).any() and (counts > 0).any()
    assert (weights > 0).all()
    present = class_weights_from_frequencies(counts[counts > 0])
    np.testing.assert_array_equal(weights[counts > 0], present)
    assert (weights[counts == 0] == present.max()).all()
    assert "motorcyclist" in caplog.text and "largest of the classes present" in caplog.text
