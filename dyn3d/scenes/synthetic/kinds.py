"""Walk-captured scene kinds: a long corridor and a two-room apartment joined by a corridor.

A room and a hall are captured on an elliptic ring (:mod:`dyn3d.scenes.synthetic.layout`); these
two kinds are captured on a walk, a polyline through the scene that the camera follows looking
ahead with a sweeping heading, as a person walks a corridor or from one room to the next. The walk
is kept free of furniture (:data:`WALK_CLEARANCE_M` either side), so the smooth path (K-means of
the capture centres), the rotation at the centre of the scene box and the translation from the
walk's start toward that centre all pass through free space (geometry.md §5).

* **corridor**: one box, 12–28 m long and 2.8–3.8 m wide; the walk runs along its axis with a
  gentle lateral wave, from 1 m after one end to 1 m before the other (a straight path of
  10–26 m: the 2 m and 5 m Δd buckets).
* **apartment**: room A (4–6 m wide, 4.5–7 m deep), a corridor (2.5–4.5 m long, 1.6–2.2 m wide) and room B in a
  row, each room joined to the corridor by a doorway (the corridor's width, 2.1 m high, a lintel
  above it), 10.5–16.5 m in all. The walk crosses room A on a curve, the corridor on its axis and
  room B on a curve. The rooms' widths differ by less than the corridor's length, so the centre of the
  scene box, where the rotation video turns, always lies in the corridor.

Furniture stands only in rooms (the corridor of an apartment stays empty), drawn by the same
placement as a room's (:func:`~dyn3d.scenes.synthetic.placement.place_objects`) with the walk's keep-out in place of the ring's.
"""

from __future__ import annotations

import colorsys
import math
from collections.abc import Callable

import numpy as np

from dyn3d.scenes.synthetic.capture_poses import NUM_CAPTURES, c2w_from_heading
from dyn3d.scenes.synthetic.placement import place_objects
from dyn3d.scenes.synthetic.room import Room
from dyn3d.scenes.synthetic.textures import Noise, Plane

__all__ = ["DOOR_HEIGHT_M", "WALK_CLEARANCE_M", "build_walk_scene", "walk_points"]

#: Free space either side of a capture walk (metres), per kind: the ring's 0.45 m clearance plus room
#: for the smooth path, which cuts the apartment walk's corners by a few decimetres (the corridor's
#: walk is nearly straight, and a wider keep-out would leave no floor for furniture).
WALK_CLEARANCE_M: dict[str, float] = {"corridor": 0.5, "apartment": 0.8}
#: Height of an apartment's doorways (metres).
DOOR_HEIGHT_M = 2.1


def walk_points(waypoints: np.ndarray, spacing: float = 0.05) -> np.ndarray:
    """Dense points ``[P, 2]`` along a polyline of ``waypoints [W, 2]``, about ``spacing`` apart.

    Example:
        >>> walk_points(np.array([[0.0, 0.0], [1.0, 0.0]]), 0.25).tolist()
        [[0.0, 0.0], [0.25, 0.0], [0.5, 0.0], [0.75, 0.0], [1.0, 0.0]]
    """
    seg = np.diff(waypoints, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(seg, axis=1))])
    t = np.linspace(0.0, s[-1], max(2, int(math.ceil(s[-1] / spacing)) + 1))
    return np.stack([np.interp(t, s, waypoints[:, 0]), np.interp(t, s, waypoints[:, 1])], -1)


def _clear_of(points: np.ndarray, clearance: float) -> Callable[[np.ndarray], bool]:
    """The keep-out test of :func:`~dyn3d.scenes.synthetic.placement.place_objects`: a footprint quad [4, 2] at least ``clearance``
    from every one of ``points`` [P, 2], none of them inside it."""

    def keep_clear(quad: np.ndarray) -> bool:
        t = np.linspace(0.0, 1.0, 25)[:, None]
        edge = np.concatenate([quad[i][None] * (1 - t) + quad[(i + 1) % 4][None] * t for i in range(4)])
        d2 = ((edge[:, None, :] - points[None]) ** 2).sum(-1)
        if d2.min() < clearance**2:
            return False
        # a piece wider than twice the clearance could straddle the walk: no walk point inside it
        e = np.roll(quad, -1, axis=0) - quad
        rel = points[:, None, :] - quad[None]
        cross = e[None, :, 0] * rel[..., 1] - e[None, :, 1] * rel[..., 0]
        return not ((cross > 0).all(1) | (cross < 0).all(1)).any()

    return keep_clear


