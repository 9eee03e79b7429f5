"""``sgn train``: the training loop (SPEC §10).

AdamW + per-iteration cosine schedule with linear warmup, global-norm gradient
clipping, validation every ``train.val_every`` epochs, ``last.pth`` / ``best.pth``
checkpoints, a JSON-lines log (``<work_dir>/log.jsonl``) and optional TensorBoard.
Multi-process with ``torchrun`` (see ``sgn.engine.distributed``).

Resuming is exact: the checkpoint holds the model, optimizer, scheduler, RNG states
and the position inside the epoch; the data order of an epoch depends only on
``(seed, epoch)``, so a resumed run reads the same remaining batches and produces
the same losses as an uninterrupted one (bit-for-bit on CPU).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import os
import time
from pathlib import Path
from typing import Any, Callable, Mapping

import torch
from torch.utils.data import DataLoader

from sgn.errors import SGNUserError
from sgn.engine import checkpoint as ckpt_io
from sgn.engine.common import (check_checkpoint_fits, load_config, prepare_config, seed_everything,
                               to_device, worker_init_fn)
from sgn.engine.distributed import (DistInfo, ShardedSampler, all_reduce_mean_dict, barrier, broadcast_buffers,
                                   init_distributed)
from sgn.engine.optim import build_optimizer, build_scheduler, trainable_parameters

log = logging.getLogger(__name__)

TRAIN_DEFAULTS: dict[str, Any] = {
    "weight_decay": 0.01,
    "betas": [0.9, 0.999],
    "eps": 1.0e-8,
    "warmup_iters": 500,
    "warmup_ratio": 1.0 / 3.0,
    "min_lr_ratio": 1.0e-3,
    "lr_schedule_by": "iter",
    "grad_clip": 35.0,
    "val_every": 1,
    "seed": 0,
    "num_workers": 4,
    "log_every": 1,
    "checkpoint_every": 0,       # iterations between mid-epoch checkpoints (0: epoch ends only)
    "best_metric": "miou",
    "amp": False,                # CUDA only: true / "fp16" / "bf16"
    "find_unused_parameters": True,
    "val_split": "val",
    "deterministic": None,       # torch.use_deterministic_algorithms; None: on for CPU runs, off on CUDA
}


def train_settings(cfg: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(TRAIN_DEFAULTS)
    out.update(cfg.get("train") or {})
    return out


def build_loader(dataset, batch_size: int, sampler: ShardedSampler, num_workers: int, seed: int,
                 pin_memory: bool) -> DataLoader:
    from sgn.data import collate

    g = torch.Generator()
    g.manual_seed(seed)
    return DataLoader(dataset, batch_size=batch_size, sampler=sampler, num_workers=num_workers,
                      collate_fn=collate, pin_memory=pin_memory, drop_last=False,
                      worker_init_fn=worker_init_fn if num_workers > 0 else None, generator=g)


def _autocast(info: DistInfo, amp: Any):
    if not amp or info.device.type != "cuda":
        return contextlib.nullcontext()
    dtype = torch.bfloat16 if str(amp).lower() == "bf16" else torch.float16
    return torch.autocast(device_type="cuda", dtype=dtype)


def set_deterministic(flag: Any, info: DistInfo) -> None:
    """Deterministic kernels (default on CPU).

    Without them, some multi-threaded CPU scatter/index-accumulate backward kernels
    that the sparse modules use round differently from one process to the next (the
    same run repeated in one process agrees), so two identical runs drift apart after
    a few iterations. With them, runs and resumed runs are bit-for-bit equal.
    On CUDA, cuBLAS needs fixed workspaces for that too (CUBLAS_WORKSPACE_CONFIG, set here
    unless the user set it; it takes effect for cuBLAS handles created after this call).
    """
    on = info.device.type == "cpu" if flag is None else bool(flag)
    if on and info.device.type == "cuda":
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    torch.use_deterministic_algorithms(on, warn_only=True)


def wrap_model(model: torch.nn.Module, info: DistInfo, find_unused_parameters: bool = True) -> torch.nn.Module:
    """DistributedDataParallel around ``model`` in a multi-process run, else ``model`` itself."""
    if not info.distributed:
        return model
    return torch.nn.parallel.DistributedDataParallel(
        model, device_ids=[info.device.index] if info.device.type == "cuda" else None,
        find_unused_parameters=find_unused_parameters)


def forward_backward(ddp_model: torch.nn.Module, model: torch.nn.Module, batch: Mapping[str, Any],
                     info: DistInfo, amp: Any = False, scaler: Any = None
                     ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """One forward and backward pass; gradients land in ``model``'s parameters.

    The forward runs through the DDP wrapper (so backward averages gradients over
    processes); the loss is the model's own ``loss`` (sum of its terms).
    """
    with _autocast(info, amp):
        out = ddp_model(batch)
        losses = model.loss(out, batch)
    total = sum(losses.values())
    if scaler is not None:
        scaler.scale(total).backward()
    else:
        total.backward()
    return total, losses


class JsonlLogger:
    """Rank-0 JSON lines (``log.jsonl``) plus TensorBoard scalars when it is installed."""

    def __init__(self, work_dir: Path, enabled: bool, resume_from: int | None = None, tensorboard: bool = True):
        """A fresh run starts a new log; a resumed one keeps the records up to its
        checkpoint's iteration ``resume_from`` (later ones are about to be redone)."""
        self.enabled = enabled
        self.file = None
        self.tb = None
        if not enabled:
            return
        work_dir.mkdir(parents=True, exist_ok=True)
        path = work_dir / "log.jsonl"
        kept: list[str] = []
        if resume_from is not None and path.is_file():
            for line in path.read_text().splitlines():
                try:
                    if int(json.loads(line).get("global_iter", 0)) <= resume_from:
                        kept.append(line)
                except (ValueError, AttributeError):
                    continue
        self.file = open(path, "w")
        for line in kept:
            self.file.write(line + "\n")
        self.file.flush()
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:
                log.debug("tensorboard not installed; logging to log.jsonl only")
            else:
                self.tb = SummaryWriter(str(work_dir / "tb"))

    def write(self, record: Mapping[str, Any], step: int, prefix: str) -> None:
        if not self.enabled:
            return
        self.file.write(json.dumps(record) + "\n")
        self.file.flush()
        if self.tb is not None:
            for k, v in record.items():
                if isinstance(v, (int, float)) and k not in ("epoch", "iter", "global_iter"):
                    self.tb.add_scalar(f"{prefix}/{k}", v, step)
                elif isinstance(v, Mapping):
                    for kk, vv in v.items():
                        if isinstance(vv, (int, float)):
                            self.tb.add_scalar(f"{prefix}/{k}/{kk}", vv, step)

    def close(self) -> None:
        if self.file is not None:
            self.file.close()
        if self.tb is not None:
            self.tb.close()


