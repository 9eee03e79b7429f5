"""Bad input to every subcommand gives a one-line error (exit code 1), not a traceback."""

from __future__ import annotations

import pytest
import torch

from sgn.cli import main
from sgn.engine.checkpoint import save_checkpoint

from tests.helpers import tiny_config, write_config


def _error(capsys, argv):
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 1, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith(f"sgn {argv[0]}: error:"), err
    return err


@pytest.fixture()
def files(synthetic_root, tmp_path):
    cfg = tiny_config(synthetic_root, epochs=1)
    good = write_config(cfg, tmp_path / "good.yaml")
    no_lr = tiny_config(synthetic_root)
    del no_lr["train"]["lr"]
    no_model = tiny_config(synthetic_root)
    del no_model["model"]
    bad_root = tiny_config(synthetic_root)
    bad_root["data"]["root"] = str(tmp_path / "nowhere")
    corrupt = tmp_path / "corrupt.pth"
    corrupt.write_bytes(b"\x00garbage" * 100)
    # a checkpoint of a 19-class (KITTI-360) run
    k19 = tmp_path / "k19.pth"
    save_checkpoint(k19, {"model": {"w": torch.zeros(1)}, "config": {"data": {"num_classes": 19}}})
    return {"good": good, "no_lr": write_config(no_lr, tmp_path / "no_lr.yaml"),
            "no_model": write_config(no_model, tmp_path / "no_model.yaml"),
            "bad_root": write_config(bad_root, tmp_path / "bad_root.yaml"),
            "corrupt": corrupt, "k19": k19, "tmp": tmp_path}


def test_train_errors(files, capsys):
    assert "missing key 'train.lr'" in _error(capsys, ["train", "--config", str(files["no_lr"])])
    assert "missing key 'model'" in _error(capsys, ["train", "--config", str(files["no_model"])])
    assert "data root not found" in _error(capsys, ["train", "--config", str(files["bad_root"])])
    assert "data root not found" in _error(capsys, ["train", "--config", str(files["good"]),
                                                    "--data-root", str(files["tmp"] / "missing")])
    assert "config not found" in _error(capsys, ["train", "--config", str(files["tmp"] / "none.yaml")])
    work = files["tmp"] / "work"
    work.mkdir()
    (work / "last.pth").write_bytes(b"junk")
    assert "corrupt" in _error(capsys, ["train", "--config", str(files["good"]), "--work-dir", str(work),
                                        "--resume", "--no-progress"])


def test_eval_errors(files, capsys):
    base = ["eval", "--config", str(files["good"]), "--no-progress"]
    assert "corrupt" in _error(capsys, base + ["--checkpoint", str(files["corrupt"])])
    assert "19 classes" in _error(capsys, base + ["--checkpoint", str(files["k19"])])
    assert "checkpoint not found" in _error(capsys, base + ["--checkpoint", str(files["tmp"] / "x.pth")])
    assert "missing key 'model'" in _error(capsys, ["eval", "--config", str(files["no_model"]),
                                                    "--checkpoint", str(files["corrupt"])])
    assert "data root not found" in _error(capsys, ["eval", "--predictions", str(files["tmp"]),
                                                    "--data-root", str(files["tmp"] / "missing")])
    assert "give one of --checkpoint or --model" in _error(capsys, ["eval", "--config", str(files["good"])])


def test_predict_errors(files, capsys):
    base = ["predict", "--config", str(files["good"]), "--out", str(files["tmp"] / "p"), "--no-progress"]
    assert "corrupt" in _error(capsys, base + ["--checkpoint", str(files["corrupt"])])
    assert "19 classes" in _error(capsys, base + ["--checkpoint", str(files["k19"])])
    assert "data root not found" in _error(capsys, ["predict", "--config", str(files["bad_root"]), "--out", "p",
                                                    "--checkpoint", str(files["corrupt"])])


def test_render_and_demo_errors(files, capsys):
    assert "no such file" in _error(capsys, ["render", str(files["tmp"] / "x.label"), "--out", "x.png"])
    assert "demo config not found" in _error(capsys, ["demo", "--quick", "--out", str(files["tmp"] / "d"),
                                                      "--config", str(files["tmp"] / "none.yaml")])


def test_a_misspelt_option_is_one_line_with_the_closest_option(files, capsys):
    """Before argparse would say a required option is missing, or dump its usage."""
    assert main(["train", "--confg", str(files["good"])]) == 2
    err = capsys.readouterr().err
    assert err == "sgn train: error: unknown option --confg; did you mean --config?\n", err
    assert main(["eval", "--chekpoint", "K"]) == 2
    assert capsys.readouterr().err == "sgn eval: error: unknown option --chekpoint; did you mean --checkpoint?\n"
    assert main(["eval", "--out=x.json", "--predictions", str(files["tmp"]), "--chekpoint=K"]) == 2
    assert "did you mean --checkpoint?" in capsys.readouterr().err  # --opt=value, and the old --out still parses
    assert main(["render", "x.label", "--xyzzy"]) == 2
    assert capsys.readouterr().err == "sgn render: error: unknown option --xyzzy; sgn render --help lists the options\n"
    # unambiguous abbreviations still parse as argparse allows them, and "--" ends the options
    assert main(["eval", "--config", str(files["good"]), "--checkpoint", str(files["corrupt"]), "--no-prog"]) == 1
    assert "unknown option" not in capsys.readouterr().err


def test_config_errors_name_the_file_not_its_name_field(files, capsys):
    import yaml

    bad = files["tmp"] / "bad.yaml"
    cfg = yaml.safe_load(files["good"].read_text())
    cfg["name"] = "mytiny"
    cfg["train"]["epocs"] = 3
    bad.write_text(yaml.safe_dump(cfg))
    for argv in (["train", "--config", str(bad)], ["eval", "--config", str(bad), "--checkpoint", "K.pth"],
                 ["predict", "--config", str(bad), "--checkpoint", "K.pth", "--out", str(files["tmp"] / "p")]):
        assert f"config {bad}: unknown key 'train.epocs'; did you mean 'train.epochs'?" in _error(capsys, argv)
    del cfg["train"]["epocs"]
    del cfg["train"]["lr"]
    bad.write_text(yaml.safe_dump(cfg))
    assert f"config {bad}: missing key 'train.lr'" in _error(capsys, ["train", "--config", str(bad)])
    assert f"config {files['good']} after --set: unknown key 'train.lrr'" in _error(
        capsys, ["train", "--config", str(files["good"]), "--set", "train.lrr=1"])


def test_a_folder_given_to_render_is_named_as_a_folder(files, capsys):
    empty = files["tmp"] / "e"
    empty.mkdir()
    err = _error(capsys, ["render", str(empty), "--out", str(files["tmp"] / "x.png")])
    assert f"{empty} is a folder, not a volume" in err and "no such file" not in err and "--video" in err
