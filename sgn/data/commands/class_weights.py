"""``sgn class-weights``: per-class voxel counts of a split's labels and the CE weights they give.

The weights are SPEC §1.5's ``round(10 / ln(f + 0.001), 3)`` of the counts ``f`` of the 1:1
training labels (255 excluded), as the class tables' weights derive from their frequencies; a
class without voxels (where the formula is negative) gets the largest weight of the classes
present. The output is YAML: ``frequencies`` and ``model.class_weights`` ready to paste into a
config.
"""

from __future__ import annotations

import argparse
import logging
from typing import Any, Mapping

import numpy as np

from sgn.data.classes import IGNORE_INDEX
from sgn.errors import InputError

log = logging.getLogger("sgn.class_weights")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from sgn.options import add_data_root, add_no_progress

    parser.add_argument("--config", required=True, help="config whose data section names the dataset")
    add_data_root(parser)
    parser.add_argument("--split", default="train", help="split whose labels are counted (default: train)")
    parser.add_argument("--set", dest="overrides", nargs="+", default=[], metavar="KEY=VALUE",
                        help="override config values")
    parser.add_argument("--out", default=None, metavar="OUT.yaml", help="also write the YAML here")
    add_no_progress(parser)


def class_frequencies(data_cfg: Mapping[str, Any], split: str = "train", progress: bool = True) -> np.ndarray:
    """``[K]`` int64 voxel counts per class of the split's 1:1 labels (255 excluded)."""
    from sgn.data import build_dataset

    ds = build_dataset(dict(data_cfg), split)
    K = ds.classes.num_classes
    counts = np.zeros(K, dtype=np.int64)
    items = ds.samples
    if progress:
        from tqdm import tqdm
        items = tqdm(items, desc="labels", unit="frame", dynamic_ncols=True, leave=False)
    for seq, frame in items:
        y = ds.load_targets(seq, frame)[0].reshape(-1)
        counts += np.bincount(y[y != IGNORE_INDEX], minlength=K)[:K]
    return counts


def run(args: argparse.Namespace) -> int:
    import yaml

    from sgn.configs import load_config
    from sgn.data.classes import class_weights_from_frequencies, get_class_table
    from sgn.data.io import check_output_path, write_text_atomic

    if args.out:
        check_output_path(args.out)
    cfg = load_config(args.config, args.overrides)
    data = dict(cfg.get("data") or {})
    if args.data_root:
        data["root"] = args.data_root
    counts = class_frequencies(data, args.split, progress=not args.no_progress)
    names = get_class_table(data["dataset"]).names
    if not counts.any():
        raise InputError(f"split {args.split!r} of {data.get('root')} has no labelled voxel to count")
    weights = class_weights_from_frequencies(counts)
    absent = [n for n, c in zip(names, counts) if c == 0]
    if absent:
        # 10 / ln(0 + 0.001) < 0 would reward mistakes on data that has the class: the rarest
        # class present's weight instead (rarer still), which changes nothing on this split
        weights[counts == 0] = weights[counts > 0].max()
        log.warning("no %s voxels in split %s: their weights are the largest of the classes present (%.3f)",
                    ", ".join(absent), args.split, weights[counts > 0].max())
    text = yaml.safe_dump({"dataset": data["dataset"], "split": args.split,
                           "frequencies": {n: int(c) for n, c in zip(names, counts)},
                           "model": {"class_weights": [float(w) for w in weights]}}, sort_keys=False)
    print(text, end="")
    if args.out:
        write_text_atomic(args.out, text)
    return 0
