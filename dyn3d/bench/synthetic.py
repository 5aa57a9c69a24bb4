"""An embedded, procedural furnished room written in the ScanNet++ + splatfacto on-disk layout.

:func:`make_room` builds a room from a seed and writes it exactly as a real scene is laid out, so the
demo and the tests go through :func:`dyn3d.bench.scannetpp.load_scene` like real data::

    <out_dir>/<scene_id>/
      scans/mesh_aligned_0.05.ply         binary PLY, vertex colours from the textures
      scans/segments.json                 segIndices (one segment per primitive part)
      scans/segments_anno.json            segGroups: objects + wall/floor/ceiling (background)
      dslr/nerfstudio/transforms.json     pseudo-capture poses (OpenGL c2w), is_bad, test_frames
      dslr/train_test_lists.json
      splatfacto/                         splat PLY + dataparser_transforms.json + config.yml
      synthetic_room.json                 generator facts: seed, sizes, object colours, counts

The room: a box shell 4–8 m on each side (2.5–3 m high) with procedurally textured floor (wood planks
or tiles), walls (noise, wainscot band, posters with checker patterns) and ceiling (tile grid), so
that optical flow and feature trackers have structure to follow; 8–15 labelled objects of distinct
categories (two or three categories appear twice) built from trimesh primitives, resting on the
floor, non-overlapping, and kept out of the capture ring so that the counterfactual trajectories
(geometry.md §5) never pass through furniture. Every object instance has its own saturated base
colour (evenly spaced hues) modulated by a texture and a fixed directional shading, so its pixels
are recognisable in renders.

Gaussians are sampled on every surface (jittered grid on the shell, area-stratified on the parts),
flattened along the surface normal, coloured by the same texture (degree-0 SH), and written in a
nerfstudio-normalised frame with a genuine ``dataparser_transforms.json`` (orientation "up",
centring on the poses, auto-scale), so the full metric ↔ normalised chain is exercised.

Same seed → byte-identical files; different seeds → different rooms.
"""

from __future__ import annotations

import colorsys
import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "CATEGORIES",
    "DEFAULT_NUM_GAUSSIANS",
    "GENERATOR_NAME",
    "GENERATOR_VERSION",
    "Room",
    "build_room",
    "make_room",
    "room_scene_id",
]

GENERATOR_NAME = "dyn3d.bench.synthetic"
GENERATOR_VERSION = "1"

#: Default Gaussian budget of a room. A 6 × 6 m room then has about 7.5 cm between neighbours, enough
#: for 160–320 px renders, and renders quickly on 2 CPU cores (docs/scenes.md).
DEFAULT_NUM_GAUSSIANS = 32_000

SH_C0 = 0.28209479177387814
#: Capture camera (pinhole, ScanNet++ DSLR resolution); fx = 0.6·w → 79.6° horizontal field of view.
CAPTURE_WIDTH, CAPTURE_HEIGHT = 1752, 1168
CAPTURE_FOCAL = 0.6 * CAPTURE_WIDTH
NUM_CAPTURES = 64
#: Capture ring: an ellipse with semi-axes RING_FRACTION × room size, kept free of furniture.
RING_FRACTION = 0.22
RING_CLEARANCE_M = 0.45
WALL_GAP_M = 0.03
OBJECT_GAP_M = 0.10
#: Tangential σ of a surface Gaussian relative to the sampling spacing (normal σ: NORMAL_SIGMA_M).
#: 0.7 closes the gaps of the jittered grid (alpha ≈ 1 on surfaces) without smearing the texture.
SIGMA_FACTOR = 0.7
NORMAL_SIGMA_M = 0.004
LIGHT_DIR = np.array([0.35, 0.55, 0.76]) / np.linalg.norm([0.35, 0.55, 0.76])


def room_scene_id(seed: int) -> str:
    """Default scene id of the room of ``seed`` (the folder name written by :func:`make_room`)."""
    return f"synth_{int(seed):05d}"


# --------------------------------------------------------------------------------------------
# textures


class _Noise:
    """Seeded 2-D value noise on a lattice (bilinear, smoothstep), values in [0, 1]."""

    def __init__(self, rng: np.random.Generator, size: int = 128) -> None:
        self.table = rng.random((size, size))
        self.size = size

    def __call__(self, u: np.ndarray, v: np.ndarray, cell: float) -> np.ndarray:
        x, y = u / cell, v / cell
        x0, y0 = np.floor(x), np.floor(y)
        fx, fy = x - x0, y - y0
        fx, fy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
        i0 = x0.astype(np.int64) % self.size
        j0 = y0.astype(np.int64) % self.size
        i1, j1 = (i0 + 1) % self.size, (j0 + 1) % self.size
        t = self.table
        a = t[i0, j0] * (1 - fx) + t[i1, j0] * fx
        b = t[i0, j1] * (1 - fx) + t[i1, j1] * fx
        return a * (1 - fy) + b * fy


def _shade(normals: np.ndarray) -> np.ndarray:
    """Fixed ambient + directional shading factor in [0.78, 1.0] (baked into the colours)."""
    return 0.78 + 0.22 * np.clip(normals @ LIGHT_DIR, 0.0, 1.0)


