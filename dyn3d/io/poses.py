"""Pose files: dyn3d's per-video ``video_<traj>.json`` and nerfstudio's ``camera_path.json``.

The one reader and writer of both formats, on plain float64 numpy arrays (no torch here). They check
the file layout (fields, shapes, finite numbers) and name the file and field in every error; whether
the matrices are rigid poses is :func:`dyn3d.geometry.validate_poses`'s job, so the user-facing
functions are :func:`dyn3d.geometry.save_poses_json` / :func:`~dyn3d.geometry.load_poses_json` /
:func:`~dyn3d.geometry.save_camera_path` / :func:`~dyn3d.geometry.load_camera_path`, which validate
(and, for nerfstudio, switch between OpenCV and OpenGL camera axes) around these.

Files are written atomically (:func:`dyn3d.io.atomic.atomic_write_text`) as ``json.dumps(obj,
indent=1)`` plus a newline, with Python's shortest round-trip float repr, so reading back gives
bit-identical float64 poses.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from dyn3d.io.atomic import atomic_write_text
from dyn3d.spec import VIDEO_FPS, check_fps

__all__ = ["write_poses_json", "read_poses_json", "write_camera_path", "read_camera_path"]


def _write_json(path: str | os.PathLike, obj: Any) -> None:
    # Not json_text(): pose files have always been written with json.dumps's defaults (ASCII
    # escapes), and their bytes must not change.
    atomic_write_text(path, json.dumps(obj, indent=1) + "\n")


def number_array(value: Any, name: str) -> np.ndarray:
    """``value`` (nested lists of numbers) as float64; strings, booleans, ragged lists raise.

    ``np.asarray(["1"], dtype=float)`` silently parses strings; a pose file with strings where
    numbers belong is malformed, and the ValueError says so, naming ``name``.

    Example:
        >>> number_array([[1, 2]], "t").tolist()
        [[1.0, 2.0]]
        >>> number_array([["1", 2]], "t")
        Traceback (most recent call last):
        ...
        ValueError: t: expected numbers, got [['1', 2]]
    """
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):
        raw = None
    if raw is None or raw.dtype.kind not in "iuf":
        text = repr(value)
        raise ValueError(f"{name}: expected numbers, got {text[:80] + '...' if len(text) > 80 else text}")
    return raw.astype(np.float64)


def _matrices(c2w: Any, name: str) -> np.ndarray:
    if isinstance(c2w, np.ndarray | list | tuple):
        C = number_array(c2w, name)
    else:
        try:  # a torch tensor or another array-like
            C = np.asarray(c2w, dtype=np.float64)
        except Exception as exc:  # noqa: BLE001 - re-raised as the documented error type
            raise ValueError(f"{name}: not a numeric array: {exc}") from exc
    if C.ndim < 2 or C.shape[-2:] != (4, 4):
        raise ValueError(f"{name}: expected shape [N, 4, 4], got {C.shape}")
    if not np.isfinite(C).all():
        raise ValueError(f"{name}: contains NaN or Inf")
    return C.reshape(-1, 4, 4)


def _transform_3x4(transform: Any) -> np.ndarray:
    """A nerfstudio dataparser transform (3×4 or 4×4) as ``[3, 4]``; identity if None."""
    if transform is None:
        return np.concatenate([np.eye(3), np.zeros((3, 1))], 1)
    if isinstance(transform, np.ndarray | list | tuple):
        T = number_array(transform, "transform")
    else:
        try:
            T = np.asarray(transform, dtype=np.float64)
        except Exception as exc:  # noqa: BLE001
            raise ValueError(f"transform: not a numeric array: {exc}") from exc
    if T.shape == (4, 4):
        T = T[:3]
    if T.shape != (3, 4):
        raise ValueError(f"transform: expected a 3x4 (or 4x4) matrix, got shape {T.shape}")
    if not np.isfinite(T).all():
        raise ValueError("transform: contains NaN or Inf")
    return T


def _read_json(p: Path, what: str) -> Any:
    try:
        return json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{p}: cannot read {what}: {exc}") from exc


# ------------------------------------------------------------------------------ video_<traj>.json


def write_poses_json(
    path: str | os.PathLike,
    c2w: Any,
    *,
    fps: float = VIDEO_FPS,
    width: int | None = None,
    height: int | None = None,
    intrinsics: Mapping[str, float] | None = None,
    trajectory_type: str | None = None,
    generator: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Write the per-video pose file ``video_<traj>.json`` (spec geometry.md §5.6, decision D9).

    The authors' layout — top-level ``frames``, each ``{"camera_to_world": 4×4 nested list}``, pose
    ``i`` ↔ video frame ``i`` — plus dyn3d's fields: ``frame: "scannetpp_world"``,
    ``camera_axes: "opencv"``, ``units: "m"``, ``fps``, ``width``, ``height``,
    ``intrinsics {fx, fy, cx, cy}``, ``trajectory_type``, ``generator``, then ``extra``.

    Args:
        path: output file.
        c2w: camera-to-world OpenCV poses ``[N, 4, 4]`` (not checked for rigidity here).

    Returns:
        the written dict.

    Raises:
        ValueError: a wrong shape, NaN, missing intrinsics, or an ``extra`` field that would
            overwrite a standard one.

    Example:
        >>> import tempfile, os
        >>> f = os.path.join(tempfile.mkdtemp(), "video_x.json")
        >>> write_poses_json(f, np.eye(4)[None], trajectory_type="x")["camera_axes"]
        'opencv'
        >>> read_poses_json(f)["c2w"].shape
        (1, 4, 4)
    """
    C = _matrices(c2w, "c2w")
    obj: dict[str, Any] = {"frames": [{"camera_to_world": m.tolist()} for m in C]}
    obj.update({"frame": "scannetpp_world", "camera_axes": "opencv", "units": "m", "fps": float(fps)})
    if width is not None:
        obj["width"] = int(width)
    if height is not None:
        obj["height"] = int(height)
    if intrinsics is not None:
        missing = {"fx", "fy", "cx", "cy"} - set(intrinsics)
        if missing:
            raise ValueError(f"intrinsics: missing {sorted(missing)}")
        obj["intrinsics"] = {k: float(intrinsics[k]) for k in ("fx", "fy", "cx", "cy")}
    if trajectory_type is not None:
        obj["trajectory_type"] = str(trajectory_type)
    if generator is not None:
        obj["generator"] = dict(generator)
    if extra:
        for k, v in extra.items():
            if k in obj:
                raise ValueError(f"extra field {k!r} would overwrite a standard field")
            obj[k] = v
    _write_json(path, obj)
    return obj


