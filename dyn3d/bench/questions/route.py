"""Route turn (RT): the route-turn prediction task of Dyn-3D-Instruct (route reasoning).

"You start at the A and walk straight to the B. At the B, which way do you turn to head for the C?"
The turn angle φ is the azimuth of C seen from B in the floor frame whose +Y is the walking
direction A → B (benchmark.md §4.4's construction with the origin moved to B): "go straight" for
|φ| < 45°, "turn right" for 45° ≤ φ < 135°, "turn left" for −135° < φ ≤ −45°, "turn back" beyond
(:data:`dyn3d.spec.ROUTE_TURNS`, :data:`dyn3d.spec.ROUTE_TURN_EDGES_DEG`). Candidates within
``angle_margin_deg`` of an edge, or with a leg shorter than ``min_horizontal_m``, give no question.
Answers come from the boxes alone (frame-set independent).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dyn3d.bench.questions.base import (
    Draft,
    GenerationConfig,
    ObjectView,
    VideoContext,
    make_facts,
    sequential,
)
from dyn3d.bench.questions.object_direction import reanchored_azimuth
from dyn3d.spec import ROUTE_TURN_EDGES_DEG, ROUTE_TURNS

__all__ = ["route_turn_label", "rt_route_turn"]


def route_turn_label(phi: float, margin_deg: float = 0.0) -> str | None:
    """The turn for turn angle ``phi`` (degrees, + = right), or None within ``margin_deg`` of an edge.

    Example:
        >>> route_turn_label(10.0), route_turn_label(-90.0), route_turn_label(100.0), route_turn_label(170.0)
        ('go straight', 'turn left', 'turn right', 'turn back')
    """
    lo, hi = ROUTE_TURN_EDGES_DEG
    a = abs(phi)
    if min(abs(a - lo), abs(a - hi)) < margin_deg:
        return None
    if a < lo:
        return ROUTE_TURNS[0]
    if a >= hi:
        return ROUTE_TURNS[3]
    return ROUTE_TURNS[2] if phi > 0 else ROUTE_TURNS[1]


def rt_route_turn(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]:
    """RT: the turn at waypoint B on the way from A to C."""
    objs = ctx.nameable()
    pool = [(a, b, c) for a in objs for b in objs for c in objs if len({id(a), id(b), id(c)}) == 3]

    def build(t: tuple[ObjectView, ObjectView, ObjectView], ordinal: int, rng: Any) -> Draft | None:
        a, b, c = t
        # origin B, +Y along A -> B: the same frame as reanchored_azimuth(B, B + (B - A), C)
        ahead = b.centroid + (b.centroid - a.centroid)
        r = reanchored_azimuth(b.centroid, ahead, c.centroid)
        if r is None:
            return None
        phi, nab, nbc = r
        if nab < cfg.min_horizontal_m or nbc < cfg.min_horizontal_m:
            return None
        correct = route_turn_label(phi, cfg.angle_margin_deg)
        if correct is None:
            return None
        stem = (f"You start at the {a.name} and walk straight to the {b.name}. At the {b.name}, which way "
                f"do you turn to head for the {c.name}?")
        facts = make_facts(quantity="route_turn_angle", object_ids=[c.object_id], object_labels=[c.name],
                           reference_object_ids=[a.object_id, b.object_id], azimuth_deg=phi,
                           value=float(np.hypot(*(c.centroid[:2] - b.centroid[:2]))))
        others = tuple(x for x in ROUTE_TURNS if x != correct)
        return Draft("RT", ordinal, stem, correct, others, None, facts)

    return sequential(ctx, cfg, "RT", pool, build)
