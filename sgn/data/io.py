"""Readers and writers for the on-disk formats of SemanticKITTI / SSCBench-KITTI-360 (SPEC §12).

Every reader checks what it reads and raises ``FileNotFoundError`` / ``ValueError``
with the file name and what was expected. Every writer is atomic and durable
(:func:`atomic_path`): it writes a temporary file in the target folder, fsyncs it and
renames it, so an interrupted run never leaves a half-written file behind.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import BinaryIO, Iterator, Sequence

import numpy as np

from sgn.errors import InputError

PathLike = str | os.PathLike

DEFAULT_GRID = (256, 256, 32)
CALIB_KEYS = ("P0", "P1", "P2", "P3", "Tr")
_UMASK = os.umask(0)
os.umask(_UMASK)


def file_mode() -> int:
    """The mode a new file gets under this process's umask (0644 under the usual 022)."""
    return 0o666 & ~_UMASK


# --------------------------------------------------------------------------- helpers
def _require(path: PathLike) -> Path:
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: file not found")
    return p


def _named(exc: OSError, path: Path) -> OSError:
    """The same OSError naming ``path`` (not the temporary file next to it)."""
    return type(exc)(exc.errno, exc.strerror, str(path)) if exc.errno is not None else exc


def _read_text(p: Path) -> str:
    data = p.read_bytes()
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{p}: not a text file (byte {exc.start} is not UTF-8 text)") from None


