"""``sgn verify-data``: walk the tree the loader will read and say what is missing or broken.

For every split and sequence it checks, with the loader's own paths (the dataset's layout,
:mod:`sgn.data.layout`) and temporal-frame rule (SPEC §4.3), one function per check:
the keyframes (``voxels/*.bin``), ``calib.txt`` and ``poses.txt`` (they parse; poses lines vs
images, and enough of them for the temporal offsets), and for every keyframe and every frame
its offsets reach: the image (exists, at least ``data.image_size``), the pseudo-lidar ``.bin``
(exists, whole float32 rows), the depth map (its shape = the image's), the labels (prepared
``*_1_1.npy`` / ``*_1_2.npy`` of the grid's shape, else ``voxels/*.label`` of the right size)
and the voxel files' sizes. Only sizes and headers are read (PNG and ``.npy`` headers), so a
full SemanticKITTI tree takes seconds. SemanticKITTI and SSCBench-KITTI-360 trees are walked
here, NYUv2 trees (``NYUtrain`` / ``NYUtest``) by :mod:`sgn.data.commands.verify_nyu`.

Also: a sequence whose images stop short of the frames ``poses.txt`` lists (an interrupted copy
or ``make-synthetic``) is incomplete; files in an image folder that are not named like a frame
are stray (named, not counted); a tree written by ``make-synthetic`` for another grid or image
size than the config's (its ``synthetic.yaml`` says) is one error saying so, not one per file.

Prints one table (a row per sequence) and the first problems with their files and the command
that fixes each, one message per root cause. Errors stop training or evaluation (or leave a
sequence incomplete); warnings do not. Exit status 0 when there are no errors.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from sgn.data import io
from sgn.data.commands.report import ERROR, WARNING, Report, format_report, report_json
from sgn.data.layout import Layout, layout_of

log = logging.getLogger("sgn.verify")


def _grid_text(grid: Sequence[int]) -> str:
    return "x".join(str(int(g)) for g in grid)


# ----------------------------------------------------------------------------- geometry

def synthetic_mismatch(root: Path, data: dict[str, Any]) -> str | None:
    """What differs between a tree ``make-synthetic`` wrote (its ``synthetic.yaml``) and the
    config's ``data``: grid, voxel size, origin, image size; None when they agree or the tree
    has no ``synthetic.yaml``. The message says which preset goes with the config."""
    import yaml

    from sgn.data.synthetic import PRESETS

    path = root / "synthetic.yaml"
    try:
        params = (yaml.safe_load(path.read_text()) or {}).get("params") if path.is_file() else None
    except (yaml.YAMLError, UnicodeDecodeError, AttributeError):
        params = None
    if not isinstance(params, dict):
        return None
    have = {"grid_size": [int(g) for g in params.get("grid_size", ())],
            "voxel_size": float(params.get("voxel_size", 0)), "origin": [float(o) for o in params.get("origin", ())],
            "image_size": [int(v) for v in params.get("image_hw", ())]}
    # only what the config (or --set) says: verify-data --data-root alone assumes no geometry
    want = {"grid_size": [int(g) for g in data.get("grid_size", have["grid_size"])],
            "voxel_size": float(data.get("voxel_size", have["voxel_size"])),
            "origin": [float(o) for o in data.get("origin", have["origin"])],
            "image_size": [int(v) for v in data.get("image_size", have["image_size"])]}
    small = all(w <= h for w, h in zip(want["image_size"], have["image_size"]))  # a smaller crop reads fine
    diffs = [k for k in ("grid_size", "voxel_size", "origin") if want[k] != have[k]] + ([] if small else ["image_size"])
    if not diffs:
        return None

    def describe(d: dict[str, Any]) -> str:
        return (f"grid {_grid_text(d['grid_size'])} of {d['voxel_size']:g} m voxels from {d['origin']}, "
                f"{d['image_size'][0]}x{d['image_size'][1]} images")

    preset = next((n for n, c in PRESETS.items() if list(c.grid_size) == want["grid_size"]
                   and float(c.voxel_size) == want["voxel_size"]), None)
    write = f"`sgn make-synthetic --preset {preset}`" if preset else "a make-synthetic preset with this geometry"
    return (f"the tree was written by make-synthetic for {describe(have)} ({path}), but the config reads "
            f"{describe(want)} ({', '.join('data.' + k for k in diffs)} differ): check it with the config its data "
            f"was made for (synthetic.yaml's data: section), or write data for this config with {write}")


def _fix(kind: str, tree: Layout, seq: str, depth_present: bool = False) -> str:
    ds = "" if tree.dataset == "semantickitti" else f" --dataset {tree.dataset}"
    if kind == "lidar":
        method = "convert" if depth_present else "sgbm"
        return f"sgn depth --data-root {tree.root}{ds} --method {method} --sequences {seq}"
    if kind == "labels":
        return f"sgn prepare-labels --data-root {tree.root}{ds} --sequences {seq} --force"
    return ""


# ----------------------------------------------------------------------------- the walk

@dataclass
class Walk:
    """What every check of one tree reads: the report, the layout and the config's geometry."""

    rep: Report
    tree: Layout
    data: dict[str, Any]
    grid: tuple[int, ...]
    image_hw: tuple[int, int]
    offsets: list[int]
    has_labels: dict[str, bool]
    mismatch: str | None  # the tree was written for another geometry (one error says so)
    image_sizes: dict[Path, tuple[int, int] | str] = field(default_factory=dict)

    @property
    def temporal(self) -> bool:
        return len(self.offsets) > 1