RUN_FILES = ("last.pth", "best.pth", "log.jsonl")
# Settings a resumed run may change: they do not alter the weights it ends with.
RESUME_FREE = ("data.root", "data.crop_points", "train.num_workers", "train.log_every", "train.checkpoint_every",
               "train.val_every", "train.val_split", "train.find_unused_parameters", "model.backbone.pretrained",
               "model.check_inputs")


def prepare_work_dir(work_dir: Path, resume: str | None, force: bool, is_main: bool) -> None:
    """Refuse a fresh run into a folder holding another run's checkpoints or log unless
    ``force`` (which deletes them: a stale best.pth would outlive the new run); remove the
    temporary files a killed checkpoint write left."""
    from sgn.models.serialization import remove_stale_temporaries

    if work_dir.exists() and not work_dir.is_dir():
        raise NotADirectoryError(20, "is a file, expected the work dir folder", str(work_dir))
    if resume and force:
        raise SGNUserError("--resume continues the run in the work dir and --force starts it over: choose one")
    found = [n for n in RUN_FILES if (work_dir / n).exists()]
    if found and not resume:
        if not force:
            raise SGNUserError(f"{work_dir} already holds a run ({', '.join(found)}): pass --resume to continue it, "
                               "or --force to start over (deletes its checkpoints and log)")
        if is_main:
            import shutil

            for n in found:
                (work_dir / n).unlink()
            if (work_dir / "tb").is_dir():
                shutil.rmtree(work_dir / "tb")
            log.info("--force: deleted %s of the previous run in %s", ", ".join(found), work_dir)
    if is_main:
        for p in remove_stale_temporaries(work_dir, ("last.pth", "best.pth", "config.yaml")):
            log.info("removed %s (left by a checkpoint write that was killed)", p)


