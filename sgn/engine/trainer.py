"""The training loop: one step (forward, loss, backward, clip, optimizer, scheduler) and the
epochs around it; everything periodic (logging, checkpoints, validation) is a hook
(``sgn.engine.hooks``) with its own state.

``Trainer.train`` is the whole loop::

    while epoch < epochs:
        hooks.before_epoch
        for batch in loader:
            step = run_step(batch)      # counters advance; the logged values averaged over processes
            hooks.after_step(step)      # log, progress bar, mid-epoch checkpoint
            stop if max_iters is reached mid-epoch (last.pth saved)
        hooks.end_epoch                 # the loader is done (progress bar closes)
        epoch += 1; buffers broadcast
        hooks.after_epoch               # validation, best.pth, last.pth
        stop if max_iters is reached
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch

from sgn.engine import checkpoint as ckpt_io
from sgn.engine.amp import autocast, grad_scaler
from sgn.engine.common import to_device
from sgn.engine.distributed import DistInfo, ShardedSampler, all_reduce_mean_dict, barrier, broadcast_buffers
from sgn.engine.optim import trainable_parameters
from sgn.errors import SGNUserError, loader_batches


class TrainSettings:
    """A run's settings: ``config`` (the whole config, saved in every checkpoint) and each
    ``train`` key as an attribute (``settings.lr``), defaults filled from the config table."""

    def __init__(self, config: Mapping[str, Any]):
        from sgn.configs.schema import settings

        self.config = config
        self.train: dict[str, Any] = settings(config, "train")

    def __getattr__(self, name: str) -> Any:
        train = self.__dict__.get("train", {})
        if name in train:
            return train[name]
        raise AttributeError(f"no train setting {name!r}")


def wrap_model(model: torch.nn.Module, info: DistInfo, find_unused_parameters: bool = False) -> torch.nn.Module:
    """DistributedDataParallel around ``model`` in a multi-process run, else ``model`` itself.
    SGN uses every trainable parameter in every step, so DDP needs no unused-parameter search."""
    if not info.distributed:
        return model
    # The 1-channel transposed convolutions of the SVPN's U-Net get weight gradients whose strides
    # differ from the weights' on size-1 dimensions only (the same memory layout); DDP's exact
    # stride check reports that at the first backward as a performance problem. It is none.
    warnings.filterwarnings("ignore", message="Grad strides do not match bucket view strides")
    return torch.nn.parallel.DistributedDataParallel(
        model, device_ids=[info.device.index] if info.device.type == "cuda" else None,
        find_unused_parameters=find_unused_parameters)


def forward_backward(ddp_model: torch.nn.Module, model: torch.nn.Module, batch: Mapping[str, Any],
                     info: DistInfo, amp: Any = False, scaler: torch.amp.GradScaler | None = None
                     ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """One forward and backward pass; gradients land in ``model``'s parameters.

    The forward runs through the DDP wrapper (so backward averages gradients over
    processes); the loss is the model's own ``loss`` (sum of its terms), scaled by
    ``scaler`` (default: :func:`sgn.engine.amp.grad_scaler` of ``amp``). ``amp`` counts on
    CUDA only.
    """
    amp = amp if info.device.type == "cuda" else False
    scaler = grad_scaler(info.device, amp) if scaler is None else scaler
    with autocast(info.device, amp):
        out = ddp_model(batch)
        losses = model.loss(out, batch)
    total = sum(losses.values())
    scaler.scale(total).backward()
    return total, losses


@dataclass(frozen=True)
class Step:
    """What one optimizer step reports to the hooks: ``values`` (each loss term and ``loss``,
    floats, this process's), the gradient norm before clipping (None without clipping), the
    learning rate the step used, and on the steps that are logged ``averaged``: the values
    averaged over the processes (None on the other steps)."""

    values: dict[str, float]
    grad_norm: float | None
    lr: float
    averaged: dict[str, float] | None = None

    @property
    def shown(self) -> dict[str, float]:
        """The values to show: averaged where they were, else this process's."""
        return self.averaged if self.averaged is not None else self.values


@dataclass
class Progress:
    """Where the run is: ``epoch`` (completed epochs), ``iter_in_epoch``, ``global_iter``
    (optimizer steps overall), and the best validation result so far."""

    epoch: int = 0
    iter_in_epoch: int = 0
    global_iter: int = 0
    best: dict[str, Any] = field(default_factory=dict)


class Trainer:
    """Owns the model, its optimizer, scheduler and loader, the run's progress and its hooks."""

    def __init__(self, model: torch.nn.Module, optimizer: torch.optim.Optimizer, scheduler: Any,
                 loader: Any, sampler: ShardedSampler, train_set: Any, info: DistInfo,
                 settings: TrainSettings, work_dir: Path):
        self.model = model
        self.ddp_model = wrap_model(model, info, bool(settings.find_unused_parameters))
        if settings.compile:  # the forward compiled; loss, checkpoints and validation use the model itself
            from sgn.models.export import compile_model

            self.ddp_model = compile_model(self.ddp_model)
        self.optimizer = optimizer
        self.scheduler = scheduler
        self.loader = loader
        self.sampler = sampler
        self.train_set = train_set
        self.info = info
        self.settings = settings
        self.work_dir = work_dir
        self.epochs = int(settings.epochs)
        self.iters_per_epoch = math.ceil(len(sampler) / int(settings.batch_size))
        self.amp = settings.amp if info.device.type == "cuda" else False  # autocast runs on CUDA only
        self.scaler = grad_scaler(info.device, self.amp)
        self.clip = float(settings.grad_clip or 0)
        self.clip_params = [p for _, p in trainable_parameters(model)]
        self.progress = Progress(best={"metric": settings.best_metric, "value": None, "epoch": None})
        self.hooks: list[Any] = []
        self.stopping = False  # max_iters reached in the middle of an epoch
        self.last_saved: dict[str, Any] | None = None  # the newest last.pth this run wrote
        self.resumed_from: int | None = None

    # ------------------------------------------------------------------ the loop

    def train(self, max_iters: int | None = None) -> bool:
        """Run the remaining epochs; True when ``max_iters`` stopped the run before its end."""
        try:
            stopped = self._epochs(max_iters)
            barrier(self.info)
            return stopped
        finally:
            self._call("after_train")

    def _epochs(self, max_iters: int | None) -> bool:
        p = self.progress
        while p.epoch < self.epochs:
            self._begin_epoch()
            for batch in loader_batches(self.loader):
                step = self.run_step(batch)
                self.stopping = self.reached(max_iters) and not self.epoch_done
                self._call("after_step", step)
                if self.stopping:
                    break
            self._call("end_epoch")
            if self.stopping:  # mid-epoch: last.pth holds the position inside the epoch
                self.save("last.pth")
                return True
            self._end_epoch()
            if self.reached(max_iters):
                return p.epoch < self.epochs
        return False

    def reached(self, max_iters: int | None) -> bool:
        """The stop rule: ``max_iters`` optimizer steps done overall."""
        return max_iters is not None and self.progress.global_iter >= max_iters

    def run_step(self, batch: Mapping[str, Any]) -> Step:
        """Forward, loss, backward, gradient clipping, optimizer and scheduler steps for one
        batch; a non-finite loss (without a loss scaler to skip it) is the user's error."""
        batch = to_device(batch, self.info.device)
        self.optimizer.zero_grad(set_to_none=True)
        total, losses = forward_backward(self.ddp_model, self.model, batch, self.info, self.amp, self.scaler)
        values = {k: float(v.detach()) for k, v in losses.items()}
        values["loss"] = float(total.detach())
        if not math.isfinite(values["loss"]) and not self.scaler.is_enabled():
            terms = ", ".join(f"{k}={v:.4g}" for k, v in values.items())
            # diverged (lr, data): the user's to fix, so a plain one-line error, not a "bug"
            raise SGNUserError(f"non-finite loss at iteration {self.progress.global_iter + 1} ({terms})")
        self.scaler.unscale_(self.optimizer)
        gnorm = float(torch.nn.utils.clip_grad_norm_(self.clip_params, self.clip)) if self.clip > 0 else None
        lr = float(self.optimizer.param_groups[0]["lr"])
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.scheduler.step()
        self.progress.iter_in_epoch += 1
        self.progress.global_iter += 1
        logged = self.progress.global_iter % int(self.settings.log_every) == 0 or self.epoch_done
        averaged = None
        if logged:  # a collective: every process logs the same steps
            mean = all_reduce_mean_dict(values, self.info)
            averaged = {k: mean[k] for k in values}
        return Step(values, gnorm, lr, averaged)

    @property
    def epoch_done(self) -> bool:
        """The current epoch's last step has run."""
        return self.progress.iter_in_epoch >= self.iters_per_epoch

    def _begin_epoch(self) -> None:
        p = self.progress
        seed = int(self.settings.seed)
        self.model.train()
        self.sampler.set_epoch(p.epoch, start=p.iter_in_epoch * int(self.settings.batch_size))
        self.train_set.set_epoch(p.epoch, seed)  # augmentation: a function of (seed, epoch, sample index)
        self.loader.generator.manual_seed(seed * 100003 + p.epoch)
        self._call("before_epoch")

    def _end_epoch(self) -> None:
        p = self.progress
        p.epoch, p.iter_in_epoch = p.epoch + 1, 0
        broadcast_buffers(self.model, self.info)
        self._call("after_epoch")

    def _call(self, event: str, *args: Any) -> None:
        for hook in self.hooks:
            getattr(hook, event)(self, *args)

    # ------------------------------------------------------------------ state

    def save(self, name: str) -> None:
        """Everything a resumed run needs, as ``<work_dir>/<name>`` (rank 0 writes; atomic)."""
        if not self.info.is_main:
            return
        p = self.progress
        ckpt_io.save_checkpoint(self.work_dir / name, {
            "model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "scaler": self.scaler.state_dict() if self.scaler.is_enabled() else None,
            "epoch": p.epoch, "iter_in_epoch": p.iter_in_epoch, "global_iter": p.global_iter,
            "config": self.settings.config, "rng": ckpt_io.rng_state(), "best": p.best,
        })
        if name == "last.pth":
            self.last_saved = {"path": self.work_dir / name, "epoch": p.epoch, "global_iter": p.global_iter}

    def load_state(self, state: Mapping[str, Any], path: Path) -> None:
        """Continue from a checkpoint ``save`` wrote (checked against the config by the caller)."""
        ckpt_io.load_model_weights(self.model, state, path)
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        if self.scaler.is_enabled() and state.get("scaler"):
            self.scaler.load_state_dict(state["scaler"])
        p = self.progress
        p.epoch, p.iter_in_epoch, p.global_iter = int(state["epoch"]), int(state["iter_in_epoch"]), int(state["global_iter"])
        p.best = state.get("best", p.best)
        self.resumed_from = p.global_iter
        ckpt_io.set_rng_state(state["rng"])

    def register(self, hooks: Sequence[Any]) -> None:
        """Add hooks, called in this order at each event."""
        self.hooks.extend(hooks)
