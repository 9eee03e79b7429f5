"""``sgn predict --images``: your own camera's images (``--images DIR --intrinsics FILE`` with
``--depth DIR`` or ``--right-images DIR --baseline B``; see :mod:`sgn.data.image_folder` and
:mod:`sgn.data.camera`) through the prediction loop of a split (:func:`sgn.engine.inference.predict`).

Writes ``<out>/predictions/<image name>.npy`` (training ids, uint8 ``[X, Y, Z]``) and ``.label``
(raw benchmark ids), ``<out>/renders/<image name>.png`` / ``.html`` and ``<out>/summary.json``
(the camera used, and per image its points and class counts).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from sgn.engine.checkpoint import predictor_from_args
from sgn.engine.common import class_table
from sgn.engine.inference import predict
from sgn.errors import SGNUserError


def add_camera_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of your own camera (``sgn predict``'s second group)."""
    cam = parser.add_argument_group("your own camera (instead of a dataset split)")
    cam.add_argument("--images", default=None, metavar="DIR", help="folder of images (any size), sorted by name")
    cam.add_argument("--intrinsics", default=None, metavar="FILE",
                     help="camera matrix: a 3x3 K or 3x4 P text file, or a KITTI calib.txt (its P2, and its Tr "
                          "as the camera placement)")
    cam.add_argument("--depth", default=None, metavar="DIR",
                     help="depth maps named like the images: .npy in metres or 16-bit .png (see --depth-scale)")
    cam.add_argument("--depth-scale", type=float, default=256.0,
                     help="16-bit PNG depth units per metre (default 256, as KITTI; 1000 for millimetres)")
    cam.add_argument("--right-images", default=None, metavar="DIR",
                     help="right-camera images named like the left ones: depth by SGBM stereo")
    cam.add_argument("--baseline", type=float, default=None,
                     help="stereo baseline in metres (default: from the calib's P2/P3)")
    cam.add_argument("--resize", choices=["auto", "crop", "fit"], default="auto",
                     help="how images meet data.image_size: crop (top-left window), fit (scale to cover, "
                          "centre crop); auto: crop when at most 10%% larger, else fit")
    cam.add_argument("--extrinsics", default=None, metavar="FILE",
                     help="3x4 / 4x4 rigid transform volume frame -> camera (default: the calib's Tr, else "
                          "the SemanticKITTI mounting)")
    cam.add_argument("--camera-height", type=float, default=None,
                     help="SemanticKITTI mounting: metres above the road (default 1.65)")
    cam.add_argument("--camera-pitch", type=float, default=0.0,
                     help="SemanticKITTI mounting: degrees the camera looks down (default 0)")
    cam.add_argument("--poses", default=None, metavar="FILE",
                     help="KITTI poses.txt, one camera pose per image (needed by temporal configs, e.g. SGN-T/L)")