@dataclass
class _Plane:
    """A textured rectangle of the room shell: origin + u·e1 + v·e2, u ∈ [0, L1], v ∈ [0, L2]."""

    name: str
    label: str
    origin: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    size: tuple[float, float]
    normal: np.ndarray
    style: dict[str, Any]

    def uv(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = points - self.origin
        return d @ self.e1, d @ self.e2


def _floor_colour(plane: _Plane, u: np.ndarray, v: np.ndarray, noise: _Noise) -> np.ndarray:
    st = plane.style
    base = np.asarray(st["base"])
    if st["kind"] == "wood":
        width = st["plank_width"]
        row = np.floor(v / width)
        offset = (row * 0.37 % 1.0) * st["plank_length"]
        col = np.floor((u + offset) / st["plank_length"])
        tone = 0.82 + 0.3 * noise(row * 7.1 + 0.5, col * 3.3 + 0.5, 1.0)
        grain = 0.92 + 0.08 * np.sin(u * 40.0 + 6.0 * noise(u, v, 0.15))
        fv = np.abs(v / width - row - 0.5)
        fu = np.abs((u + offset) / st["plank_length"] - col - 0.5)
        seam = np.where((fv > 0.46) | (fu > 0.49), 0.55, 1.0)
        f = tone * grain * seam
    else:  # tiles
        t = st["tile"]
        iu, iv = np.floor(u / t), np.floor(v / t)
        checker = np.where((iu + iv) % 2 == 0, 1.0, 0.78)
        gu, gv = np.abs(u / t - iu - 0.5), np.abs(v / t - iv - 0.5)
        grout = np.where((gu > 0.47) | (gv > 0.47), 0.5, 1.0)
        f = checker * grout * (0.9 + 0.1 * noise(u, v, 0.12))
    return base[None] * f[:, None]


def _wall_colour(plane: _Plane, u: np.ndarray, v: np.ndarray, noise: _Noise) -> np.ndarray:
    st = plane.style
    base = np.asarray(st["base"])
    f = 0.86 + 0.1 * noise(u, v, 0.35) + 0.06 * noise(u + 31.0, v + 17.0, 0.07)
    col = base[None] * f[:, None]
    band = v < st["wainscot"]
    col[band] = np.asarray(st["wainscot_colour"])[None] * (
        0.85 + 0.15 * np.sin(u[band] * 2 * math.pi / 0.15)[:, None] ** 2
    )
    rim = np.abs(v - st["wainscot"]) < 0.02
    col[rim] *= 0.6
    for poster in st["posters"]:
        u0, v0, pw, ph = poster["rect"]
        inside = (u >= u0) & (u <= u0 + pw) & (v >= v0) & (v <= v0 + ph)
        if not inside.any():
            continue
        pu, pv = u[inside] - u0, v[inside] - v0
        frame = (pu < 0.04) | (pu > pw - 0.04) | (pv < 0.04) | (pv > ph - 0.04)
        cell = poster["cell"]
        chk = (np.floor(pu / cell) + np.floor(pv / cell)) % 2 == 0
        a, b = np.asarray(poster["colour_a"]), np.asarray(poster["colour_b"])
        c = np.where(chk[:, None], a[None], b[None])
        c[frame] = 0.12
        col[inside] = c
    return col


def _ceiling_colour(plane: _Plane, u: np.ndarray, v: np.ndarray, noise: _Noise) -> np.ndarray:
    base = np.asarray(plane.style["base"])
    t = 0.6
    gu, gv = np.abs(u / t - np.floor(u / t) - 0.5), np.abs(v / t - np.floor(v / t) - 0.5)
    grid = np.where((gu > 0.47) | (gv > 0.47), 0.7, 1.0)
    return base[None] * (grid * (0.92 + 0.08 * noise(u, v, 0.2)))[:, None]


def _plane_colour(plane: _Plane, points: np.ndarray, noise: _Noise) -> np.ndarray:
    u, v = plane.uv(points)
    fn = {"floor": _floor_colour, "wall": _wall_colour, "ceiling": _ceiling_colour}[plane.label]
    col = fn(plane, u, v, noise) * _shade(plane.normal[None])[:, None]
    return np.clip(col, 0.0, 1.0)


# --------------------------------------------------------------------------------------------
# objects (trimesh primitives in a local frame: x width, y depth, back at +y, floor at z = 0)


def _box(extents: tuple[float, float, float], centre: tuple[float, float, float]):
    import trimesh

    m = trimesh.creation.box(extents=extents)
    m.apply_translation(centre)
    return m


def _cyl(radius: float, height: float, centre: tuple[float, float, float], sections: int = 16):
    import trimesh

    m = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    m.apply_translation(centre)
    return m


def _sphere(radius: float, centre: tuple[float, float, float]):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=2, radius=radius)
    m.apply_translation(centre)
    return m


def _cone(radius: float, height: float, z0: float):
    import trimesh

    m = trimesh.creation.cone(radius=radius, height=height, sections=16)
    m.apply_translation((0.0, 0.0, z0))
    return m


def _legs(w: float, d: float, h: float, r: float, inset: float) -> list:
    x, y = w / 2 - inset, d / 2 - inset
    return [_cyl(r, h, (sx * x, sy * y, h / 2), 8) for sx in (-1, 1) for sy in (-1, 1)]


def _bed(rng):
    w, d = rng.uniform(1.4, 1.8), rng.uniform(1.9, 2.1)
    parts = [(_box((w, d, 0.45), (0, 0, 0.225)), 1.0)]
    parts.append((_box((w, 0.08, 1.0), (0, d / 2 - 0.04, 0.5)), 0.6))
    parts.append((_box((w * 0.8, 0.35, 0.12), (0, d / 2 - 0.3, 0.51)), 1.25))
    return parts, True


