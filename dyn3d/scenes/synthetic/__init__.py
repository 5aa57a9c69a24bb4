"""An embedded, procedural furnished room written in the ScanNet++ + splatfacto on-disk layout.

:func:`make_room` builds a room from a seed and writes it exactly as a real scene is laid out, so the
demo and the tests go through :func:`dyn3d.scenes.load_scene` like real data::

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

Modules, in the order they build a room: :mod:`~dyn3d.scenes.synthetic.furniture` (primitives per
label), :mod:`~dyn3d.scenes.synthetic.textures` (noise, shell planes, colours),
:mod:`~dyn3d.scenes.synthetic.layout` (:func:`build_room`: shell, placement, capture walk),
:mod:`~dyn3d.scenes.synthetic.mesh`, :mod:`~dyn3d.scenes.synthetic.gaussians` and
:mod:`~dyn3d.scenes.synthetic.writer` (:func:`make_room`).
"""

from dyn3d.scenes.synthetic.furniture import CATEGORIES
from dyn3d.scenes.synthetic.layout import Room, build_room, room_scene_id
from dyn3d.scenes.synthetic.writer import (
    DEFAULT_NUM_GAUSSIANS,
    GENERATOR_NAME,
    GENERATOR_VERSION,
    make_room,
)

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