def check_resume_config(cfg: Mapping[str, Any], saved: Mapping[str, Any] | None, path: Path) -> None:
    """A resumed run continues the saved schedule, data and model: a config that changes them
    (``train.lr``, ``train.epochs``, ``data.flip_prob``, ...) is refused, not silently ignored."""
    from sgn.engine.schema import DATA_DEFAULTS, config_differences, model_defaults

    if not isinstance(saved, Mapping):
        return
    defaults = {f"train.{k}": v for k, v in TRAIN_DEFAULTS.items()} | DATA_DEFAULTS | model_defaults()
    diffs = config_differences(cfg, saved, ("data", "model", "train"), ignore=RESUME_FREE, defaults=defaults)
    if diffs:
        shown = "; ".join(f"{k}: config {a!r}, checkpoint {b!r}" for k, a, b in diffs[:3])
        more = f" (and {len(diffs) - 3} more)" if len(diffs) > 3 else ""
        raise SGNUserError(f"cannot resume from {path} with a changed config ({shown}{more}); resume with the "
                           "checkpoint's settings or start a new run with --force")


def train(cfg: dict[str, Any], work_dir: str | Path, resume: str | None = None, device: str = "auto",
          max_iters: int | None = None, progress: bool = True,
          on_iteration: Callable[[int, dict[str, float]], None] | None = None, force: bool = False) -> dict[str, Any]:
    """Train ``cfg`` (already prepared) into ``work_dir``; returns a summary dict.

    ``resume``: a checkpoint path, or ``"auto"`` for ``<work_dir>/last.pth``; its config
    must match ``cfg`` except for the keys of ``RESUME_FREE``.
    ``max_iters``: stop after this many optimizer steps overall (the schedule still
    spans all epochs), saving ``last.pth`` -- an interruption on purpose.
    ``force``: start over in a ``work_dir`` that holds another run (deleting it); without
    it (and without ``resume``) such a folder is refused.
    """
    from sgn.data import build_dataset
    from sgn.data.dataset import loader_batches
    from sgn.engine.evaluate import evaluate_model
    from sgn.models import build_model

    tcfg = train_settings(cfg)
    work_dir = Path(work_dir)
    if max_iters is not None and max_iters < 1:
        raise SGNUserError(f"--max-iters must be at least 1, got {max_iters}")
    info = init_distributed(device)
    prepare_work_dir(work_dir, resume, force, info.is_main)
    set_deterministic(tcfg["deterministic"], info)
    seed = int(tcfg["seed"])
    seed_everything(seed)

    train_set = build_dataset(cfg["data"], "train")
    if len(train_set) == 0:
        raise SGNUserError(f"the train split of {cfg['data']['root']} is empty")
    val_every = int(tcfg["val_every"])
    val_set = build_dataset(cfg["data"], tcfg["val_split"]) if val_every > 0 else None
    batch_size = int(tcfg["batch_size"])
    sampler = ShardedSampler(len(train_set), info.rank, info.world_size, shuffle=True, seed=seed)
    loader = build_loader(train_set, batch_size, sampler, int(tcfg["num_workers"]), seed,
                          pin_memory=info.device.type == "cuda")
    iters_per_epoch = math.ceil(len(sampler) / batch_size)
    epochs = int(tcfg["epochs"])

    model = build_model(cfg).to(info.device)
    optimizer = build_optimizer(model, tcfg)
    scheduler = build_scheduler(optimizer, tcfg, iters_per_epoch)
    amp = tcfg["amp"]
    scaler = torch.amp.GradScaler("cuda") if amp and str(amp).lower() != "bf16" and info.device.type == "cuda" else None

    epoch, iter_in_epoch, global_iter = 0, 0, 0
    best: dict[str, Any] = {"metric": tcfg["best_metric"], "value": None, "epoch": None}
    if resume:
        path = work_dir / "last.pth" if resume == "auto" else Path(resume)
        state = ckpt_io.load_checkpoint(path, map_location="cpu")  # RNG states must stay on the CPU
        for key in ("model", "optimizer", "scheduler", "epoch", "iter_in_epoch", "global_iter", "rng"):
            if key not in state:
                raise SGNUserError(f"checkpoint {path} cannot resume training: no {key!r} state")
        check_checkpoint_fits(state, cfg, path)
        check_resume_config(cfg, state.get("config"), path)
        ckpt_io.load_model_weights(model, state, path)
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        if scaler is not None and state.get("scaler"):
            scaler.load_state_dict(state["scaler"])
        epoch, iter_in_epoch, global_iter = int(state["epoch"]), int(state["iter_in_epoch"]), int(state["global_iter"])
        best = state.get("best", best)
        ckpt_io.set_rng_state(state["rng"])
        if info.is_main:
            log.info("resumed from %s at epoch %d, iteration %d", path, epoch, global_iter)

    ddp_model = wrap_model(model, info, bool(tcfg["find_unused_parameters"]))
    clip_params = [p for _, p in trainable_parameters(model)]

    logger = JsonlLogger(work_dir, enabled=info.is_main, resume_from=global_iter if resume else None)
    if info.is_main:
        import yaml

        from sgn.data.io import write_text_atomic

        write_text_atomic(work_dir / "config.yaml", yaml.safe_dump(cfg, sort_keys=False))

    def save(name: str) -> None:
        if not info.is_main:
            return
        ckpt_io.save_checkpoint(work_dir / name, {
            "model": model.state_dict(), "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(), "scaler": scaler.state_dict() if scaler else None,
            "epoch": epoch, "iter_in_epoch": iter_in_epoch, "global_iter": global_iter,
            "config": cfg, "rng": ckpt_io.rng_state(), "best": best,
        })

    last_val: dict[str, Any] | None = None
    stopped = False
    t_start = time.time()
    try:
        while epoch < epochs and not stopped:
            model.train()
            sampler.set_epoch(epoch, start=iter_in_epoch * batch_size)
            train_set.set_epoch(epoch, seed)  # augmentation: a function of (seed, epoch, sample index)
            loader.generator.manual_seed(seed * 100003 + epoch)  # type: ignore[union-attr]
            bar = None
            if progress and info.is_main:
                from tqdm import tqdm
                bar = tqdm(total=iters_per_epoch, initial=iter_in_epoch, desc=f"epoch {epoch + 1}/{epochs}",
                           dynamic_ncols=True, leave=True)
            t_iter = time.time()
            for batch in loader_batches(loader):
                batch = to_device(batch, info.device)
                optimizer.zero_grad(set_to_none=True)
                total, losses = forward_backward(ddp_model, model, batch, info, amp, scaler)
                values = {k: float(v.detach()) for k, v in losses.items()}
                values["loss"] = float(total.detach())
                if not math.isfinite(values["loss"]) and scaler is None:
                    terms = ", ".join(f"{k}={v:.4g}" for k, v in values.items())
                    # diverged (lr, data): the user's to fix, so a plain one-line error, not a "bug"
                    raise SGNUserError(f"non-finite loss at iteration {global_iter + 1} ({terms})")
                if scaler is not None:
                    scaler.unscale_(optimizer)
                clip = float(tcfg["grad_clip"] or 0)
                if clip > 0:
                    gnorm: float | None = float(torch.nn.utils.clip_grad_norm_(clip_params, clip))
                else:
                    gnorm = None
                lr = float(optimizer.param_groups[0]["lr"])
                if scaler is not None:
                    scaler.step(optimizer)
                    scaler.update()
                else:
                    optimizer.step()
                scheduler.step()
                iter_in_epoch += 1
                global_iter += 1
                now = time.time()
                if global_iter % int(tcfg["log_every"]) == 0 or iter_in_epoch == iters_per_epoch:
                    values = all_reduce_mean_dict(values, info)
                    record = {"type": "train", "epoch": epoch, "iter": iter_in_epoch, "global_iter": global_iter,
                              "lr": lr, "grad_norm": gnorm, "time": now - t_iter, **values}
                    logger.write(record, global_iter, "train")
                if on_iteration is not None:
                    on_iteration(global_iter, values)
                if bar is not None:
                    bar.set_postfix({k.replace("loss_", ""): f"{v:.3f}" for k, v in values.items()}, refresh=False)
                    bar.update(1)
                t_iter = now
                done_epoch = iter_in_epoch >= iters_per_epoch
                if max_iters is not None and global_iter >= max_iters and not done_epoch:
                    stopped = True
                    save("last.pth")
                    break
                every = int(tcfg["checkpoint_every"])
                if every > 0 and global_iter % every == 0 and not done_epoch:
                    save("last.pth")
            if bar is not None:
                bar.close()
            if stopped:
                break
            epoch += 1
            iter_in_epoch = 0
            broadcast_buffers(model, info)
            if val_set is not None and val_every > 0 and (epoch % val_every == 0 or epoch == epochs):
                last_val = evaluate_model(model, cfg, val_set, info, progress=progress,
                                          num_workers=int(tcfg["num_workers"]))
                value = last_val.get(best["metric"])
                rec = {"type": "val", "epoch": epoch - 1, "global_iter": global_iter,
                       **{k: last_val[k] for k in ("iou", "precision", "recall", "miou", "per_class_iou")}}
                logger.write(rec, global_iter, "val")
                if info.is_main:
                    log.info("epoch %d: val IoU %.2f  mIoU %.2f", epoch, 100 * last_val["iou"], 100 * last_val["miou"])
                if value is not None and (best["value"] is None or value > best["value"]):
                    best = {"metric": best["metric"], "value": float(value), "epoch": epoch - 1}
                    save("best.pth")
            save("last.pth")
            if max_iters is not None and global_iter >= max_iters:
                stopped = epoch < epochs
                break
        barrier(info)
    finally:
        logger.close()
    return {"work_dir": str(work_dir), "epoch": epoch, "global_iter": global_iter, "stopped": stopped,
            "best": best, "val": last_val, "seconds": time.time() - t_start, "rank": info.rank,
            "world_size": info.world_size}


