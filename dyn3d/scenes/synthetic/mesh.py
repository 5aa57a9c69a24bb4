"""The mesh of an embedded room (``scans/mesh_aligned_0.05.ply``) and its per-part segments."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from dyn3d.scenes.synthetic.textures import Plane, object_colour, plane_colour

if TYPE_CHECKING:  # pragma: no cover
    from dyn3d.scenes.synthetic.room import Room

__all__ = ["room_mesh"]


def _plane_mesh(plane: Plane, cell: float) -> tuple[np.ndarray, np.ndarray]:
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


def room_mesh(room: Room) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict, dict]:
    """(vertices, faces, colours uint8, segIndices, segments of each plane, segments of each object)."""
    acc = _MeshParts()
    plane_segments: dict[str, list[int]] = {}
    seg = 0
    for plane in room.planes:
        v, f = _plane_mesh(plane, 0.2)
        acc.add(v, f, plane_colour(plane, v, room.noise), seg)
        plane_segments[plane.name] = [seg]
        seg += 1
    object_segments: dict[int, list[int]] = {}
    for obj in room.objects:
        object_segments[obj.object_id] = []
        for m, factor in obj.parts:
            v = np.asarray(m.vertices, dtype=np.float64)
            acc.add(v, np.asarray(m.faces), object_colour(obj, v, np.asarray(m.vertex_normals), factor), seg)
            object_segments[obj.object_id].append(seg)
            seg += 1
    verts = np.concatenate(acc.vertices)
    faces = np.concatenate(acc.faces)
    colours = np.round(np.concatenate(acc.colours) * 255).astype(np.uint8)
    return verts, faces, colours, np.concatenate(acc.segments), plane_segments, object_segments
