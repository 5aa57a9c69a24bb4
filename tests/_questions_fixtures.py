"""Hand-built video for the question tests (benchmark.md §3.2 metadata form + raw evidence).

The camera strafes along world +x from (0, 0, 1) to (2.4, 0, 1) in 41 frames at 10 fps (4.1 s),
always facing world +y with no roll or pitch. Its OpenCV rotation has columns x = (1, 0, 0),
y = (0, 0, -1), z = (0, 1, 0), so a world point P seen from the camera centre C has camera
coordinates (Px - Cx, 1 - Pz, Py) — simple enough to compute every answer by hand (the values are
written out in tests/test_questions_types.py). Keyframes are frames 0, 20, 40 (C_x = 0, 1.2, 2.4).
Image 640 x 480, fx = fy = 320, principal point (320, 240): a point is in view iff
z > 0.05, -1 <= x/z < 1 and -0.75 <= y/z < 0.75.

Boxes are axis-aligned (rotation = identity). Rendered expected depth at each projected centroid
(``rendered_depth_m``) equals the camera z except where an occlusion is staged below.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np

W, H, F, CX, CY = 640, 480, 320.0, 320.0, 240.0
N_FRAMES, FPS = 41, 10.0
KEYFRAMES = [0, 20, 40]

# (object_id, label, centroid, full lengths)
OBJECTS = [
    (1, "chair", (0.5, 2.0, 0.5), (0.5, 0.5, 1.0)),
    (2, "table", (1.2, 1.0, 0.4), (1.6, 0.8, 0.8)),
    (3, "sofa", (3.0, 3.0, 0.45), (2.0, 0.9, 0.9)),
    (4, "lamp", (3.4, 1.0, 0.8), (0.3, 0.3, 1.5)),
    (5, "plant", (-1.0, 2.5, 0.5), (0.4, 0.4, 1.0)),
    (6, "cup", (0.8, 2.2, 0.8), (0.1, 0.1, 0.12)),
    (7, "cup", (1.6, 2.2, 0.8), (0.1, 0.1, 0.12)),
    (8, "box", (1.0, -1.0, 0.3), (0.4, 0.4, 0.4)),
    (9, "tv", (1.2, 0.5, 1.0), (0.2, 0.1, 0.2)),
]
# staged occlusions: (frame, object_id) -> rendered depth at the centroid pixel
OCCLUSION = {(0, 5): 1.0, (40, 1): 1.0}
# and one unoccluded object slightly in front of its own centre
DEPTH_OVERRIDE = {(0, 1): 1.95}

R_CAM = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]).T  # rows are the columns x, y, z


def centre(i: int) -> np.ndarray:
    return np.array([0.06 * i, 0.0, 1.0])


def poses() -> np.ndarray:
    c2w = np.tile(np.eye(4), (N_FRAMES, 1, 1))
    for i in range(N_FRAMES):
        c2w[i, :3, :3] = R_CAM
        c2w[i, :3, 3] = centre(i)
    return c2w


def cam_xyz(p, i: int) -> np.ndarray:
    c = centre(i)
    return np.array([p[0] - c[0], 1.0 - p[2], p[1]])


def corners(c, L) -> np.ndarray:
    c, h = np.asarray(c, float), np.asarray(L, float) / 2
    return np.array([c + h * np.array([sx, sy, sz]) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])


def in_view_point(q) -> bool:
    x, y, z = q
    return z > 0.05 and 0 <= F * x / z + CX < W and 0 <= F * y / z + CY < H


def visible(c, L, i) -> bool:
    return any(in_view_point(cam_xyz(p, i)) for p in corners(c, L))


def closest(c, L, i) -> float:
    lo, hi = np.asarray(c) - np.asarray(L) / 2, np.asarray(c) + np.asarray(L) / 2
    q = np.clip(centre(i), lo, hi)
    return float(np.linalg.norm(q - centre(i)))


def runs(flags) -> list[list[int]]:
    out, start = [], None
    for i, f in enumerate(list(flags) + [False]):
        if f and start is None:
            start = i
        if not f and start is not None:
            out.append([start, i - 1])
            start = None
    return out


def rendered_depth(oid, c, i) -> float | None:
    q = cam_xyz(c, i)
    if not in_view_point(q):
        return None
    return OCCLUSION.get((i, oid), DEPTH_OVERRIDE.get((i, oid), float(q[2])))


def make_meta(trajectory_name: str = "smooth") -> dict:
    """The hand-built video's metadata dict (benchmark.md §3.2)."""
    objects = []
    for oid, label, c, L in OBJECTS:
        per_kf = []
        for i in KEYFRAMES:
            q = cam_xyz(c, i)
            per_kf.append({
                "frame_index": i,
                "visible": visible(c, L, i),
                "cam_xyz": [round(float(v), 6) for v in q],
                "distance_centroid_m": round(float(np.linalg.norm(q)), 6),
                "distance_closest_m": round(closest(c, L, i), 6),
                "direction_8": None,
                "direction_4": None,
                "rendered_depth_m": rendered_depth(oid, c, i),
            })
        cs = corners(c, L)
        objects.append({
            "object_id": oid,
            "label": label,
            "centroid": list(c),
            "obb": {"axes_lengths": list(L), "rotation": np.eye(3).tolist(), "corners": cs.tolist(),
                    "min": cs.min(0).tolist(), "max": cs.max(0).tolist()},
            "visible_frames": runs(visible(c, L, i) for i in range(N_FRAMES)),
            "per_keyframe": per_kf,
        })
    ids = [o[0] for o in OBJECTS]
    cents = np.array([o[2] for o in OBJECTS])
    return {
        "scene_id": "hand0",
        "trajectory_name": trajectory_name,
        "trajectory_type": trajectory_name,
        "num_frames": N_FRAMES,
        "fps": FPS,
        "duration_s": N_FRAMES / FPS,
        "width": W,
        "height": H,
        "intrinsics": {"fx": F, "fy": F, "cx": CX, "cy": CY},
        "camera_motion": {
            "total_distance": 2.4,
            "displacement_distance": 2.4,
            "displacement_vector_world": [2.4, 0.0, 0.0],
            "displacement_vector": [2.4, 0.0, 0.0],
            "rotation_angle": 0.0,
            "average_speed": round(2.4 / 4.1, 6),
            "start_position": [0.0, 0.0, 1.0],
            "end_position": [2.4, 0.0, 1.0],
        },
        "keyframes": {"sampler": "se3fps", "k": 3, "alpha": 0.7, "indices": list(KEYFRAMES),
                      "delta_d_m": 1.2, "delta_d_bucket": 1.0},
        "objects": objects,
        "inter_object_distances": {
            "object_ids": ids,
            "centroid_m": np.linalg.norm(cents[:, None] - cents[None], axis=-1).round(6).tolist(),
        },
        "poses_file": f"video_{trajectory_name}.json",
        "generator": {"name": "tests", "version": "0", "parameters": {}, "seed": 0},
    }