# ------------------------------------------------------------------------- command line

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="YAML config (configs/*.yaml)")
    parser.add_argument("--data-root", default=None, help="dataset root (overrides data.root)")
    parser.add_argument("--work-dir", default=None, help="output folder (default work_dirs/<config name>)")
    parser.add_argument("--resume", nargs="?", const="auto", default=None, metavar="CKPT",
                        help="continue from CKPT (default: <work-dir>/last.pth)")
    parser.add_argument("--seed", type=int, default=None, help="overrides train.seed")
    parser.add_argument("--device", default="auto", help="auto | cpu | cuda")
    parser.add_argument("--max-iters", type=int, default=None,
                        help="stop after this many iterations (schedule unchanged); resume later with --resume")
    parser.add_argument("--set", dest="overrides", nargs="+", default=[], metavar="KEY=VALUE",
                        help="override config values, e.g. train.epochs=2 train.num_workers=0")
    parser.add_argument("--force", action="store_true",
                        help="start over in a work dir that holds another run (deletes its checkpoints and log)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    if args.max_iters is not None and args.max_iters < 1:
        raise SGNUserError(f"--max-iters must be at least 1, got {args.max_iters}")
    cfg = load_config(args.config, args.overrides)
    if args.seed is not None:
        cfg.setdefault("train", {})["seed"] = args.seed
    cfg = prepare_config(cfg, args.data_root, sections=("data", "model", "train"))
    work_dir = Path(args.work_dir or Path("work_dirs") / cfg["name"])
    try:
        summary = train(cfg, work_dir, resume=args.resume, device=args.device, max_iters=args.max_iters,
                        progress=not args.no_progress, force=args.force)
    finally:
        from sgn.engine.distributed import cleanup_distributed
        cleanup_distributed()
    if summary["rank"] == 0:
        best = summary["best"]
        msg = f"trained {summary['global_iter']} iterations in {summary['seconds']:.0f} s; checkpoints in {work_dir}"
        if best.get("value") is not None:
            msg += f" (best val {best['metric']} {100 * best['value']:.2f} at epoch {best['epoch'] + 1})"
        print(msg)
    return 0
