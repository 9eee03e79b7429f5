"""The training loop on a GPU (sgn_tiny, synthetic data): float32 and bf16 autocast runs,
deterministic mode repeats bit-for-bit, checkpoints load on the CPU. Skipped without CUDA."""

from __future__ import annotations

import json

import pytest
import torch

from sgn.engine.common import prepare_config
from sgn.engine.train import train

from tests.helpers import tiny_config

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")


def _losses(work_dir):
    return [json.loads(line)["loss"] for line in (work_dir / "log.jsonl").read_text().splitlines()
            if json.loads(line)["type"] == "train"]


@pytest.mark.parametrize("amp", [False, "bf16"])
def test_training_on_cuda_runs_and_its_checkpoint_loads_on_cpu(synthetic_root, tmp_path, amp):
    cfg = prepare_config(tiny_config(synthetic_root, epochs=2, lr=5e-3, amp=amp))
    summary = train(cfg, tmp_path / "run", device="cuda", progress=False)
    assert summary["global_iter"] == 4
    assert all(torch.isfinite(torch.tensor(_losses(tmp_path / "run"))))
    state = torch.load(tmp_path / "run" / "last.pth", map_location="cpu", weights_only=False)
    assert all(t.device.type == "cpu" for t in state["model"].values())


def test_deterministic_cuda_training_repeats_bit_for_bit(synthetic_root, tmp_path):
    cfg = prepare_config(tiny_config(synthetic_root, epochs=1, lr=5e-3, deterministic=True))
    train(cfg, tmp_path / "a", device="cuda", progress=False)
    train(cfg, tmp_path / "b", device="cuda", progress=False)
    assert _losses(tmp_path / "a") == _losses(tmp_path / "b")
    a = torch.load(tmp_path / "a" / "last.pth", map_location="cpu", weights_only=False)["model"]
    b = torch.load(tmp_path / "b" / "last.pth", map_location="cpu", weights_only=False)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
