"""Checkpoints: full training state, written atomically, loaded with clear errors.

A checkpoint is one ``torch.save`` dict::

    {"format": "sgn-checkpoint", "version": 1,
     "model": state_dict, "optimizer": ..., "scheduler": ..., "scaler": ... | None,
     "epoch": int,            # epoch the next iteration belongs to
     "iter_in_epoch": int,    # iterations of that epoch already done
     "global_iter": int,      # optimizer steps done so far
     "config": dict,          # the run's full config
     "rng": {...},            # python / numpy / torch (/ cuda) generator states
     "best": {...}, "extra": {...}}

Writes go to a temporary file in the same folder, are flushed and fsynced, then
``os.replace``-d over the target, so a run killed mid-save leaves the previous
checkpoint intact. Reads never run code from the file (``sgn.models.serialization``).
The numpy RNG state is stored as a tensor, so our checkpoints hold no numpy objects.
"""

from __future__ import annotations

import logging
import os
import random
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch

from sgn.models.serialization import CheckpointError, atomic_save, safe_load

log = logging.getLogger(__name__)

FORMAT = "sgn-checkpoint"
VERSION = 1


__all__ = ["CheckpointError", "save_checkpoint", "load_checkpoint", "model_state", "load_model_weights",
           "rng_state", "set_rng_state"]


def rng_state() -> dict[str, Any]:
    """Python, numpy and torch generator states (CUDA too when available)."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    state: dict[str, Any] = {
        "python": random.getstate(),
        # as a tensor and plain numbers: no numpy objects in the pickle
        "numpy": (str(kind), torch.from_numpy(np.asarray(keys, dtype=np.int64)), int(pos), int(has_gauss),
                  float(cached)),
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: Mapping[str, Any]) -> None:
    random.setstate(state["python"])
    kind, keys, *rest = state["numpy"]
    if isinstance(keys, torch.Tensor):
        keys = keys.numpy().astype(np.uint32)
    np.random.set_state((kind, keys, *rest))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        cuda_states = state["cuda"]
        if len(cuda_states) == torch.cuda.device_count():
            torch.cuda.set_rng_state_all(cuda_states)


def save_checkpoint(path: str | os.PathLike, state: Mapping[str, Any]) -> Path:
    """Atomically write ``state`` (plus format tags) to ``path``; returns the path."""
    payload = {"format": FORMAT, "version": VERSION, **state}
    return atomic_save(payload, path)


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint; missing -> FileNotFoundError, unreadable -> CheckpointError.

    Besides our own format, a bare ``state_dict`` or a ``{"state_dict": ...}`` /
    ``{"model": ...}`` dict is accepted (``format`` is then absent). No code from the
    file runs: anything but tensors, containers, numbers and strings (and the numpy
    scalars of mmcv's meta) is refused with a CheckpointError naming the file.
    """
    ckpt = safe_load(path, map_location=map_location)
    if not isinstance(ckpt, dict):
        raise CheckpointError(f"checkpoint {path} is not a dict (got {type(ckpt).__name__})")
    return ckpt


def model_state(ckpt: Mapping[str, Any], path: str | os.PathLike = "checkpoint") -> dict[str, torch.Tensor]:
    """The model ``state_dict`` inside a checkpoint of any accepted layout."""
    for key in ("model", "state_dict"):
        if key in ckpt and isinstance(ckpt[key], Mapping):
            state = ckpt[key]
            break
    else:
        state = ckpt
    if not state or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"{path} holds no model weights")
    # Weights saved from a DistributedDataParallel wrapper carry a "module." prefix.
    if all(k.startswith("module.") for k in state):
        state = {k[len("module."):]: v for k, v in state.items()}
    return dict(state)


def load_model_weights(model: torch.nn.Module, ckpt: Mapping[str, Any],
                       path: str | os.PathLike = "checkpoint") -> None:
    """Load the checkpoint's weights into ``model``; mismatches raise CheckpointError."""
    state = model_state(ckpt, path)
    own = model.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    wrong = [k for k in own if k in state and tuple(state[k].shape) != tuple(own[k].shape)]
    if missing or unexpected or wrong:
        parts = []
        if wrong:
            k = wrong[0]
            parts.append(f"{len(wrong)} tensors of another shape (e.g. {k}: checkpoint "
                         f"{tuple(state[k].shape)} vs model {tuple(own[k].shape)})")
        if missing:
            parts.append(f"{len(missing)} missing (e.g. {missing[0]})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected (e.g. {unexpected[0]})")
        raise CheckpointError(f"checkpoint {path} does not fit the model: " + "; ".join(parts))
    model.load_state_dict(state)