def read_poses_json(path: str | os.PathLike) -> dict[str, Any]:
    """Read a ``video_<traj>.json`` pose file (the authors' or dyn3d's, spec §5.6).

    Returns:
        the file's dict with ``"c2w"`` added: ``[N, 4, 4]`` float64 array (layout checked only).

    Raises:
        ValueError: naming the file and the offending field / frame.
    """
    p = Path(path)
    data = _read_json(p, "pose file")
    if not isinstance(data, dict):
        raise ValueError(f"{p}: the top level must be a JSON object, got {type(data).__name__}")
    frames = data.get("frames")
    if not isinstance(frames, list):
        raise ValueError(f"{p}: missing list field 'frames'")
    mats = []
    for i, f in enumerate(frames):
        m = f.get("camera_to_world") if isinstance(f, dict) else None
        a = number_array(m, f"{p}: frames[{i}].camera_to_world") if m is not None else None
        if a is None or a.shape != (4, 4):
            raise ValueError(f"{p}: frames[{i}].camera_to_world must be a 4x4 nested list")
        mats.append(a)
    out = dict(data)
    out["c2w"] = np.stack(mats) if mats else np.zeros((0, 4, 4), dtype=np.float64)
    return out


# ------------------------------------------------------------------------------ camera_path.json


def write_camera_path(
    path: str | os.PathLike,
    c2w_gl: Any,
    *,
    width: int,
    height: int,
    fy: float | None = None,
    fov_deg: float | None = None,
    fps: float = VIDEO_FPS,
    transform: Any = None,
    scale: float = 1.0,
) -> dict[str, Any]:
    """Write a nerfstudio ``camera_path.json`` (for ``ns-render camera-path``).

    ``c2w_gl`` are world camera-to-world poses in **OpenGL** camera axes (nerfstudio's). Each moves
    into the trained model's normalised frame: ``c2w_ns[:3, :4] = transform @ c2w_gl``,
    ``c2w_ns[:3, 3] *= scale`` (the ``transform`` and ``scale`` of ``dataparser_transforms.json``),
    flattened row-major. The format has a single vertical ``fov`` and a centred principal point.

    Args:
        path: output file.
        c2w_gl: ``[N, 4, 4]``.
        width, height: render size (pixels).
        fy: vertical focal length (pixels); or give ``fov_deg`` (vertical field of view) directly.
        fps: frame rate; ``seconds = N / fps``.
        transform: 3×4 (or 4×4) dataparser transform; identity if None.
        scale: dataparser scale.

    Returns:
        the written dict.
    """
    C = _matrices(c2w_gl, "c2w")
    if (fy is None) == (fov_deg is None):
        raise ValueError("give exactly one of fy (pixels) and fov_deg (vertical, degrees)")
    if width <= 0 or height <= 0:
        raise ValueError(f"width and height must be positive, got {width}, {height}")
    if fov_deg is None:
        if fy <= 0:  # type: ignore[operator]
            raise ValueError(f"fy must be positive, got {fy}")
        fov_deg = math.degrees(2.0 * math.atan((height / 2.0) / fy))  # type: ignore[operator]
    if not 0 < fov_deg < 180:
        raise ValueError(f"fov_deg must be in (0, 180), got {fov_deg}")
    T = _transform_3x4(transform)
    ns = np.einsum("ij,njk->nik", T, C)  # [N, 3, 4]
    ns[:, :, 3] *= scale
    frames = []
    for m in ns:
        full = np.concatenate([m, [[0.0, 0.0, 0.0, 1.0]]], 0)
        frames.append({"camera_to_world": full.reshape(-1).tolist(), "fov": float(fov_deg),
                       "aspect": width / height})  # fmt: skip
    obj = {
        "camera_type": "perspective",
        "render_height": int(height),
        "render_width": int(width),
        "seconds": len(C) / float(fps),
        "fps": float(fps),
        "camera_path": frames,
    }
    _write_json(path, obj)
    return obj