def rotation_poses(n: int = 41) -> np.ndarray:
    """A camera spinning in place about world +z at (0, 0, 1): n steps of 360°/n, as
    :func:`dyn3d.geometry.rotation_in_place` (accumulated 360°·(n−1)/n; the last view is not the first)."""
    c2w = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        psi = 2 * np.pi * i / n
        c2w[i, :3, 0] = (np.sin(psi), -np.cos(psi), 0.0)
        c2w[i, :3, 1] = (0.0, 0.0, -1.0)
        c2w[i, :3, 2] = (np.cos(psi), np.sin(psi), 0.0)
        c2w[i, :3, 3] = (0.0, 0.0, 1.0)
    return c2w


def make_rotation_meta(rotation_angle: float = 360.0) -> dict:
    """A 360° in-place spin (41 frames, 10 fps) with no objects: for B3, B4, B17, B18.

    ``rotation_angle`` 360.0 (the default) probes the bin-edge rule; QC against
    :func:`rotation_poses` needs their own angle, ``round(360 * 40 / 41, 6)``."""
    m = copy.deepcopy(make_meta("rotation"))
    m["objects"] = []
    m["inter_object_distances"] = {"object_ids": [], "centroid_m": []}
    m["camera_motion"].update(total_distance=0.0, displacement_distance=0.0, displacement_vector_world=[0.0] * 3,
                              displacement_vector=[0.0] * 3, rotation_angle=rotation_angle, average_speed=0.0,
                              end_position=[0.0, 0.0, 1.0])
    m["keyframes"].update(delta_d_m=0.0, delta_d_bucket=0.1)
    return m


def depth_maps() -> dict[int, np.ndarray]:
    """Rendered expected depth of the keyframes: far background, staged values at each centroid."""
    maps = {}
    for i in KEYFRAMES:
        dm = np.full((H, W), 100.0, dtype=np.float32)
        for oid, _, c, _ in OBJECTS:
            d = rendered_depth(oid, c, i)
            if d is None:
                continue
            x, y, z = cam_xyz(c, i)
            u, v = int(F * x / z + CX), int(F * y / z + CY)
            dm[max(v - 1, 0):v + 2, max(u - 1, 0):u + 2] = d
        maps[i] = dm
    return maps


def write_segments_anno(path: Path) -> Path:
    """The fixture's boxes as a ScanNet++ ``segments_anno.json`` (normalizedAxes row-wise)."""
    groups = []
    for oid, label, c, L in OBJECTS:
        cs = corners(c, L)
        groups.append({"id": oid, "objectId": oid, "label": label, "segments": [],
                       "obb": {"centroid": list(c), "axesLengths": list(L),
                               "normalizedAxes": np.eye(3).reshape(-1).tolist(),
                               "min": cs.min(0).tolist(), "max": cs.max(0).tolist()}})
    path.write_text(json.dumps({"segGroups": groups}))
    return path
