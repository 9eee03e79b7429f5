"""Checkpoints: full training state, written atomically, loaded with clear errors; and the one
way eval / predict / the demo get a trained model (:func:`load_predictor`).

A checkpoint is one ``torch.save`` dict::

    {"format": "sgn-checkpoint", "version": 1,
     "model": state_dict, "optimizer": ..., "scheduler": ..., "scaler": ... | None,
     "epoch": int,            # epoch the next iteration belongs to
     "iter_in_epoch": int,    # iterations of that epoch already done
     "global_iter": int,      # optimizer steps done so far
     "config": dict,          # the run's full config
     "rng": {...},            # python / numpy / torch (/ cuda) generator states
     "best": {...}, "extra": {...}}

Writes go through the one atomic writer, ``sgn.data.io.atomic_path`` (a temporary file in the
same folder, fsynced, then ``os.replace``-d over the target, the folder fsynced), so a run killed mid-save leaves the previous
checkpoint intact. Reads never run code from the file (``sgn.models.serialization``).

A *predictor* is what eval and predict run: a callable ``batch -> {"ssc_logits": [B, K, X, Y,
Z], ...}`` in inference mode. :func:`load_predictor` builds one from a checkpoint file (today
``build_model(cfg)`` with the checkpoint's weights, or an AOTInductor package from ``sgn export``);
every command that predicts takes either unchanged.
The numpy RNG state is stored as a tensor, so our checkpoints hold no numpy objects.
"""

from __future__ import annotations

import contextlib
import logging
import os
import random
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import torch

from sgn.errors import InputError, user_errors
from sgn.models.serialization import CheckpointError, atomic_save, safe_load

log = logging.getLogger(__name__)

FORMAT = "sgn-checkpoint"
VERSION = 1


__all__ = ["CheckpointError", "save_checkpoint", "load_checkpoint", "model_state", "load_model_weights",
           "rng_state", "set_rng_state", "check_checkpoint_fits", "load_trained_model", "load_predictor", "Predictor",
           "add_model_arguments", "add_package_arguments", "check_model_options", "predictor_from_args",
           "load_package"]

# batch -> outputs ("ssc_logits" [B, K, X, Y, Z] at least), in inference mode
Predictor = Callable[[Mapping[str, Any]], Mapping[str, torch.Tensor]]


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
        raise UnusableCheckpoint(f"checkpoint {path} is not a dict (got {type(ckpt).__name__})")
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
        raise UnusableCheckpoint(f"{path} holds no model weights")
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
        raise UnusableCheckpoint(f"checkpoint {path} does not fit the model: " + "; ".join(parts))
    model.load_state_dict(state)


class UnusableCheckpoint(InputError, CheckpointError):
    """A checkpoint that cannot be read or does not fit the run: the user's to fix."""


def read_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """:func:`load_checkpoint` on the CPU for a command: an unreadable file is the user's error,
    and a model package given where a checkpoint goes says so (whatever its name)."""
    from sgn.engine.packages import is_package

    if is_package(path):
        raise UnusableCheckpoint(f"{path} is a model package from `sgn export`, not a checkpoint: "
                                 f"{PACKAGE_INSTEAD}")
    try:
        return load_checkpoint(path, map_location="cpu")
    except CheckpointError as exc:
        if isinstance(exc, UnusableCheckpoint):
            raise
        raise UnusableCheckpoint(str(exc)) from None


def check_checkpoint_fits(ckpt: Mapping[str, Any], cfg: Mapping[str, Any], path: str | os.PathLike) -> None:
    """Refuse a checkpoint trained for another class count, architecture or input geometry
    than the config's (the config table's geometry keys, defaults filled; a converted
    checkpoint's partial config is compared on the keys it sets)."""
    from sgn.configs import get_key
    from sgn.configs.schema import config_differences, describe_differences, geometry_keys

    ck_cfg = ckpt.get("config")
    if not isinstance(ck_cfg, Mapping):
        return
    try:
        k_ckpt = int(get_key(ck_cfg, "data.num_classes"))
    except (KeyError, TypeError, ValueError):
        k_ckpt = None
    k_cfg = int(cfg["data"]["num_classes"])
    if k_ckpt is not None and k_ckpt != k_cfg:
        raise InputError(f"checkpoint {path} was trained with {k_ckpt} classes but the config has {k_cfg}")
    converted = isinstance(ckpt.get("extra"), Mapping) and "converted_from" in ckpt["extra"]
    diffs = config_differences(cfg, ck_cfg, geometry_keys(), saved_complete=not converted)
    if diffs:
        raise InputError(f"checkpoint {path} was trained with another model or input geometry than the config: "
                         f"{describe_differences(diffs)}")


def load_trained_model(cfg: Mapping[str, Any], checkpoint: str | os.PathLike, device: torch.device) -> torch.nn.Module:
    """``build_model(cfg)`` with the checkpoint's weights, in eval mode on ``device``."""
    from sgn.models import build_model

    state = read_checkpoint(checkpoint)
    check_checkpoint_fits(state, cfg, checkpoint)
    with user_errors(ValueError):  # the config was checked: what the model refuses is the config's
        model = build_model(dict(cfg))
    load_model_weights(model, state, checkpoint)
    return model.to(device).eval()


