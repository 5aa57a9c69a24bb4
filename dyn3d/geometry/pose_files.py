"""Pose files with validated poses: thin wrappers of the formats in :mod:`dyn3d.io.poses`.

The file layouts live in :mod:`dyn3d.io.poses` (the io layer, below geometry). What is added here
needs geometry, which io may not import: every pose written or read is checked with
:func:`~dyn3d.geometry.se3.validate_poses` (rigid, finite, ``det R = +1``), and nerfstudio's camera
paths are converted between OpenCV and OpenGL camera axes (:func:`~dyn3d.geometry.se3.opencv_to_opengl`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from dyn3d.io.poses import read_camera_path, read_poses_json, write_camera_path, write_poses_json
from dyn3d.spec import VIDEO_FPS

from .se3 import as_array, opencv_to_opengl, opengl_to_opencv, validate_poses

__all__ = ["save_poses_json", "load_poses_json", "save_camera_path", "load_camera_path"]


def _checked(c2w: Any) -> torch.Tensor:
    C = torch.from_numpy(as_array(c2w, "c2w", (4, 4)).reshape(-1, 4, 4))
    return validate_poses(C, name="c2w")


def save_poses_json(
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
    """Validate ``c2w [N, 4, 4]`` and write the per-video pose file ``video_<traj>.json``.

    The layout and arguments are :func:`dyn3d.io.poses.write_poses_json`'s (spec geometry.md §5.6,
    decision D9); floats round-trip bit-exactly, the file is written atomically.

    Example:
        >>> import tempfile, os
        >>> from dyn3d.geometry import rotation_in_place
        >>> c2w = rotation_in_place([0.0, 0.0, 1.0], num_frames=5)
        >>> f = os.path.join(tempfile.mkdtemp(), "video_rotation.json")
        >>> _ = save_poses_json(f, c2w, trajectory_type="rotation")
        >>> bool(torch.equal(load_poses_json(f)["c2w"], c2w))
        True
    """
    C = _checked(c2w)
    return write_poses_json(path, C.numpy(), fps=fps, width=width, height=height, intrinsics=intrinsics,
                            trajectory_type=trajectory_type, generator=generator, extra=extra)  # fmt: skip


def load_poses_json(path: str | os.PathLike) -> dict[str, Any]:
    """Read a ``video_<traj>.json`` pose file (:func:`dyn3d.io.poses.read_poses_json`) and validate it.

    Returns:
        the file's dict with ``"c2w"`` added: ``[N, 4, 4]`` float64 tensor.

    Raises:
        ValueError: naming the file and the offending field / frame.
    """
    out = read_poses_json(path)
    out["c2w"] = validate_poses(torch.from_numpy(out["c2w"]), name=f"{Path(path)}: frames")
    return out


def save_camera_path(
    path: str | os.PathLike,
    c2w: Any,
    *,
    width: int,
    height: int,
    fy: float | None = None,
    fov_deg: float | None = None,
    fps: float = VIDEO_FPS,
    transform: Any = None,
    scale: float = 1.0,
) -> dict[str, Any]:
    """Write a nerfstudio ``camera_path.json`` (for ``ns-render camera-path``) from dyn3d poses.

    Each pose (world, OpenCV c2w) becomes ``c2w_gl = c2w·F``, then moves into the trained model's
    normalised frame (:func:`dyn3d.io.poses.write_camera_path`: ``transform``, ``scale`` of
    ``dataparser_transforms.json``). The format has a single vertical ``fov`` and a centred
    principal point, so ``fx ≠ fy`` or an off-centre ``cx, cy`` cannot be expressed: this export is
    for viewing in nerfstudio.

    Args:
        path: output file.
        c2w: ``[N, 4, 4]``.
        width, height: render size (pixels).
        fy: vertical focal length (pixels); or give ``fov_deg`` (vertical field of view) directly.
        fps: frame rate; ``seconds = N / fps``.
        transform: 3×4 (or 4×4) dataparser transform; identity if None.
        scale: dataparser scale.

    Returns:
        the written dict.
    """
    gl = opencv_to_opengl(_checked(c2w)).numpy()
    return write_camera_path(path, gl, width=width, height=height, fy=fy, fov_deg=fov_deg, fps=fps,
                             transform=transform, scale=scale)  # fmt: skip


def load_camera_path(path: str | os.PathLike, *, transform: Any = None, scale: float = 1.0) -> dict[str, Any]:
    """Read a nerfstudio ``camera_path.json`` back into dyn3d poses (inverse of :func:`save_camera_path`).

    Args:
        path: the file.
        transform, scale: the dataparser normalisation to undo (identity / 1 if the file's poses
            are already in the world frame).

    Returns:
        ``{"c2w": [N, 4, 4] float64 tensor (world, OpenCV), "fov_deg": [N] tensor, "aspect": [N],
        "width", "height", "seconds", "fps", "camera_type"}``.

    Raises:
        ValueError: naming the file and the missing / malformed field.
    """
    raw = read_camera_path(path, transform=transform, scale=scale)
    c2w = opengl_to_opencv(torch.from_numpy(raw.pop("c2w_gl")))
    validate_poses(c2w, name=f"{Path(path)}: camera_path")
    return {
        "c2w": c2w,
        "fov_deg": torch.from_numpy(raw.pop("fov_deg")),
        "aspect": torch.from_numpy(raw.pop("aspect")),
        **raw,
    }
