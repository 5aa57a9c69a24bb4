"""Write an embedded room to disk in the ScanNet++ + splatfacto layout (:func:`make_room`).

The room is written into a temporary sibling folder that is renamed into place, so the folder, not
each file, is the unit of atomicity (:mod:`dyn3d.io.atomic` would only add an fsync per file); the
last file written is ``segments_anno.json``, which is what marks a folder as a scene.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from dyn3d.io.ply import write_mesh_ply
from dyn3d.scenes.synthetic.furniture import RoomObject, yaw_matrix
from dyn3d.scenes.synthetic.gaussians import room_gaussians
from dyn3d.scenes.synthetic.layout import RING_FRACTION, build_room
from dyn3d.scenes.synthetic.mesh import room_mesh
from dyn3d.scenes.synthetic.room import Room
from dyn3d.scenes.synthetic.textures import Plane

__all__ = [
    "CAPTURE_FOCAL",
    "CAPTURE_HEIGHT",
    "CAPTURE_WIDTH",
    "DEFAULT_NUM_GAUSSIANS",
    "GENERATOR_NAME",
    "GENERATOR_VERSION",
    "KIND_GAUSSIANS",
    "make_room",
]

#: The generator's name in ``synthetic_room.json``: its first module path, kept so that a room's
#: bytes do not depend on where the code lives.
GENERATOR_NAME = "dyn3d.bench.synthetic"
GENERATOR_VERSION = "1"

#: Default Gaussian budget of a room. A 6 × 6 m room then has about 7.5 cm between neighbours, enough
#: for 160–320 px renders, and renders quickly on 2 CPU cores (docs/scenes.md).
DEFAULT_NUM_GAUSSIANS = 32_000

#: Default Gaussian budget of each kind: about the room's spacing on the larger surfaces (a hall
#: has about 7 times a room's surface; 3 times the budget keeps its spacing near 10 cm, which its
#: longer viewing distances hide, and keeps its renders cheap).
KIND_GAUSSIANS: dict[str, int] = {
    "room": DEFAULT_NUM_GAUSSIANS,
    "apartment": 2 * DEFAULT_NUM_GAUSSIANS,
    "corridor": 3 * DEFAULT_NUM_GAUSSIANS // 2,
    "hall": 3 * DEFAULT_NUM_GAUSSIANS,
}

#: Capture camera (pinhole, ScanNet++ DSLR resolution); fx = 0.6·w → 79.6° horizontal field of view.
CAPTURE_WIDTH, CAPTURE_HEIGHT = 1752, 1168
CAPTURE_FOCAL = 0.6 * CAPTURE_WIDTH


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
    # json.dumps' own defaults (ASCII escapes), not dyn3d.io.atomic.json_text (UTF-8): the exact text
    # of every room written so far, so a scene id with non-ASCII letters keeps its bytes too.
    path.write_text(json.dumps(data, indent=1, sort_keys=False) + "\n", encoding="utf-8")


def _capture_facts(room: Room) -> dict[str, Any]:
    """How the scene was captured; a room writes exactly the keys it always wrote (byte-identical)."""
    if room.kind == "room":
        return {"capture_ring_semi_axes": _r(RING_FRACTION * room.size[:2])}
    if room.walk is None:  # a hall: a wider ring, looking inward
        return {"kind": room.kind, "capture_ring_semi_axes": _r(room.ring_semi)}
    return {"kind": room.kind, "capture_walk": _r(room.walk[::20], 3)}  # one point a metre


def _object_obb(obj: RoomObject) -> dict[str, Any]:
    R_local = yaw_matrix(obj.yaw)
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


def _plane_obb(plane: Plane) -> dict[str, Any]:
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
    num_gaussians: int | None = None,
    kind: str = "room",
) -> Path:
    """Write the procedural scene of ``seed`` under ``out_dir`` in the ScanNet++ + splatfacto layout.

    Args:
        seed: non-negative integer; the same seed (and kind) gives byte-identical files.
        out_dir: parent folder; the scene is written to ``out_dir / scene_id``.
        scene_id: folder name (default :func:`~dyn3d.scenes.synthetic.layout.room_scene_id`,
            e.g. ``synth_00007``, ``synth_hall_00007``).
        num_gaussians: approximate Gaussian budget; None = :data:`KIND_GAUSSIANS` of the kind
            (a room :data:`DEFAULT_NUM_GAUSSIANS`, larger kinds proportionally more, so the
            spacing between Gaussians stays 7–10 cm).
        kind: "room" (one room, 4–8 m), "apartment" (two rooms and a corridor, 10.5–16.5 m),
            "corridor" (12–28 m), "hall" (15–25 m); see docs/scenes.md.

    Returns:
        The scene directory, ready for :func:`dyn3d.scenes.load_scene`.

    Example:
        >>> import tempfile
        >>> from dyn3d.scenes import load_scene
        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     scene = load_scene(make_room(3, tmp, num_gaussians=2000))
        ...     8 <= len(scene.objects) <= 15, scene.scene_id
        (True, 'synth_00003')
    """
    if kind not in KIND_GAUSSIANS:
        raise ValueError(f"kind must be one of {list(KIND_GAUSSIANS)}, got {kind!r}")
    if num_gaussians is None:
        num_gaussians = KIND_GAUSSIANS[kind]
    if isinstance(num_gaussians, bool) or not isinstance(num_gaussians, int) or num_gaussians < 100:
        raise ValueError(f"num_gaussians must be an integer >= 100, got {num_gaussians!r}")
    room = build_room(seed, scene_id=scene_id, kind=kind)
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

    seed = room.seed
    (root / "scans").mkdir(parents=True, exist_ok=True)
    (root / "dslr" / "nerfstudio").mkdir(parents=True, exist_ok=True)

    # mesh + annotations
    verts, faces, colours, seg_indices, plane_segs, object_segs = room_mesh(room)
    write_mesh_ply(root / "scans" / "mesh_aligned_0.05.ply", verts, faces, colours)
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
    gs = room_gaussians(room, num_gaussians)
    gs.to_nerfstudio(root / "splatfacto")
    n = int(gs.means.shape[0])

    _dump_json(root / "synthetic_room.json", {
        "generator": {"name": GENERATOR_NAME, "version": GENERATOR_VERSION, "seed": int(seed)},
        "scene_id": room.scene_id,
        "room_origin": _r(room.origin), "room_size": _r(room.size),
        "num_gaussians": int(n), "gaussian_spacing_m": _r(room.gaussian_spacing),
        "objects": [{"object_id": o.object_id, "label": o.label, "colour": _r(o.colour),
                     "segments": object_segs[o.object_id]} for o in room.objects],
        **_capture_facts(room),
    })  # fmt: skip
    # last: segments_anno.json is what marks a folder as a scene (an interrupted temp folder is not)
    _dump_json(root / "scans" / "segments_anno.json",
               {"sceneId": room.scene_id, "segGroups": groups})  # fmt: skip
