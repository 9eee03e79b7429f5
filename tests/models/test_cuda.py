"""SGN-tiny on a GPU: a training step on CUDA agrees with the same step on the CPU, batches
are consistent, no op falls back to the torch backend. Skipped without a CUDA device."""

from __future__ import annotations

import copy

import pytest
import torch

from tests.helpers import make_batch, slice_batch
from sgn.models import build_model
from sgn.sparse import ops

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
CUDA = torch.device("cuda")


def to_device(batch: dict, device) -> dict:
    return {k: v.to(device) if torch.is_tensor(v) else v for k, v in batch.items()}


def step(model, batch):
    """Forward, losses, backward: (losses, outputs, gradients by name)."""
    model.train()
    model.zero_grad(set_to_none=True)
    out = model(batch)
    losses = model.loss(out, batch)
    sum(losses.values()).backward()
    grads = {n: p.grad.detach().cpu() for n, p in model.named_parameters() if p.grad is not None}
    return {k: float(v) for k, v in losses.items()}, out, grads


def test_sgn_tiny_training_step_on_cuda_matches_cpu(tiny_cfg):
    torch.manual_seed(0)
    cpu_model = build_model(tiny_cfg)
    gpu_model = copy.deepcopy(cpu_model).to(CUDA)
    batch = make_batch(tiny_cfg, B=2, seed=2)
    l_cpu, o_cpu, g_cpu = step(cpu_model, batch)
    l_gpu, o_gpu, g_gpu = step(gpu_model, to_device(batch, CUDA))
    assert torch.equal(o_gpu["seed_coords"].cpu(), o_cpu["seed_coords"]), "seed sets differ between devices"
    for k in l_cpu:
        assert l_gpu[k] == pytest.approx(l_cpu[k], rel=1e-3, abs=1e-4), k
    torch.testing.assert_close(o_gpu["ssc_logits"].detach().cpu(), o_cpu["ssc_logits"].detach(),
                               rtol=1e-3, atol=1e-3)
    assert g_cpu.keys() == g_gpu.keys()
    for n in g_cpu:
        a, b = g_cpu[n].flatten().double(), g_gpu[n].flatten().double()
        if a.norm() > 1e-8:
            cos = float(a @ b / (a.norm() * b.norm()))
            assert cos > 0.999, f"{n}: gradient cosine {cos:.5f}"


def test_sgn_tiny_batch_of_two_equals_each_sample_alone_on_cuda(tiny_cfg):
    torch.manual_seed(0)
    model = build_model(tiny_cfg).to(CUDA).eval()
    batch = make_batch(tiny_cfg, B=2, seed=1)
    with torch.no_grad():
        both = model(to_device(batch, CUDA))
        singles = [model(to_device(slice_batch(batch, b), CUDA)) for b in range(2)]
    for b in range(2):
        torch.testing.assert_close(both["ssc_logits"][b], singles[b]["ssc_logits"][0], rtol=1e-4, atol=1e-4)


def test_no_sparse_op_falls_back_to_the_torch_backend_on_cuda():
    if not ops.extension_loaded():
        pytest.skip("sgn._C is not built")
    assert ops.missing_kernels("cuda") == [], "the CUDA build lacks kernels; ops would run on the torch backend"
