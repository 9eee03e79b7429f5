"""``sgn eval``: SSC metrics of a checkpoint, or of ``.label`` predictions already on disk.

With ``--checkpoint`` the model predicts every sample of the split (sharded over
``torchrun`` processes; the integer confusion matrices are summed across them).
With ``--predictions P`` no model runs: ``P/sequences/XX/predictions/NNNNNN.label``
(raw benchmark ids, as ``sgn predict`` writes and the benchmark expects) is read for
every ground-truth frame of the split and mapped back through the learning map, as
the official SemanticKITTI evaluation does. Both print the per-class table at the
12.8 / 25.6 / 51.2 m ranges and write JSON with ``iou``, ``precision``, ``recall``,
``miou``, ``per_class_iou`` (fractions, 51.2 m) and ``confusion`` (voxel counts) at the top
level and every range under ``ranges``; ``--plots DIR`` draws the per-class IoU and the
confusion matrix (:mod:`sgn.engine.plots`).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch

from sgn.engine.checkpoint import add_package_arguments, check_model_options, load_predictor
from sgn.engine.inference import eval_ranges, evaluate_model
from sgn.errors import SGNUserError
from sgn.metrics import SSCMetric, format_table
from sgn.options import add_alias, add_data_root, add_device, add_json, add_no_progress, add_num_workers, check_num_workers

log = logging.getLogger(__name__)


def evaluate_predictions(pred_root: str | Path, data_cfg: Mapping[str, Any], split: str,
                         progress: bool = True) -> dict[str, Any]:
    """Metrics of benchmark ``.label`` files under ``pred_root`` against the split's ground truth.

    The ground truth is what the official evaluation reads, ``voxels/*.label`` and
    ``.invalid``, where those files exist; the prepared ``*_1_1.npy`` only where not.
    """
    from sgn.data import build_dataset
    from sgn.data import io as data_io
    from sgn.data.classes import IGNORE_INDEX
    from sgn.engine.common import check_label_size

    pred_root = Path(pred_root)
    if not pred_root.is_dir():
        raise FileNotFoundError(f"predictions folder not found: {pred_root}")
    dataset = build_dataset(dict(data_cfg), split)
    if not dataset.with_labels:
        raise SGNUserError(f"split {split!r} has no labels to evaluate against")
    table = dataset.classes
    lut = table.learning_lut().astype(np.int64)
    known = np.zeros(65536, dtype=bool)
    known[table.known_raw_ids()] = True
    grid = dataset.grid_size
    paths = [pred_root / "sequences" / seq / "predictions" / f"{fid}.label" for seq, fid in dataset.samples]
    missing = [p for p in paths if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"{len(missing)} of {len(paths)} prediction files missing, e.g. {missing[0]}")
    metric = SSCMetric(table.num_classes, table.names, grid_size=grid, voxel_size=dataset.voxel_size,
                       ranges=eval_ranges(data_cfg))
    items = list(zip(dataset.samples, paths))
    if progress:
        from tqdm import tqdm
        items = tqdm(items, desc="evaluate", dynamic_ncols=True, leave=False)
    for (seq, fid), path in items:
        check_label_size(path, grid, "pass --config C whose data.grid_size the predictions were made on")
        raw = data_io.read_voxel_label(path, grid).astype(np.int64)
        if not known[raw].all():
            bad = np.unique(raw[~known[raw]])[:5].tolist()
            raise SGNUserError(f"{path}: raw label ids {bad} are not in the {table.dataset} learning map")
        pred = lut[raw]
        # Raw ids the learning map sends to "unlabeled" count as empty, as in the official evaluation.
        pred[pred == IGNORE_INDEX] = 0
        gt = dataset.load_official_targets(seq, fid)
        metric.update(torch.from_numpy(pred), torch.from_numpy(gt.astype(np.int64)))
    return metric.compute()


def write_metrics(path: str | Path, metrics: Mapping[str, Any], **info: Any) -> Path:
    path = Path(path)
    from sgn.data.io import write_text_atomic
    write_text_atomic(path, json.dumps({**metrics, **info}, indent=2) + "\n")
    return path


# ------------------------------------------------------------------------- command line

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None, help="YAML config (needed with --checkpoint)")
    parser.add_argument("--checkpoint", default=None, help="model checkpoint to evaluate")
    add_package_arguments(parser, parser)
    parser.add_argument("--predictions", default=None, metavar="P",
                        help="evaluate P/sequences/XX/predictions/NNNNNN.label instead of a model")
    add_data_root(parser)
    parser.add_argument("--dataset", default="semantickitti", choices=["semantickitti", "kitti360", "nyuv2"],
                        help="dataset layout for --predictions without --config")
    parser.add_argument("--split", default="val", help="split to evaluate (default: val)")
    add_json(parser, "the metrics")
    parser.add_argument("--plots", default=None, metavar="DIR",
                        help="also write DIR/per_class_iou.png (a bar per class and range) and DIR/confusion.png "
                             "(the confusion matrix of the largest range)")
    add_alias(parser, "--out", "--json", "json")
    add_device(parser, "auto")
    parser.add_argument("--batch-size", type=int, default=1)
    add_num_workers(parser, 2, "data-loader worker processes (default 2)")
    parser.add_argument("--set", dest="overrides", nargs="+", default=[], metavar="KEY=VALUE",
                        help="override config values")
    add_no_progress(parser)


def run(args: argparse.Namespace) -> int:
    from sgn.engine.common import command_config
    from sgn.engine.distributed import cleanup_distributed, init_distributed

    from sgn.data.io import check_output_path

    given = [name for name in ("checkpoint", "model", "predictions") if getattr(args, name) is not None]
    if len(given) != 1:
        raise SGNUserError("give one of --checkpoint or --model (with --config), or --predictions")
    model_file = args.checkpoint or args.model
    sha256 = check_model_options(args.checkpoint, args.model, args.model_sha256)
    if args.batch_size < 1:
        raise SGNUserError(f"--batch-size must be at least 1, got {args.batch_size}")
    check_num_workers(args.num_workers)
    if args.json:
        check_output_path(args.json)
    if args.plots:
        check_output_path(args.plots, folder=True)
    if args.predictions is not None:
        if args.config:
            cfg = command_config(args.config, args.overrides, args.data_root, sections=("data",))
            data_cfg = cfg["data"]
        else:
            if args.data_root is None:
                raise SGNUserError("--predictions needs --data-root (or a --config naming data.root)")
            if not Path(args.data_root).exists():
                raise FileNotFoundError(f"data root not found: {args.data_root}")
            data_cfg = {"dataset": args.dataset, "root": args.data_root}
        metrics = evaluate_predictions(args.predictions, data_cfg, args.split, progress=not args.no_progress)
        source = {"predictions": str(args.predictions)}
        title = f"{args.predictions} on {args.split}"
        is_main = True
    else:
        if not args.config:
            raise SGNUserError(f"--{given[0]} needs --config")
        cfg = command_config(args.config, args.overrides, args.data_root)
        from sgn.data import build_dataset

        info = init_distributed(args.device)
        try:
            model = load_predictor(cfg, model_file, info.device, sha256=sha256)
            dataset = build_dataset(cfg["data"], args.split)
            metrics = evaluate_model(model, cfg, dataset, info, progress=not args.no_progress,
                                     num_workers=args.num_workers, batch_size=args.batch_size)
        finally:
            cleanup_distributed()
        source = {given[0]: str(model_file), "config": cfg.get("name")}
        title = f"{cfg.get('name')} ({model_file}) on {args.split}"
        is_main = info.is_main
    if is_main:
        print(format_table(metrics, title=title))
        if args.json:
            path = write_metrics(args.json, metrics, split=args.split, **source)
            print(f"wrote {path}")
        if args.plots:
            from sgn.engine.plots import plot_evaluation

            for path in plot_evaluation(metrics, args.plots, title):
                print(f"wrote {path}")
    return 0
