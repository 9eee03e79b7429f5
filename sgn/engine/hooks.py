"""The periodic parts of training, each with its own state: the metrics log, the progress
bar, mid-epoch checkpoints, validation with the best checkpoint, the learning-curve plot and
the epoch's last.pth.

A hook has five events (``Hook`` does nothing at each): ``before_epoch``, ``after_step``
(with the step's :class:`sgn.engine.trainer.Step`), ``end_epoch`` (the loader is done, or the
run stops mid-epoch), ``after_epoch`` (the epoch counted: ``trainer.progress.epoch`` is the
number of completed epochs) and ``after_train`` (always, also on errors). The trainer calls
them in the order it was given them.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any, Callable, Mapping

from sgn.data.io import write_text_atomic

log = logging.getLogger(__name__)


class Hook:
    """Does nothing at each event; subclasses override the events they need."""

    def before_epoch(self, trainer: Any) -> None:
        pass

    def after_step(self, trainer: Any, step: Any) -> None:
        pass

    def end_epoch(self, trainer: Any) -> None:
        pass

    def after_epoch(self, trainer: Any) -> None:
        pass

    def after_train(self, trainer: Any) -> None:
        pass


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
        # the records kept (none for a fresh run) replace the file at once, then the run appends
        write_text_atomic(path, "".join(line + "\n" for line in kept))
        self.file = open(path, "a")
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


class MetricsLog(Hook):
    """At the steps the trainer averages over processes (every ``train.log_every`` steps and each
    epoch's last): those values, the learning rate, the gradient norm and the time since the
    last record, as a ``train`` record of ``logger``."""

    def __init__(self, logger: JsonlLogger):
        self.logger = logger
        self.t_last = time.time()

    def before_epoch(self, trainer: Any) -> None:
        self.t_last = time.time()

    def after_step(self, trainer: Any, step: Any) -> None:
        p = trainer.progress
        now = time.time()
        if step.averaged is not None:
            record = {"type": "train", "epoch": p.epoch, "iter": p.iter_in_epoch, "global_iter": p.global_iter,
                      "lr": step.lr, "grad_norm": step.grad_norm, "time": now - self.t_last, **step.averaged}
            self.logger.write(record, p.global_iter, "train")
        self.t_last = now

    def after_train(self, trainer: Any) -> None:
        self.logger.close()


class Callback(Hook):
    """``fn(global_iter, values)`` after every step (tests and notebooks watch the run)."""

    def __init__(self, fn: Callable[[int, dict[str, float]], None]):
        self.fn = fn

    def after_step(self, trainer: Any, step: Any) -> None:
        self.fn(trainer.progress.global_iter, step.shown)


class ProgressBar(Hook):
    """A tqdm bar per epoch on rank 0, the loss terms beside it."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.bar = None

    def before_epoch(self, trainer: Any) -> None:
        if not self.enabled:
            return
        from tqdm import tqdm

        p = trainer.progress
        self.bar = tqdm(total=trainer.iters_per_epoch, initial=p.iter_in_epoch,
                        desc=f"epoch {p.epoch + 1}/{trainer.epochs}", dynamic_ncols=True, leave=True)

    def after_step(self, trainer: Any, step: Any) -> None:
        if self.bar is not None:
            self.bar.set_postfix({k.replace("loss_", ""): f"{v:.3f}" for k, v in step.shown.items()}, refresh=False)
            self.bar.update(1)

    def end_epoch(self, trainer: Any) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    after_train = end_epoch


class PeriodicCheckpoint(Hook):
    """``last.pth`` every ``every`` steps within an epoch (0: never; the epoch's end saves it,
    and so does a stop at ``max_iters``)."""

    def __init__(self, every: int):
        self.every = every

    def after_step(self, trainer: Any, step: Any) -> None:
        gi = trainer.progress.global_iter
        if self.every > 0 and gi % self.every == 0 and not trainer.epoch_done and not trainer.stopping:
            trainer.save("last.pth")


class Validation(Hook):
    """Every ``every`` epochs and after the last: the metrics on ``val_set`` (a ``val``
    record of ``logger``), and ``best.pth`` when the best metric improves."""

    def __init__(self, val_set: Any, every: int, logger: JsonlLogger, progress: bool, num_workers: int):
        self.val_set = val_set
        self.every = every
        self.logger = logger
        self.progress = progress
        self.num_workers = num_workers
        self.last: dict[str, Any] | None = None

    def after_epoch(self, trainer: Any) -> None:
        from sgn.engine.inference import evaluate_model

        p = trainer.progress
        if self.val_set is None or self.every <= 0 or not (p.epoch % self.every == 0 or p.epoch == trainer.epochs):
            return
        self.last = result = evaluate_model(trainer.model, trainer.settings.config, self.val_set, trainer.info,
                                            progress=self.progress, num_workers=self.num_workers)
        best = p.best
        value = result.get(best["metric"])
        rec = {"type": "val", "epoch": p.epoch - 1, "global_iter": p.global_iter,
               **{k: result[k] for k in ("iou", "precision", "recall", "miou", "per_class_iou")}}
        self.logger.write(rec, p.global_iter, "val")
        if trainer.info.is_main:
            log.info("epoch %d: val IoU %.2f  mIoU %.2f (%d classes)", p.epoch, 100 * result["iou"],
                     100 * result["miou"], len(result["per_class_iou"]))
        if value is not None and (best["value"] is None or value > best["value"]):
            p.best = {"metric": best["metric"], "value": float(value), "epoch": p.epoch - 1}
            trainer.save("best.pth")


class LearningCurves(Hook):
    """``<work_dir>/curves.png`` (:func:`sgn.engine.plots.plot_learning_curves` of ``log.jsonl``:
    each loss term, the learning rate, validation IoU / mIoU) on rank 0, refreshed while the run
    trains, at most every ``every_s`` seconds (after a step or an epoch, its validation included;
    a drawing takes about half a second), and when the run ends. A resumed run's curves start at
    the first iteration: the log keeps the earlier records. Plotting reads the log only: the
    run's results do not depend on it."""

    def __init__(self, work_dir: Path, enabled: bool, title: str = "", every_s: float = 30.0):
        from sgn.engine.plots import CURVES

        self.path = work_dir / CURVES
        self.log = work_dir / "log.jsonl"
        self.enabled = enabled
        self.title = title
        self.every_s = every_s
        self.t_last = time.monotonic()
        self.stepped = False

    def draw(self) -> None:
        from sgn.engine.plots import plot_learning_curves

        if self.enabled:
            plot_learning_curves(self.log, self.path, self.title)
            self.t_last = time.monotonic()

    def after_step(self, trainer: Any, step: Any) -> None:
        self.stepped = True
        self.after_epoch(trainer)

    def after_epoch(self, trainer: Any) -> None:
        if time.monotonic() - self.t_last >= self.every_s:
            self.draw()

    def after_train(self, trainer: Any) -> None:
        if self.stepped or not self.path.is_file():  # a finished run resumed: nothing new to draw
            self.draw()


class EpochCheckpoint(Hook):
    """``last.pth`` after every epoch (after validation, so it holds the best result too)."""

    def after_epoch(self, trainer: Any) -> None:
        trainer.save("last.pth")
