"""``sgn demo``: the whole pipeline on synthetic data, on a CPU, in a few minutes.

1. writes a small synthetic dataset in the SemanticKITTI layout (train sequence 00,
   held-out validation sequence 08, different scenes; the ``demo`` preset: the 8 classes of
   a street that its 0.8 m grid resolves, ``sgn.data.synthetic.PRESETS``);
2. trains the packaged ``sgn_tiny`` config on it (its geometry the data's, the CE class
   weights from the training labels) with a progress bar and its learning curves
   (``work_dir/curves.png``, refreshed as it trains, a validation every 10 epochs);
3. evaluates the trained model on the held-out frames and prints the metric table, with
   the mIoU over the classes the scenes hold; ``plots/`` gets the per-class IoU and the
   confusion matrix;
4. writes benchmark ``.label`` predictions for them and a render of one scene next
   to its ground truth;
5. says where everything is and which ``sgn`` commands repeat each step.

It runs with one intra-op thread (``--threads``), whatever the machine: its digits depend on the
thread count and on the CPU's kernels, not on anything else (README).

``--dataset nyuv2`` does the same indoors: synthetic rooms in the NYUv2 SSC layout (NYUtrain,
held-out NYUtest), their 1:4 label cache, and the packaged ``sgn_tiny_nyuv2``.
"""

from __future__ import annotations

import argparse
import logging
import shlex
import time
from pathlib import Path
from typing import Any, Mapping

import yaml

from sgn.errors import SGNUserError
from sgn.options import add_device, add_no_progress

log = logging.getLogger(__name__)

DEFAULT_CONFIG = "sgn_tiny"  # a packaged config (sgn/configs/sgn_tiny.yaml)

# (preset, train frames, val frames, epochs): 5 frames per labelled keyframe.
BUDGETS: dict[str, tuple[str, int, int, int]] = {
    "default": ("demo", 60, 40, 40),    # 12 train / 8 held-out keyframes, 480 iterations
    "quick": ("tiny", 10, 5, 2),        # 2 / 1 keyframes, 4 iterations (tests, smoke runs)
}
# Training settings of the demo (override the config's train section); the CE class weights come
# from the training labels (`sgn class-weights`' rule). How they were chosen (docs/training.md,
# "The demo"): on the demo preset at 240 iterations weights from the data gave a scene-class
# mIoU of 23.8 % against 19.8 % with the SemanticKITTI table's, 480 iterations 40.0 %; lr 5e-3
# beat 1e-3 and 3e-3 at 180 iterations on the earlier small preset. A validation every 10
# epochs draws the curves' IoU / mIoU.
DEMO_TRAIN = {"batch_size": 1, "lr": 5.0e-3, "warmup_iters": 10, "val_every": 10, "num_workers": 0}
DEMO_FLIP_PROB = 0.5  # mirrored training frames: cars on both sides of the street (car IoU 9 -> 31 %)
# Intra-op threads, fixed: the digits depend on the count (README, "Results"). One thread, not the
# two cores: on this project's shared 2-core machine one thread took 2.7 min and two 3.1-3.7 min
# (a pool of two stalls at every barrier when another process holds a core).
DEMO_THREADS = 1
# NYUv2: (preset, train rooms, held-out rooms, epochs); lr 2e-3 (not tuned)
NYU_BUDGETS: dict[str, tuple[str, int, int, int]] = {"default": ("small", 60, 12, 4), "quick": ("tiny", 2, 1, 1)}
NYU_DEMO_TRAIN = {**DEMO_TRAIN, "lr": 2.0e-3, "val_every": 0}
NYU_CONFIG = "sgn_tiny_nyuv2"


def make_nyu_data(root: Path, preset: str, train_frames: int, val_frames: int, seed: int,
                  progress: bool = True) -> None:
    """Synthetic rooms and their label cache (``sgn make-synthetic`` + ``prepare-labels --dataset nyuv2``)."""
    from tqdm import tqdm

    from sgn.data.commands.prepare_labels import prepare_nyu_frame
    from sgn.data.synthetic_nyu import make_synthetic_nyu

    with tqdm(total=2 * (train_frames + val_frames), desc="synthetic rooms + labels", unit="step",
              dynamic_ncols=True, disable=not progress) as bar:
        make_synthetic_nyu(root, {"train": train_frames, "test": val_frames}, seed, preset, progress=bar.update)
        for split in ("NYUtrain", "NYUtest"):
            for src in sorted((root / split).glob("*.bin")):
                prepare_nyu_frame((src, root / "preprocess" / "labels" / split, True))
                bar.update(1)