def _sofa(rng, w_range=(1.6, 2.2)):
    w, d = rng.uniform(*w_range), rng.uniform(0.8, 0.95)
    parts = [(_box((w, d, 0.42), (0, 0, 0.21)), 1.0)]
    parts.append((_box((w, 0.2, 0.85), (0, d / 2 - 0.1, 0.425)), 0.8))
    for s in (-1, 1):
        parts.append((_box((0.18, d, 0.6), (s * (w / 2 - 0.09), 0, 0.3)), 0.7))
    return parts, True


def _armchair(rng):
    parts, _ = _sofa(rng, (0.8, 0.95))
    return parts, False


def _table(rng, w_range=(0.9, 1.6), d_range=(0.7, 1.0)):
    w, d, h = rng.uniform(*w_range), rng.uniform(*d_range), rng.uniform(0.72, 0.76)
    parts = [(_box((w, d, 0.04), (0, 0, h - 0.02)), 1.0)]
    parts += [(leg, 0.55) for leg in _legs(w, d, h - 0.04, 0.03, 0.06)]
    return parts, False


def _desk(rng):
    w, d, h = rng.uniform(1.2, 1.6), rng.uniform(0.6, 0.7), 0.74
    parts = [(_box((w, d, 0.04), (0, 0, h - 0.02)), 1.0)]
    parts.append((_box((0.42, d - 0.04, h - 0.04), (w / 2 - 0.23, 0, (h - 0.04) / 2)), 0.7))
    parts += [(leg, 0.55) for leg in _legs(w, d, h - 0.04, 0.025, 0.05)[:2]]
    return parts, True


def _chair(rng):
    s, h = rng.uniform(0.42, 0.5), rng.uniform(0.44, 0.48)
    parts = [(_box((s, s, 0.05), (0, 0, h - 0.025)), 1.0)]
    parts += [(leg, 0.55) for leg in _legs(s, s, h - 0.05, 0.02, 0.04)]
    parts.append((_box((s, 0.05, 0.45), (0, s / 2 - 0.025, h + 0.225)), 0.85))
    return parts, False


def _stool(rng):
    r, h = rng.uniform(0.16, 0.2), rng.uniform(0.45, 0.65)
    parts = [(_cyl(r, 0.05, (0, 0, h - 0.025)), 1.0), (_cyl(0.035, h - 0.05, (0, 0, (h - 0.05) / 2)), 0.55)]
    parts.append((_cyl(r * 0.9, 0.03, (0, 0, 0.015)), 0.55))
    return parts, False


def _tv(rng):
    w, h = rng.uniform(1.0, 1.4), rng.uniform(0.6, 0.8)
    base = 0.75
    parts = [(_box((w, 0.06, h), (0, 0.05, base + h / 2)), 1.0)]
    parts.append((_box((0.1, 0.06, base), (0, 0.05, base / 2)), 0.55))
    parts.append((_box((0.55, 0.35, 0.03), (0, 0.0, 0.015)), 0.55))
    return parts, True


def _lamp(rng):
    h = rng.uniform(1.3, 1.6)
    parts = [(_cyl(0.15, 0.03, (0, 0, 0.015)), 0.55), (_cyl(0.015, h, (0, 0, h / 2 + 0.03)), 0.55)]
    parts.append((_cyl(rng.uniform(0.17, 0.22), 0.3, (0, 0, h + 0.03)), 1.1))
    return parts, False


def _suitcase(rng):
    w, d, h = rng.uniform(0.4, 0.5), rng.uniform(0.22, 0.28), rng.uniform(0.55, 0.7)
    parts = [(_box((w, d, h), (0, 0, h / 2)), 1.0), (_box((0.2, 0.04, 0.12), (0, 0, h + 0.06)), 0.55)]
    return parts, False


def _plant(rng):
    r, h = rng.uniform(0.14, 0.2), rng.uniform(0.28, 0.38)
    parts = [(_cyl(r, h, (0, 0, h / 2)), 0.6)]
    fr = rng.uniform(0.28, 0.38)
    parts.append((_sphere(fr, (0, 0, h + fr * 0.9)), 1.0))
    return parts, False


def _bookshelf(rng):
    w, d, h = rng.uniform(0.8, 1.2), rng.uniform(0.3, 0.36), rng.uniform(1.6, 2.0)
    parts = [(_box((w, d, h), (0, 0, h / 2)), 1.0)]
    n = int(h / 0.38)
    for k in range(1, n + 1):
        parts.append((_box((w * 0.96, 0.02, 0.03), (0, -d / 2 - 0.01, k * h / (n + 1))), 0.5))
    return parts, True


def _cabinet(rng):
    w, d, h = rng.uniform(0.6, 1.0), rng.uniform(0.42, 0.5), rng.uniform(0.8, 1.0)
    parts = [(_box((w, d, h), (0, 0, h / 2)), 1.0)]
    parts.append((_box((0.02, 0.03, 0.25), (0.06, -d / 2 - 0.015, h * 0.6)), 0.4))
    return parts, True


def _nightstand(rng):
    w, d, h = rng.uniform(0.4, 0.5), rng.uniform(0.35, 0.42), rng.uniform(0.5, 0.6)
    parts = [(_box((w, d, h), (0, 0, h / 2)), 1.0), (_box((w * 0.8, 0.02, 0.04), (0, -d / 2 - 0.01, h * 0.7)), 0.45)]
    return parts, True


