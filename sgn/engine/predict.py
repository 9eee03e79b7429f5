"""``sgn predict``: benchmark ``.label`` files (and optional renders) from a checkpoint, for a
dataset split or (``--images``, :mod:`sgn.engine.predict_camera`) for your own camera's images.

The model comes from :func:`sgn.engine.checkpoint.load_predictor` (the one place that turns a
model file into a predictor) and runs in :func:`sgn.engine.inference.predict`.

**A split** (default): writes ``<out>/sequences/XX/predictions/NNNNNN.label``: the argmax class of every voxel
mapped through the inverse learning map to raw benchmark ids, ``uint16``, C-order
``(x, y, z)`` (SPEC §11). ``--render`` adds ``<out>/renders/XX_NNNNNN.png`` with the
prediction next to the ground truth when the split has labels; ``--html`` the 3D viewer.

**Your own camera**: see :mod:`sgn.engine.predict_camera`.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from sgn.engine.checkpoint import Predictor, add_model_arguments, predictor_from_args
from sgn.engine.common import class_table
from sgn.engine.distributed import DistInfo
from sgn.engine.inference import predict
from sgn.options import add_data_root, add_device, add_no_progress, add_num_workers, check_num_workers

log = logging.getLogger(__name__)


def prediction_path(out: str | Path, sequence: str, frame_id: str) -> Path:
    """``<out>/sequences/<sequence>/predictions/<frame_id>.label`` (the benchmark's submission layout)."""
    return Path(out) / "sequences" / sequence / "predictions" / f"{frame_id}.label"


def predict_split(predictor: Predictor, cfg: Mapping[str, Any], dataset, out: str | Path, info: DistInfo,
                  render: int = 0, html: int = 0, progress: bool = True, num_workers: int = 0) -> list[Path]:
    """Write this process's share of a split's predictions as benchmark ``.label`` files (raw
    ids, through the class table's inverse map); ``render`` / ``html`` = how many PNGs / 3D
    viewer pages (-1: all) under ``<out>/renders``."""
    from sgn.data import io as data_io

    inverse = class_table(cfg["data"]["dataset"]).inverse_lut()

    def write(meta: Mapping[str, Any], labels: np.ndarray) -> tuple[Path, str]:
        path = prediction_path(out, meta["sequence"], meta["frame_id"])
        data_io.write_voxel_label(path, inverse[labels].astype(np.uint16))
        return path, f"{meta['sequence']}_{meta['frame_id']}"

    return predict(predictor, cfg, dataset, info, write, Path(out) / "renders", render, html, progress, num_workers)


# ------------------------------------------------------------------------- command line

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="YAML config (a path or a packaged name)")
    add_model_arguments(parser)
    parser.add_argument("--out", required=True, help="output folder (benchmark submission layout)")
    add_data_root(parser)
    parser.add_argument("--split", default=None,
                        help="split to predict (default: test, the benchmark's; val: the held-out frames with labels)")
    parser.add_argument("--render", nargs="?", type=int, const=-1, default=0, metavar="N",
                        help="also write PNG renders (of the first N samples; all without N)")
    parser.add_argument("--html", nargs="?", type=int, const=-1, default=0, metavar="N",
                        help="also write the interactive 3D viewer (HTML) of the first N samples (all without N)")
    add_device(parser, "auto")
    add_num_workers(parser, 2, "data-loader worker processes (default 2)")
    parser.add_argument("--set", dest="overrides", nargs="+", default=[], metavar="KEY=VALUE",
                        help="override config values")
    add_no_progress(parser)
    from sgn.engine.predict_camera import add_camera_arguments

    add_camera_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from sgn.data import build_dataset
    from sgn.data.io import check_output_path
    from sgn.engine.common import command_config
    from sgn.engine.distributed import barrier, cleanup_distributed, init_distributed
    from sgn.errors import SGNUserError

    check_num_workers(args.num_workers)
    for flag in ("render", "html"):
        if getattr(args, flag) < -1:
            raise SGNUserError(f"--{flag} N must be at least 0 (or given without N for all), got {getattr(args, flag)}")
    if args.images is not None:
        from sgn.engine import predict_camera

        return predict_camera.run(args)
    own = [f"--{k.replace('_', '-')}" for k in ("intrinsics", "depth", "right_images", "extrinsics", "poses")
           if getattr(args, k) is not None]
    if own:
        raise SGNUserError(f"{own[0]} is for your own images: add --images DIR")
    check_output_path(args.out, folder=True)
    cfg = command_config(args.config, args.overrides, args.data_root)
    info = init_distributed(args.device)
    try:
        predictor = predictor_from_args(cfg, args, info.device)
        try:
            dataset = build_dataset(cfg["data"], args.split or "test")
        except FileNotFoundError as exc:
            if args.split is not None:
                raise
            # a tree with train and val sequences only (synthetic data, a subset): say what was asked for
            raise FileNotFoundError(f"{exc}; without --split, sgn predict predicts the test split (the "
                                    "benchmark's); --split val predicts the held-out frames with labels") from None
        written = predict_split(predictor, cfg, dataset, args.out, info, render=args.render, html=args.html,
                                progress=not args.no_progress, num_workers=args.num_workers)
        barrier(info)
    finally:
        cleanup_distributed()
    if info.is_main:
        n = len(dataset) if info.distributed else len(written)
        print(f"wrote {n} prediction files under {Path(args.out) / 'sequences'}")
        if args.render or args.html:
            print(f"renders in {Path(args.out) / 'renders'}")
    return 0
