"""``sgn make-synthetic``: write a synthetic dataset in the SemanticKITTI layout (or, with
``--dataset nyuv2``, synthetic rooms in the NYUv2 SSC layout: ``OUT/NYUtrain``, ``OUT/NYUtest``)."""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

from sgn.errors import InputError
from sgn.options import add_no_progress

log = logging.getLogger("sgn.make_synthetic")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="output root (the dataset goes to OUT/dataset)")
    parser.add_argument("--dataset", choices=["semantickitti", "nyuv2"], default="semantickitti",
                        help="nyuv2: indoor rooms as OUT/NYUtrain (--frames) and OUT/NYUtest (--test-frames)")
    parser.add_argument("--test-frames", type=int, default=None,
                        help="nyuv2: frames of NYUtest (default: a quarter of --frames, at least 1)")
    parser.add_argument("--sequences", nargs="+", default=["00", "08"],
                        help="sequence ids (official splits: 00-07, 09-10 train, 08 val, 11-21 test without labels)")
    parser.add_argument("--frames", type=int, default=20, help="frames per sequence (a keyframe every --keyframe-every)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--preset", choices=["tiny", "small", "full", "demo"], default="small",
                        help="tiny: 64x64x8 grid, 64x192 images (the tests, demo --quick); small (default): "
                             "128x128x16, 96x320 (sgn_tiny, sgn_tiny_single); full: 256x256x32, 376x1241 (SGN-S/T/L); "
                             "demo: 64x64x8, 128x416, the 8 classes of sgn demo's streets (not for nyuv2); "
                             "OUT/synthetic.yaml holds the matching data: section")
    parser.add_argument("--keyframe-every", type=int, default=None, help="override the preset (default 5)")
    parser.add_argument("--force", action="store_true",
                        help="replace sequences that already exist under OUT (their old files are deleted); "
                             "without it, sequences the same command wrote before are skipped (resume)")
    add_no_progress(parser)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from sgn.data.io import check_output_path
    from sgn.data.synthetic import check_sequence_name, make_synthetic_dataset

    if args.frames < 1:
        raise InputError(f"--frames must be >= 1, got {args.frames}")
    if args.dataset == "nyuv2":
        return run_nyu(args)
    overrides = {}
    if args.keyframe_every is not None:
        if args.keyframe_every < 1:
            raise InputError(f"--keyframe-every must be >= 1, got {args.keyframe_every}")
        overrides["keyframe_every"] = args.keyframe_every
    seqs = [s.zfill(2) if s.isdigit() else s for s in args.sequences]
    for seq in seqs:
        check_sequence_name(seq)
    if len(set(seqs)) != len(seqs):
        raise InputError(f"--sequences names a sequence twice: {' '.join(args.sequences)}")
    check_output_path(args.out, folder=True)
    t0 = time.perf_counter()
    with tqdm(total=len(seqs) * args.frames, unit="frame", desc="synthetic", disable=args.no_progress) as bar:
        make_synthetic_dataset(args.out, seqs, args.frames, args.seed, args.preset, progress=bar.update,
                               overwrite=args.force, **overrides)
    dt = time.perf_counter() - t0
    log.info("wrote %d sequence(s) x %d frames to %s in %.1f s (%.2f s/frame); data config: %s",
             len(seqs), args.frames, args.out / "dataset", dt, dt / (len(seqs) * args.frames), args.out / "synthetic.yaml")
    return 0


def run_nyu(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from sgn.data.io import check_output_path

    from sgn.data.synthetic_nyu import make_synthetic_nyu

    test = args.test_frames if args.test_frames is not None else max(1, args.frames // 4)
    if test < 0:
        raise InputError(f"--test-frames must be >= 0, got {test}")
    check_output_path(args.out, folder=True)
    t0 = time.perf_counter()
    counts = {"train": args.frames, "test": test}
    with tqdm(total=args.frames + test, unit="frame", desc="synthetic rooms", disable=args.no_progress) as bar:
        make_synthetic_nyu(args.out, counts, args.seed, args.preset, progress=bar.update)
    dt = time.perf_counter() - t0
    log.info("wrote %d + %d rooms to %s/NYUtrain, NYUtest in %.1f s; data config: %s", args.frames, test, args.out,
             dt, args.out / "synthetic_nyu.yaml")
    return 0
