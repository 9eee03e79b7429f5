"""Shared pieces of the engine commands: configs, class tables, batches, seeds, volumes."""

from __future__ import annotations

import copy
import os
import random
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch

from sgn.configs import set_key
from sgn.data.classes import IGNORE_INDEX, canonical_dataset
from sgn.errors import SGNUserError


# ----------------------------------------------------------------------------- configs

def prepare_config(cfg: dict[str, Any], data_root: str | None = None,
                   sections: Sequence[str] = ("data", "model"), root_required: bool = True,
                   source: str | None = None) -> dict[str, Any]:
    """Copy of ``cfg`` with ``--data-root`` applied, checked against the config table (unknown
    keys and bad values first, so that a misspelt section is named before what it lacks), for
    the required keys of ``sections``, for the class count and (``root_required``) for the data
    root. ``source`` names the config in the errors (default: ``config <its name>``)."""
    from sgn.configs.schema import require_keys, validate_config

    cfg = copy.deepcopy(cfg)
    if data_root is not None:
        set_key(cfg, "data.root", str(data_root))
    source = source or f"config {cfg.get('name', '')}".strip()
    validate_config(cfg, source=source)
    require_keys(cfg, sections, source=source)
    table = class_table(cfg["data"]["dataset"])
    if int(cfg["data"]["num_classes"]) != table.num_classes:
        raise SGNUserError(f"data.num_classes is {cfg['data']['num_classes']} but dataset "
                           f"{cfg['data']['dataset']!r} has {table.num_classes} classes")
    weights = (cfg.get("model") or {}).get("class_weights")
    if weights is not None and len(weights) != table.num_classes:
        raise SGNUserError(f"{source}: model.class_weights has {len(weights)} entries for the "
                           f"{table.num_classes} classes of {cfg['data']['dataset']!r}")
    root = Path(cfg["data"]["root"])
    if root_required and not root.exists():
        raise FileNotFoundError(f"data root not found: {root} (set data.root or pass --data-root)")
    return cfg


def command_config(name_or_path: str, overrides: Sequence[str] = (), data_root: str | None = None,
                   sections: Sequence[str] = ("data", "model"), root_required: bool = True) -> dict[str, Any]:
    """A command's ``--config`` (a path or a packaged name) with its ``--set`` overrides, through
    :func:`prepare_config`; every error names the config's file (not its ``name:`` field)."""
    from sgn.configs import load_config, resolve_config

    cfg = load_config(name_or_path, overrides)
    return prepare_config(cfg, data_root, sections, root_required, source=f"config {resolve_config(name_or_path)}")


# ------------------------------------------------------------------------ class tables

def class_table(dataset: str):
    """The ``sgn.data`` class table of a dataset name (an :class:`sgn.errors.InputError` for unknown names)."""
    from sgn.data.classes import get_class_table
    from sgn.errors import user_errors

    with user_errors(ValueError):
        return get_class_table(dataset)


# ----------------------------------------------------------------------------- batches

def to_device(batch: Mapping[str, Any], device: torch.device) -> dict[str, Any]:
    """Tensors of a collated batch moved to ``device``; everything else unchanged."""
    non_blocking = device.type == "cuda"
    return {k: (v.to(device, non_blocking=non_blocking) if isinstance(v, torch.Tensor) else v)
            for k, v in batch.items()}


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % (2 ** 32))
    torch.manual_seed(seed)


def worker_init_fn(worker_id: int) -> None:
    """Seed numpy and python in a DataLoader worker from torch's per-worker seed."""
    seed = torch.initial_seed() % (2 ** 32)
    np.random.seed(seed)
    random.seed(seed)


# ----------------------------------------------------------------------------- volumes

