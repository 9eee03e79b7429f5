"""``sgn depth``: stereo depth maps and pseudo-lidar point clouds (SPEC §6.1).

``--method sgbm`` computes depth from the rectified colour pair with OpenCV's
StereoSGBM and writes the depth maps; ``--method convert`` takes the depth maps
already in the depth folder (MobileStereoNet or any other estimator; ``--disparity``
if they hold disparities). Both then back-project every depth map into the
pseudo-lidar folder. Existing outputs are skipped unless ``--force``.

``--dataset nyuv2`` (``--method convert`` only): ``<data-root>/<depth-dir>/NYUtrain|NYUtest/<name>.npy``
(metres) or ``.png`` (NYU encoding), e.g. Depth Anything's maps, are back-projected with the NYU
intrinsics (scaled to the map's size) and each frame's pose and voxel origin into
``<data-root>/<lidar-dir = pseudo_lidar>/<split>/<name>.bin`` (the volume frame; set ``data.lidar_dir``).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

from sgn.data.commands.parallel import map_with_progress, select_sequences
from sgn.errors import InputError
from sgn.options import add_data_root, add_no_progress, add_num_workers, require

log = logging.getLogger("sgn.depth")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_data_root(parser, "dataset root (SemanticKITTI: the folder holding dataset/)", required=True, type=Path)
    parser.add_argument("--dataset", choices=["semantickitti", "kitti360", "nyuv2"], default="semantickitti")
    parser.add_argument("--method", choices=["sgbm", "convert"], default="sgbm")
    parser.add_argument("--sequences", nargs="+", default=None, help="only these sequences (default: all found)")
    parser.add_argument("--depth-dir", default=None, help="depth folder (default: the dataset's msnet3d depth folder)")
    parser.add_argument("--lidar-dir", default=None, help="pseudo-lidar folder (default: the dataset's)")
    parser.add_argument("--disparity", action="store_true", help="convert: the .npy maps hold disparities, not depth")
    parser.add_argument("--bf", type=float, default=None, help="baseline x focal (default: from calib / SPEC §6.1)")
    parser.add_argument("--max-disparity", type=int, default=192)
    parser.add_argument("--max-z", type=float, default=80.0, help="keep points with z < MAX_Z (SPEC §6.1)")
    parser.add_argument("--force", action="store_true", help="rewrite files that exist")
    add_num_workers(parser, 1, "frames processed in parallel (processes; default 1)")
    add_no_progress(parser)


def sequence_jobs(args: argparse.Namespace) -> list[dict]:
    """Per sequence: image folders, depth / lidar folders (the dataset's layout), P2, Tr, bf."""
    from sgn.data import io
    from sgn.data.depth import KITTI360_BF, bf_from_calib
    from sgn.data.layout import layout_class

    tree = layout_class(args.dataset)(args.data_root, args.depth_dir, args.lidar_dir)
    seq_root = tree.sequences_dir()
    if not seq_root.is_dir():
        raise FileNotFoundError(f"{seq_root}: folder not found (expected the {args.dataset} layout under "
                                f"{args.data_root})")
    names = select_sequences(seq_root, sorted(p.name for p in seq_root.iterdir() if p.is_dir()), args.sequences,
                             args.dataset)
    jobs = []
    for seq in names:
        calib_path = tree.calib_path(seq)
        if calib_path is not None:
            calib = io.read_calib(calib_path, required=("P2", "P3", "Tr"))
            P2, Tr, bf = calib["P2"], calib["Tr"], bf_from_calib(calib["P2"], calib["P3"])
        else:
            from sgn.data.kitti360 import KITTI360_K, KITTI360_TR

            P2 = np.zeros((3, 4))
            P2[:, :3] = KITTI360_K
            Tr, bf = KITTI360_TR, KITTI360_BF
        jobs.append({"seq": seq, "left": tree.image_dir(seq), "right": tree.right_image_dir(seq),
                     "depth_dir": tree.depth_folder(seq), "lidar_dir": tree.points_folder(seq),
                     "P2": P2, "Tr": Tr, "bf": args.bf if args.bf is not None else bf})
    return jobs


def _frame_name(stem: str) -> str:
    return f"{int(stem):06d}" if stem.isdigit() else stem


def _left_image(folder: Path, stem: str) -> Path:
    """The left image a depth map belongs to (its size must be the map's)."""
    names = [f"{stem}.png"] + ([f"{int(stem):010d}.png", f"{int(stem):06d}.png"] if stem.isdigit() else [])
    for name in names:
        if (folder / name).is_file():
            return folder / name
    raise FileNotFoundError(f"{folder / names[0]}: left image of depth map {stem}.npy not found "
                            "(needed to check the map's size)")


def _one_frame(item: tuple[dict, Path, dict]) -> int:
    """Depth (SGBM) and pseudo-lidar of one frame; 1 if written, 0 if already done."""
    from sgn.data import io
    from sgn.data.depth import depth_to_points, disparity_to_depth, sgbm_depth

    job, src, opt = item
    frame = _frame_name(src.stem)
    dpath = job["depth_dir"] / f"{frame}.npy"
    lpath = job["lidar_dir"] / f"{frame}.bin"
    if opt["method"] == "sgbm":
        if not opt["force"] and dpath.is_file() and lpath.is_file():
            return 0
        right = job["right"] / src.name
        if not right.is_file():
            raise FileNotFoundError(f"{right}: right image of {src} not found")
        depth = sgbm_depth(io.read_image(src), io.read_image(right), job["bf"], opt["max_disparity"])
        io.write_depth(dpath, depth)
    else:
        if not opt["force"] and lpath.is_file():
            return 0
        image = _left_image(job["left"], src.stem)
        depth = io.read_depth(src, io.read_image(image).shape)
        if opt["disparity"]:
            depth = disparity_to_depth(depth, job["bf"])
    io.write_points(lpath, depth_to_points(depth, job["P2"], job["Tr"], opt["max_z"]))
    return 1


def _one_nyu_frame(item: tuple[Path, Path, Path, bool]) -> int:
    """Volume-frame points of one NYU depth map; 1 if written."""
    from sgn.data import io
    from sgn.data.nyu_io import nyu_intrinsics, read_depth_map, read_sscnet_header
    from sgn.data.nyuv2 import backproject_depth, volume_to_camera

    src, bin_path, out, force = item
    if not force and out.is_file():
        return 0
    if not bin_path.is_file():
        raise FileNotFoundError(f"{bin_path}: the .bin of depth map {src} not found (it holds the pose and origin)")
    depth = read_depth_map(src)
    origin, pose = read_sscnet_header(bin_path)
    io.write_points(out, backproject_depth(depth, nyu_intrinsics(depth.shape), volume_to_camera(origin, pose)))
    return 1


def run_nyu(args: argparse.Namespace) -> int:
    from sgn.data.layout import NYUv2Layout

    if args.method != "convert":
        raise InputError("--dataset nyuv2 has no stereo pair: use --method convert with --depth-dir (your depth maps)")
    if not args.depth_dir:
        raise InputError("--dataset nyuv2 --method convert needs --depth-dir (the folder of NAME.npy / NAME.png maps)")
    lidar = args.lidar_dir or "pseudo_lidar"
    tree = NYUv2Layout(args.data_root, args.depth_dir, lidar)
    work = []
    for split in sorted({s for names in NYUv2Layout.splits.values() for s in names}):
        folder = tree.depth_folder(split)
        if not folder.is_dir():
            log.warning("skipping %s: %s not found", split, folder)
            continue
        maps = {p.stem: p for p in sorted(folder.glob("*.png"))}
        maps.update({p.stem: p for p in sorted(folder.glob("*.npy"))})  # .npy wins over a .png of the same name
        work.extend((p, tree.voxel_path(split, name), tree.points_path(split, name), args.force)
                    for name, p in sorted(maps.items()))
    if not work:
        raise FileNotFoundError(f"{args.data_root / args.depth_dir}: no NYUtrain/ or NYUtest/ depth maps (.npy / .png) found")
    done = sum(map_with_progress(_one_nyu_frame, work, args.num_workers, desc="depth (convert)",
                                 progress=not args.no_progress))
    print(summary(done, len(work) - done, tree.root / lidar, "their points"))
    return 0


def summary(done: int, skipped: int, where: Path | str, existing: str) -> str:
    """The line a depth run ends with: what it wrote, and why it left the other frames alone."""
    line = f"depth: {done} frame(s) written under {where}"
    if skipped:
        line += (f"; {skipped} skipped: {existing} exist already (from an earlier run, or `sgn make-synthetic`); "
                 "--force rewrites them")
    return line


def run(args: argparse.Namespace) -> int:
    require(args, "data_root", "--data-root", "the dataset root whose depth and pseudo-lidar to write")
    if args.dataset == "nyuv2":
        return run_nyu(args)
    work = []
    for job in sequence_jobs(args):
        folder = job["left"] if args.method == "sgbm" else job["depth_dir"]
        if not folder.is_dir():
            what = "left image folder" if args.method == "sgbm" else "depth folder (run --method sgbm, or point --depth-dir at your maps)"
            if args.sequences:  # asked for by name: an error
                raise FileNotFoundError(f"{folder}: {what} not found")
            log.warning("skipping sequence %s: %s not found", job["seq"], folder)
            continue
        work.extend((job, s) for s in sorted(folder.glob("*.png" if args.method == "sgbm" else "*.npy")))
    if not work:
        raise FileNotFoundError(f"{args.data_root}: no input frames found for --method {args.method}")
    options = {"method": args.method, "force": args.force, "disparity": args.disparity,
               "max_disparity": args.max_disparity, "max_z": args.max_z}
    results = map_with_progress(_one_frame, [(job, src, options) for job, src in work], args.num_workers,
                                desc=f"depth ({args.method})", progress=not args.no_progress)
    done = sum(results)
    existing = "their depth maps and pseudo-lidar" if args.method == "sgbm" else "their pseudo-lidar files"
    print(summary(done, len(work) - done, args.data_root, existing))
    return 0
