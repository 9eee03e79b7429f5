"""Semantic scene completion metrics (SemanticKITTI SSC definition, SPEC §11).

Everything is derived from one exact integer confusion matrix per evaluation range
(``cm[gt, pred]``, int64), accumulated over a whole split before any division, so
counts never drift and two halves of a split merge into exactly the whole
(``SSCMetric.merge``; across processes ``sgn.engine.distributed.all_reduce_metric``).

- Completion (occupied = class != 0): ``TP = sum cm[1:, 1:]``, ``FP = sum cm[0, 1:]``,
  ``FN = sum cm[1:, 0]``; precision, recall and IoU from those.
- Semantic: ``IoU_c = TP_c / (TP_c + FP_c + FN_c + 1e-5)`` (the reference's epsilon);
  ``mIoU`` = mean over the non-empty classes 1..K-1.
- Voxels with ground truth 255 (ignore / invalid) are excluded from every count.
- No ranges (``ranges=()``, NYUv2 as MonoScene reports it): one window, the whole volume,
  under the key ``"all"``.
- Ranges: the benchmark's 12.8 / 25.6 / 51.2 m windows in front of the car set the
  ground truth to ignore outside ``x < r / s`` and ``|y - Y/2| < r / (2 s)`` (index space),
  s = voxel size; on the SemanticKITTI grid that is SPEC §11's 25.6 m window
  ``x < 128, 64 <= y < 192`` and the 12.8 m window ``x < 64, 96 <= y < 160``.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import torch

from sgn.configs.schema import dataset_default
from sgn.data.classes import IGNORE_INDEX

# the SemanticKITTI benchmark's windows (metres), the config table's data.eval_ranges default
DEFAULT_RANGES: tuple[float, ...] = tuple(dataset_default("semantickitti", "eval_ranges"))
SEMANTIC_EPS = 1e-5
WHOLE_VOLUME = "all"  # the key of the one window of a metric without ranges


def range_key(r: float) -> str:
    """``12.8`` -> ``"12.8"``: the key of a range in metric dicts."""
    return f"{float(r):.1f}"


def range_window(grid_size: Sequence[int], voxel_size: float, r: float) -> tuple[int, int, int]:
    """Index window ``(x_end, y_start, y_end)`` of the ``r`` metre range.

    Voxels with ``x < x_end`` and ``y_start <= y < y_end`` are inside; the window is
    clipped to the grid, so a range larger than the volume is the whole volume.
    """
    X, Y = int(grid_size[0]), int(grid_size[1])
    n_x = int(round(r / voxel_size))
    half_y = int(round(r / (2.0 * voxel_size)))
    x_end = min(X, n_x)
    y_start = max(0, Y // 2 - half_y)
    y_end = min(Y, Y // 2 + half_y)
    return x_end, y_start, y_end


def confusion_matrix(pred: torch.Tensor | np.ndarray, gt: torch.Tensor | np.ndarray,
                     num_classes: int) -> torch.Tensor:
    """Exact confusion matrix ``[K, K]`` int64, rows = ground truth, columns = prediction.

    ``pred`` and ``gt`` have the same shape (any); ``gt == 255`` is ignored. Predictions
    must be in ``[0, K)``; a ground truth outside ``[0, K) ∪ {255}`` is an error.
    """
    pred_t = torch.as_tensor(pred)
    gt_t = torch.as_tensor(gt)
    if pred_t.shape != gt_t.shape:
        raise ValueError(f"prediction shape {tuple(pred_t.shape)} != ground truth shape {tuple(gt_t.shape)}")
    pred_t = pred_t.reshape(-1).to(torch.int64)
    gt_t = gt_t.reshape(-1).to(device=pred_t.device, dtype=torch.int64)
    valid = gt_t != IGNORE_INDEX
    gt_v = gt_t[valid]
    pred_v = pred_t[valid]
    if gt_v.numel():
        if int(gt_v.min()) < 0 or int(gt_v.max()) >= num_classes:
            raise ValueError(f"ground truth has labels outside [0, {num_classes}) and {IGNORE_INDEX}")
        if int(pred_v.min()) < 0 or int(pred_v.max()) >= num_classes:
            raise ValueError(f"prediction has labels outside [0, {num_classes})")
    counts = torch.bincount(gt_v * num_classes + pred_v, minlength=num_classes * num_classes)
    return counts.reshape(num_classes, num_classes).cpu()


def scores_from_confusion(cm: torch.Tensor | np.ndarray,
                          class_names: Sequence[str] | None = None) -> dict[str, Any]:
    """Completion and semantic scores (fractions in [0, 1]) of one confusion matrix."""
    cm_np = np.asarray(torch.as_tensor(cm).cpu().numpy(), dtype=np.int64)
    K = cm_np.shape[0]
    names = list(class_names) if class_names is not None else [str(c) for c in range(K)]
    if len(names) != K:
        raise ValueError(f"{len(names)} class names for a {K}-class confusion matrix")
    tp = int(cm_np[1:, 1:].sum())
    fp = int(cm_np[0, 1:].sum())
    fn = int(cm_np[1:, 0].sum())
    precision = tp / (tp + fp) if tp + fp else 0.0
    recall = tp / (tp + fn) if tp + fn else 0.0
    iou = tp / (tp + fp + fn) if tp + fp + fn else 0.0
    tp_c = np.diag(cm_np).astype(np.float64)
    fp_c = cm_np.sum(axis=0) - tp_c
    fn_c = cm_np.sum(axis=1) - tp_c
    iou_c = tp_c / (tp_c + fp_c + fn_c + SEMANTIC_EPS)
    miou = float(iou_c[1:].mean()) if K > 1 else 0.0
    return {
        "iou": float(iou),
        "precision": float(precision),
        "recall": float(recall),
        "miou": miou,
        "per_class_iou": {names[c]: float(iou_c[c]) for c in range(1, K)},
        "counts": {"tp": tp, "fp": fp, "fn": fn, "valid_voxels": int(cm_np.sum())},
        "confusion": cm_np.tolist(),  # [K][K] voxel counts, rows ground truth (sgn eval --plots draws it)
    }


class SSCMetric:
    """Accumulates SSC confusion matrices over a split, one per evaluation range.

    >>> m = SSCMetric(num_classes=20, class_names=names, grid_size=(256, 256, 32))
    >>> m.update(pred, gt)        # [B, X, Y, Z] or [X, Y, Z]; pred = argmax ids
    >>> m.compute()               # {"iou", "precision", "recall", "miou", "per_class_iou", "ranges": {...}}
    """

    def __init__(self, num_classes: int, class_names: Sequence[str] | None = None,
                 grid_size: Sequence[int] = (256, 256, 32), voxel_size: float = 0.2,
                 ranges: Iterable[float] = DEFAULT_RANGES):
        """``ranges``: metres of the evaluation windows; empty: the whole volume (key ``"all"``)."""
        self.num_classes = int(num_classes)
        self.class_names = list(class_names) if class_names is not None else [str(c) for c in range(num_classes)]
        if len(self.class_names) != self.num_classes:
            raise ValueError(f"{len(self.class_names)} class names for {self.num_classes} classes")
        self.grid_size = tuple(int(g) for g in grid_size)
        self.voxel_size = float(voxel_size)
        self.ranges = sorted(float(r) for r in ranges)
        if self.ranges:
            self.windows = {range_key(r): range_window(self.grid_size, self.voxel_size, r) for r in self.ranges}
        else:  # no range split: the whole volume
            self.windows = {WHOLE_VOLUME: (self.grid_size[0], 0, self.grid_size[1])}
        # The largest range is the headline ("top level") result.
        self.main_range = range_key(self.ranges[-1]) if self.ranges else WHOLE_VOLUME
        self.reset()

    def reset(self) -> None:
        K = self.num_classes
        self.confusion = {k: torch.zeros(K, K, dtype=torch.int64) for k in self.windows}
        self.num_samples = 0

    def update(self, pred: torch.Tensor | np.ndarray, gt: torch.Tensor | np.ndarray) -> None:
        """Add predictions ``[B, X, Y, Z]`` (or one ``[X, Y, Z]``) against ground truth."""
        pred_t = torch.as_tensor(pred)
        gt_t = torch.as_tensor(gt).to(pred_t.device)
        if pred_t.dim() == 3:
            pred_t, gt_t = pred_t[None], gt_t[None]
        if pred_t.dim() != 4 or tuple(pred_t.shape[1:]) != self.grid_size:
            raise ValueError(f"prediction shape {tuple(pred_t.shape)} does not match grid {self.grid_size}")
        if pred_t.shape != gt_t.shape:
            raise ValueError(f"prediction shape {tuple(pred_t.shape)} != ground truth shape {tuple(gt_t.shape)}")
        for key, (x_end, y0, y1) in self.windows.items():
            p = pred_t[:, :x_end, y0:y1]
            g = gt_t[:, :x_end, y0:y1]
            self.confusion[key] += confusion_matrix(p, g, self.num_classes)
        self.num_samples += int(pred_t.shape[0])

    def merge(self, other: "SSCMetric") -> "SSCMetric":
        """Add another accumulator's counts into this one (same classes and ranges)."""
        if other.num_classes != self.num_classes or other.windows != self.windows:
            raise ValueError("cannot merge SSC metrics with different classes or ranges")
        for key in self.confusion:
            self.confusion[key] += other.confusion[key]
        self.num_samples += other.num_samples
        return self

    def state_tensor(self) -> torch.Tensor:
        """All counts as one int64 vector (confusion matrices of every range, then #samples)."""
        parts = [self.confusion[k].reshape(-1) for k in self.windows]
        parts.append(torch.tensor([self.num_samples], dtype=torch.int64))
        return torch.cat(parts)

    def load_state_tensor(self, t: torch.Tensor) -> None:
        K2 = self.num_classes ** 2
        t = t.to("cpu", torch.int64)
        for i, key in enumerate(self.windows):
            self.confusion[key] = t[i * K2:(i + 1) * K2].reshape(self.num_classes, self.num_classes).clone()
        self.num_samples = int(t[-1])

    def compute(self) -> dict[str, Any]:
        """Scores of every range; the largest range's scores also at the top level."""
        per_range = {k: scores_from_confusion(self.confusion[k], self.class_names) for k in self.windows}
        out: dict[str, Any] = dict(per_range[self.main_range])
        out["range"] = self.main_range
        out["num_samples"] = self.num_samples
        out["ranges"] = per_range
        return out