def read_volume(path: str | os.PathLike, table, grid_size: Sequence[int] | None = None,
                advice: str = "pass --grid-size X Y Z, or --config C of the data") -> np.ndarray:
    """Training-id labels ``[X, Y, Z]`` (uint8, 255 = ignore) of a ``.label`` or ``.npy`` file.

    ``.label``: raw benchmark ids (uint16), mapped with the class table's learning map;
    a sibling ``.invalid`` file (ground truth) marks voxels 255. ``.npy``: training ids
    already (e.g. ``*_1_1.npy``, float32 with 255). Ids outside the class table (an NYUv2
    volume read with the SemanticKITTI table, say) are an error naming the table they fit,
    not a blank picture; a ``.label`` of another grid names the grids its size fits
    (``advice`` says how to give one).
    """
    from sgn.data import io as data_io
    from sgn.data.labels import remap_labels

    path = Path(path)
    if path.is_dir():
        held = sorted(q for q in path.iterdir() if q.suffix in (".label", ".npy"))
        what = (f"it holds {len(held)} .label / .npy files: give them, e.g. {held[0]}," if held else
                "and it holds no .label or .npy file: give volume files,")
        raise SGNUserError(f"{path} is a folder, not a volume ({what} or render a folder of them as a video "
                           "with --video OUT.webm)")
    if not path.is_file():
        raise FileNotFoundError(f"no such file: {path}")
    if path.suffix == ".npy":
        arr = data_io.load_npy(path, what="label grid")
        if arr.ndim != 3 or 0 in arr.shape:
            raise SGNUserError(f"{path}: expected a 3D label volume, got shape {arr.shape}"
                               + (" (empty)" if arr.ndim == 3 else ""))
        arr = data_io.read_label_npy(path, arr.shape)
        bad = (arr >= table.num_classes) & (arr != IGNORE_INDEX)
        if bad.any():
            top = int(arr[arr != IGNORE_INDEX].max())
            fits = _tables_that_fit(lambda t: 1.0 if top < t.num_classes else None, arr.shape)
            raise SGNUserError(f"{path}: training ids up to {top} are outside the {table.num_classes} classes of "
                               f"{table.dataset} [0, {table.num_classes}) and {IGNORE_INDEX}{fits}")
        return arr
    if path.suffix == ".label":
        grid = tuple(grid_size) if grid_size else data_io.DEFAULT_GRID
        check_label_size(path, grid, advice)
        raw = data_io.read_voxel_label(path, grid)
        counts = np.bincount(raw.reshape(-1), minlength=65536)
        present = np.flatnonzero(counts)
        unknown = np.setdiff1d(present, table.known_raw_ids())
        if unknown.size:
            def labelled_share(t) -> float | None:  # of the voxels, those the table maps to a class
                if not np.isin(present, t.known_raw_ids()).all():
                    return None
                cls = t.learning_lut()[present]
                return float(counts[present][(cls > 0) & (cls < IGNORE_INDEX)].sum()) / max(1, int(counts[present].sum()))

            fits = _tables_that_fit(labelled_share, grid)
            raise SGNUserError(f"{path}: raw label ids {unknown[:8].tolist()} are not {table.dataset} ids (its "
                               f"learning map has no entry for them){fits}")
        invalid = path.with_suffix(".invalid")
        return remap_labels(raw, table, data_io.read_voxel_bits(invalid, grid) if invalid.is_file() else None)
    raise SGNUserError(f"{path}: unsupported file type (use .label or .npy)")


def _tables_that_fit(score, grid: Sequence[int]) -> str:
    """``; they fit <dataset>: pass --dataset <dataset> (or --config C of that data)`` for the
    class tables a volume's ids fit (``score(table)``: None when they do not, else higher for a
    better fit), best first, or ''. KITTI-360's and NYUv2's ids are both small integers: a
    dataset whose packaged configs use the volume's grid goes first."""
    from sgn.data.classes import get_class_table

    on_grid = datasets_on_grid(grid)
    scores = {n: score(get_class_table(n)) for n in ("semantickitti", "kitti360", "nyuv2")}
    names = sorted((n for n, v in scores.items() if v is not None), key=lambda n: (n not in on_grid, -scores[n]))
    if not names:
        return ""
    also = f" (also {', '.join(names[1:])})" if len(names) > 1 else ""
    return f"; they fit {names[0]}{also}: pass --dataset {names[0]} (or --config C of that data)"


def datasets_on_grid(grid: Sequence[int]) -> set[str]:
    """The datasets whose packaged configs use ``grid`` (60x60x36: nyuv2)."""
    from sgn.configs import load_config, packaged_configs

    data = [load_config(n)["data"] for n in packaged_configs()]
    return {canonical_dataset(str(d["dataset"]).lower()) for d in data if tuple(d["grid_size"]) == tuple(grid)}


def known_grids() -> dict[tuple[int, ...], str]:
    """The grids of the packaged configs and the synthetic presets -> where each comes from."""
    from sgn.configs import load_config, packaged_configs
    from sgn.data.synthetic import PRESETS

    out: dict[tuple[int, ...], list[str]] = {}
    for name in packaged_configs():
        grid = tuple(int(g) for g in load_config(name)["data"]["grid_size"])
        out.setdefault(grid, []).append(name)
    presets: dict[tuple[int, ...], list[str]] = {}
    for name, preset in PRESETS.items():
        presets.setdefault(tuple(preset.grid_size), []).append(name)
    for grid, names in presets.items():
        out.setdefault(grid, []).append(f"make-synthetic --preset {' or '.join(names)}")
    return {g: ", ".join(names[:3]) for g, names in out.items()}


def check_label_size(path: Path, grid: Sequence[int], advice: str) -> None:
    """A ``.label`` (uint16 per voxel) of another size than ``grid``: one error naming the
    grids its size fits and ``advice`` (how to pass the right one)."""
    size = path.stat().st_size
    n = int(np.prod(grid))
    if size == 2 * n:
        return
    fits = [f"{'x'.join(map(str, g))} ({where})" for g, where in known_grids().items() if 2 * int(np.prod(g)) == size]
    what = f"; it fits {' or '.join(fits)}" if fits else ""
    raise SGNUserError(f"{path}: {size} bytes, not the {2 * n} of a uint16 .label on the grid "
                       f"{'x'.join(map(str, grid))}{what}: {advice}")


def markdown_table(rows: list[list[str]]) -> str:
    """A markdown table; ``rows[0]`` is the header; columns padded to their widest cell."""
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    lines = ["| " + " | ".join(c.ljust(w) for c, w in zip(row, widths)) + " |" for row in rows]
    lines.insert(1, "|" + "|".join("-" * (w + 2) for w in widths) + "|")
    return "\n".join(lines)
