"""ScanNet++ capture: the DSLR intrinsics and the camera-to-world poses of ``transforms.json``."""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dyn3d.scenes.scannetpp.files import (
    TRANSFORMS_FILE,
    TRANSFORMS_UNDISTORTED_FILE,
    SceneFormatError,
    float_array,
)

__all__ = ["CaptureIntrinsics", "parse_frames", "parse_intrinsics", "transforms_paths"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class CaptureIntrinsics:
    """Pinhole intrinsics of the capture camera in pixels (undistorted when available)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    camera_model: str = "PINHOLE"
    source: str = ""

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the usual name of the matrix
        """``[3, 3]`` float64 intrinsic matrix."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    def scaled(self, width: int, height: int) -> CaptureIntrinsics:
        """The same camera resampled to ``width × height`` pixels (pixel-centre convention +0.5)."""
        sx, sy = width / self.width, height / self.height
        return CaptureIntrinsics(
            self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy, int(width), int(height),
            self.camera_model, self.source,
        )  # fmt: skip


def transforms_paths(root: Path) -> tuple[Path, Path]:
    """(poses file, intrinsics file): undistorted intrinsics win when that file exists."""
    poses = root / TRANSFORMS_FILE
    undist = root / TRANSFORMS_UNDISTORTED_FILE
    if not poses.is_file() and undist.is_file():
        poses = undist
    return poses, (undist if undist.is_file() else poses)


def parse_intrinsics(path: Path, data: Any) -> CaptureIntrinsics:
    """The pinhole intrinsics of a parsed ``transforms*.json`` (``data``) read from ``path``.

    Raises:
        SceneFormatError: ``fl_x``, ``fl_y``, ``cx``, ``cy``, ``w`` or ``h`` missing or not positive.
    """
    if not isinstance(data, dict):
        raise SceneFormatError(f"{path}: top level must be an object, got {type(data).__name__}")
    vals: dict[str, float] = {}
    for name in ("fl_x", "fl_y", "cx", "cy", "w", "h"):
        v = data.get(name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise SceneFormatError(f"{path}: field '{name}' must be a positive number, got {v!r}")
        vals[name] = float(v)
    for name in ("w", "h"):
        if not vals[name].is_integer():
            raise SceneFormatError(f"{path}: field '{name}' must be an integer, got {data[name]!r}")
    model = str(data.get("camera_model", "PINHOLE"))
    dist = [float(data.get(k, 0.0) or 0.0) for k in ("k1", "k2", "k3", "k4", "p1", "p2")]
    if model != "PINHOLE" and any(abs(d) > 0 for d in dist):
        logger.warning(
            "%s: camera_model %s with distortion %s; dyn3d renders pinhole, use the toolkit's "
            "transforms_undistorted.json for exact intrinsics", path, model, dist,
        )  # fmt: skip
    return CaptureIntrinsics(
        vals["fl_x"], vals["fl_y"], vals["cx"], vals["cy"], int(vals["w"]), int(vals["h"]),
        model, str(path),
    )  # fmt: skip


def parse_frames(
    path: Path, data: Any, *, skipped: Counter, details: list[str], include_test_frames: bool
) -> tuple[np.ndarray, list[str]]:
    """``(c2w [M, 4, 4] float64 OpenCV, file_path of each)`` of the usable frames, in file order.

    ``is_bad`` frames are dropped and counted; a malformed frame is skipped, counted in
    ``skipped``, described in ``details`` and logged.

    Raises:
        SceneFormatError: ``frames`` is not a list, or no frame is usable.
    """
    import torch

    from dyn3d.geometry import opengl_to_opencv, validate_poses

    if not isinstance(data, dict) or not isinstance(data.get("frames"), list):
        got = data.get("frames") if isinstance(data, dict) else data
        raise SceneFormatError(f"{path}: field 'frames' must be a list, got {type(got).__name__}")
    entries = [("frames", i, f) for i, f in enumerate(data["frames"])]
    if include_test_frames:
        extra = data.get("test_frames", [])
        if not isinstance(extra, list):
            raise SceneFormatError(f"{path}: field 'test_frames' must be a list")
        entries += [("test_frames", i, f) for i, f in enumerate(extra)]

    def skip(reason: str, where: str) -> None:
        skipped[reason] += 1
        line = f"{path}: {where}: skipped ({reason})"
        details.append(line)
        logger.warning(line)

    mats, names = [], []
    for key, i, frame in entries:
        where = f"{key}[{i}]"
        if not isinstance(frame, dict):
            skip("malformed frame", f"{where} is {type(frame).__name__}")
            continue
        if frame.get("is_bad", False) is True:
            skipped["is_bad frame"] += 1
            continue
        arr = float_array(frame.get("transform_matrix"), 16)
        if arr is None:  # nerfstudio also accepts 3×4 (the bottom row implied)
            arr = float_array(frame.get("transform_matrix"), 12)
            arr = None if arr is None else np.concatenate([arr, [0.0, 0.0, 0.0, 1.0]])
        if arr is None:
            skip("bad transform_matrix", f"{where}.transform_matrix={frame.get('transform_matrix')!r}")
            continue
        mat = torch.as_tensor(arr.reshape(4, 4), dtype=torch.float64)
        try:
            validate_poses(mat, name="transform_matrix")
        except ValueError as exc:
            skip("bad transform_matrix", f"{where}.{exc}")
            continue
        mats.append(opengl_to_opencv(mat).numpy())
        names.append(str(frame.get("file_path", f"{key}_{i}")))
    if not mats:
        raise SceneFormatError(f"{path}: no usable frames (all missing, malformed or is_bad)")
    return np.stack(mats).astype(np.float64), names
