"""The training loop on sgn_tiny and real synthetic data: loss, overfitting, exact resume."""

from __future__ import annotations

import json

import torch

from sgn.engine.common import prepare_config
from sgn.engine.train import train

from tests.helpers import tiny_config


def _losses(work_dir):
    return [json.loads(line) for line in (work_dir / "log.jsonl").read_text().splitlines()
            if json.loads(line)["type"] == "train"]


def test_training_loss_goes_down(synthetic_root, tmp_path):
    cfg = prepare_config(tiny_config(synthetic_root, epochs=12, lr=5e-3, min_lr_ratio=1.0))
    summary = train(cfg, tmp_path / "run", progress=False)
    assert summary["global_iter"] == 24
    loss = [r["loss"] for r in _losses(tmp_path / "run")]
    assert all(torch.isfinite(torch.tensor(loss)))
    first, last = sum(loss[:4]) / 4, sum(loss[-4:]) / 4
    assert last < 0.85 * first, loss
    assert (tmp_path / "run" / "last.pth").is_file()


def test_resume_after_interruption_gives_the_same_losses(synthetic_root, tmp_path):
    # 2 epochs x 2 iterations; interrupted after 3 iterations = in the middle of epoch 2.
    cfg = prepare_config(tiny_config(synthetic_root, epochs=2, lr=5e-3, warmup_iters=3))
    train(cfg, tmp_path / "full", progress=False)
    stopped = train(cfg, tmp_path / "resumed", progress=False, max_iters=3)
    assert stopped["stopped"] and stopped["global_iter"] == 3
    state = torch.load(tmp_path / "resumed" / "last.pth", weights_only=False)
    assert (state["epoch"], state["iter_in_epoch"]) == (1, 1)
    train(cfg, tmp_path / "resumed", progress=False, resume="auto")
    full = [(r["global_iter"], r["loss"], r["lr"]) for r in _losses(tmp_path / "full")]
    resumed = [(r["global_iter"], r["loss"], r["lr"]) for r in _losses(tmp_path / "resumed")]
    assert [r[0] for r in resumed] == [1, 2, 3, 4]
    assert resumed == full  # bit-for-bit on CPU
    a = torch.load(tmp_path / "full" / "last.pth", weights_only=False)["model"]
    b = torch.load(tmp_path / "resumed" / "last.pth", weights_only=False)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_overfitting_two_frames_reaches_completion_iou_08(synthetic_root, tmp_path):
    cfg = tiny_config(synthetic_root, epochs=150, lr=5e-3, min_lr_ratio=1.0, val_every=150)
    cfg["data"]["splits"] = {"val": ["00"]}  # evaluate on the two training frames
    summary = train(prepare_config(cfg), tmp_path / "overfit", progress=False)
    assert summary["val"]["num_samples"] == 2
    assert summary["val"]["iou"] > 0.8, summary["val"]


def test_sgn_train_command_with_overrides_and_resume(synthetic_root, tmp_path, capsys):
    from sgn.cli import main

    from tests.helpers import write_config

    config = write_config(tiny_config(synthetic_root, epochs=2), tmp_path / "cfg.yaml")
    work = tmp_path / "work"
    base = ["train", "--config", str(config), "--work-dir", str(work), "--no-progress"]
    assert main(base + ["--max-iters", "1", "--set", "train.lr=0.002"]) == 0
    state = torch.load(work / "last.pth", weights_only=False)
    assert state["global_iter"] == 1 and state["config"]["train"]["lr"] == 0.002
    assert main(base + ["--resume", "--set", "train.lr=0.002"]) == 0
    assert torch.load(work / "last.pth", weights_only=False)["global_iter"] == 4
    # the summary counts this run's iterations, not the earlier run's too
    assert "trained 3 iterations in" in capsys.readouterr().out
    assert [r["global_iter"] for r in _losses(work)] == [1, 2, 3, 4]
    # resuming the finished run: nothing to do, said so (not "trained 0 iterations (iterations 5-4 of 4)")
    assert main(base + ["--resume", "--set", "train.lr=0.002"]) == 0
    out = capsys.readouterr().out
    assert "already complete" in out and "all 4 iterations" in out and "trained 0" not in out, out
    assert torch.load(work / "last.pth", weights_only=False)["global_iter"] == 4