def _trash_can(rng):
    r, h = rng.uniform(0.13, 0.17), rng.uniform(0.35, 0.45)
    return [(_cyl(r, h, (0, 0, h / 2)), 1.0), (_cyl(r * 1.05, 0.03, (0, 0, h)), 0.6)], False


def _refrigerator(rng):
    w, d, h = rng.uniform(0.6, 0.75), rng.uniform(0.6, 0.7), rng.uniform(1.7, 1.9)
    parts = [(_box((w, d, h), (0, 0, h / 2)), 1.0)]
    parts.append((_box((0.03, 0.04, 0.5), (w / 2 - 0.08, -d / 2 - 0.02, h * 0.7)), 0.45))
    return parts, True


def _box_object(rng):
    s = rng.uniform(0.3, 0.55)
    return [(_box((s, s * rng.uniform(0.7, 1.0), s * rng.uniform(0.6, 1.0)), (0, 0, 0)), 1.0)], False


def _floor_aligned(parts):
    """Shift parts so that the lowest vertex sits on z = 0 (resting on the floor)."""
    zmin = min(float(m.vertices[:, 2].min()) for m, _ in parts)
    for m, _ in parts:
        m.apply_translation((0.0, 0.0, -zmin))
    return parts


#: label → builder(rng) -> (parts [(trimesh, value factor)], against_wall)
CATEGORIES: dict[str, Any] = {
    "bed": _bed,
    "sofa": _sofa,
    "armchair": _armchair,
    "table": _table,
    "desk": _desk,
    "chair": _chair,
    "stool": _stool,
    "tv": _tv,
    "lamp": _lamp,
    "suitcase": _suitcase,
    "plant": _plant,
    "bookshelf": _bookshelf,
    "cabinet": _cabinet,
    "nightstand": _nightstand,
    "trash can": _trash_can,
    "refrigerator": _refrigerator,
    "box": _box_object,
}
#: categories that may appear twice in one room (ambiguous labels for the question filters)
_REPEATABLE = ("chair", "lamp", "plant", "stool", "suitcase", "box", "nightstand", "trash can")


# --------------------------------------------------------------------------------------------
# the room


@dataclass
class RoomObject:
    object_id: int
    label: str
    parts: list  # [(trimesh in world, value factor)]
    colour: np.ndarray  # base RGB in [0, 1]
    yaw: float
    position: np.ndarray  # footprint centre on the floor
    local_extent: np.ndarray  # [3] full extents in the object frame
    local_centre: np.ndarray  # [3] box centre in the object frame
    axis_order: tuple[int, int, int]
    pattern: dict[str, float]


@dataclass
class Room:
    """Everything :func:`make_room` writes, in the metric world (z up, metres)."""

    seed: int
    scene_id: str
    size: np.ndarray  # [3] width (x), depth (y), height (z)
    origin: np.ndarray  # [3] room corner (min x, min y, floor)
    planes: list[_Plane]
    objects: list[RoomObject]
    capture_c2w: np.ndarray  # [M, 4, 4] OpenCV
    capture_bad: np.ndarray  # [M] bool (is_bad)
    test_c2w: np.ndarray  # [T, 4, 4] OpenCV
    noise: _Noise = field(repr=False)
    gaussian_spacing: float = 0.0


