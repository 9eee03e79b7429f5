"""Procedural driving scenes written in exactly the SemanticKITTI layout.

A scene is a set of world-axis-aligned labelled boxes (road, sidewalks, terrain,
parking, buildings, fences, vegetation, trunks, poles, signs, parked / moving cars,
trucks, people, bicycles, and a few ignore-class objects). The ego car drives along
the road with a gently varying heading; for every frame the left / right colour
images are ray-cast from the boxes with a pinhole camera (per-class colours, Lambert
shading, texture noise fixed to world position), the left depth map is the rendered
depth with noise, and the pseudo-lidar is its back-projection (SPEC §6.1). For every
keyframe the boxes are voxelised in that frame's lidar grid (raw SemanticKITTI ids,
``voxels/*.label``), a simulated lidar sweeps the grid from a few poses along the
trajectory (the ``.invalid`` mask is what none of them saw, ``.occluded`` what the
current one did not see, ``.bin`` what it hit), and the preprocessed labels follow.

World frame = the street's frame (x along the road, y left, z up), with the lidar of
frame 0 at its origin; the heading oscillates around the road direction, and
``poses.txt`` holds the poses relative to frame 0 as in KITTI. The ground is at
``z = -1.7``.
"""

from __future__ import annotations

import functools
import logging
import os
import re
import shutil
import time
import zlib
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from sgn.configs.schema import KITTI_ORIGIN
from sgn.data import io
from sgn.data.classes import SEMANTIC_KITTI
from sgn.data.depth import depth_to_points
from sgn.data.labels import downsample_labels, remap_labels
from sgn.data.projection import affine, camera_poses_from_lidar, voxel_centroids
from sgn.errors import InputError

log = logging.getLogger(__name__)

GROUND_Z = -1.7  # inside a voxel layer for 0.2 / 0.4 / 0.8 m voxels, not on a boundary
SKY_DEPTH = 500.0

# raw SemanticKITTI ids used by the generator
RAW = {
    "car": 10, "bicycle": 11, "truck": 18, "other-vehicle": 20, "person": 30, "road": 40,
    "parking": 44, "sidewalk": 48, "other-ground": 49, "building": 50, "fence": 51,
    "other-structure": 52, "vegetation": 70, "trunk": 71, "terrain": 72, "pole": 80,
    "traffic-sign": 81, "other-object": 99, "moving-car": 252,
}

# scene colours (RGB) per raw id: distinct per class so that classes are visually learnable
SCENE_COLORS = {
    10: (40, 70, 160), 252: (40, 70, 160), 11: (20, 160, 170), 18: (120, 40, 140),
    20: (90, 60, 200), 30: (200, 40, 40), 40: (85, 85, 90), 44: (150, 110, 140),
    48: (175, 170, 160), 49: (140, 100, 70), 50: (200, 160, 110), 51: (150, 150, 100),
    52: (230, 130, 20), 70: (45, 125, 40), 71: (95, 60, 30), 72: (125, 150, 70),
    80: (220, 220, 235), 81: (235, 200, 20), 99: (30, 210, 210),
}
# texture frequency (cells per metre) per raw id
TEXTURE_FREQ = {40: 8.0, 44: 8.0, 48: 4.0, 72: 6.0, 49: 6.0, 70: 5.0, 50: 2.0, 51: 5.0, 71: 8.0}


@dataclass(frozen=True)
class SyntheticConfig:
    """Geometry (and classes) of a synthetic dataset; the presets are :data:`PRESETS`."""

    grid_size: tuple[int, int, int] = (128, 128, 16)
    voxel_size: float = 0.4
    origin: tuple[float, float, float] = tuple(KITTI_ORIGIN)  # the SemanticKITTI volume's (its layout)
    image_hw: tuple[int, int] = (96, 320)  # size of the written images
    crop_hw: tuple[int, int] = (96, 320)  # data.image_size of the matching config
    focal: float = 185.4
    principal: tuple[float, float] | None = None  # (cx, cy); default 0.489·W, 0.4925·H
    speed: float = 1.0  # metres per frame
    keyframe_every: int = 5
    depth_noise: float = 0.01  # relative std of the depth noise
    lidar_beams: int = 32
    lidar_azimuths: int = 720
    lidar_offsets: tuple[int, ...] = (0, 6, 12, 20, -6)  # frames the simulated lidar sweeps from
    # the raw classes (RAW's names) the scenes hold; () = all of them. Boxes of the others are
    # left out (a tree without "trunk" is its crown alone), so the scenes hold those classes only.
    classes: tuple[str, ...] = ()


PRESETS: dict[str, SyntheticConfig] = {
    "small": SyntheticConfig(),
    "tiny": SyntheticConfig(grid_size=(64, 64, 8), voxel_size=0.8, image_hw=(64, 192), crop_hw=(64, 192),
                            focal=111.2, lidar_beams=24, lidar_azimuths=360),
    "full": SyntheticConfig(grid_size=(256, 256, 32), voxel_size=0.2, image_hw=(376, 1241), crop_hw=(370, 1220),
                            focal=718.856, principal=(607.1928, 185.2157), lidar_beams=64, lidar_azimuths=1440),
    # `sgn demo`'s: the tiny grid (0.8 m voxels, a fast model) seen in larger images (the 8x26
    # feature map of the encoder's stride 16 tells the classes apart where 4x12 could not), and
    # the classes of the street that a 0.8 m grid resolves: no poles, signs, fences, people or
    # bicycles (thinner than a voxel), no trucks, other vehicles or other-ground patches (a few
    # per street: too rare to learn in minutes), no ignore-class objects.
    "demo": SyntheticConfig(grid_size=(64, 64, 8), voxel_size=0.8, image_hw=(128, 416), crop_hw=(128, 416),
                            focal=241.02, lidar_beams=24, lidar_azimuths=360,
                            classes=("road", "parking", "sidewalk", "terrain", "building", "vegetation", "trunk",
                                     "car")),
}