def _walk_captures(
    rng: np.random.Generator, waypoints: np.ndarray, n: int, height: tuple[float, float] = (1.35, 1.6)
) -> np.ndarray:
    """``n`` capture poses at equal arc length along the walk, looking ahead with a ±50° sweep."""
    pts = walk_points(waypoints)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    sweep_phase = rng.uniform(0, 2 * math.pi)
    sweeps = rng.uniform(2.0, 4.0)  # sweeps of the heading over the whole walk
    poses = []
    for i in range(n):
        u = s[-1] * i / (n - 1)
        j = min(int(np.searchsorted(s, u, side="right")) - 1, len(pts) - 2)
        p = pts[j] + (pts[j + 1] - pts[j]) * ((u - s[j]) / max(seg[j], 1e-12))
        ahead = math.atan2(*(pts[j + 1] - pts[j])[::-1])
        yaw = ahead + math.radians(50.0) * math.sin(2 * math.pi * sweeps * i / n + sweep_phase) + rng.uniform(-0.05, 0.05)
        pitch = math.radians(rng.uniform(-25.0, -8.0))
        roll = math.radians(rng.uniform(-2.0, 2.0))
        poses.append(c2w_from_heading(np.array([p[0], p[1], rng.uniform(*height)]), yaw, pitch, roll))
    return np.stack(poses)


def _floor_style(rng: np.random.Generator) -> dict:
    if rng.random() < 0.6:
        return {"kind": "wood",
                "base": np.array(colorsys.hsv_to_rgb(rng.uniform(0.06, 0.1), rng.uniform(0.45, 0.6), rng.uniform(0.55, 0.7))),
                "plank_width": rng.uniform(0.14, 0.22), "plank_length": rng.uniform(0.9, 1.4)}  # fmt: skip
    return {"kind": "tiles",
            "base": np.array(colorsys.hsv_to_rgb(rng.random(), rng.uniform(0.05, 0.2), rng.uniform(0.6, 0.8))),
            "tile": rng.uniform(0.4, 0.6)}  # fmt: skip


def _wall_style(rng: np.random.Generator, hue: float, length: float, height: float, posters: bool) -> dict:
    items = []
    for _ in range(int(rng.integers(1, 4)) if posters else 0):
        pw, ph = rng.uniform(0.5, 1.1), rng.uniform(0.4, 0.9)
        if length - pw < 0.4:
            continue
        items.append({
            "rect": (rng.uniform(0.2, length - pw - 0.2), rng.uniform(1.2, max(1.25, height - ph - 0.25)), pw, ph),
            "cell": rng.uniform(0.08, 0.16),
            "colour_a": np.array(colorsys.hsv_to_rgb(rng.random(), rng.uniform(0.5, 0.9), rng.uniform(0.5, 0.9))),
            "colour_b": np.array(colorsys.hsv_to_rgb(rng.random(), rng.uniform(0.0, 0.3), rng.uniform(0.85, 1.0))),
        })  # fmt: skip
    return {
        "base": np.array(colorsys.hsv_to_rgb(hue % 1.0, rng.uniform(0.08, 0.2), rng.uniform(0.78, 0.9))),
        "wainscot": rng.uniform(0.7, 1.0),
        "wainscot_colour": np.array(colorsys.hsv_to_rgb((hue + 0.5) % 1.0, rng.uniform(0.15, 0.3), rng.uniform(0.45, 0.6))),
        "posters": items,
    }  # fmt: skip