def test_ctrl_c_says_where_the_checkpoint_is_and_how_to_resume(synthetic_root, tmp_path, capsys, monkeypatch):
    import shlex

    from sgn.cli import main
    from sgn.engine.trainer import Trainer

    from tests.helpers import write_config

    config = write_config(tiny_config(synthetic_root, epochs=2, checkpoint_every=2), tmp_path / "my cfg.yaml")
    work = tmp_path / "work"
    step = Trainer.run_step

    def interrupted_at_3(self, batch):
        if self.progress.global_iter == 2:
            raise KeyboardInterrupt  # Ctrl-C in iteration 3, after last.pth of iteration 2
        return step(self, batch)

    monkeypatch.setattr(Trainer, "run_step", interrupted_at_3)
    argv = ["train", "--config", str(config), "--work-dir", str(work), "--no-progress", "--num-workers", "0"]
    assert main(argv) == 130
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert "interrupted after iteration 2; the last checkpoint is " in err
    assert f"{work / 'last.pth'} (iteration 2); continue with: sgn train --config " in err
    monkeypatch.setattr(Trainer, "run_step", step)
    command = err.split("continue with: ", 1)[1].strip()
    assert main(shlex.split(command)[1:] + ["--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "trained 2 iterations in" in out and "(iterations 3-4 of 4, resumed at 2)" in out
    assert [r["global_iter"] for r in _losses(work)] == [1, 2, 3, 4]


def test_ctrl_c_before_any_checkpoint_says_so(synthetic_root, tmp_path, capsys, monkeypatch):
    from sgn.cli import main
    from sgn.engine.trainer import Trainer

    from tests.helpers import write_config

    config = write_config(tiny_config(synthetic_root, epochs=1), tmp_path / "cfg.yaml")

    def interrupted(self, batch):
        raise KeyboardInterrupt

    monkeypatch.setattr(Trainer, "run_step", interrupted)
    assert main(["train", "--config", str(config), "--work-dir", str(tmp_path / "w"), "--no-progress"]) == 130
    assert "interrupted after iteration 0; no checkpoint was saved yet" in capsys.readouterr().err


def test_resume_drops_log_records_after_the_checkpoint_and_fresh_runs_start_a_new_log(synthetic_root, tmp_path):
    cfg = prepare_config(tiny_config(synthetic_root, epochs=1))
    work = tmp_path / "w"
    train(cfg, work, progress=False, max_iters=1)
    # a record the killed run wrote after its last checkpoint
    with open(work / "log.jsonl", "a") as f:
        f.write(json.dumps({"type": "train", "global_iter": 2, "loss": -1.0}) + "\n")
    train(cfg, work, progress=False, resume="auto")
    assert [(r["global_iter"], r["loss"] >= 0) for r in _losses(work)] == [(1, True), (2, True)]
    train(cfg, work, progress=False, force=True)  # a fresh run into a used work dir needs --force
    assert [r["global_iter"] for r in _losses(work)] == [1, 2]


def test_two_threaded_runs_in_separate_processes_are_bit_identical(synthetic_root, tmp_path):
    import os
    import subprocess
    import sys

    from tests.helpers import REPO, write_config

    config = write_config(tiny_config(synthetic_root, epochs=1, lr=5e-3), tmp_path / "cfg.yaml")
    env = dict(os.environ, OMP_NUM_THREADS="2", PYTHONPATH=str(REPO))
    states = []
    for run in ("a", "b"):
        subprocess.run([sys.executable, "-m", "sgn", "train", "--config", str(config), "--no-progress",
                        "--work-dir", str(tmp_path / run)], env=env, check=True, capture_output=True, timeout=300)
        states.append(torch.load(tmp_path / run / "last.pth", weights_only=False)["model"])
    assert all(torch.equal(states[0][k], states[1][k]) for k in states[0])


def test_a_run_killed_mid_epoch_with_workers_and_flips_resumes_exactly(synthetic_root, tmp_path):
    """Flip decisions are a function of (seed, epoch, sample index): a resumed run with data-loader
    workers (other workers, another sample-to-worker assignment) draws the same ones."""
    import os
    import subprocess
    import sys

    from sgn.data import build_dataset

    from tests.helpers import REPO

    cfg = tiny_config(synthetic_root, epochs=2, lr=5e-3, warmup_iters=3, num_workers=2, checkpoint_every=1)
    cfg["data"]["flip_prob"] = 0.5
    cfg["data"]["splits"] = {"train": ["00", "08"]}  # 4 samples: 4 iterations per epoch
    cfg = prepare_config(cfg)
    ds = build_dataset(cfg["data"], "train")
    flips = []
    for epoch in (0, 1):
        ds.set_epoch(epoch, 0)
        flips += [ds.flip_decision(i) for i in range(len(ds))]
    assert any(flips) and not all(flips)  # the augmentation is on and random

    train(cfg, tmp_path / "full", progress=False)
    # SIGKILL in the middle of epoch 1 (iteration 6 of 8), workers running; last.pth is iteration 5
    script = (
        "import os, signal, sys, yaml, torch\n"
        "torch.set_num_threads(1)\n"
        "from sgn.engine.train import train\n"
        "cfg = yaml.safe_load(open(sys.argv[1]))\n"
        "def die(it, values):\n"
        "    if it == 6: os.kill(os.getpid(), signal.SIGKILL)\n"
        "train(cfg, sys.argv[2], progress=False, on_iteration=die)\n")
    config = tmp_path / "cfg.yaml"
    config.write_text(__import__("yaml").safe_dump(cfg))
    proc = subprocess.run([sys.executable, "-c", script, str(config), str(tmp_path / "killed")],
                          env=dict(os.environ, PYTHONPATH=str(REPO)), capture_output=True, timeout=600)
    assert proc.returncode == -9, proc.stderr.decode()[-2000:]
    state = torch.load(tmp_path / "killed" / "last.pth", weights_only=True)
    assert (state["epoch"], state["iter_in_epoch"], state["global_iter"]) == (1, 1, 5)
    train(cfg, tmp_path / "killed", progress=False, resume="auto")
    full = [(r["global_iter"], r["loss"]) for r in _losses(tmp_path / "full")]
    resumed = [(r["global_iter"], r["loss"]) for r in _losses(tmp_path / "killed")]
    assert resumed == full
    a = torch.load(tmp_path / "full" / "last.pth", weights_only=True)["model"]
    b = torch.load(tmp_path / "killed" / "last.pth", weights_only=True)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