# --------------------------------------------------------------------------- calibration
def _rot(axis: str, deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def make_calib(cfg: SyntheticConfig) -> dict[str, np.ndarray]:
    """KITTI-like rectified stereo rig: cam2 6 cm left of cam0, cam3 48 cm right; Tr velodyne -> cam0."""
    H, W = cfg.image_hw
    cx, cy = cfg.principal if cfg.principal is not None else (0.489 * W, 0.4925 * H)
    K = np.array([[cfg.focal, 0, cx], [0, cfg.focal, cy], [0, 0, 1.0]])

    def P(tx: float) -> np.ndarray:
        out = np.zeros((3, 4))
        out[:, :3] = K
        out[0, 3] = cfg.focal * tx
        return out

    axes = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]], dtype=np.float64)  # velodyne -> camera axes
    Tr = np.eye(4)
    Tr[:3, :3] = _rot("x", 0.4) @ _rot("y", -0.3) @ axes  # slightly imperfect mounting
    Tr[:3, 3] = [0.004, -0.08, -0.27]
    return {"P0": P(0.0), "P1": P(-0.54), "P2": P(0.06), "P3": P(-0.48), "Tr": Tr}


# --------------------------------------------------------------------------- trajectory
def make_trajectory(num_frames: int, speed: float, rng: np.random.Generator, pad: int = 40) -> dict[int, np.ndarray]:
    """Lidar poses (lidar f -> world) for frames ``-pad .. num_frames + pad``.

    Frame 0 is at the origin; the heading oscillates around the road direction (x) by
    at most 2 degrees, so the car stays in its lane (lateral drift below 0.8 m).
    """
    amp = np.deg2rad(rng.uniform(0.7, 2.0))
    period = rng.uniform(60, 140)
    phase = rng.uniform(0, 2 * np.pi)
    frames = np.arange(-pad, num_frames + pad + 1)
    yaw = amp * np.sin(2 * np.pi * frames / period + phase)
    step = np.stack([np.cos(yaw), np.sin(yaw)], 1) * speed
    pos = np.cumsum(step, 0)
    pos -= pos[pad]  # frame 0 at the origin
    poses = {}
    for i, f in enumerate(frames):
        T = np.eye(4)
        T[:3, :3] = _rot("z", np.rad2deg(yaw[i]))
        T[:2, 3] = pos[i]
        poses[int(f)] = T
    return poses