@dataclass
class Sequence_:
    """One sequence under check: its keyframes, what its poses say, its row and counts."""

    split: str
    seq: str
    keyframes: list[str]
    row: dict[str, Any]
    counts: dict[str, Any] = field(default_factory=lambda: {"images": 0, "lidar": 0, "depth": 0, "labels": 0})
    poses: dict[int, Any] = field(default_factory=dict)
    num_frames: int = 0
    info_ok: bool = True
    frame_ids: set[int] = field(default_factory=set)
    n_images: int = 0
    reported_missing: set[int] = field(default_factory=set)
    geometry_checked: bool = True

    def add(self, w: Walk, severity: str, what: str, path: Path | str | None = None, fix: str = "",
            key: str | None = None) -> None:
        w.rep.add(severity, self.split, self.seq, what, path, fix=fix, key=key)


def verify(dataset: str, root: str | Path, data: dict[str, Any], splits: dict[str, Sequence[str]],
           progress: bool = True) -> Report:
    """Check every split's sequences; returns the report (rows and problems)."""
    from sgn.configs.schema import dataset_default

    root = Path(root)
    if dataset == "nyuv2":
        from sgn.data.commands.verify_nyu import verify_nyu

        return verify_nyu(root, data, splits, progress)
    rep = Report()
    if not root.is_dir():
        rep.add(ERROR, "-", "-", f"data root not found (expected the {dataset} layout)", root)
        return rep
    tree = layout_of({**data, "dataset": dataset}, root)
    has_labels = {s: s not in tree.splits_without_labels for s in splits}
    if data.get("with_labels") is not None:
        has_labels = {s: bool(data["with_labels"]) for s in splits}
    # data written for another geometry: one error, and no per-file errors that only repeat it
    mismatch = synthetic_mismatch(root, data) if dataset == "semantickitti" else None
    if mismatch:
        rep.add(ERROR, "-", "-", mismatch, key="geometry")
    hw = [int(v) for v in data.get("image_size") or dataset_default(dataset, "image_size")]
    w = Walk(rep, tree, data, tuple(int(g) for g in data.get("grid_size") or dataset_default(dataset, "grid_size")),
             (hw[0], hw[1]), [int(f) for f in data.get("frames", [0])], has_labels, mismatch)
    jobs = find_sequences(w, splits)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=sum(len(s.keyframes) for s in jobs), desc="verify-data", unit="keyframe",
                   dynamic_ncols=True, leave=False)
    for s in jobs:
        check_sequence(w, s, bar)
    if bar is not None:
        bar.close()
    if mismatch:  # every sequence was written for another geometry: none of them reads as this config asks
        for row in rep.rows:
            if row.get("status") == "ok":
                row["status"] = "ERRORS"
    return rep


