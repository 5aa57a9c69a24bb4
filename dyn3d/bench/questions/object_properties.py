"""Object-property questions: B13 (counting), B14 (size comparison), B16 (depth-subtraction
visibility).

* B13 counts the distinct objects of one label visible in at least one keyframe (duplicated labels
  are the interesting case, so they are allowed here); options are the count and three distinct
  non-negative counts within ±3 of it.
* B14 asks for the largest of four objects by the longest side of its box; the winner's side must be
  at least ``size_ratio`` times every other candidate's.
* B16 asks which of four objects is unoccluded at the first (or last) keyframe: its projected
  centroid is inside the image and the rendered expected depth there is at least its camera-z minus
  ``occlusion_tolerance_m``. Distractors are objects whose centroid is out of view or whose depth is
  below that bound; candidates within ``occlusion_margin_m`` of the bound are skipped. Needs the
  ``per_keyframe[].rendered_depth_m`` field (added by the builder from a depth render); metadata
  without it gets no B16 question.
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

__all__ = ["b13_count", "b14_largest", "b16_unoccluded", "occlusion_state"]


def b13_count(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]:
    """B13: how many objects of a label are visible in the video."""
    groups: dict[str, list[ObjectView]] = {}
    for o in ctx.objects:
        if any(o.visible_at(f) for f in ctx.keyframes):
            groups.setdefault(o.name.lower(), []).append(o)
    labels = sorted(groups)

    def build(lab: str, ordinal: int, rng: np.random.Generator) -> Draft | None:
        members = groups[lab]
        c = len(members)
        near = [n for n in range(max(0, c - 3), c + 4) if n != c]
        others = pick_distinct(rng, near, 3)
        stem = (
            f"How many distinct objects of the category '{members[0].name}' are visible in this video? "
            "Count each physical object once, even if it appears in several frames."
        )
        facts = make_facts(quantity="count", value=float(c), object_ids=[o.object_id for o in members],
                           object_labels=[o.name for o in members])
        return Draft("B13", ordinal, stem, str(c), tuple(str(n) for n in others), float(c), facts)  # type: ignore[arg-type]

    return sequential(ctx, cfg, "B13", labels, build)


def b14_largest(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]:
    """B14: the largest of four objects (longest oriented-box side)."""
    objs = ctx.nameable()

    def build(w: ObjectView, ordinal: int, rng: np.random.Generator) -> Draft | None:
        lw = float(np.max(w.axes_lengths))
        beaten = [o for o in objs if o is not w and float(np.max(o.axes_lengths)) * cfg.size_ratio <= lw]
        if len(beaten) < 3:
            return None
        chosen = [w, *pick_distinct(rng, beaten, 3)]
        sizes = [float(np.max(o.axes_lengths)) for o in chosen]
        stem = "Which of these objects is the largest, judged by the longest side of its 3D bounding box?"
        facts = make_facts(quantity="longest_side_m", object_ids=[o.object_id for o in chosen],
                           object_labels=[o.name for o in chosen], object_values=sizes, value=lw)
        return Draft("B14", ordinal, stem, w.name, tuple(o.name for o in chosen[1:]), lw, facts)  # type: ignore[arg-type]

    return sequential(ctx, cfg, "B14", objs, build)


def occlusion_state(ctx: VideoContext, o: ObjectView, frame: int, cfg: GenerationConfig) -> str | None:
    """"visible", "hidden" or None (ambiguous / no depth) for B16 at one keyframe."""
    obs = o.obs.get(frame)
    if obs is None:
        return None
    if ctx.project(obs.cam_xyz) is None:
        return "hidden"
    if obs.rendered_depth_m is None:
        return None
    bound = float(obs.cam_xyz[2]) - cfg.occlusion_tolerance_m
    if obs.rendered_depth_m >= bound + cfg.occlusion_margin_m:
        return "visible"
    if obs.rendered_depth_m < bound - cfg.occlusion_margin_m:
        return "hidden"
    return None


def b16_unoccluded(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]:
    """B16: which of four objects is directly visible (in view and not occluded) at a keyframe."""
    if not any(ob.rendered_depth_m is not None for o in ctx.objects for ob in o.obs.values()):
        return []
    frames = [ctx.keyframes[0]] if len(ctx.keyframes) < 2 else [ctx.keyframes[0], ctx.keyframes[-1]]
    objs = ctx.nameable()

    def build(f: int, ordinal: int, rng: Any) -> Draft | None:
        states = [(o, occlusion_state(ctx, o, f, cfg)) for o in objs]
        vis = [o for o, s in states if s == "visible"]
        hid = [o for o, s in states if s == "hidden"]
        if not vis or len(hid) < 3:
            return None
        w = vis[int(rng.integers(len(vis)))]
        chosen = [w, *pick_distinct(rng, hid, 3)]
        which = "first" if f == ctx.keyframes[0] else "last"
        stem = (
            f"In the {which} frame of the video, which of these objects can be seen directly, i.e. it is "
            "inside the view and not hidden behind another surface?"
        )
        facts = make_facts(quantity="unoccluded", object_ids=[o.object_id for o in chosen],
                           object_labels=[o.name for o in chosen],
                           object_values=[float(o.obs[f].cam_xyz[2]) for o in chosen], keyframe_index=f)
        return Draft("B16", ordinal, stem, w.name, tuple(o.name for o in chosen[1:]), None, facts)  # type: ignore[arg-type]

    return sequential(ctx, cfg, "B16", frames, build)
