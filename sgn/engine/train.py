"""``sgn train``: a run's set-up around the training loop (SPEC §10); the loop and its step
are ``sgn.engine.trainer``, its periodic parts ``sgn.engine.hooks``.

AdamW + per-iteration cosine schedule with linear warmup, global-norm gradient
clipping, validation every ``train.val_every`` epochs, ``last.pth`` / ``best.pth``
checkpoints, a JSON-lines log (``<work_dir>/log.jsonl``), its learning curves as a PNG
(``<work_dir>/curves.png``, refreshed while training) and optional TensorBoard.
Multi-process with ``torchrun`` (see ``sgn.engine.distributed``).

Resuming is exact: the checkpoint holds the model, optimizer, scheduler, RNG states
and the position inside the epoch; the data order of an epoch depends only on
``(seed, epoch)``, so a resumed run reads the same remaining batches and produces
the same losses as an uninterrupted one (bit-for-bit on CPU).
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import time
from pathlib import Path
from typing import Any, Callable, Mapping

import torch
from torch.utils.data import DataLoader

from sgn.configs import load_config
from sgn.engine import checkpoint as ckpt_io
from sgn.engine.common import prepare_config, seed_everything, worker_init_fn
from sgn.engine.distributed import DistInfo, ShardedSampler, init_distributed
from sgn.engine.hooks import (Callback, EpochCheckpoint, JsonlLogger, LearningCurves, MetricsLog, PeriodicCheckpoint,
                              ProgressBar, Validation)
from sgn.engine.optim import build_optimizer, build_scheduler
from sgn.engine.plots import CURVES
from sgn.engine.trainer import Trainer, TrainSettings
from sgn.errors import SGNUserError, user_errors
from sgn.options import add_data_root, add_device, add_no_progress, add_num_workers, check_num_workers

log = logging.getLogger(__name__)

def build_loader(dataset, batch_size: int, sampler: ShardedSampler, num_workers: int, seed: int,
                 pin_memory: bool) -> DataLoader:
    from sgn.data import collate

    g = torch.Generator()
    g.manual_seed(seed)
    return DataLoader(dataset, batch_size=batch_size, sampler=sampler, num_workers=num_workers,
                      collate_fn=collate, pin_memory=pin_memory, drop_last=False,
                      worker_init_fn=worker_init_fn if num_workers > 0 else None, generator=g)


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


RUN_FILES = ("last.pth", "best.pth", "log.jsonl")


def prepare_work_dir(work_dir: Path, resume: str | None, force: bool, is_main: bool) -> None:
    """Refuse a fresh run into a folder holding another run's checkpoints or log unless
    ``force`` (which deletes them: a stale best.pth would outlive the new run); remove the
    temporary files a killed checkpoint write left."""
    from sgn.data.io import check_output_path, remove_stale_temporaries

    check_output_path(work_dir, folder=True)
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
            if (work_dir / CURVES).is_file():  # the old run's, drawn again as the new one trains
                (work_dir / CURVES).unlink()
            if (work_dir / "tb").is_dir():
                shutil.rmtree(work_dir / "tb")
            log.info("--force: deleted %s of the previous run in %s", ", ".join(found), work_dir)
    if is_main:
        for p in remove_stale_temporaries(work_dir, ("last.pth", "best.pth", "config.yaml", CURVES)):
            log.info("removed %s (left by a write that was killed)", p)


def check_resume_config(cfg: Mapping[str, Any], saved: Mapping[str, Any] | None, path: Path) -> None:
    """A resumed run continues the saved schedule, data and model: a config that changes any
    key but the config table's resume-free ones (``train.lr``, ``train.epochs``,
    ``data.flip_prob``, ``model.svpn.scales``, ...; defaults filled on both sides) is refused,
    not silently ignored."""
    from sgn.configs.schema import config_differences, describe_differences, resume_free_keys

    if not isinstance(saved, Mapping):
        return
    diffs = config_differences(cfg, saved, ("data", "model", "train"), ignore=resume_free_keys())
    if diffs:
        raise SGNUserError(f"cannot resume from {path} with a changed config ({describe_differences(diffs)}); "
                           "resume with the checkpoint's settings or start a new run with --force")


def train(cfg: dict[str, Any], work_dir: str | Path, resume: str | None = None, device: str = "auto",
          max_iters: int | None = None, progress: bool = True,
          on_iteration: Callable[[int, dict[str, float]], None] | None = None, force: bool = False) -> dict[str, Any]:
    """Train ``cfg`` (already prepared) into ``work_dir``; returns a summary dict.

    ``resume``: a checkpoint path, or ``"auto"`` for ``<work_dir>/last.pth``; its config
    must match ``cfg`` except for the config table's resume-free keys.
    ``max_iters``: stop after this many optimizer steps overall (the schedule still
    spans all epochs), saving ``last.pth`` -- an interruption on purpose.
    ``force``: start over in a ``work_dir`` that holds another run (deleting it); without
    it (and without ``resume``) such a folder is refused.
    """
    settings = TrainSettings(cfg)
    work_dir = Path(work_dir)
    if max_iters is not None and max_iters < 1:
        raise SGNUserError(f"--max-iters must be at least 1, got {max_iters}")
    info = init_distributed(device)
    prepare_work_dir(work_dir, resume, force, info.is_main)
    set_deterministic(settings.deterministic, info)
    seed_everything(int(settings.seed))

    trainer = build_trainer(settings, info, work_dir)
    if resume:
        path = work_dir / "last.pth" if resume == "auto" else Path(resume)
        state = ckpt_io.read_checkpoint(path)  # on the CPU: so must the RNG states be
        for key in ("model", "optimizer", "scheduler", "epoch", "iter_in_epoch", "global_iter", "rng"):
            if key not in state:
                raise SGNUserError(f"checkpoint {path} cannot resume training: no {key!r} state")
        ckpt_io.check_checkpoint_fits(state, cfg, path)
        check_resume_config(cfg, state.get("config"), path)
        trainer.load_state(state, path)
        if info.is_main:
            log.info("resumed from %s at epoch %d, iteration %d", path, trainer.progress.epoch,
                     trainer.progress.global_iter)

    logger = JsonlLogger(work_dir, enabled=info.is_main, resume_from=trainer.progress.global_iter if resume else None)
    if info.is_main:
        import yaml

        from sgn.data.io import write_text_atomic

        write_text_atomic(work_dir / "config.yaml", yaml.safe_dump(cfg, sort_keys=False))
    val_every = int(settings.val_every)
    validation = Validation(build_dataset_for(cfg, settings.val_split) if val_every > 0 else None, val_every,
                            logger, progress, int(settings.num_workers))
    trainer.register([MetricsLog(logger)] + ([Callback(on_iteration)] if on_iteration is not None else [])
                     + [ProgressBar(progress and info.is_main), PeriodicCheckpoint(int(settings.checkpoint_every)),
                        validation, EpochCheckpoint(), LearningCurves(work_dir, info.is_main, str(cfg.get("name", "")))])
    t_start = time.time()
    start_iter = trainer.progress.global_iter
    try:
        stopped = trainer.train(max_iters)
    except KeyboardInterrupt:
        raise TrainingInterrupted(trainer) from None
    p = trainer.progress
    return {"work_dir": str(work_dir), "epoch": p.epoch, "global_iter": p.global_iter, "stopped": stopped,
            "start_iter": start_iter, "total_iters": trainer.epochs * trainer.iters_per_epoch,
            "best": p.best, "val": validation.last, "seconds": time.time() - t_start, "rank": info.rank,
            "world_size": info.world_size}


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during training, with where the run was and what its last saved checkpoint holds."""

    def __init__(self, trainer: Trainer):
        p = trainer.progress
        self.work_dir = trainer.work_dir
        self.global_iter = p.global_iter
        self.saved = trainer.last_saved  # {"path", "epoch", "global_iter"} of the newest last.pth, or None
        last = trainer.work_dir / "last.pth"
        if self.saved is None and last.is_file():  # a resumed run that had not saved yet
            self.saved = {"path": last, "epoch": None, "global_iter": trainer.resumed_from}
        super().__init__(self.describe())

    def describe(self, resume_command: str | None = None) -> str:
        msg = f"interrupted after iteration {self.global_iter}"
        if self.saved is None:
            return msg + ("; no checkpoint was saved yet (last.pth is written at the end of every epoch, and every "
                          "train.checkpoint_every iterations when set), so a new run starts from the beginning")
        at = f" (iteration {self.saved['global_iter']})" if self.saved.get("global_iter") is not None else ""
        msg += f"; the last checkpoint is {self.saved['path']}{at}"
        return msg + (f"; continue with: {resume_command}" if resume_command else "; continue with --resume")