def find_sequences(w: Walk, splits: dict[str, Sequence[str]]) -> list[Sequence_]:
    """The sequences present (a row each; absent ones a row saying so); a split of which none is
    present is an error (a warning for test, which only prediction reads)."""
    jobs = []
    for split, seqs in splits.items():
        present = 0
        for name in seqs:
            seq = w.tree.sequence_name(name)
            keyframes = w.tree.keyframes(seq)
            if keyframes is None:
                w.rep.rows.append({"split": split, "sequence": seq, "status": "absent"})
                continue
            present += 1
            jobs.append(Sequence_(split, seq, keyframes, {"split": split, "sequence": seq,
                                                          "keyframes": len(keyframes), "status": "ok"}))
        if present == 0:
            sev = WARNING if split == "test" else ERROR
            need = "`sgn predict --split test`" if split == "test" else ("training" if split == "train" else "evaluation")
            w.rep.add(sev, split, "-", f"no sequence of split {split} is present (looked for "
                      f"{', '.join(map(str, seqs))} under {w.tree.sequences_dir()}); {need} needs one", fix="")
    return jobs


def check_sequence(w: Walk, s: Sequence_, bar: Any = None) -> None:
    """Every check of one sequence, its row's counts at the end."""
    w.rep.rows.append(s.row)
    before = len(w.rep.errors)
    if not s.keyframes:
        s.add(w, ERROR, "no keyframes (voxels/*.bin) in this sequence", w.tree.voxels_dir(s.seq))
    check_calib_and_poses(w, s)
    check_image_folder(w, s)
    check_voxel_grid(w, s)
    for fid in s.keyframes:
        check_keyframe(w, s, fid)
        if bar is not None:
            bar.update(1)
    check_complete(w, s)
    if not w.has_labels.get(s.split, True):
        s.counts["labels"] = "-"
    w.rep.end_row(s.row, s.counts, before)


def check_calib_and_poses(w: Walk, s: Sequence_) -> None:
    """calib.txt (SemanticKITTI) and poses.txt parse: the loader reads both for every sequence."""
    try:
        calib = w.tree.calib_path(s.seq)
        if calib is not None:
            io.read_calib(calib)
            cam = io.read_poses(w.tree.poses_path(s.seq))
            s.poses = {i: None for i in range(len(cam))}
            s.num_frames = len(cam)
        else:
            s.poses = dict.fromkeys(io.read_poses_kitti360(w.tree.poses_path(s.seq)))
            s.num_frames = max(s.poses, default=-1) + 1
    except (ValueError, FileNotFoundError, OSError) as exc:
        s.info_ok = False
        msg = str(exc)
        path = msg.split(": ", 1)[0] if ": " in msg else None
        s.add(w, ERROR, msg.split(": ", 1)[-1] if path else msg, path,
              fix="restore the file from the dataset's download", key="calib/poses")


def check_image_folder(w: Walk, s: Sequence_) -> None:
    """The image folder's frames (named like a frame; anything else is stray: named, not counted)."""
    img_dir = w.tree.image_dir(s.seq)
    names = sorted(p.name for p in img_dir.iterdir() if p.is_file()) if img_dir.is_dir() else []
    frame_files = [n for n in names if w.tree.frame_name.fullmatch(n)]
    stray = [n for n in names if n not in frame_files and not n.startswith(".")]
    if stray:
        s.add(w, WARNING, f"{len(stray)} file(s) not named like a frame ({w.tree.frame_pattern}), not read and not "
              f"counted: {', '.join(repr(n) for n in stray[:3])}", img_dir / stray[0], fix="remove or rename them",
              key="stray")
    s.n_images = len(frame_files)
    s.frame_ids = {int(n.split(".")[0]) for n in frame_files}
    if w.tree.sparse_poses:  # frames without a pose count too
        s.num_frames = max(s.num_frames, s.n_images)
    s.row.update(frames=s.n_images, poses=len(s.poses) if s.info_ok else "bad")


