"""Read a ScanNet++ scene directory (plus a splatfacto run) into one metric world.

A scene directory holds, as users download it from ScanNet++ and train it with nerfstudio::

    <scene_dir>/
      scans/mesh_aligned_0.05.ply            aligned mesh, metric, z up
      scans/segments_anno.json               segGroups with oriented boxes (obb)
      dslr/nerfstudio/transforms.json        OpenGL camera-to-world poses, is_bad flags
      dslr/nerfstudio/transforms_undistorted.json   (optional) pinhole intrinsics, preferred
      splatfacto/ | outputs/<exp>/splatfacto/<timestamp>/   the splatfacto run (optional)

:func:`load_scene` returns a :class:`Scene` whose objects, capture poses and mesh bounds live in the
ScanNet++ world (metres, z up, OpenCV camera axes for poses); the Gaussians of the splatfacto run are
loaded on demand with :meth:`Scene.load_gaussians` and carry their ``dataparser_transforms.json``
so that :meth:`dyn3d.render.GaussianScene.render` takes metric world-to-camera matrices.

Malformed input never passes silently: a scene-level defect (missing file, unreadable JSON, wrong
field types) raises :class:`SceneFormatError` (a ``ValueError``) naming the file, field and value; an
object-level defect (NaN or degenerate box, min/max not reproduced, unknown label, duplicate id) and
a bad capture frame are skipped, logged and counted in :attr:`Scene.skipped`. :func:`load_scenes`
loads many scenes and reports (never raises for) the ones that fail.
"""

from __future__ import annotations

import json
import logging
import math
from collections import Counter
from collections.abc import Collection, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    import trimesh

    from dyn3d.render import GaussianScene

__all__ = [
    "BACKGROUND_LABELS",
    "BOOKKEEPING_LABELS",
    "DEFAULT_BACKGROUND_LABELS",
    "CaptureIntrinsics",
    "MESH_FILE",
    "SEGMENTS_ANNO_FILE",
    "TRANSFORMS_FILE",
    "Scene",
    "SceneFormatError",
    "SceneObject",
    "find_splatfacto_run",
    "load_scene",
    "load_scenes",
    "obb_from_annotation",
    "registration_error",
    "REGISTRATION_TOLERANCE_M",
]

logger = logging.getLogger(__name__)

MESH_FILE = "scans/mesh_aligned_0.05.ply"
SEGMENTS_ANNO_FILE = "scans/segments_anno.json"
TRANSFORMS_FILE = "dslr/nerfstudio/transforms.json"
TRANSFORMS_UNDISTORTED_FILE = "dslr/nerfstudio/transforms_undistorted.json"

#: The 23 non-interactive background categories dyn3d removes (benchmark.md §4.2). The paper
#: removes 23 categories but does not publish them; this list mirrors the count and is dyn3d's
#: provisional choice. Matching is on the lower-cased, stripped raw ScanNet++ label.
DEFAULT_BACKGROUND_LABELS: tuple[str, ...] = (
    "wall",
    "floor",
    "ceiling",
    "ceiling beam",
    "beam",
    "pillar",
    "column",
    "pipe",
    "doorframe",
    "door frame",
    "window frame",
    "window sill",
    "windowsill",
    "skirting board",
    "baseboard",
    "wall panel",
    "stairs",
    "staircase",
    "railing",
    "blinds",
    "curtain",
    "ceiling light",
    "cable",
)
BACKGROUND_LABELS = DEFAULT_BACKGROUND_LABELS

#: Annotator bookkeeping labels of ScanNet++ (not objects); always dropped, counted separately.
BOOKKEEPING_LABELS: tuple[str, ...] = ("remove", "split", "object", "unknown")

#: Valid range of every OBB axis length in metres (benchmark.md §4.2).
MIN_AXIS_LENGTH_M = 0.02
MAX_AXIS_LENGTH_M = 15.0
#: Tolerances of the OBB checks. The corners' axis-aligned bounds must reproduce the stored
#: min/max; ScanNet++ writes full float precision, 1 mm leaves room for re-serialised files.
OBB_MINMAX_ATOL_M = 1e-3
ORTHONORMAL_ATOL = 1e-4


class SceneFormatError(ValueError):
    """A scene file is missing or malformed; the message names the file, field and value."""


