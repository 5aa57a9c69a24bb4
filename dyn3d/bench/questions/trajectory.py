"""Implicit trajectory-reasoning questions: B17 (motion type) and B18 (trajectory shape).

Classes (benchmark.md §5): translation is significant iff the path length L ≥ 0.5 m, rotation iff the
accumulated rotation ≥ 15°; the shape is "in place" (L < 0.5 m), "straight" (‖Δ‖/L ≥ 0.9),
"closed loop" (‖Δ‖/L < 0.25 and L ≥ 2 m), else "curved". Videos whose values sit within the
configured relative band of a class edge get no question (an ambiguity filter). The edges are
:mod:`dyn3d.spec`'s (``MIN_TRANSLATION_M``, ``MIN_ROTATION_DEG``, ``STRAIGHT_RATIO``, ``LOOP_RATIO``,
``LOOP_MIN_LENGTH_M``), so B17's "rotates" is the reward's first rotation bin edge.
"""

from __future__ import annotations

from dyn3d.bench.questions.base import Draft, GenerationConfig, VideoContext, make_facts
from dyn3d.spec import (
    LOOP_MIN_LENGTH_M,
    LOOP_RATIO,
    MIN_ROTATION_DEG,
    MIN_TRANSLATION_M,
    STRAIGHT_RATIO,
)

__all__ = ["MOTION_TYPES", "SHAPES", "b17_motion_type", "b18_shape", "motion_type_of", "shape_of"]

MOTION_TYPES: tuple[str, ...] = ("pure rotation", "pure translation", "translation plus rotation", "nearly static")
SHAPES: tuple[str, ...] = ("in place", "straight", "curved", "closed loop")


def motion_type_of(path_m: float, rotation_deg: float) -> str:
    """B17 class of a video from its path length and accumulated rotation."""
    t = path_m >= MIN_TRANSLATION_M
    r = rotation_deg >= MIN_ROTATION_DEG
    if t and r:
        return "translation plus rotation"
    if t:
        return "pure translation"
    if r:
        return "pure rotation"
    return "nearly static"


def shape_of(path_m: float, displacement_m: float) -> str:
    """B18 class of a video from its path length and displacement magnitude."""
    if path_m < MIN_TRANSLATION_M:
        return "in place"
    ratio = displacement_m / path_m
    if ratio >= STRAIGHT_RATIO:
        return "straight"
    if ratio < LOOP_RATIO and path_m >= LOOP_MIN_LENGTH_M:
        return "closed loop"
    return "curved"


def _near(value: float, edge: float, rel: float) -> bool:
    return abs(value - edge) < rel * edge


def b17_motion_type(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]:
    """B17: one motion-type question per video."""
    L = ctx.motion("total_distance")
    rot = ctx.motion("rotation_angle")
    if _near(L, MIN_TRANSLATION_M, cfg.length_margin) or _near(rot, MIN_ROTATION_DEG, cfg.length_margin):
        return []
    correct = motion_type_of(L, rot)
    stem = "Which option best describes how the camera moved in this video?"
    return [Draft("B17", 0, stem, correct, tuple(m for m in MOTION_TYPES if m != correct), None,  # type: ignore[arg-type]
                  make_facts(quantity="motion_type", object_values=[L, rot]))]


def b18_shape(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]:
    """B18: one trajectory-shape question per video (skipped near a class edge)."""
    L = ctx.motion("total_distance")
    D = ctx.motion("displacement_distance")
    if _near(L, MIN_TRANSLATION_M, cfg.length_margin):
        return []
    if L >= MIN_TRANSLATION_M:
        ratio = D / L
        if abs(ratio - STRAIGHT_RATIO) < cfg.ratio_margin:
            return []
        if abs(ratio - LOOP_RATIO) < cfg.ratio_margin and L >= LOOP_MIN_LENGTH_M:
            return []
        if ratio < LOOP_RATIO and _near(L, LOOP_MIN_LENGTH_M, cfg.length_margin):
            return []
    correct = shape_of(L, D)
    stem = "What is the overall shape of the camera's trajectory in this video?"
    return [Draft("B18", 0, stem, correct, tuple(s for s in SHAPES if s != correct), None,  # type: ignore[arg-type]
                  make_facts(quantity="trajectory_shape", object_values=[L, D]))]
