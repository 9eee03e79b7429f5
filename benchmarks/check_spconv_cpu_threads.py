"""How spconv 2.3.8's CPU build depends on the thread count, layer by layer, against sgn (one
thread) on the same weights and voxels: a SECOND voxel backbone (tests/compat/spconv_nets.py),
forward in eval mode, run several times at 1 and 2 threads. Needs spconv 2.3.8 (`pip install
spconv==2.3.8`) beside sgn; writes benchmarks/results/spconv_cpu_threads.json and prints a table.

    python benchmarks/check_spconv_cpu_threads.py [--runs 5]
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import torch

import spconv.pytorch as spconv  # the real one

import sgn.compat.spconv as ours
from tests.compat.spconv_nets import VoxelBackbone8x, fill_parameters

OUT = Path(__file__).resolve().parent / "results" / "spconv_cpu_threads.json"


def draw(n: int, shape, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    total = 2 * shape[0] * shape[1] * shape[2]
    idx = torch.randperm(total, generator=g)[:n].sort().values
    zyx = shape[0] * shape[1] * shape[2]
    coords = torch.stack([idx // zyx, (idx // (shape[1] * shape[2])) % shape[0], (idx // shape[2]) % shape[1],
                          idx % shape[2]], 1).int()
    return torch.randn(n, 4, generator=g), coords


def layer_outputs(L, net, feats, coords, shape):
    """Each top-level stage's output features (conv_input, conv1 .. conv4, conv_out)."""
    x = L.SparseConvTensor(feats, coords, shape, 2)
    outs = {}
    with torch.no_grad():
        for name in ("conv_input", "conv1", "conv2", "conv3", "conv4", "conv_out"):
            x = getattr(net, name)(x)
            order = torch.argsort(x.indices[:, 0].long() * 10**9 + x.indices[:, 1].long() * 10**6 +
                                  x.indices[:, 2].long() * 10**3 + x.indices[:, 3].long())
            outs[name] = x.features[order].clone()
    return outs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--voxels", type=int, default=6000)
    args = ap.parse_args()
    shape = [41, 128, 128]
    feats, coords = draw(args.voxels, shape)
    theirs, mine = VoxelBackbone8x(spconv, 4, 16).eval(), VoxelBackbone8x(ours, 4, 16).eval()
    fill_parameters(theirs, 0)
    fill_parameters(mine, 0)
    torch.set_num_threads(1)
    ref = layer_outputs(ours, mine, feats, coords, shape)
    rows = []
    for threads in (1, 2):
        torch.set_num_threads(threads)
        for run in range(args.runs):
            for who, L, net in (("spconv", spconv, theirs), ("sgn", ours, mine)):
                got = layer_outputs(L, net, feats, coords, shape)
                for layer, t in got.items():
                    err = (t - ref[layer]).abs().max().item()
                    rows.append({"who": who, "threads": threads, "run": run, "layer": layer,
                                 "max_abs_diff": err, "scale": ref[layer].abs().max().item(),
                                 "bit_identical": bool(torch.equal(t, ref[layer]))})
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"cpu": platform.processor() or platform.machine(), "torch": torch.__version__,
                               "spconv": "2.3.8", "voxels": args.voxels, "shape": shape, "rows": rows}, indent=1))
    print(f"{'who':7} {'threads':>7} {'layer':>10}  max |diff| to sgn at 1 thread over {args.runs} runs (scale)")
    for who in ("spconv", "sgn"):
        for threads in (1, 2):
            for layer in ref:
                sel = [r for r in rows if r["who"] == who and r["threads"] == threads and r["layer"] == layer]
                errs = [r["max_abs_diff"] for r in sel]
                print(f"{who:7} {threads:>7} {layer:>10}  {min(errs):.3g} .. {max(errs):.3g}  ({sel[0]['scale']:.3g})"
                      f"{'  bit-identical' if all(r['bit_identical'] for r in sel) else ''}")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
