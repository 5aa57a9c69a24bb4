"""The layout of an embedded room: its shell, its furniture placement and its capture walk.

:func:`build_room` draws everything from one seeded generator, in a fixed order, so the same seed
gives the same room; :mod:`dyn3d.scenes.synthetic.writer` writes it to disk.
"""

from __future__ import annotations

import colorsys
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dyn3d.scenes.synthetic.furniture import (
    CATEGORIES,
    REPEATABLE,
    Parts,
    floor_aligned,
    yaw_matrix,
)
from dyn3d.scenes.synthetic.textures import Noise, Plane

__all__ = [
    "DEFAULT_KIND_MIX",
    "HALL_RING_FRACTION",
    "KINDS",
    "NUM_CAPTURES",
    "OBJECT_GAP_M",
    "RING_CLEARANCE_M",
    "RING_FRACTION",
    "WALL_GAP_M",
    "Room",
    "RoomObject",
    "build_room",
    "default_kind",
    "room_scene_id",
]

#: Capture frames of the walk around the ring (two of them are flagged ``is_bad``).
NUM_CAPTURES = 64
#: Capture ring: an ellipse with semi-axes RING_FRACTION × room size, kept free of furniture.
RING_FRACTION = 0.22
RING_CLEARANCE_M = 0.45
#: Capture ring of a hall (semi-axes HALL_RING_FRACTION × hall size): a longer path (the 5 m Δd
#: bucket) that still leaves a 2–4 m band between ring and walls for the furniture.
HALL_RING_FRACTION = 0.33
#: Scene kinds of the generator (``make_room(kind=...)``, ``dyn3d scene make --kind``).
KINDS: tuple[str, ...] = ("room", "apartment", "corridor", "hall")
#: The default mix of ``bench build --synthetic N``: seed s gets DEFAULT_KIND_MIX[s % 4].
DEFAULT_KIND_MIX: tuple[str, ...] = ("room", "apartment", "corridor", "hall")
WALL_GAP_M = 0.03
OBJECT_GAP_M = 0.10


def room_scene_id(seed: int, kind: str = "room") -> str:
    """Default scene id of the scene of ``seed`` and ``kind``: the folder name ``make_room`` writes.

    A room keeps the id it always had; the other kinds name themselves, so a folder of mixed
    scenes never holds two scenes under one id.

    Example:
        >>> room_scene_id(7), room_scene_id(7, "hall")
        ('synth_00007', 'synth_hall_00007')
    """
    return f"synth_{int(seed):05d}" if kind == "room" else f"synth_{kind}_{int(seed):05d}"


def default_kind(seed: int) -> str:
    """Kind of scene ``seed`` in the default mix of ``bench build --synthetic N``: :data:`DEFAULT_KIND_MIX`
    cycled by seed (seeds 0–11 give three of each kind).

    Example:
        >>> [default_kind(s) for s in range(5)]
        ['room', 'apartment', 'corridor', 'hall', 'room']
    """
    return DEFAULT_KIND_MIX[int(seed) % len(DEFAULT_KIND_MIX)]


@dataclass
class RoomObject:
    """One placed piece of furniture: its parts in the world, base colour, pose and local box."""

    object_id: int
    label: str
    parts: Parts  # in the world
    colour: np.ndarray  # base RGB in [0, 1]
    yaw: float
    position: np.ndarray  # footprint centre on the floor
    local_extent: np.ndarray  # [3] full extents in the object frame
    local_centre: np.ndarray  # [3] box centre in the object frame
    axis_order: tuple[int, int, int]
    pattern: dict[str, float]


@dataclass
class Room:
    """Everything :func:`~dyn3d.scenes.synthetic.make_room` writes, in the metric world (z up, m)."""

    seed: int
    scene_id: str
    size: np.ndarray  # [3] width (x), depth (y), height (z)
    origin: np.ndarray  # [3] room corner (min x, min y, floor)
    planes: list[Plane]
    objects: list[RoomObject]
    capture_c2w: np.ndarray  # [M, 4, 4] OpenCV
    capture_bad: np.ndarray  # [M] bool (is_bad)
    test_c2w: np.ndarray  # [T, 4, 4] OpenCV
    noise: Noise = field(repr=False)
    gaussian_spacing: float = 0.0
    kind: str = "room"
    #: semi-axes of the elliptic capture ring (room, hall); None for a walk (corridor, apartment)
    ring_semi: np.ndarray | None = None
    #: [P, 2] dense points of the capture walk (corridor, apartment), kept free of furniture
    walk: np.ndarray | None = None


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