# --------------------------------------------------------------------------------------------
# data classes


@dataclass(frozen=True, eq=False)  # numpy fields: identity equality, hashable
class SceneObject:
    """One annotated object with its oriented box in the ScanNet++ world (metres).

    Attributes:
        object_id: ``objectId`` of the segGroup (instance id, unique in the scene).
        label: raw label, stripped (original case kept).
        centroid: box centre ``[3]``.
        axes_lengths: **full** extents along the box axes ``[3]``.
        rotation: ``[3, 3]`` with the box axes as **columns** (``normalizedAxes`` is stored
            row-wise, so this is ``reshape(3, 3).T``); orthonormal, det +1.
        corners: ``[8, 3]`` corners in :func:`dyn3d.geometry.box_corners` order.
        min: axis-aligned lower bound of the corners ``[3]``.
        max: axis-aligned upper bound of the corners ``[3]``.
    """

    object_id: int
    label: str
    centroid: np.ndarray
    axes_lengths: np.ndarray
    rotation: np.ndarray
    corners: np.ndarray
    min: np.ndarray
    max: np.ndarray

    @property
    def obb(self) -> dict[str, list]:
        """The box as plain lists (the metadata ``obb`` layout, benchmark.md §3.2)."""
        return {
            "axes_lengths": self.axes_lengths.tolist(),
            "rotation": self.rotation.tolist(),
            "corners": self.corners.tolist(),
            "min": self.min.tolist(),
            "max": self.max.tolist(),
        }


@dataclass(frozen=True)
class CaptureIntrinsics:
    """Pinhole intrinsics of the capture camera in pixels (undistorted when available)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    camera_model: str = "PINHOLE"
    source: str = ""

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the usual name of the matrix
        """``[3, 3]`` float64 intrinsic matrix."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    def scaled(self, width: int, height: int) -> CaptureIntrinsics:
        """The same camera resampled to ``width × height`` pixels (pixel-centre convention +0.5)."""
        sx, sy = width / self.width, height / self.height
        return CaptureIntrinsics(
            self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy, int(width), int(height),
            self.camera_model, self.source,
        )  # fmt: skip


@dataclass(eq=False)
class Scene:
    """A ScanNet++ scene in its metric world (z up, metres).

    Attributes:
        scene_id: folder name of the scene.
        root: the scene directory.
        objects: foreground objects (background and bookkeeping labels removed, bad boxes skipped),
            sorted by ``object_id``.
        capture_c2w: ``[M, 4, 4]`` float64 camera-to-world poses of the usable capture frames
            (``is_bad`` dropped), **OpenCV** axes, in file order (capture order for ScanNet++).
        capture_names: ``file_path`` of each pose in ``capture_c2w``.
        intrinsics: capture intrinsics (from ``transforms_undistorted.json`` when present).
        bounds: ``[2, 3]`` axis-aligned bounds of the mesh vertices (min, max).
        splat_run: the splatfacto run directory, or None when the scene has none.
        skipped: reason → count of skipped objects and frames (also logged).
        skipped_details: one line per skip, naming the file, the item and the value.
    """

    scene_id: str
    root: Path
    objects: list[SceneObject]
    capture_c2w: np.ndarray
    capture_names: list[str]
    intrinsics: CaptureIntrinsics
    bounds: np.ndarray
    splat_run: Path | None = None
    skipped: Counter = field(default_factory=Counter)
    skipped_details: list[str] = field(default_factory=list)
    _mesh: Any = field(default=None, repr=False)

    @property
    def mesh_path(self) -> Path:
        return self.root / MESH_FILE

    @property
    def mesh(self) -> trimesh.Trimesh:
        """The aligned mesh (loaded lazily with trimesh, then cached)."""
        if self._mesh is None:
            self._mesh = _load_mesh(self.mesh_path)
        return self._mesh

    @property
    def center(self) -> np.ndarray:
        """Centre of the mesh AABB ``[3]`` (the rotation trajectory's anchor, geometry.md §5.4)."""
        return 0.5 * (self.bounds[0] + self.bounds[1])

    def object(self, object_id: int) -> SceneObject:
        for obj in self.objects:
            if obj.object_id == object_id:
                return obj
        raise KeyError(f"scene {self.scene_id!r} has no object with object_id={object_id}")

    def load_gaussians(self, **kwargs: Any) -> GaussianScene:
        """The splatfacto run as a :class:`dyn3d.render.GaussianScene` (renders from metric poses).

        Keyword arguments go to :meth:`GaussianScene.from_nerfstudio`.
        """
        if self.splat_run is None:
            raise SceneFormatError(
                f"{self.root}: scene {self.scene_id!r} has no splatfacto run "
                "(looked for splatfacto/ and outputs/*/splatfacto/*/ with dataparser_transforms.json)"
            )
        from dyn3d.render import GaussianScene

        return GaussianScene.from_nerfstudio(self.splat_run, **kwargs)