def voxel_grid_mismatch(sizes: dict[str, set[int]], grid: Sequence[int]) -> str | None:
    """Every voxel file of one kind of a sequence has the same size, and not the grid's: the data
    is for another ``data.grid_size`` (one message, not one per file). ``sizes``: ext -> the sizes."""
    n = int(np.prod(grid))
    for ext, per_voxel in (("bin", 1 / 8), ("label", 2)):
        got = sizes.get(ext, set())
        if len(got) == 1 and next(iter(got)) != int(n * per_voxel):
            size = next(iter(got))
            voxels = int(size / per_voxel)
            return (f"every voxels/*.{ext} is {size} bytes, a grid of {voxels} voxels, but data.grid_size "
                    f"{_grid_text(grid)} has {n}: the data was written for another grid; check it with the "
                    "config it was made for (data.grid_size, data.voxel_size)")
    return None


def check_voxel_grid(w: Walk, s: Sequence_) -> None:
    """Voxel files all of another grid's size: one error, and no per-file size errors after it."""
    sizes: dict[str, set[int]] = {}
    for fid in s.keyframes:
        for ext in ("bin", "label"):
            vp = w.tree.voxel_path(s.seq, fid, ext)
            if vp.is_file():
                sizes.setdefault(ext, set()).add(vp.stat().st_size)
    other_grid = None if w.mismatch else voxel_grid_mismatch(sizes, w.grid)
    if other_grid:
        s.add(w, ERROR, other_grid, w.tree.voxels_dir(s.seq), key="voxel grid")
    s.geometry_checked = not (w.mismatch or other_grid)


def check_keyframe(w: Walk, s: Sequence_, fid: str) -> None:
    """The frames a keyframe reads (its temporal offsets' too), its voxel files and its labels."""
    from sgn.data.projection import resolve_frames

    f = int(fid)
    available = set(s.poses) if w.tree.sparse_poses else None
    frames = resolve_frames(f, w.offsets, s.num_frames, available) if (s.info_ok and w.temporal) else [f]
    for g in dict.fromkeys(frames):
        hw = check_image(w, s, fid, g)
        depth_ok = check_depth(w, s, g, f, hw)
        check_points(w, s, fid, g, depth_ok)
    check_voxel_files(w, s, fid)
    if w.has_labels.get(s.split, True):
        check_labels(w, s, fid)


def image_size(w: Walk, path: Path) -> tuple[int, int] | str:
    """An image's ``(H, W)`` from its header, or what is wrong with it (each image read once)."""
    if path not in w.image_sizes:
        try:
            w.image_sizes[path] = tuple(io.image_header_size(path))
        except ValueError as exc:
            w.image_sizes[path] = str(exc).split(": ", 1)[-1]
    return w.image_sizes[path]


def check_image(w: Walk, s: Sequence_, fid: str, g: int) -> tuple[int, int] | None:
    """Frame ``g``'s image: there, readable, at least ``data.image_size``; its size, when readable."""
    img = w.tree.image_path(s.seq, g)
    fix = "restore the images from the dataset's download"
    if not img.is_file():
        s.reported_missing.add(g)
        s.add(w, ERROR, f"missing image (frame {g:06d}{'' if g == int(fid) else f' of keyframe {fid}'})", img,
              fix=fix, key="image missing")
        return None
    hw = image_size(w, img)
    if isinstance(hw, str):  # unreadable: its depth map is not compared with it
        s.add(w, ERROR, hw, img, fix="restore the image from the dataset's download", key="image unreadable")
        return None
    H, W = w.image_hw
    if (hw[0] < H or hw[1] < W) and not w.mismatch:
        s.add(w, ERROR, f"image is {hw[0]}x{hw[1]}, smaller than data.image_size {H}x{W}", img,
              fix="restore the image from the dataset's download", key="image size")
    elif g == int(fid):
        s.counts["images"] += 1
    return hw


def check_depth(w: Walk, s: Sequence_, g: int, f: int, hw: tuple[int, int] | None) -> bool:
    """Frame ``g``'s depth map (optional: only ``sgn depth --method convert`` reads it): a
    ``.npy`` of its image's size. True when it is there and fits."""
    dpath = w.tree.depth_path(s.seq, g)
    if not dpath.is_file():
        return False
    shape = io.npy_header_shape(dpath)
    if shape is None or (hw and shape[-2:] != tuple(hw)):
        s.add(w, WARNING, f"depth map {'is not a .npy file' if shape is None else f'is {shape}'}"
              + (f", its image {hw[0]}x{hw[1]}" if hw and shape else ""), dpath,
              fix="rewrite it with your depth estimator or `sgn depth --method sgbm --force`", key="depth shape")
        return False
    if g == f:
        s.counts["depth"] += 1
    return True


