"""Golden outputs: the model's outputs pinned before any optimisation (they equal the authors'
reference). Fixed seeded weights and generated inputs at each config's real grid; the fixtures
(tests/models/golden/*.pt, written by golden/make_golden.py) hold logits at sampled voxels,
the seed sets, the six losses and gradient norms after one training step. Tolerances pass float
reordering (threads, BLAS, torch versions) and fail any real change."""

from __future__ import annotations

import importlib.util
import os

import pytest
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
spec = importlib.util.spec_from_file_location("make_golden", os.path.join(HERE, "golden", "make_golden.py"))
golden = importlib.util.module_from_spec(spec)
spec.loader.exec_module(golden)

# SGN-S's training step costs minutes on a 2-core CPU: its backward is pinned by the fixture
# (and checked by make_golden.py on demand), its forward and losses here.
WITH_BACKWARD = {"sgn_tiny": True, "sgn_l_semantickitti": True, "sgn_s_semantickitti": False}


@pytest.mark.parametrize("name", list(golden.CASES))
def test_model_outputs_equal_the_golden_fixture(name):
    want = torch.load(os.path.join(HERE, "golden", f"{name}.pt"), weights_only=True)
    cfg, model, batch = golden.setup(name)
    # the same steps as the fixture's (the SVPN's train-mode pass also moves BN running stats)
    threshold = golden.gap_threshold(model, batch)
    assert threshold == pytest.approx(float(want["threshold"]), abs=1e-5)
    model.seed_threshold = float(want["threshold"])
    grid = cfg["data"]["grid_size"]
    model.eval()
    with torch.no_grad():
        out = model(batch)
    assert torch.equal(golden.seed_digest(out["seed_coords"], grid), want["seeds_eval"]), "eval seed set changed"
    torch.testing.assert_close(out["ssc_logits"].flatten(2)[:, :, want["sample"]], want["logits"],
                               rtol=1e-4, atol=1e-4)
    model.train()
    out = model(batch)
    assert torch.equal(golden.seed_digest(out["seed_coords"], grid), want["seeds_train"]), "train seed set changed"
    losses = model.loss(out, batch)
    assert losses.keys() == want["losses"].keys()
    for k, v in losses.items():
        torch.testing.assert_close(v.detach(), want["losses"][k], rtol=1e-5, atol=1e-6, msg=k)
    if not WITH_BACKWARD[name]:
        return
    sum(losses.values()).backward()
    for layer, norm in want["grad_norms"].items():
        grads = [p.grad for n, p in model.named_parameters() if n.startswith(layer + ".") and p.grad is not None]
        got = torch.stack([g.norm() for g in grads]).norm()
        # backward kernels reorder more with the thread count (1 vs 2 threads: up to 1.5e-4)
        torch.testing.assert_close(got, norm, rtol=2e-3, atol=1e-7, msg=f"gradient norm of {layer}")


def test_golden_fixtures_catch_a_real_change():
    """A one-ulp-scale change passes, a small real change (one weight nudged) fails."""
    want = torch.load(os.path.join(HERE, "golden", "sgn_tiny.pt"), weights_only=True)
    cfg, model, batch = golden.setup("sgn_tiny")
    golden.gap_threshold(model, batch)
    model.seed_threshold = float(want["threshold"])
    with torch.no_grad():
        model.ssc_head.state_dict()[next(iter(model.ssc_head.state_dict()))].mul_(1.01)
    model.eval()
    with torch.no_grad():
        logits = model(batch)["ssc_logits"].flatten(2)[:, :, want["sample"]]
    with pytest.raises(AssertionError):
        torch.testing.assert_close(logits, want["logits"], rtol=1e-4, atol=1e-4)
