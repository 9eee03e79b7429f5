"""`sgn predict` / `sgn eval` on a trained sgn_tiny checkpoint and the tiny synthetic data."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from sgn.cli import main
from sgn.data import build_dataset, collate
from sgn.data import io as data_io
from sgn.data.classes import SEMANTIC_KITTI
from sgn.engine.common import prepare_config
from sgn.engine.train import train
from sgn.models import build_model

from tests.helpers import tiny_config, write_config


@pytest.fixture(scope="module")
def trained(synthetic_root, tmp_path_factory):
    """A checkpoint of sgn_tiny after a few iterations, and its config file."""
    tmp = tmp_path_factory.mktemp("trained")
    cfg = prepare_config(tiny_config(synthetic_root, epochs=3, lr=5e-3))
    train(cfg, tmp / "run", progress=False)
    return {"cfg": cfg, "config": write_config(cfg, tmp / "cfg.yaml"), "ckpt": tmp / "run" / "last.pth", "tmp": tmp}


def test_predict_writes_benchmark_label_files_with_the_inverse_map(trained, tmp_path, capsys):
    out = tmp_path / "pred"
    rc = main(["predict", "--config", str(trained["config"]), "--checkpoint", str(trained["ckpt"]),
               "--out", str(out), "--split", "val", "--render", "1", "--no-progress", "--num-workers", "0"])
    assert rc == 0, capsys.readouterr().err
    cfg = trained["cfg"]
    grid = tuple(cfg["data"]["grid_size"])
    files = sorted(out.glob("sequences/*/predictions/*.label"))
    assert [(f.parts[-3], f.stem) for f in files] == [("08", "000000"), ("08", "000005")]
    # the reference: argmax of the same model on the same sample, through the inverse map
    state = torch.load(trained["ckpt"], weights_only=False)
    model = build_model(cfg)
    model.load_state_dict(state["model"])
    model.eval()
    dataset = build_dataset(cfg["data"], "val")
    with torch.no_grad():
        pred = model(collate([dataset[0]]))["ssc_logits"].argmax(1)[0].numpy()
    raw = data_io.read_voxel_label(files[0], grid)
    assert raw.dtype == np.uint16 and raw.shape == grid
    assert files[0].stat().st_size == 2 * int(np.prod(grid))
    np.testing.assert_array_equal(raw, np.asarray(SEMANTIC_KITTI.inverse, dtype=np.uint16)[pred])
    assert set(np.unique(raw).tolist()) <= set(SEMANTIC_KITTI.inverse)
    assert (out / "renders" / "08_000000.png").stat().st_size > 1000
    assert not (out / "renders" / "08_000005.png").exists()


def test_eval_of_checkpoint_and_of_its_label_files_agree(trained, tmp_path, capsys):
    pred = tmp_path / "pred"
    assert main(["predict", "--config", str(trained["config"]), "--checkpoint", str(trained["ckpt"]),
                 "--out", str(pred), "--split", "val", "--no-progress", "--num-workers", "0"]) == 0
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert main(["eval", "--config", str(trained["config"]), "--checkpoint", str(trained["ckpt"]),
                 "--out", str(a), "--no-progress", "--num-workers", "0", "--plots", str(tmp_path / "plots")]) == 0
    printed = capsys.readouterr().out
    assert "mIoU" in printed and "12.8 m" in printed and "51.2 m" in printed and "traffic-sign" in printed
    for name in ("per_class_iou.png", "confusion.png"):  # --plots
        assert f"wrote {tmp_path / 'plots' / name}" in printed
        assert _png_size(tmp_path / "plots" / name)[0] > 300
    assert _png_size(trained["ckpt"].parent / "curves.png") == (1100, 750)  # what sgn train draws as it trains
    assert main(["eval", "--config", str(trained["config"]), "--data-root", str(trained["cfg"]["data"]["root"]),
                 "--predictions", str(pred), "--out", str(b), "--no-progress"]) == 0
    ma, mb = json.loads(a.read_text()), json.loads(b.read_text())
    for key in ("iou", "precision", "recall", "miou", "per_class_iou", "ranges"):
        assert ma[key] == mb[key], key
    assert set(ma["per_class_iou"]) == set(SEMANTIC_KITTI.names[1:])
    assert all(0.0 <= v <= 1.0 for v in [ma["iou"], ma["precision"], ma["recall"], ma["miou"]])
    assert set(ma["ranges"]) == {"12.8", "25.6", "51.2"} and ma["iou"] == ma["ranges"]["51.2"]["iou"]


def _png_size(path):
    import cv2

    img = cv2.imread(str(path))
    assert img is not None, path
    return img.shape[1], img.shape[0]


def test_eval_predictions_with_a_missing_file_is_a_one_line_error(trained, tmp_path, capsys):
    pred = tmp_path / "pred"
    (pred / "sequences" / "08" / "predictions").mkdir(parents=True)
    rc = main(["eval", "--config", str(trained["config"]), "--predictions", str(pred), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 1 and "prediction files missing" in err and err.count("\n") == 1


def test_any_predictor_plugs_into_predict_and_eval(synthetic_root, tmp_path):
    """The commands run a predictor (a callable batch -> {"ssc_logits"}), not SGN as such: the hook
    another model file (an exported program, say) plugs into (sgn.engine.checkpoint.load_predictor)."""
    from sgn.engine.distributed import DistInfo
    from sgn.engine.inference import evaluate_model
    from sgn.engine.predict import predict_split

    cfg = prepare_config(tiny_config(synthetic_root))
    dataset = build_dataset(cfg["data"], "val")
    K = cfg["data"]["num_classes"]

    def road_everywhere(batch):
        logits = torch.zeros(batch["img"].shape[0], K, *cfg["data"]["grid_size"])
        logits[:, SEMANTIC_KITTI.names.index("road")] = 1.0
        return {"ssc_logits": logits}

    written = predict_split(road_everywhere, cfg, dataset, tmp_path / "pred", DistInfo(), render=1, progress=False)
    assert len(written) == len(dataset) and (tmp_path / "pred" / "renders" / "08_000000.png").is_file()
    raw = data_io.read_voxel_label(written[0], cfg["data"]["grid_size"])
    assert set(np.unique(raw)) == {SEMANTIC_KITTI.inverse[SEMANTIC_KITTI.names.index("road")]}
    metrics = evaluate_model(road_everywhere, cfg, dataset, DistInfo(), progress=False)
    assert metrics["num_samples"] == len(dataset) and 0 < metrics["per_class_iou"]["road"] < 1


def test_predict_without_split_on_a_tree_without_test_sequences_says_what_it_predicts(trained, tmp_path, capsys):
    """The default split is the benchmark's test split; on a train / val tree the error says so
    and how to predict the held-out frames (docs/training.md's predict -> render example)."""
    rc = main(["predict", "--config", str(trained["config"]), "--checkpoint", str(trained["ckpt"]),
               "--out", str(tmp_path / "p"), "--no-progress", "--num-workers", "0"])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and err.count("\n") == 0, err
    assert "no semantickitti samples for split 'test'" in err and "--split val predicts the held-out frames" in err
