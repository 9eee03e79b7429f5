"""Pictures of voxel volumes in the benchmark colours: bird's-eye view + 3D view.

``sgn render A.label [B.npy ...] --out scene.png`` draws one row per volume: on the
left a bird's-eye view (the top-most labelled voxel of every column, darker when
lower; forward is up, the car sits at the bottom centre), on the right an
orthographic 3D view from behind and above the car. The 3D view comes from a small
numpy rasterizer: every visible voxel is splatted as the pre-rasterized sprite of a
shaded unit cube and a z-buffer keeps the nearest surface, so a full
256×256×32 scene renders in about a second without any GPU or 3D library.
Empty (0) and ignored (255) voxels are not drawn.

``--html`` writes the interactive viewer of :mod:`sgn.engine.viewer`, ``--ply`` the voxel
surface as a coloured binary PLY mesh, ``--video`` a sequence of volumes as a video.
"""

from __future__ import annotations

import argparse
import logging
import math
from pathlib import Path
from typing import Sequence

import numpy as np

log = logging.getLogger(__name__)

IGNORE_INDEX = 255
BACKGROUND = np.array([255, 255, 255], dtype=np.uint8)
# Shading of the three visible cube faces: top, front (-x side), right (-y side).
FACE_SHADE = np.array([1.0, 0.78, 0.62], dtype=np.float32)


def _valid_mask(labels: np.ndarray, num_classes: int) -> np.ndarray:
    return (labels > 0) & (labels < num_classes)


def render_bev(labels: np.ndarray, colors: np.ndarray, scale: int = 2) -> np.ndarray:
    """Bird's-eye view ``[X·s, Y·s, 3]`` uint8 of training-id labels ``[X, Y, Z]``.

    Row 0 is the far end (x = X−1); column 0 is the left (y = Y−1), as seen from above
    with the car looking up the image.
    """
    labels = np.asarray(labels)
    X, Y, Z = labels.shape
    K = len(colors)
    occ = _valid_mask(labels, K)
    any_occ = occ.any(axis=2)
    # Index of the top-most labelled voxel per column (argmax of the reversed z axis).
    top = Z - 1 - np.argmax(occ[:, :, ::-1], axis=2)
    cls = np.take_along_axis(labels, top[:, :, None], axis=2)[:, :, 0]
    # Brighter when higher, relative to the occupied height range of this scene.
    if any_occ.any():
        z_lo, z_hi = int(top[any_occ].min()), int(top[any_occ].max())
    else:
        z_lo, z_hi = 0, 1
    shade = 0.6 + 0.4 * (top.astype(np.float32) - z_lo) / max(1, z_hi - z_lo)
    img = np.empty((X, Y, 3), dtype=np.uint8)
    img[:] = BACKGROUND
    rgb = colors[np.where(any_occ, cls, 0).astype(np.int64)].astype(np.float32) * shade[:, :, None]
    img[any_occ] = np.clip(rgb[any_occ], 0, 255).astype(np.uint8)
    img = img[::-1, ::-1]  # x up (forward), y left
    if scale > 1:
        img = np.repeat(np.repeat(img, scale, axis=0), scale, axis=1)
    return np.ascontiguousarray(img)


