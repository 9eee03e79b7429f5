"""The GPU targets of benchmarks/device_check.sh, read from its JSON files, as one markdown table.

    python benchmarks/device_summary.py benchmarks/results/device
"""

from __future__ import annotations

import json
import os
import sys


def load(folder: str, name: str) -> dict | None:
    path = os.path.join(folder, name)
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        return json.load(f)


def find(rows: list[dict], **match) -> dict | None:
    return next((r for r in rows if all(r.get(k) == v for k, v in match.items())), None)


def sparse_rows(report: dict | None) -> list[tuple[str, str, bool | None]]:
    out = []
    conv = (report or {}).get("conv", [])
    for label, prefix in [("W1 128->128 k3 15 % of 128x128x16", "(a) (128, 128, 16) 128->128 k3 15%"),
                          ("SVPN 16->16 k3, 120k voxels of 256x256x32", "(c) (256, 256, 32) 16->16 k3 120000")]:
        r = next((c for c in conv if c["case"].startswith(prefix)), None)
        if r is None or not r.get("spconv"):
            out.append((f"{label}: fwd and fwd+bwd >= 3x the torch backend", "not measured", None))
            continue
        o, t = r["ours"], r["spconv"]
        fwd, fb = t["fwd_ms"] / o["fwd_ms"], t["fwd_bwd_ms"] / o["fwd_bwd_ms"]
        out.append((f"{label}: fwd and fwd+bwd >= 3x the torch backend",
                    f"fwd {o['fwd_ms']:.2f} ms ({fwd:.1f}x), fwd+bwd {o['fwd_bwd_ms']:.2f} ms ({fb:.1f}x)",
                    fwd >= 3 and fb >= 3))
    return out


def main(argv: list[str]) -> int:
    folder = argv[1] if len(argv) > 1 else "benchmarks/results/device"
    rows = sparse_rows(load(folder, "sparse_conv_cuda.json"))
    fp32 = (load(folder, "model_cuda_fp32.json") or {}).get("results", [])
    bf16 = (load(folder, "model_cuda_bf16.json") or {}).get("results", [])
    train = (load(folder, "train_cuda.json") or {}).get("results", [])
    l32, l16 = find(fp32, model="sgn_l_semantickitti"), find(bf16, model="sgn_l_semantickitti")
    rows.append(("SGN-L inference, batch 1, fp32 < 50 ms",
                 "not measured" if l32 is None else f"{1e3 * l32['latency_s']:.1f} ms",
                 None if l32 is None else l32["latency_s"] < 0.050))
    rows.append(("SGN-L inference, bf16 faster than fp32",
                 "not measured" if l16 is None or l32 is None else f"{1e3 * l16['latency_s']:.1f} ms",
                 None if l16 is None or l32 is None else l16["latency_s"] < l32["latency_s"]))
    t1, t4 = find(train, model="sgn_l_semantickitti", batch=1), find(train, model="sgn_l_semantickitti", batch=4)
    ok1 = t1 is not None and "error" not in t1
    ok4 = t4 is not None and "error" not in t4
    rows.append(("SGN-L training peak memory, batch 1 < 4 GB",
                 f"{t1['peak_mem_bytes'] / 1e9:.2f} GB" if ok1 else "not measured", t1["peak_mem_bytes"] < 4e9 if ok1 else None))
    rows.append(("SGN-L training, batch 4 fits in 40 GB",
                 f"{t4['peak_mem_bytes'] / 1e9:.2f} GB" if ok4 else (t4 or {}).get("error", "not measured"),
                 t4["peak_mem_bytes"] < 40e9 if ok4 else (False if t4 else None)))
    rows.append(("SGN-L training step, batch 4 < 1 s",
                 f"{t4['step_s']:.3f} s" if ok4 else "not measured", t4["step_s"] < 1.0 if ok4 else None))
    gpu = next((r.get("gpu") for r in fp32 + train if r.get("gpu")), "?")
    print(f"GPU targets on {gpu}\n")
    print("| target | measured | met |")
    print("|---|---|---|")
    for name, value, ok in rows:
        print(f"| {name} | {value} | {'-' if ok is None else ('yes' if ok else 'NO')} |")
    print("\n| model | fp32 ms | bf16 ms | train b1 s | train b1 GB | train b4 s | train b4 GB |")
    print("|---|---|---|---|---|---|---|")
    for name in sorted({r["model"] for r in fp32 + bf16 + train}):
        a, b = find(fp32, model=name), find(bf16, model=name)
        c, d = find(train, model=name, batch=1), find(train, model=name, batch=4)

        def ms(r):
            return "-" if r is None else f"{1e3 * r['latency_s']:.1f}"

        def st(r, key):
            if r is None or "error" in r:
                return "-" if r is None else "OOM"
            return f"{r['step_s']:.3f}" if key == "s" else f"{r['peak_mem_bytes'] / 1e9:.2f}"

        print(f"| {name} | {ms(a)} | {ms(b)} | {st(c, 's')} | {st(c, 'gb')} | {st(d, 's')} | {st(d, 'gb')} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
