"""Two-process torchrun (gloo, CPU): averaged gradients equal one process; the training loop runs."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import torch

from sgn.data import build_dataset, collate
from sgn.engine.checkpoint import load_checkpoint, load_trained_model
from sgn.engine.common import prepare_config, seed_everything
from sgn.engine.distributed import DistInfo
from sgn.engine.inference import evaluate_model
from sgn.engine.trainer import forward_backward
from sgn.models import build_model

from tests.helpers import REPO, tiny_config, write_config

WORKER = Path(__file__).with_name("ddp_worker.py")


def test_torchrun_two_processes_average_gradients_like_one_process(synthetic_root, tmp_path):
    cfg = prepare_config(tiny_config(synthetic_root, epochs=1, val_every=1, lr=5e-3))
    path = write_config(cfg, tmp_path / "cfg.yaml")
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(REPO))
    proc = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
                           str(WORKER), str(path), str(tmp_path)], env=env, capture_output=True, text=True,
                          timeout=400)
    assert proc.returncode == 0, proc.stderr[-4000:]
    # DDP's stride warning about the 1-channel transposed convolutions is no problem (trainer.wrap_model)
    assert "Grad strides do not match bucket view strides" not in proc.stderr
    ddp = torch.load(tmp_path / "ddp_grads.pt", weights_only=False)
    assert ddp["world_size"] == 2

    # One process, the same two samples one at a time (BatchNorm statistics are per
    # process in DDP, so a batch of 2 would not be the same computation), gradients averaged.
    seed_everything(0)
    model = build_model(cfg)
    dataset = build_dataset(cfg["data"], "train")
    total: dict[str, torch.Tensor] = {}
    for i in range(2):
        model.zero_grad(set_to_none=True)
        forward_backward(model, model, collate([dataset[i]]), DistInfo())
        for n, p in model.named_parameters():
            if p.grad is not None:
                total[n] = total.get(n, torch.zeros_like(p)) + p.grad / 2
    assert set(ddp["grads"]) == set(total)
    for n, g in total.items():
        torch.testing.assert_close(ddp["grads"][n], g, rtol=1e-4, atol=1e-6, msg=n)

    # The two-process run of the training loop: rank 0 wrote one log and the checkpoints,
    # and its validation (confusion matrices summed over ranks) equals a one-process one.
    summary = torch.load(tmp_path / "summary.pt", weights_only=False)
    assert summary["world_size"] == 2 and summary["global_iter"] == 1
    work = tmp_path / "work_dir"
    assert (work / "last.pth").is_file() and (work / "best.pth").is_file()
    assert load_checkpoint(work / "last.pth")["global_iter"] == 1
    model = load_trained_model(cfg, work / "last.pth", torch.device("cpu"))
    single = evaluate_model(model, cfg, build_dataset(cfg["data"], "val"), DistInfo(), progress=False)
    assert summary["val"] == single
    assert single["num_samples"] == 2
