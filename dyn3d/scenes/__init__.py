"""dyn3d.scenes: the scenes a benchmark is built from, in one metric world (z up, metres).

Layer L3 (``docs/architecture.md``): imports :mod:`dyn3d.spec`, :mod:`dyn3d.io`,
:mod:`dyn3d.geometry` and :mod:`dyn3d.render` only, and none of them at import time but numpy, so
``import dyn3d.scenes`` stays cheap (torch, trimesh and the rasterizer load on first use).

* :mod:`dyn3d.scenes.scannetpp` -- read a ScanNet++ scene folder plus its splatfacto run
  (:func:`load_scene`, :func:`load_scenes`, :class:`Scene`, :class:`SceneObject`);
* :mod:`dyn3d.scenes.synthetic` -- the embedded procedural rooms, written in the same layout
  (:func:`make_room`);
* :mod:`dyn3d.scenes.preview` -- a PNG preview of a scene (:func:`save_scene_preview`).

Example:
    >>> from dyn3d.scenes import DEFAULT_BACKGROUND_LABELS, room_scene_id
    >>> len(DEFAULT_BACKGROUND_LABELS), room_scene_id(3)
    (23, 'synth_00003')
"""

from dyn3d.scenes.preview import save_scene_preview
from dyn3d.scenes.scannetpp import (
    DEFAULT_BACKGROUND_LABELS,
    REGISTRATION_TOLERANCE_M,
    CaptureIntrinsics,
    Scene,
    SceneFormatError,
    SceneObject,
    find_splatfacto_run,
    load_scene,
    load_scenes,
    obb_from_annotation,
    registration_error,
)
from dyn3d.scenes.synthetic import (
    CATEGORIES,
    DEFAULT_NUM_GAUSSIANS,
    Room,
    build_room,
    make_room,
    room_scene_id,
)

__all__ = [
    "CATEGORIES",
    "DEFAULT_BACKGROUND_LABELS",
    "DEFAULT_NUM_GAUSSIANS",
    "REGISTRATION_TOLERANCE_M",
    "CaptureIntrinsics",
    "Room",
    "Scene",
    "SceneFormatError",
    "SceneObject",
    "build_room",
    "find_splatfacto_run",
    "load_scene",
    "load_scenes",
    "make_room",
    "obb_from_annotation",
    "registration_error",
    "room_scene_id",
    "save_scene_preview",
]