def _outside_ring(quad: np.ndarray, centre: np.ndarray, semi: np.ndarray) -> bool:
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


def _shell(rng: np.random.Generator, origin: np.ndarray, size: np.ndarray) -> list[Plane]:
    W, D, H = size
    x0, y0, z0 = origin
    ex, ey, ez = np.eye(3)
    if rng.random() < 0.6:
        floor_style = {
            "kind": "wood",
            "base": np.array(colorsys.hsv_to_rgb(rng.uniform(0.06, 0.1), rng.uniform(0.45, 0.6), rng.uniform(0.55, 0.7))),
            "plank_width": rng.uniform(0.14, 0.22),
            "plank_length": rng.uniform(0.9, 1.4),
        }
    else:
        floor_style = {
            "kind": "tiles",
            "base": np.array(colorsys.hsv_to_rgb(rng.random(), rng.uniform(0.05, 0.2), rng.uniform(0.6, 0.8))),
            "tile": rng.uniform(0.4, 0.6),
        }
    planes = [
        Plane("floor", "floor", np.array([x0, y0, z0]), ex, ey, (W, D), ez.copy(), floor_style),
        Plane("ceiling", "ceiling", np.array([x0, y0 + D, z0 + H]), ex, -ey, (W, D), -ez,
               {"base": np.array([0.86, 0.86, 0.84])}),
    ]  # fmt: skip
    wall_hue = rng.random()
    # four walls, inward normals; e1 runs along the wall, e2 = +z
    walls = [
        ("wall_south", np.array([x0, y0, z0]), ex, W, ey),
        ("wall_east", np.array([x0 + W, y0, z0]), ey, D, -ex),
        ("wall_north", np.array([x0 + W, y0 + D, z0]), -ex, W, -ey),
        ("wall_west", np.array([x0, y0 + D, z0]), -ey, D, ex),
    ]
    for k, (name, o, e1, length, n) in enumerate(walls):
        posters = []
        for _ in range(int(rng.integers(1, 4))):
            pw, ph = rng.uniform(0.5, 1.1), rng.uniform(0.4, 0.9)
            if length - pw < 0.4:
                continue
            posters.append({
                "rect": (rng.uniform(0.2, length - pw - 0.2), rng.uniform(1.2, max(1.25, H - ph - 0.25)), pw, ph),
                "cell": rng.uniform(0.08, 0.16),
                "colour_a": np.array(colorsys.hsv_to_rgb(rng.random(), rng.uniform(0.5, 0.9), rng.uniform(0.5, 0.9))),
                "colour_b": np.array(colorsys.hsv_to_rgb(rng.random(), rng.uniform(0.0, 0.3), rng.uniform(0.85, 1.0))),
            })  # fmt: skip
        style = {
            "base": np.array(colorsys.hsv_to_rgb((wall_hue + 0.07 * k) % 1.0, rng.uniform(0.08, 0.2), rng.uniform(0.78, 0.9))),
            "wainscot": rng.uniform(0.7, 1.0),
            "wainscot_colour": np.array(colorsys.hsv_to_rgb((wall_hue + 0.5) % 1.0, rng.uniform(0.15, 0.3), rng.uniform(0.45, 0.6))),
            "posters": posters,
        }  # fmt: skip
        planes.append(Plane(name, "wall", o, e1, ez.copy(), (length, H), n, style))
    return planes


def _place_objects(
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
            return _outside_ring(quad, ring_centre, clearance)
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


def _c2w_from_heading(position: np.ndarray, yaw: float, pitch: float, roll: float) -> np.ndarray:
    """OpenCV camera-to-world for a heading (about +z), pitch (up positive) and roll."""
    z = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)])
    x = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    y = np.cross(z, x)
    c, s = math.cos(roll), math.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    out = np.eye(4)
    out[:3, 0], out[:3, 1], out[:3, 2], out[:3, 3] = x, y, z, position
    return out


