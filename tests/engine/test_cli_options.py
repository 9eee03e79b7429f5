"""One name per concept across the commands (--data-root, --num-workers, --json, --no-progress,
--device with its default in the help; the old spellings still parse, saying so), and every
output a command writes is checked before the command works."""

from __future__ import annotations

import argparse
import errno
import importlib

import pytest

from sgn.cli import COMMANDS, main

from tests.helpers import tiny_config, write_config


def _parser(command: str) -> argparse.ArgumentParser:
    # one line per option in the help (no wrapping), so that the help text can be read back
    parser = argparse.ArgumentParser(prog=f"sgn {command}", formatter_class=lambda prog: argparse.HelpFormatter(
        prog, max_help_position=10_000, width=100_000))
    importlib.import_module(COMMANDS[command][0]).add_arguments(parser)
    return parser


def _options(command: str) -> dict[str, str]:
    """option -> its help, of the options the help shows (read from the formatted help)."""
    out = {}
    for line in _parser(command).format_help().splitlines():
        if not line.startswith("  -"):
            continue
        invocation, _, help_text = line.strip().partition("  ")
        for part in invocation.split(", "):
            out[part.split(" ")[0]] = help_text.strip()
    return out


READS_A_DATASET = ["train", "eval", "predict", "verify-data", "class-weights", "prepare-labels", "depth"]
LONG = ["demo", "train", "eval", "predict", "render", "bench", "verify-data", "make-synthetic", "prepare-labels",
        "class-weights", "depth"]
WORKERS = ["train", "eval", "predict", "prepare-labels", "depth"]
DEVICE = ["demo", "train", "eval", "predict", "bench"]
JSON = ["eval", "bench", "verify-data"]


@pytest.mark.parametrize("command", sorted(set(READS_A_DATASET + LONG + DEVICE + JSON)))
def test_one_name_per_concept(command):
    opts = _options(command)
    assert ("--data-root" in opts) == (command in READS_A_DATASET), command
    assert "--root" not in opts and "--workers" not in opts
    assert ("--no-progress" in opts) == (command in LONG), command
    assert ("--num-workers" in opts) == (command in WORKERS), command
    assert ("--json" in opts) == (command in JSON), command
    if command in DEVICE:
        assert "(default" in opts["--device"], (command, opts["--device"])


def test_old_spellings_still_parse_and_say_they_are_deprecated(caplog):
    args = _parser("prepare-labels").parse_args(["--root", "r", "--workers", "3"])
    assert str(args.data_root) == "r" and args.num_workers == 3
    assert "--root is deprecated: use --data-root" in caplog.text
    assert "--workers is deprecated: use --num-workers" in caplog.text
    assert _parser("eval").parse_args(["--out", "m.json"]).json == "m.json"
    assert "--out is deprecated: use --json" in caplog.text


def test_a_required_data_root_is_a_one_line_error(capsys):
    assert main(["depth", "--method", "convert"]) == 1
    assert "--data-root is required" in capsys.readouterr().err


@pytest.fixture()
def blocker(tmp_path):
    """A file where the commands' output folders would go."""
    path = tmp_path / "a_file"
    path.write_text("x")
    return path


def _refused_before_work(capsys, monkeypatch, argv, work, expected):
    """``argv`` fails with one line naming the culprit, and ``work`` (module, function) never ran."""
    module, name = work

    def must_not_run(*a, **k):
        raise AssertionError(f"{name} ran before the output was checked")

    monkeypatch.setattr(importlib.import_module(module), name, must_not_run)
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 1 and expected in err and err.count("\n") == 1, err


def test_outputs_are_checked_before_the_work(synthetic_root, tmp_path, blocker, capsys, monkeypatch):
    config = write_config(tiny_config(synthetic_root, epochs=1), tmp_path / "cfg.yaml")
    not_a_folder = f"{blocker}: is a file, expected a folder"
    cases = [
        (["bench", "--config", "sgn_tiny", "--json", str(blocker / "b.json")], ("sgn.engine.bench", "bench")),
        (["train", "--config", str(config), "--work-dir", str(blocker / "w")], ("sgn.engine.train", "build_trainer")),
        (["demo", "--quick", "--out", str(blocker / "d")], ("sgn.engine.demo", "make_data")),
        (["make-synthetic", "--out", str(blocker / "s"), "--preset", "tiny"],
         ("sgn.data.synthetic", "make_synthetic_dataset")),
        (["class-weights", "--config", str(config), "--out", str(blocker / "w.yaml")],
         ("sgn.data.commands.class_weights", "class_frequencies")),
        (["verify-data", "--config", str(config), "--json", str(blocker / "r.json")],
         ("sgn.data.commands.verify", "verify")),
        (["prepare-labels", "--data-root", str(blocker.parent), "--labels-dir", "a_file/labels"],
         ("sgn.data.commands.prepare_labels", "find_jobs")),
    ]
    for argv, work in cases:
        with monkeypatch.context() as m:
            _refused_before_work(capsys, m, argv, work, not_a_folder)


def test_a_read_only_work_dir_is_refused_before_training(synthetic_root, tmp_path, capsys, monkeypatch):
    import tempfile

    config = write_config(tiny_config(synthetic_root, epochs=1), tmp_path / "cfg.yaml")
    ro = tmp_path / "ro"
    ro.mkdir()
    real = tempfile.mkstemp

    def mkstemp(*args, dir=None, **kwargs):  # a read-only disk (os.access says yes to root there)
        if dir is not None and str(dir) == str(ro):
            raise OSError(errno.EROFS, "Read-only file system")
        return real(*args, dir=dir, **kwargs)

    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
    _refused_before_work(capsys, monkeypatch, ["train", "--config", str(config), "--work-dir", str(ro / "w")],
                         ("sgn.engine.train", "build_trainer"), f"{ro}: is not writable (Read-only file system)")


def test_other_libraries_info_logs_stay_out_of_a_commands_output():
    """sgn's INFO lines are shown, other libraries' only from WARNING on (matplotlib's font cache
    note once filled the demo's output); -v shows everything."""
    import subprocess
    import sys

    from tests.helpers import REPO

    code = ("import logging, sys; from sgn.cli import main; main(sys.argv[1:] + ['configs']); "
            "logging.getLogger('matplotlib.font_manager').info('third-party note'); "
            "logging.getLogger('sgn.engine.x').info('our note')")
    for flags, third_party in (([], False), (["-v"], True)):
        proc = subprocess.run([sys.executable, "-c", code, *flags], cwd=REPO, capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        assert "our note" in proc.stderr and ("third-party note" in proc.stderr) == third_party, proc.stderr
