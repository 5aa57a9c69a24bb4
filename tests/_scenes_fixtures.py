"""A hand-built ScanNet++-layout scene with known boxes, poses and defects (for the scene tests).

Every number here is written by hand (not produced by dyn3d), so the loader and the metadata are
checked against independent values.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

F = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV <-> OpenGL camera axes (c2w · F)

# --- objects with known boxes ------------------------------------------------------------------
# chair: yaw 30° about z; axes as columns = (cos30, sin30, 0), (−sin30, cos30, 0), (0, 0, 1).
C30, S30 = math.cos(math.radians(30)), math.sin(math.radians(30))
CHAIR = {
    "object_id": 1,
    "label": "chair",
    "centroid": [2.0, 2.0, 0.5],
    "axes_lengths": [1.0, 0.5, 0.8],
    "rotation": [[C30, -S30, 0.0], [S30, C30, 0.0], [0.0, 0.0, 1.0]],
    # AABB half extents by hand: x = cos30·0.5 + sin30·0.25, y = sin30·0.5 + cos30·0.25, z = 0.4
    "half": [C30 * 0.5 + S30 * 0.25, S30 * 0.5 + C30 * 0.25, 0.4],
}
# table: axes are a cyclic permutation, so the row-wise and the column reading differ:
# axis0 (2.0 m) = world z, axis1 (0.6 m) = world x, axis2 (0.4 m) = world y.
TABLE = {
    "object_id": 5,
    "label": "table",
    "centroid": [1.0, 0.5, 1.0],
    "axes_lengths": [2.0, 0.6, 0.4],
    "rotation": [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]],
    "half": [0.3, 0.2, 1.0],
}


def _obb(centroid, lengths, rotation, half, *, column_wise: bool = False) -> dict:
    R = np.asarray(rotation, dtype=np.float64)
    axes = R.T if not column_wise else R  # row-wise storage: row i of R.T = axis i
    c = np.asarray(centroid)
    return {
        "centroid": list(centroid),
        "axesLengths": list(lengths),
        "normalizedAxes": axes.reshape(-1).tolist(),
        "min": (c - np.asarray(half)).tolist(),
        "max": (c + np.asarray(half)).tolist(),
    }


def segments_anno() -> dict:
    groups = [
        {"id": 0, "objectId": 1, "label": "chair", "segments": [1],
         "obb": _obb(CHAIR["centroid"], CHAIR["axes_lengths"], CHAIR["rotation"], CHAIR["half"])},
        {"id": 1, "objectId": 5, "label": " Table ", "segments": [2],
         "obb": _obb(TABLE["centroid"], TABLE["axes_lengths"], TABLE["rotation"], TABLE["half"])},
        {"id": 2, "objectId": 9, "label": "Wall", "segments": [3],
         "obb": _obb([2, 0, 1.25], [4, 0.05, 2.5], np.eye(3), [2, 0.025, 1.25])},
        {"id": 3, "objectId": 10, "label": "REMOVE", "segments": [4],
         "obb": _obb([1, 1, 1], [1, 1, 1], np.eye(3), [0.5, 0.5, 0.5])},
        {"id": 4, "objectId": 11, "label": "lamp", "segments": [5],
         "obb": {**_obb([1, 1, 1], [1, 1, 1], np.eye(3), [0.5, 0.5, 0.5]), "centroid": [1, float("nan"), 1]}},
        {"id": 5, "objectId": 12, "label": "book", "segments": [6],
         "obb": _obb([1, 1, 1], [0.3, 0.2, 0.005], np.eye(3), [0.15, 0.1, 0.0025])},
        # min/max written for the column reading of normalizedAxes: must be refused
        {"id": 6, "objectId": 13, "label": "sofa", "segments": [7],
         "obb": _obb(TABLE["centroid"], TABLE["axes_lengths"], TABLE["rotation"], [0.2, 1.0, 0.3],
                     column_wise=False) | {"min": [0.8, -0.5, 0.7], "max": [1.2, 1.5, 1.3]}},
        {"id": 7, "objectId": 14, "label": "", "segments": [8],
         "obb": _obb([1, 1, 1], [1, 1, 1], np.eye(3), [0.5, 0.5, 0.5])},
        {"id": 8, "objectId": 1, "label": "cup", "segments": [9],
         "obb": _obb([1, 1, 1], [0.1, 0.1, 0.1], np.eye(3), [0.05, 0.05, 0.05])},
        {"id": 9, "objectId": 15, "label": "bag", "segments": [10]},
    ]  # fmt: skip
    return {"sceneId": "fixture", "segGroups": groups}


#: expected skip counts of the fixture
EXPECTED_SKIPS = {
    "background": 1,
    "bookkeeping label": 1,
    "bad obb": 3,  # NaN centroid, degenerate 5 mm axis, min/max of the column reading
    "unknown label": 1,
    "duplicate object id": 1,
    "missing obb": 1,
    "is_bad frame": 1,
    "bad transform_matrix": 1,
}


def cv_pose(position, yaw_deg: float) -> np.ndarray:
    """OpenCV c2w with a horizontal optical axis at heading ``yaw_deg`` (about +z), by hand."""
    p = math.radians(yaw_deg)
    # exact zeros at multiples of 90° (cos 90° is 6e-17 in floating point)
    c, s = (0.0 if abs(v) < 1e-12 else v for v in (math.cos(p), math.sin(p)))
    out = np.eye(4)
    out[:3, 0] = [s, -c, 0.0]  # x right
    out[:3, 1] = [0.0, 0.0, -1.0]  # y down
    out[:3, 2] = [c, s, 0.0]  # z forward
    out[:3, 3] = position
    return out


CAPTURE_CV = [cv_pose([0.5, 0.5, 1.5], 0.0), cv_pose([1.0, 0.5, 1.5], 45.0), cv_pose([1.5, 1.0, 1.4], 90.0)]
INTRINSICS = {"fl_x": 100.0, "fl_y": 110.0, "cx": 64.0, "cy": 48.0, "w": 128, "h": 96}


def transforms() -> dict:
    frames = [
        {"file_path": "DSC00001.JPG", "transform_matrix": (CAPTURE_CV[0] @ F).tolist(), "is_bad": False},
        {"file_path": "DSC00002.JPG", "transform_matrix": (CAPTURE_CV[1] @ F).tolist(), "is_bad": True},
        {"file_path": "DSC00003.JPG", "transform_matrix": (CAPTURE_CV[1] @ F).tolist()},
        {"file_path": "DSC00004.JPG", "transform_matrix": [[float("nan")] * 4] * 4, "is_bad": False},
        {"file_path": "DSC00005.JPG", "transform_matrix": (CAPTURE_CV[2] @ F).tolist(), "is_bad": False},
    ]
    return {**INTRINSICS, "k1": 0.0, "k2": 0.0, "k3": 0.0, "k4": 0.0,
            "camera_model": "PINHOLE", "frames": frames, "test_frames": []}  # fmt: skip


MESH_BOUNDS = np.array([[0.0, 0.0, 0.0], [4.0, 3.0, 2.5]])


def write_fixture(root: Path, scene_id: str = "fixture0001") -> Path:
    """Write the scene to ``root / scene_id`` and return the scene directory."""
    import trimesh

    scene = root / scene_id
    (scene / "scans").mkdir(parents=True)
    (scene / "dslr" / "nerfstudio").mkdir(parents=True)
    box = trimesh.creation.box(bounds=MESH_BOUNDS)
    box.export(scene / "scans" / "mesh_aligned_0.05.ply")
    (scene / "scans" / "segments_anno.json").write_text(json.dumps(segments_anno()))
    (scene / "dslr" / "nerfstudio" / "transforms.json").write_text(json.dumps(transforms()))
    return scene