# --------------------------------------------------------------------------------------------
# small readers


def _read_json(path: Path) -> Any:
    if not path.is_file():
        raise SceneFormatError(f"{path}: file not found")
    try:
        with path.open("r", encoding="utf-8") as fh:
            return json.load(fh)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise SceneFormatError(f"{path}: not valid JSON ({exc})") from exc


def _load_mesh(path: Path) -> trimesh.Trimesh:
    import trimesh

    if not path.is_file():
        raise SceneFormatError(f"{path}: file not found")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for broken files
        raise SceneFormatError(f"{path}: cannot read mesh ({type(exc).__name__}: {exc})") from exc
    if len(mesh.vertices) == 0:
        raise SceneFormatError(f"{path}: mesh has no vertices")
    return mesh


def _mesh_bounds(path: Path) -> np.ndarray:
    """AABB of the mesh vertices ``[2, 3]``; reads only the vertex block when possible."""
    verts = _ply_vertices(path)
    if verts is None:
        verts = np.asarray(_load_mesh(path).vertices, dtype=np.float64)
    if verts.shape[0] == 0 or not np.isfinite(verts).all():
        raise SceneFormatError(f"{path}: vertices are empty or not finite")
    return np.stack([verts.min(0), verts.max(0)]).astype(np.float64)


_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


def _ply_vertices(path: Path) -> np.ndarray | None:
    """x, y, z of a binary little-endian PLY's first element ``vertex`` (None: use trimesh).

    Real ScanNet++ meshes have about a million vertices; the AABB needs only the vertex block,
    so this avoids building the full trimesh object for :attr:`Scene.bounds`.
    """
    if not path.is_file():
        raise SceneFormatError(f"{path}: file not found")
    with path.open("rb") as fh:
        if fh.readline().strip() != b"ply":
            raise SceneFormatError(f"{path}: not a PLY file (missing 'ply' magic)")
        fmt, count, props, first, current = None, None, [], None, None
        while True:
            line = fh.readline()
            if not line:
                raise SceneFormatError(f"{path}: PLY header has no end_header")
            parts = line.decode("ascii", "replace").split()
            if not parts:
                continue
            if parts[0] == "format":
                fmt = parts[1]
            elif parts[0] == "element":
                current = parts[1]
                first = current if first is None else first
                if current == "vertex":
                    count = int(parts[2])
            elif parts[0] == "property" and current == "vertex":
                if parts[1] == "list":
                    return None
                props.append((parts[-1], _PLY_TYPES.get(parts[1])))
            elif parts[0] == "end_header":
                break
        if fmt != "binary_little_endian" or first != "vertex" or count is None:
            return None
        if any(t is None for _, t in props):
            return None
        dtype = np.dtype([(n, "<" + t) for n, t in props])
        if not {"x", "y", "z"} <= set(dtype.names or ()):
            raise SceneFormatError(f"{path}: vertex element lacks x, y, z")
        data = np.fromfile(fh, dtype=dtype, count=count)
    if data.shape[0] != count:
        raise SceneFormatError(f"{path}: truncated vertex block ({data.shape[0]} of {count})")
    return np.stack([data["x"], data["y"], data["z"]], axis=1).astype(np.float64)


# --------------------------------------------------------------------------------------------
# objects


def _as_float_array(value: Any, n: int) -> np.ndarray | None:
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        return None
    return arr if arr.shape == (n,) else None


