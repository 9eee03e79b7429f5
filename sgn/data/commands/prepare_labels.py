"""``sgn prepare-labels``: voxel ``.label`` / ``.invalid`` -> ``*_1_1.npy`` / ``*_1_2.npy`` (SPEC §12.1).

Files already written are skipped (``--force`` rewrites them); every file is written
atomically, so an interrupted run can simply be started again.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

log = logging.getLogger("sgn.prepare_labels")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--root", required=True, type=Path, help="dataset root (SemanticKITTI: the folder holding dataset/)")
    parser.add_argument("--dataset", choices=["semantickitti", "kitti360"], default="semantickitti")
    parser.add_argument("--sequences", nargs="+", default=None, help="only these sequences (default: all found)")
    parser.add_argument("--grid-size", nargs=3, type=int, default=[256, 256, 32], metavar=("X", "Y", "Z"))
    parser.add_argument("--labels-dir", default=None, help="output folder (default: dataset/labels, or preprocess/labels)")
    parser.add_argument("--strict", action=argparse.BooleanOptionalAction, default=True,
                        help="fail on raw label ids the learning map does not know (default); "
                             "--no-strict maps them to 255 as SPEC §1.3 does")
    parser.add_argument("--force", action="store_true", help="rewrite files that exist")


def find_jobs(root: Path, dataset: str, labels_dir: str | None, sequences: list[str] | None) -> list[tuple[Path, Path, str]]:
    """(voxels folder, output folder, sequence) per sequence with voxel labels."""
    if dataset == "semantickitti":
        base = root / "dataset"
        seq_root = base / "sequences"
        out_root = base / (labels_dir or "labels")
    else:
        seq_root = root / "data_2d_raw"
        out_root = root / (labels_dir or "preprocess/labels")
    if not seq_root.is_dir():
        raise FileNotFoundError(f"{seq_root}: folder not found (expected the {dataset} layout under {root})")
    names = sorted(p.name for p in seq_root.iterdir() if (p / "voxels").is_dir())
    if sequences:
        want = [s.zfill(2) if (dataset == "semantickitti" and s.isdigit()) else s for s in sequences]
        missing = [s for s in want if s not in names]
        if missing:
            raise FileNotFoundError(f"{seq_root}: sequence(s) {', '.join(missing)} not found")
        names = want
    return [(seq_root / n / "voxels", out_root / n, n) for n in names]


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from sgn.data import io
    from sgn.data.classes import get_class_table
    from sgn.data.labels import downsample_labels, labels_from_voxel_files

    table = get_class_table(args.dataset)
    grid = tuple(args.grid_size)
    if any(g % 2 for g in grid):
        raise ValueError(f"--grid-size must be even on every axis, got {grid}")
    half = tuple(g // 2 for g in grid)
    work = []
    for vox, out, seq in find_jobs(args.root, args.dataset, args.labels_dir, args.sequences):
        for label in sorted(vox.glob("*.label")):
            work.append((label, out, seq))
        if args.dataset == "kitti360":  # SSCBench ships _1_1 files; add the missing _1_2 ones
            for p11 in sorted(out.glob("*_1_1.npy")):
                if not (vox / (p11.name[: -len("_1_1.npy")] + ".label")).is_file():
                    work.append((p11, out, seq))
    if not work:
        raise FileNotFoundError(f"{args.root}: no voxel .label files found")
    written = skipped = 0
    for src, out, seq in tqdm(work, unit="file", desc="labels"):
        frame = src.name.split(".")[0] if src.suffix == ".label" else src.name[: -len("_1_1.npy")]
        p11, p12 = out / f"{frame}_1_1.npy", out / f"{frame}_1_2.npy"
        if not args.force and p11.is_file() and p12.is_file():
            skipped += 1
            continue
        if src.suffix == ".label":
            invalid = src.with_suffix(".invalid")
            y1 = labels_from_voxel_files(src, invalid if invalid.is_file() else None, grid, table, strict=args.strict)
            if args.force or not p11.is_file():
                io.write_label_npy(p11, y1, full_resolution=True)
        else:
            y1 = io.read_label_npy(src, grid)
        if args.force or not p12.is_file():
            io.write_label_npy(p12, downsample_labels(y1), full_resolution=False)
        written += 1
    log.info("labels: %d frame(s) written, %d already done", written, skipped)
    return 0
