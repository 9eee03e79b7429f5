"""SGN-tiny under bf16 autocast, on every available device: our sparse ops take the autocast
dtype (sgn.sparse's policy), the predictions agree with float32, the backward runs."""

from __future__ import annotations

import pytest
import torch

from tests.helpers import make_batch
from sgn.models import build_model

DEVICES = ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(),
                                                                reason="no CUDA device"))]


@pytest.mark.parametrize("device", DEVICES)
def test_sgn_tiny_under_bf16_autocast(tiny_cfg, device):
    torch.manual_seed(0)
    model = build_model(tiny_cfg).to(device).eval()
    batch = {k: v.to(device) if torch.is_tensor(v) else v for k, v in make_batch(tiny_cfg, B=1, seed=3).items()}
    with torch.no_grad():
        ref = model(batch)["ssc_logits"].float()
        with torch.autocast(device, dtype=torch.bfloat16):
            out = model(batch)["ssc_logits"]
    assert out.dtype == torch.bfloat16 and torch.isfinite(out.float()).all()
    agree = (out.float().argmax(1) == ref.argmax(1)).float().mean()
    assert agree > 0.95, f"bf16 and fp32 predictions agree on {agree:.2%} of voxels"
    model.train()
    with torch.autocast(device, dtype=torch.bfloat16):
        out = model(batch)
        losses = model.loss(out, batch)
    sum(losses.values()).backward()
    assert all(torch.isfinite(v) for v in losses.values())
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(g.dtype == torch.float32 and torch.isfinite(g).all() for g in grads)
