"""Object-relative direction tasks of Dyn-3D-Instruct's SFT set: 4-way (D4), 3-way (D3), 2-way (D2).

The paper's SFT set has "four-way, three-way, and binary object-relative direction reasoning" (the
difficulty levels of VSI-Bench's relative-direction task). All three use the floor frame of
benchmark.md §4.4, as B11: "standing at the A, facing the B", origin at A's centre, +Y horizontally
toward B, +X = Y × ẑ (right); the azimuth φ of object C is 0° ahead and +90° to the right.

* D4: Front-Right [0°, 90°), Rear-Right [90°, 180°], Rear-Left (−180°, −90°), Front-Left [−90°, 0°)
  (:data:`dyn3d.spec.DIRECTIONS_4`), four options;
* D3: back for |φ| ≥ :data:`dyn3d.spec.DIRECTION_3WAY_BACK_DEG` (135°), else left / right
  (:data:`dyn3d.spec.DIRECTIONS_3`), three options;
* D2: left (φ < 0) / right (φ > 0) (:data:`dyn3d.spec.DIRECTIONS_2`), two options.

A candidate closer than ``angle_margin_deg`` to an edge of its own partition (for D2 that includes
180°, where left and right meet behind), or with A–B or A–C closer than ``min_horizontal_m``, gives
no question. Answers come from the boxes alone, so these types are frame-set independent.
"""

from __future__ import annotations

from typing import Any

from dyn3d.bench.questions.base import (
    Draft,
    GenerationConfig,
    ObjectView,
    VideoContext,
    make_facts,
)
from dyn3d.bench.questions.object_direction import reanchored_questions
from dyn3d.spec import DIRECTION_3WAY_BACK_DEG, DIRECTIONS_2, DIRECTIONS_3, DIRECTIONS_4

__all__ = ["d2_direction_2way", "d3_direction_3way", "d4_direction_4way", "relative_direction_label"]

_EDGES = {"4": (0.0, 90.0, -90.0, 180.0), "3": (0.0, DIRECTION_3WAY_BACK_DEG, -DIRECTION_3WAY_BACK_DEG),
          "2": (0.0, 180.0)}
_NAMES = {"4": DIRECTIONS_4, "3": DIRECTIONS_3, "2": DIRECTIONS_2}


def relative_direction_label(phi: float, ways: str, margin_deg: float = 0.0) -> str | None:
    """Answer of a ``ways``-way ("4", "3" or "2") question at azimuth ``phi`` (degrees), or None
    within ``margin_deg`` of an edge.

    Example:
        >>> relative_direction_label(-30.0, "4"), relative_direction_label(150.0, "3"), relative_direction_label(100.0, "2")
        ('Front-Left', 'back', 'right')
        >>> relative_direction_label(2.0, "2", margin_deg=5.0) is None
        True
    """
    gap = min(min(abs(phi - e), 360.0 - abs(phi - e)) for e in _EDGES[ways])
    if gap < margin_deg:
        return None
    if ways == "4":
        if 0.0 <= phi < 90.0:
            return DIRECTIONS_4[0]
        if phi >= 90.0:
            return DIRECTIONS_4[1]
        return DIRECTIONS_4[2] if phi < -90.0 else DIRECTIONS_4[3]
    if ways == "3" and abs(phi) >= DIRECTION_3WAY_BACK_DEG:
        return DIRECTIONS_3[2]
    return DIRECTIONS_3[0] if phi < 0.0 else DIRECTIONS_3[1]


_STEMS = {
    "4": "If I am standing by the {a} and facing the {b}, is the {c} to my Front-Left, Front-Right, Rear-Left or Rear-Right?",
    "3": "If I am standing by the {a} and facing the {b}, is the {c} to my left, right, or back?",
    "2": "If I am standing by the {a} and facing the {b}, is the {c} to my left or right?",
}


def _relative(ctx: VideoContext, cfg: GenerationConfig, type_id: str, ways: str) -> list[Draft]:
    def make(a: ObjectView, b: ObjectView, c: ObjectView, phi: float, ordinal: int, rng: Any) -> Draft | None:
        correct = relative_direction_label(phi, ways, cfg.angle_margin_deg)
        if correct is None:
            return None
        others = tuple(n for n in _NAMES[ways] if n != correct)
        facts = make_facts(quantity="object_relative_direction", object_ids=[c.object_id], object_labels=[c.name],
                           reference_object_ids=[a.object_id, b.object_id], direction_mode=ways, azimuth_deg=phi)
        return Draft(type_id, ordinal, _STEMS[ways].format(a=a.name, b=b.name, c=c.name), correct, others, None, facts)

    return reanchored_questions(ctx, cfg, type_id, make)


def d4_direction_4way(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]:
    """D4: Front-Left / Front-Right / Rear-Left / Rear-Right of C, standing at A facing B."""
    return _relative(ctx, cfg, "D4", "4")


def d3_direction_3way(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]:
    """D3: left / right / back of C, standing at A facing B."""
    return _relative(ctx, cfg, "D3", "3")


def d2_direction_2way(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]:
    """D2: left / right of C, standing at A facing B."""
    return _relative(ctx, cfg, "D2", "2")
