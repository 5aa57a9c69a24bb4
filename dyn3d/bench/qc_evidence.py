"""The raw inputs of quality control: oriented boxes and one video's poses, camera and depth.

Part of the independent QC path of :mod:`dyn3d.bench.qc`: it reads the ``video_<trajectory>.json``
pose file and ``segments_anno.json`` with its own readers (``normalizedAxes`` row-wise → rotation
``reshape(3, 3).T``), never the per-video metadata, and recomputes the camera statistics with
scipy's geodesic angles. :mod:`dyn3d.bench.qc_answers` derives the answers from it.

Example:
    >>> import numpy as np
    >>> c2w = np.tile(np.eye(4), (3, 1, 1)); c2w[:, 0, 3] = [0.0, 1.0, 2.0]
    >>> VideoEvidence(c2w, 30.0, 8, 8, 4.0, 4.0, 4.0, 4.0, []).stats()["displacement_distance"]
    2.0
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from dyn3d.spec import MOTION_TRUTH_DECIMALS

__all__ = ["Box", "VideoEvidence", "load_boxes"]


@dataclass(frozen=True)
class Box:
    """An oriented box read from ``segments_anno.json``: rotation has the box axes as columns."""

    object_id: Any
    label: str
    centroid: np.ndarray
    rotation: np.ndarray
    lengths: np.ndarray

    def corners(self) -> np.ndarray:
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
        return self.centroid + (signs * (self.lengths / 2.0)) @ self.rotation.T

    def closest_distance(self, p: np.ndarray) -> float:
        local = self.rotation.T @ (p - self.centroid)
        half = self.lengths / 2.0
        outside = np.maximum(np.abs(local) - half, 0.0)
        return float(np.sqrt(np.sum(outside**2)))


def load_boxes(segments_anno: str | Path) -> list[Box]:
    """Every segGroup's box of a ``segments_anno.json`` (own reader; no filtering of labels)."""
    path = Path(segments_anno)
    with path.open("r", encoding="utf-8") as fh:
        data = json.load(fh)
    groups = data.get("segGroups") if isinstance(data, dict) else None
    if not isinstance(groups, list):
        raise ValueError(f"{path}: field 'segGroups' missing or not a list")
    out = []
    for g in groups:
        obb = g.get("obb") if isinstance(g, dict) else None
        if not isinstance(obb, dict):
            continue
        try:
            axes = np.asarray(obb["normalizedAxes"], dtype=np.float64).reshape(3, 3).T
            box = Box(g.get("objectId", g.get("id")), str(g.get("label", "")).strip(),
                      np.asarray(obb["centroid"], dtype=np.float64).reshape(3), axes,
                      np.asarray(obb["axesLengths"], dtype=np.float64).reshape(3))
        except (KeyError, ValueError, TypeError):
            continue
        out.append(box)
    return out


@dataclass
class VideoEvidence:
    """The raw inputs of one video: poses of every frame, camera, boxes, optional depth maps.

    Attributes:
        c2w: ``[N, 4, 4]`` float64 camera-to-world poses (OpenCV axes, metric world).
        fps: frames per second.
        width, height: image size in pixels.
        fx, fy, cx, cy: pinhole intrinsics in pixels.
        boxes: the scene's boxes.
        depth_maps: keyframe index → ``[H, W]`` rendered expected depth (metres), for B16.
    """

    c2w: np.ndarray
    fps: float
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    boxes: list[Box]
    depth_maps: Mapping[int, np.ndarray] | None = None
    _by_id: dict[Any, Box] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self.c2w = np.asarray(self.c2w, dtype=np.float64)
        if self.c2w.ndim != 3 or self.c2w.shape[1:] != (4, 4) or len(self.c2w) == 0:
            raise ValueError(f"VideoEvidence.c2w: expected [N, 4, 4] with N >= 1, got {self.c2w.shape}")
        self._by_id = {b.object_id: b for b in self.boxes}

    @classmethod
    def from_files(
        cls, pose_json: str | Path, segments_anno: str | Path | None, depth_maps: Mapping[int, np.ndarray] | None = None
    ) -> VideoEvidence:
        """Read a ``video_<trajectory>.json`` pose file (geometry.md §5.6) and a ``segments_anno.json``
        (None: a scene without annotations, e.g. a capture; no boxes)."""
        path = Path(pose_json)
        with path.open("r", encoding="utf-8") as fh:
            data = json.load(fh)
        try:
            c2w = np.array([f["camera_to_world"] for f in data["frames"]], dtype=np.float64)
            intr = data["intrinsics"]
            return cls(c2w, float(data["fps"]), int(data["width"]), int(data["height"]), float(intr["fx"]),
                       float(intr["fy"]), float(intr["cx"]), float(intr["cy"]),
                       [] if segments_anno is None else load_boxes(segments_anno), depth_maps)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{path}: cannot read poses/intrinsics ({exc!r})") from exc

    # ---- raw geometry
    def box(self, object_id: Any) -> Box:
        if object_id not in self._by_id:
            raise KeyError(f"object id {object_id!r} not in segments_anno")
        return self._by_id[object_id]

    def cam(self, frame: int, p: np.ndarray) -> np.ndarray:
        """World points ``[..., 3]`` in the camera frame of ``frame``."""
        R = self.c2w[frame, :3, :3]
        t = self.c2w[frame, :3, 3]
        return (np.asarray(p) - t) @ R

    def pixel(self, frame: int, p: np.ndarray) -> tuple[int, int] | None:
        x, y, z = self.cam(frame, p)
        if not z > 0.05:
            return None
        u = self.fx * x / z + self.cx
        v = self.fy * y / z + self.cy
        if u < 0 or v < 0 or u >= self.width or v >= self.height:
            return None
        return int(math.floor(u)), int(math.floor(v))

    def in_view(self, frame: int, box: Box) -> bool:
        pc = self.cam(frame, box.corners())
        z = pc[:, 2]
        ok = z > 0.05
        zz = np.where(ok, z, 1.0)
        u = self.fx * pc[:, 0] / zz + self.cx
        v = self.fy * pc[:, 1] / zz + self.cy
        ok &= (u >= 0) & (u < self.width) & (v >= 0) & (v < self.height)
        return bool(ok.any())

    def stats(self) -> dict[str, float]:
        t = self.c2w[:, :3, 3]
        steps = np.linalg.norm(np.diff(t, axis=0), axis=1)
        L = float(steps.sum())
        rot = 0.0
        if len(self.c2w) > 1:
            rel = np.einsum("nji,njk->nik", self.c2w[:-1, :3, :3], self.c2w[1:, :3, :3])
            rot = float(np.degrees(Rotation.from_matrix(rel).magnitude()).sum())
        dur = len(self.c2w) / self.fps
        n = MOTION_TRUTH_DECIMALS
        return {
            "total_distance": round(L, n),
            "displacement_distance": round(float(np.linalg.norm(t[-1] - t[0])), n),
            "rotation_angle": round(rot, n),
            "average_speed": round(L / dur, n),
        }