#: The ``camera_type`` values of a nerfstudio camera path that dyn3d renders (a pinhole camera).
PINHOLE_CAMERA_TYPES = ("perspective", "pinhole")


def _is_number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _number(
    p: Path, field: str, value: Any, *, integer: bool = False, low: float | None = None,
    high: float | None = None, low_inclusive: bool = False,
) -> float:
    """``value`` as a finite number in range, else a ValueError naming the file, field and value."""
    kind = "an integer" if integer else "a number"
    if not _is_number(value) or (integer and float(value) != int(value)):
        raise ValueError(f"{p}: field {field!r} = {value!r}: expected {kind}")
    v = float(value)
    if low is not None and (v < low or (v == low and not low_inclusive)):
        raise ValueError(f"{p}: field {field!r} = {value!r}: must be {'>=' if low_inclusive else '>'} {low:g}")
    if high is not None and v >= high:
        raise ValueError(f"{p}: field {field!r} = {value!r}: must be < {high:g}")
    return int(v) if integer else v


def read_camera_path(path: str | os.PathLike, *, transform: Any = None, scale: float = 1.0) -> dict[str, Any]:
    """Read a nerfstudio ``camera_path.json`` (inverse of :func:`write_camera_path`).

    Args:
        path: the file.
        transform, scale: the dataparser normalisation to undo (identity / 1 if the file's poses
            are already in the world frame).

    Returns:
        ``{"c2w_gl": [N, 4, 4] float64 array (world, OpenGL axes), "fov_deg": [N], "aspect": [N]
        (float64 arrays; a frame without ``fov`` takes ``default_fov``, else NaN), "width", "height",
        "seconds", "fps", "camera_type"}``.

    Raises:
        ValueError: naming the file and the missing / malformed field: a top level that is not an
            object, strings or booleans where numbers belong, ``render_width`` / ``render_height``
            not positive integers, ``fps`` <= 0, ``seconds`` < 0 (or 0 without ``fps``), a ``fov``
            outside (0, 180) degrees, or a ``camera_type`` other than pinhole ("perspective").
    """
    p = Path(path)
    data = _read_json(p, "camera path")
    if not isinstance(data, dict):
        raise ValueError(f"{p}: the top level must be a JSON object, got {type(data).__name__}")
    for key in ("camera_path", "render_height", "render_width", "seconds"):
        if key not in data:
            raise ValueError(f"{p}: missing field {key!r}")
    camera_type = data.get("camera_type", "perspective")
    if camera_type not in PINHOLE_CAMERA_TYPES:
        # fisheye / equirectangular were rendered as pinhole without a word; refuse until
        # dyn3d's rasterizer implements them.
        raise ValueError(
            f"{p}: field 'camera_type' = {camera_type!r}: only a pinhole camera "
            f"({' or '.join(repr(t) for t in PINHOLE_CAMERA_TYPES)}) is implemented"
        )
    width = _number(p, "render_width", data["render_width"], integer=True, low=0)
    height = _number(p, "render_height", data["render_height"], integer=True, low=0)
    seconds = _number(p, "seconds", data["seconds"], low=0, low_inclusive=True)
    fps = data.get("fps")
    if fps is not None:
        fps = check_fps(fps, f"{p}: field 'fps'")
    frames = data["camera_path"]
    if not isinstance(frames, list) or not frames:
        raise ValueError(f"{p}: field 'camera_path' must be a non-empty list")
    if fps is None and seconds == 0:
        raise ValueError(f"{p}: field 'seconds' = 0 and no 'fps': the frame rate is undefined")
    default_fov = data.get("default_fov")
    if default_fov is not None:
        default_fov = _number(p, "default_fov", default_fov, low=0, high=180)
    mats, fovs, aspects = [], [], []
    for i, f in enumerate(frames):
        if not isinstance(f, dict):
            raise ValueError(f"{p}: camera_path[{i}] must be an object, got {type(f).__name__}")
        m = f.get("camera_to_world")
        if not isinstance(m, list) or len(m) != 16 or not all(_is_number(x) for x in m):
            raise ValueError(f"{p}: camera_path[{i}].camera_to_world must be 16 numbers, got {m!r}")
        mats.append(np.asarray(m, dtype=np.float64).reshape(4, 4))
        fov = f.get("fov", default_fov)
        fovs.append(float("nan") if fov is None else _number(p, f"camera_path[{i}].fov", fov, low=0, high=180))
        aspect = f.get("aspect")
        aspects.append(width / height if aspect is None else _number(p, f"camera_path[{i}].aspect", aspect, low=0))
    ns = np.stack(mats)
    T = _transform_3x4(transform)
    A, b = T[:, :3], T[:, 3]
    A_inv = np.linalg.inv(A)
    gl = np.zeros((len(ns), 4, 4))
    gl[:, :3, :3] = np.einsum("ij,njk->nik", A_inv, ns[:, :3, :3])
    gl[:, :3, 3] = np.einsum("ij,nj->ni", A_inv, ns[:, :3, 3] / scale - b)
    gl[:, 3, 3] = 1.0
    fps = data.get("fps")
    return {
        "c2w_gl": gl,
        "fov_deg": np.asarray(fovs, dtype=np.float64),
        "aspect": np.asarray(aspects, dtype=np.float64),
        "width": int(width),
        "height": int(height),
        "seconds": seconds,
        "fps": fps if fps is not None else len(frames) / seconds,
        "camera_type": camera_type,
    }