class _Shell:
    """Accumulates the planes of a multi-cell shell: floors, ceilings, walls with doorways."""

    def __init__(self, rng: np.random.Generator, height: float) -> None:
        self.rng, self.H, self.planes = rng, height, []
        self.floor = _floor_style(rng)
        self.hue = rng.random()

    def cell(self, name: str, lo: np.ndarray, hi: np.ndarray) -> None:
        ex, ey, ez = np.eye(3)
        W, D = hi - lo
        self.planes.append(Plane(f"floor_{name}", "floor", np.array([lo[0], lo[1], 0.0]), ex, ey, (W, D), ez.copy(),
                                 self.floor))  # fmt: skip
        self.planes.append(Plane(f"ceiling_{name}", "ceiling", np.array([lo[0], hi[1], self.H]), ex, -ey, (W, D), -ez,
                                 {"base": np.array([0.86, 0.86, 0.84])}))  # fmt: skip

    def wall(self, name: str, a: np.ndarray, b: np.ndarray, normal: np.ndarray,
             doors: list[tuple[float, float]] = ()) -> None:  # fmt: skip
        """Wall from floor point ``a`` to ``b`` (inward ``normal``) with doorway intervals along it."""
        ez = np.array([0.0, 0.0, 1.0])
        length = float(np.linalg.norm(b - a))
        e1 = np.append((b - a) / length, 0.0)
        o = np.append(a, 0.0)
        cuts, start = [], 0.0
        for d0, d1 in sorted(doors):
            cuts.append((start, d0, 0.0, self.H))
            cuts.append((d0, d1, DOOR_HEIGHT_M, self.H))  # the lintel over the doorway
            start = d1
        cuts.append((start, length, 0.0, self.H))
        hue = self.hue + 0.07 * len(self.planes)
        for k, (u0, u1, v0, v1) in enumerate(c for c in cuts if c[1] - c[0] > 1e-6):
            full = v0 == 0.0
            style = _wall_style(self.rng, hue, u1 - u0, v1 - v0, posters=full)
            if not full:  # a lintel: no wainscot band below its own bottom edge
                style["wainscot"] = -1.0
            self.planes.append(Plane(f"wall_{name}_{k}", "wall", o + e1 * u0 + ez * v0, e1, ez.copy(),
                                     (u1 - u0, v1 - v0), np.append(normal, 0.0), style))  # fmt: skip


def _corridor(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, _Shell, list, np.ndarray]:
    L, Wd, H = rng.uniform(12.0, 28.0), rng.uniform(2.8, 3.8), rng.uniform(2.5, 3.0)
    origin = np.array([rng.uniform(-2.0, 2.0), rng.uniform(-2.0, 2.0), 0.0])
    lo, hi = origin[:2], origin[:2] + [L, Wd]
    shell = _Shell(rng, H)
    shell.cell("corridor", lo, hi)
    x0, y0 = lo
    x1, y1 = hi
    shell.wall("south", np.array([x0, y0]), np.array([x1, y0]), np.array([0.0, 1.0]))
    shell.wall("east", np.array([x1, y0]), np.array([x1, y1]), np.array([-1.0, 0.0]))
    shell.wall("north", np.array([x1, y1]), np.array([x0, y1]), np.array([0.0, -1.0]))
    shell.wall("west", np.array([x0, y1]), np.array([x0, y0]), np.array([1.0, 0.0]))
    cy = (y0 + y1) / 2
    amp = rng.uniform(0.0, 0.2) * rng.choice([-1.0, 1.0])
    xs = np.linspace(x0 + 1.0, x1 - 1.0, 9)
    waypoints = np.stack([xs, cy + amp * np.sin(np.linspace(0.0, 2 * math.pi, 9))], -1)
    size = np.array([L, Wd, H])
    return origin, size, shell, [(lo, hi)], waypoints