def build_dataset_for(cfg: Mapping[str, Any], split: str) -> Any:
    from sgn.data import build_dataset

    return build_dataset(cfg["data"], split)


def build_trainer(settings: TrainSettings, info: DistInfo, work_dir: Path) -> Trainer:
    """The train split's loader, the model on its device, its optimizer and schedule."""
    from sgn.models import build_model

    cfg = settings.config
    train_set = build_dataset_for(cfg, "train")
    if len(train_set) == 0:
        raise SGNUserError(f"the train split of {cfg['data']['root']} is empty")
    seed, batch_size = int(settings.seed), int(settings.batch_size)
    sampler = ShardedSampler(len(train_set), info.rank, info.world_size, shuffle=True, seed=seed)
    loader = build_loader(train_set, batch_size, sampler, int(settings.num_workers), seed,
                          pin_memory=info.device.type == "cuda")
    with user_errors(ValueError):  # the config was checked: what the model refuses is the config's
        model = build_model(cfg).to(info.device)
    optimizer = build_optimizer(model, settings.train)
    scheduler = build_scheduler(optimizer, settings.train, math.ceil(len(sampler) / batch_size))
    return Trainer(model, optimizer, scheduler, loader, sampler, train_set, info, settings, work_dir)


# ------------------------------------------------------------------------- command line

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="YAML config (a path or a packaged name)")
    add_data_root(parser)
    parser.add_argument("--work-dir", default=None, help="output folder (default work_dirs/<config name>)")
    parser.add_argument("--resume", nargs="?", const="auto", default=None, metavar="CKPT",
                        help="continue from CKPT (default: <work-dir>/last.pth)")
    parser.add_argument("--seed", type=int, default=None, help="overrides train.seed")
    add_device(parser, "auto")
    add_num_workers(parser, None, "data-loader worker processes (overrides train.num_workers, default 4)")
    parser.add_argument("--max-iters", type=int, default=None,
                        help="stop after this many iterations (schedule unchanged); resume later with --resume")
    parser.add_argument("--set", dest="overrides", nargs="+", default=[], metavar="KEY=VALUE",
                        help="override config values, e.g. train.epochs=2 train.num_workers=0")
    parser.add_argument("--force", action="store_true",
                        help="start over in a work dir that holds another run (deletes its checkpoints and log)")
    add_no_progress(parser)


