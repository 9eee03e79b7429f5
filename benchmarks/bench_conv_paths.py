"""Every CUDA conv path on the layer shapes of the GPU model (benchmarks/gpu_model.py) and the whole
SGN-L training step per path, on a GPU: the measurements that check the model.

    python benchmarks/bench_conv_paths.py                    # layers of every network + the SGN-L step
    python benchmarks/bench_conv_paths.py --networks second --no-step

Per layer (its real map, built on the GPU from the model's scene), per path (algo 6 implicit GEMM,
2 fused, 1 im2col + cuBLAS) and dtype (float32, tf32 allowed, bfloat16, float16): the forward, the
input gradient and the weight gradient, each the median of CUDA-event timings after a warm-up;
the implicit GEMM's outputs checked against the fused kernel's (float32: to 1e-4 relative;
16-bit: to 2e-2). The SGN-L step: sgn.engine.trainer.forward_backward + AdamW at batch 1 with
each path forced (sgn.sparse.set_cuda_conv_algo) under fp32, bf16 and fp16 autocast. Prints the
measured / predicted ratio per network and writes JSON (default
benchmarks/results/device/conv_paths.json); nothing here runs without a GPU.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import gpu_model as gm  # noqa: E402  (benchmarks/)

import sgn.sparse as sp  # noqa: E402

ALGOS = {"implicit": 6, "fused": 2, "gemm": 1}
DTYPES = {"fp32": torch.float32, "tf32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}


def cuda_ms(fn, repeats: int) -> float:
    fn()
    torch.cuda.synchronize()
    times = []
    for _ in range(repeats):
        a, b = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
        a.record()
        fn()
        b.record()
        b.synchronize()
        times.append(a.elapsed_time(b))
    return statistics.median(times)


class MapKeeper(gm.Recorder):
    """gm.Recorder that also keeps each conv's map (the convs computed: the scene is on the GPU)."""

    def __init__(self):
        super().__init__(compute=True)
        self.kept: list[tuple] = []

    def active(self):
        ctx = super().active()
        outer = self

        class Keep:
            def __enter__(self):
                ctx.__enter__()
                inner = sp.ops.conv_forward

                def conv_forward(x, weight, bias, nbr, centre, *args):
                    outer.kept.append((nbr, x.shape[0], weight.shape[1], weight.shape[2], centre))
                    return inner(x, weight, bias, nbr, centre, *args)
                sp.ops.conv_forward = conv_forward
                return outer

            def __exit__(self, *exc):
                return ctx.__exit__(*exc)
        return Keep()


def network_maps(name: str):
    dev = torch.device("cuda")
    if name in ("sgn_l", "sgn_s"):
        from sgn.configs import load_config
        from sgn.engine.profiling import calibrate_seeds, synthetic_inputs
        from sgn.models import build_model
        cfg = load_config(f"{name}_semantickitti")
        torch.manual_seed(0)
        model = build_model(cfg).to(dev).eval()
        batch = synthetic_inputs(cfg, dev)
        calibrate_seeds(model, batch, 0.10)
        keeper = MapKeeper()
        with torch.no_grad(), keeper.active():
            model(batch)
        return keeper.kept
    build, (voxel, lo, hi, beams, az, elev, front, sweeps) = gm.BACKBONES[name]
    coords, shape = gm.lidar_scene(voxel, lo, hi, beams, az, elev, seed=1, front_only=front, sweeps=sweeps)
    layers, cin = build()
    keeper = MapKeeper()
    x = sp.SparseTensor(torch.randn(coords.shape[0], cin, device=dev), coords.to(dev), shape, 1, check=False)
    with torch.no_grad(), keeper.active():
        layers(x)
    return keeper.kept


