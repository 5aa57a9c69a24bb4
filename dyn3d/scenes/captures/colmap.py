"""COLMAP sparse models (``sparse/0``): ``cameras``, ``images`` and ``points3D``, binary or text.

The layouts are COLMAP's documented ones (``colmap/src/colmap/scene/reconstruction_io.cc``, "Output
format" in COLMAP's documentation):

* ``cameras.bin``: ``uint64`` count, then per camera ``uint32 id, int32 model_id, uint64 width,
  uint64 height, double params[n(model)]``; ``cameras.txt``: ``ID MODEL WIDTH HEIGHT PARAMS...``.
* ``images.bin``: ``uint64`` count, then per image ``uint32 id, double qw qx qy qz, double tx ty tz,
  uint32 camera_id, name (NUL-terminated), uint64 n, n × (double x, double y, uint64 point3D_id)``;
  ``images.txt``: two lines per image, ``ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`` and the 2-D points.
* ``points3D.bin``: ``uint64`` count, then per point ``uint64 id, double x y z, uint8 r g b,
  double error, uint64 n, n × (uint32 image_id, uint32 point2D_idx)``; ``points3D.txt`` likewise.

``(q, t)`` is **world-to-camera** in OpenCV axes (x right, y down, z forward): ``x_cam = R(q)·x + t``.
Every malformed file raises :class:`~dyn3d.scenes.SceneFormatError` naming the file and the field.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dyn3d.scenes.scannetpp.files import SceneFormatError

__all__ = ["CAMERA_MODELS", "ColmapCamera", "ColmapModel", "qvec_to_rotation", "read_colmap_model"]

#: COLMAP camera models: id -> (name, number of parameters). fx, fy, cx, cy are the first
#: parameters of every model (f, f, cx, cy for the SIMPLE_* / RADIAL / FOV ones with one focal length).
CAMERA_MODELS: dict[int, tuple[str, int]] = {
    0: ("SIMPLE_PINHOLE", 3), 1: ("PINHOLE", 4), 2: ("SIMPLE_RADIAL", 4), 3: ("RADIAL", 5),
    4: ("OPENCV", 8), 5: ("OPENCV_FISHEYE", 8), 6: ("FULL_OPENCV", 12), 7: ("FOV", 5),
    8: ("SIMPLE_RADIAL_FISHEYE", 4), 9: ("RADIAL_FISHEYE", 5), 10: ("THIN_PRISM_FISHEYE", 12),
}  # fmt: skip
_ONE_FOCAL = {"SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL", "SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE", "FOV"}
_BY_NAME = {name: (mid, n) for mid, (name, n) in CAMERA_MODELS.items()}


@dataclass(frozen=True)
class ColmapCamera:
    """One COLMAP camera: model name, image size and parameters (pixels)."""

    camera_id: int
    model: str
    width: int
    height: int
    params: tuple[float, ...]

    @property
    def pinhole(self) -> tuple[float, float, float, float]:
        """``(fx, fy, cx, cy)``; models with one focal length give ``fx == fy``.

        Example:
            >>> ColmapCamera(1, "SIMPLE_RADIAL", 640, 480, (500.0, 320.0, 240.0, 0.01)).pinhole
            (500.0, 500.0, 320.0, 240.0)
        """
        p = self.params
        if self.model in _ONE_FOCAL:
            return p[0], p[0], p[1], p[2]
        return p[0], p[1], p[2], p[3]

    @property
    def distortion(self) -> tuple[float, ...]:
        """The parameters after the pinhole ones (empty for SIMPLE_PINHOLE and PINHOLE)."""
        return self.params[3:] if self.model in _ONE_FOCAL else self.params[4:]


@dataclass
class ColmapModel:
    """A COLMAP sparse model.

    Attributes:
        cameras: camera id -> :class:`ColmapCamera`.
        image_ids, image_names, camera_ids: per registered image, in file order.
        qvecs: ``[M, 4]`` world-to-camera quaternions (w, x, y, z). tvecs: ``[M, 3]``.
        points: ``[P, 3]`` float64 triangulated points; colours ``[P, 3]`` uint8.
        files: the files read.
    """

    cameras: dict[int, ColmapCamera]
    image_ids: list[int]
    image_names: list[str]
    camera_ids: list[int]
    qvecs: np.ndarray
    tvecs: np.ndarray
    points: np.ndarray
    colours: np.ndarray
    files: list[Path] = field(default_factory=list)

    def camera_to_world(self) -> np.ndarray:
        """``[M, 4, 4]`` float64 camera-to-world poses (OpenCV axes), in file order."""
        R = qvec_to_rotation(self.qvecs)  # world -> camera
        out = np.tile(np.eye(4), (len(R), 1, 1))
        out[:, :3, :3] = np.swapaxes(R, 1, 2)
        out[:, :3, 3] = -np.einsum("nji,nj->ni", R, self.tvecs)
        return out


def qvec_to_rotation(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``[..., 3, 3]`` of (normalised) quaternions ``[..., 4]`` (w, x, y, z).

    Example:
        >>> qvec_to_rotation(np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])).round(6).tolist()
        [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    """
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)  # fmt: skip


