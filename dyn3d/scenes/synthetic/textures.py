"""Procedural textures of the embedded rooms: value noise, the shell's planes and surface colours.

The floor (wood planks or tiles), the walls (noise, a wainscot band, checker posters) and the
ceiling (a tile grid) give optical flow and feature trackers structure to follow; an object's
colour is its base colour modulated by a seeded wave pattern. Both bake in a fixed directional
shading (:data:`LIGHT_DIR`), so the mesh and the Gaussians carry the same colours.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from dyn3d.scenes.synthetic.furniture import yaw_matrix

if TYPE_CHECKING:  # pragma: no cover
    from dyn3d.scenes.synthetic.furniture import RoomObject

__all__ = ["LIGHT_DIR", "Noise", "Plane", "object_colour", "plane_colour", "shade"]

LIGHT_DIR = np.array([0.35, 0.55, 0.76]) / np.linalg.norm([0.35, 0.55, 0.76])


class Noise:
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


def shade(normals: np.ndarray) -> np.ndarray:
    """Fixed ambient + directional shading factor in [0.78, 1.0] (baked into the colours)."""
    return 0.78 + 0.22 * np.clip(normals @ LIGHT_DIR, 0.0, 1.0)


@dataclass
class Plane:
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


def _floor_colour(plane: Plane, u: np.ndarray, v: np.ndarray, noise: Noise) -> np.ndarray:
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


def _wall_colour(plane: Plane, u: np.ndarray, v: np.ndarray, noise: Noise) -> np.ndarray:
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


def _ceiling_colour(plane: Plane, u: np.ndarray, v: np.ndarray, noise: Noise) -> np.ndarray:
    base = np.asarray(plane.style["base"])
    t = 0.6
    gu, gv = np.abs(u / t - np.floor(u / t) - 0.5), np.abs(v / t - np.floor(v / t) - 0.5)
    grid = np.where((gu > 0.47) | (gv > 0.47), 0.7, 1.0)
    return base[None] * (grid * (0.92 + 0.08 * noise(u, v, 0.2)))[:, None]


def plane_colour(plane: Plane, points: np.ndarray, noise: Noise) -> np.ndarray:
    """RGB in [0, 1] ``[N, 3]`` of the shell texture of ``plane`` at world ``points [N, 3]``."""
    u, v = plane.uv(points)
    fn = {"floor": _floor_colour, "wall": _wall_colour, "ceiling": _ceiling_colour}[plane.label]
    col = fn(plane, u, v, noise) * shade(plane.normal[None])[:, None]
    return np.clip(col, 0.0, 1.0)


def object_colour(obj: RoomObject, points: np.ndarray, normals: np.ndarray, factor: float) -> np.ndarray:
    """RGB in [0, 1] ``[N, 3]`` of ``obj`` at world ``points [N, 3]`` with unit ``normals [N, 3]``.

    ``factor`` is the part's value factor (:data:`~dyn3d.scenes.synthetic.furniture.CATEGORIES`).
    """
    p = obj.pattern
    local = (points - obj.position[None]) @ yaw_matrix(obj.yaw)
    wave = np.sin(p["kx"] * local[:, 0] + p["phase"]) * np.sin(p["ky"] * local[:, 1]) * np.sin(
        p["kz"] * local[:, 2] + 0.5 * p["phase"]
    )
    f = factor * (0.86 + 0.14 * wave) * shade(normals)
    return np.clip(obj.colour[None] * f[:, None], 0.0, 1.0)

