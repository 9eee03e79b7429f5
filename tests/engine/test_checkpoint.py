"""Atomic checkpoints, corrupt files and RNG state."""

import random
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch

from sgn.engine.checkpoint import (CheckpointError, load_checkpoint, load_model_weights, rng_state,
                                   save_checkpoint, set_rng_state)


def test_save_and_load_roundtrip(tmp_path):
    model = torch.nn.Linear(3, 2)
    path = save_checkpoint(tmp_path / "a" / "last.pth", {"model": model.state_dict(), "epoch": 3})
    ck = load_checkpoint(path)
    assert ck["format"] == "sgn-checkpoint" and ck["epoch"] == 3
    other = torch.nn.Linear(3, 2)
    load_model_weights(other, ck)
    assert torch.equal(other.weight, model.weight)
    assert [p.name for p in path.parent.iterdir()] == ["last.pth"]  # no temp files left


def test_checkpoint_write_killed_midway_leaves_old_checkpoint_loadable(tmp_path):
    path = tmp_path / "last.pth"
    save_checkpoint(path, {"model": {"w": torch.arange(10.0)}, "epoch": 1})
    # A child process starts overwriting the checkpoint and is SIGKILLed half-way.
    script = textwrap.dedent(f"""
        import os, signal, torch
        from sgn.engine import checkpoint
        real_save = torch.save
        def dying_save(obj, f):
            real_save(obj, f)
            f.flush()
            f.truncate(f.tell() // 2)
            os.kill(os.getpid(), signal.SIGKILL)
        checkpoint.torch.save = dying_save
        checkpoint.save_checkpoint({str(path)!r}, {{"model": {{"w": torch.zeros(100000)}}, "epoch": 2}})
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True)
    assert proc.returncode == -9, proc.stderr.decode()
    ck = load_checkpoint(path)
    assert ck["epoch"] == 1
    assert torch.equal(ck["model"]["w"], torch.arange(10.0))


@pytest.mark.parametrize("content", [b"", b"not a checkpoint at all", None])
def test_corrupt_checkpoint_raises_one_line_user_error(tmp_path, content):
    path = tmp_path / "bad.pth"
    if content is None:  # a real checkpoint cut in half
        save_checkpoint(path, {"model": {"w": torch.zeros(10000)}})
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    else:
        path.write_bytes(content)
    with pytest.raises(CheckpointError) as exc:
        load_checkpoint(path)
    assert isinstance(exc.value, ValueError)
    assert "\n" not in str(exc.value) and str(path) in str(exc.value)


def test_missing_checkpoint_is_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "nope.pth")


def test_weights_of_another_shape_are_refused():
    ck = {"model": torch.nn.Linear(3, 5).state_dict()}
    with pytest.raises(CheckpointError, match="does not fit"):
        load_model_weights(torch.nn.Linear(3, 2), ck)


def test_rng_state_roundtrip():
    state = rng_state()
    a = (random.random(), np.random.rand(), torch.rand(1).item())
    set_rng_state(state)
    b = (random.random(), np.random.rand(), torch.rand(1).item())
    assert a == b