class _Reader:
    """Sequential little-endian reads from a binary COLMAP file; truncation names the file."""

    def __init__(self, path: Path) -> None:
        self.path, self.data, self.pos = path, path.read_bytes(), 0

    def take(self, fmt: str, what: str) -> tuple:
        size = struct.calcsize("<" + fmt)
        if self.pos + size > len(self.data):
            raise SceneFormatError(f"{self.path}: truncated while reading {what} (byte {self.pos} of {len(self.data)})")
        out = struct.unpack_from("<" + fmt, self.data, self.pos)
        self.pos += size
        return out

    def skip(self, nbytes: int, what: str) -> None:
        if self.pos + nbytes > len(self.data):
            raise SceneFormatError(f"{self.path}: truncated while reading {what}")
        self.pos += nbytes

    def name(self, what: str) -> str:
        end = self.data.find(b"\0", self.pos)
        if end < 0:
            raise SceneFormatError(f"{self.path}: {what}: unterminated image name")
        raw, self.pos = self.data[self.pos:end], end + 1
        return raw.decode("utf-8", errors="replace")

    def done(self) -> None:
        if self.pos != len(self.data):
            raise SceneFormatError(f"{self.path}: {len(self.data) - self.pos} trailing bytes after the last record")


def _camera(path: Path, cid: int, model: str, w: float, h: float, params: list[float]) -> ColmapCamera:
    if model not in _BY_NAME:
        raise SceneFormatError(f"{path}: camera {cid}: unknown model {model!r}")
    if len(params) != _BY_NAME[model][1]:
        raise SceneFormatError(f"{path}: camera {cid}: model {model} needs {_BY_NAME[model][1]} params, got {len(params)}")
    if not all(math.isfinite(p) for p in params) or w <= 0 or h <= 0 or int(w) != w or int(h) != h:
        raise SceneFormatError(f"{path}: camera {cid}: bad size {w}x{h} or non-finite params {params}")
    cam = ColmapCamera(cid, model, int(w), int(h), tuple(float(p) for p in params))
    fx, fy = cam.pinhole[:2]
    if fx <= 0 or fy <= 0:
        raise SceneFormatError(f"{path}: camera {cid}: focal length must be positive, got {fx}, {fy}")
    return cam


def _read_cameras_bin(path: Path) -> dict[int, ColmapCamera]:
    r = _Reader(path)
    (n,) = r.take("Q", "the camera count")
    cams = {}
    for i in range(n):
        cid, mid, w, h = r.take("IiQQ", f"camera {i}")
        if mid not in CAMERA_MODELS:
            raise SceneFormatError(f"{path}: camera {cid}: unknown model_id {mid}")
        name, k = CAMERA_MODELS[mid]
        cams[cid] = _camera(path, cid, name, w, h, list(r.take("d" * k, f"camera {cid} params")))
    r.done()
    return cams


def _read_images_bin(path: Path) -> tuple[list[int], list[str], list[int], np.ndarray, np.ndarray]:
    r = _Reader(path)
    (n,) = r.take("Q", "the image count")
    ids, names, cams, qs, ts = [], [], [], [], []
    for i in range(n):
        iid, qw, qx, qy, qz, tx, ty, tz, cid = r.take("IdddddddI", f"image {i}")
        names.append(r.name(f"image {iid}"))
        (npts,) = r.take("Q", f"image {iid} point count")
        r.skip(24 * npts, f"image {iid} 2-D points")
        ids.append(iid)
        cams.append(cid)
        qs.append((qw, qx, qy, qz))
        ts.append((tx, ty, tz))
    r.done()
    return ids, names, cams, np.asarray(qs, np.float64).reshape(-1, 4), np.asarray(ts, np.float64).reshape(-1, 3)


def _read_points_bin(path: Path) -> tuple[np.ndarray, np.ndarray]:
    r = _Reader(path)
    (n,) = r.take("Q", "the point count")
    xyz, rgb = np.empty((n, 3)), np.empty((n, 3), np.uint8)
    for i in range(n):
        vals = r.take("QdddBBBd", f"point {i}")
        xyz[i], rgb[i] = vals[1:4], vals[4:7]
        (tl,) = r.take("Q", f"point {vals[0]} track length")
        r.skip(8 * tl, f"point {vals[0]} track")
    r.done()
    return xyz, rgb


