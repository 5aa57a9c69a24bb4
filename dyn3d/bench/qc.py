"""Quality control: recompute every answer from the raw poses and boxes (benchmark.md §11).

(About 600 lines: QC is one independent recomputation of every type, kept in one file so that a
reader can check it against the generators side by side without it importing any of them.)

This module is deliberately a **second code path**. It never reads the per-video metadata and never
calls the generators' helpers: it reads the camera-to-world poses of every rendered frame (the
``video_<trajectory>.json`` pose file), the oriented boxes of ``segments_anno.json`` (``normalizedAxes``
row-wise → rotation ``reshape(3, 3).T``), optionally the rendered expected-depth maps of the
keyframes (for B16), and the question rows. From those alone it recomputes the camera statistics
(scipy rotations for the geodesic angles), visibility by the 8-corner rule, camera-frame positions,
closest-point distances, directions, counts and sizes, derives the expected answer text of every
question, and checks that the option under ``correct_answer`` carries it — plus the structural rules
(four distinct options — three or two for the 3- and 2-way direction tasks D3 / D2 — the answer present exactly once, ``motion_truth`` and the Δd bucket
consistent with the poses, the ambiguity margins). Shared with the generators are only the spec's
vocabulary: the constants of :mod:`dyn3d.spec` (bin thresholds, class edges, Δd buckets, letters,
direction names), the option texts of the binned types and the generation margins.

:func:`verify_questions` returns a :class:`QCReport`; :func:`check_questions` raises
:class:`QCError` naming every failing question id, and marks passing rows
``qc = {"recomputed": true, "validation_passed": true}``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from dyn3d.bench.questions.base import GenerationConfig
from dyn3d.bench.questions.bins import BINS
from dyn3d.spec import (
    ANSWER_LETTERS,
    BACKGROUND_ALPHA,
    DELTA_D_BUCKETS,
    DELTA_D_EDGES,
    DIRECTION_3WAY_BACK_DEG,
    DIRECTIONS_2,
    DIRECTIONS_3,
    DIRECTIONS_4,
    DIRECTIONS_8,
    LOOP_MIN_LENGTH_M,
    LOOP_RATIO,
    MIN_ROTATION_DEG,
    MIN_TRANSLATION_M,
    MOTION_TRUTH_DECIMALS,
    ROTATION_ANGLE_BINS,
    ROTATION_BIN_MARGIN_DEG,
    ROUTE_TURN_EDGES_DEG,
    ROUTE_TURNS,
    SECTOR_WIDTH_DEG,
    STRAIGHT_RATIO,
)

__all__ = [
    "Box", "QCError", "QCReport", "VideoEvidence", "check_questions", "load_boxes", "rotation_video_problems",
    "verify_questions", "render_failure", "render_problems",
]

# QC cuts sectors by searchsorted on explicit edges (-157.5, ..., 157.5), not by the generators'
# floor formula, so a mistake in either shows up as a disagreement
_SECTOR_EDGES = SECTOR_WIDTH_DEG * (np.arange(8, dtype=np.float64) - 3.5)
# names of the 9 intervals cut by _SECTOR_EDGES, from -180 upward: Rear, Rear-Left, ..., Rear-Right, Rear
_SECTOR_BY_INTERVAL = tuple(DIRECTIONS_8[(i + 4) % 8] for i in range(9))
# quadrant names by DIRECTIONS_4 index: FR [0, 90), RR [90, 180], RL (-180, -90), FL [-90, 0)
_FR, _RR, _RL, _FL = DIRECTIONS_4
_DD_EDGES = np.asarray(DELTA_D_EDGES, dtype=np.float64)
_TREND_OPTIONS = ("closer", "farther", "about the same", "first closer, then farther")


class QCError(ValueError):
    """Recomputation disagreed with generated questions; the message lists their ids and reasons."""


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
        cls, pose_json: str | Path, segments_anno: str | Path, depth_maps: Mapping[int, np.ndarray] | None = None
    ) -> VideoEvidence:
        """Read a ``video_<trajectory>.json`` pose file (geometry.md §5.6) and a ``segments_anno.json``."""
        path = Path(pose_json)
        with path.open("r", encoding="utf-8") as fh:
            data = json.load(fh)
        try:
            c2w = np.array([f["camera_to_world"] for f in data["frames"]], dtype=np.float64)
            intr = data["intrinsics"]
            return cls(c2w, float(data["fps"]), int(data["width"]), int(data["height"]), float(intr["fx"]),
                       float(intr["fy"]), float(intr["cx"]), float(intr["cy"]), load_boxes(segments_anno), depth_maps)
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


def _sector(phi: float) -> str:
    return _SECTOR_BY_INTERVAL[int(np.searchsorted(_SECTOR_EDGES, phi, side="right"))]


def _quadrant(phi: float) -> str:
    if phi < -90.0:
        return _RL
    if phi < 0.0:
        return _FL
    if phi < 90.0:
        return _FR
    return _RR


def _edge_gap(phi: float, mode: str) -> float:
    edges = list(_SECTOR_EDGES) if mode == "8" else [-180.0, -90.0, 0.0, 90.0, 180.0]
    return float(min(abs(phi - e) for e in edges))


def _direction(v_right: float, v_forward: float, mode: str, cfg: GenerationConfig) -> tuple[str | None, str]:
    if math.hypot(v_right, v_forward) < cfg.min_horizontal_m:
        return None, "horizontal distance below margin"
    phi = math.degrees(math.atan2(v_right, v_forward))
    if phi == -180.0:
        phi = 180.0
    if _edge_gap(phi, mode) < cfg.angle_margin_deg:
        return None, f"azimuth {phi:.3f} within margin of an edge"
    return (_sector(phi) if mode == "8" else _quadrant(phi)), ""


def _bin_text(quantity: str, value: float) -> str:
    b = BINS[quantity]
    return b.labels[int(np.searchsorted(np.asarray(b.thresholds), value, side="right"))]


@dataclass
class QCReport:
    """Outcome of :func:`verify_questions`: how many rows were checked and which failed why."""

    checked: int = 0
    failures: list[tuple[str, str]] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return not self.failures


def _option_text(row: Mapping[str, Any]) -> tuple[list[str], str]:
    opts = list(row.get("options") or [])
    # four options, except the 3- and 2-way direction tasks of Dyn-3D-Instruct
    n = _NUM_OPTIONS.get(str(row.get("type_id")), 4)
    letters = [o[:1] for o in opts]
    if letters != list(ANSWER_LETTERS[:n]) or any(o[1:3] != ". " for o in opts):
        raise AssertionError(f"options must be {n} lines 'A. …'..'{ANSWER_LETTERS[n - 1]}. …', got {opts!r}")
    texts = [o[3:] for o in opts]
    if len(set(texts)) != n:
        raise AssertionError(f"options are not distinct: {texts!r}")
    q = str(row.get("question", ""))
    if q.split("\n")[-n:] != opts:
        raise AssertionError(f"question text does not end with the {n} option lines")
    letter = str(row.get("correct_answer", ""))
    if letter not in ANSWER_LETTERS[:n] or len(letter) != 1:
        raise AssertionError(f"correct_answer {letter!r} is not a letter A-{ANSWER_LETTERS[n - 1]}")
    return texts, texts[ANSWER_LETTERS.index(letter)]


_NUM_OPTIONS = {"D3": 3, "D2": 2}


def _floor_turn(origin: np.ndarray, toward: np.ndarray, target: np.ndarray, cfg: GenerationConfig) -> float:
    """Clockwise angle (degrees, + = right) from the horizontal direction ``toward`` to
    ``target - origin``, both seen from ``origin`` (headings by atan2, not the generators' frame)."""
    v = target[:2] - origin[:2]
    if np.hypot(*toward) < cfg.min_horizontal_m or np.hypot(*v) < cfg.min_horizontal_m:
        raise AssertionError("objects too close horizontally")
    ang = math.atan2(toward[1], toward[0]) - math.atan2(v[1], v[0])
    return math.degrees((ang + math.pi) % (2 * math.pi) - math.pi)


def _relative_answer(t: str, phi: float, cfg: GenerationConfig) -> str:
    """D4 / D3 / D2 / RT answer at angle ``phi`` by explicit interval tests, with the margin check."""
    if t == "RT":
        lo, hi = ROUTE_TURN_EDGES_DEG
        edges = [lo, -lo, hi, -hi]
    elif t == "D3":
        edges = [0.0, DIRECTION_3WAY_BACK_DEG, -DIRECTION_3WAY_BACK_DEG]
    elif t == "D2":
        edges = [0.0, 180.0, -180.0]
    else:
        edges = [0.0, 90.0, -90.0, 180.0, -180.0]
    if min(abs(phi - e) for e in edges) < cfg.angle_margin_deg:
        raise AssertionError(f"angle {phi:.2f} within {cfg.angle_margin_deg} deg of an edge")
    if t == "RT":
        if abs(phi) < lo:
            return ROUTE_TURNS[0]
        if abs(phi) >= hi:
            return ROUTE_TURNS[3]
        return ROUTE_TURNS[2] if phi > 0 else ROUTE_TURNS[1]
    if t == "D2":
        return DIRECTIONS_2[1] if phi > 0 else DIRECTIONS_2[0]
    if t == "D3":
        if abs(phi) >= DIRECTION_3WAY_BACK_DEG:
            return DIRECTIONS_3[2]
        return DIRECTIONS_3[1] if phi > 0 else DIRECTIONS_3[0]
    return _quadrant(phi)


def _expected(row: Mapping[str, Any], ev: VideoEvidence, kf: list[int], cfg: GenerationConfig, st: dict) -> str:
    """The answer text that the raw evidence implies for ``row`` (raises AssertionError if invalid)."""
    t = row["type_id"]
    f = row.get("facts") or {}
    ids = list(f.get("object_ids") or [])
    refs = list(f.get("reference_object_ids") or [])
    traj = row.get("trajectory_name")
    centers = ev.c2w[:, :3, 3]
    if t in ("B1", "B4", "B5"):
        if t == "B4" and traj != "rotation":
            raise AssertionError("B4 outside a rotation video")
        if t == "B5" and traj != "translation":
            raise AssertionError("B5 outside a translation video")
        return _bin_text("displacement_distance", st["displacement_distance"])
    if t == "B3":
        return _bin_text("rotation_angle", st["rotation_angle"])
    if t == "B6":
        return _bin_text("average_speed", st["average_speed"])
    if t == "B19":
        return _bin_text("total_distance", st["total_distance"])
    if t == "B2":
        d = (centers[-1] - centers[0]) @ ev.c2w[kf[0], :3, :3]
        ans, why = _direction(float(d[0]), float(d[2]), f.get("direction_mode") or "8", cfg)
        if ans is None:
            raise AssertionError(why)
        return ans
    if t in ("B7", "B8", "B15"):
        frame = kf[0] if t in ("B7", "B15") else kf[-1]
        if f.get("keyframe_index") != frame:
            raise AssertionError(f"keyframe_index {f.get('keyframe_index')} is not frame {frame}")
        box = ev.box(ids[0])
        if t == "B15":
            if not ev.in_view(kf[-1], box) or ev.in_view(kf[0], box):
                raise AssertionError("B15 object must be visible in the last keyframe and not in the first")
        elif not ev.in_view(frame, box):
            raise AssertionError(f"object {ids[0]} not visible at frame {frame}")
        x, _, z = ev.cam(frame, box.centroid)
        ans, why = _direction(float(x), float(z), f.get("direction_mode") or "8", cfg)
        if ans is None:
            raise AssertionError(why)
        return ans
    if t == "B11":
        a, b = (ev.box(i).centroid[:2] for i in refs)
        c = ev.box(ids[0]).centroid[:2]
        ab, ac = b - a, c - a
        if np.hypot(*ab) < cfg.min_horizontal_m:
            raise AssertionError("reference objects too close horizontally")
        heading_y = math.atan2(ab[1], ab[0])
        heading_c = math.atan2(ac[1], ac[0])
        # clockwise angle from +Y to C = azimuth in the re-anchored frame
        phi_rad = (heading_y - heading_c + math.pi) % (2 * math.pi) - math.pi
        r = float(np.hypot(*ac))
        ans, why = _direction(r * math.sin(phi_rad), r * math.cos(phi_rad), f.get("direction_mode") or "8", cfg)
        if ans is None:
            raise AssertionError(why)
        return ans
    if t in ("D4", "D3", "D2", "RT"):
        a, b = (ev.box(i).centroid for i in refs)
        c = ev.box(ids[0]).centroid
        if t == "RT":  # at B, walking from A
            return _relative_answer(t, _floor_turn(b, b[:2] - a[:2], c, cfg), cfg)
        return _relative_answer(t, _floor_turn(a, b[:2] - a[:2], c, cfg), cfg)
    if t == "B9":
        box = ev.box(ids[0])
        ds = [float(np.linalg.norm(box.centroid - centers[i])) for i in kf]
        tau = cfg.trend_tau_m
        if min(ds[0], ds[-1]) - min(ds) >= tau:
            return _TREND_OPTIONS[3]
        delta = ds[-1] - ds[0]
        if delta < -tau:
            return _TREND_OPTIONS[0]
        if delta > tau:
            return _TREND_OPTIONS[1]
        if abs(delta) <= tau / 2:
            return _TREND_OPTIONS[2]
        raise AssertionError(f"B9 change {delta:.3f} m inside the ambiguous band")
    if t in ("B10", "B12", "B14"):
        boxes = [ev.box(i) for i in ids]
        if len(boxes) != 4:
            raise AssertionError("expected four candidate objects")
        if t == "B10":
            frame = int(f.get("keyframe_index"))
            if frame not in (kf[0], kf[-1]):
                raise AssertionError(f"B10 keyframe {frame} is neither the first nor the last keyframe")
            if not all(ev.in_view(frame, bx) for bx in boxes):
                raise AssertionError("B10 candidate not visible at the named keyframe")
            vals = [bx.closest_distance(centers[frame]) for bx in boxes]
            best = int(np.argmin(vals))
            gap = sorted(vals)[1] - vals[best]
            ok = gap >= cfg.distance_margin_m - 1e-9
        elif t == "B12":
            ref = ev.box(refs[0]).centroid
            vals = [float(np.linalg.norm(bx.centroid - ref)) for bx in boxes]
            best = int(np.argmin(vals))
            ok = sorted(vals)[1] - vals[best] >= cfg.distance_margin_m - 1e-9
        else:
            vals = [float(bx.lengths.max()) for bx in boxes]
            best = int(np.argmax(vals))
            ok = sorted(vals)[-2] * cfg.size_ratio <= vals[best] + 1e-9
        if not ok:
            raise AssertionError(f"winner margin not met: {vals}")
        return boxes[best].label
    if t == "B13":
        label = str((f.get("object_labels") or [""])[0]).lower()
        n = sum(
            1 for bx in ev.boxes
            if bx.label.lower() == label and 0.02 <= bx.lengths.min() and bx.lengths.max() <= 15.0
            and any(ev.in_view(i, bx) for i in kf)
        )
        return str(n)
    if t == "B16":
        frame = int(f.get("keyframe_index"))
        if ev.depth_maps is None or frame not in ev.depth_maps:
            raise AssertionError(f"no rendered depth map for frame {frame}")
        dm = ev.depth_maps[frame]
        unocc = []
        for i in ids:
            bx = ev.box(i)
            px = ev.pixel(frame, bx.centroid)
            if px is None:
                unocc.append(False)
                continue
            zc = float(ev.cam(frame, bx.centroid)[2])
            ed = float(dm[px[1], px[0]])
            gap = ed - (zc - cfg.occlusion_tolerance_m)
            if abs(gap) < cfg.occlusion_margin_m:
                raise AssertionError(f"object {i} within the occlusion margin")
            unocc.append(gap >= 0)
        if sum(unocc) != 1:
            raise AssertionError(f"expected exactly one unoccluded object, got {unocc}")
        return ev.box(ids[unocc.index(True)]).label
    if t == "B17":
        trans = st["total_distance"] >= MIN_TRANSLATION_M
        rot = st["rotation_angle"] >= MIN_ROTATION_DEG
        return {(True, True): "translation plus rotation", (True, False): "pure translation",
                (False, True): "pure rotation", (False, False): "nearly static"}[(trans, rot)]
    if t == "B18":
        L, D = st["total_distance"], st["displacement_distance"]
        if L < MIN_TRANSLATION_M:
            return "in place"
        if D / L >= STRAIGHT_RATIO:
            return "straight"
        if D / L < LOOP_RATIO and L >= LOOP_MIN_LENGTH_M:
            return "closed loop"
        return "curved"
    if t == "AO":
        boxes = [ev.box(i) for i in ids]
        first = []
        for bx in boxes:
            seen = [m for m, i in enumerate(kf) if ev.in_view(i, bx)]
            if not seen:
                raise AssertionError(f"object {bx.object_id} never visible in a keyframe")
            first.append(seen[0])
        if len(set(first)) != len(first):
            raise AssertionError("objects first appear in the same keyframe")
        return ", ".join(bx.label for _, bx in sorted(zip(first, boxes), key=lambda p: p[0]))
    raise AssertionError(f"unknown type {t!r}")


def rotation_video_problems(ev: VideoEvidence) -> list[str]:
    """What is wrong with an in-place rotation video's poses (empty list: nothing).

    Recomputed from the poses alone (scipy geodesic angles): the first and last views differ (by
    at least half the mean frame step; the old ``2π·i/(N−1)`` spacing repeated the first view), the
    accumulated rotation is 360° to within one frame step (the paper's "360° in-place rotation"),
    and it stays at least :data:`~dyn3d.spec.ROTATION_BIN_MARGIN_DEG` from every B3 / reward bin
    edge (:data:`~dyn3d.spec.ROTATION_ANGLE_BINS`), so the B3 answer cannot flip on rounding.

    Example:
        >>> import numpy as np
        >>> c2w = np.tile(np.eye(4), (4, 1, 1))
        >>> rotation_video_problems(VideoEvidence(c2w, 30.0, 8, 8, 4.0, 4.0, 4.0, 4.0, []))[0][:24]
        'first and last views are'
    """
    out: list[str] = []
    R = ev.c2w[:, :3, :3]
    if len(R) < 2:
        return ["a rotation video needs at least 2 frames"]
    steps = np.degrees(Rotation.from_matrix(np.einsum("nji,njk->nik", R[:-1], R[1:])).magnitude())
    total = float(steps.sum())
    step = float(steps.max())
    end_gap = float(np.degrees(Rotation.from_matrix(R[0].T @ R[-1]).magnitude()))
    if end_gap < 0.5 * float(steps.mean()) or end_gap < 1e-6:
        out.append(f"first and last views are the same ({end_gap:.4f}° apart; mean step {steps.mean():.4f}°)")
    if abs(total - 360.0) > step + 1e-9:
        out.append(f"accumulated rotation {total:.4f}° is not 360° to within one frame step ({step:.4f}°)")
    edge = min(ROTATION_ANGLE_BINS, key=lambda e: abs(total - e))
    if abs(total - edge) < ROTATION_BIN_MARGIN_DEG:
        out.append(f"accumulated rotation {total:.4f}° is within {ROTATION_BIN_MARGIN_DEG}° of the {edge}° bin edge")
    return out


def render_problems(
    frame_indices: Sequence[int], alpha_max: Sequence[float], finite: Sequence[bool],
    *, min_alpha: float = BACKGROUND_ALPHA,
) -> list[str]:
    """What is wrong with a video's rendered frames (empty list: nothing).

    A frame whose largest alpha is below ``min_alpha`` shows only background (the camera sees
    no Gaussian: a broken pose, scene or scale); a frame with NaN / Inf colour or depth is
    corrupt. Either would still produce questions with confident answers about frames that show
    nothing, so the build leaves the video out with these reasons (:func:`render_failure`) and
    builds the scene's other videos.

    Args:
        frame_indices: the video frame index of each rendered frame.
        alpha_max: per frame, the largest accumulated alpha over its pixels.
        finite: per frame, whether every colour and depth value is finite.

    Example:
        >>> render_problems([0, 5, 9], [0.9, 0.0, 0.5], [True, True, False])
        ['frame 5 is entirely background (max alpha 0 < 0.001)', 'frame 9 has non-finite colour or depth']
    """
    out: list[str] = []
    for i, a, ok in zip(frame_indices, alpha_max, finite, strict=True):
        a = float(a)
        if not math.isfinite(a) or not ok:
            out.append(f"frame {int(i)} has non-finite colour or depth")
        elif a < min_alpha:
            out.append(f"frame {int(i)} is entirely background (max alpha {a:.3g} < {min_alpha:g})")
    return out


def render_failure(problems: Sequence[str], *, limit: int = 5) -> str:
    """Why a video fails the render QC, in one line: the first ``limit`` problems of
    :func:`render_problems`, and how many more there are (a 900-frame video of background would
    otherwise give a 40 kB reason in ``DONE.json`` and ``build_report.json``).

    Example:
        >>> render_failure([f"frame {i} is entirely background" for i in range(7)], limit=2)
        'frame 0 is entirely background; frame 1 is entirely background; ... and 5 more'
    """
    more = len(problems) - limit
    return "; ".join(problems[:limit]) + (f"; ... and {more} more" if more > 0 else "")


def verify_questions(
    rows: Sequence[dict[str, Any]], evidence: VideoEvidence, cfg: GenerationConfig | None = None
) -> QCReport:
    """Recompute every answer of one video's rows from ``evidence``; mark passing rows' ``qc``.

    Args:
        rows: question rows of a single video (same ``keyframe_indices``).
        evidence: the raw poses, camera, boxes and depth maps of that video.
        cfg: the generation thresholds (margins are re-checked).

    Returns:
        A :class:`QCReport`; rows that agree get ``qc = {"recomputed": True, "validation_passed": True}``.
    """
    cfg = cfg or GenerationConfig()
    report = QCReport()
    st = evidence.stats()
    n = len(evidence.c2w)
    if rows and str(rows[0].get("trajectory_type") or rows[0].get("trajectory_name")) == "rotation":
        video = f"{rows[0].get('scene_id')}:{rows[0].get('trajectory_name')}"
        report.failures += [(video, why) for why in rotation_video_problems(evidence)]
    for row in rows:
        report.checked += 1
        rid = str(row.get("id"))
        try:
            texts, marked = _option_text(row)
            kf = [int(i) for i in row.get("keyframe_indices") or []]
            if not kf or any(i < 0 or i >= n for i in kf):
                raise AssertionError(f"keyframe_indices {kf} out of range for {n} frames")
            exp = _expected(row, evidence, kf, cfg, st)
            if texts.count(exp) != 1:
                raise AssertionError(f"recomputed answer {exp!r} appears {texts.count(exp)} times in the options")
            if marked != exp:
                raise AssertionError(f"marked answer {marked!r} but the poses and boxes give {exp!r}")
            if row.get("answer_text") != exp:
                raise AssertionError(f"answer_text {row.get('answer_text')!r} != {exp!r}")
            mt = row.get("motion_truth") or {}
            for k, v in st.items():
                if k in mt and abs(float(mt[k]) - v) > 1e-4 * max(1.0, abs(v)):
                    raise AssertionError(f"motion_truth.{k} = {mt[k]} but the poses give {v}")
            cen = evidence.c2w[kf, :3, 3]
            dd = float(np.linalg.norm(np.diff(cen, axis=0), axis=1).mean()) if len(kf) > 1 else 0.0
            bucket = DELTA_D_BUCKETS[int(np.searchsorted(_DD_EDGES, dd, side="right"))]
            if row.get("delta_d_bucket") is not None and float(row["delta_d_bucket"]) != bucket:
                raise AssertionError(f"delta_d_bucket {row['delta_d_bucket']} but the keyframes give {bucket} ({dd:.4f} m)")
        except (AssertionError, KeyError, TypeError, ValueError, IndexError) as exc:
            report.failures.append((rid, str(exc)))
            row["qc"] = {"recomputed": True, "validation_passed": False}
            continue
        row["qc"] = {"recomputed": True, "validation_passed": True}
    return report


def check_questions(
    rows: Sequence[dict[str, Any]], evidence: VideoEvidence, cfg: GenerationConfig | None = None
) -> QCReport:
    """:func:`verify_questions`, raising :class:`QCError` with every failing id and reason."""
    report = verify_questions(rows, evidence, cfg)
    if report.failures:
        lines = "\n".join(f"  {i}: {why}" for i, why in report.failures[:50])
        more = "" if len(report.failures) <= 50 else f"\n  … and {len(report.failures) - 50} more"
        raise QCError(f"QC failed for {len(report.failures)} of {report.checked} questions:\n{lines}{more}")
    return report
