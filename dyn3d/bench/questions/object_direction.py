"""Object-direction questions: B7 (first frame), B8 (last frame), B11 (re-anchored frame), B15
(cross-frame causal direction).

Directions follow decision D7: the keyframe's camera frame in OpenCV axes, azimuth
φ = atan2(x, z) on the x–z plane, 8 sectors of 45° centred on the axes or 4 quadrants. B11 uses the
floor frame of benchmark.md §4.4 (origin at object A, +Y from A toward B, +X = Y × ẑ). Objects are
named by label, so only scene-unique labels that are visible in a keyframe are used; a candidate
within ``min_horizontal_m`` of the origin or within ``angle_margin_deg`` of an edge is skipped.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from dyn3d.bench.questions.base import (
    Draft,
    GenerationConfig,
    ObjectView,
    VideoContext,
    azimuth_deg,
    direction_options,
    make_facts,
    sequential,
)

__all__ = ["b7_direction_first", "b8_direction_last", "b11_reanchored_direction", "b15_causal_direction",
           "reanchored_azimuth", "reanchored_questions"]


def _camera_direction(
    ctx: VideoContext, cfg: GenerationConfig, type_id: str, frame: int, pool: list[ObjectView], stem_fmt: str
) -> list[Draft]:
    def build(o: ObjectView, ordinal: int, rng: np.random.Generator) -> Draft | None:
        obs = o.obs.get(frame)
        if obs is None:
            return None
        x, _, z = (float(c) for c in obs.cam_xyz)
        if math.hypot(x, z) < cfg.min_horizontal_m:
            return None
        phi = azimuth_deg(x, z)
        opt = direction_options(phi, ordinal, rng, cfg)
        if opt is None:
            return None
        mode, correct, others = opt
        facts = make_facts(
            quantity="egocentric_direction", object_ids=[o.object_id], object_labels=[o.name],
            keyframe_index=frame, direction_mode=mode, azimuth_deg=phi,
        )
        return Draft(type_id, ordinal, stem_fmt.format(label=o.name), correct, others, None, facts)

    return sequential(ctx, cfg, type_id, pool, build)


def b7_direction_first(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]:
    """B7: direction of an object visible in the first keyframe, in that keyframe's camera frame."""
    f = ctx.keyframes[0]
    pool = [o for o in ctx.nameable() if o.visible_at(f)]
    stem = "In the first frame of the video, in which direction is the {label} relative to the camera?"
    return _camera_direction(ctx, cfg, "B7", f, pool, stem)


def b8_direction_last(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]:
    """B8: direction of an object visible in the last keyframe, in that keyframe's camera frame."""
    f = ctx.keyframes[-1]
    pool = [o for o in ctx.nameable() if o.visible_at(f)]
    stem = "In the last frame of the video, in which direction is the {label} relative to the camera?"
    return _camera_direction(ctx, cfg, "B8", f, pool, stem)


def b15_causal_direction(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]:
    """B15: an object visible in the last keyframe but not the first, located in the first frame's
    camera frame (the model must carry the first view forward through the camera motion)."""
    if len(ctx.keyframes) < 2:
        return []
    f0, f1 = ctx.keyframes[0], ctx.keyframes[-1]
    pool = [o for o in ctx.nameable() if o.visible_at(f1) and not o.visible_at(f0)]
    stem = (
        "The {label} is not visible in the first frame but appears in the last frame. Relative to the "
        "camera's position and facing direction in the first frame, in which direction is the {label}?"
    )
    return _camera_direction(ctx, cfg, "B15", f0, pool, stem)


def reanchored_azimuth(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[float, float, float] | None:
    """(φ, ‖AB‖_xy, ‖AC‖_xy) of C in the floor frame with origin A and +Y toward B (§4.4)."""
    ab = b[:2] - a[:2]
    ac = c[:2] - a[:2]
    nab = float(np.hypot(*ab))
    nac = float(np.hypot(*ac))
    if nab == 0.0:
        return None
    y_axis = ab / nab
    x_axis = np.array([y_axis[1], -y_axis[0]])  # Y × ẑ
    return azimuth_deg(float(x_axis @ ac), float(y_axis @ ac)), nab, nac


def reanchored_questions(
    ctx: VideoContext, cfg: GenerationConfig, type_id: str,
    make: Callable[[ObjectView, ObjectView, ObjectView, float, int, Any], Draft | None],
) -> list[Draft]:
    """Questions about object C as seen from object A facing object B (B11 and the instruct types
    D2–D4): the ordered triples of distinct nameable objects in :func:`sequential` order, kept when
    A→B and A→C are both at least ``min_horizontal_m`` long on the floor; ``make(a, b, c, phi,
    ordinal, rng)`` drafts the question from C's azimuth ``phi`` in that frame (or returns None)."""
    objs = ctx.nameable()
    pool = [(a, b, c) for a in objs for b in objs for c in objs if len({id(a), id(b), id(c)}) == 3]

    def build(t: tuple[ObjectView, ObjectView, ObjectView], ordinal: int, rng: Any) -> Draft | None:
        a, b, c = t
        r = reanchored_azimuth(a.centroid, b.centroid, c.centroid)
        if r is None:
            return None
        phi, nab, nac = r
        if nab < cfg.min_horizontal_m or nac < cfg.min_horizontal_m:
            return None
        return make(a, b, c, phi, ordinal, rng)

    return sequential(ctx, cfg, type_id, pool, build)


def b11_reanchored_direction(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]:
    """B11: direction of object C in the floor frame anchored at A and oriented toward B."""

    def make(a: ObjectView, b: ObjectView, c: ObjectView, phi: float, ordinal: int, rng: Any) -> Draft | None:
        opt = direction_options(phi, ordinal, rng, cfg)
        if opt is None:
            return None
        mode, correct, others = opt
        stem = (
            f"Define a new coordinate system on the floor: the origin is at the {a.name}, and the positive "
            f"Y axis points horizontally from the {a.name} toward the {b.name} (front = +Y, right = +X). "
            f"In which direction is the {c.name} in this coordinate system?"
        )
        facts = make_facts(
            quantity="reanchored_direction", object_ids=[c.object_id], object_labels=[c.name],
            reference_object_ids=[a.object_id, b.object_id], direction_mode=mode, azimuth_deg=phi,
        )
        return Draft("B11", ordinal, stem, correct, others, None, facts)

    return reanchored_questions(ctx, cfg, "B11", make)