def check_points(w: Walk, s: Sequence_, fid: str, g: int, depth_ok: bool) -> None:
    """Frame ``g``'s pseudo-lidar: there, whole float32 (x, y, z, 1) rows."""
    lpath = w.tree.points_path(s.seq, g)
    f = int(fid)
    which = "" if g == f else f" (frame {g:06d} of keyframe {fid}, offset {g - f:+d})"
    if not lpath.is_file():
        s.add(w, ERROR, "missing pseudo-lidar" + which, lpath, fix=_fix("lidar", w.tree, s.seq, depth_ok),
              key="lidar missing")
        return
    size = lpath.stat().st_size
    if size == 0 or size % 16:
        s.add(w, ERROR, f"pseudo-lidar of {size} bytes is not whole float32 (x, y, z, 1) rows{which}", lpath,
              fix=_fix("lidar", w.tree, s.seq, depth_ok) + " --force", key="lidar size")
    elif g == f:
        s.counts["lidar"] += 1


def check_voxel_files(w: Walk, s: Sequence_, fid: str) -> None:
    """The keyframe's voxel files, of the grid's size (bit-packed .bin / .invalid, uint16 .label)."""
    n_vox = int(np.prod(w.grid))
    for ext, nbytes in (("bin", n_vox // 8), ("invalid", n_vox // 8), ("label", 2 * n_vox)):
        p = w.tree.voxel_path(s.seq, fid, ext)
        if s.geometry_checked and p.is_file() and p.stat().st_size != nbytes:
            s.add(w, ERROR, f"voxels/*.{ext} of {p.stat().st_size} bytes, expected {nbytes} for the grid "
                  f"{_grid_text(w.grid)}", p, fix="restore the voxel files from the dataset's download",
                  key=f"voxel {ext}")


def check_labels(w: Walk, s: Sequence_, fid: str) -> None:
    """The keyframe's labels: prepared ``*_1_1.npy`` / ``*_1_2.npy`` of the grid's shapes, else
    ``voxels/*.label`` (a warning: built at every load)."""
    p11 = w.tree.label_path(s.seq, fid, "1_1")
    p12 = w.tree.label_path(s.seq, fid, "1_2")
    label = w.tree.voxel_path(s.seq, fid, "label")
    fix = _fix("labels", w.tree, s.seq)
    ok = True
    for p, shape in ((p11, w.grid), (p12, tuple(g // 2 for g in w.grid))):
        if p.is_file() and s.geometry_checked:
            got = io.npy_header_shape(p)
            if got != shape:
                ok = False
                s.add(w, ERROR, f"prepared labels of shape {got}, expected {shape}", p, fix=fix, key="labels shape")
    if not p11.is_file():
        if label.is_file():
            s.add(w, WARNING, "no prepared labels: built from voxels/*.label at every load", p11,
                  fix=fix.replace(" --force", ""), key="labels unprepared")
        else:
            ok = False
            s.add(w, ERROR, f"no labels (neither prepared {p11.name} nor voxels/{label.name})", p11,
                  fix="restore voxels/*.label from the dataset's download, then " + fix.replace(" --force", ""),
                  key="labels missing")
    if ok:
        s.counts["labels"] += 1


def check_complete(w: Walk, s: Sequence_) -> None:
    """SemanticKITTI: an image for every frame poses.txt lists (an interrupted copy leaves fewer),
    and a pose for every image the temporal frames reach."""
    if not (s.info_ok and w.tree.calib_path(s.seq)):
        return
    img_dir = w.tree.image_dir(s.seq)
    missing = [i for i in range(len(s.poses)) if i not in s.frame_ids and i not in s.reported_missing]
    if missing:
        s.add(w, ERROR, f"incomplete sequence: no image for {len(missing)} of the {len(s.poses)} frames poses.txt "
              f"lists ({_frame_ranges(missing)}); an interrupted copy or write?", img_dir / f"{missing[0]:06d}.png",
              fix="copy or download the sequence again (a synthetic one: the same `sgn make-synthetic` command "
                  "writes what is missing, --force rewrites it)", key="incomplete")
    elif len(s.poses) < s.n_images:
        sev = ERROR if w.temporal and s.keyframes and len(s.poses) <= int(max(s.keyframes)) else WARNING
        s.add(w, sev, f"poses.txt has {len(s.poses)} lines for {s.n_images} images"
              + (" (the temporal frames need a pose for every keyframe)" if sev == ERROR else ""),
              w.tree.poses_path(s.seq), fix="restore poses.txt from the dataset's download")


def _frame_ranges(frames: Sequence[int], limit: int = 3) -> str:
    """``000018.png-000059.png, 000061.png`` for sorted frame numbers (the first ``limit`` runs)."""
    runs: list[list[int]] = []
    for f in frames:
        if runs and f == runs[-1][1] + 1:
            runs[-1][1] = f
        else:
            runs.append([f, f])
    text = [f"{a:06d}.png" if a == b else f"{a:06d}.png-{b:06d}.png" for a, b in runs[:limit]]
    return ", ".join(text) + (", ..." if len(runs) > limit else "")


# ------------------------------------------------------------------------- command line

def add_arguments(parser: argparse.ArgumentParser) -> None:
    from sgn.options import add_data_root, add_json, add_no_progress

    parser.add_argument("--config", default=None, help="config whose data: section to check (a path or a packaged name)")
    add_data_root(parser)
    parser.add_argument("--dataset", default=None, choices=["semantickitti", "kitti360", "nyuv2"],
                        help="layout when no --config is given (default semantickitti)")
    parser.add_argument("--splits", nargs="+", default=None,
                        help="splits to check (default: train val test; nyuv2: train test)")
    parser.add_argument("--set", dest="overrides", nargs="+", default=[], metavar="KEY=VALUE",
                        help="override config values (e.g. data.frames=[0])")
    add_json(parser, "the table and the problems")
    add_no_progress(parser)


def run(args: argparse.Namespace) -> int:
    from sgn.data.classes import canonical_dataset
    from sgn.data.layout import LAYOUTS
    from sgn.errors import SGNUserError

    if args.json:
        from sgn.data.io import check_output_path

        check_output_path(args.json)
    if args.config:
        from sgn.configs import load_config

        data = dict(load_config(args.config, args.overrides).get("data") or {})
        if args.dataset:
            data["dataset"] = args.dataset
    else:
        if args.data_root is None:
            raise SGNUserError("give --config C, or --data-root R (with --dataset)")
        data = {"dataset": args.dataset or "semantickitti"}
        if args.overrides:
            from sgn.configs import parse_override, set_key

            cfg = {"data": data}
            for item in args.overrides:
                set_key(cfg, *parse_override(item))
    if args.data_root is not None:
        data["root"] = args.data_root
    if "root" not in data:
        raise SGNUserError("the config names no data.root; pass --data-root")
    name = str(data.get("dataset", "semantickitti")).lower()
    dataset = canonical_dataset(name)
    if dataset not in LAYOUTS:
        raise SGNUserError(f"data.dataset = {name!r}; expected semantickitti, synthetic, kitti360 or nyuv2")
    official = LAYOUTS[dataset].splits
    wanted = args.splits or (["train", "test"] if dataset == "nyuv2" else ["train", "val", "test"])  # NYU: val = test
    custom = data.get("splits") or {}
    splits = {}
    for s in wanted:
        if s in custom:
            splits[s] = list(custom[s])
        elif s in official:
            splits[s] = list(official[s])
        else:
            raise SGNUserError(f"unknown split {s!r}; expected one of {', '.join(sorted(set(official) | set(custom)))}")
    if args.splits is None and custom:  # a config's own splits: check those it names
        splits = {s: v for s, v in splits.items() if s in custom}
    rep = verify(dataset, data["root"], data, splits, progress=not args.no_progress)
    print(format_report(rep))
    if args.json:
        import json

        from sgn.data.io import write_text_atomic

        write_text_atomic(args.json, json.dumps(report_json(rep), indent=2) + "\n")
    return 1 if rep.errors else 0