def _fsync(path: Path, folder: bool = False) -> None:
    """Flush a file (or a folder's entries) to the disk; a file system that cannot is skipped."""
    try:
        fd = os.open(path, os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if folder else 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success fsync it, rename it onto ``path`` and
    fsync the folder, so that neither a failure nor a crash leaves a half-written ``path``.

    The one writer of every file sgn writes (the writers below, checkpoints, renders, videos,
    JSON). OSErrors (a read-only or full disk, a parent that is a file) name ``path``. A kill
    leaves at most a ``.<name>.*.tmp`` beside it (:func:`remove_stale_temporaries`). The file
    gets the usual 0666 & ~umask permissions (``mkstemp`` alone would make it 0600).
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(21, "is a folder, expected a file path", str(path))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except (FileExistsError, NotADirectoryError):  # a parent is a file
        parent = next((p for p in path.parents if p.exists() and not p.is_dir()), path.parent)
        raise NotADirectoryError(20, "is a file, expected a folder", str(parent)) from None
    except OSError as exc:
        raise _named(exc, path) from None
    os.close(fd)
    tmp_path = Path(tmp)
    os.chmod(tmp_path, file_mode())
    try:
        yield tmp_path
        _fsync(tmp_path)
        os.replace(tmp_path, path)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        if isinstance(exc, OSError):
            raise _named(exc, path) from None
        raise
    _fsync(path.parent, folder=True)


@contextlib.contextmanager
def atomic_output(path: PathLike) -> Iterator[BinaryIO]:
    """A binary file object whose content becomes ``path`` through :func:`atomic_path`."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            yield fh


def remove_stale_temporaries(folder: PathLike, names: Sequence[str]) -> list[Path]:
    """Delete the ``.<name>.*.tmp`` files a killed :func:`atomic_path` left for these names."""
    folder = Path(folder)
    removed: list[Path] = []
    if not folder.is_dir():
        return removed
    for name in names:
        for p in folder.glob(f".{name}.*.tmp"):
            with contextlib.suppress(OSError):
                p.unlink()
                removed.append(p)
    return removed


def check_output_path(path: PathLike, folder: bool = False) -> Path:
    """Before a long run: refuse an output that cannot be written, naming the culprit (a folder
    where a file goes, a file where a folder goes, a folder this process cannot create files
    in: read-only, full, or not its own). Every command checks its outputs with this before
    it starts working, so a mistyped path fails in a second, not after the work."""
    p = Path(path)
    if folder and p.exists() and not p.is_dir():
        raise NotADirectoryError(20, "is a file, expected an output folder", str(p))
    if not folder and p.is_dir():
        raise IsADirectoryError(21, "is a folder, expected an output file path", str(p))
    for parent in ([p] if folder else []) + list(p.parents):
        if parent.exists():
            if not parent.is_dir():
                raise NotADirectoryError(20, "is a file, expected a folder", str(parent))
            _check_writable(parent)
            break
    return p


def _check_writable(folder: Path) -> None:
    """Create and remove a file in ``folder`` (``os.access`` says yes to root on a read-only disk)."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=".sgn-write-check.", dir=folder)
    except OSError as exc:
        reason = f" ({exc.strerror})" if exc.strerror else ""
        raise PermissionError(exc.errno or 13, f"is not writable{reason}", str(folder)) from None
    os.close(fd)
    os.unlink(tmp)


def write_bytes_atomic(path: PathLike, data: bytes) -> None:
    with atomic_output(path) as fh:
        fh.write(data)


def write_text_atomic(path: PathLike, text: str) -> None:
    write_bytes_atomic(path, text.encode())


# --------------------------------------------------------------------------- bit-packed voxel files
def pack_bits(mask: np.ndarray) -> np.ndarray:
    """Flatten ``mask`` in C-order and pack 8 voxels per byte, most significant bit first."""
    return np.packbits(np.asarray(mask, dtype=bool).reshape(-1), bitorder="big")


def unpack_bits(packed: np.ndarray, shape: Sequence[int] | None = None) -> np.ndarray:
    """Inverse of :func:`pack_bits`; ``shape`` reshapes (and trims) the bool result."""
    bits = np.unpackbits(np.asarray(packed, dtype=np.uint8), bitorder="big").astype(bool)
    if shape is not None:
        n = int(np.prod(shape))
        bits = bits[:n].reshape(tuple(shape))
    return bits


def read_voxel_bits(path: PathLike, grid_size: Sequence[int] = DEFAULT_GRID) -> np.ndarray:
    """Read a bit-packed ``.bin`` / ``.invalid`` / ``.occluded`` file -> bool ``[X, Y, Z]``."""
    p = _require(path)
    n = int(np.prod(grid_size))
    expected = (n + 7) // 8
    size = p.stat().st_size
    if size != expected:
        raise InputError(f"{p}: expected {expected} bytes (bit-packed grid {tuple(grid_size)}), found {size}")
    return unpack_bits(np.fromfile(p, dtype=np.uint8), grid_size)


def write_voxel_bits(path: PathLike, mask: np.ndarray) -> None:
    """Write a bool grid as a bit-packed voxel file (MSB first, C-order)."""
    write_bytes_atomic(path, pack_bits(mask).tobytes())


def read_voxel_label(path: PathLike, grid_size: Sequence[int] = DEFAULT_GRID) -> np.ndarray:
    """Read a voxel ``.label`` file: uint16 raw ids, C-order -> ``[X, Y, Z]`` uint16."""
    p = _require(path)
    n = int(np.prod(grid_size))
    size = p.stat().st_size
    if size != 2 * n:
        raise InputError(f"{p}: expected {2 * n} bytes (uint16 grid {tuple(grid_size)}), found {size}")
    return np.fromfile(p, dtype="<u2").reshape(tuple(grid_size))


def write_voxel_label(path: PathLike, labels: np.ndarray) -> None:
    """Write raw ids as a little-endian uint16 ``.label`` file (C-order)."""
    arr = np.asarray(labels)
    if arr.min(initial=0) < 0 or arr.max(initial=0) > 65535:
        raise ValueError(f"{path}: label values must fit uint16")
    write_bytes_atomic(path, np.ascontiguousarray(arr, dtype="<u2").tobytes())


# --------------------------------------------------------------------------- calib and poses
def _parse_floats(line: str, n: int, path: Path, lineno: int) -> np.ndarray:
    try:
        vals = [float(x) for x in line.split()]
    except ValueError as exc:
        raise InputError(f"{path}:{lineno}: expected {n} numbers, could not parse {line.strip()[:80]!r}") from exc
    if len(vals) != n:
        raise InputError(f"{path}:{lineno}: expected {n} numbers, found {len(vals)}")
    arr = np.asarray(vals, dtype=np.float64)
    if not np.isfinite(arr).all():
        raise InputError(f"{path}:{lineno}: expected {n} finite numbers, found nan or inf")
    return arr


def to_homogeneous(m: np.ndarray) -> np.ndarray:
    """3x4 -> 4x4 with last row (0, 0, 0, 1)."""
    out = np.eye(4, dtype=np.float64)
    out[:3, :] = np.asarray(m, dtype=np.float64).reshape(3, 4)
    return out


def read_calib(path: PathLike, required: Sequence[str] = ("P2", "Tr")) -> dict[str, np.ndarray]:
    """Read a KITTI ``calib.txt``: lines ``KEY: 12 floats``.

    Returns ``P0``..``P3`` as ``[3, 4]`` float64 and ``Tr`` (velodyne -> camera 0) as
    ``[4, 4]``. Raises ``ValueError`` on a malformed line or a missing required key.
    """
    p = _require(path)
    calib: dict[str, np.ndarray] = {}
    lines: dict[str, int] = {}
    for lineno, line in enumerate(_read_text(p).splitlines(), 1):
        if not line.strip():
            continue
        if ":" not in line:
            raise InputError(f"{p}:{lineno}: expected 'KEY: 12 numbers', found {line.strip()[:80]!r}")
        key, rest = line.split(":", 1)
        key = key.strip()
        vals = _parse_floats(rest, 12, p, lineno)
        calib[key] = to_homogeneous(vals) if key == "Tr" else vals.reshape(3, 4)
        lines[key] = lineno
    missing = [k for k in required if k not in calib]
    if missing:
        raise InputError(f"{p}: missing calibration line(s) {', '.join(missing)}")
    for key in CALIB_KEYS[:4]:
        if key in calib and (calib[key][0, 0] == 0 or calib[key][1, 1] == 0):
            # projecting or back-projecting with it divides by zero
            raise InputError(f"{p}:{lines[key]}: {key} has a zero focal length (fx = {calib[key][0, 0]:g}, "
                             f"fy = {calib[key][1, 1]:g})")
    return calib


def write_calib(path: PathLike, calib: dict[str, np.ndarray]) -> None:
    """Write ``calib.txt``; ``Tr`` may be 3x4 or 4x4."""
    lines = []
    for key, mat in calib.items():
        m = np.asarray(mat, dtype=np.float64)
        vals = m[:3, :].reshape(-1) if m.shape == (4, 4) else m.reshape(-1)
        if vals.size != 12:
            raise ValueError(f"{path}: calibration {key} must be 3x4 or 4x4, got shape {m.shape}")
        lines.append(f"{key}: " + " ".join(f"{v:.12e}" for v in vals))
    write_text_atomic(path, "\n".join(lines) + "\n")


def read_poses(path: PathLike) -> np.ndarray:
    """Read a SemanticKITTI ``poses.txt`` (12 floats per line) -> ``[N, 4, 4]`` float64."""
    p = _require(path)
    rows = [
        _parse_floats(line, 12, p, i)
        for i, line in enumerate(_read_text(p).splitlines(), 1)
        if line.strip()
    ]
    if not rows:
        return np.zeros((0, 4, 4))
    return np.stack([to_homogeneous(r) for r in rows])


def write_poses(path: PathLike, poses: np.ndarray) -> None:
    poses = np.asarray(poses, dtype=np.float64)
    lines = [" ".join(f"{v:.12e}" for v in m[:3, :].reshape(-1)) for m in poses]
    write_text_atomic(path, "\n".join(lines) + "\n")


def read_poses_kitti360(path: PathLike) -> dict[int, np.ndarray]:
    """Read SSCBench-KITTI-360 ``poses.txt``: ``frame_index`` + 12 floats (IMU -> world) per line."""
    p = _require(path)
    poses: dict[int, np.ndarray] = {}
    for lineno, line in enumerate(_read_text(p).splitlines(), 1):
        if not line.strip():
            continue
        vals = _parse_floats(line, 13, p, lineno)
        if vals[0] != int(vals[0]) or vals[0] < 0:
            raise InputError(f"{p}:{lineno}: expected a non-negative integer frame index, found {vals[0]}")
        poses[int(vals[0])] = to_homogeneous(vals[1:])
    return poses


def write_poses_kitti360(path: PathLike, poses: dict[int, np.ndarray]) -> None:
    lines = [f"{k} " + " ".join(f"{v:.12e}" for v in np.asarray(m)[:3, :].reshape(-1)) for k, m in sorted(poses.items())]
    write_text_atomic(path, "\n".join(lines) + "\n")


# --------------------------------------------------------------------------- images
def read_image(path: PathLike) -> np.ndarray:
    """Read a colour image -> ``[H, W, 3]`` uint8 RGB."""
    import cv2

    p = _require(path)
    img = cv2.imread(str(p), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"{p}: not a readable image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def write_image(path: PathLike, rgb: np.ndarray) -> None:
    """Write ``[H, W, 3]`` uint8 RGB as PNG (lossless)."""
    import cv2

    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"{path}: expected an [H, W, 3] uint8 image, got {rgb.dtype} {rgb.shape}")
    ok, buf = cv2.imencode(Path(path).suffix or ".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError(f"{path}: could not encode image")
    write_bytes_atomic(path, buf.tobytes())


# --------------------------------------------------------------------------- headers
# Sizes from file headers, without decoding: checking every input of a run (or every file of a
# dataset tree) before the work starts costs a read of a few bytes per file.

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
PNG_END = b"IEND\xaeB`\x82"  # the last chunk's type and CRC: the final 8 bytes of every whole PNG


def png_header(path: PathLike) -> tuple[int, int, int, int] | None:
    """``(H, W, bit depth, colour type)`` of a PNG, or None when the file is not one."""
    with open(path, "rb") as f:
        head = f.read(26)
    if len(head) < 26 or head[:8] != PNG_MAGIC or head[12:16] != b"IHDR":
        return None
    return int.from_bytes(head[20:24], "big"), int.from_bytes(head[16:20], "big"), head[24], head[25]


def _jpeg_size(path: PathLike) -> tuple[int, int] | None:
    """``(H, W)`` from a JPEG's frame header (SOFn), or None when there is none."""
    with open(path, "rb") as f:
        data = f.read(1 << 20)  # the frame header comes before the image data
    if data[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):  # markers without a length
            i += 2
            continue
        length = int.from_bytes(data[i + 2:i + 4], "big")
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            if i + 9 > len(data):
                return None
            return int.from_bytes(data[i + 5:i + 7], "big"), int.from_bytes(data[i + 7:i + 9], "big")
        i += 2 + length
    return None


def image_header_size(path: PathLike) -> tuple[int, int]:
    """``(H, W)`` of an image from its header (PNG, JPEG; other formats are decoded), with a
    ``ValueError`` naming the file when it is not a readable image or is cut short (a PNG
    without its end chunk, a JPEG without its end marker)."""
    p = _require(path)
    hdr = png_header(p)
    if hdr is not None:
        with open(p, "rb") as f:
            f.seek(max(0, p.stat().st_size - 8))
            if f.read() != PNG_END:
                raise InputError(f"{p}: truncated PNG (no end chunk): an interrupted copy or write?")
        return hdr[0], hdr[1]
    hw = _jpeg_size(p)
    if hw is not None:
        with open(p, "rb") as f:
            f.seek(max(0, p.stat().st_size - 4096))
            if b"\xff\xd9" not in f.read():
                raise InputError(f"{p}: truncated JPEG (no end marker): an interrupted copy or write?")
        return hw
    return read_image(p).shape[:2]


def depth_map_shape(path: PathLike) -> tuple[int, int]:
    """``(H, W)`` of a depth map from its header: a 2-D (or ``[1, H, W]``) ``.npy``, or a
    single-channel 16-bit PNG that is not cut short; ``ValueError`` naming the file otherwise."""
    p = _require(path)
    if p.suffix.lower() == ".npy":
        shape = npy_header_shape(p)
        if shape is None:
            raise InputError(f"{p}: not a .npy file (expected a depth map in metres)")
        if len(shape) == 3 and shape[0] == 1:
            shape = shape[1:]
        if len(shape) != 2:
            raise InputError(f"{p}: expected a 2-D depth map, found shape {shape}")
        return shape[0], shape[1]
    hdr = png_header(p)
    if hdr is None:
        raise InputError(f"{p}: not a PNG depth map")
    if hdr[2] != 16 or hdr[3] != 0:
        raise InputError(f"{p}: expected a single-channel 16-bit PNG depth map, found {hdr[2]}-bit colour type {hdr[3]}")
    return image_header_size(p)


def npy_header_shape(path: PathLike) -> tuple[int, ...] | None:
    """The shape in a ``.npy`` header, or None when the file is not one."""
    try:
        with open(path, "rb") as f:
            version = np.lib.format.read_magic(f)
            read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            shape, _, _ = read(f)
        return tuple(int(s) for s in shape)
    except (ValueError, OSError, EOFError):
        return None


# --------------------------------------------------------------------------- .npy arrays
def save_npy(path: PathLike, arr: np.ndarray) -> None:
    """``np.save`` atomically."""
    with atomic_output(path) as fh:
        np.save(fh, np.asarray(arr))


def load_npy(path: PathLike, shape: Sequence[int] | None = None, what: str = "array") -> np.ndarray:
    """``np.load`` with an existence and optional shape check."""
    p = _require(path)
    try:
        arr = np.load(p, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise InputError(f"{p}: not a valid .npy {what} ({exc})") from exc
    if shape is not None and tuple(arr.shape) != tuple(shape):
        raise InputError(f"{p}: expected {what} of shape {tuple(shape)}, found {tuple(arr.shape)}")
    return arr


def read_label_npy(path: PathLike, shape: Sequence[int]) -> np.ndarray:
    """Read a preprocessed ``*_1_1.npy`` / ``*_1_2.npy`` label grid -> uint8 ``shape`` (0..K-1, 255)."""
    arr = load_npy(path, shape, "label grid")
    vals = arr.astype(np.int64)
    if not np.array_equal(vals, arr) or vals.min(initial=0) < 0 or vals.max(initial=0) > 255:
        raise InputError(f"{path}: expected integer labels in 0..255")
    return vals.astype(np.uint8)


def write_label_npy(path: PathLike, labels: np.ndarray, full_resolution: bool) -> None:
    """Write preprocessed labels in the reference dtypes: float32 for 1:1, uint8 for 1:2."""
    save_npy(path, np.asarray(labels, dtype=np.float32 if full_resolution else np.uint8))


def read_depth(path: PathLike, image_shape: Sequence[int] | None = None) -> np.ndarray:
    """Read a depth map ``.npy`` -> float32 ``[H, W]`` (metres)."""
    arr = load_npy(path, None, "depth map")
    if arr.ndim == 3 and arr.shape[0] == 1:
        arr = arr[0]
    if arr.ndim != 2:
        raise InputError(f"{path}: expected a 2-D depth map, found shape {arr.shape}")
    if image_shape is not None and tuple(arr.shape) != tuple(image_shape[:2]):
        raise InputError(f"{path}: expected depth of shape {tuple(image_shape[:2])}, found {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number) or not np.isfinite(arr).all():
        raise InputError(f"{path}: expected a depth map of finite numbers, found {arr.dtype} with nan, inf or non-numbers")
    return arr.astype(np.float32, copy=False)


def write_depth(path: PathLike, depth: np.ndarray) -> None:
    save_npy(path, np.asarray(depth, dtype=np.float32))


# --------------------------------------------------------------------------- pseudo-lidar
def read_points(path: PathLike) -> np.ndarray:
    """Read a pseudo-lidar ``.bin`` (float32 ``[N, 4]`` = x, y, z, 1) -> ``[N, 4]`` float32."""
    p = _require(path)
    size = p.stat().st_size
    if size % 16:
        raise InputError(f"{p}: expected float32 [N, 4] points (a multiple of 16 bytes), found {size} bytes")
    pts = np.fromfile(p, dtype="<f4").reshape(-1, 4)
    # garbage bytes of the right size: non-finite values, or a 4th column that is not the 1.0 of SPEC §6.1
    if not np.isfinite(pts).all() or not (pts[:, 3] == 1.0).all():
        raise InputError(f"{p}: not a pseudo-lidar file: expected float32 rows (x, y, z, 1.0) of finite numbers")
    return pts


def write_points(path: PathLike, points: np.ndarray) -> None:
    """Write points ``[N, 3]`` (a 1.0 column is appended) or ``[N, 4]`` as float32 ``.bin``."""
    pts = np.asarray(points, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] not in (3, 4):
        raise ValueError(f"{path}: expected points [N, 3] or [N, 4], got {pts.shape}")
    if pts.shape[1] == 3:
        pts = np.concatenate([pts, np.ones((len(pts), 1), np.float32)], axis=1)
    write_bytes_atomic(path, np.ascontiguousarray(pts, dtype="<f4").tobytes())