def _camera(azimuth_deg: float, elevation_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Orthographic camera behind-right-above the car: (right, up, view direction)."""
    a, e = math.radians(azimuth_deg), math.radians(elevation_deg)
    d = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), -math.sin(e)])
    right = np.cross(d, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, d)
    return right, up, d


def _cube_sprite(right: np.ndarray, up: np.ndarray, d: np.ndarray, scale: float):
    """Rasterize one unit cube: pixel offsets, depth offsets and face ids of its footprint.

    Offsets are relative to the rounded screen position of the cube's (0,0,0) corner.
    The cube is grown by about half a pixel so neighbours meet without gaps (overlap
    is resolved by the z-buffer).
    """
    grow = 0.6 / scale
    lo, hi = -grow, 1.0 + grow
    corners = np.array([[x, y, z] for x in (lo, hi) for y in (lo, hi) for z in (lo, hi)])
    cu, cv = corners @ right, corners @ up
    cols = np.arange(math.floor(cu.min() * scale) - 1, math.ceil(cu.max() * scale) + 2)
    rows = np.arange(math.floor(-cv.max() * scale) - 1, math.ceil(-cv.min() * scale) + 2)
    rr, cc = np.meshgrid(rows, cols, indexing="ij")
    u = cc.reshape(-1).astype(np.float64) / scale
    v = -rr.reshape(-1).astype(np.float64) / scale
    origin = u[:, None] * right[None] + v[:, None] * up[None]  # points on the t = 0 plane
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (lo - origin) / d[None]
        t1 = (hi - origin) / d[None]
    tmin = np.minimum(t0, t1)
    tmax = np.maximum(t0, t1)
    t_near = tmin.max(axis=1)
    t_far = tmax.min(axis=1)
    hit = t_near <= t_far
    axis = tmin.argmax(axis=1)  # entry face: 0 = x, 1 = y, 2 = z
    face = np.select([axis == 2, axis == 0], [0, 1], 2)
    return (rr.reshape(-1)[hit].astype(np.int64), cc.reshape(-1)[hit].astype(np.int64),
            t_near[hit], face[hit])


def render_3d(labels: np.ndarray, colors: np.ndarray, scale: float = 2.0,
              azimuth: float = 35.0, elevation: float = 40.0) -> np.ndarray:
    """Orthographic 3D view ``[H, W, 3]`` uint8 of training-id labels ``[X, Y, Z]``."""
    labels = np.asarray(labels)
    K = len(colors)
    occ = _valid_mask(labels, K)
    right, up, d = _camera(azimuth, elevation)
    # Voxels whose three camera-facing neighbours are all filled cannot be seen.
    pad = np.pad(occ, 1)
    hidden = (pad[:-2, 1:-1, 1:-1] if d[0] > 0 else pad[2:, 1:-1, 1:-1])
    hidden = hidden & (pad[1:-1, :-2, 1:-1] if d[1] > 0 else pad[1:-1, 2:, 1:-1])
    hidden = hidden & pad[1:-1, 1:-1, 2:]
    vis = occ & ~hidden
    ijk = np.argwhere(vis).astype(np.float64)
    X, Y, Z = labels.shape
    corners = np.array([[x, y, z] for x in (0, X) for y in (0, Y) for z in (0, Z)], dtype=np.float64)
    u_all, v_all = corners @ right * scale, corners @ up * scale
    u0, v1 = math.floor(u_all.min()) - 2, math.ceil(v_all.max()) + 2
    W = int(math.ceil(u_all.max()) + 2 - u0) + 1
    H = int(v1 - math.floor(v_all.min()) + 2) + 1
    img = np.empty((H, W, 3), dtype=np.uint8)
    img[:] = BACKGROUND
    if len(ijk) == 0:
        return img
    base_c = np.rint(ijk @ right * scale - u0).astype(np.int64)
    base_r = np.rint(v1 - ijk @ up * scale).astype(np.int64)
    base_depth = ijk @ d
    s_r, s_c, s_depth, s_face = _cube_sprite(right, up, d, scale)
    r = (base_r[:, None] + s_r[None]).reshape(-1)
    c = (base_c[:, None] + s_c[None]).reshape(-1)
    depth = (base_depth[:, None] + s_depth[None]).reshape(-1)
    vox = np.repeat(np.arange(len(ijk)), len(s_r))
    face = np.tile(s_face, len(ijk))
    inside = (r >= 0) & (r < H) & (c >= 0) & (c < W)
    pix = r[inside] * W + c[inside]
    depth, vox, face = depth[inside], vox[inside], face[inside]
    order = np.lexsort((depth, pix))
    pix_sorted = pix[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = pix_sorted[1:] != pix_sorted[:-1]
    win = order[first]
    cls = labels[tuple(ijk[vox[win]].astype(np.int64).T)].astype(np.int64)
    rgb = colors[cls].astype(np.float32) * FACE_SHADE[face[win]][:, None]
    flat = img.reshape(-1, 3)
    flat[pix[win]] = np.clip(rgb, 0, 255).astype(np.uint8)
    return img


def render_volumes(volumes: Sequence[tuple[str, np.ndarray]], colors: np.ndarray,
                   class_names: Sequence[str], out: str | Path, dpi: int = 100) -> Path:
    """One row per (title, labels [X, Y, Z]) volume: BEV | 3D view; legend of drawn classes."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    if not volumes:
        raise ValueError("nothing to render")
    K = len(colors)
    # About 512 pixels across whatever the grid (2 px per voxel on the 256-voxel benchmark grid).
    scale = max(1, 512 // max(np.asarray(volumes[0][1]).shape[:2]))
    views = [(title, render_bev(lab, colors, scale=scale), render_3d(lab, colors, scale=float(scale)))
             for title, lab in volumes]
    present = sorted(set().union(*[set(np.unique(lab).tolist()) for _, lab in volumes]) - {0, IGNORE_INDEX})
    present = [c for c in present if 0 < c < K]
    h_bev, w_bev = views[0][1].shape[:2]
    h3, w3 = views[0][2].shape[:2]
    row_h = max(h_bev, h3)
    fig_w = (w_bev + w3) / dpi + 0.6
    per_row = max(1, int(((w_bev + w3) / dpi + 0.6) * dpi // 115))
    legend_rows = -(-len(present) // per_row) if present else 0
    fig_h = len(views) * (row_h / dpi + 0.45) + 0.3 + 0.2 * legend_rows
    fig = Figure(figsize=(fig_w, fig_h), dpi=dpi)
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(len(views), 2, width_ratios=[w_bev, w3], left=0.02, right=0.98,
                            top=1 - 0.35 / fig_h, bottom=(0.15 + 0.2 * legend_rows) / fig_h, wspace=0.04, hspace=0.25)
    for i, (title, bev, view) in enumerate(views):
        for j, (im, sub) in enumerate(((bev, "bird's-eye view"), (view, "3D view"))):
            ax = fig.add_subplot(grid[i, j])
            ax.imshow(im, interpolation="nearest")
            ax.set_axis_off()
            ax.set_title(f"{title}: {sub}" if title else sub, fontsize=9)
    if present:
        handles = [Patch(color=np.asarray(colors[c]) / 255.0, label=class_names[c]) for c in present]
        per_row = max(1, int(fig_w * dpi // 115))  # ~115 px per legend entry at fontsize 8
        fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), per_row), fontsize=8,
                   frameon=False)
    from sgn.data.io import atomic_path

    out = png_path(out)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=dpi, format=out.suffix[1:])
    return out


def png_path(out: str | Path) -> Path:
    """``out``, with ``.png`` appended when it has no suffix (what matplotlib would write)."""
    out = Path(out)
    return out if out.suffix else out.with_name(out.name + ".png")


# ------------------------------------------------------------------------- PLY mesh

# the six face directions: (axis, sign); a face is written where a voxel's neighbour that way is empty
_FACES = [(0, 1), (0, -1), (1, 1), (1, -1), (2, 1), (2, -1)]


def voxel_mesh(labels: np.ndarray, colors: np.ndarray, voxel_size: float = 1.0,
               origin: Sequence[float] = (0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The surface of the labelled voxels: ``(vertices [4F, 3] float32 metres, colours [4F, 3] uint8,
    triangles [2F, 3] int32)``, one quad (two triangles, outward normals) per voxel face whose
    neighbour is empty, ignored or outside the grid; faces between two labelled voxels are inside."""
    labels = np.asarray(labels)
    K = len(colors)
    occ = _valid_mask(labels, K)
    pad = np.pad(occ, 1)
    X, Y, Z = occ.shape
    verts, cols, tris = [], [], []
    n = 0
    for axis, sign in _FACES:
        sl = [slice(1, 1 + X), slice(1, 1 + Y), slice(1, 1 + Z)]
        sl[axis] = slice(1 + sign, 1 + sign + occ.shape[axis])
        ijk = np.argwhere(occ & ~pad[tuple(sl)])
        if not len(ijk):
            continue
        u, v = (axis + 1) % 3, (axis + 2) % 3
        quad = np.zeros((4, 3))
        quad[:, axis] = 1.0 if sign > 0 else 0.0
        order = [(0, 0), (1, 0), (1, 1), (0, 1)] if sign > 0 else [(0, 0), (0, 1), (1, 1), (1, 0)]
        for k, (a, b) in enumerate(order):
            quad[k, u], quad[k, v] = a, b
        corners = (ijk[:, None, :] + quad[None]).reshape(-1, 3)
        verts.append(np.asarray(origin, dtype=np.float64) + corners * float(voxel_size))
        cols.append(np.repeat(np.asarray(colors, dtype=np.uint8)[labels[tuple(ijk.T)].astype(np.int64)], 4, axis=0))
        base = n + 4 * np.arange(len(ijk))[:, None]
        tris.append(np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], axis=1).reshape(-1, 3))
        n += 4 * len(ijk)
    if not verts:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8), np.zeros((0, 3), np.int32)
    return (np.concatenate(verts).astype(np.float32), np.concatenate(cols),
            np.concatenate(tris).astype(np.int32))


def write_ply(out: str | Path, labels: np.ndarray, colors: np.ndarray, voxel_size: float = 1.0,
              origin: Sequence[float] = (0.0, 0.0, 0.0)) -> tuple[Path, int]:
    """Binary little-endian PLY of :func:`voxel_mesh` (vertex x, y, z float + red, green, blue
    uchar; triangles as ``list uchar int``), for MeshLab / Open3D / Blender. Returns the path
    and the number of voxel faces."""
    from sgn.data.io import write_bytes_atomic

    v, c, t = voxel_mesh(labels, colors, voxel_size, origin)
    vert = np.empty(len(v), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")])
    vert["x"], vert["y"], vert["z"] = v[:, 0], v[:, 1], v[:, 2]
    vert["r"], vert["g"], vert["b"] = c[:, 0], c[:, 1], c[:, 2]
    face = np.empty(len(t), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"] = 3
    face["i"] = t
    header = ("ply\nformat binary_little_endian 1.0\ncomment sgn voxel mesh: one quad per visible voxel face\n"
              f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\n"
              f"element face {len(t)}\nproperty list uchar int vertex_indices\nend_header\n")
    out = Path(out)
    write_bytes_atomic(out, header.encode("ascii") + vert.tobytes() + face.tobytes())
    return out, len(t) // 2


# ------------------------------------------------------------------------- video

def video_frame(labels: np.ndarray, colors: np.ndarray, caption: str = "") -> np.ndarray:
    """One video frame ``[H, W, 3]`` uint8 RGB: bird's-eye view | 3D view, caption on top."""
    import cv2

    scale = max(1, 512 // max(np.asarray(labels).shape[:2]))
    bev = render_bev(labels, colors, scale=scale)
    view = render_3d(labels, colors, scale=float(scale))
    H = max(bev.shape[0], view.shape[0]) + 28
    frame = np.full((H + H % 2, bev.shape[1] + view.shape[1] + 8 + (bev.shape[1] + view.shape[1]) % 2, 3), 255,
                    dtype=np.uint8)
    frame[28:28 + bev.shape[0], :bev.shape[1]] = bev
    frame[28:28 + view.shape[0], bev.shape[1] + 8:bev.shape[1] + 8 + view.shape[1]] = view
    if caption:
        cv2.putText(frame, caption, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (30, 30, 30), 1, cv2.LINE_AA)
    return frame


def volume_files(inputs: Sequence[str | Path]) -> list[Path]:
    """The ``.label`` / ``.npy`` files of ``inputs`` (files as given; folders: their files, sorted)."""
    files: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.suffix in (".label", ".npy") and q.is_file())
            if not found:
                raise FileNotFoundError(f"{p}: no .label or .npy volumes in this folder")
            files.extend(found)
        else:
            files.append(p)
    return files


def write_video(out: str | Path, files: Sequence[Path], table, grid_size: Sequence[int] | None = None,
                fps: float = 10.0, progress: bool = True) -> tuple[Path, int]:
    """A video of a sequence of volumes (one frame each, bird's-eye | 3D view), with OpenCV's
    writer (``.mp4``: mp4v, ``.avi``: MJPG). Returns the path and the frame count."""
    import cv2

    from sgn.data.io import atomic_path
    from sgn.engine.common import read_volume

    out = Path(out)
    if out.suffix.lower() not in (".mp4", ".avi"):
        raise ValueError(f"{out}: the video must be .mp4 or .avi")
    if not files:
        raise ValueError("no volumes for the video")
    it = files
    if progress:
        from tqdm import tqdm
        it = tqdm(files, desc="video", unit="frame", dynamic_ncols=True)
    writer = None
    size = None
    with atomic_path(out) as tmp:
        tmp_video = tmp.with_suffix(out.suffix)  # OpenCV picks the container from the suffix
        try:
            for path in it:
                frame = video_frame(read_volume(path, table, grid_size), table.colors, caption=Path(path).stem)
                if writer is None:
                    size = (frame.shape[1], frame.shape[0])
                    fourcc = cv2.VideoWriter_fourcc(*("mp4v" if out.suffix.lower() == ".mp4" else "MJPG"))
                    writer = cv2.VideoWriter(str(tmp_video), fourcc, float(fps), size)
                    if not writer.isOpened():
                        raise OSError(f"{out}: OpenCV cannot write this video format")
                elif (frame.shape[1], frame.shape[0]) != size:
                    raise ValueError(f"{path}: another grid than the first volume of the video")
                writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
        except BaseException:
            if writer is not None:
                writer.release()
            tmp_video.unlink(missing_ok=True)
            raise
        writer.release()
        import os

        os.replace(tmp_video, tmp)
    return out, len(files)


# ------------------------------------------------------------------------- command line

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("inputs", nargs="+", metavar="LABEL_OR_NPY",
                        help="voxel volumes: .label (raw benchmark ids, uint16) or .npy (training ids, "
                             "e.g. *_1_1.npy); several give one row each (PNG) or one layer each (HTML, "
                             "e.g. prediction then ground truth); --video: files or folders of them, in order")
    parser.add_argument("--out", default=None, help="PNG to write (bird's-eye and 3D view)")
    parser.add_argument("--html", default=None, metavar="OUT.html",
                        help="interactive 3D viewer, one self-contained HTML file")
    parser.add_argument("--ply", default=None, metavar="OUT.ply", help="the occupied voxels as a coloured mesh "
                        "(binary PLY, one input)")
    parser.add_argument("--video", default=None, metavar="OUT.mp4", help="a video of the inputs in order "
                        "(a sequence's predictions), one frame each")
    parser.add_argument("--fps", type=float, default=10.0, help="video frame rate (default 10)")
    parser.add_argument("--dataset", default="semantickitti", choices=["semantickitti", "kitti360", "nyuv2"],
                        help="class table for colours and the raw-id map (default: semantickitti)")
    parser.add_argument("--grid-size", nargs=3, type=int, default=None, metavar=("X", "Y", "Z"),
                        help="grid of .label files (default 256 256 32)")
    parser.add_argument("--voxel-size", type=float, default=None,
                        help="metres per voxel for --html / --ply (default: 51.2 m / the grid's X)")
    parser.add_argument("--origin", nargs=3, type=float, default=[0.0, -25.6, -2.0], metavar=("X", "Y", "Z"),
                        help="lower corner of the volume for --html / --ply (default 0 -25.6 -2)")
    parser.add_argument("--calib", default=None, help="--html: the camera (a KITTI calib.txt or 3x3 / 3x4 matrix) "
                        "whose frustum is drawn (default: SemanticKITTI's)")
    parser.add_argument("--image-size", nargs=2, type=int, default=[370, 1220], metavar=("H", "W"),
                        help="--html: image size of that camera (default 370 1220)")
    parser.add_argument("--titles", nargs="+", default=None, help="one title per input (default: file names)")


def viewer_frustum(calib: str | None, image_hw: Sequence[int], voxel_size: float, grid_x: int) -> np.ndarray:
    """The camera frustum drawn in the viewer: ``calib``'s camera (default: SemanticKITTI's mounting)."""
    from sgn.data.camera import KITTI_P2, frustum_corners, mounting, read_intrinsics

    P, Tr = KITTI_P2, None
    if calib:
        P, Tr, _ = read_intrinsics(calib)
    return frustum_corners(P, mounting() if Tr is None else Tr, image_hw, depth=0.4 * voxel_size * grid_x)


def run(args: argparse.Namespace) -> int:
    from sgn.engine.common import class_table, read_volume

    from sgn.data.io import check_output_path

    table = class_table(args.dataset)
    grid = tuple(args.grid_size) if args.grid_size else None
    if grid is not None and any(g < 1 for g in grid):
        raise ValueError(f"--grid-size must be positive, got {' '.join(map(str, grid))}")
    if not (args.out or args.html or args.ply or args.video):
        raise ValueError("nothing to write: give --out PNG, --html OUT.html, --ply OUT.ply and/or --video OUT.mp4")
    if args.voxel_size is not None and not args.voxel_size > 0:
        raise ValueError(f"--voxel-size must be positive, got {args.voxel_size}")
    for path in (png_path(args.out) if args.out else None, args.html, args.ply, args.video):
        if path:
            check_output_path(path)
    if args.video:
        out, n = write_video(args.video, volume_files(args.inputs), table, grid, fps=args.fps)
        print(f"wrote {out} ({n} frames)")
        if not (args.out or args.html or args.ply):
            return 0
    titles = args.titles or [Path(p).name for p in args.inputs]
    if len(titles) != len(args.inputs):
        raise ValueError(f"{len(titles)} titles for {len(args.inputs)} inputs")
    volumes = [(t, read_volume(p, table, grid)) for t, p in zip(titles, args.inputs)]
    shape = volumes[0][1].shape
    voxel = args.voxel_size or 51.2 / shape[0]
    if args.out:
        out = render_volumes(volumes, table.colors, table.names, args.out)
        print(f"wrote {out}")
    if args.ply:
        if len(volumes) != 1:
            raise ValueError(f"--ply writes one volume, got {len(volumes)} inputs")
        out, faces = write_ply(args.ply, volumes[0][1], table.colors, voxel, args.origin)
        print(f"wrote {out} ({faces} voxel faces)")
    if args.html:
        from sgn.engine.viewer import write_viewer

        frustum = viewer_frustum(args.calib, args.image_size, voxel, shape[0])
        out = write_viewer(args.html, volumes, table.names, table.colors, voxel, args.origin, frustum)
        print(f"wrote {out}")
    return 0
