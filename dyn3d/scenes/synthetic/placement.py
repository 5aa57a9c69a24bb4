"""Furniture placement of the embedded scenes: pieces on the floor, inside the scene, apart from each
other and clear of the capture path.

:func:`place_objects` is shared by every kind: a room and a hall keep their elliptic capture ring
free (:func:`outside_ring`, inflated by :data:`RING_CLEARANCE_M`), a corridor and an apartment the
band around their capture walk (a ``keep_clear`` test of :mod:`dyn3d.scenes.synthetic.kinds`).
It draws from the scene's generator in a fixed order, so a seed gives the same furniture.
"""

from __future__ import annotations

import colorsys
import math
from collections.abc import Callable

import numpy as np

from dyn3d.scenes.synthetic.furniture import (
    CATEGORIES,
    REPEATABLE,
    RoomObject,
    floor_aligned,
    yaw_matrix,
)

__all__ = ["OBJECT_GAP_M", "RING_CLEARANCE_M", "WALL_GAP_M", "outside_ring", "place_objects"]

#: Furniture-free margin around the capture ring of a room or hall (metres).
RING_CLEARANCE_M = 0.45
#: Gap between a piece and the wall it stands against, and between two pieces (metres).
WALL_GAP_M = 0.03
OBJECT_GAP_M = 0.10


def _footprint(centre: np.ndarray, half: np.ndarray, yaw: float) -> np.ndarray:
    """Corners [4, 2] of the oriented floor rectangle of half extents ``half`` [2]."""
    R = yaw_matrix(yaw)[:2, :2]
    signs = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64)
    return centre[None, :2] + (signs * half[None]) @ R.T