def format_table(metrics: Mapping[str, Any], title: str | None = None) -> str:
    """A per-class table in percent, one column per range (as printed by ``sgn eval``)."""
    ranges: Mapping[str, Any] = metrics.get("ranges") or {metrics.get("range", "all"): metrics}
    keys = sorted(ranges, key=lambda k: float(k) if _is_number(k) else math.inf)
    names = list(next(iter(ranges.values()))["per_class_iou"])
    width = max([len(n) for n in names] + [len("precision"), 12])
    header = f"{'':<{width}}" + "".join(f"{k + ' m' if _is_number(k) else k:>10}" for k in keys)
    lines = []
    if title:
        lines.append(title)
    lines.append(header)
    lines.append("-" * len(header))

    def row(label: str, values: list[float]) -> str:
        return f"{label:<{width}}" + "".join(f"{100.0 * v:>10.2f}" for v in values)

    for label, field in (("IoU", "iou"), ("precision", "precision"), ("recall", "recall"), ("mIoU", "miou")):
        lines.append(row(label, [ranges[k][field] for k in keys]))
    lines.append("-" * len(header))
    for n in names:
        lines.append(row(n, [ranges[k]["per_class_iou"][n] for k in keys]))
    n_samples = metrics.get("num_samples")
    if n_samples is not None:
        lines.append(f"({n_samples} samples; values in %)")
    return "\n".join(lines)


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False
