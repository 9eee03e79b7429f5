"""Plots where a person would rather look than read: a run's learning curves (from its
``log.jsonl``), and an evaluation's per-class IoU and confusion matrix (from its metrics).

Each is one PNG, written whole or not at all (``sgn.data.io.atomic_path``: a viewer that
reloads ``curves.png`` while training refreshes it never sees half a file), with matplotlib's
Agg canvas (no pyplot, no display, no global state).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

CURVES = "curves.png"  # in a run's work dir
# a title at a fixed height: placing it above the tick labels measures every axis (half the time
# of a drawing of the curves, which are redrawn while a run trains)
TITLE = {"fontsize": 10, "y": 1.01}


def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, out: str | Path) -> Path:
    from sgn.data.io import atomic_path

    out = Path(out)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png")
    return out


def read_log(path: str | Path) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The ``train`` and ``val`` records of a ``log.jsonl`` (a line being written is skipped)."""
    train, val = [], []
    p = Path(path)
    if not p.is_file():
        return train, val
    for line in p.read_text().splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if isinstance(rec, dict) and rec.get("type") == "train":
            train.append(rec)
        elif isinstance(rec, dict) and rec.get("type") == "val":
            val.append(rec)
    return train, val


def smoothed(values: Sequence[float], window: int) -> np.ndarray:
    """The running mean of the last ``window`` values at each point (the first points: of those so far)."""
    v = np.asarray(values, dtype=np.float64)
    if window <= 1 or len(v) < 2:
        return v
    c = np.concatenate([[0.0], np.cumsum(v)])
    n = np.arange(1, len(v) + 1)
    lo = np.maximum(n - window, 0)
    return (c[n] - c[lo]) / (n - lo)


