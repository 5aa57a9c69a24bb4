"""Embedded, procedural furnished scenes written in the ScanNet++ + splatfacto on-disk layout.

Four kinds (``make_room(seed, out, kind=...)``): a single **room** (4–8 m, described below), an
**apartment** (two rooms joined by doorways to a corridor, 10.5–16.5 m), a long **corridor**
(12–28 m) and an open **hall** (15–25 m); :mod:`~dyn3d.scenes.synthetic.kinds` and docs/scenes.md
describe the larger three. ``bench build --synthetic N`` uses the mix :data:`DEFAULT_KIND_MIX`.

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

Modules, in the order they build a room (each imports only the ones before it):
:mod:`~dyn3d.scenes.synthetic.furniture` (primitives per label, the placed :class:`RoomObject`),
:mod:`~dyn3d.scenes.synthetic.textures` (noise, shell planes, colours),
:mod:`~dyn3d.scenes.synthetic.room` (the in-memory :class:`Room`),
:mod:`~dyn3d.scenes.synthetic.placement` (furniture placement, shared by every kind),
:mod:`~dyn3d.scenes.synthetic.capture_poses` (the capture count, a heading's camera),
:mod:`~dyn3d.scenes.synthetic.kinds` (the walk-captured corridor and apartment),
:mod:`~dyn3d.scenes.synthetic.layout` (:func:`build_room`: the ring-captured room and hall, and the
kind dispatch), :mod:`~dyn3d.scenes.synthetic.mesh`, :mod:`~dyn3d.scenes.synthetic.gaussians` and
:mod:`~dyn3d.scenes.synthetic.writer` (:func:`make_room`).
"""

from pathlib import Path

from dyn3d.scenes.synthetic.furniture import CATEGORIES
from dyn3d.scenes.synthetic.layout import (
    DEFAULT_KIND_MIX,
    KINDS,
    build_room,
    default_kind,
    room_scene_id,
)
from dyn3d.scenes.synthetic.room import Room
from dyn3d.scenes.synthetic.writer import (
    DEFAULT_NUM_GAUSSIANS,
    GENERATOR_NAME,
    GENERATOR_VERSION,
    KIND_GAUSSIANS,
    make_room,
)

__all__ = [
    "CATEGORIES",
    "DEFAULT_KIND_MIX",
    "DEFAULT_NUM_GAUSSIANS",
    "GENERATOR_NAME",
    "GENERATOR_VERSION",
    "KINDS",
    "KIND_GAUSSIANS",
    "Room",
    "build_room",
    "default_kind",
    "make_room",
    "make_synthetic_scenes",
    "room_scene_id",
]


def make_synthetic_scenes(
    count: int,
    out_dir: str | Path,
    *,
    first_seed: int = 0,
    kind: str | None = None,
    num_gaussians: int | None = None,
    progress: bool = False,
) -> list[Path]:
    """Write ``count`` embedded scenes (seeds ``first_seed`` …) under ``out_dir``, skipping those there.

    ``kind`` None is the default mix (:func:`default_kind`: room, apartment, corridor, hall by seed),
    as ``dyn3d bench build --synthetic N`` uses it; a kind name makes every scene of that kind.
    ``num_gaussians`` None is each kind's default (:data:`KIND_GAUSSIANS`).

    Example:
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     [p.name for p in make_synthetic_scenes(2, tmp, first_seed=3, num_gaussians=1000)]
        ['synth_hall_00003', 'synth_00004']
    """
    from tqdm.auto import tqdm

    out: list[Path] = []
    for s in tqdm(range(first_seed, first_seed + count), desc="scenes", disable=not progress):
        k = kind or default_kind(s)
        d = Path(out_dir) / room_scene_id(s, k)
        out.append(d if (d / "scans" / "segments_anno.json").is_file()
                   else make_room(s, out_dir, kind=k, num_gaussians=num_gaussians))
    return out
