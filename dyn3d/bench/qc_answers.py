"""The answer of every question type, recomputed from the raw evidence alone (QC's second code path).

:func:`expected_answer` derives the answer text a question row's evidence implies
(:class:`~dyn3d.bench.qc_evidence.VideoEvidence`: poses, boxes, depth), with its own sector,
quadrant and interval arithmetic (searchsorted on explicit edges, atan2 headings), never the
generators' helpers; :func:`option_texts` checks a row's option layout. Shared with the generators
are only the spec's vocabulary, the option texts of the binned types and the generation margins.
:func:`dyn3d.bench.qc.verify_questions` compares the two.

Example:
    >>> from dyn3d.bench.questions.base import GenerationConfig
    >>> relative_answer("D4", 45.0, GenerationConfig()), relative_answer("D2", -30.0, GenerationConfig())
    ('Front-Right', 'left')
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from dyn3d.bench.qc_evidence import VideoEvidence
from dyn3d.bench.questions.base import GenerationConfig
from dyn3d.bench.questions.bins import BINS
from dyn3d.spec import (
    ANSWER_LETTERS,
    DIRECTION_3WAY_BACK_DEG,
    DIRECTIONS_2,
    DIRECTIONS_3,
    DIRECTIONS_4,
    DIRECTIONS_8,
    LOOP_MIN_LENGTH_M,
    LOOP_RATIO,
    MIN_ROTATION_DEG,
    MIN_TRANSLATION_M,
    ROUTE_TURN_EDGES_DEG,
    ROUTE_TURNS,
    SECTOR_WIDTH_DEG,
    STRAIGHT_RATIO,
)

__all__ = ["expected_answer", "option_texts", "relative_answer"]

# QC cuts sectors by searchsorted on explicit edges (-157.5, ..., 157.5), not by the generators'
# floor formula, so a mistake in either shows up as a disagreement
_SECTOR_EDGES = SECTOR_WIDTH_DEG * (np.arange(8, dtype=np.float64) - 3.5)
# names of the 9 intervals cut by _SECTOR_EDGES, from -180 upward: Rear, Rear-Left, ..., Rear-Right, Rear
_SECTOR_BY_INTERVAL = tuple(DIRECTIONS_8[(i + 4) % 8] for i in range(9))
# quadrant names by DIRECTIONS_4 index: FR [0, 90), RR [90, 180], RL (-180, -90), FL [-90, 0)
_FR, _RR, _RL, _FL = DIRECTIONS_4
_TREND_OPTIONS = ("closer", "farther", "about the same", "first closer, then farther")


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


def option_texts(row: Mapping[str, Any]) -> tuple[list[str], str]:
    """``(option texts, the text under correct_answer)`` of a row, its layout checked: four options
    (three or two for D3 / D2) as lines ``"A. …"``, distinct, ending the question, one letter marked.

    Raises:
        AssertionError: naming what is wrong (QC reports it against the row's id).

    Example:
        >>> option_texts({"type_id": "D2", "options": ["A. Left", "B. Right"],
        ...               "question": "Which side?\\nA. Left\\nB. Right", "correct_answer": "B"})
        (['Left', 'Right'], 'Right')
    """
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


def relative_answer(t: str, phi: float, cfg: GenerationConfig) -> str:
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


def expected_answer(row: Mapping[str, Any], ev: VideoEvidence, kf: list[int], cfg: GenerationConfig, st: dict) -> str:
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
            return relative_answer(t, _floor_turn(b, b[:2] - a[:2], c, cfg), cfg)
        return relative_answer(t, _floor_turn(a, b[:2] - a[:2], c, cfg), cfg)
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
