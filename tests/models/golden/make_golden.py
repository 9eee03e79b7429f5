"""Writes the golden-output fixtures of tests/models/test_golden.py (run it only to re-pin the
model's outputs, after a change that is meant to change them, and say why in the commit).

    python tests/models/golden/make_golden.py [NAME ...]     # default: every case
    SGN_GOLDEN_DIR=/tmp/g python tests/models/golden/make_golden.py   # write elsewhere (to compare)

Each case: fixed seeded weights, a generated batch (small images, the config's real grid),
the seed threshold put in a wide gap of the occupancy logits (so float reordering cannot flip
a seed), then an eval forward (logits at fixed sampled voxels, the seed set) and one training
step (the six losses, gradient norms of a few layers).
"""

from __future__ import annotations

import os
import sys

import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(HERE))))  # the repository: tests.helpers

from sgn.models import build_model, load_config  # noqa: E402
from tests.helpers import REPO, make_batch  # noqa: E402

CASES = {
    # name: (config, batch size, image size or None for the config's, points)
    "sgn_tiny": ("sgn_tiny", 2, None, 3000),
    "sgn_l_semantickitti": ("sgn_l_semantickitti", 1, (64, 192), 20000),
    "sgn_s_semantickitti": ("sgn_s_semantickitti", 1, (64, 192), 20000),
}
GRAD_LAYERS = ("image_encoder", "bottleneck", "geometry_head", "svpn", "sgb", "sem_head", "mssp", "ssc_head")
N_SAMPLES = 2048


def setup(name: str):
    config, B, image_size, n_points = CASES[name]
    cfg = load_config(os.path.join(REPO, "configs", f"{config}.yaml"))
    if image_size is not None:
        cfg["data"]["image_size"] = list(image_size)
    torch.manual_seed(0)
    model = build_model(cfg)
    batch = make_batch(cfg, B=B, n_points=n_points, seed=1)
    return cfg, model, batch


def gap_threshold(model, batch, share: float = 0.1) -> float:
    """A seed threshold near the ``share`` quantile of the occupancy logits (train and eval BN),
    in the middle of the widest gap there, so float reordering cannot move a logit across it."""
    logits = []
    for train in (True, False):
        model.train(train)
        with torch.no_grad():
            occ, _ = model.svpn(batch["points"], batch["points_batch"], batch["img"].shape[0])
        logits.append(occ.flatten())
    v = torch.cat(logits).sort(descending=True).values
    k = int(share * logits[0].numel())
    window = v[max(0, k - 200): k + 200]
    gaps = window[:-1] - window[1:]
    i = int(gaps.argmax())
    return float((window[i] + window[i + 1]) / 2)


def seed_digest(coords: torch.Tensor, grid) -> torch.Tensor:
    """[count, sum of keys, sum of keys^2 mod 2^31]: equal for equal seed sets, not otherwise in practice."""
    c = coords.long()
    X, Y, Z = (g // 2 for g in grid)
    key = ((c[:, 0] * X + c[:, 1]) * Y + c[:, 2]) * Z + c[:, 3]
    return torch.stack([torch.tensor(c.shape[0]), key.sum(), (key * key % (2**31)).sum()])


def run(name: str) -> dict:
    cfg, model, batch = setup(name)
    threshold = gap_threshold(model, batch)
    model.seed_threshold = threshold
    grid = cfg["data"]["grid_size"]
    g = torch.Generator().manual_seed(7)
    sample = torch.randint(0, grid[0] * grid[1] * grid[2], (N_SAMPLES,), generator=g)
    model.eval()
    with torch.no_grad():
        out = model(batch)
    logits = out["ssc_logits"].flatten(2)[:, :, sample]  # [B, K, N_SAMPLES]
    seeds_eval = seed_digest(out["seed_coords"], grid)
    model.train()
    out = model(batch)
    losses = model.loss(out, batch)
    sum(losses.values()).backward()
    norms = {}
    for layer in GRAD_LAYERS:
        grads = [p.grad for n, p in model.named_parameters() if n.startswith(layer + ".") and p.grad is not None]
        norms[layer] = torch.stack([gr.norm() for gr in grads]).norm()
    return {
        "threshold": torch.tensor(threshold), "sample": sample, "logits": logits,
        "seeds_eval": seeds_eval,
        "seeds_train": seed_digest(out["seed_coords"], grid),
        "losses": {k: v.detach() for k, v in losses.items()},
        "grad_norms": norms,
    }


def main(argv: list[str]) -> int:
    names = argv[1:] or list(CASES)
    for name in names:
        res = run(name)
        folder = os.environ.get("SGN_GOLDEN_DIR", HERE)
        os.makedirs(folder, exist_ok=True)
        path = os.path.join(folder, f"{name}.pt")
        torch.save(res, path)
        print(f"{name}: threshold {float(res['threshold']):.6f}, seeds {res['seeds_train'].tolist()}, "
              f"losses {{{', '.join(f'{k}: {float(v):.6f}' for k, v in res['losses'].items())}}} -> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