def time_layer(nbr, n_in, cin, cout, centre, repeats: int) -> dict:
    out: dict = {}
    K = nbr.shape[1]
    g = torch.Generator(device="cuda").manual_seed(0)
    for dname, dtype in DTYPES.items():
        torch.backends.cuda.matmul.allow_tf32 = dname == "tf32"
        x = torch.randn(n_in, cin, device="cuda", generator=g).to(dtype)
        w = (torch.randn(K, cin, cout, device="cuda", generator=g) / (K * cin) ** 0.5).to(dtype)
        go = torch.randn(nbr.shape[0], cout, device="cuda", generator=g).to(dtype)
        wt = w.transpose(1, 2).contiguous()
        nbr_t = nbr if (nbr.shape[0] == n_in and centre >= 0) else torch.ops.sgn.invert_map(nbr, n_in)
        rev = nbr_t is nbr
        ref = None
        out[dname] = {}
        for path, algo in ALGOS.items():
            f = lambda: torch.ops.sgn.conv_forward(x, w, None, nbr, centre, algo, False, False)  # noqa: E731
            d = lambda: torch.ops.sgn.conv_forward(go, wt, None, nbr_t, centre, algo, rev, False)  # noqa: E731
            wg = lambda: torch.ops.sgn.conv_weight_grad(x, go, nbr, centre, algo, False)  # noqa: E731
            try:
                row = dict(fwd_ms=cuda_ms(f, repeats), dgrad_ms=cuda_ms(d, repeats), wgrad_ms=cuda_ms(wg, repeats))
            except RuntimeError as exc:  # e.g. a path that does not take this shape
                out[dname][path] = dict(error=str(exc).splitlines()[0])
                continue
            y = f().float()
            if path == "fused":
                ref = y
            elif ref is not None and path == "implicit":
                tol = 1e-4 if dname == "fp32" else 2e-2
                err = float((y - ref).abs().max() / (ref.abs().max() + 1e-12))
                row["max_rel_err_vs_fused"] = err
                row["ok"] = err <= tol
            out[dname][path] = row
    torch.backends.cuda.matmul.allow_tf32 = False
    return out


def sgn_l_step(repeats: int) -> list[dict]:
    """The SGN-L training step (batch 1) per forced path and autocast dtype."""
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import bench_train as bt

    rows = []
    for amp in ("fp32", "bf16", "fp16"):
        for algo in ("auto", "implicit", "fused", "gemm"):
            sp.set_cuda_conv_algo(algo)
            try:
                r = bt.measure("sgn_l_semantickitti", 1, repeats, 2, 0.10, "cuda", amp)
                rows.append(dict(amp=amp, algo=algo, step_s=r["step_s"], peak_mem_bytes=r["peak_mem_bytes"]))
            except Exception as exc:  # noqa: BLE001  (a path that fails a layer: say so, go on)
                rows.append(dict(amp=amp, algo=algo, error=f"{type(exc).__name__}: {exc}"))
            print(rows[-1], flush=True)
    sp.set_cuda_conv_algo("auto")
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--networks", nargs="*", default=["sgn_l", "sgn_s", *gm.BACKBONES])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-step", action="store_true")
    ap.add_argument("--model-json", default="benchmarks/results/gpu_model.json")
    ap.add_argument("--out", default="benchmarks/results/device/conv_paths.json")
    args = ap.parse_args(argv)
    if not torch.cuda.is_available():
        print("bench_conv_paths: no GPU", file=sys.stderr)
        return 1
    model = json.load(open(args.model_json)) if os.path.exists(args.model_json) else None
    report = dict(gpu=torch.cuda.get_device_name(0), torch=torch.__version__, networks={})
    for name in args.networks:
        t0 = time.perf_counter()
        layers = []
        for i, (nbr, n_in, cin, cout, centre) in enumerate(network_maps(name)):
            layers.append(dict(layer=i, n_in=n_in, n_out=nbr.shape[0], K=nbr.shape[1], cin=cin, cout=cout,
                               paths=time_layer(nbr, n_in, cin, cout, centre, args.repeats)))
        report["networks"][name] = layers
        print(f"{name}: {len(layers)} layers in {time.perf_counter() - t0:.0f} s", flush=True)
        pred = next((n for n in (model or {}).get("networks", []) if n["network"] == name), None)
        for dt in ("fp32", "bf16"):
            for path in ALGOS:
                meas = sum(lay["paths"][dt].get(path, {}).get("fwd_ms", float("nan")) for lay in layers)
                line = f"  {dt} {path}: measured fwd {meas:.3f} ms"
                if pred:
                    p = pred["totals"]["H100-SXM5"][dt][f"{path}_fwd_ms"]
                    line += f", predicted (H100) {p:.3f} ms, measured / predicted {meas / p:.2f}"
                print(line, flush=True)
    if not args.no_step:
        report["sgn_l_step"] = sgn_l_step(args.repeats)
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(report, f, indent=1)
    bad = [(n, lay["layer"], dt) for n, ls in report["networks"].items() for lay in ls
           for dt, p in lay["paths"].items() if p.get("implicit", {}).get("ok") is False]
    if bad:
        print(f"bench_conv_paths: implicit GEMM differs from the fused kernel at {bad}", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