# what to do with a package given where a checkpoint goes (eval / predict; export says its own)
PACKAGE_INSTEAD = "give it with --model"


def load_predictor(cfg: Mapping[str, Any], model_file: str | os.PathLike, device: torch.device,
                   compile: bool = False, sha256: str | None = None) -> Predictor:
    """The predictor (see the module docstring) of a model file for ``cfg`` on ``device``: a
    checkpoint (``build_model(cfg)`` with its weights; ``compile``: through
    :func:`sgn.models.export.compile_model`) or an AOTInductor package (``.pt2``, from ``sgn
    export``: a whole archive, checked against this torch and ``cfg``'s geometry, each batch
    checked before it runs). A package is native code (:mod:`sgn.engine.packages`): loading one
    logs a warning saying so, unless ``sha256`` pins it (any other file is refused unloaded)."""
    if str(model_file).endswith(".pt2"):
        if compile:
            raise InputError(f"{model_file} is compiled already: --compile is for checkpoints")
        return load_package(cfg, model_file, device, sha256)
    if sha256 is not None:
        raise InputError("--model-sha256 pins a model package (--model FILE.pt2), not a checkpoint")
    model = load_trained_model(cfg, model_file, device)
    if compile:
        from sgn.models.export import compile_model

        return compile_model(model)
    return model


def load_package(cfg: Mapping[str, Any], path: str | os.PathLike, device: torch.device,
                 sha256: str | None = None) -> Predictor:
    """:class:`sgn.models.export.PackagedModel` of ``path`` for ``cfg``, after the checks of
    :func:`sgn.engine.packages.check_package_file`; pinned to ``sha256``, what loads is a private
    copy hashed as it was copied (see :func:`load_predictor`)."""
    import tempfile

    from sgn.engine.packages import NATIVE_CODE, check_package_file, pinned_copy
    from sgn.models.export import ExportError, PackagedModel

    path = Path(path)
    with tempfile.TemporaryDirectory(prefix="sgn-package-") as private:
        source = path if sha256 is None else pinned_copy(path, sha256, private)
        try:  # errors name the file the user gave, not the private copy
            check_package_file(source)  # a bad file is one line, without the warning before it
            if sha256 is None:
                log.warning("loading %s: %s", path, NATIVE_CODE)
            else:
                log.info("%s: SHA-256 %s as pinned", path, sha256)
            with _without_outdated_package_note():
                package = PackagedModel(source, device)
            package.path = path
            package.check_config(cfg)
        except (ExportError, InputError) as exc:
            raise InputError(str(exc).replace(str(source), str(path))) from None
    return package


class _OutdatedPackageNote(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return "outdated pt2" not in record.getMessage()


@contextlib.contextmanager
def _without_outdated_package_note():
    """torch's package loader logs "Loading outdated pt2 file" for any package it cannot load,
    before it tries an older format; the error that follows says what is wrong."""
    logger = logging.getLogger("torch._inductor.package.package")
    note = _OutdatedPackageNote()
    logger.addFilter(note)
    try:
        yield
    finally:
        logger.removeFilter(note)


def add_model_arguments(parser) -> None:
    """``--checkpoint`` or ``--model`` (one of them), ``--model-sha256`` and ``--compile``: the
    model a command predicts with."""
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--checkpoint", default=None, help="model checkpoint (.pth)")
    add_package_arguments(which, parser)
    parser.add_argument("--compile", action="store_true",
                        help="run the checkpoint's model through torch.compile (dynamic sizes: one compile)")


def add_package_arguments(group, parser) -> None:
    """``--model FILE.pt2`` (into ``group``) and ``--model-sha256`` (into ``parser``)."""
    group.add_argument("--model", default=None, metavar="FILE.pt2",
                       help="a model package from `sgn export` (instead of --checkpoint); native code that runs "
                            "in this process: load only packages you trust")
    parser.add_argument("--model-sha256", default=None, metavar="SHA256",
                        help="refuse a --model package whose SHA-256 is not this (as `sgn export` printed it, or "
                             "its .sha256 file)")


def check_model_options(checkpoint: str | None, model: str | None, model_sha256: str | None = None) -> str | None:
    """The one rule of ``--checkpoint`` / ``--model`` / ``--model-sha256`` for eval and predict:
    a package goes to --model, a checkpoint to --checkpoint; returns the pinned digest."""
    from sgn.engine.packages import parse_sha256

    if model is not None and not str(model).endswith(".pt2"):
        raise InputError(f"--model takes a package from `sgn export` (.pt2), got {model} "
                         "(a checkpoint goes to --checkpoint)")
    if checkpoint is not None and str(checkpoint).endswith(".pt2"):
        raise InputError(f"{checkpoint} is a model package: {PACKAGE_INSTEAD}")
    if model_sha256 is not None and model is None:
        raise InputError("--model-sha256 pins a model package: give the package with --model")
    return parse_sha256(model_sha256) if model_sha256 is not None else None


def predictor_from_args(cfg: Mapping[str, Any], args, device: torch.device) -> Predictor:
    """The predictor of ``--checkpoint`` / ``--model`` (``--model-sha256``) / ``--compile``."""
    sha256 = check_model_options(args.checkpoint, args.model, args.model_sha256)
    return load_predictor(cfg, args.model or args.checkpoint, device, compile=args.compile, sha256=sha256)
