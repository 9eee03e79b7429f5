"""Run under ``torchrun --nproc_per_node=2``: one DDP training step (gradients saved by rank 0),
then a short run of the real training loop with validation. Used by test_distributed.py."""

import sys
from pathlib import Path

import torch
import yaml

from sgn.data import build_dataset, collate
from sgn.engine.common import seed_everything
from sgn.engine.distributed import ShardedSampler, cleanup_distributed, init_distributed
from sgn.engine.train import train
from sgn.engine.trainer import forward_backward, wrap_model
from sgn.models import build_model


def main(cfg_path: str, out_dir: str) -> None:
    cfg = yaml.safe_load(Path(cfg_path).read_text())
    out = Path(out_dir)
    info = init_distributed("cpu")
    seed_everything(0)
    model = build_model(cfg)
    ddp = wrap_model(model, info)
    dataset = build_dataset(cfg["data"], "train")
    index = list(ShardedSampler(len(dataset), info.rank, info.world_size, shuffle=False))[0]
    forward_backward(ddp, model, collate([dataset[index]]), info)
    if info.is_main:
        grads = {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}
        torch.save({"grads": grads, "world_size": info.world_size}, out / "ddp_grads.pt")
    summary = train(cfg, out / "work_dir", progress=False)
    if info.is_main:
        torch.save(summary, out / "summary.pt")
    cleanup_distributed()


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
