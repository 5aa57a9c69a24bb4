"""Kinematic-perception questions: B1–B6 and B19 (camera displacement, direction, rotation, speed,
path length, and the two diagnostic traps).

Binned types use the reward's range partitions (:mod:`dyn3d.bench.questions.bins`): the four options
are the four ranges. B4 replaces B1 on rotation videos and B5 replaces it on translation videos, so a
video never gets the same displacement question twice.
"""

from __future__ import annotations

from dyn3d.bench.questions.base import (
    Draft,
    GenerationConfig,
    VideoContext,
    azimuth_deg,
    direction_label,
    direction_margin_deg,
    make_facts,
    pick_distinct,
)
from dyn3d.bench.questions.bins import BINS
from dyn3d.spec import DIRECTIONS_8

__all__ = [
    "b1_displacement",
    "b2_motion_direction",
    "b3_rotation",
    "b4_rotation_trap",
    "b5_translation_trap",
    "b6_speed",
    "b19_path_length",
]

DISPLACEMENT_STEM = "What is the straight-line distance between the camera's initial and final positions in this video?"


def _binned(ctx: VideoContext, type_id: str, quantity: str, stem: str) -> list[Draft]:
    bins = BINS[quantity]
    value = ctx.motion(quantity)
    correct = bins.label(value)
    others = tuple(lab for lab in bins.labels if lab != correct)
    return [
        Draft(
            type_id=type_id,
            ordinal=0,
            stem=stem,
            correct=correct,
            distractors=others,  # type: ignore[arg-type]
            answer_value=value,
            facts=make_facts(quantity=quantity, value=value),
        )
    ]


def b1_displacement(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]:
    """B1: displacement magnitude bin; not on rotation/translation videos (B4/B5 ask it there)."""
    if ctx.trajectory_type in ("rotation", "translation") or ctx.trajectory_name in ("rotation", "translation"):
        return []
    return _binned(ctx, "B1", "displacement_distance", DISPLACEMENT_STEM)


def b4_rotation_trap(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]:
    """B4: the displacement question on a rotation video (strong visual change, ~no translation)."""
    if ctx.trajectory_name != "rotation" and ctx.trajectory_type != "rotation":
        return []
    return _binned(ctx, "B4", "displacement_distance", DISPLACEMENT_STEM)


def b5_translation_trap(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]:
    """B5: the displacement question on a translation video (clear translation, stable view)."""
    if ctx.trajectory_name != "translation" and ctx.trajectory_type != "translation":
        return []
    return _binned(ctx, "B5", "displacement_distance", DISPLACEMENT_STEM)


def b3_rotation(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]:
    """B3: accumulated rotation angle bin."""
    return _binned(ctx, "B3", "rotation_angle", "How much did the camera rotate in total over the whole video (accumulated rotation angle)?")


def b6_speed(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]:
    """B6: average speed bin; the stem states the duration (benchmark.md §5 note 1)."""
    stem = f"The video lasts {ctx.duration_s:g} seconds. What is the camera's average speed along its path?"
    return _binned(ctx, "B6", "average_speed", stem)


def b19_path_length(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]:
    """B19: total path length bin."""
    return _binned(ctx, "B19", "total_distance", "What is the total length of the path the camera travelled during the video?")


def b2_motion_direction(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]:
    """B2: 8-sector direction of the displacement in the first keyframe's camera frame (D7, D8).

    Skipped when the horizontal displacement is below ``min_horizontal_m`` or its azimuth is within
    ``angle_margin_deg`` of a sector edge. Distractors: three of the other seven sectors, seeded.
    """
    x, _, z = (float(c) for c in ctx.displacement_vector)
    if (x * x + z * z) ** 0.5 < cfg.min_horizontal_m:
        return []
    phi = azimuth_deg(x, z)
    if direction_margin_deg(phi, "8") < cfg.angle_margin_deg:
        return []
    correct = direction_label(phi, "8")
    rng = ctx.rng(cfg, "B2", 0)
    others = pick_distinct(rng, [s for s in DIRECTIONS_8 if s != correct], 3)
    stem = (
        "Relative to the direction the camera faces in the first frame, in which direction did the "
        "camera move overall between the first and the last frame?"
    )
    return [
        Draft("B2", 0, stem, correct, tuple(others), None,  # type: ignore[arg-type]
              make_facts(quantity="displacement_vector", value=None, direction_mode="8", azimuth_deg=phi,
                         object_values=[float(c) for c in ctx.displacement_vector]))
    ]
