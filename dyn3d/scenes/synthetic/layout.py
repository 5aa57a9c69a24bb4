"""The layout of an embedded room or hall (its shell and its capture ring), and :func:`build_room`.

:func:`build_room` draws everything from one seeded generator, in a fixed order, so the same seed
gives the same scene; a corridor or an apartment it hands to
:func:`~dyn3d.scenes.synthetic.kinds.build_walk_scene`. The furniture placement both share lives in
:mod:`~dyn3d.scenes.synthetic.placement`, the in-memory scene in :mod:`~dyn3d.scenes.synthetic.room`
(both re-exported here); :mod:`dyn3d.scenes.synthetic.writer` writes a scene to disk.
"""

from __future__ import annotations

import colorsys
import math

import numpy as np

from dyn3d.scenes.synthetic.capture_poses import NUM_CAPTURES, c2w_from_heading
from dyn3d.scenes.synthetic.furniture import RoomObject
from dyn3d.scenes.synthetic.kinds import build_walk_scene
from dyn3d.scenes.synthetic.placement import (
    OBJECT_GAP_M,
    RING_CLEARANCE_M,
    WALL_GAP_M,
    place_objects,
)
from dyn3d.scenes.synthetic.room import Room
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

#: Capture ring: an ellipse with semi-axes RING_FRACTION × room size, kept free of furniture.
RING_FRACTION = 0.22
#: Capture ring of a hall (semi-axes HALL_RING_FRACTION × hall size): a longer path (the 5 m Δd
#: bucket) that still leaves a 2–4 m band between ring and walls for the furniture.
HALL_RING_FRACTION = 0.33
#: Scene kinds of the generator (``make_room(kind=...)``, ``dyn3d scene make --kind``).
KINDS: tuple[str, ...] = ("room", "apartment", "corridor", "hall")
#: The default mix of ``bench build --synthetic N``: seed s gets DEFAULT_KIND_MIX[s % 4].
DEFAULT_KIND_MIX: tuple[str, ...] = ("room", "apartment", "corridor", "hall")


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
        poses.append(c2w_from_heading(p, yaw, pitch, roll))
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
    objects = place_objects(rng, origin, size, centre, ring_semi, n_range=(14, 23) if hall else (8, 16))
    bad = np.zeros(NUM_CAPTURES, dtype=bool)
    bad[rng.choice(np.arange(1, NUM_CAPTURES - 1), size=2, replace=False)] = True
    test_c2w = _captures(rng, centre, ring_semi * 0.9, 4, inward=hall)
    return Room(int(seed), scene_id or room_scene_id(seed, kind), size, origin, planes, objects,
                capture_c2w, bad, test_c2w, noise, kind=kind, ring_semi=ring_semi)  # fmt: skip