def _captures(
    rng: np.random.Generator,
    ring_centre: np.ndarray,
    ring_semi: np.ndarray,
    n: int,
    *,
    inward: bool = False,
    height: tuple[float, float] = (1.35, 1.6),
) -> np.ndarray:
    """A walk once around the capture ring, looking outward (or ``inward``) with a sweeping heading.

    A hall looks inward: its furniture stands between the ring and the far walls, so a view across
    the hall holds many objects (a room looks outward at the nearby walls and their furniture).
    """
    theta0 = rng.uniform(-math.pi, math.pi)
    direction = 1.0 if rng.random() < 0.5 else -1.0
    sweep_phase = rng.uniform(0, 2 * math.pi)
    poses = []
    for i in range(n):
        th = theta0 + direction * 2 * math.pi * 0.92 * i / n
        r = 1.0 + rng.uniform(-0.04, 0.04)
        p = np.array([ring_centre[0] + r * ring_semi[0] * math.cos(th),
                      ring_centre[1] + r * ring_semi[1] * math.sin(th),
                      rng.uniform(*height)])  # fmt: skip
        yaw = th + (math.pi if inward else 0.0) + math.radians(50.0) * math.sin(3.0 * th + sweep_phase) + rng.uniform(-0.05, 0.05)
        pitch = math.radians(rng.uniform(-25.0, -8.0))
        roll = math.radians(rng.uniform(-2.0, 2.0))
        poses.append(_c2w_from_heading(p, yaw, pitch, roll))
    return np.stack(poses)


def build_room(seed: int, *, scene_id: str | None = None, kind: str = "room") -> Room:
    """Build (in memory) the scene of ``seed`` and ``kind``: shell, objects, capture poses.

    ``kind`` is one of :data:`KINDS` (see ``make_room``); "room" is the original single room and
    keeps its exact random stream, so its files are byte-identical to those written before kinds.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {list(KINDS)}, got {kind!r}")
    rng = np.random.Generator(np.random.PCG64(int(seed)))
    if kind in ("corridor", "apartment"):
        from dyn3d.scenes.synthetic.kinds import build_walk_scene

        return build_walk_scene(rng, int(seed), scene_id or room_scene_id(seed, kind), kind)
    hall = kind == "hall"
    if hall:  # an open hall of 15–25 m: a wider ring, more furniture, views across the floor
        size = np.array([rng.uniform(15.0, 25.0), rng.uniform(12.0, 20.0), rng.uniform(3.5, 5.0)])
        origin = np.array([rng.uniform(-4.0, 4.0), rng.uniform(-4.0, 4.0), 0.0])
    else:
        size = np.array([rng.uniform(4.0, 8.0), rng.uniform(4.0, 8.0), rng.uniform(2.5, 3.0)])
        origin = np.array([rng.uniform(-2.0, 2.0), rng.uniform(-2.0, 2.0), 0.0])
    planes = _shell(rng, origin, size)
    noise = Noise(rng)
    centre = origin + size / 2
    ring_semi = (HALL_RING_FRACTION if hall else RING_FRACTION) * size[:2]
    capture_c2w = _captures(rng, centre, ring_semi, NUM_CAPTURES, inward=hall)
    # The capture ring (inflated by RING_CLEARANCE_M) is kept free of furniture. The smooth path
    # (K-means of these poses) runs along it, and the rotation and translation trajectories start
    # inside it and stay inside it (the translation covers 0.35 of the room depth from the ring
    # toward the centre: 1.6 ring semi-axes in a room, 1.06 in a hall, so it ends before the
    # opposite side of the ring, geometry.md §5.5).
    objects = _place_objects(rng, origin, size, centre, ring_semi, n_range=(14, 23) if hall else (8, 16))
    bad = np.zeros(NUM_CAPTURES, dtype=bool)
    bad[rng.choice(np.arange(1, NUM_CAPTURES - 1), size=2, replace=False)] = True
    test_c2w = _captures(rng, centre, ring_semi * 0.9, 4, inward=hall)
    return Room(int(seed), scene_id or room_scene_id(seed, kind), size, origin, planes, objects,
                capture_c2w, bad, test_c2w, noise, kind=kind, ring_semi=ring_semi)  # fmt: skip
