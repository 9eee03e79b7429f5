"""``sgn predict``: benchmark ``.label`` files (and optional PNG renders) from a checkpoint.

Writes ``<out>/sequences/XX/predictions/NNNNNN.label``: the argmax class of every voxel
mapped through the inverse learning map to raw benchmark ids, ``uint16``, C-order
``(x, y, z)`` (SPEC §11). ``--render`` adds ``<out>/renders/XX_NNNNNN.png`` with the
prediction next to the ground truth when the split has labels.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch

from sgn.engine.common import class_table, to_device
from sgn.engine.distributed import DistInfo, ShardedSampler

log = logging.getLogger(__name__)


def prediction_path(out: str | Path, sequence: str, frame_id: str) -> Path:
    return Path(out) / "sequences" / sequence / "predictions" / f"{frame_id}.label"


@torch.no_grad()
def predict(model: torch.nn.Module, cfg: Mapping[str, Any], dataset, out: str | Path, info: DistInfo,
            render: int = 0, progress: bool = True, num_workers: int = 0) -> list[Path]:
    """Write this process's share of the split's predictions; ``render`` = how many PNGs (-1: all)."""
    from torch.utils.data import DataLoader

    from sgn.data import collate
    from sgn.data import io as data_io
    from sgn.data.dataset import loader_batches
    from sgn.engine.render import render_volumes

    table = class_table(cfg["data"]["dataset"])
    inverse = torch.from_numpy(table.inverse_lut().astype(np.int64))
    model.eval()
    sampler = ShardedSampler(len(dataset), info.rank, info.world_size, shuffle=False, pad=False)
    loader = DataLoader(dataset, batch_size=1, sampler=sampler, num_workers=num_workers, collate_fn=collate)
    it = loader_batches(loader)
    if progress and info.is_main:
        from tqdm import tqdm
        it = tqdm(it, total=len(loader), desc="predict", dynamic_ncols=True, leave=False)
    written: list[Path] = []
    rendered = 0
    for batch in it:
        batch = to_device(batch, info.device)
        pred = model(batch)["ssc_logits"].argmax(1).cpu()
        for b, meta in enumerate(batch["meta"]):
            path = prediction_path(out, meta["sequence"], meta["frame_id"])
            data_io.write_voxel_label(path, inverse[pred[b]].numpy().astype(np.uint16))
            written.append(path)
            if render < 0 or rendered < render:
                volumes = [("prediction", pred[b].numpy())]
                if "target_1_1" in batch:
                    volumes.append(("ground truth", batch["target_1_1"][b].cpu().numpy()))
                png = Path(out) / "renders" / f"{meta['sequence']}_{meta['frame_id']}.png"
                render_volumes(volumes, table.colors, table.names, png)
                rendered += 1
    return written


# ------------------------------------------------------------------------- command line

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="YAML config")
    parser.add_argument("--checkpoint", required=True, help="model checkpoint")
    parser.add_argument("--out", required=True, help="output folder (benchmark submission layout)")
    parser.add_argument("--data-root", default=None, help="dataset root (overrides data.root)")
    parser.add_argument("--split", default="test", help="split to predict (default: test)")
    parser.add_argument("--render", nargs="?", type=int, const=-1, default=0, metavar="N",
                        help="also write PNG renders (of the first N samples; all without N)")
    parser.add_argument("--device", default="auto", help="auto | cpu | cuda")
    parser.add_argument("--num-workers", type=int, default=2)
    parser.add_argument("--set", dest="overrides", nargs="+", default=[], metavar="KEY=VALUE",
                        help="override config values")
    parser.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    from sgn.data import build_dataset
    from sgn.engine.common import load_config, prepare_config
    from sgn.engine.distributed import barrier, cleanup_distributed, init_distributed
    from sgn.engine.evaluate import load_trained_model

    from sgn.cli import SGNUserError
    from sgn.data.io import check_output_path

    if args.num_workers < 0:
        raise SGNUserError(f"--num-workers must be at least 0, got {args.num_workers}")
    if args.render < -1:
        raise SGNUserError(f"--render N must be at least 0 (or given without N for all), got {args.render}")
    check_output_path(args.out, folder=True)
    cfg = prepare_config(load_config(args.config, args.overrides), args.data_root)
    info = init_distributed(args.device)
    try:
        model = load_trained_model(cfg, args.checkpoint, info.device)
        dataset = build_dataset(cfg["data"], args.split)
        written = predict(model, cfg, dataset, args.out, info, render=args.render,
                          progress=not args.no_progress, num_workers=args.num_workers)
        barrier(info)
    finally:
        cleanup_distributed()
    if info.is_main:
        n = len(dataset) if info.distributed else len(written)
        print(f"wrote {n} prediction files under {Path(args.out) / 'sequences'}")
        if args.render:
            print(f"renders in {Path(args.out) / 'renders'}")
    return 0