def obb_from_annotation(
    obb: dict[str, Any], *, check_minmax: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Decode a ScanNet++ ``obb`` dict into ``(centroid, axes_lengths, rotation, corners, min, max)``.

    ``normalizedAxes[3i:3i+3]`` is axis i (row-wise storage), so the rotation with the axes as
    columns is ``reshape(3, 3).T``. Checks: every field present and finite; axis lengths in
    [0.02, 15] m; axes orthonormal with det +1; the corners' bounds reproduce ``min``/``max``
    (when stored) — the check that catches a forgotten transpose.

    Raises:
        ValueError: naming the field and value of the first defect.

    Example:
        >>> c, l, R, corners, lo, hi = obb_from_annotation({
        ...     "centroid": [1.0, 2.0, 0.5], "axesLengths": [2.0, 1.0, 1.0],
        ...     "normalizedAxes": [0, 1, 0, -1, 0, 0, 0, 0, 1],
        ...     "min": [0.5, 1.0, 0.0], "max": [1.5, 3.0, 1.0]})
        >>> R[:, 0].tolist()  # axis 0 (length 2 m) points along world +y
        [0.0, 1.0, 0.0]
        >>> corners.shape
        (8, 3)
    """
    if not isinstance(obb, dict):
        raise ValueError(f"obb is not an object: {obb!r}")
    fields = {"centroid": 3, "axesLengths": 3, "normalizedAxes": 9}
    values: dict[str, np.ndarray] = {}
    for name, n in fields.items():
        if name not in obb:
            raise ValueError(f"obb.{name} missing")
        arr = _as_float_array(obb[name], n)
        if arr is None:
            raise ValueError(f"obb.{name} must be {n} numbers, got {obb[name]!r}")
        if not np.isfinite(arr).all():
            raise ValueError(f"obb.{name} not finite: {arr.tolist()}")
        values[name] = arr
    centroid, lengths = values["centroid"], values["axesLengths"]
    bad = (lengths < MIN_AXIS_LENGTH_M) | (lengths > MAX_AXIS_LENGTH_M)
    if bad.any():
        raise ValueError(
            f"obb.axesLengths degenerate {lengths.tolist()} "
            f"(each must be in [{MIN_AXIS_LENGTH_M}, {MAX_AXIS_LENGTH_M}] m)"
        )
    rotation = values["normalizedAxes"].reshape(3, 3).T.copy()
    ortho = np.abs(rotation.T @ rotation - np.eye(3)).max()
    if ortho > ORTHONORMAL_ATOL:
        raise ValueError(
            f"obb.normalizedAxes not orthonormal (max |RᵀR − I| = {ortho:.3g}): "
            f"{values['normalizedAxes'].tolist()}"
        )
    det = float(np.linalg.det(rotation))
    if det < 0:
        raise ValueError(f"obb.normalizedAxes is a reflection (det {det:.3f}), expected det +1")
    corners = _box_corners(centroid, lengths, rotation)
    lo, hi = corners.min(0), corners.max(0)
    if check_minmax:
        for name, ref in (("min", lo), ("max", hi)):
            if name not in obb:
                continue
            stored = _as_float_array(obb[name], 3)
            if stored is None or not np.isfinite(stored).all():
                raise ValueError(f"obb.{name} must be 3 finite numbers, got {obb[name]!r}")
            if not np.allclose(stored, ref, rtol=0.0, atol=OBB_MINMAX_ATOL_M):
                raise ValueError(
                    f"obb.{name} {stored.tolist()} is not reproduced by the box corners "
                    f"{ref.round(4).tolist()} (normalizedAxes must be stored row-wise)"
                )
    return centroid, lengths, rotation, corners, lo, hi


def _box_corners(centroid: np.ndarray, lengths: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    import torch

    from dyn3d.geometry import box_corners

    out = box_corners(
        torch.as_tensor(centroid, dtype=torch.float64),
        torch.as_tensor(lengths, dtype=torch.float64),
        torch.as_tensor(rotation, dtype=torch.float64),
    )
    return out.numpy().astype(np.float64)


def _parse_objects(
    path: Path,
    data: Any,
    *,
    background_labels: Collection[str],
    labels: Collection[str] | None,
    skipped: Counter,
    details: list[str],
) -> list[SceneObject]:
    if not isinstance(data, dict) or "segGroups" not in data:
        raise SceneFormatError(f"{path}: field 'segGroups' missing (top-level keys: "
                               f"{sorted(data) if isinstance(data, dict) else type(data).__name__})")
    groups = data["segGroups"]
    if not isinstance(groups, list):
        raise SceneFormatError(f"{path}: field 'segGroups' must be a list, got {type(groups).__name__}")
    background = {s.strip().lower() for s in background_labels}
    bookkeeping = set(BOOKKEEPING_LABELS)
    allowed = None if labels is None else {s.strip().lower() for s in labels}

    def skip(reason: str, what: str) -> None:
        skipped[reason] += 1
        line = f"{path}: segGroups[{index}] {what}: skipped ({reason})"
        details.append(line)
        logger.warning(line)

    objects: dict[int, SceneObject] = {}
    for index, group in enumerate(groups):  # noqa: B007 - index is read by skip()
        if not isinstance(group, dict):
            skip("malformed group", f"is {type(group).__name__}")
            continue
        raw_id = group.get("objectId", group.get("id"))
        if isinstance(raw_id, bool) or not isinstance(raw_id, (int, float)) or (
            isinstance(raw_id, float) and not raw_id.is_integer()
        ):
            skip("bad object id", f"objectId={raw_id!r}")
            continue
        object_id = int(raw_id)
        label = group.get("label")
        if not isinstance(label, str) or not label.strip():
            skip("unknown label", f"objectId={object_id} label={label!r}")
            continue
        key = label.strip().lower()
        if key in background:
            skipped["background"] += 1
            continue
        if key in bookkeeping:
            skipped["bookkeeping label"] += 1
            continue
        if allowed is not None and key not in allowed:
            skip("unknown label", f"objectId={object_id} label={label!r}")
            continue
        if "obb" not in group:
            skip("missing obb", f"objectId={object_id} label={label!r}")
            continue
        try:
            centroid, lengths, rotation, corners, lo, hi = obb_from_annotation(group["obb"])
        except ValueError as exc:
            skip("bad obb", f"objectId={object_id} label={label!r}: {exc}")
            continue
        if object_id in objects:
            skip("duplicate object id", f"objectId={object_id} label={label!r}")
            continue
        objects[object_id] = SceneObject(
            object_id, label.strip(), centroid, lengths, rotation, corners, lo, hi
        )
    return [objects[k] for k in sorted(objects)]


# --------------------------------------------------------------------------------------------
# capture poses


def _transforms_path(root: Path) -> tuple[Path, Path]:
    """(poses file, intrinsics file): undistorted intrinsics win when that file exists."""
    poses = root / TRANSFORMS_FILE
    undist = root / TRANSFORMS_UNDISTORTED_FILE
    if not poses.is_file() and undist.is_file():
        poses = undist
    return poses, (undist if undist.is_file() else poses)


def _parse_intrinsics(path: Path, data: Any) -> CaptureIntrinsics:
    if not isinstance(data, dict):
        raise SceneFormatError(f"{path}: top level must be an object, got {type(data).__name__}")
    vals: dict[str, float] = {}
    for name in ("fl_x", "fl_y", "cx", "cy", "w", "h"):
        v = data.get(name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise SceneFormatError(f"{path}: field '{name}' must be a positive number, got {v!r}")
        vals[name] = float(v)
    for name in ("w", "h"):
        if not vals[name].is_integer():
            raise SceneFormatError(f"{path}: field '{name}' must be an integer, got {data[name]!r}")
    model = str(data.get("camera_model", "PINHOLE"))
    dist = [float(data.get(k, 0.0) or 0.0) for k in ("k1", "k2", "k3", "k4", "p1", "p2")]
    if model != "PINHOLE" and any(abs(d) > 0 for d in dist):
        logger.warning(
            "%s: camera_model %s with distortion %s; dyn3d renders pinhole, use the toolkit's "
            "transforms_undistorted.json for exact intrinsics", path, model, dist,
        )  # fmt: skip
    return CaptureIntrinsics(
        vals["fl_x"], vals["fl_y"], vals["cx"], vals["cy"], int(vals["w"]), int(vals["h"]),
        model, str(path),
    )  # fmt: skip


def _parse_frames(
    path: Path, data: Any, *, skipped: Counter, details: list[str], include_test_frames: bool
) -> tuple[np.ndarray, list[str]]:
    import torch

    from dyn3d.geometry import opengl_to_opencv, validate_poses

    if not isinstance(data, dict) or not isinstance(data.get("frames"), list):
        got = data.get("frames") if isinstance(data, dict) else data
        raise SceneFormatError(f"{path}: field 'frames' must be a list, got {type(got).__name__}")
    entries = [("frames", i, f) for i, f in enumerate(data["frames"])]
    if include_test_frames:
        extra = data.get("test_frames", [])
        if not isinstance(extra, list):
            raise SceneFormatError(f"{path}: field 'test_frames' must be a list")
        entries += [("test_frames", i, f) for i, f in enumerate(extra)]

    def skip(reason: str, where: str) -> None:
        skipped[reason] += 1
        line = f"{path}: {where}: skipped ({reason})"
        details.append(line)
        logger.warning(line)

    mats, names = [], []
    for key, i, frame in entries:
        where = f"{key}[{i}]"
        if not isinstance(frame, dict):
            skip("malformed frame", f"{where} is {type(frame).__name__}")
            continue
        if frame.get("is_bad", False) is True:
            skipped["is_bad frame"] += 1
            continue
        arr = _as_float_array(frame.get("transform_matrix"), 16)
        if arr is None:  # nerfstudio also accepts 3×4 (the bottom row implied)
            arr = _as_float_array(frame.get("transform_matrix"), 12)
            arr = None if arr is None else np.concatenate([arr, [0.0, 0.0, 0.0, 1.0]])
        if arr is None:
            skip("bad transform_matrix", f"{where}.transform_matrix={frame.get('transform_matrix')!r}")
            continue
        mat = torch.as_tensor(arr.reshape(4, 4), dtype=torch.float64)
        try:
            validate_poses(mat, name="transform_matrix")
        except ValueError as exc:
            skip("bad transform_matrix", f"{where}.{exc}")
            continue
        mats.append(opengl_to_opencv(mat).numpy())
        names.append(str(frame.get("file_path", f"{key}_{i}")))
    if not mats:
        raise SceneFormatError(f"{path}: no usable frames (all missing, malformed or is_bad)")
    return np.stack(mats).astype(np.float64), names


# --------------------------------------------------------------------------------------------
# splatfacto run


def find_splatfacto_run(scene_dir: str | Path) -> Path | None:
    """Locate the splatfacto run of a scene: a folder holding ``dataparser_transforms.json``.

    Looked up, first match wins: ``<scene>/splatfacto/``, then the lexicographically last (newest
    timestamp) ``<scene>/outputs/*/splatfacto/*/`` (nerfstudio's layout).
    """
    root = Path(scene_dir)
    direct = root / "splatfacto"
    if (direct / "dataparser_transforms.json").is_file():
        return direct
    runs = sorted(p.parent for p in root.glob("outputs/*/splatfacto/*/dataparser_transforms.json"))
    return runs[-1] if runs else None


# --------------------------------------------------------------------------------------------
# public loaders


def load_scene(
    scene_dir: str | Path,
    *,
    background_labels: Collection[str] = DEFAULT_BACKGROUND_LABELS,
    labels: Collection[str] | None = None,
    splat_run: str | Path | None = None,
    include_test_frames: bool = False,
) -> Scene:
    """Load a ScanNet++-layout scene directory into one metric world.

    Args:
        scene_dir: ``<data_root>/data/<scene_id>`` (the folder name is the scene id).
        background_labels: labels (lower-cased, stripped) dropped as background; default: the 23 of
            :data:`DEFAULT_BACKGROUND_LABELS`.
        labels: optional vocabulary; when given, objects whose label is not in it are skipped as
            "unknown label". Empty or non-string labels are always skipped that way.
        splat_run: splatfacto run directory (default: :func:`find_splatfacto_run`).
        include_test_frames: also use ``test_frames`` as capture poses (default: ``frames`` only).

    Returns:
        The :class:`Scene`; objects sorted by id, capture poses in OpenCV axes.

    Raises:
        SceneFormatError: a required file is missing or malformed (names file, field, value).
    """
    root = Path(scene_dir)
    if not root.is_dir():
        raise SceneFormatError(f"{root}: scene directory not found")
    skipped: Counter = Counter()
    details: list[str] = []

    anno_path = root / SEGMENTS_ANNO_FILE
    objects = _parse_objects(
        anno_path, _read_json(anno_path), background_labels=background_labels, labels=labels,
        skipped=skipped, details=details,
    )  # fmt: skip

    poses_path, intr_path = _transforms_path(root)
    poses_data = _read_json(poses_path)
    intr_data = poses_data if intr_path == poses_path else _read_json(intr_path)
    intrinsics = _parse_intrinsics(intr_path, intr_data)
    c2w, names = _parse_frames(
        poses_path, poses_data, skipped=skipped, details=details,
        include_test_frames=include_test_frames,
    )  # fmt: skip

    bounds = _mesh_bounds(root / MESH_FILE)
    run = Path(splat_run) if splat_run is not None else find_splatfacto_run(root)
    if run is not None and not (run / "dataparser_transforms.json").is_file():
        raise SceneFormatError(f"{run / 'dataparser_transforms.json'}: file not found")
    if not objects:
        logger.warning("%s: no foreground objects left after filtering (%s)", anno_path, dict(skipped))
    return Scene(root.name, root, objects, c2w, names, intrinsics, bounds, run, skipped, details)


def load_scenes(
    scene_dirs: Iterable[str | Path], **kwargs: Any
) -> tuple[list[Scene], dict[str, str]]:
    """Load several scenes; a scene that fails is reported, never fatal for the batch.

    Returns:
        ``(scenes, failures)`` with failures mapping the scene directory to the error message.
        Every failure is also logged.
    """
    scenes: list[Scene] = []
    failures: dict[str, str] = {}
    for d in scene_dirs:
        try:
            scenes.append(load_scene(d, **kwargs))
        except (ValueError, OSError) as exc:
            failures[str(d)] = f"{type(exc).__name__}: {exc}"
            logger.error("scene %s skipped: %s", d, exc)
    return scenes, failures


#: Registration check threshold (rasterizer.md §12.2): median metric distance from the Gaussian
#: means to the mesh surface.
REGISTRATION_TOLERANCE_M = 0.05


def registration_error(
    scene: Scene,
    gaussians: GaussianScene | None = None,
    *,
    num_gaussians: int = 4000,
    num_surface_points: int = 200_000,
    seed: int = 0,
) -> float:
    """Median distance (metres) from Gaussian means, mapped into the world, to the mesh surface.

    The check of rasterizer.md §12.2 that the splatfacto run and the mesh share one world (a wrong
    ``dataparser_transforms.json`` or a forgotten axis flip shows up as tens of centimetres). The
    means are mapped back with the inverse of the scene's ``world_to_normalized``; the surface is
    represented by ``num_surface_points`` area-uniform samples (KD-tree nearest neighbour), so the
    result is accurate to about the sample spacing (≈1 cm for a 150 m² room). Seeded, deterministic.

    Args:
        scene: the loaded scene (mesh read lazily).
        gaussians: its Gaussians (default: :meth:`Scene.load_gaussians`).
        num_gaussians: random subset of means used (all when the scene has fewer).
        num_surface_points: mesh surface samples.
        seed: seed of both subsets.

    Returns:
        The median distance in metres; compare with :data:`REGISTRATION_TOLERANCE_M`.
    """
    import torch
    import trimesh
    from scipy.spatial import cKDTree

    g = scene.load_gaussians() if gaussians is None else gaussians
    rng = np.random.Generator(np.random.PCG64(seed))
    means = g.means.detach().cpu().double().numpy()
    if len(means) == 0:
        raise ValueError(f"{scene.root}: the splatfacto run has no Gaussians")
    if len(means) > num_gaussians:
        means = means[rng.choice(len(means), num_gaussians, replace=False)]
    n2w = torch.linalg.inv(g.world_to_normalized.detach().cpu().double()).numpy()
    world = means @ n2w[:3, :3].T + n2w[:3, 3]
    surface, _ = trimesh.sample.sample_surface(scene.mesh, num_surface_points, seed=seed)
    dist, _ = cKDTree(np.asarray(surface)).query(world)
    return float(np.median(dist))


def object_labels(objects: Sequence[SceneObject]) -> Counter:
    """Label → number of instances (lower-cased), for ambiguity filtering."""
    return Counter(o.label.lower() for o in objects)