def _text_lines(path: Path) -> list[list[str]]:
    return [ln.split() for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip() and not ln.startswith("#")]


def _floats(path: Path, tok: list[str], what: str) -> list[float]:
    try:
        return [float(t) for t in tok]
    except ValueError:
        raise SceneFormatError(f"{path}: {what}: not numbers: {' '.join(tok)!r}") from None


def _read_cameras_txt(path: Path) -> dict[int, ColmapCamera]:
    cams = {}
    for tok in _text_lines(path):
        if len(tok) < 5 or not tok[0].isdigit():
            raise SceneFormatError(f"{path}: camera line {' '.join(tok)!r}: expected ID MODEL WIDTH HEIGHT PARAMS...")
        vals = _floats(path, tok[2:], f"camera {tok[0]}")
        cams[int(tok[0])] = _camera(path, int(tok[0]), tok[1], vals[0], vals[1], vals[2:])
    return cams


def _read_images_txt(path: Path) -> tuple[list[int], list[str], list[int], np.ndarray, np.ndarray]:
    # Two lines per image; the second (2-D points) may be empty, so blank lines matter here.
    lines = [ln for ln in path.read_text(encoding="utf-8").splitlines() if not ln.startswith("#")]
    ids, names, cams, qs, ts = [], [], [], [], []
    i = 0
    while i < len(lines):
        tok = lines[i].split()
        if not tok:
            i += 1
            continue
        if len(tok) < 10:
            raise SceneFormatError(f"{path}: image line {lines[i]!r}: expected ID QW QX QY QZ TX TY TZ CAMERA_ID NAME")
        vals = _floats(path, tok[1:9], f"image {tok[0]}")
        ids.append(int(tok[0]))
        qs.append(vals[:4])
        ts.append(vals[4:7])
        cams.append(int(vals[7]))
        names.append(" ".join(tok[9:]))
        i += 2  # skip the 2-D points line
    return ids, names, cams, np.asarray(qs, np.float64).reshape(-1, 4), np.asarray(ts, np.float64).reshape(-1, 3)


def _read_points_txt(path: Path) -> tuple[np.ndarray, np.ndarray]:
    rows = [_floats(path, tok[:7], f"point {tok[0]}") for tok in _text_lines(path)]
    arr = np.asarray(rows, np.float64).reshape(-1, 7)
    return arr[:, 1:4], arr[:, 4:7].astype(np.uint8)


def read_colmap_model(sparse_dir: str | Path) -> ColmapModel:
    """Read ``sparse_dir/{cameras,images,points3D}.{bin,txt}`` (binary wins when both exist).

    ``points3D`` is optional (an empty point set when absent); cameras and images are required.

    Raises:
        SceneFormatError: a missing or malformed file, a non-finite pose, an image whose camera id
            is not in ``cameras``; the message names the file.
    """
    root = Path(sparse_dir)
    ext = ".bin" if (root / "cameras.bin").is_file() and (root / "images.bin").is_file() else ".txt"
    cam_path, img_path, pts_path = (root / f"{n}{ext}" for n in ("cameras", "images", "points3D"))
    for p in (cam_path, img_path):
        if not p.is_file():
            raise SceneFormatError(f"{p}: file not found (a COLMAP model needs cameras and images, .bin or .txt)")
    binary = ext == ".bin"
    cams = (_read_cameras_bin if binary else _read_cameras_txt)(cam_path)
    ids, names, cam_ids, q, t = (_read_images_bin if binary else _read_images_txt)(img_path)
    if not ids:
        raise SceneFormatError(f"{img_path}: no registered images")
    if not (np.isfinite(q).all() and np.isfinite(t).all()) or (np.linalg.norm(q, axis=1) == 0).any():
        bad = int(np.nonzero(~np.isfinite(np.c_[q, t]).all(1) | (np.linalg.norm(q, axis=1) == 0))[0][0])
        raise SceneFormatError(f"{img_path}: image {ids[bad]} ({names[bad]!r}): non-finite or zero qvec/tvec")
    for iid, cid in zip(ids, cam_ids):
        if cid not in cams:
            raise SceneFormatError(f"{img_path}: image {iid} refers to camera_id {cid}, not in {cam_path.name}")
    files = [cam_path, img_path]
    if pts_path.is_file():
        pts, rgb = (_read_points_bin if binary else _read_points_txt)(pts_path)
        if not np.isfinite(pts).all():
            raise SceneFormatError(f"{pts_path}: non-finite point coordinates")
        files.append(pts_path)
    else:
        pts, rgb = np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
    return ColmapModel(cams, ids, names, cam_ids, q, t, pts, rgb, files)
