"""Appearance order ("AO"): an extra training task (Dyn-3D-Instruct), not one of the 19 benchmark
types.

"In which order do these objects first appear?" The first appearance of an object is the first
keyframe in which it is visible (what the model sees); the 3 or 4 objects asked about must first
appear in pairwise different keyframes, so the order is unambiguous. Options are the correct order
and three other orders of the same objects.
"""

from __future__ import annotations

import itertools

import numpy as np

from dyn3d.bench.questions.base import (
    Draft,
    GenerationConfig,
    VideoContext,
    make_facts,
    pick_distinct,
    sequential,
)

__all__ = ["ao_appearance_order"]


def ao_appearance_order(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]:
    """AO: order of first appearance of 3–4 uniquely labelled objects."""
    by_pos: dict[int, list] = {}
    for o in ctx.nameable():
        pos = next(m for m, f in enumerate(ctx.keyframes) if o.visible_at(f))
        by_pos.setdefault(pos, []).append(o)
    positions = sorted(by_pos)
    if len(positions) < 3:
        return []
    n = min(4, len(positions))
    used: set[frozenset] = set()

    def build(_: int, ordinal: int, rng: np.random.Generator) -> Draft | None:
        ps = sorted(pick_distinct(rng, positions, n))
        objs = [by_pos[p][int(rng.integers(len(by_pos[p])))] for p in ps]
        key = frozenset(id(o) for o in objs)
        if key in used:
            return None
        used.add(key)
        shown = pick_distinct(rng, objs, n)  # the order the objects are listed in the stem
        correct = ", ".join(o.name for o in objs)
        perms = [", ".join(o.name for o in p) for p in itertools.permutations(objs)]
        others = pick_distinct(rng, [p for p in perms if p != correct], 3)
        stem = (
            "In which order do these objects first appear in the video: "
            + ", ".join(o.name for o in shown) + "?"
        )
        facts = make_facts(quantity="first_appearance_keyframe", object_ids=[o.object_id for o in objs],
                           object_labels=[o.name for o in objs],
                           object_values=[float(ctx.keyframes[p]) for p in ps])
        return Draft("AO", ordinal, stem, correct, tuple(others), None, facts)  # type: ignore[arg-type]

    return sequential(ctx, cfg, "AO", list(range(4 * max(cfg.cap("AO"), 1))), build)