# --------------------------------------------------------------------------- scene
@dataclass
class Scene:
    lo: np.ndarray  # [M, 3] world box lower corners at frame 0
    hi: np.ndarray  # [M, 3]
    raw: np.ndarray  # [M] raw SemanticKITTI ids
    color: np.ndarray  # [M, 3] float RGB
    freq: np.ndarray  # [M] texture frequency
    vel: np.ndarray  # [M, 3] metres per frame

    def at(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        off = self.vel * float(frame)
        return self.lo + off, self.hi + off


class _Builder:
    def __init__(self, rng: np.random.Generator, keep: frozenset[int] | None = None) -> None:
        self.rng = rng
        self.keep = keep  # raw ids whose boxes are kept (None: all)
        self.boxes: list[tuple] = []

    def add(self, lo, hi, raw: int, vel=(0.0, 0.0, 0.0), jitter: float = 0.08) -> None:
        base = np.asarray(SCENE_COLORS[raw], dtype=np.float64)
        # drawn for a box left out too, so that the boxes kept are those of the scene of every class
        col = np.clip(base * (1 + self.rng.uniform(-jitter, jitter, 3)), 0, 255)
        if self.keep is not None and raw not in self.keep:
            return
        self.boxes.append((np.asarray(lo, float), np.asarray(hi, float), raw, col, TEXTURE_FREQ.get(raw, 4.0), np.asarray(vel, float)))

    def scene(self) -> Scene:
        lo, hi, raw, col, freq, vel = zip(*self.boxes)
        return Scene(np.stack(lo), np.stack(hi), np.array(raw, np.int64), np.stack(col), np.array(freq), np.stack(vel))


def scene_raw_ids(classes: Sequence[str] = ()) -> frozenset[int] | None:
    """The raw ids of ``classes`` (RAW's names; "car" includes the moving cars); None for ``()`` (all)."""
    if not classes:
        return None
    unknown = sorted(set(classes) - set(RAW))
    if unknown:
        raise InputError(f"unknown synthetic scene classes {unknown}: choose from {', '.join(RAW)}")
    ids = {RAW[c] for c in classes}
    if RAW["car"] in ids:
        ids.add(RAW["moving-car"])
    return frozenset(ids)


def scene_classes(preset: str | SyntheticConfig) -> list[str]:
    """The training classes (SemanticKITTI names, in class order) the scenes of ``preset`` hold:
    those of its raw classes that the learning map does not send to empty or ignore."""
    cfg = PRESETS[preset] if isinstance(preset, str) else preset
    lut = SEMANTIC_KITTI.learning_lut()
    ids = {int(lut[r]) for r in (scene_raw_ids(cfg.classes) or RAW.values())} - {0, 255}
    return [SEMANTIC_KITTI.names[i] for i in sorted(ids)]


def make_scene(x_min: float, x_max: float, rng: np.random.Generator, speed: float = 1.0,
               classes: Sequence[str] = ()) -> Scene:
    """A straight street along world x between ``x_min`` and ``x_max``; ``classes``: the raw
    classes it holds (``()``: all; the layout is the same, the other boxes are left out)."""
    b = _Builder(rng, scene_raw_ids(classes))
    g = GROUND_Z
    bottom = g - 1.0
    road_r = -rng.uniform(1.9, 2.6)
    lanes = int(rng.integers(2, 4))
    road_l = road_r + 3.5 * lanes
    side_w = rng.uniform(1.8, 3.2)
    side_h = 0.15
    far = 60.0
    # ground: road, sidewalks, terrain; parking strips cut into the right sidewalk side
    b.add((x_min, road_r, bottom), (x_max, road_l, g), RAW["road"], jitter=0.02)
    b.add((x_min, road_l, bottom), (x_max, road_l + side_w, g + side_h), RAW["sidewalk"], jitter=0.02)
    b.add((x_min, road_l + side_w, bottom), (x_max, far, g), RAW["terrain"], jitter=0.02)
    b.add((x_min, -far, bottom), (x_max, road_r - side_w - 2.5, g), RAW["terrain"], jitter=0.02)
    x = x_min
    while x < x_max:  # right side: sidewalk, sometimes with a parking strip between road and sidewalk
        seg = rng.uniform(15, 40)
        park = rng.random() < 0.35
        pw = 2.5 if park else 0.0
        if park:
            b.add((x, road_r - pw, bottom), (x + seg, road_r, g), RAW["parking"], jitter=0.02)
        b.add((x, road_r - pw - side_w, bottom), (x + seg, road_r - pw, g + side_h), RAW["sidewalk"], jitter=0.02)
        b.add((x, road_r - side_w - 2.5, bottom), (x + seg, road_r - pw - side_w, g), RAW["terrain"], jitter=0.02)
        x += seg
    # occasional other-ground patches on the terrain
    for _ in range(int((x_max - x_min) / 30)):
        cx = rng.uniform(x_min, x_max)
        side = rng.choice([-1, 1])
        y0 = (road_l + side_w + rng.uniform(1, 6)) if side > 0 else (road_r - side_w - rng.uniform(4, 9))
        b.add((cx, y0, g - 0.1), (cx + rng.uniform(3, 8), y0 + rng.uniform(2, 4), g + 0.05), RAW["other-ground"])

    for side in (-1, 1):
        edge = road_l + side_w if side > 0 else road_r - side_w - 2.5  # outer edge of the sidewalk zone
        # buildings with gaps; fences and vegetation in the gaps
        x = x_min
        while x < x_max:
            w = rng.uniform(8, 22)
            setback = rng.uniform(2.0, 8.0)
            depth = rng.uniform(6, 14)
            y_near = edge + side * setback
            if rng.random() < 0.75:
                y0, y1 = sorted((y_near, y_near + side * depth))
                b.add((x, y0, bottom), (x + w, y1, g + rng.uniform(4, 12)), RAW["building"])
            else:
                y0, y1 = sorted((y_near - side * 0.3, y_near))
                if rng.random() < 0.6:
                    b.add((x, y0, g), (x + w, y1, g + rng.uniform(0.9, 1.6)), RAW["fence"])
                for _ in range(rng.integers(1, 4)):
                    bx = x + rng.uniform(0, w)
                    by = y_near + side * rng.uniform(0.5, 4)
                    s = rng.uniform(1.0, 2.6)
                    b.add((bx, min(by, by + side * s), g), (bx + s, max(by, by + side * s), g + rng.uniform(0.8, 2.2)), RAW["vegetation"])
            x += w + rng.uniform(1, 8)
        # trees on the terrain strip between sidewalk and buildings
        x = x_min + rng.uniform(0, 10)
        while x < x_max:
            ty = edge + side * rng.uniform(0.6, 1.6)
            th = rng.uniform(2.0, 3.5)
            b.add((x - 0.2, ty - 0.2, g), (x + 0.2, ty + 0.2, g + th), RAW["trunk"])
            cr = rng.uniform(1.2, 2.2)
            b.add((x - cr, ty - cr, g + th), (x + cr, ty + cr, g + th + rng.uniform(1.5, 3.0)), RAW["vegetation"])
            x += rng.uniform(7, 18)
        # poles and signs at the kerb
        kerb = (road_l + 0.4) if side > 0 else (road_r - side_w + 0.4)
        x = x_min + rng.uniform(0, 15)
        while x < x_max:
            ph = rng.uniform(3.0, 6.0)
            b.add((x - 0.15, kerb - 0.15, g), (x + 0.15, kerb + 0.15, g + ph), RAW["pole"])
            if rng.random() < 0.5:
                b.add((x - 0.15, kerb - 0.45, g + ph - 1.0), (x + 0.15, kerb + 0.45, g + ph - 0.1), RAW["traffic-sign"])
            x += rng.uniform(12, 30)
        # people, bicycles and ignore-class objects on the sidewalk
        for _ in range(int((x_max - x_min) / 25)):
            px = rng.uniform(x_min, x_max)
            py = (road_l + rng.uniform(0.5, side_w - 0.5)) if side > 0 else (road_r - rng.uniform(0.5, side_w - 0.5))
            kind = rng.random()
            if kind < 0.55:
                b.add((px - 0.3, py - 0.3, g + side_h), (px + 0.3, py + 0.3, g + side_h + rng.uniform(1.5, 1.9)), RAW["person"])
            elif kind < 0.75:
                b.add((px - 0.9, py - 0.25, g + side_h), (px + 0.9, py + 0.25, g + side_h + 1.0), RAW["bicycle"])
            elif kind < 0.9:
                b.add((px - 0.4, py - 0.4, g + side_h), (px + 0.4, py + 0.4, g + side_h + 1.1), RAW["other-object"])
            else:
                b.add((px - 1.0, py - 0.5, g + side_h), (px + 1.0, py + 0.5, g + side_h + 2.5), RAW["other-structure"])

    def car(x0: float, y0: float, vel=(0.0, 0.0, 0.0), raw: int = RAW["car"]) -> None:
        length, width = rng.uniform(3.8, 4.8), rng.uniform(1.7, 1.95)
        b.add((x0, y0 - width / 2, g + 0.15), (x0 + length, y0 + width / 2, g + 1.0), raw, vel, jitter=0.35)
        b.add((x0 + 0.25 * length, y0 - width / 2 + 0.1, g + 1.0), (x0 + 0.8 * length, y0 + width / 2 - 0.1, g + 1.5), raw, vel, jitter=0.35)

    # parked cars along the right kerb and some on the left
    kerbs = [(road_r - 1.1, (6, 16))] + ([(road_l - 1.1, (12, 40))] if lanes == 3 else [])
    for yk, spacing in kerbs:
        x = x_min + rng.uniform(0, 10)
        while x < x_max:
            if rng.random() < 0.12:
                b.add((x, yk - 1.25, g + 0.2), (x + rng.uniform(6, 9), yk + 1.25, g + rng.uniform(2.8, 3.6)), RAW["truck"], jitter=0.2)
                x += 10
            elif rng.random() < 0.08:
                b.add((x, yk - 1.0, g + 0.2), (x + 5.5, yk + 1.0, g + 2.3), RAW["other-vehicle"], jitter=0.2)
                x += 7
            else:
                car(x, yk)
            x += rng.uniform(*spacing)
    # moving cars: oncoming in the left lane, and ahead in the ego lane
    lane_l = road_r + 5.25
    for _ in range(int((x_max - x_min) / 35) + 1):
        car(rng.uniform(x_min, x_max + 40), lane_l, vel=(-rng.uniform(0.6, 1.4), 0, 0), raw=RAW["moving-car"])
    # a car ahead in the ego lane at about the ego speed (it neither falls back onto the camera nor escapes)
    car(rng.uniform(15, 35), 0.0, vel=(speed * rng.uniform(0.98, 1.02), 0, 0), raw=RAW["moving-car"])
    return b.scene()


# --------------------------------------------------------------------------- rendering
def _hash_noise(cells: np.ndarray) -> np.ndarray:
    """Deterministic value noise in [0, 1) from integer cells ``[..., 3]``."""
    c = cells.astype(np.int64) & 0xFFFFF
    h = (c[..., 0] * 73856093) ^ (c[..., 1] * 19349663) ^ (c[..., 2] * 83492791)
    h = (h * 2654435761) & 0xFFFFFFFF
    h ^= h >> 13
    h = (h * 1274126177) & 0xFFFFFFFF
    return (h & 0xFFFF).astype(np.float32) / 65536.0


def render_view(
    lo: np.ndarray,
    hi: np.ndarray,
    scene: Scene,
    K: np.ndarray,
    cam_to_world: np.ndarray,
    image_hw: Sequence[int],
    max_depth: float = 150.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray-cast the boxes from a pinhole camera.

    Returns ``rgb [H, W, 3]`` uint8, ``depth [H, W]`` float32 (camera z, SKY_DEPTH where
    no box is hit) and ``box [H, W]`` int64 (-1 = sky).
    """
    H, W = (int(v) for v in image_hw)
    R, C = cam_to_world[:3, :3], cam_to_world[:3, 3]
    v, u = np.meshgrid(np.arange(H, dtype=np.float64), np.arange(W, dtype=np.float64), indexing="ij")
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    dirs = affine(d_cam, R)  # [H, W, 3], camera-z component 1 -> t is the depth
    with np.errstate(divide="ignore"):
        inv_planes = [np.ascontiguousarray(1.0 / dirs[..., a]) for a in range(3)]
    depth = np.full((H, W), np.inf)
    box = np.full((H, W), -1, dtype=np.int64)
    axis = np.zeros((H, W), dtype=np.int64)

    # cull: boxes behind the camera or too far; pixel bounding box from the projected corners
    corners = np.stack([np.stack([np.where(m & 1, hi[:, 0], lo[:, 0]), np.where(m & 2, hi[:, 1], lo[:, 1]),
                                  np.where(m & 4, hi[:, 2], lo[:, 2])], -1) for m in range(8)], 1)  # [M, 8, 3]
    cc = affine(corners - C, R.T)  # camera coordinates
    z = cc[..., 2]
    near = 0.05
    zmin, zmax = z.min(1), z.max(1)
    with np.errstate(divide="ignore", invalid="ignore"):
        pu = K[0, 0] * cc[..., 0] / z + K[0, 2]
        pv = K[1, 1] * cc[..., 1] / z + K[1, 2]
    straddle = zmin <= near  # a box crossing the image plane may cover any pixel
    bb = np.stack([np.floor(pu.min(1)), np.ceil(pu.max(1)) + 1, np.floor(pv.min(1)), np.ceil(pv.max(1)) + 1], 1)
    bb = np.where(straddle[:, None], [0, W, 0, H], np.nan_to_num(bb, nan=0.0, posinf=W, neginf=0))
    bb = np.clip(bb, 0, [W, W, H, H]).astype(np.int64)
    live = (zmax > near) & (zmin <= max_depth) & (bb[:, 0] < bb[:, 1]) & (bb[:, 2] < bb[:, 3])
    # near to far, so boxes hidden behind already drawn ones are skipped by one depth test
    for i in np.flatnonzero(live)[np.argsort(zmin[live], kind="stable")]:
        u0, u1, v0, v1 = bb[i]
        if zmin[i] > near and depth[v0:v1, u0:u1].max() < zmin[i]:
            continue
        # slab test per axis on contiguous [h, w] planes (reductions over a length-3 axis are slow)
        mn, mx = [], []
        with np.errstate(invalid="ignore"):
            for a in range(3):
                iv = inv_planes[a][v0:v1, u0:u1]
                t1 = (lo[i, a] - C[a]) * iv
                t2 = (hi[i, a] - C[a]) * iv
                mn.append(np.fmin(t1, t2))
                mx.append(np.fmax(t1, t2))
        tmin = np.maximum(np.maximum(mn[0], mn[1]), mn[2])
        tmax = np.minimum(np.minimum(mx[0], mx[1]), mx[2])
        sub_d = depth[v0:v1, u0:u1]
        hit = (tmin <= tmax) & (tmin > near) & (tmin < sub_d)
        if not hit.any():
            continue
        sub_d[hit] = tmin[hit]
        box[v0:v1, u0:u1][hit] = i
        face = np.where((mn[0] >= mn[1]) & (mn[0] >= mn[2]), 0, np.where(mn[1] >= mn[2], 1, 2))
        axis[v0:v1, u0:u1][hit] = face[hit]

    rgb = np.empty((H, W, 3), dtype=np.float32)
    sky = box < 0
    horizon = np.clip(v / max(H - 1, 1), 0, 1)[..., None]
    sky_col = np.array([110, 160, 225], np.float32) * (1 - 0.5 * horizon) + np.array([225, 230, 240], np.float32) * 0.5 * horizon
    rgb[sky] = sky_col[sky]
    hit = ~sky
    if hit.any():
        bi = box[hit]
        t = depth[hit][:, None]
        p = C + dirs[hit] * t
        ax = axis[hit]
        normal = np.zeros_like(p)
        normal[np.arange(len(ax)), ax] = -np.sign(dirs[hit][np.arange(len(ax)), ax])
        light = np.array([0.35, 0.25, 0.9])
        light /= np.linalg.norm(light)
        shade = 0.5 + 0.5 * np.clip(affine(normal, light[None])[:, 0], 0, 1)
        f = scene.freq[bi][:, None]
        n1 = _hash_noise(np.floor(p * f))
        n2 = _hash_noise(np.floor(p * f * 4.0) + 7919)
        tex = 0.78 + 0.28 * n1 + 0.14 * n2
        fog = np.exp(-t[:, 0] / 250.0)[:, None]
        col = scene.color[bi] * (shade * tex)[:, None]
        rgb[hit] = col * fog + np.array([200, 205, 215]) * (1 - fog)
    depth[sky] = SKY_DEPTH
    return np.clip(rgb, 0, 255).astype(np.uint8), depth.astype(np.float32), box


# --------------------------------------------------------------------------- voxelisation and lidar
def voxelize_scene(
    lo: np.ndarray, hi: np.ndarray, raw: np.ndarray, lidar_to_world: np.ndarray, cfg: SyntheticConfig
) -> np.ndarray:
    """Raw ids ``[X, Y, Z]`` uint16: a voxel takes the id of the last box it overlaps.

    Like a voxelised lidar scan (a voxel is occupied when a surface point falls in
    it), a voxel is occupied when a box covers more than 20% of it along every axis:
    its centroid lies in the box grown by 0.3 voxel (exact for axis-aligned grids).
    """
    gs = np.asarray(cfg.grid_size)
    s = cfg.voxel_size
    org = np.asarray(cfg.origin)
    out = np.zeros(tuple(gs), dtype=np.uint16)
    w2l = np.linalg.inv(lidar_to_world)
    R, t = lidar_to_world[:3, :3], lidar_to_world[:3, 3]
    grow = 0.3 * s
    for i in range(len(lo)):
        corners = np.array([[hi[i, 0] if m & 1 else lo[i, 0], hi[i, 1] if m & 2 else lo[i, 1],
                             hi[i, 2] if m & 4 else lo[i, 2]] for m in range(8)])
        cl = corners @ w2l[:3, :3].T + w2l[:3, 3]
        i0 = np.maximum(np.floor((cl.min(0) - grow - org) / s).astype(int), 0)
        i1 = np.minimum(np.ceil((cl.max(0) + grow - org) / s).astype(int) + 1, gs)
        if np.any(i0 >= i1):
            continue
        ix, iy, iz = np.meshgrid(*(np.arange(a, b) for a, b in zip(i0, i1)), indexing="ij")
        idx = np.stack([ix, iy, iz], -1).reshape(-1, 3)
        cw = affine(org + s * (idx + 0.5), R, t)
        a, b = lo[i] - grow, hi[i] + grow
        inside = ((cw[:, 0] > a[0]) & (cw[:, 0] < b[0]) & (cw[:, 1] > a[1]) & (cw[:, 1] < b[1])
                  & (cw[:, 2] > a[2]) & (cw[:, 2] < b[2]))
        if inside.any():
            sel = idx[inside]
            out[sel[:, 0], sel[:, 1], sel[:, 2]] = raw[i]
    return out


def lidar_sweep(occupied: np.ndarray, sensor: np.ndarray, cfg: SyntheticConfig) -> tuple[np.ndarray, np.ndarray]:
    """March lidar rays from ``sensor`` (lidar coordinates of the grid) through the voxel grid.

    Returns ``observed [X, Y, Z]`` (voxels a ray passed through or stopped in) and
    ``hit [X, Y, Z]`` (voxels where a ray stopped).
    """
    gs = np.asarray(occupied.shape)
    s = cfg.voxel_size
    org = np.asarray(cfg.origin, dtype=np.float64)
    top = org + s * gs
    el = np.deg2rad(np.linspace(-24.8, 2.0, cfg.lidar_beams))
    az = np.linspace(-np.pi, np.pi, cfg.lidar_azimuths, endpoint=False)
    E, A = np.meshgrid(el, az, indexing="ij")
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (org - sensor) / d
        t2 = (top - sensor) / d
    t_in = np.nan_to_num(np.fmax(np.fmin(t1, t2).max(1), 0.0), nan=0.0)
    t_out = np.fmin(np.fmax(t1, t2).min(1), 120.0)
    ok = t_in < t_out
    t, t_out = t_in[ok] + 1e-6, t_out[ok]
    # positions in voxel units, one contiguous array per axis (no reductions over a length-3 axis)
    a = (sensor - org) / s
    bx, by, bz = (np.ascontiguousarray(d[ok, k] / s) for k in range(3))
    observed = np.zeros(int(np.prod(gs)), dtype=bool)
    hit = np.zeros_like(observed)
    occ = occupied.reshape(-1)
    X, Y, Z = (int(g) for g in gs)
    step = 0.5 * s
    while len(t):
        ix = np.floor(a[0] + bx * t).astype(np.int64)
        iy = np.floor(a[1] + by * t).astype(np.int64)
        iz = np.floor(a[2] + bz * t).astype(np.int64)
        inb = (ix >= 0) & (ix < X) & (iy >= 0) & (iy < Y) & (iz >= 0) & (iz < Z)
        flat = (np.clip(ix, 0, X - 1) * Y + np.clip(iy, 0, Y - 1)) * Z + np.clip(iz, 0, Z - 1)
        observed[flat[inb]] = True
        stop = inb & occ[flat]
        hit[flat[stop]] = True
        t = t + step
        keep = ~stop & (t < t_out)
        if not keep.all():
            bx, by, bz, t, t_out = bx[keep], by[keep], bz[keep], t[keep], t_out[keep]
    return observed.reshape(tuple(gs)), hit.reshape(tuple(gs))


# --------------------------------------------------------------------------- writer
def _seq_seed(seed: int, seq: str) -> list[int]:
    return [int(seed), zlib.crc32(seq.encode())]


def synthetic_data_config(root: str | Path, preset: str | SyntheticConfig = "small", frames: Sequence[int] = (0,)) -> dict[str, Any]:
    """The ``data:`` config section that reads a synthetic dataset written with ``preset``."""
    cfg = PRESETS[preset] if isinstance(preset, str) else preset
    return {
        "dataset": "semantickitti",
        "root": str(root),
        "frames": [int(f) for f in frames],
        "grid_size": list(cfg.grid_size),
        "voxel_size": float(cfg.voxel_size),
        "origin": list(cfg.origin),
        "image_size": list(cfg.crop_hw),
        "num_classes": SEMANTIC_KITTI.num_classes,
        "depth_dir": "sequences_msnet3d_depth",
        "lidar_dir": "sequences_msnet3d_lidar",
    }


def generate_sequence(
    out: str | Path,
    seq: str,
    num_frames: int,
    seed: int = 0,
    cfg: SyntheticConfig = PRESETS["small"],
    with_labels: bool | None = None,
    progress: Callable[[int], None] | None = None,
) -> dict[str, float]:
    """Write one sequence under ``<out>/dataset``; returns timing statistics.

    ``with_labels`` (default: sequence id < 11, like SemanticKITTI) writes ``.label`` /
    ``.invalid`` / ``.occluded`` and the preprocessed labels of each keyframe.
    """
    base = Path(out) / "dataset"
    sdir = base / "sequences" / seq
    if with_labels is None:
        with_labels = not (seq.isdigit() and int(seq) >= 11)
    rng = np.random.default_rng(_seq_seed(seed, seq))
    calib = make_calib(cfg)
    Tr = calib["Tr"]
    traj = make_trajectory(num_frames, cfg.speed, rng)
    scene = make_scene(-40.0, cfg.speed * num_frames + 90.0, rng, cfg.speed, cfg.classes)
    lidar = np.stack([np.linalg.inv(traj[0]) @ traj[f] for f in range(num_frames)])  # relative to frame 0
    io.write_calib(sdir / "calib.txt", calib)
    io.write_poses(sdir / "poses.txt", camera_poses_from_lidar(lidar, Tr))

    K = calib["P2"][:, :3]
    cam0_to_lidar = np.linalg.inv(Tr)
    cam_offsets = {"image_2": -calib["P2"][0, 3] / K[0, 0], "image_3": -calib["P3"][0, 3] / K[0, 0]}
    t_render = t_vox = 0.0
    for f in range(num_frames):
        t0 = time.perf_counter()
        lo, hi = scene.at(f)
        depth = None
        for name, bx in cam_offsets.items():
            cam_to_cam0 = np.eye(4)
            cam_to_cam0[0, 3] = bx
            rgb, d, _ = render_view(lo, hi, scene, K, traj[f] @ cam0_to_lidar @ cam_to_cam0, cfg.image_hw)
            io.write_image(sdir / name / f"{f:06d}.png", rgb)
            if name == "image_2":
                depth = d
        frng = np.random.default_rng(_seq_seed(seed, seq) + [f])
        noisy = (depth * (1.0 + cfg.depth_noise * frng.standard_normal(depth.shape))).astype(np.float32)
        noisy[depth >= SKY_DEPTH] = SKY_DEPTH
        io.write_depth(base / "sequences_msnet3d_depth" / "sequences" / seq / f"{f:06d}.npy", noisy)
        io.write_points(base / "sequences_msnet3d_lidar" / "sequences" / seq / f"{f:06d}.bin",
                        depth_to_points(noisy, calib["P2"], Tr))
        t_render += time.perf_counter() - t0
        if f % cfg.keyframe_every == 0:
            t0 = time.perf_counter()
            write_keyframe(base, seq, f, scene, traj, cfg, with_labels, calib)
            t_vox += time.perf_counter() - t0
        if progress is not None:
            progress(1)
    return {"render_s": t_render, "voxel_s": t_vox, "frames": num_frames}


@functools.lru_cache(maxsize=4)
def _centroids64(grid_size: tuple, voxel_size: float, origin: tuple) -> np.ndarray:
    return voxel_centroids(grid_size, voxel_size, origin).astype(np.float64)


def camera_visibility(
    scene: Scene, g: int, traj: dict[int, np.ndarray], f: int, calib: dict[str, np.ndarray], cfg: SyntheticConfig,
    candidates: np.ndarray | None = None,
) -> np.ndarray:
    """Voxels of keyframe ``f``'s grid that the left camera of frame ``g`` sees (not behind a surface).

    ``candidates`` (bool grid) limits the test to those voxels; the others come back False.
    """
    scale = 0.5
    K = calib["P2"][:, :3].copy()
    K[:2] *= scale
    hw = (max(int(cfg.image_hw[0] * scale), 1), max(int(cfg.image_hw[1] * scale), 1))
    Tr = calib["Tr"]
    cam2 = np.eye(4)
    cam2[0, 3] = -calib["P2"][0, 3] / calib["P2"][0, 0]
    cam_to_world = traj[g] @ np.linalg.inv(Tr) @ cam2
    lo, hi = scene.at(g)
    _, depth, _ = render_view(lo, hi, scene, K, cam_to_world, hw)
    c = _centroids64(tuple(cfg.grid_size), float(cfg.voxel_size), tuple(cfg.origin))
    sel = np.flatnonzero(candidates.reshape(-1)) if candidates is not None else np.arange(len(c))
    c = c[sel]
    world_to_cam = np.linalg.inv(cam_to_world) @ traj[f]  # keyframe lidar -> camera g
    q = affine(c, world_to_cam[:3, :3], world_to_cam[:3, 3])
    z = q[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.floor(K[0, 0] * q[:, 0] / z + K[0, 2] + 0.5).astype(np.int64)
        v = np.floor(K[1, 1] * q[:, 1] / z + K[1, 2] + 0.5).astype(np.int64)
    ok = (z > 0.1) & (u >= 0) & (u < hw[1]) & (v >= 0) & (v < hw[0])
    seen = np.zeros(int(np.prod(cfg.grid_size)), dtype=bool)
    seen[sel[ok]] = z[ok] <= depth[v[ok], u[ok]] + 0.87 * cfg.voxel_size
    return seen.reshape(tuple(cfg.grid_size))


def keyframe_voxels(
    scene: Scene, traj: dict[int, np.ndarray], f: int, cfg: SyntheticConfig, calib: dict[str, np.ndarray] | None = None
) -> dict[str, np.ndarray]:
    """Raw labels, ``invalid``, ``occluded`` and input occupancy (``bin``) of keyframe ``f``.

    A voxel is observed when a simulated lidar ray from one of ``cfg.lidar_offsets``
    frames passes through or stops in it, or (with ``calib``) when the left camera of
    one of those frames sees it; ``invalid`` = never observed.
    """
    lo, hi = scene.at(f)
    raw = voxelize_scene(lo, hi, scene.raw, traj[f], cfg)
    occupied = raw > 0
    observed_any = np.zeros_like(occupied)
    inv_f = np.linalg.inv(traj[f])
    occluded = hit_cur = None
    offsets = [k for k in cfg.lidar_offsets if f + k in traj]
    for k in offsets:
        sensor = (inv_f @ traj[f + k])[:3, 3]
        observed, hit = lidar_sweep(occupied, sensor, cfg)
        observed_any |= observed
        if k == 0:
            occluded, hit_cur = ~observed, hit
    if calib is not None:
        # large grids: test the cameras on 2x2x2 blocks (8x fewer voxels), then refine
        factor = 2 if np.prod(cfg.grid_size) > 2**19 else 1
        cand = ~observed_any
        if factor > 1:
            X, Y, Z = cfg.grid_size
            ccfg = replace(cfg, grid_size=(X // 2, Y // 2, Z // 2), voxel_size=2 * cfg.voxel_size)
            cand_c = cand.reshape(X // 2, 2, Y // 2, 2, Z // 2, 2).any((1, 3, 5))
        else:
            ccfg, cand_c = cfg, cand
        seen = np.zeros(ccfg.grid_size, dtype=bool)
        for k in offsets:
            seen |= camera_visibility(scene, f + k, traj, f, calib, ccfg, candidates=cand_c & ~seen)
        if factor > 1:
            seen = seen.repeat(2, 0).repeat(2, 1).repeat(2, 2)
        observed_any |= seen & cand
    return {"label": raw, "invalid": ~observed_any, "occluded": occluded, "bin": hit_cur}


def write_keyframe(base: Path, seq: str, f: int, scene: Scene, traj: dict[int, np.ndarray], cfg: SyntheticConfig,
                   with_labels: bool, calib: dict[str, np.ndarray]) -> None:
    vox = keyframe_voxels(scene, traj, f, cfg, calib)
    vdir = base / "sequences" / seq / "voxels"
    io.write_voxel_bits(vdir / f"{f:06d}.bin", vox["bin"])
    if not with_labels:
        return
    io.write_voxel_label(vdir / f"{f:06d}.label", vox["label"])
    io.write_voxel_bits(vdir / f"{f:06d}.invalid", vox["invalid"])
    io.write_voxel_bits(vdir / f"{f:06d}.occluded", vox["occluded"])
    y1 = remap_labels(vox["label"], SEMANTIC_KITTI, vox["invalid"])
    ldir = base / "labels" / seq
    io.write_label_npy(ldir / f"{f:06d}_1_1.npy", y1, full_resolution=True)
    io.write_label_npy(ldir / f"{f:06d}_1_2.npy", downsample_labels(y1), full_resolution=False)


_SEQUENCE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


def check_sequence_name(seq: str) -> None:
    """A sequence name is one folder name (letters, digits, ``_ . -``): no path, no ``..``."""
    if not _SEQUENCE_NAME.fullmatch(seq) or ".." in seq:
        raise InputError(f"sequence name {seq!r}: expected a folder name of letters, digits, '_', '.' or '-' "
                         "(not a path)")


def sequence_folders(base: Path, seq: str) -> list[Path]:
    """Every folder the generator writes for sequence ``seq`` under ``<out>/dataset``."""
    return [base / "sequences" / seq, base / "labels" / seq, base / "sequences_msnet3d_depth" / "sequences" / seq,
            base / "sequences_msnet3d_lidar" / "sequences" / seq]


PARTIAL = ".partial-"  # <out>/.partial-<seq>: a sequence being written, moved into place when complete


def make_synthetic_dataset(
    out: str | Path,
    sequences: Sequence[str] = ("00",),
    frames: int = 10,
    seed: int = 0,
    preset: str | SyntheticConfig = "small",
    progress: Callable[[int], None] | None = None,
    overwrite: bool = False,
    **overrides: Any,
) -> dict[str, Any]:
    """Write a synthetic dataset; returns the matching ``data:`` config (also in ``<out>/synthetic.yaml``).

    ``overrides`` replace fields of the preset (e.g. ``keyframe_every=1``). Each sequence is
    written into ``<out>/.partial-<seq>`` and moved into place only when complete, and
    ``synthetic.yaml`` lists it from then on: an interrupted run leaves whole sequences only,
    and the same call again skips those (same seed, frames and geometry) and writes the rest.
    A sequence that exists otherwise raises ``FileExistsError`` unless ``overwrite`` (which
    deletes its old files first); sequence names are single folder names.
    """
    import yaml

    cfg = PRESETS[preset] if isinstance(preset, str) else preset
    if overrides:
        cfg = replace(cfg, **overrides)
    if frames < 1:
        raise InputError(f"frames must be >= 1, got {frames}")
    out = Path(out)
    base = out / "dataset"
    params = _plain({k: v for k, v in asdict(cfg).items() if k != "classes" or v})  # older files have no classes
    meta_path = out / "synthetic.yaml"
    old_meta = _read_meta(meta_path)
    same_geometry = old_meta.get("params") == params
    listed = {str(k): v for k, v in (old_meta.get("sequences") or {}).items()} if same_geometry else {}
    seeds = {str(k): v for k, v in (old_meta.get("seeds") or {}).items()} if same_geometry else {}
    done, todo = [], []
    for seq in map(str, sequences):
        check_sequence_name(seq)
        old = [d for d in sequence_folders(base, seq) if d.exists()]
        if old and not overwrite and listed.get(seq) == frames and seeds.get(seq) == seed:
            done.append(seq)  # written whole by the same call before: resume after it
        elif old and not overwrite:
            # frames of another scene would be mixed into the new one
            raise FileExistsError(17, f"sequence {seq} already exists; pass --force to replace it", str(old[0]))
        else:
            todo.append(seq)
    kept = [s for s in old_meta.get("sequences") or {} if str(s) not in map(str, sequences)
            and (base / "sequences" / str(s)).is_dir()]
    if kept and not same_geometry:
        raise FileExistsError(17, f"holds sequences {', '.join(map(str, kept))} of another geometry or preset; "
                              "write the new ones to another folder", str(meta_path))
    for stale in out.glob(PARTIAL + "*") if out.is_dir() else ():
        shutil.rmtree(stale)  # a sequence an interrupted run did not finish
    if done:
        log.info("sequence(s) %s already written by the same command: skipped", ", ".join(done))
        if progress is not None:
            progress(frames * len(done))
    data_cfg = synthetic_data_config(out.resolve(), cfg)
    if not same_geometry:
        listed, seeds = {}, {}
    stats = {}
    for seq in todo:
        for d in sequence_folders(base, seq):
            if d.is_dir():
                shutil.rmtree(d)
            elif d.exists():
                d.unlink()
        stage = out / f"{PARTIAL}{seq}"
        try:
            stats[seq] = generate_sequence(stage, seq, frames, seed, cfg, progress=progress)
        except BaseException as exc:
            shutil.rmtree(stage, ignore_errors=True)
            if isinstance(exc, KeyboardInterrupt):
                whole = ", ".join(sorted(set(done) | set(listed) & set(map(str, sequences)))) or "none"
                raise KeyboardInterrupt(f"interrupted while writing sequence {seq}, which was not kept (sequences "
                                        f"complete: {whole}); the same command again writes the rest") from None
            raise
        # sequences/<seq> last: it is what makes the sequence present to the loader and verify-data
        for src, dst in reversed(list(zip(sequence_folders(stage / "dataset", seq), sequence_folders(base, seq)))):
            if src.exists():
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(src, dst)
        shutil.rmtree(stage)
        listed[seq], seeds[seq] = int(frames), int(seed)
        meta = {"generator": "sgn.data.synthetic", "seed": int(seed), "sequences": dict(sorted(listed.items())),
                "seeds": dict(sorted(seeds.items())), "params": params, "data": data_cfg}
        io.write_text_atomic(meta_path, yaml.safe_dump(meta, sort_keys=False))
    log.debug("synthetic timings: %s", stats)
    return data_cfg


def _read_meta(path: Path) -> dict[str, Any]:
    import yaml

    if not path.is_file():
        return {}
    try:
        meta = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError):
        return {}
    return meta if isinstance(meta, dict) else {}


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x