def _apartment(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, _Shell, list, np.ndarray]:
    # 10.5–16.5 m in all: about half the translations (0.35 of the length over 7 keyframe gaps) fall
    # in the 0.5 m Δd bucket and half in the 1 m one; the walk through both rooms reaches 2 m
    WA, DA = rng.uniform(4.0, 6.0), rng.uniform(4.5, 7.0)
    LC, WC = rng.uniform(2.5, 4.5), rng.uniform(1.6, 2.2)
    WB, DB = rng.uniform(4.0, 6.0), rng.uniform(4.5, 7.0)
    H = rng.uniform(2.5, 3.0)
    origin = np.array([rng.uniform(-2.0, 2.0), rng.uniform(-2.0, 2.0), 0.0])
    D = max(DA, DB)
    x0, cy = origin[0], origin[1] + D / 2
    xa, xc, xb = x0 + WA, x0 + WA + LC, x0 + WA + LC + WB
    A = (np.array([x0, cy - DA / 2]), np.array([xa, cy + DA / 2]))
    C = (np.array([xa, cy - WC / 2]), np.array([xc, cy + WC / 2]))
    B = (np.array([xc, cy - DB / 2]), np.array([xb, cy + DB / 2]))
    shell = _Shell(rng, H)
    for name, (lo, hi) in (("room_a", A), ("corridor", C), ("room_b", B)):
        shell.cell(name, lo, hi)
    # room A: doorway in its east wall, where the corridor meets it (along the wall from south to north)
    shell.wall("a_south", A[0], np.array([xa, A[0][1]]), np.array([0.0, 1.0]))
    door_a = (cy - WC / 2 - A[0][1], cy + WC / 2 - A[0][1])
    shell.wall("a_east", np.array([xa, A[0][1]]), A[1], np.array([-1.0, 0.0]), [door_a])
    shell.wall("a_north", A[1], np.array([x0, A[1][1]]), np.array([0.0, -1.0]))
    shell.wall("a_west", np.array([x0, A[1][1]]), A[0], np.array([1.0, 0.0]))
    shell.wall("c_south", C[0], np.array([xc, C[0][1]]), np.array([0.0, 1.0]))
    shell.wall("c_north", C[1], np.array([xa, C[1][1]]), np.array([0.0, -1.0]))
    shell.wall("b_south", B[0], np.array([xb, B[0][1]]), np.array([0.0, 1.0]))
    shell.wall("b_east", np.array([xb, B[0][1]]), B[1], np.array([-1.0, 0.0]))
    shell.wall("b_north", B[1], np.array([xc, B[1][1]]), np.array([0.0, -1.0]))
    door_b = (B[1][1] - (cy + WC / 2), B[1][1] - (cy - WC / 2))  # along the wall from north to south
    shell.wall("b_west", np.array([xc, B[1][1]]), B[0], np.array([1.0, 0.0]), [door_b])
    s = rng.choice([-1.0, 1.0])
    waypoints = np.array([
        [x0 + 1.0, cy], [x0 + 0.5 * WA, cy + s * 0.22 * DA], [xa - 0.9, cy], [xc + 0.9, cy],
        [xc + 0.5 * WB, cy - s * 0.22 * DB], [xb - 1.0, cy],
    ])  # fmt: skip
    size = np.array([xb - x0, D, H])
    return origin, size, shell, [A, B], waypoints


def build_walk_scene(rng: np.random.Generator, seed: int, scene_id: str, kind: str) -> Room:
    """The corridor or apartment of ``seed`` (the module docstring), drawn from ``rng``."""
    origin, size, shell, cells, waypoints = (_corridor if kind == "corridor" else _apartment)(rng)
    noise = Noise(rng)
    capture_c2w = _walk_captures(rng, waypoints, NUM_CAPTURES)
    walk = walk_points(waypoints)
    centre = origin + size / 2
    # keep-out: the walk, and the straight line from its start to the scene centre (the
    # translation video's path) extended a little past the centre
    start = waypoints[0]
    line = walk_points(np.stack([start, start + 1.15 * (centre[:2] - start)]))
    keep = np.concatenate([walk, line])
    objects = place_objects(rng, origin, size, centre, np.zeros(2), n_range=(8, 16) if kind == "corridor" else (10, 18),
                             cells=cells, keep_clear=_clear_of(keep, WALK_CLEARANCE_M[kind]))  # fmt: skip
    bad = np.zeros(NUM_CAPTURES, dtype=bool)
    bad[rng.choice(np.arange(1, NUM_CAPTURES - 1), size=2, replace=False)] = True
    test_c2w = _walk_captures(rng, waypoints[::-1].copy(), 4)
    return Room(seed, scene_id, size, origin, shell.planes, objects, capture_c2w, bad, test_c2w, noise,
                kind=kind, walk=walk)  # fmt: skip
