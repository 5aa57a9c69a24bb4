"""Per-video 3D metadata (benchmark.md §3.2): a versioned JSON schema, builder, load/save.

One file per rendered video, ``<meta_root>/<scene_id>/video_<trajectory_name>.meta.json``, holding
everything the question generators need, computed in the **metric ScanNet++ world** (never in
nerfstudio's normalised frame): video facts, camera-motion statistics (geometry.md §6), the
keyframes and their Δd bucket (D6), each object's oriented box, visible frames (8-corner rule,
§4.1), per-keyframe camera-frame position, distances and egocentric directions (D7), the
inter-object distance matrix and the frame-wise camera poses.

The schema is documented field by field in ``docs/scenes.md``; :data:`SCHEMA_VERSION` is written
into every file and :func:`load_metadata` refuses any other version with a clear message.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dyn3d.io.atomic import atomic_write_text
from dyn3d.scenes.scannetpp import Scene, SceneObject
from dyn3d.spec import (
    DEFAULT_FRAME_SET,
    DIRECTIONS_4,
    DIRECTIONS_8,
    MOTION_TRUTH_DECIMALS,
    SE3FPS_ALPHA,
    TRAJECTORY_NAMES,
    check_fps,
    delta_d_bucket,  # re-exported: docs/scenes.md names it here
)

__all__ = [
    "METADATA_FIELDS",
    "SCHEMA_VERSION",
    "MetadataFormatError",
    "build_metadata",
    "delta_d",
    "delta_d_bucket",
    "load_metadata",
    "metadata_path",
    "run_lengths",
    "save_metadata",
    "validate_metadata",
]

#: Version of the metadata schema written by this module (an integer; bumped on any change that
#: renames, removes or re-types a field; new optional fields do not bump it).
SCHEMA_VERSION = 1
#: Required top-level fields (benchmark.md §3.2) plus the dyn3d additions written by
#: :func:`build_metadata` (``schema_version``, ``camera_to_world``).
METADATA_FIELDS: tuple[str, ...] = (
    "schema_version", "scene_id", "trajectory_name", "trajectory_type", "num_frames", "fps",
    "duration_s", "width", "height", "intrinsics", "camera_motion", "keyframes", "objects",
    "inter_object_distances", "poses_file", "generator",
)  # fmt: skip
_CAMERA_MOTION_FIELDS = (
    "total_distance", "displacement_distance", "displacement_vector_world", "displacement_vector",
    "rotation_angle", "average_speed", "start_position", "end_position",
)  # fmt: skip
# every stored float, not only the motion statistics, carries the motion truth's precision
_DECIMALS = MOTION_TRUTH_DECIMALS


class MetadataFormatError(ValueError):
    """A metadata file or dict is malformed or of an unsupported schema version."""


def _r(x: float) -> float:
    # "+ 0.0" turns -0.0 into 0.0 so files never carry "-0.0"
    return round(float(x), _DECIMALS) + 0.0


def _rl(a: Any) -> Any:
    if isinstance(a, torch.Tensor):
        a = a.detach().cpu().tolist()
    elif isinstance(a, np.ndarray):
        a = a.tolist()
    if isinstance(a, (list, tuple)):
        return [_rl(v) for v in a]
    return _r(a)


# --------------------------------------------------------------------------------------------
# Δd (D6)


def delta_d(c2w: torch.Tensor | np.ndarray, keyframe_indices: Sequence[int]) -> float:
    """Mean camera-centre displacement between consecutive keyframes (decision D6), metres.

    ``Δd = (1/(k−1)) Σ ‖t_{f_{m+1}} − t_{f_m}‖`` over the ascending keyframe indices; 0 for fewer
    than 2 keyframes.

    Example:
        >>> c2w = torch.eye(4, dtype=torch.float64).repeat(5, 1, 1)
        >>> c2w[:, 0, 3] = torch.tensor([0.0, 1.0, 2.0, 3.0, 4.0], dtype=torch.float64)
        >>> delta_d(c2w, [0, 2, 4])
        2.0
    """
    idx = sorted(int(i) for i in keyframe_indices)
    if len(idx) < 2:
        return 0.0
    t = torch.as_tensor(np.asarray(c2w), dtype=torch.float64)[idx, :3, 3]
    return float(torch.linalg.vector_norm(t[1:] - t[:-1], dim=-1).mean())


# --------------------------------------------------------------------------------------------
# helpers


def run_lengths(mask: Sequence[bool] | np.ndarray | torch.Tensor) -> list[list[int]]:
    """Runs of True as inclusive ``[first, last]`` index pairs (the ``visible_frames`` layout).

    Example:
        >>> run_lengths([False, True, True, False, True])
        [[1, 2], [4, 4]]
    """
    m = np.asarray(mask.cpu() if isinstance(mask, torch.Tensor) else mask, dtype=bool).reshape(-1)
    if m.size == 0:
        return []
    d = np.diff(np.concatenate([[0], m.astype(np.int8), [0]]))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1) - 1
    return [[int(a), int(b)] for a, b in zip(starts, ends)]


def _as_K(K: Any) -> torch.Tensor:
    if isinstance(K, Mapping):
        try:
            vals = [float(K[k]) for k in ("fx", "fy", "cx", "cy")]
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"K: intrinsics dict needs fx, fy, cx, cy numbers, got {K!r}") from exc
        fx, fy, cx, cy = vals
        return torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=torch.float64)
    t = torch.as_tensor(np.asarray(K, dtype=np.float64))
    if t.shape != (3, 3) or not torch.isfinite(t).all():
        raise ValueError(f"K: expected a finite 3×3 intrinsic matrix, got shape {tuple(t.shape)}")
    if t[0, 0] <= 0 or t[1, 1] <= 0:
        raise ValueError(f"K: focal lengths must be positive, got fx={t[0, 0]}, fy={t[1, 1]}")
    return t


def _object_tensors(objects: Sequence[SceneObject]) -> dict[str, torch.Tensor]:
    def stack(name: str, shape: tuple[int, ...]) -> torch.Tensor:
        if not objects:
            return torch.zeros((0, *shape), dtype=torch.float64)
        return torch.as_tensor(np.stack([getattr(o, name) for o in objects]), dtype=torch.float64)

    return {
        "centroid": stack("centroid", (3,)),
        "axes_lengths": stack("axes_lengths", (3,)),
        "rotation": stack("rotation", (3, 3)),
        "corners": stack("corners", (8, 3)),
    }


def _depth_at(depth: Any, uv: torch.Tensor, width: int, height: int) -> float | None:
    u, v = float(uv[0]), float(uv[1])
    if not (0.0 <= u < width and 0.0 <= v < height):
        return None
    d = np.asarray(depth.detach().cpu() if isinstance(depth, torch.Tensor) else depth)
    d = d.reshape(d.shape[0], d.shape[1]) if d.ndim == 3 else d
    if d.shape != (height, width):
        raise ValueError(f"keyframe depth map has shape {d.shape}, expected ({height}, {width})")
    val = float(d[int(v), int(u)])
    return _r(val) if math.isfinite(val) else None


# --------------------------------------------------------------------------------------------
# builder


def build_metadata(
    scene: Scene,
    trajectory_name: str,
    c2w: torch.Tensor | np.ndarray,
    *,
    fps: float,
    width: int,
    height: int,
    K: Any,
    keyframe_indices: Sequence[int],
    trajectory_type: str | None = None,
    sampler: str = DEFAULT_FRAME_SET,
    alpha: float | None = SE3FPS_ALPHA,
    poses_file: str | None = None,
    generator: Mapping[str, Any] | None = None,
    keyframe_depths: Mapping[int, Any] | None = None,
    include_poses: bool = True,
    min_depth: float = 0.05,
) -> dict[str, Any]:
    """The metadata dict of one video (benchmark.md §3.2), computed in float64.

    Args:
        scene: the scene (objects and id) in the metric world.
        trajectory_name: video name (``fast``, ``smooth``, ``slow``, ``rotation``, ``translation``
            or a custom name such as ``rig_patrol``).
        c2w: camera-to-world poses of **all** frames ``[N, 4, 4]``, OpenCV axes, metric world.
        fps: frames per second (30 in the paper).
        width, height: rendered resolution in pixels.
        K: intrinsics at that resolution, ``[3, 3]`` or ``{fx, fy, cx, cy}``.
        keyframe_indices: ascending frame indices of the keyframes (e.g. SE(3)-FPS, k = 8).
        trajectory_type: the paper's trajectory category; defaults to ``trajectory_name`` for the
            five standard names and is required otherwise.
        sampler, alpha: recorded in ``keyframes`` (alpha: SE(3)-FPS weight, None for others).
        poses_file: relative path of the pose JSON (geometry.md §5.6), e.g.
            ``"<scene_id>_hq/video_smooth.json"``; default ``video_<trajectory_name>.json``.
        generator: ``{name, version, parameters, seed}`` of the caller (defaults filled in).
        keyframe_depths: optional ``{frame_index: depth map [H, W] (metres)}``, e.g. the rendered
            expected depth; adds ``per_keyframe[].rendered_depth_m`` at the projected centroid
            (null when the centroid is not in the image) for the occlusion question (B16).
        include_poses: also store the frame-wise poses inline as ``camera_to_world`` (full float64
            precision); the pose JSON referenced by ``poses_file`` holds the same poses.
        min_depth: near distance of the visibility rule (0.05 m).

    Returns:
        A JSON-serialisable dict (floats rounded to 6 decimals except the poses).

    Example:
        >>> import numpy as np, torch
        >>> from dyn3d.scenes.scannetpp import Scene, CaptureIntrinsics
        >>> from dyn3d.scenes.scannetpp import obb_from_annotation, SceneObject
        >>> c, l, R, corners, lo, hi = obb_from_annotation({"centroid": [0.0, 3.0, 0.5],
        ...     "axesLengths": [1.0, 1.0, 1.0], "normalizedAxes": [1, 0, 0, 0, 1, 0, 0, 0, 1]})
        >>> scene = Scene("demo", Path("."), [SceneObject(7, "chair", c, l, R, corners, lo, hi)],
        ...               np.eye(4)[None], ["f0"], CaptureIntrinsics(50, 50, 50, 50, 100, 100),
        ...               np.array([[-1.0, -1, 0], [1, 5, 3]]))
        >>> c2w = torch.eye(4, dtype=torch.float64).repeat(3, 1, 1)
        >>> c2w[:, :3, :3] = torch.tensor([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # looking along +y
        >>> c2w[:, 1, 3] = torch.tensor([0.0, 0.5, 1.0])
        >>> meta = build_metadata(scene, "translation", c2w, fps=30, width=100, height=100,
        ...                       K=[[50, 0, 50], [0, 50, 50], [0, 0, 1]], keyframe_indices=[0, 2])
        >>> meta["camera_motion"]["total_distance"], meta["objects"][0]["visible_frames"]
        (1.0, [[0, 2]])
        >>> meta["objects"][0]["per_keyframe"][1]["direction_8"]
        'Front'
    """
    from dyn3d.geometry import (
        box_visible,
        egocentric_direction,
        pairwise_distances,
        point_box_distance,
        project_points,
        trajectory_stats,
        validate_poses,
        world_to_camera,
    )
    from dyn3d.geometry.se3 import inverse

    if not isinstance(trajectory_name, str) or not trajectory_name.strip():
        raise ValueError(f"trajectory_name must be a non-empty string, got {trajectory_name!r}")
    if trajectory_type is None:
        if trajectory_name not in TRAJECTORY_NAMES:
            raise ValueError(
                f"trajectory_type is required for a custom trajectory_name {trajectory_name!r} "
                f"(the standard names are {', '.join(TRAJECTORY_NAMES)})"
            )
        trajectory_type = trajectory_name
    check_fps(fps)
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
            raise ValueError(f"{name} must be a positive integer, got {v!r}")
    poses = torch.as_tensor(np.asarray(c2w.detach().cpu() if isinstance(c2w, torch.Tensor) else c2w),
                            dtype=torch.float64)  # fmt: skip
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or poses.shape[0] == 0:
        raise ValueError(f"c2w: expected shape [N, 4, 4] with N >= 1, got {tuple(poses.shape)}")
    validate_poses(poses, name="c2w")
    n = int(poses.shape[0])
    kf = [int(i) for i in keyframe_indices]
    if not kf or kf != sorted(set(kf)) or kf[0] < 0 or kf[-1] >= n:
        raise ValueError(
            f"keyframe_indices must be non-empty, ascending, unique and in [0, {n}), got {kf!r}"
        )
    Kt = _as_K(K)

    stats = trajectory_stats(poses, fps=float(fps))
    motion = stats.as_camera_motion()
    camera_motion = {k: motion[k] for k in _CAMERA_MOTION_FIELDS}
    if kf[0] != 0:  # D8: the frame of the first *keyframe* (frame 0 for every dyn3d sampler)
        R0 = poses[kf[0], :3, :3]
        camera_motion["displacement_vector"] = _rl(R0.T @ stats.displacement_vector_world)
    dd = delta_d(poses, kf)

    w2c = inverse(poses)  # [N, 4, 4]
    centres = poses[:, :3, 3]
    objs = list(scene.objects)
    ot = _object_tensors(objs)
    n_obj = len(objs)
    if n_obj:
        vis = box_visible(ot["corners"][:, None], Kt, w2c[None], int(width), int(height),
                          min_depth=min_depth)  # [O, N]  # fmt: skip
        kfi = torch.tensor(kf, dtype=torch.long)
        cam = world_to_camera(ot["centroid"][:, None, None], w2c[kfi][None])[:, :, 0]  # [O, k, 3]
        d_cent = torch.linalg.vector_norm(centres[kfi][None] - ot["centroid"][:, None], dim=-1)
        d_close = point_box_distance(
            centres[kfi][None], ot["centroid"][:, None], ot["axes_lengths"][:, None], ot["rotation"][:, None]
        )  # [O, k]
        dirs = egocentric_direction(cam)
        uv = project_points(ot["centroid"][:, None, None], Kt, w2c[kfi][None])[0][:, :, 0]
    objects_out = []
    for i, obj in enumerate(objs):
        per_kf = []
        for j, f in enumerate(kf):
            entry = {
                "frame_index": f,
                "visible": bool(vis[i, f]),
                "cam_xyz": _rl(cam[i, j]),
                "distance_centroid_m": _r(d_cent[i, j]),
                "distance_closest_m": _r(d_close[i, j]),
                "direction_8": DIRECTIONS_8[int(dirs.dir8[i, j])],
                "direction_4": DIRECTIONS_4[int(dirs.dir4[i, j])],
                "azimuth_deg": _r(dirs.azimuth_deg[i, j]),
            }
            if keyframe_depths is not None and f in keyframe_depths:
                in_front = float(cam[i, j, 2]) > min_depth
                entry["rendered_depth_m"] = (
                    _depth_at(keyframe_depths[f], uv[i, j], int(width), int(height)) if in_front else None
                )
            per_kf.append(entry)
        objects_out.append({
            "object_id": obj.object_id,
            "label": obj.label,
            "centroid": _rl(obj.centroid),
            "obb": {
                "axes_lengths": _rl(obj.axes_lengths),
                "rotation": _rl(obj.rotation),
                "corners": _rl(obj.corners),
                "min": _rl(obj.min),
                "max": _rl(obj.max),
            },
            "visible_frames": run_lengths(vis[i]),
            "per_keyframe": per_kf,
        })  # fmt: skip
    dist = pairwise_distances(ot["centroid"]) if n_obj else torch.zeros((0, 0), dtype=torch.float64)

    import dyn3d

    gen = {"name": "dyn3d", "version": dyn3d.__version__, "parameters": {}, "seed": None}
    if generator is not None:
        gen.update(dict(generator))
    meta: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "scene_id": scene.scene_id,
        "trajectory_name": trajectory_name,
        "trajectory_type": trajectory_type,
        "num_frames": n,
        "fps": float(fps),
        "duration_s": _r(n / float(fps)),
        "width": int(width),
        "height": int(height),
        "intrinsics": {"fx": _r(Kt[0, 0]), "fy": _r(Kt[1, 1]), "cx": _r(Kt[0, 2]), "cy": _r(Kt[1, 2])},
        "camera_motion": camera_motion,
        "keyframes": {
            "sampler": sampler,
            "k": len(kf),
            "alpha": None if alpha is None else float(alpha),
            "indices": kf,
            "delta_d_m": _r(dd),
            "delta_d_bucket": delta_d_bucket(round(dd, _DECIMALS)),
        },
        "objects": objects_out,
        "inter_object_distances": {
            "object_ids": [o.object_id for o in objs],
            "centroid_m": _rl(dist),
        },
        "poses_file": poses_file if poses_file is not None else f"video_{trajectory_name}.json",
        "generator": gen,
    }
    if include_poses:
        meta["camera_to_world"] = poses.tolist()
    world = getattr(scene, "world", None)
    if world:  # a capture's metric scale and frame (dyn3d.scenes.captures): additive, schema 1
        meta["world"] = dict(world)
    return meta


# --------------------------------------------------------------------------------------------
# validation, load / save


def validate_metadata(meta: Any, *, source: str = "<metadata>") -> dict[str, Any]:
    """Check a metadata dict's version and required fields; raise :class:`MetadataFormatError`.

    Returns ``meta`` unchanged so the call can be chained.
    """
    if not isinstance(meta, dict):
        raise MetadataFormatError(f"{source}: top level must be an object, got {type(meta).__name__}")
    if "schema_version" not in meta:
        raise MetadataFormatError(
            f"{source}: field 'schema_version' missing (not a dyn3d metadata file, or written "
            f"before versioning); this dyn3d reads schema_version {SCHEMA_VERSION}"
        )
    ver = meta["schema_version"]
    if isinstance(ver, bool) or ver != SCHEMA_VERSION:
        raise MetadataFormatError(
            f"{source}: unsupported schema_version {ver!r}; this dyn3d reads schema_version "
            f"{SCHEMA_VERSION} only (regenerate the metadata or use the matching dyn3d version)"
        )
    for key in METADATA_FIELDS:
        if key not in meta:
            raise MetadataFormatError(f"{source}: field {key!r} missing")
    for key in ("num_frames", "width", "height"):
        v = meta[key]
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise MetadataFormatError(f"{source}: field {key!r} must be a positive integer, got {v!r}")
    cm = meta["camera_motion"]
    if not isinstance(cm, dict):
        raise MetadataFormatError(f"{source}: field 'camera_motion' must be an object")
    for key in _CAMERA_MOTION_FIELDS:
        if key not in cm:
            raise MetadataFormatError(f"{source}: field 'camera_motion.{key}' missing")
    kf = meta["keyframes"]
    if not isinstance(kf, dict) or not isinstance(kf.get("indices"), list):
        raise MetadataFormatError(f"{source}: field 'keyframes.indices' must be a list")
    if not isinstance(meta["objects"], list):
        raise MetadataFormatError(f"{source}: field 'objects' must be a list")
    for i, o in enumerate(meta["objects"]):
        for key in ("object_id", "label", "centroid", "obb", "visible_frames", "per_keyframe"):
            if not isinstance(o, dict) or key not in o:
                raise MetadataFormatError(f"{source}: field 'objects[{i}].{key}' missing")
    return meta


def metadata_path(meta_root: str | Path, scene_id: str, trajectory_name: str) -> Path:
    """``<meta_root>/<scene_id>/video_<trajectory_name>.meta.json`` (benchmark.md §3.2)."""
    return Path(meta_root) / scene_id / f"video_{trajectory_name}.meta.json"


def save_metadata(path: str | Path, meta: Mapping[str, Any]) -> Path:
    """Validate and write ``meta`` as JSON (atomic: a temporary file renamed into place).

    The output is deterministic: same dict → same bytes (keys in insertion order, 1-space indent).
    """
    path = Path(path)
    validate_metadata(dict(meta), source=str(path))
    # ASCII escapes (json.dumps' default), unlike io.json_text: files written before stay byte-equal
    return atomic_write_text(path, json.dumps(meta, indent=1, allow_nan=False) + "\n")


def load_metadata(path: str | Path) -> dict[str, Any]:
    """Read a metadata file; refuses unknown schema versions and missing fields (names the file)."""
    path = Path(path)
    if not path.is_file():
        raise MetadataFormatError(f"{path}: file not found")
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MetadataFormatError(f"{path}: not valid JSON ({exc})") from exc
    return validate_metadata(meta, source=str(path))