def _rects_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test of two convex quads [4, 2]."""
    for poly in (a, b):
        for i in range(4):
            edge = poly[(i + 1) % 4] - poly[i]
            axis = np.array([-edge[1], edge[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def outside_ring(quad: np.ndarray, centre: np.ndarray, semi: np.ndarray) -> bool:
    """True when the quad lies entirely outside the ellipse (dense boundary test + centre test)."""
    t = np.linspace(0.0, 1.0, 25)[:, None]
    pts = np.concatenate([quad[i][None] * (1 - t) + quad[(i + 1) % 4][None] * t for i in range(4)])
    q = ((pts - centre[None, :2]) / semi[None]) ** 2
    if (q.sum(1) <= 1.0).any():
        return False
    # a quad enclosing the whole ellipse would pass the boundary test: reject it via the centre
    edges = np.roll(quad, -1, axis=0) - quad
    rel = centre[None, :2] - quad
    cross = edges[:, 0] * rel[:, 1] - edges[:, 1] * rel[:, 0]
    return not ((cross > 0).all() or (cross < 0).all())


def _palette(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    h0 = rng.random()
    order = rng.permutation(n)
    cols = []
    for i in range(n):
        h = (h0 + order[i] / n) % 1.0
        s, v = rng.uniform(0.7, 0.9), rng.uniform(0.62, 0.86)
        cols.append(np.array(colorsys.hsv_to_rgb(h, s, v)))
    return cols


def place_objects(
    rng: np.random.Generator,
    origin: np.ndarray,
    size: np.ndarray,
    ring_centre: np.ndarray,
    ring_semi: np.ndarray,
    *,
    n_range: tuple[int, int] = (8, 16),
    cells: list[tuple[np.ndarray, np.ndarray]] | None = None,
    keep_clear: Callable[[np.ndarray], bool] | None = None,
) -> list[RoomObject]:
    """8–15 pieces on the floor, inside the room, apart, and out of the inflated capture ring.

    ``n_range`` is the half-open range of the target count. ``cells`` (floor rectangles
    ``(lo [2], hi [2])``, default the room's own) are where pieces may stand: each try picks one
    (a single cell draws nothing, so a room's random stream is the same as before kinds existed);
    ``keep_clear(quad)`` replaces the ring test (a walk's corridor of free space, for example).
    """
    n_target = int(rng.integers(*n_range))
    n_dup = int(rng.integers(2, 4))
    labels = [str(x) for x in rng.permutation(sorted(CATEGORIES))]
    dups = [str(x) for x in rng.permutation(sorted(REPEATABLE))][:n_dup]
    main = labels[: max(0, n_target - n_dup)]
    big = ("bed", "sofa", "refrigerator", "bookshelf", "desk", "tv")
    # big wall pieces first (the hardest to fit), then both instances of each repeated category
    # (so at least one label is ambiguous whenever a pair fits), then the rest, then reserves
    pairs = [lab for d in dups for lab in ([d] if d in main else [d, d])]
    queue = [lab for lab in main if lab in big] + pairs + [lab for lab in main if lab not in big]
    queue += [lab for lab in labels if lab not in queue]
    clearance = ring_semi + RING_CLEARANCE_M
    if keep_clear is None:
        def keep_clear(quad: np.ndarray) -> bool:
            return outside_ring(quad, ring_centre, clearance)
    placed: list[tuple[str, np.ndarray, RoomObject]] = []
    counts: dict[str, int] = {}
    boxes = cells or [(origin[:2], origin[:2] + size[:2])]
    areas = np.array([float(np.prod(b - a)) for a, b in boxes])
    for label in queue:
        if len(placed) >= n_target:
            break
        if counts.get(label, 0) >= (2 if label in REPEATABLE else 1):
            continue
        parts, wall = CATEGORIES[label](rng)
        parts = floor_aligned(parts)
        verts = np.concatenate([m.vertices for m, _ in parts])
        vmin, vmax = verts.min(0), verts.max(0)
        half = np.maximum(np.abs(vmin[:2]), np.abs(vmax[:2]))
        for _ in range(300):
            cell = 0 if len(boxes) == 1 else int(rng.choice(len(boxes), p=areas / areas.sum()))
            lo, hi = boxes[cell][0] + WALL_GAP_M, boxes[cell][1] - WALL_GAP_M
            walls = [  # (outward normal yaw for local +y, fixed coordinate axis, value)
                (-math.pi / 2, 1, lo[1]), (math.pi / 2, 1, hi[1]), (math.pi, 0, lo[0]), (0.0, 0, hi[0]),
            ]  # fmt: skip
            if wall:
                # local +y (the back) points to the wall: R(yaw)·(0,1) = outward wall normal
                ny_yaw, axis, value = walls[int(rng.integers(0, 4))]
                yaw = ny_yaw - math.pi / 2
                pos = np.empty(2)
                pos[axis] = value - math.copysign(half[1], value - (lo[axis] + hi[axis]) / 2)
                other = 1 - axis
                if hi[other] - lo[other] < 2 * half[0]:
                    continue
                pos[other] = rng.uniform(lo[other] + half[0], hi[other] - half[0])
            else:
                yaw = rng.uniform(-math.pi, math.pi)
                pos = rng.uniform(lo, hi)
            quad = _footprint(np.append(pos, 0.0), half, yaw)
            if (quad < lo - 1e-9).any() or (quad > hi + 1e-9).any():
                continue
            if not keep_clear(quad):
                continue
            grown = _footprint(np.append(pos, 0.0), half + OBJECT_GAP_M / 2, yaw)
            if any(_rects_overlap(grown, q) for _, q, _ in placed):
                continue
            break
        else:
            continue
        R = yaw_matrix(yaw)
        world_parts = []
        for m, f in parts:
            m = m.copy()
            m.vertices = m.vertices @ R.T + np.append(pos, origin[2])[None]
            world_parts.append((m, f))
        grown = _footprint(np.append(pos, 0.0), half + OBJECT_GAP_M / 2, yaw)
        obj = RoomObject(
            object_id=0, label=label, parts=world_parts, colour=np.zeros(3), yaw=yaw,
            position=np.append(pos, origin[2]), local_extent=vmax - vmin,
            local_centre=0.5 * (vmin + vmax),
            axis_order=[(0, 1, 2), (1, 2, 0), (2, 0, 1)][int(rng.integers(0, 3))],
            pattern={"kx": rng.uniform(8, 30), "ky": rng.uniform(8, 30), "kz": rng.uniform(8, 30),
                     "phase": rng.uniform(0, 2 * math.pi)},
        )  # fmt: skip
        placed.append((label, grown, obj))
        counts[label] = counts.get(label, 0) + 1
    if len(placed) < 8:
        raise RuntimeError(f"synthetic room: only {len(placed)} objects fit (size {size.tolist()})")
    objects = [o for _, _, o in placed]
    for i, (o, c) in enumerate(zip(objects, _palette(rng, len(objects)), strict=True)):
        o.object_id = i + 1
        o.colour = c
    return objects