def plot_learning_curves(log_path: str | Path, out: str | Path, title: str = "") -> Path:
    """``out``: the loss terms (each thin as logged, bold smoothed; log scale), the learning rate,
    and the validation IoU / mIoU of every evaluation, against the iteration."""
    from matplotlib import colormaps

    train, val = read_log(log_path)
    fig = _figure(11, 7.5)
    # fixed margins: tight_layout would draw the figure once more to measure it (it is redrawn
    # every 30 s while a run trains)
    axes = fig.subplots(2, 2, gridspec_kw={"height_ratios": [3, 2], "left": 0.07, "right": 0.98, "bottom": 0.07,
                                           "top": 0.9, "wspace": 0.18, "hspace": 0.35})
    ax_loss, ax_terms, ax_lr, ax_val = axes[0, 0], axes[0, 1], axes[1, 0], axes[1, 1]
    it = [r["global_iter"] for r in train]
    terms = sorted({k for r in train for k in r if k.startswith("loss_")})
    window = max(1, len(train) // 25)
    if train:
        total = [r["loss"] for r in train]
        ax_loss.plot(it, total, color="0.75", lw=0.8)
        ax_loss.plot(it, smoothed(total, window), color="black", lw=2, label="loss (sum of the terms)")
        cmap = colormaps["tab10"]
        for i, k in enumerate(terms):
            vals = [r.get(k, math.nan) for r in train]
            ax_terms.plot(it, vals, color=cmap(i % 10), lw=0.6, alpha=0.35)
            ax_terms.plot(it, smoothed(vals, window), color=cmap(i % 10), lw=1.8, label=k)
        ax_lr.plot(it, [r["lr"] for r in train], color="tab:purple", lw=1.5)
    for ax, name in ((ax_loss, "training loss"), (ax_terms, "loss terms")):
        ax.set_yscale("log")
        ax.set_title(name + (f" (bold: mean of {window} iterations)" if window > 1 else ""), **TITLE)
        if train:
            ax.legend(fontsize=8, loc="upper right")
    ax_lr.set_title("learning rate", **TITLE)
    ax_lr.ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
    if val:
        vi = [r["global_iter"] for r in val]
        k = len(val[-1].get("per_class_iou") or ())
        miou = f"mIoU ({k} classes)" if k else "mIoU"
        for key, label, color in (("iou", "IoU (completion)", "tab:blue"), ("miou", miou, "tab:red")):
            ax_val.plot(vi, [100 * r[key] for r in val], "o-", color=color, label=label)
        ax_val.legend(fontsize=8, loc="lower right")
        ax_val.set_ylim(0, 100)
        ax_val.set_title("validation, %", **TITLE)
    else:
        ax_val.set_title("validation: none yet (train.val_every)", **TITLE)
        ax_val.set_yticks([])
    for ax in (ax_loss, ax_terms, ax_lr, ax_val):
        ax.set_xlabel("iteration", fontsize=9)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
        if it:
            ax.set_xlim(0, max(it[-1], 1))
    done = f", {it[-1]} iterations" if it else ""
    fig.suptitle(f"{title}{done}".lstrip(", "), fontsize=12)
    return _save(fig, out)


def plot_per_class_iou(metrics: Mapping[str, Any], out: str | Path, title: str = "",
                       classes: Sequence[str] | None = None) -> Path:
    """``out``: a bar per class of its IoU at each range (the headline range darkest), mIoU as a
    line; ``classes`` limits the bars (default: every class)."""
    ranges = metrics.get("ranges") or {metrics.get("range", "all"): metrics}
    keys = sorted(ranges, key=lambda k: float(k) if k.replace(".", "", 1).isdigit() else math.inf)
    from matplotlib import colormaps

    names = list(classes or next(iter(ranges.values()))["per_class_iou"])
    fig = _figure(max(7.0, 0.55 * len(names) + 2), 4.8)
    ax = fig.subplots()
    x = np.arange(len(names))
    width = 0.8 / len(keys)
    shades = np.linspace(0.35, 1.0, len(keys))
    for i, k in enumerate(keys):
        vals = [100 * ranges[k]["per_class_iou"][n] for n in names]
        label = f"{k} m" if k.replace(".", "", 1).isdigit() else k
        ax.bar(x + (i - (len(keys) - 1) / 2) * width, vals, width, color=colormaps["Blues"](shades[i]), label=label)
    main = ranges[keys[-1]]
    miou = 100 * float(np.mean([main["per_class_iou"][n] for n in names]))
    ax.axhline(miou, color="tab:red", lw=1.2, ls="--", label=f"mIoU {miou:.1f} % ({keys[-1]}"
               + (" m" if keys[-1].replace(".", "", 1).isdigit() else "") + f", {len(names)} classes)")
    ax.set_xticks(x, names, rotation=45, ha="right", fontsize=9)
    ax.set_ylim(0, 100)
    ax.set_ylabel("IoU, %")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(title or "per-class IoU", fontsize=11)
    fig.tight_layout()
    return _save(fig, out)


def plot_confusion(metrics: Mapping[str, Any], out: str | Path, title: str = "") -> Path:
    """``out``: the headline range's confusion matrix, each ground-truth row as fractions of its
    voxels (a row's diagonal is the class's recall), over the classes that occur in the ground
    truth or the predictions; the voxel count of each row beside it."""
    cm = np.asarray(metrics["confusion"], dtype=np.int64)
    names = ["empty"] + list(metrics["per_class_iou"])
    seen = (cm.sum(1) > 0) | (cm.sum(0) > 0)
    cm, names = cm[np.ix_(seen, seen)], [n for n, s in zip(names, seen) if s]
    rows = cm.sum(1, keepdims=True)
    frac = cm / np.maximum(rows, 1)
    n = len(names)
    fig = _figure(1.6 + 0.5 * n, 1.2 + 0.45 * n)
    ax = fig.subplots()
    im = ax.imshow(frac, cmap="viridis", vmin=0, vmax=1)
    if n <= 24:
        for i in range(n):
            for j in range(n):
                if cm[i, j]:
                    ax.text(j, i, f"{100 * frac[i, j]:.0f}", ha="center", va="center", fontsize=7,
                            color="black" if frac[i, j] > 0.6 else "white")
    ax.set_xticks(range(n), names, rotation=60, ha="right", fontsize=8)
    ax.set_yticks(range(n), [f"{nm} ({int(r)})" for nm, r in zip(names, rows[:, 0])], fontsize=8)
    ax.set_xlabel("predicted")
    ax.set_ylabel("ground truth (voxels)")
    fig.colorbar(im, ax=ax, fraction=0.04, label="fraction of the row")
    rng = metrics.get("range")
    where = f" at {rng} m" if rng and str(rng).replace(".", "", 1).isdigit() else ""
    ax.set_title(title or f"confusion matrix{where}, % of each ground-truth row", fontsize=10)
    fig.tight_layout()
    return _save(fig, out)


def plot_evaluation(metrics: Mapping[str, Any], folder: str | Path, title: str = "",
                    classes: Sequence[str] | None = None) -> list[Path]:
    """``folder/per_class_iou.png`` and ``folder/confusion.png`` of one evaluation's metrics."""
    folder = Path(folder)
    return [plot_per_class_iou(metrics, folder / "per_class_iou.png", title, classes),
            plot_confusion(metrics, folder / "confusion.png", title)]