def _yaw_matrix(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _footprint(centre: np.ndarray, half: np.ndarray, yaw: float) -> np.ndarray:
    """Corners [4, 2] of the oriented floor rectangle of half extents ``half`` [2]."""
    R = _yaw_matrix(yaw)[:2, :2]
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


def _shell(rng: np.random.Generator, origin: np.ndarray, size: np.ndarray) -> list[_Plane]:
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
        _Plane("floor", "floor", np.array([x0, y0, z0]), ex, ey, (W, D), ez.copy(), floor_style),
        _Plane("ceiling", "ceiling", np.array([x0, y0 + D, z0 + H]), ex, -ey, (W, D), -ez,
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
        planes.append(_Plane(name, "wall", o, e1, ez.copy(), (length, H), n, style))
    return planes


def _place_objects(rng, origin, size, ring_centre, ring_semi) -> list[RoomObject]:
    W, D, _ = size
    n_target = int(rng.integers(8, 16))
    n_dup = int(rng.integers(2, 4))
    labels = [str(x) for x in rng.permutation(sorted(CATEGORIES))]
    dups = [str(x) for x in rng.permutation(sorted(_REPEATABLE))][:n_dup]
    main = labels[: max(0, n_target - n_dup)]
    big = ("bed", "sofa", "refrigerator", "bookshelf", "desk", "tv")
    # big wall pieces first (the hardest to fit), then both instances of each repeated category
    # (so at least one label is ambiguous whenever a pair fits), then the rest, then reserves
    pairs = [lab for d in dups for lab in ([d] if d in main else [d, d])]
    queue = [lab for lab in main if lab in big] + pairs + [lab for lab in main if lab not in big]
    queue += [lab for lab in labels if lab not in queue]
    clearance = ring_semi + RING_CLEARANCE_M
    placed: list[tuple[str, np.ndarray, RoomObject]] = []
    counts: dict[str, int] = {}
    lo = origin[:2] + WALL_GAP_M
    hi = origin[:2] + size[:2] - WALL_GAP_M
    walls = [  # (outward normal yaw for local +y, fixed coordinate axis, value)
        (-math.pi / 2, 1, lo[1]), (math.pi / 2, 1, hi[1]), (math.pi, 0, lo[0]), (0.0, 0, hi[0]),
    ]  # fmt: skip
    for label in queue:
        if len(placed) >= n_target:
            break
        if counts.get(label, 0) >= (2 if label in _REPEATABLE else 1):
            continue
        parts, wall = CATEGORIES[label](rng)
        parts = _floor_aligned(parts)
        verts = np.concatenate([m.vertices for m, _ in parts])
        vmin, vmax = verts.min(0), verts.max(0)
        half = np.maximum(np.abs(vmin[:2]), np.abs(vmax[:2]))
        for _ in range(300):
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
            if not _outside_ring(quad, ring_centre, clearance):
                continue
            grown = _footprint(np.append(pos, 0.0), half + OBJECT_GAP_M / 2, yaw)
            if any(_rects_overlap(grown, q) for _, q, _ in placed):
                continue
            break
        else:
            continue
        R = _yaw_matrix(yaw)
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


def _captures(rng, ring_centre, ring_semi, n: int) -> np.ndarray:
    """A walk once around the capture ring, looking outward with a sweeping heading."""
    theta0 = rng.uniform(-math.pi, math.pi)
    direction = 1.0 if rng.random() < 0.5 else -1.0
    sweep_phase = rng.uniform(0, 2 * math.pi)
    poses = []
    for i in range(n):
        th = theta0 + direction * 2 * math.pi * 0.92 * i / n
        r = 1.0 + rng.uniform(-0.04, 0.04)
        p = np.array([ring_centre[0] + r * ring_semi[0] * math.cos(th),
                      ring_centre[1] + r * ring_semi[1] * math.sin(th),
                      rng.uniform(1.35, 1.6)])  # fmt: skip
        yaw = th + math.radians(50.0) * math.sin(3.0 * th + sweep_phase) + rng.uniform(-0.05, 0.05)
        pitch = math.radians(rng.uniform(-25.0, -8.0))
        roll = math.radians(rng.uniform(-2.0, 2.0))
        poses.append(_c2w_from_heading(p, yaw, pitch, roll))
    return np.stack(poses)


def build_room(seed: int, *, scene_id: str | None = None) -> Room:
    """Build (in memory) the room of ``seed``: shell, objects, capture poses. See :func:`make_room`."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    rng = np.random.Generator(np.random.PCG64(int(seed)))
    size = np.array([rng.uniform(4.0, 8.0), rng.uniform(4.0, 8.0), rng.uniform(2.5, 3.0)])
    origin = np.array([rng.uniform(-2.0, 2.0), rng.uniform(-2.0, 2.0), 0.0])
    planes = _shell(rng, origin, size)
    noise = _Noise(rng)
    centre = origin + size / 2
    ring_semi = RING_FRACTION * size[:2]
    capture_c2w = _captures(rng, centre, ring_semi, NUM_CAPTURES)
    # The capture ring (inflated by RING_CLEARANCE_M) is kept free of furniture. The smooth path
    # (K-means of these poses) runs along it, and the rotation and translation trajectories start
    # inside it and stay inside it (the translation covers 0.35 of the room depth from the ring
    # toward the centre, which ends before the opposite side of the ring, geometry.md §5.5).
    objects = _place_objects(rng, origin, size, centre, ring_semi)
    bad = np.zeros(NUM_CAPTURES, dtype=bool)
    bad[rng.choice(np.arange(1, NUM_CAPTURES - 1), size=2, replace=False)] = True
    test_c2w = _captures(rng, centre, ring_semi * 0.9, 4)
    return Room(int(seed), scene_id or room_scene_id(seed), size, origin, planes, objects,
                capture_c2w, bad, test_c2w, noise)  # fmt: skip


# --------------------------------------------------------------------------------------------
# colours of object surfaces


def _object_colour(obj: RoomObject, points: np.ndarray, normals: np.ndarray, factor: float) -> np.ndarray:
    p = obj.pattern
    local = (points - obj.position[None]) @ _yaw_matrix(obj.yaw)
    wave = np.sin(p["kx"] * local[:, 0] + p["phase"]) * np.sin(p["ky"] * local[:, 1]) * np.sin(
        p["kz"] * local[:, 2] + 0.5 * p["phase"]
    )
    f = factor * (0.86 + 0.14 * wave) * _shade(normals)
    return np.clip(obj.colour[None] * f[:, None], 0.0, 1.0)


# --------------------------------------------------------------------------------------------
# meshes


def _plane_mesh(plane: _Plane, cell: float) -> tuple[np.ndarray, np.ndarray]:
    n1 = max(1, int(math.ceil(plane.size[0] / cell)))
    n2 = max(1, int(math.ceil(plane.size[1] / cell)))
    u = np.linspace(0.0, plane.size[0], n1 + 1)
    v = np.linspace(0.0, plane.size[1], n2 + 1)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    verts = plane.origin[None] + uu.reshape(-1, 1) * plane.e1[None] + vv.reshape(-1, 1) * plane.e2[None]
    idx = np.arange((n1 + 1) * (n2 + 1)).reshape(n1 + 1, n2 + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    if np.cross(plane.e1, plane.e2) @ plane.normal < 0:
        faces = faces[:, ::-1]
    return verts, faces


@dataclass
class _MeshParts:
    vertices: list = field(default_factory=list)
    faces: list = field(default_factory=list)
    colours: list = field(default_factory=list)
    segments: list = field(default_factory=list)
    n: int = 0

    def add(self, verts: np.ndarray, faces: np.ndarray, colours: np.ndarray, segment: int) -> None:
        self.vertices.append(verts)
        self.faces.append(faces + self.n)
        self.colours.append(colours)
        self.segments.append(np.full(len(verts), segment, dtype=np.int64))
        self.n += len(verts)


def _room_mesh(room: Room) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict, dict]:
    """(vertices, faces, colours uint8, segIndices, segments of each plane, segments of each object)."""
    acc = _MeshParts()
    plane_segments: dict[str, list[int]] = {}
    seg = 0
    for plane in room.planes:
        v, f = _plane_mesh(plane, 0.2)
        acc.add(v, f, _plane_colour(plane, v, room.noise), seg)
        plane_segments[plane.name] = [seg]
        seg += 1
    object_segments: dict[int, list[int]] = {}
    for obj in room.objects:
        object_segments[obj.object_id] = []
        for m, factor in obj.parts:
            v = np.asarray(m.vertices, dtype=np.float64)
            acc.add(v, np.asarray(m.faces), _object_colour(obj, v, np.asarray(m.vertex_normals), factor), seg)
            object_segments[obj.object_id].append(seg)
            seg += 1
    verts = np.concatenate(acc.vertices)
    faces = np.concatenate(acc.faces)
    colours = np.round(np.concatenate(acc.colours) * 255).astype(np.uint8)
    return verts, faces, colours, np.concatenate(acc.segments), plane_segments, object_segments


def _write_mesh_ply(path: Path, verts: np.ndarray, faces: np.ndarray, colours: np.ndarray) -> None:
    """Binary little-endian PLY like ScanNet++'s (x, y, z float; red, green, blue uchar)."""
    vdt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    vd = np.empty(len(verts), dtype=vdt)
    vd["x"], vd["y"], vd["z"] = verts[:, 0], verts[:, 1], verts[:, 2]
    vd["red"], vd["green"], vd["blue"] = colours[:, 0], colours[:, 1], colours[:, 2]
    fdt = np.dtype([("n", "u1"), ("i", "<i4", (3,))])
    fd = np.empty(len(faces), dtype=fdt)
    fd["n"] = 3
    fd["i"] = faces
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment dyn3d synthetic room\n"
        f"element vertex {len(verts)}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    with path.open("wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(vd.tobytes())
        fh.write(fd.tobytes())


# --------------------------------------------------------------------------------------------
# Gaussians


def _tangent_frames(normals: np.ndarray) -> np.ndarray:
    """Rotation matrices [N, 3, 3] with columns (t1, t2, n), det +1."""
    helper = np.where(np.abs(normals[:, 2:3]) < 0.9, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    t1 = np.cross(helper, normals)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(normals, t1)
    return np.stack([t1, t2, normals], axis=2)


def _matrix_to_wxyz(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    xyzw = Rotation.from_matrix(R).as_quat()
    return np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)


def _surface_gaussians(room: Room, num_gaussians: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Means, colours, normals and tangential spacing of Gaussians on every surface (world frame)."""
    plane_area = sum(p.size[0] * p.size[1] for p in room.planes)
    object_area = 0.0
    for obj in room.objects:
        for m, _ in obj.parts:
            object_area += float(m.area)
    h = math.sqrt((plane_area + object_area) / num_gaussians)
    room.gaussian_spacing = h
    means, cols, normals, spacing = [], [], [], []
    for plane in room.planes:
        n1, n2 = max(1, round(plane.size[0] / h)), max(1, round(plane.size[1] / h))
        du, dv = plane.size[0] / n1, plane.size[1] / n2
        uu, vv = np.meshgrid(np.arange(n1) + 0.5, np.arange(n2) + 0.5, indexing="ij")
        u = (uu.reshape(-1) + rng.uniform(-0.3, 0.3, uu.size)) * du
        v = (vv.reshape(-1) + rng.uniform(-0.3, 0.3, vv.size)) * dv
        p = plane.origin[None] + u[:, None] * plane.e1[None] + v[:, None] * plane.e2[None]
        means.append(p)
        cols.append(_plane_colour(plane, p, room.noise))
        normals.append(np.repeat(plane.normal[None], len(p), 0))
        spacing.append(np.full(len(p), max(du, dv)))
    for obj in room.objects:
        for m, factor in obj.parts:
            tri = np.asarray(m.triangles)
            fn = np.asarray(m.face_normals)
            area = np.asarray(m.area_faces)
            keep = ~((fn[:, 2] < -0.99) & (tri[:, :, 2].max(1) < room.origin[2] + 1e-6))  # bottoms on the floor
            tri, fn, area = tri[keep], fn[keep], area[keep]
            # area-stratified: every face gets floor(area/h² + U) samples (unbiased count)
            counts = np.floor(area / h**2 + rng.random(len(area))).astype(np.int64)
            counts = np.maximum(counts, (area > 0.25 * h * h).astype(np.int64))
            fi = np.repeat(np.arange(len(area)), counts)
            r1, r2 = rng.random(len(fi)), rng.random(len(fi))
            s = np.sqrt(r1)
            bary = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
            p = np.einsum("nk,nkd->nd", bary, tri[fi])
            nrm = fn[fi]
            means.append(p)
            cols.append(_object_colour(obj, p, nrm, factor))
            normals.append(nrm)
            spacing.append(np.full(len(p), h))
    return {
        "means": np.concatenate(means),
        "colours": np.concatenate(cols),
        "normals": np.concatenate(normals),
        "spacing": np.concatenate(spacing),
    }


def _nerfstudio_normalisation(c2w_opencv: np.ndarray) -> tuple[np.ndarray, float]:
    """``(transform [3, 4], scale)`` as nerfstudio's dataparser computes them (up / poses / auto-scale).

    orientation_method "up": rotate the mean camera up vector (OpenGL +y column) onto +z;
    center_method "poses": subtract the mean camera position; auto_scale_poses: scale so that the
    largest absolute translation coordinate is 1.
    """
    up = -c2w_opencv[:, :3, 1].mean(0)  # OpenGL +y = −(OpenCV y)
    up = up / np.linalg.norm(up)
    # rotation taking `up` to +z (Rodrigues on the cross product)
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(up, z)
    c = float(up @ z)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    R = np.eye(3) + vx + vx @ vx * (1.0 / (1.0 + c))
    t = -R @ c2w_opencv[:, :3, 3].mean(0)
    transform = np.concatenate([R, t[:, None]], axis=1)
    moved = c2w_opencv[:, :3, 3] @ R.T + t
    scale = 1.0 / float(np.abs(moved).max())
    return transform, scale


# --------------------------------------------------------------------------------------------
# writers


def _r(x: Any, nd: int = 6) -> Any:
    """Round floats (recursively) for stable, readable JSON."""
    if isinstance(x, np.ndarray):
        return _r(x.tolist(), nd)
    if isinstance(x, (list, tuple)):
        return [_r(v, nd) for v in x]
    if isinstance(x, (float, np.floating)):
        return round(float(x), nd) + 0.0
    if isinstance(x, np.integer):
        return int(x)
    return x


def _dump_json(path: Path, data: Any) -> None:
    path.write_text(json.dumps(data, indent=1, sort_keys=False) + "\n", encoding="utf-8")


def _object_obb(obj: RoomObject) -> dict[str, Any]:
    R_local = _yaw_matrix(obj.yaw)
    centroid = obj.position + R_local @ obj.local_centre
    order = obj.axis_order  # cyclic permutation: axes not always (width, depth, height), det +1
    axes = R_local[:, list(order)]
    lengths = obj.local_extent[list(order)]
    signs = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)], dtype=np.float64)
    corners = centroid[None] + (signs * (lengths / 2)[None]) @ axes.T
    return {
        "centroid": _r(centroid),
        "axesLengths": _r(lengths),
        "normalizedAxes": _r(axes.T.reshape(-1)),  # row-wise: normalizedAxes[3i:3i+3] = axis i
        "min": _r(corners.min(0)),
        "max": _r(corners.max(0)),
    }


def _plane_obb(plane: _Plane) -> dict[str, Any]:
    thick = 0.05
    axes = np.stack([plane.e1, plane.e2, np.cross(plane.e1, plane.e2)], 0)
    lengths = np.array([plane.size[0], plane.size[1], thick])
    centroid = plane.origin + plane.e1 * plane.size[0] / 2 + plane.e2 * plane.size[1] / 2 - plane.normal * thick / 2
    signs = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)], dtype=np.float64)
    corners = centroid[None] + (signs * (lengths / 2)[None]) @ axes
    return {"centroid": _r(centroid), "axesLengths": _r(lengths), "normalizedAxes": _r(axes.reshape(-1)),
            "min": _r(corners.min(0)), "max": _r(corners.max(0))}  # fmt: skip


def make_room(
    seed: int,
    out_dir: str | Path,
    *,
    scene_id: str | None = None,
    num_gaussians: int = DEFAULT_NUM_GAUSSIANS,
) -> Path:
    """Write the procedural room of ``seed`` under ``out_dir`` in the ScanNet++ + splatfacto layout.

    Args:
        seed: non-negative integer; the same seed gives byte-identical files.
        out_dir: parent folder; the scene is written to ``out_dir / scene_id``.
        scene_id: folder name (default :func:`room_scene_id`, e.g. ``synth_00007``).
        num_gaussians: approximate Gaussian budget (default :data:`DEFAULT_NUM_GAUSSIANS`).

    Returns:
        The scene directory, ready for :func:`dyn3d.bench.scannetpp.load_scene`.

    Example:
        >>> import tempfile
        >>> from dyn3d.bench.scannetpp import load_scene
        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     scene = load_scene(make_room(3, tmp, num_gaussians=2000))
        ...     8 <= len(scene.objects) <= 15, scene.scene_id
        (True, 'synth_00003')
    """
    if not isinstance(num_gaussians, int) or num_gaussians < 100:
        raise ValueError(f"num_gaussians must be an integer >= 100, got {num_gaussians!r}")
    room = build_room(seed, scene_id=scene_id)
    final = Path(out_dir) / room.scene_id
    # Written into a sibling temporary folder and renamed into place, so an interrupted call never
    # leaves a half-written scene that a resuming build would take for a finished one.
    final.parent.mkdir(parents=True, exist_ok=True)
    root = Path(tempfile.mkdtemp(prefix=f".{room.scene_id}.", dir=final.parent))
    root.chmod(0o755)  # mkdtemp makes it private; the scene is an ordinary data folder
    try:
        _write_room(room, root, num_gaussians)
    except BaseException:
        shutil.rmtree(root, ignore_errors=True)
        raise
    if final.exists():
        shutil.rmtree(final)
    try:
        os.replace(root, final)
    except OSError:  # a concurrent call for the same scene id finished first: same seed, same bytes
        shutil.rmtree(root, ignore_errors=True)
        if not final.is_dir():
            raise
    return final


def _write_room(room: Room, root: Path, num_gaussians: int) -> None:
    import torch

    from dyn3d.geometry import opencv_to_opengl
    from dyn3d.render import GaussianScene

    seed = room.seed
    (root / "scans").mkdir(parents=True, exist_ok=True)
    (root / "dslr" / "nerfstudio").mkdir(parents=True, exist_ok=True)

    # mesh + annotations
    verts, faces, colours, seg_indices, plane_segs, object_segs = _room_mesh(room)
    _write_mesh_ply(root / "scans" / "mesh_aligned_0.05.ply", verts, faces, colours)
    _dump_json(root / "scans" / "segments.json",
               {"sceneId": room.scene_id, "segIndices": seg_indices.tolist()})  # fmt: skip
    groups = []
    gid = 0
    for plane in room.planes:
        groups.append({"id": gid, "objectId": 1000 + gid, "label": plane.label,
                       "segments": plane_segs[plane.name], "obb": _plane_obb(plane)})  # fmt: skip
        gid += 1
    for obj in room.objects:
        groups.append({"id": gid, "objectId": obj.object_id, "label": obj.label,
                       "segments": object_segs[obj.object_id], "obb": _object_obb(obj)})  # fmt: skip
        gid += 1

    # capture poses (OpenGL c2w, as ScanNet++'s nerfstudio export)
    def frames(c2w: np.ndarray, prefix: str, bad: np.ndarray | None) -> list[dict[str, Any]]:
        gl = opencv_to_opengl(torch.as_tensor(c2w, dtype=torch.float64)).numpy()
        return [{"file_path": f"{prefix}{i + 1:05d}.JPG", "transform_matrix": gl[i].tolist(),
                 "mask_path": f"{prefix}{i + 1:05d}.png", "is_bad": bool(bad[i]) if bad is not None else False}
                for i in range(len(c2w))]  # fmt: skip

    train = frames(room.capture_c2w, "DSC", room.capture_bad)
    test = frames(room.test_c2w, "TST", None)
    _dump_json(root / "dslr" / "nerfstudio" / "transforms.json", {
        "fl_x": CAPTURE_FOCAL, "fl_y": CAPTURE_FOCAL, "cx": CAPTURE_WIDTH / 2, "cy": CAPTURE_HEIGHT / 2,
        "w": CAPTURE_WIDTH, "h": CAPTURE_HEIGHT, "k1": 0.0, "k2": 0.0, "k3": 0.0, "k4": 0.0,
        "camera_model": "PINHOLE", "has_mask": False, "frames": train, "test_frames": test,
    })  # fmt: skip
    _dump_json(root / "dslr" / "train_test_lists.json",
               {"train": [f["file_path"] for f in train], "test": [f["file_path"] for f in test]})  # fmt: skip

    # Gaussians: sampled in the world, written in nerfstudio's normalised frame
    g_rng = np.random.Generator(np.random.PCG64([int(seed), 1]))
    g = _surface_gaussians(room, num_gaussians, g_rng)
    transform, scale = _nerfstudio_normalisation(room.capture_c2w[~room.capture_bad])
    R, t = transform[:, :3], transform[:, 3]
    means_ns = scale * (g["means"] @ R.T + t[None])
    frames_w = _tangent_frames(g["normals"])
    quats = _matrix_to_wxyz(np.einsum("ij,njk->nik", R, frames_w))
    sigma_t = SIGMA_FACTOR * g["spacing"]
    log_scales = np.log(np.stack([sigma_t, sigma_t, np.full_like(sigma_t, NORMAL_SIGMA_M)], 1) * scale)
    n = len(means_ns)
    logit_opacity = np.full(n, math.log(0.97 / 0.03))
    sh = ((g["colours"] - 0.5) / SH_C0)[:, None, :]
    w2n = np.eye(4)
    w2n[:3, :3], w2n[:3, 3] = scale * R, scale * t
    gs = GaussianScene(
        torch.as_tensor(means_ns, dtype=torch.float32),
        torch.as_tensor(quats, dtype=torch.float32),
        torch.as_tensor(log_scales, dtype=torch.float32),
        torch.as_tensor(logit_opacity, dtype=torch.float32),
        torch.as_tensor(sh, dtype=torch.float32),
        world_to_normalized=torch.as_tensor(w2n, dtype=torch.float64),
        background=torch.tensor([0.0, 0.0, 0.0]),
    )
    gs.to_nerfstudio(root / "splatfacto")

    _dump_json(root / "synthetic_room.json", {
        "generator": {"name": GENERATOR_NAME, "version": GENERATOR_VERSION, "seed": int(seed)},
        "scene_id": room.scene_id,
        "room_origin": _r(room.origin), "room_size": _r(room.size),
        "num_gaussians": int(n), "gaussian_spacing_m": _r(room.gaussian_spacing),
        "objects": [{"object_id": o.object_id, "label": o.label, "colour": _r(o.colour),
                     "segments": object_segs[o.object_id]} for o in room.objects],
        "capture_ring_semi_axes": _r(RING_FRACTION * room.size[:2]),
    })  # fmt: skip
    # last: segments_anno.json is what marks a folder as a scene (an interrupted temp folder is not)
    _dump_json(root / "scans" / "segments_anno.json",
               {"sceneId": room.scene_id, "segGroups": groups})  # fmt: skip