def resume_command(args: argparse.Namespace, work_dir: Path) -> str:
    """The ``sgn train`` command line that continues the run ``args`` started in ``work_dir``."""
    import shlex

    argv = ["sgn", "train", "--config", str(args.config), "--work-dir", str(work_dir), "--resume"]
    if args.data_root is not None:
        argv += ["--data-root", str(args.data_root)]
    if args.overrides:
        argv += ["--set", *args.overrides]
    return shlex.join(argv)


def run(args: argparse.Namespace) -> int:
    if args.max_iters is not None and args.max_iters < 1:
        raise SGNUserError(f"--max-iters must be at least 1, got {args.max_iters}")
    check_num_workers(args.num_workers)
    cfg = load_config(args.config, args.overrides)
    if args.seed is not None:
        cfg.setdefault("train", {})["seed"] = args.seed
    if args.num_workers is not None:
        cfg.setdefault("train", {})["num_workers"] = args.num_workers
    from sgn.configs import resolve_config

    cfg = prepare_config(cfg, args.data_root, sections=("data", "model", "train"),
                         source=f"config {resolve_config(args.config)}")
    work_dir = Path(args.work_dir or Path("work_dirs") / cfg["name"])
    try:
        summary = train(cfg, work_dir, resume=args.resume, device=args.device, max_iters=args.max_iters,
                        progress=not args.no_progress, force=args.force)
    except TrainingInterrupted as exc:
        raise KeyboardInterrupt(exc.describe(resume_command(args, work_dir))) from None
    finally:
        from sgn.engine.distributed import cleanup_distributed
        cleanup_distributed()
    if summary["rank"] == 0:
        best = summary["best"]
        done, start = summary["global_iter"], summary["start_iter"]
        if args.resume and done == start and not summary["stopped"]:
            print(f"already complete: the run in {work_dir} has done all {done} iterations of its schedule, "
                  "nothing to do (--force starts it over)")
            return 0
        msg = f"trained {done - start} iterations in {summary['seconds']:.0f} s"
        if start:  # a resumed run: this run's share, not the earlier run's
            msg += f" (iterations {start + 1}-{done} of {summary['total_iters']}, resumed at {start})"
        elif summary["stopped"]:
            msg += f" (of {summary['total_iters']}; continue with --resume)"
        msg += f"; checkpoints in {work_dir}"
        if best.get("value") is not None:
            msg += f" (best val {best['metric']} {100 * best['value']:.2f} at epoch {best['epoch'] + 1})"
        print(msg)
    return 0