def make_data(root: Path, preset: str, train_frames: int, val_frames: int, seed: int,
              progress: bool = True) -> None:
    """The synthetic driving data of the demo: sequence 00 to train on, 08 held out."""
    from tqdm import tqdm

    from sgn.data import make_synthetic_dataset

    with tqdm(total=train_frames + val_frames, desc="synthetic data", unit="frame", dynamic_ncols=True,
              disable=not progress) as bar:
        def tick(_: int) -> None:
            bar.update(1)

        make_synthetic_dataset(root, sequences=("00",), frames=train_frames, seed=seed, preset=preset, progress=tick)
        make_synthetic_dataset(root, sequences=("08",), frames=val_frames, seed=seed, preset=preset, progress=tick)


def demo(out: str | Path = "demo_out", quick: bool = False, config: str | Path | None = None,
         epochs: int | None = None, device: str = "cpu", seed: int = 0, dataset: str = "semantickitti",
         progress: bool = True, threads: int = DEMO_THREADS) -> dict[str, Any]:
    """Run the demo into ``out`` (``dataset``: ``semantickitti`` or ``nyuv2``) with ``threads``
    intra-op threads (restored after it); returns paths and metrics.

    The config it writes names its data by absolute path, so its commands work from any folder."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        return _demo(out, quick, config, epochs, device, seed, dataset, progress)
    finally:
        torch.set_num_threads(before)


def _demo(out: str | Path, quick: bool, config: str | Path | None, epochs: int | None, device: str, seed: int,
          dataset: str, progress: bool) -> dict[str, Any]:
    from sgn.data import build_dataset, synthetic_data_config
    from sgn.configs import load_config
    from sgn.engine.common import prepare_config
    from sgn.engine.distributed import init_distributed
    from sgn.data.io import write_text_atomic
    from sgn.engine.checkpoint import load_predictor
    from sgn.engine.evaluate import write_metrics
    from sgn.engine.inference import evaluate_model
    from sgn.engine.predict import prediction_path, predict_split
    from sgn.data.synthetic import scene_classes
    from sgn.engine.plots import CURVES, plot_evaluation
    from sgn.engine.train import train
    from sgn.metrics import format_table

    t0 = time.time()
    from sgn.configs import resolve_config

    nyu = dataset in ("nyuv2", "nyu")
    if not nyu and dataset not in ("semantickitti", "synthetic"):
        raise SGNUserError(f"demo --dataset must be semantickitti or nyuv2, got {dataset!r}")
    try:
        config_path = resolve_config(config or (NYU_CONFIG if nyu else DEFAULT_CONFIG))
    except FileNotFoundError as exc:
        raise FileNotFoundError(f"demo {exc}") from None
    cfg = load_config(config_path)  # a broken config fails before any data is written
    from sgn.data.io import check_output_path

    out = check_output_path(out, folder=True).resolve()
    preset, train_frames, val_frames, default_epochs = (NYU_BUDGETS if nyu else BUDGETS)["quick" if quick else "default"]
    data_root = out / ("data_nyuv2" if nyu else "data")
    stamp = {"preset": preset, "train_frames": train_frames, "val_frames": val_frames, "seed": seed}
    stamp_file = data_root / "demo.yaml"
    if not (stamp_file.is_file() and yaml.safe_load(stamp_file.read_text()) == stamp):
        print(f"[1/4] writing synthetic data to {data_root}")
        if data_root.is_dir():  # the demo owns this folder: data of another demo budget is replaced
            import shutil

            shutil.rmtree(data_root)
        (make_nyu_data if nyu else make_data)(data_root, preset, train_frames, val_frames, seed, progress)
        write_text_atomic(stamp_file, yaml.safe_dump(stamp))
    else:
        print(f"[1/4] reusing the synthetic data in {data_root}")
    t_data = time.time() - t0

    cfg["name"] = f"{cfg.get('name', 'sgn_tiny')}_demo"
    frames = cfg.get("data", {}).get("frames", [0])
    if nyu:  # the config's geometry, the rooms' root; NYU's val split is NYUtest
        cfg["data"]["root"] = str(data_root)
    else:
        cfg["data"] = synthetic_data_config(data_root, preset, frames=frames)
        cfg["data"].update(splits={"train": ["00"], "val": ["08"]}, flip_prob=DEMO_FLIP_PROB)
    cfg.setdefault("train", {}).update(NYU_DEMO_TRAIN if nyu else DEMO_TRAIN, epochs=int(epochs or default_epochs),
                                       seed=seed)
    scene = [] if nyu else scene_classes(preset)
    if not nyu:
        cfg.setdefault("model", {})["class_weights"] = training_class_weights(cfg["data"])
    cfg = prepare_config(cfg, sections=("data", "model", "train"))
    work_dir = out / "work_dir"
    config_file = out / f"{cfg['name']}.yaml"
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(config_file, yaml.safe_dump(cfg, sort_keys=False))

    replaced = ""
    if work_dir.is_dir():  # the demo owns its work dir: a rerun starts over
        import shutil

        shutil.rmtree(work_dir)
        replaced = f"; the previous demo run in {work_dir} was replaced"
    import torch

    n = torch.get_num_threads()
    print(f"[2/4] training {cfg['name']} on {device} ({cfg['train']['epochs']} epochs, {n} thread{'s' * (n != 1)}"
          f"{replaced}); learning curves in {work_dir / CURVES}")
    t1 = time.time()
    log_file = work_dir / "log.jsonl"
    summary = train(cfg, work_dir, device=device, progress=progress)
    t_train = time.time() - t1
    checkpoint = work_dir / "last.pth"

    # NYU's held-out set is NYUtest, its "test" split (also reachable as "val")
    split = "test" if nyu else "val"
    print("[3/4] evaluating on the held-out synthetic " + ("rooms (NYUtest)" if nyu else "frames (sequence 08)"))
    info = init_distributed(device)
    val_set = build_dataset(cfg["data"], split)
    model = load_predictor(cfg, checkpoint, info.device)
    metrics = evaluate_model(model, cfg, val_set, info, progress=progress)
    if scene:
        metrics["scene_classes"] = scene
        metrics["scene_miou"] = {k: scene_miou(r, scene) for k, r in metrics["ranges"].items()}
    sequences = sorted({seq for seq, _ in val_set.samples})
    metrics_file = write_metrics(out / "metrics.json", metrics, split=split, sequences=sequences,
                                 checkpoint=str(checkpoint), config=str(config_file))
    table = format_table(metrics, title=f"{cfg['name']}: held-out synthetic frames, {len(val_set)} samples")
    print(table)
    if scene:
        print(f"mIoU over the {len(scene)} classes of the synthetic scenes ({', '.join(scene)}): "
              + "  ".join(f"{k} m {100 * v:.2f}" for k, v in metrics["scene_miou"].items()))
    summary_file = out / "metrics.md"
    write_text_atomic(summary_file, metrics_markdown(metrics, cfg["name"], summary["global_iter"], len(val_set),
                                                     time.time() - t0))
    plots = plot_evaluation(metrics, out / "plots", f"{cfg['name']}, held-out frames", scene or None)

    print("[4/4] writing predictions and a render")
    pred_dir = out / "predictions"
    predict_split(model, cfg, val_set, pred_dir, info, render=1, progress=progress)
    seq, fid = val_set.samples[0]
    render = pred_dir / "renders" / f"{seq}_{fid}.png"
    total = time.time() - t0
    print()
    print(f"done in {total / 60:.1f} min (data {t_data:.0f} s, training {t_train:.0f} s "
          f"for {summary['global_iter']} iterations)")
    print(f"  data          {data_root}")
    print(f"  config        {config_file}")
    print(f"  checkpoint    {checkpoint}")
    print(f"  training log  {log_file}  (as learning curves: {work_dir / CURVES})")
    print(f"  metrics       {metrics_file}  (the table as markdown: {summary_file})")
    print(f"  plots         {plots[0]}, {plots[1]}")
    print(f"  predictions   {pred_dir / 'sequences'}  (e.g. {prediction_path(pred_dir, seq, fid)})")
    print(f"  render        {render}  (prediction above, ground truth below)")
    print("repeat a step (from any folder):")
    q = shlex.quote
    print(f"  sgn eval --config {q(str(config_file))} --checkpoint {q(str(checkpoint))} --split {split} "
          f"--plots {q(str(out / 'plots'))}")
    print(f"  sgn eval --predictions {q(str(pred_dir))} --config {q(str(config_file))} --split {split}")
    print(f"  sgn render {q(str(prediction_path(pred_dir, seq, fid)))} --config {q(str(config_file))} --out scene.png")
    if not nyu:
        print("your own camera (here: the held-out sequence's images as a bare folder):")
        print("  " + own_camera_command(config_file, checkpoint, data_root, seq, out / "own_camera",
                                        temporal=len(frames) > 1))
    print("deploy (an AOTInductor package, then predictions from it):")
    print(f"  sgn export --config {q(str(config_file))} --checkpoint {q(str(checkpoint))} --out {q(str(out / 'model.pt2'))}")
    print(f"  sgn predict --config {q(str(config_file))} --model {q(str(out / 'model.pt2'))} --split {split} "
          f"--out {q(str(out / 'predictions_pt2'))}")
    return {"metrics": metrics, "table": table, "seconds": total, "train_seconds": t_train,
            "iterations": summary["global_iter"], "checkpoint": checkpoint, "metrics_file": metrics_file,
            "predictions": pred_dir, "render": render, "config": config_file, "data_root": data_root,
            "curves": work_dir / CURVES, "plots": plots}


def training_class_weights(data_cfg: Mapping[str, Any]) -> list[float]:
    """CE weights from the voxel counts of the train split's labels, as `sgn class-weights`
    derives them (a class without voxels: the rarest present's weight)."""
    from sgn.data.classes import class_weights_from_frequencies
    from sgn.data.commands.class_weights import class_frequencies

    counts = class_frequencies(data_cfg, "train", progress=False)
    weights = class_weights_from_frequencies(counts)
    weights[counts == 0] = weights[counts > 0].max()
    return [float(w) for w in weights]


def scene_miou(scores: Mapping[str, Any], classes: list[str]) -> float:
    """The mean IoU over ``classes`` (the ones the synthetic scenes hold) of one range's scores."""
    return float(sum(scores["per_class_iou"][c] for c in classes) / len(classes))


def metrics_markdown(metrics: Mapping[str, Any], name: str, iterations: int, samples: int, seconds: float) -> str:
    """The demo's headline metrics (completion IoU / precision / recall and mIoU per range, in %;
    with ``scene_classes`` in ``metrics`` also the mIoU over those and their IoUs) as a markdown
    table, with the run it comes from: what the docs quote."""
    import torch

    import sgn
    from sgn.engine.common import markdown_table

    ranges = metrics.get("ranges") or {metrics.get("range", "all"): metrics}
    keys = sorted(ranges, key=lambda k: float(k) if k.replace(".", "", 1).isdigit() else float("inf"))
    rows = [[""] + [f"{k} m" if k.replace(".", "", 1).isdigit() else k for k in keys]]
    for label, field in (("IoU", "iou"), ("precision", "precision"), ("recall", "recall"), ("mIoU", "miou")):
        rows.append([label] + [f"{100 * ranges[k][field]:.2f}" for k in keys])
    scene = metrics.get("scene_classes")
    if scene:  # the mean over the classes the scenes hold, then each of them
        rows[-1][0] = f"mIoU, {len(next(iter(ranges.values()))['per_class_iou'])} classes"
        rows.append([f"**mIoU, the {len(scene)} scene classes**"]
                    + [f"**{100 * metrics['scene_miou'][k]:.2f}**" for k in keys])
        rows += [[c] + [f"{100 * ranges[k]['per_class_iou'][c]:.2f}" for k in keys] for c in scene]
    head = (f"`sgn demo`: {name}, {iterations} iterations, {samples} held-out samples, "
            f"{seconds / 60:.1f} min to make the data, train and evaluate (sgn {sgn.__version__}, torch {torch.__version__})")
    return head + "\n\n" + markdown_table(rows) + "\n"


def own_camera_command(config_file: Path, checkpoint: Path, data_root: Path, seq: str, out: Path,
                       temporal: bool) -> str:
    """``sgn predict --images`` on a synthetic sequence's files as they are on disk; a temporal
    config also needs the poses (``--config sgn_tiny_single`` trains one that does not)."""
    from sgn.data.layout import SemanticKITTILayout

    tree = SemanticKITTILayout(data_root)
    argv = ["sgn", "predict", "--config", str(config_file), "--checkpoint", str(checkpoint), "--out", str(out),
            "--images", str(tree.image_dir(seq)), "--intrinsics", str(tree.calib_path(seq)),
            "--depth", str(tree.depth_folder(seq))]
    if temporal:
        argv += ["--poses", str(tree.poses_path(seq))]
    return shlex.join(argv)


# ------------------------------------------------------------------------- command line

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="demo_out", help="folder for everything the demo writes (default demo_out)")
    parser.add_argument("--quick", action="store_true", help="a much smaller run (seconds; for smoke tests)")
    parser.add_argument("--config", default=None, help=f"model config, a path or a packaged name (default {DEFAULT_CONFIG})")
    parser.add_argument("--epochs", type=int, default=None, help="training epochs (default: 40, quick: 2)")
    add_device(parser, "cpu")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=DEMO_THREADS,
                        help=f"intra-op threads (default {DEMO_THREADS}, whatever the machine: the metrics' digits depend on it)")
    parser.add_argument("--dataset", default="semantickitti", choices=["semantickitti", "nyuv2"],
                        help="nyuv2: synthetic indoor rooms and sgn_tiny_nyuv2 (default: driving scenes, sgn_tiny)")
    add_no_progress(parser)


def run(args: argparse.Namespace) -> int:
    if args.epochs is not None and args.epochs < 1:
        raise SGNUserError("--epochs must be at least 1")
    if args.threads < 1:
        raise SGNUserError(f"--threads must be at least 1, got {args.threads}")
    demo(args.out, quick=args.quick, config=args.config, epochs=args.epochs, device=args.device, seed=args.seed,
         dataset=args.dataset, progress=not args.no_progress, threads=args.threads)
    return 0
