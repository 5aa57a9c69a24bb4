"""The in-memory embedded scene (:class:`Room`): what :func:`~dyn3d.scenes.synthetic.layout.build_room`
draws and :func:`~dyn3d.scenes.synthetic.make_room` writes, in the metric world (z up, metres).

Every scene kind (room, hall, corridor, apartment) is a :class:`Room`: its shell planes
(:class:`~dyn3d.scenes.synthetic.textures.Plane`), its placed furniture
(:class:`~dyn3d.scenes.synthetic.furniture.RoomObject`), its capture and test poses, and the seeded
noise its textures read.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dyn3d.scenes.synthetic.furniture import RoomObject
from dyn3d.scenes.synthetic.textures import Noise, Plane

__all__ = ["Room"]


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
