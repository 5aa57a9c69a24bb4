"""Object-distance questions: B9 (distance trend), B10 (nearest to the camera), B12 (nearest to a
reference object).

B9 compares the camera–centroid distance at the first and last keyframes with τ (default 0.3 m):
"first closer, then farther" when the minimum over keyframes is at least τ below both ends (checked
first), "closer" (Δ < −τ), "farther" (Δ > τ), "about the same" (|Δ| ≤ τ/2); τ/2 < |Δ| ≤ τ is dropped
as ambiguous. B10 and B12 pick four candidates with unique labels whose winner beats every other
candidate by at least ``distance_margin_m``.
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
    pick_distinct,
    sequential,
)

__all__ = ["TRENDS", "b9_distance_trend", "b10_nearest_to_camera", "b12_nearest_to_object", "choose_winner_set"]

TRENDS: tuple[str, ...] = ("closer", "farther", "about the same", "first closer, then farther")


def trend_of(distances: list[float], tau: float) -> str | None:
    """B9 class of a keyframe distance sequence, or None inside the ambiguous band."""
    d0, d1 = distances[0], distances[-1]
    if min(d0, d1) - min(distances) >= tau:
        return "first closer, then farther"
    delta = d1 - d0
    if delta < -tau:
        return "closer"
    if delta > tau:
        return "farther"
    if abs(delta) <= tau / 2:
        return "about the same"
    return None


def b9_distance_trend(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]:
    """B9: how the camera–object distance changes over the video."""
    if len(ctx.keyframes) < 2:
        return []

    def build(o: ObjectView, ordinal: int, rng: Any) -> Draft | None:
        if any(f not in o.obs for f in ctx.keyframes):
            return None
        ds = [o.obs[f].distance_centroid_m for f in ctx.keyframes]
        correct = trend_of(ds, cfg.trend_tau_m)
        if correct is None:
            return None
        stem = f"As the camera moves through the video, how does its distance to the {o.name} change?"
        facts = make_facts(quantity="centroid_distance_trend", object_ids=[o.object_id], object_labels=[o.name],
                           object_values=ds, value=ds[-1] - ds[0])
        return Draft("B9", ordinal, stem, correct, tuple(t for t in TRENDS if t != correct), None, facts)  # type: ignore[arg-type]

    return sequential(ctx, cfg, "B9", ctx.nameable(), build)


def choose_winner_set(
    rng: np.random.Generator, cands: list[tuple[ObjectView, float]], margin: float, smallest: bool = True
) -> tuple[ObjectView, list[ObjectView], list[float]] | None:
    """Pick a winner and three others that it beats by ``margin`` (smallest or largest value wins).

    Returns (winner, [winner, *others] in candidate order, their values) or None.
    """
    sign = 1.0 if smallest else -1.0
    eligible = []
    for w, dw in cands:
        beaten = [(o, d) for o, d in cands if o is not w and sign * (d - dw) >= margin]
        if len(beaten) >= 3:
            eligible.append((w, dw, beaten))
    if not eligible:
        return None
    w, dw, beaten = eligible[int(rng.integers(len(eligible)))]
    others = pick_distinct(rng, beaten, 3)
    chosen = [(w, dw), *others]
    return w, [o for o, _ in chosen], [d for _, d in chosen]


def b10_nearest_to_camera(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]:
    """B10: which of four objects visible at the first (or last) keyframe is nearest to the camera
    (closest point of its box)."""
    frames = [ctx.keyframes[0]] if len(ctx.keyframes) < 2 else [ctx.keyframes[0], ctx.keyframes[-1]]

    def build(f: int, ordinal: int, rng: np.random.Generator) -> Draft | None:
        cands = [(o, o.obs[f].distance_closest_m) for o in ctx.nameable() if o.visible_at(f)]
        got = choose_winner_set(rng, cands, cfg.distance_margin_m)
        if got is None:
            return None
        w, objs, ds = got
        which = "first" if f == ctx.keyframes[0] else "last"
        stem = f"In the {which} frame of the video, which of these objects is closest to the camera?"
        facts = make_facts(quantity="closest_point_distance", object_ids=[o.object_id for o in objs],
                           object_labels=[o.name for o in objs], object_values=ds, keyframe_index=f, value=ds[0])
        return Draft("B10", ordinal, stem, w.name, tuple(o.name for o in objs[1:]), ds[0], facts)  # type: ignore[arg-type]

    return sequential(ctx, cfg, "B10", frames, build)


def b12_nearest_to_object(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]:
    """B12: which of four objects is nearest to a reference object (centroid distances)."""
    objs = ctx.nameable()

    def build(r: ObjectView, ordinal: int, rng: np.random.Generator) -> Draft | None:
        cands = [(o, float(np.linalg.norm(o.centroid - r.centroid))) for o in objs if o is not r]
        got = choose_winner_set(rng, cands, cfg.distance_margin_m)
        if got is None:
            return None
        w, chosen, ds = got
        stem = f"Which of these objects is closest to the {r.name} (distance between object centres)?"
        facts = make_facts(quantity="centroid_distance_to_reference", object_ids=[o.object_id for o in chosen],
                           object_labels=[o.name for o in chosen], object_values=ds,
                           reference_object_ids=[r.object_id], value=ds[0])
        return Draft("B12", ordinal, stem, w.name, tuple(o.name for o in chosen[1:]), ds[0], facts)  # type: ignore[arg-type]

    return sequential(ctx, cfg, "B12", objs, build)