def camera_from_args(args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """``(P, Tr, description)`` of the user's camera from the command line."""
    from sgn.data.camera import KITTI_CAMERA_HEIGHT, mounting, read_extrinsics, read_intrinsics
    from sgn.data.depth import bf_from_calib

    if args.intrinsics is None:
        raise SGNUserError("--images needs --intrinsics FILE (a 3x3 / 3x4 camera matrix or a KITTI calib.txt)")
    P, Tr_calib, P3 = read_intrinsics(args.intrinsics)
    if args.extrinsics and args.camera_height is not None:
        raise SGNUserError("give either --extrinsics or --camera-height (the mounting), not both")
    if args.extrinsics:
        Tr, placement = read_extrinsics(args.extrinsics), f"extrinsics {args.extrinsics}"
    elif args.camera_height is not None or args.camera_pitch or Tr_calib is None:
        h = KITTI_CAMERA_HEIGHT if args.camera_height is None else args.camera_height
        Tr = mounting(h, args.camera_pitch)
        placement = f"SemanticKITTI mounting, {h:g} m above the road, pitched down {args.camera_pitch:g} deg"
    else:
        Tr, placement = Tr_calib, f"Tr of {args.intrinsics}"
    if args.right_images and args.baseline is None:
        if P3 is None:
            raise SGNUserError("--right-images needs --baseline B (metres), or a calib.txt with P2 and P3")
        args.baseline = bf_from_calib(P, P3) / float(P[0, 0])
    return P, Tr, {"placement": placement}


def camera_writer(out: str | Path, cfg: Mapping[str, Any]):
    """The files of one image's prediction: ``<out>/predictions/<name>.npy`` (training ids) and
    ``.label`` (raw benchmark ids)."""
    from sgn.data import io as data_io

    inverse = class_table(cfg["data"]["dataset"]).inverse_lut()

    def write(meta: Mapping[str, Any], labels: np.ndarray) -> tuple[Path, str]:
        stem = Path(out) / "predictions" / meta["name"]
        data_io.save_npy(stem.with_name(stem.name + ".npy"), labels)
        path = stem.with_name(stem.name + ".label")
        data_io.write_voxel_label(path, inverse[labels].astype(np.uint16))
        return path, meta["name"]

    return write


def run(args: argparse.Namespace) -> int:
    """``sgn predict --images ...`` (``args``: sgn predict's, with :func:`add_camera_arguments`)."""
    from sgn.data.image_folder import ImageFolderDataset, list_images
    from sgn.data.io import check_output_path, write_text_atomic
    from sgn.engine.common import command_config
    from sgn.engine.distributed import cleanup_distributed, init_distributed

    if args.data_root is not None:
        raise SGNUserError("--data-root is for dataset splits; --images reads your own folder")
    if args.depth and args.right_images:
        raise SGNUserError("give either --depth DIR or --right-images DIR, not both")
    if not (args.depth or args.right_images):
        raise SGNUserError("--images needs depth: --depth DIR (your estimator's maps) or --right-images DIR "
                           "--baseline B (stereo)")
    if args.baseline is not None and not args.right_images:
        raise SGNUserError("--baseline is the stereo baseline of --right-images; --depth maps need none")
    if args.baseline is not None and not args.baseline > 0:
        raise SGNUserError(f"--baseline must be > 0 (the distance between the cameras in metres), got {args.baseline:g}")
    if not args.depth_scale > 0:
        raise SGNUserError(f"--depth-scale must be > 0 (16-bit PNG units per metre), got {args.depth_scale:g}")
    list_images(args.images)  # "image folder not found", not the data root's message
    check_output_path(args.out, folder=True)
    cfg = command_config(args.config, args.overrides, data_root=args.images)
    P, Tr, cam_info = camera_from_args(args)
    dataset = ImageFolderDataset(args.images, cfg["data"], P, Tr, depth=args.depth, right_images=args.right_images,
                                 baseline=args.baseline, depth_scale=args.depth_scale, resize=args.resize,
                                 poses=args.poses)
    info = init_distributed(args.device)
    try:
        predictor = predictor_from_args(cfg, args, info.device)
        written = predict(predictor, cfg, dataset, info, camera_writer(args.out, cfg), Path(args.out) / "renders",
                          args.render, args.html, not args.no_progress, args.num_workers)
    finally:
        cleanup_distributed()
    table = class_table(cfg["data"]["dataset"])
    rows = []
    for path, name, img in zip(written, dataset.names, dataset.image_files):
        labels = np.load(path.with_suffix(".npy"))
        counts = np.bincount(labels.reshape(-1), minlength=table.num_classes)
        rows.append({"image": str(img), "prediction": str(path.with_suffix(".npy")), "label": str(path),
                     "occupied": int(counts[1:].sum()),
                     "classes": {table.names[k]: int(c) for k, c in enumerate(counts) if k > 0 and c > 0}})
    scale, x0, y0 = dataset.fit
    summary = {"config": cfg.get("name"), "checkpoint": str(args.checkpoint), "images": len(written),
               "camera": {"P_image": P.tolist(), "P_model": dataset.P_fit.tolist(), "Tr": Tr.tolist(),
                          "image_size": list(dataset.source_hw), "model_input": list(dataset.image_size),
                          "resize_scale": scale, "crop_offset": [x0, y0], **cam_info},
               "depth": ("depth maps " + str(args.depth)) if args.depth else
                        f"SGBM stereo, right images {args.right_images}, baseline {args.baseline:g} m",
               "warnings": dataset.warnings, "predictions": rows}
    write_text_atomic(Path(args.out) / "summary.json", json.dumps(summary, indent=2) + "\n")
    grid = "x".join(str(g) for g in cfg["data"]["grid_size"])
    print(f"camera: {cam_info['placement']}; images {dataset.source_hw[0]}x{dataset.source_hw[1]} -> "
          f"{dataset.image_size[0]}x{dataset.image_size[1]} (scale {scale:.3g}, crop at x={x0}, y={y0})")
    width = max(len(n) for n in dataset.names)
    for row, name in zip(rows, dataset.names):
        top = ", ".join(f"{k} {v}" for k, v in sorted(row["classes"].items(), key=lambda kv: -kv[1])[:3])
        print(f"  {name:<{width}}  {row['occupied']:>8} occupied voxels of {grid}  ({top})")
    print(f"wrote {len(written)} predictions under {Path(args.out) / 'predictions'} (.npy training ids, "
          f".label benchmark ids) and {Path(args.out) / 'summary.json'}")
    if args.render or args.html:
        print(f"renders in {Path(args.out) / 'renders'}")
    return 0


