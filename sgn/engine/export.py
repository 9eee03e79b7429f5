"""``sgn export``: a trained model as an AOTInductor package (``.pt2``) to deploy.

    sgn export --config C --checkpoint K --out model.pt2 [--data-root R] [--device cpu|cuda]

One line per phase: the model from the checkpoint; an example batch (the first sample of the
config's ``--split`` when the data is there, else a synthetic batch of the config's geometry:
the package runs on any point count either way); ``torch.export`` with a dynamic point count;
AOTInductor compilation into the package (written whole or not at all); and a check that the
package loads and predicts what the eager model predicts on the example batch. Then the
package's SHA-256, printed and written beside it (``<out>.sha256``): a package is native code
(:mod:`sgn.engine.packages`), and ``--model-sha256`` of predict / eval pins one.

The package runs wherever this torch and sgn's op library are: ``sgn predict --model`` /
``sgn eval --model``, ``torch._inductor.aoti_load_package`` after ``import sgn._C``, or C++
(``examples/cpp/sgn_run.cpp``).
"""

from __future__ import annotations

import argparse
import os
import time
import warnings
from pathlib import Path

import torch

from sgn.options import add_data_root, add_device, add_no_progress

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="YAML config (a path or a packaged name)")
    parser.add_argument("--checkpoint", required=True, help="model checkpoint (.pth)")
    parser.add_argument("--out", required=True, metavar="FILE.pt2", help="the package to write")
    add_data_root(parser, help="dataset root for the example batch (default: data.root; without data: synthetic)")
    parser.add_argument("--split", default="val", help="split of the example batch (default: val)")
    add_device(parser, "cpu", auto=False)
    parser.add_argument("--force", action="store_true", help="replace an existing --out")
    parser.add_argument("--set", dest="overrides", nargs="+", default=[], metavar="KEY=VALUE",
                        help="override config values")
    add_no_progress(parser)


def run(args: argparse.Namespace) -> int:
    from sgn.data.io import check_output_path, file_mode
    from sgn.engine.checkpoint import load_trained_model
    from sgn.engine.common import command_config
    from sgn.errors import InputError, SGNUserError
    from sgn.models.export import ExportError, PackagedModel, export, model_inputs, package, package_metadata

    out = Path(args.out)
    if out.suffix != ".pt2":
        raise SGNUserError(f"--out must name a .pt2 package, got {out}")
    if out.exists() and not args.force:
        raise SGNUserError(f"{out} already exists (pass --force to replace it)")
    check_output_path(out)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SGNUserError("--device cuda: CUDA is not available")
    from sgn.engine.packages import is_package, write_sha256

    if is_package(args.checkpoint):
        raise SGNUserError(f"{args.checkpoint} is a model package already (from `sgn export`): export the "
                           "checkpoint (.pth) it was made from")
    cfg = command_config(args.config, args.overrides, args.data_root, root_required=False)
    say = (lambda *a: None) if args.no_progress else (lambda *a: print(*a, flush=True))
    clock = Timer(say)

    with clock("1/5 model", f"from {args.checkpoint} ({cfg.get('name')}) on {device}"):
        model = load_trained_model(cfg, args.checkpoint, device)
    with clock("2/5 example batch", ""):
        batch, source = example_batch(cfg, args.split, device)
        clock.note = f"{source}: {int(batch['points'].shape[0])} points"
    with warnings.catch_warnings():
        # torch's export and AOTInductor use (and copy) the LeafSpec that torch itself deprecates:
        # nothing of ours to change, and nothing for a user to do
        warnings.filterwarnings("ignore", message=r"`isinstance\(treespec, LeafSpec\)` is deprecated",
                                category=FutureWarning)
        with clock("3/5 torch.export", "dynamic point count"):
            try:
                ep = export(model, batch)
            except ExportError as exc:
                raise InputError(str(exc)) from None
        with clock("4/5 AOTInductor", f"compiling into {out}"):
            package(ep, out, package_metadata(cfg, device.type, cfg.get("name"), model.image_encoder.stride))
            os.chmod(out, file_mode())  # the package's temporary file was private (0600): as a checkpoint's
        with clock("5/5 check", "the package against the eager model"):
            packaged = PackagedModel(out, device)
            with torch.no_grad():
                want = model(model_inputs(batch))["ssc_logits"].argmax(1)
                got = packaged(batch)["ssc_logits"].argmax(1)
            agree = float((want == got).float().mean()) * 100
            clock.note = f"voxel agreement {agree:.4f} %"
    mb = out.stat().st_size / 2**20
    digest, digest_file = write_sha256(out)
    print(f"wrote {out} ({mb:.1f} MiB, torch {torch.__version__}, {device.type}); run it with "
          f"`sgn predict --config {args.config} --model {out} ...`")
    print(f"SHA-256 {digest} (also in {digest_file}): a package is native code that runs where it is loaded; "
          f"--model-sha256 {digest} refuses any other file")
    return 0


class Timer:
    """``with timer(phase, what):`` prints ``phase: what`` and, after it, its time (and ``note``)."""

    def __init__(self, say):
        self.say = say
        self.note = ""

    def __call__(self, phase: str, what: str):
        return _Phase(self, phase, what)


class _Phase:
    def __init__(self, timer: Timer, phase: str, what: str):
        self.timer, self.phase, self.what = timer, phase, what

    def __enter__(self):
        self.timer.note = ""
        self.t0 = time.perf_counter()
        self.timer.say(f"[{self.phase}] {self.what}".rstrip())

    def __exit__(self, kind, value, tb):
        if kind is None:
            note = f", {self.timer.note}" if self.timer.note else ""
            self.timer.say(f"[{self.phase}] done in {time.perf_counter() - self.t0:.1f} s{note}")
        return False


def example_batch(cfg, split: str, device: torch.device):
    """The first sample of the split as a batch of one when the data is there, else a synthetic
    batch of the config's geometry; and where it came from."""
    from sgn.models.export import example_inputs

    root = Path(cfg["data"]["root"])
    if root.exists():
        from sgn.data import build_dataset
        from sgn.data.dataset import collate
        from sgn.engine.common import to_device

        dataset = build_dataset(cfg["data"], split)
        if len(dataset):
            return to_device(collate([dataset[0]]), device), f"{split} sample 0 of {root}"
    return example_inputs(cfg, device=device), f"synthetic ({root} not found)" if not root.exists() else \
        f"synthetic (split {split!r} of {root} is empty)"
