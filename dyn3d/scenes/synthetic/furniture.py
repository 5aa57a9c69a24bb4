"""The furniture of the embedded rooms: trimesh primitives in a local frame, one builder per label.

Local frame: x width, y depth (the back at +y, the side that goes against a wall), z up with the
floor at z = 0. A builder takes the room's generator and returns ``(parts, against_wall)`` with
``parts`` a list of ``(trimesh.Trimesh, value factor)`` (the factor darkens or lightens the
instance's base colour per part). :class:`RoomObject` is one piece once placed in a scene
(:func:`~dyn3d.scenes.synthetic.placement.place_objects`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    import trimesh

__all__ = ["CATEGORIES", "REPEATABLE", "Parts", "RoomObject", "floor_aligned", "yaw_matrix"]

#: The parts of one piece: ``[(mesh in the local frame, value factor)]``.
Parts = list[tuple["trimesh.Trimesh", float]]


def _box(extents: tuple[float, float, float], centre: tuple[float, float, float]) -> trimesh.Trimesh:
    import trimesh

    m = trimesh.creation.box(extents=extents)
    m.apply_translation(centre)
    return m


def _cyl(radius: float, height: float, centre: tuple[float, float, float], sections: int = 16) -> trimesh.Trimesh:
    import trimesh

    m = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    m.apply_translation(centre)
    return m


def _sphere(radius: float, centre: tuple[float, float, float]) -> trimesh.Trimesh:
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=2, radius=radius)
    m.apply_translation(centre)
    return m


def _cone(radius: float, height: float, z0: float) -> trimesh.Trimesh:
    import trimesh

    m = trimesh.creation.cone(radius=radius, height=height, sections=16)
    m.apply_translation((0.0, 0.0, z0))
    return m


def _legs(w: float, d: float, h: float, r: float, inset: float) -> list[trimesh.Trimesh]:
    x, y = w / 2 - inset, d / 2 - inset
    return [_cyl(r, h, (sx * x, sy * y, h / 2), 8) for sx in (-1, 1) for sy in (-1, 1)]


def _bed(rng: np.random.Generator) -> tuple[Parts, bool]:
    w, d = rng.uniform(1.4, 1.8), rng.uniform(1.9, 2.1)
    parts = [(_box((w, d, 0.45), (0, 0, 0.225)), 1.0)]
    parts.append((_box((w, 0.08, 1.0), (0, d / 2 - 0.04, 0.5)), 0.6))
    parts.append((_box((w * 0.8, 0.35, 0.12), (0, d / 2 - 0.3, 0.51)), 1.25))
    return parts, True


def _sofa(rng: np.random.Generator, w_range: tuple[float, float] = (1.6, 2.2)) -> tuple[Parts, bool]:
    w, d = rng.uniform(*w_range), rng.uniform(0.8, 0.95)
    parts = [(_box((w, d, 0.42), (0, 0, 0.21)), 1.0)]
    parts.append((_box((w, 0.2, 0.85), (0, d / 2 - 0.1, 0.425)), 0.8))
    for s in (-1, 1):
        parts.append((_box((0.18, d, 0.6), (s * (w / 2 - 0.09), 0, 0.3)), 0.7))
    return parts, True


def _armchair(rng: np.random.Generator) -> tuple[Parts, bool]:
    parts, _ = _sofa(rng, (0.8, 0.95))
    return parts, False


def _table(
    rng: np.random.Generator,
    w_range: tuple[float, float] = (0.9, 1.6),
    d_range: tuple[float, float] = (0.7, 1.0),
) -> tuple[Parts, bool]:
    w, d, h = rng.uniform(*w_range), rng.uniform(*d_range), rng.uniform(0.72, 0.76)
    parts = [(_box((w, d, 0.04), (0, 0, h - 0.02)), 1.0)]
    parts += [(leg, 0.55) for leg in _legs(w, d, h - 0.04, 0.03, 0.06)]
    return parts, False


def _desk(rng: np.random.Generator) -> tuple[Parts, bool]:
    w, d, h = rng.uniform(1.2, 1.6), rng.uniform(0.6, 0.7), 0.74
    parts = [(_box((w, d, 0.04), (0, 0, h - 0.02)), 1.0)]
    parts.append((_box((0.42, d - 0.04, h - 0.04), (w / 2 - 0.23, 0, (h - 0.04) / 2)), 0.7))
    parts += [(leg, 0.55) for leg in _legs(w, d, h - 0.04, 0.025, 0.05)[:2]]
    return parts, True


def _chair(rng: np.random.Generator) -> tuple[Parts, bool]:
    s, h = rng.uniform(0.42, 0.5), rng.uniform(0.44, 0.48)
    parts = [(_box((s, s, 0.05), (0, 0, h - 0.025)), 1.0)]
    parts += [(leg, 0.55) for leg in _legs(s, s, h - 0.05, 0.02, 0.04)]
    parts.append((_box((s, 0.05, 0.45), (0, s / 2 - 0.025, h + 0.225)), 0.85))
    return parts, False


def _stool(rng: np.random.Generator) -> tuple[Parts, bool]:
    r, h = rng.uniform(0.16, 0.2), rng.uniform(0.45, 0.65)
    parts = [(_cyl(r, 0.05, (0, 0, h - 0.025)), 1.0), (_cyl(0.035, h - 0.05, (0, 0, (h - 0.05) / 2)), 0.55)]
    parts.append((_cyl(r * 0.9, 0.03, (0, 0, 0.015)), 0.55))
    return parts, False


def _tv(rng: np.random.Generator) -> tuple[Parts, bool]:
    w, h = rng.uniform(1.0, 1.4), rng.uniform(0.6, 0.8)
    base = 0.75
    parts = [(_box((w, 0.06, h), (0, 0.05, base + h / 2)), 1.0)]
    parts.append((_box((0.1, 0.06, base), (0, 0.05, base / 2)), 0.55))
    parts.append((_box((0.55, 0.35, 0.03), (0, 0.0, 0.015)), 0.55))
    return parts, True


def _lamp(rng: np.random.Generator) -> tuple[Parts, bool]:
    h = rng.uniform(1.3, 1.6)
    parts = [(_cyl(0.15, 0.03, (0, 0, 0.015)), 0.55), (_cyl(0.015, h, (0, 0, h / 2 + 0.03)), 0.55)]
    parts.append((_cyl(rng.uniform(0.17, 0.22), 0.3, (0, 0, h + 0.03)), 1.1))
    return parts, False


def _suitcase(rng: np.random.Generator) -> tuple[Parts, bool]:
    w, d, h = rng.uniform(0.4, 0.5), rng.uniform(0.22, 0.28), rng.uniform(0.55, 0.7)
    parts = [(_box((w, d, h), (0, 0, h / 2)), 1.0), (_box((0.2, 0.04, 0.12), (0, 0, h + 0.06)), 0.55)]
    return parts, False


def _plant(rng: np.random.Generator) -> tuple[Parts, bool]:
    r, h = rng.uniform(0.14, 0.2), rng.uniform(0.28, 0.38)
    parts = [(_cyl(r, h, (0, 0, h / 2)), 0.6)]
    fr = rng.uniform(0.28, 0.38)
    parts.append((_sphere(fr, (0, 0, h + fr * 0.9)), 1.0))
    return parts, False


def _bookshelf(rng: np.random.Generator) -> tuple[Parts, bool]:
    w, d, h = rng.uniform(0.8, 1.2), rng.uniform(0.3, 0.36), rng.uniform(1.6, 2.0)
    parts = [(_box((w, d, h), (0, 0, h / 2)), 1.0)]
    n = int(h / 0.38)
    for k in range(1, n + 1):
        parts.append((_box((w * 0.96, 0.02, 0.03), (0, -d / 2 - 0.01, k * h / (n + 1))), 0.5))
    return parts, True


def _cabinet(rng: np.random.Generator) -> tuple[Parts, bool]:
    w, d, h = rng.uniform(0.6, 1.0), rng.uniform(0.42, 0.5), rng.uniform(0.8, 1.0)
    parts = [(_box((w, d, h), (0, 0, h / 2)), 1.0)]
    parts.append((_box((0.02, 0.03, 0.25), (0.06, -d / 2 - 0.015, h * 0.6)), 0.4))
    return parts, True


def _nightstand(rng: np.random.Generator) -> tuple[Parts, bool]:
    w, d, h = rng.uniform(0.4, 0.5), rng.uniform(0.35, 0.42), rng.uniform(0.5, 0.6)
    parts = [(_box((w, d, h), (0, 0, h / 2)), 1.0), (_box((w * 0.8, 0.02, 0.04), (0, -d / 2 - 0.01, h * 0.7)), 0.45)]
    return parts, True


def _trash_can(rng: np.random.Generator) -> tuple[Parts, bool]:
    r, h = rng.uniform(0.13, 0.17), rng.uniform(0.35, 0.45)
    return [(_cyl(r, h, (0, 0, h / 2)), 1.0), (_cyl(r * 1.05, 0.03, (0, 0, h)), 0.6)], False


def _refrigerator(rng: np.random.Generator) -> tuple[Parts, bool]:
    w, d, h = rng.uniform(0.6, 0.75), rng.uniform(0.6, 0.7), rng.uniform(1.7, 1.9)
    parts = [(_box((w, d, h), (0, 0, h / 2)), 1.0)]
    parts.append((_box((0.03, 0.04, 0.5), (w / 2 - 0.08, -d / 2 - 0.02, h * 0.7)), 0.45))
    return parts, True


def _box_object(rng: np.random.Generator) -> tuple[Parts, bool]:
    s = rng.uniform(0.3, 0.55)
    return [(_box((s, s * rng.uniform(0.7, 1.0), s * rng.uniform(0.6, 1.0)), (0, 0, 0)), 1.0)], False


def floor_aligned(parts: Parts) -> Parts:
    """Shift parts so that the lowest vertex sits on z = 0 (resting on the floor)."""
    zmin = min(float(m.vertices[:, 2].min()) for m, _ in parts)
    for m, _ in parts:
        m.apply_translation((0.0, 0.0, -zmin))
    return parts


def yaw_matrix(yaw: float) -> np.ndarray:
    """``[3, 3]`` rotation about +z by ``yaw`` radians: a piece's local frame into the world."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


#: label → builder(rng) -> (parts [(trimesh, value factor)], against_wall)
CATEGORIES: dict[str, Callable[[np.random.Generator], tuple[Parts, bool]]] = {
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
REPEATABLE = ("chair", "lamp", "plant", "stool", "suitcase", "box", "nightstand", "trash can")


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
